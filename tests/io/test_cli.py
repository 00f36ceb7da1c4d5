"""`aemot info` and `aemot convert`."""

from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner

from aemot_core.cli import main
from aemot_core.io import open_events

from .conftest import NEEDS_REAL, RECORDINGS, reference


@NEEDS_REAL
def test_info_on_every_recording():
    runner = CliRunner()
    for _, path in RECORDINGS:
        ref, meta = reference(path)
        res = runner.invoke(main, ["info", str(path), "--json"])
        assert res.exit_code == 0, res.output
        s = json.loads(res.output)
        assert s["n_events"] == meta["n_events"]
        assert s["t_first_us"] == meta["t_first_us"] and s["t_last_us"] == meta["t_last_us"]
        assert abs(s["duration_s"] - meta["duration_s"]) < 1e-6
        assert s["rate_ev_per_s"] == s["n_events"] / s["duration_s"]


@NEEDS_REAL
def test_info_text_output():
    path = next(p for _, p in RECORDINGS if p.suffix == ".raw")
    res = CliRunner().invoke(main, ["info", str(path)])
    assert res.exit_code == 0, res.output
    for word in ("sensor size:", "events:", "duration:", "rate:", "M events/s"):
        assert word in res.output


@NEEDS_REAL
def test_convert_to_npy_npz_csv_and_back(tmp_path):
    path = next(p for _, p in RECORDINGS if p.suffix == ".bag")
    ref, meta = reference(path)
    runner = CliRunner()
    for ext in (".npy", ".npz", ".csv"):
        out = tmp_path / f"out{ext}"
        res = runner.invoke(main, ["convert", str(path), str(out), "--chunk-events", "50000"])
        assert res.exit_code == 0, res.output
        assert f"{meta['n_events']:,} events" in res.output
        back = np.concatenate(list(open_events(out)))
        assert np.array_equal(back, ref)
    res = runner.invoke(main, ["convert", str(path), str(tmp_path / "out.npy")])
    assert res.exit_code != 0 and "--force" in res.output
    assert np.array_equal(np.load(tmp_path / "out.npy"), ref)


def test_convert_sort_and_errors(tmp_path):
    ev = np.zeros(4, [("x", "<u2"), ("y", "<u2"), ("p", "i1"), ("t", "<i8")])
    ev["t"] = [30_000_000, 10, 20, 10]
    ev["p"] = 1
    np.save(tmp_path / "u.npy", ev)
    runner = CliRunner()
    res = runner.invoke(main, ["convert", str(tmp_path / "u.npy"), str(tmp_path / "s.csv")])
    assert res.exit_code != 0 and "--sort" in res.output
    assert not (tmp_path / "s.csv").exists()
    res = runner.invoke(main, ["convert", str(tmp_path / "u.npy"), str(tmp_path / "s.csv"),
                               "--sort"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "s.csv").read_text().splitlines() == [
        "x,y,p,t", "0,0,1,10", "0,0,1,10", "0,0,1,20", "0,0,1,30000000"
    ]
    res = runner.invoke(main, ["convert", str(tmp_path / "u.npy"), str(tmp_path / "s.h5")])
    assert res.exit_code != 0 and "cannot write" in res.output
