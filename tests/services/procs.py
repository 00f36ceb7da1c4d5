"""Real-process harness for service tests: spawn services on a loopback hub, watch, stop.

Every process is a separate program (``python -m services.cmd_<role>``); the first one started
with ``hub=True`` listens on a free 127.0.0.1 port, the others connect to it and listen on their
own free loopback ports. Multicast is off (the embedded default). Every wait is bounded.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from services.common.transport import free_port

REPO = Path(__file__).resolve().parents[2]


class Cluster:
    """A set of service processes sharing one loopback zenoh hub."""

    def __init__(self, workdir: Path, site: str = "test") -> None:
        self.dir = Path(workdir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        self.hub = f"tcp/127.0.0.1:{self.port}"
        self.site = site
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: dict[str, Any] = {}

    def start(self, name: str, role: str, *args: str, hub: bool = False,
              env: dict[str, str] | None = None, instance: str | None = None
              ) -> subprocess.Popen[bytes]:
        """Start ``services.cmd_<role>`` as instance ``name``.

        ``instance`` gives the zenoh instance id when it differs from ``name`` (the key of the
        process, its log and summary files): a restart under the same id, e.g.
        ``start("trk2", "tracker", ..., instance="trk")``.
        """
        cmd = [sys.executable, "-m", f"services.cmd_{role}", *args, "--site", self.site,
               "--id", instance or name, "--summary-json", str(self.dir / f"{name}.json")]
        client = "--mode" in args and args[args.index("--mode") + 1] == "client"
        if hub:
            cmd += ["--listen", self.hub]
        elif client:
            cmd += ["--connect", self.hub]
        else:
            cmd += ["--connect", self.hub, "--listen", "tcp/127.0.0.1:0"]
        e = dict(os.environ)
        for var in ("AEMOT_CONNECT", "AEMOT_LISTEN", "AEMOT_ZENOH_CONFIG", "ZENOH_CONFIG"):
            e.pop(var, None)
        e["PYTHONPATH"] = str(REPO) + os.pathsep + e.get("PYTHONPATH", "")
        if env:
            e.update(env)
        fh = open(self.dir / f"{name}.log", "wb")  # noqa: SIM115 - closed in close()
        p = subprocess.Popen(cmd, cwd=REPO, stdout=fh, stderr=subprocess.STDOUT, env=e)
        self.procs[name] = p
        self._logs[name] = fh
        return p

    def log(self, name: str) -> str:
        """The process's output so far."""
        return (self.dir / f"{name}.log").read_text(encoding="utf-8", errors="replace")

    def wait_log(self, name: str, text: str, timeout: float = 20.0) -> None:
        """Wait until ``text`` appears in the log (AssertionError with the log on timeout)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.log(name):
                return
            if self.procs[name].poll() is not None and text not in self.log(name):
                break
            time.sleep(0.05)
        raise AssertionError(f"{name}: {text!r} not seen within {timeout} s; log:\n"
                             f"{self.log(name)[-4000:]}")

    def wait_exit(self, name: str, timeout: float = 30.0) -> int:
        """Wait for the process to exit; return its code (AssertionError on timeout)."""
        try:
            return self.procs[name].wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{name} did not exit within {timeout} s; log:\n"
                                 f"{self.log(name)[-4000:]}") from None

    def signal(self, name: str, sig: int = signal.SIGINT) -> None:
        """Send a signal to one process."""
        p = self.procs[name]
        if p.poll() is None:
            p.send_signal(sig)

    def kill(self, name: str) -> None:
        """SIGKILL one process and reap it."""
        p = self.procs[name]
        p.kill()
        p.wait(10)

    def status(self, role: str = "*", instance: str = "*") -> list[dict[str, Any]]:
        """``aemot status --json`` replies (a separate process on the hub)."""
        r = subprocess.run([sys.executable, "-m", "services.cmd_status", "--site", self.site,
                            "--role", role, "--target", instance, "--connect", self.hub,
                            "--listen", "tcp/127.0.0.1:0", "--json"], check=False, cwd=REPO,
                           capture_output=True, text=True, timeout=30)
        return [json.loads(line) for line in r.stdout.splitlines() if line.startswith("{")]

    def summary(self, name: str) -> dict[str, Any]:
        """The process's ``--summary-json`` content."""
        return json.loads((self.dir / f"{name}.json").read_text(encoding="utf-8"))

    def close(self) -> None:
        """Stop whatever still runs (SIGINT, then SIGKILL), by pid."""
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 5
        for p in self.procs.values():
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        for fh in self._logs.values():
            fh.close()
