"""A minimal headless-Chromium driver over the DevTools protocol on a pipe (tests only).

``chromium --remote-debugging-pipe`` reads protocol commands (JSON, NUL-terminated) from file
descriptor 3 and writes replies and events to descriptor 4, so no WebSocket client and no
chromedriver are needed. Only what the viewer tests use is here: open a page, evaluate an
expression, take a screenshot, close.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import shutil
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_chromium() -> str | None:
    """Path of a Chromium/Chrome binary (``$AEMOT_CHROMIUM`` first), or None."""
    env = os.environ.get("AEMOT_CHROMIUM")
    if env and Path(env).is_file():
        return env
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


class CDPError(RuntimeError):
    """A DevTools command failed or timed out."""


class Chromium:
    """One headless browser process driven over the DevTools pipe.

    Parameters
    ----------
    exe : str
        Browser binary.
    profile : pathlib.Path
        Empty directory for the throwaway profile.
    width, height : int
        Window size (CSS px).
    """

    def __init__(self, exe: str, profile: Path, width: int = 1280, height: int = 800) -> None:
        self.events: list[dict[str, Any]] = []
        self._replies: dict[int, dict[str, Any]] = {}
        self._cond = threading.Condition()
        self._next_id = 0
        to_child_r, self._to_child = os.pipe()
        self._from_child, from_child_w = os.pipe()
        self.log_path = profile / "chromium.log"
        profile.mkdir(parents=True, exist_ok=True)

        args = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                "--no-first-run", "--no-default-browser-check", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--disable-extensions",
                "--disable-dev-shm-usage", "--mute-audio", "--hide-scrollbars",
                "--remote-debugging-pipe", f"--user-data-dir={profile / 'user-data'}",
                f"--window-size={width},{height}", "about:blank"]
        # bash redirections put the pipe ends on fds 3 and 4 of the browser
        # (copies above 9, so that they never collide with 3 and 4 themselves)
        r, w = (fcntl.fcntl(fd, fcntl.F_DUPFD, 10) for fd in (to_child_r, from_child_w))
        wire = f'exec "$0" "$@" 3<&{r} 4>&{w} {r}<&- {w}>&-'
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - open for the browser's lifetime
        self.proc = subprocess.Popen(["/bin/bash", "-c", wire, exe, *args],
                                     stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=subprocess.STDOUT, pass_fds=(r, w))
        for fd in (to_child_r, from_child_w, r, w):
            os.close(fd)
        self._reader = threading.Thread(target=self._read, name="cdp-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        buf = b""
        while True:
            try:
                chunk = os.read(self._from_child, 1 << 20)
            except OSError:
                chunk = b""
            if not chunk:
                with self._cond:
                    self._cond.notify_all()
                return
            buf += chunk
            while b"\0" in buf:
                raw, buf = buf.split(b"\0", 1)
                msg = json.loads(raw)
                with self._cond:
                    if "id" in msg:
                        self._replies[msg["id"]] = msg
                    else:
                        self.events.append(msg)
                    self._cond.notify_all()

    def call(self, method: str, params: dict[str, Any] | None = None,
             session: str | None = None, timeout: float = 15.0) -> dict[str, Any]:
        """Send one command and return its ``result`` (CDPError on error or timeout)."""
        with self._cond:
            self._next_id += 1
            mid = self._next_id
        msg: dict[str, Any] = {"id": mid, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        try:
            os.write(self._to_child, json.dumps(msg).encode() + b"\0")
        except OSError as e:
            raise CDPError(f"{method}: browser pipe closed ({e}); log {self.log_path}") from e
        deadline = time.monotonic() + timeout
        with self._cond:
            while mid not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    raise CDPError(f"{method}: no reply within {timeout} s "
                                   f"(browser exit code {self.proc.poll()})")
                self._cond.wait(min(left, 0.2))
            reply = self._replies.pop(mid)
        if "error" in reply:
            raise CDPError(f"{method}: {reply['error']}")
        return reply.get("result", {})

    def open(self, url: str) -> str:
        """Open ``url`` in a new tab; return the protocol session id of that tab."""
        target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})[
            "sessionId"]
        self.call("Page.enable", session=session)
        self.call("Runtime.enable", session=session)
        self.call("Page.navigate", {"url": url}, session=session)
        return session

    def evaluate(self, session: str, expression: str) -> Any:
        """Evaluate a JavaScript expression in the page; return its value."""
        res = self.call("Runtime.evaluate", {"expression": expression, "returnByValue": True},
                        session=session)
        if "exceptionDetails" in res:
            raise CDPError(f"page exception: {res['exceptionDetails']}")
        return res.get("result", {}).get("value")

    def wait_for(self, session: str, expression: str, timeout: float,
                 poll: float = 0.2) -> Any:
        """Poll ``expression`` until it is truthy; return its value (CDPError on timeout)."""
        deadline = time.monotonic() + timeout
        value: Any = None
        while time.monotonic() < deadline:
            try:
                value = self.evaluate(session, expression)
            except CDPError:
                value = None  # page still loading
            if value:
                return value
            time.sleep(poll)
        raise CDPError(f"{expression!r} still {value!r} after {timeout} s")

    def screenshot(self, session: str, path: Path) -> Path:
        """Save a PNG of the visible page."""
        data = self.call("Page.captureScreenshot", {"format": "png"}, session=session)["data"]
        path.write_bytes(base64.b64decode(data))
        return path

    def page_errors(self) -> list[str]:
        """JavaScript exceptions and console errors seen so far."""
        out = []
        with self._cond:
            for ev in self.events:
                if ev.get("method") == "Runtime.exceptionThrown":
                    out.append(json.dumps(ev["params"]["exceptionDetails"])[:500])
                elif (ev.get("method") == "Runtime.consoleAPICalled"
                      and ev["params"].get("type") == "error"):
                    out.append(json.dumps(ev["params"]["args"])[:500])
        return out

    def close(self) -> None:
        """Close the browser (politely, then by pid)."""
        if self.proc.poll() is None:
            try:
                self.call("Browser.close", timeout=5)
            except CDPError:
                pass
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._reader.join(2)
        for fd in (self._to_child, self._from_child):
            try:
                os.close(fd)
            except OSError:
                pass
        self._log.close()
