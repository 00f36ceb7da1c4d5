"""``aemot demo`` end to end (real processes), its fallbacks, and the viewer CLI's errors."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from services.common.transport import free_port
from tests.services.procs import REPO


def _aemot(*args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    code = "import sys; from aemot_core.cli import main; sys.argv[0] = 'aemot'; main()"
    env = {k: v for k, v in os.environ.items() if not k.startswith("AEMOT_")}
    return subprocess.run([sys.executable, "-c", code, *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, env=env, check=False)


@pytest.mark.timeout(180)
def test_demo_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    r = _aemot("demo", "--out-dir", str(out), "--duration-s", "2", "--port", "0",
               timeout=170)
    assert r.returncode == 0, r.stdout + r.stderr
    text = r.stdout
    for step in ("[1/4] scene", "[2/4] viewer", "[3/4] pipeline", "[4/4] metrics"):
        assert step in text, text
    assert "open http://127.0.0.1:" in text
    assert "Table I row" in text and "MOTA" in text, text
    assert "failed" not in text.lower(), text
    lines = (out / "tracks.csv").read_text().splitlines()
    assert lines[0].startswith("t_us,track_id,status") and len(lines) > 100
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["paper"]["precision"]["mean"] > 0.5
    viewer = json.loads((out / "logs" / "viewer.json").read_text())
    assert viewer["exit_code"] == 0 and viewer["summary"]["messages"] > 0, viewer
    # a second run reuses the scene
    r2 = _aemot("demo", "--out-dir", str(out), "--duration-s", "2", "--no-viewer",
                "--workers", "0", timeout=170)
    assert r2.returncode == 0, r2.stdout + r2.stderr
    assert "reusing" in r2.stdout and "viewer: off" in r2.stdout


def test_demo_fallbacks_without_simulator(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                          ) -> None:
    from services import cmd_demo

    monkeypatch.setitem(sys.modules, "aemot_core.sim", None)  # import -> ImportError
    scene, labelled = cmd_demo.make_scene(tmp_path / "scene", "sparse", 1.0, 3)
    assert not labelled and (scene / "events.npy").is_file()
    rows = cmd_demo.run_offline_fallback(scene / "events.npy", tmp_path)
    assert rows > 0
    assert (tmp_path / "tracks.csv").read_text().startswith("t_us,track_id,status")


def test_viewer_refuses_a_busy_port_clearly() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run(
            [sys.executable, "-m", "services.cmd_viewer", "--port", str(port), "--connect",
             f"tcp/127.0.0.1:{free_port()}", "--listen", "tcp/127.0.0.1:0"],
            cwd=REPO, capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 2, r.stderr
    assert f"cannot listen on 127.0.0.1:{port}" in r.stderr and "--port 0" in r.stderr


def test_viewer_cli_help_and_usage_errors() -> None:
    r = _aemot("viewer", "--help", timeout=60)
    assert r.returncode == 0 and "--host" in r.stdout and "ssh -L" in r.stdout
    r = _aemot("viewer", "--width", "640", timeout=60)
    assert r.returncode == 2 and "--height" in r.stderr
    r = _aemot("--help", timeout=60)
    assert "demo" in r.stdout and "viewer" in r.stdout
