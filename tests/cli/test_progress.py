"""Every long command draws a progress bar on stderr with ``--progress`` and none without."""

from __future__ import annotations

import subprocess
import sys

import pytest


def _aemot(*args):
    return subprocess.run([sys.executable, "-m", "aemot_core.cli", *args], capture_output=True,
                          text=True, timeout=600)


@pytest.fixture(scope="module")
def scene_and_tracks(tmp_path_factory):
    d = tmp_path_factory.mktemp("progress")
    scene = d / "scene"
    r = _aemot("simulate", "sparse", "--duration-s", "0.6", "--seed", "3", "-o", str(scene),
               "--progress")
    assert r.returncode == 0, r.stderr
    tracks = d / "tracks.csv"
    r2 = _aemot("track", str(scene / "events.npy"), "-o", str(tracks), "--no-classifier",
                "--width", "1280", "--height", "720", "--no-progress")
    assert r2.returncode == 0, r2.stderr
    return scene, tracks, r.stderr, r2.stderr


def test_simulate_shows_a_bar(scene_and_tracks):
    _, _, err, quiet = scene_and_tracks
    assert "simulating" in err and "%" in err
    assert "%|" not in quiet


@pytest.mark.parametrize("flag, shown", [("--progress", True), ("--no-progress", False)])
def test_eval_shows_a_bar_only_when_asked(scene_and_tracks, flag, shown):
    scene, tracks, _, _ = scene_and_tracks
    r = _aemot("eval", str(scene), str(tracks), "-q", flag)
    assert r.returncode == 0, r.stderr
    assert ("scoring" in r.stderr) is shown
