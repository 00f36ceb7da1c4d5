"""Issue #17 item 7: ``aemot up --viewer`` starts the live viewer on the run (its URL in the
log), and ``--hub-port`` fixes the port other processes on the machine connect to, so a
subscriber needs no log reading."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest

from schemas import keys
from services.common.transport import TransportConfig, free_port, open_session
from tests.services.procs import REPO
from tests.system.test_pipeline import FAKE_CORE, _write_events

CODE = "import sys; from aemot_core.cli import main; sys.argv[0] = 'aemot'; main()"


@pytest.mark.timeout(180)
def test_up_with_a_fixed_hub_port_and_the_viewer(tmp_path: Path) -> None:
    _write_events(tmp_path / "ev.npy", 150_000, dt_us=40)   # 6 s of events in real time
    port = free_port()
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-c", CODE, "up", "--input", str(tmp_path / "ev.npy"), "--out-dir",
         str(out), "--no-classifier", "--tracker-plugin", FAKE_CORE, "--hub-port", str(port),
         "--viewer", "--viewer-port", "0", "--timeout", "120"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    got = []
    lock = threading.Lock()
    session = None
    try:
        url_file = out / "logs" / "viewer.url"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (url_file.exists() and url_file.read_text()):
            assert proc.poll() is None, proc.stdout.read()
            time.sleep(0.1)
        url = url_file.read_text().strip()
        assert url.startswith("http://"), url
        # a subscriber of our own on the fixed hub port, no log reading
        session = open_session(TransportConfig(connect=(f"tcp/127.0.0.1:{port}",),
                                               listen=("tcp/127.0.0.1:0",)))

        def on_tracks(s) -> None:
            with lock:
                got.append(len(s.payload.to_bytes()))

        sub = session.declare_subscriber(keys.tracks_key("local", "cam0"), on_tracks)
        frame = None
        while time.monotonic() < deadline and proc.poll() is None:
            with urllib.request.urlopen(url.rstrip("/") + "/frame.json", timeout=5) as r:
                frame = json.loads(r.read())
            with lock:
                if got and frame.get("state") not in (None, "waiting"):
                    break
            time.sleep(0.2)
        log = proc.communicate(timeout=120)[0]
        assert proc.returncode == 0, log
        assert f"viewer: {url}" in log, log
        with lock:
            assert got, "the subscriber on --hub-port received no track update"
        assert frame is not None and frame.get("state") not in (None, "waiting"), frame
        sub.undeclare()
        run = json.loads((out / "summary.json").read_text())["run"]
        assert run["hub"] == f"tcp/127.0.0.1:{port}"
        assert (out / "logs" / "viewer.log").exists()
    finally:
        if session is not None:
            session.close()
        if proc.poll() is None:
            proc.kill()


@pytest.mark.timeout(60)
def test_a_taken_hub_port_is_a_clear_error(tmp_path: Path) -> None:
    import socket

    _write_events(tmp_path / "ev.npy", 1000)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        r = subprocess.run(
            [sys.executable, "-c", CODE, "up", "--input", str(tmp_path / "ev.npy"), "--out-dir",
             str(tmp_path / "run"), "--no-classifier", "--tracker-plugin", FAKE_CORE,
             "--hub-port", str(port), "--timeout", "40"],
            cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode != 0
    assert f"hub port {port} (--hub-port) is in use" in r.stderr
