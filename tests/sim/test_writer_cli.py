"""Scene directory round trip, errors, and the `aemot simulate` command."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from aemot_core.cli import main
from aemot_core.errors import ConfigError, InputError
from aemot_core.sim import parse_override, preset_spec, read_scene, simulate, write_scene


def test_round_trip(tmp_path, busy_spec):
    sc = simulate(busy_spec, seed=1)
    write_scene(sc, tmp_path / "s")
    back = read_scene(tmp_path / "s")
    assert back.events.tobytes() == sc.events.tobytes()
    assert np.array_equal(back.labels, sc.labels)
    assert np.array_equal(back.gt["id"], sc.gt["id"])
    assert np.allclose(back.gt["x"], sc.gt["x"], atol=5e-4)
    assert np.array_equal(back.gt["visible"], sc.gt["visible"])
    assert back.meta["counts"] == sc.meta["counts"]
    header = (tmp_path / "s" / "gt.csv").read_text().splitlines()[0]
    assert header == "t_us,id,x,y,vx,vy,a,b,theta,visible"


def test_read_errors(tmp_path, busy_spec):
    with pytest.raises(InputError, match="not a scene directory"):
        read_scene(tmp_path / "missing")
    sc = simulate(busy_spec, seed=1)
    write_scene(sc, tmp_path / "s")
    np.save(tmp_path / "s" / "labels.npy", np.zeros(3, np.int32))
    with pytest.raises(InputError, match="3 labels"):
        read_scene(tmp_path / "s")
    (tmp_path / "s" / "gt.csv").write_text("t_us,id,x\n0,1,2\n")
    np.save(tmp_path / "s" / "labels.npy", sc.labels)
    with pytest.raises(InputError, match="lacks column"):
        read_scene(tmp_path / "s")


def test_spec_errors():
    with pytest.raises(ConfigError, match="unknown scene preset"):
        preset_spec("nope")
    with pytest.raises(ConfigError, match="invalid scene specification"):
        preset_spec("sparse", {"objects": {"n_visbile": 3}})  # typo: extra keys are rejected
    with pytest.raises(ConfigError, match="must divide 1000"):
        preset_spec("sparse", {"sensor": {"step_us": 300}})
    assert parse_override("foliage.region=[0, 0.5, 1, 1]") == {
        "foliage": {"region": (0, 0.5, 1, 1)}}


def test_presets_are_what_the_issue_asks_for():
    sw = preset_spec("swarm")
    assert (sw.width, sw.height, sw.objects.n_visible, sw.foliage.enabled) == (1280, 720, 80, True)
    assert preset_spec("clutter").objects.n_visible == 0
    assert preset_spec("sparse").objects.n_visible < 10
    assert preset_spec("dense").objects.speed_median_px_per_s >= 1000
    lo, hi = sw.objects.semi_major_px
    assert 1.5 <= lo and hi <= 6.0


def test_cli_simulate(tmp_path):
    out = tmp_path / "scene"
    r = CliRunner().invoke(main, [
        "simulate", "sparse", "-o", str(out), "--duration-s", "0.1", "--seed", "3",
        "--set", "width=120", "--set", "height=90", "--set", "objects.n_visible=2"])
    assert r.exit_code == 0, r.output
    assert "sparse 120x90" in r.output
    meta = json.loads((out / "meta.json").read_text())
    assert meta["seed"] == 3 and meta["width"] == 120 and meta["preset"] == "sparse"
    assert meta["parameters"]["objects"]["n_visible"] == 2
    assert set(meta["event_rate_split"]) >= {"total_me_per_s", "object_fraction",
                                             "foliage_fraction", "shot_noise_fraction"}
    sc = read_scene(out)
    assert sc.events.size == meta["counts"]["events"]
    r = CliRunner().invoke(main, ["simulate", "--list"])
    assert r.exit_code == 0 and "swarm" in r.output and "clutter" in r.output
    r = CliRunner().invoke(main, ["simulate", "sparse", "-o", str(out), "--set", "bogus=1"])
    assert r.exit_code != 0 and "invalid scene specification" in r.output
