"""`aemot track` as a user runs it: file types, errors, time slice, ROI, summary, reader flags.

Each test names the issue item it covers (#15 item 1, #17 items 2, 3, 5 and the expected
features); every one of them failed before the change it tests.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from aemot_core.cli import main as aemot_main
from aemot_core.outputs import (
    LIFECYCLE_COLUMNS,
    TRACK_COLUMNS,
    LifecycleKind,
    TrackStatus,
    format_samples,
    read_tracks_csv,
)
from aemot_core.slicing import parse_time_us
from aemot_core.synthetic import Blob, scene
from aemot_core.tracker import Tracker, TrackUpdates
from tests.core.helpers import H, W, make_config
from tests.core.test_rowformat import _reference_lifecycle, _reference_samples

REAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real"
RULE = ("--no-classifier", "--preset", "v1", "--set", "validation.rule_promotion=immediate")  # = tests.core.helpers.make_config
T0_US = 5_000_000  # the scene's clock does not start at 0 (like most recordings)


def _scene(seed=3, duration_us=400_000, n_blobs=6):
    rng = np.random.default_rng(seed)
    blobs = []
    for k in range(n_blobs):
        ang = rng.uniform(0, 2 * np.pi)
        sp = rng.uniform(150, 500)
        t0 = int(rng.uniform(0, duration_us / 2))
        blobs.append(Blob(x0=rng.uniform(40, 160), y0=rng.uniform(30, 120), vx=sp * np.cos(ang),
                          vy=sp * np.sin(ang), a=rng.uniform(1.5, 2.5), b=rng.uniform(1.2, 1.5),
                          theta=ang, rate_hz=20_000.0, t_start_us=t0,
                          t_end_us=t0 + int(duration_us * 0.6)))
    ev, _ = scene(blobs, 40_000.0, duration_us, W, H, seed=seed + 1)
    ev["t"] += T0_US
    return ev


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene")
    np.save(d / "events.npy", _scene())
    (d / "meta.json").write_text(json.dumps({"width": W, "height": H}))
    return d / "events.npy"


def _track(*args, ok=True):
    r = CliRunner().invoke(aemot_main, ["track", *map(str, args), "--no-progress"])
    if ok:
        assert r.exit_code == 0, r.output
    return r


def _direct(events, config=None, width=W, height=H):
    """What the tracker gives on ``events`` in one call (rule mode, as RULE)."""
    cfg = config or make_config(validation={"mode": "rule"})
    return Tracker(cfg, width, height).process(events)


def _one_line_error(r, *needles):
    assert r.exit_code == 2, (r.exit_code, r.output)
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), r.output
    for n in needles:
        assert n in lines[0], (n, lines[0])


# ------------------------------------------------------------------ the CSV contract (#15 item 1)
def test_tracks_csv_is_the_previous_formatters_bytes(scene_file, tmp_path):
    """The CLI's tracks.csv and lifecycle file equal the pre-numba formatter applied to the
    tracker's rows, byte for byte."""
    _track(scene_file, "-o", tmp_path / "t.csv", "--lifecycle", tmp_path / "l.csv", *RULE)
    upd = _direct(np.load(scene_file))
    assert upd.samples.shape[0] > 300
    assert (tmp_path / "t.csv").read_text() == (",".join(TRACK_COLUMNS) + "\n"
                                               + _reference_samples(upd.samples))
    assert (tmp_path / "l.csv").read_text() == (",".join(LIFECYCLE_COLUMNS) + "\n"
                                               + _reference_lifecycle(upd.lifecycle))


# ------------------------------------------------------------------ file types (#17 item 2)
def test_parquet_output_schema_and_values(scene_file, tmp_path):
    """-o x.parquet writes Parquet (it used to write CSV text into it): the CSV contract's
    columns in its order and types, the same rows as the CSV."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    _track(scene_file, "-o", tmp_path / "t.parquet", "--lifecycle", tmp_path / "l.parquet", *RULE)
    _track(scene_file, "-o", tmp_path / "t.csv", *RULE)
    assert (tmp_path / "t.parquet").read_bytes()[:4] == b"PAR1"
    table = pq.read_table(tmp_path / "t.parquet")
    assert table.schema.names == TRACK_COLUMNS
    types = {"status": pa.string(), "t_us": pa.int64(), "track_id": pa.int64(),
             "n_events": pa.int64()}
    for f in table.schema:
        assert f.type == types.get(f.name, pa.float64()), f
    csv = read_tracks_csv(tmp_path / "t.csv")
    assert table.num_rows == csv.shape[0] > 300
    for name in ("t_us", "track_id", "n_events"):
        np.testing.assert_array_equal(table[name].to_numpy(), csv[name])
    status = np.where(csv["status"] == TrackStatus.VALID, "valid", "candidate")
    assert table["status"].to_pylist() == status.tolist()
    np.testing.assert_allclose(table["x"].to_numpy(), csv["x"], atol=5e-4)
    life = pq.read_table(tmp_path / "l.parquet")
    assert life.schema.names == ["t_us", "track_id", "event", "kind", "reason", "reason_code",
                                 "x", "y", "n_events"]
    assert [life.schema.field(c).type for c in ("event", "kind", "reason", "reason_code")] == \
        [pa.string(), pa.int8(), pa.string(), pa.int8()]
    assert set(life["event"].to_pylist()) == {"create", "promote", "delete"}


def test_csv_gz_holds_the_csv_bytes_reproducibly(scene_file, tmp_path):
    _track(scene_file, "-o", tmp_path / "t.csv", *RULE)
    _track(scene_file, "-o", tmp_path / "a.csv.gz", *RULE)
    _track(scene_file, "-o", tmp_path / "b.csv.gz", *RULE)
    packed = (tmp_path / "a.csv.gz").read_bytes()
    assert gzip.decompress(packed) == (tmp_path / "t.csv").read_bytes()
    assert (tmp_path / "a.csv.gz").read_bytes() == (tmp_path / "b.csv.gz").read_bytes()


@pytest.mark.parametrize("flag", ["-o", "--lifecycle"])
def test_unknown_output_type_is_a_one_line_error(scene_file, tmp_path, flag):
    args = ["-o", tmp_path / "t.csv"] if flag == "--lifecycle" else []
    r = _track(scene_file, *args, flag, tmp_path / "t.txt", *RULE, ok=False)
    _one_line_error(r, ".csv", ".csv.gz", ".parquet", "t.txt")
    assert not (tmp_path / "t.txt").exists()


# ------------------------------------------------------------------ errors (#17 items 3, 5)
def test_missing_output_directory_is_a_one_line_error(scene_file, tmp_path):
    r = _track(scene_file, "-o", tmp_path / "nonexistent" / "dir" / "t.csv", *RULE, ok=False)
    _one_line_error(r, "does not exist")


def test_corrupt_input_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y,p,t\n1,2,1,100\n1,2,zz,200\n")
    r = _track(bad, "-o", tmp_path / "t.csv", "--width", 10, "--height", 10, *RULE, ok=False)
    _one_line_error(r, "bad.csv")
    aedat = REAL / "traffic-davis346-aedat4" / "traffic_davis346.aedat4"
    if aedat.exists():
        cut = tmp_path / "cut.aedat4"
        cut.write_bytes(aedat.read_bytes()[:20_000])
        r = _track(cut, "-o", tmp_path / "t2.csv", *RULE, ok=False)
        _one_line_error(r, "cut.aedat4")


def test_negative_width_is_a_usage_error(scene_file, tmp_path):
    r = _track(scene_file, "-o", tmp_path / "t.csv", "--width", -5, *RULE, ok=False)
    assert r.exit_code == 2 and "-5" in r.output


# ------------------------------------------------------------------ flags (#17 item 5)
def test_classifier_flag_is_a_hidden_alias_of_model(scene_file, tmp_path):
    from aemot_core.classifier.model import build_mlp_onnx, save_model

    rng = np.random.default_rng(0)
    model = save_model(build_mlp_onnx(
        [(rng.normal(0, 0.05, (784, 8)).astype(np.float32), np.zeros(8)),
         (rng.normal(0, 0.5, (8, 1)).astype(np.float32), np.full(1, 2.0))],
        metadata={"threshold": 0.5, "patch_version": 2}), tmp_path / "m.onnx")
    _track(scene_file, "-o", tmp_path / "a.csv", "--model", model)
    r = _track(scene_file, "-o", tmp_path / "b.csv", "--classifier", model)
    assert r.output.count("--classifier is deprecated, use --model") == 1
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    help_text = _track("--help").output
    assert "--model" in help_text and "--classifier " not in help_text


def test_reader_options_read_a_headerless_csv(scene_file, tmp_path):
    """--input-format/--columns/--time-unit (as `aemot info` has them): a headerless CSV in
    t,x,y,p order with times in ms gives the .npy's tracks."""
    ev = np.load(scene_file)
    txt = tmp_path / "ev.dat"
    np.savetxt(txt, np.column_stack([ev["t"] / 1000.0, ev["x"], ev["y"], ev["p"]]),
               fmt=["%.3f", "%d", "%d", "%d"], delimiter=",")
    _track(scene_file, "-o", tmp_path / "npy.csv", *RULE)
    _track(txt, "-o", tmp_path / "txt.csv", "--input-format", "csv", "--columns", "t,x,y,p",
           "--time-unit", "ms", "--width", W, "--height", H, *RULE)
    assert (tmp_path / "txt.csv").read_bytes() == (tmp_path / "npy.csv").read_bytes()


# ------------------------------------------------------------------ time slice and ROI
def test_parse_time_units():
    assert [parse_time_us(t) for t in ("1500000", "1500ms", "1.5s", "1500000us", " 2 s",
                                       ".5s", "250µs")] == \
        [1_500_000, 1_500_000, 1_500_000, 1_500_000, 2_000_000, 500_000, 250]
    from aemot_core.errors import ConfigError

    for bad in ("-1s", "1.5 min", "abc", ""):
        with pytest.raises(ConfigError, match="e.g. 1500000, 1500ms or 1.5s"):
            parse_time_us(bad)


def test_time_slice_relative_and_absolute(scene_file, tmp_path):
    """--t-start/--t-end count from the first event (the scene starts at 5 s); with
    --absolute-time they are timestamps. Both equal tracking the sliced events directly."""
    ev = np.load(scene_file)
    t_first = int(ev["t"][0])
    lo, hi = t_first + 100_000, t_first + 300_000
    want = _direct(ev[(ev["t"] >= lo) & (ev["t"] < hi)])
    _track(scene_file, "-o", tmp_path / "rel.csv", "--t-start", "100ms", "--t-end", "0.3s", *RULE)
    _track(scene_file, "-o", tmp_path / "abs.csv", "--t-start", lo, "--t-end", hi,
           "--absolute-time", *RULE)
    expected = ",".join(TRACK_COLUMNS) + "\n" + format_samples(want.samples)
    assert want.samples.shape[0] > 50
    assert (tmp_path / "rel.csv").read_text() == expected
    assert (tmp_path / "abs.csv").read_text() == expected
    r = _track(scene_file, "-o", tmp_path / "x.csv", "--t-start", "2s", "--t-end", "1s", *RULE,
               ok=False)
    _one_line_error(r, "--t-end")


def test_roi_tracks_in_sensor_coordinates(scene_file, tmp_path):
    """--roi x0,y0,x1,y1: only events inside; the tracker runs on the region (its border is the
    sensor edge); rows come back in sensor coordinates."""
    ev = np.load(scene_file)
    x0, y0, x1, y1 = 30, 20, 170, 110
    inside = ev[(ev["x"] >= x0) & (ev["x"] < x1) & (ev["y"] >= y0) & (ev["y"] < y1)].copy()
    inside["x"] -= x0
    inside["y"] -= y0
    want = _direct(inside, width=x1 - x0, height=y1 - y0)
    want.samples["x"] += x0
    want.samples["y"] += y0
    _track(scene_file, "-o", tmp_path / "roi.csv", "--roi", f"{x0},{y0},{x1},{y1}", *RULE)
    assert want.samples.shape[0] > 50
    assert (tmp_path / "roi.csv").read_text() == (",".join(TRACK_COLUMNS) + "\n"
                                                 + format_samples(want.samples))
    got = read_tracks_csv(tmp_path / "roi.csv")
    assert got["x"].min() >= x0 - 1 and got["x"].max() <= x1 + 1
    for bad in ("1,2,3", "50,50,40,60", f"0,0,{W + 1},{H}"):
        r = _track(scene_file, "-o", tmp_path / "x.csv", "--roi", bad, *RULE, ok=False)
        _one_line_error(r, "ROI")


@pytest.mark.skipif(not (REAL / "walking-evt3-rosbag" / "test_events_1.bag").exists(),
                    reason="shared recordings not available")
def test_time_slice_on_a_recording_with_an_offset_clock(tmp_path):
    """The walking bag's clock starts at 7.14 s: --t-start 0.5s --t-end 1s tracks its second
    half-second (absolute times 7.64-8.14 s)."""
    bag = REAL / "walking-evt3-rosbag" / "test_events_1.bag"
    r = _track(bag, "-o", tmp_path / "t.csv", "--t-start", "0.5s", "--t-end", "1s",
               "--summary-json", tmp_path / "s.json", *RULE)
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["t_start_us"] == s["t_first_us"] + 500_000
    assert s["t_end_us"] == s["t_first_us"] + 1_000_000
    assert 0 < s["events"] < s["events_read"], r.output
    rows = read_tracks_csv(tmp_path / "t.csv")
    assert rows.shape[0] and rows["t_us"].min() >= s["t_start_us"]
    assert rows["t_us"].max() <= s["t_end_us"]


# ------------------------------------------------------------------ summary
def _naive_summary(samples: np.ndarray, life: np.ndarray) -> dict[int, dict]:
    """The summary from whole-run rows, by a plain loop (the definition of each column)."""
    out: dict[int, dict] = {}
    for r in life:
        d = out.setdefault(int(r["track_id"]), {"samples": []})
        if r["kind"] == LifecycleKind.CREATE:
            d["created"] = int(r["t_us"])
        elif r["kind"] == LifecycleKind.PROMOTE:
            d["promoted"] = int(r["t_us"])
        else:
            d["ended"] = int(r["t_us"])
            d["n_events"] = int(r["n_events"])
    for r in samples:
        out[int(r["track_id"])]["samples"].append(r)
    for d in out.values():
        s = d["samples"]
        d["n_samples"] = len(s)
        if s:
            xy = np.array([(r["x"], r["y"]) for r in s])
            d["path"] = float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(s) > 1 else 0.0
            d["speed"] = float(np.mean([np.hypot(r["vx"], r["vy"]) for r in s]))
            d["size"] = float(np.mean([np.sqrt(r["lambda1"] * r["lambda2"]) for r in s]))
            d.setdefault("n_events", int(s[-1]["n_events"]))
    return out


def test_summary_matches_its_definition_on_a_simulated_scene(scene_file, tmp_path):
    _track(scene_file, "-o", tmp_path / "t.csv", "--summary", tmp_path / "s.csv", *RULE)
    upd = _direct(np.load(scene_file))
    want = _naive_summary(upd.samples, upd.lifecycle)
    import csv

    with open(tmp_path / "s.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(want) > 10
    ended = [r for r in rows if r["end_reason"] != "end_of_stream"]
    assert [int(r["ended_us"]) for r in ended] == sorted(int(r["ended_us"]) for r in ended)
    assert any(r["end_reason"] == "end_of_stream" for r in rows)
    assert any(r["promoted_us"] for r in rows) and any(not r["promoted_us"] for r in rows)
    for r in rows:
        d = want[int(r["track_id"])]
        assert int(r["created_us"]) == d["created"]
        assert r["promoted_us"] == (str(d["promoted"]) if "promoted" in d else "")
        assert r["ended_us"] == (str(d["ended"]) if "ended" in d else "")
        assert int(r["n_samples"]) == d["n_samples"]
        assert int(r["n_events"]) == d["n_events"]
        if d["n_samples"]:
            end = d.get("ended", int(r["last_sample_us"]))
            assert int(r["duration_us"]) == end - d["created"]
            assert float(r["path_length_px"]) == pytest.approx(d["path"], abs=2e-3)
            assert float(r["mean_speed_px_per_s"]) == pytest.approx(d["speed"], abs=2e-3)
            assert float(r["mean_size_px"]) == pytest.approx(d["size"], abs=2e-3)
    _track(scene_file, "-o", tmp_path / "v.csv", "--valid-only", "--summary", tmp_path / "sv.csv",
           *RULE)
    with open(tmp_path / "sv.csv", newline="") as fh:
        valid = list(csv.DictReader(fh))
    assert valid == [r for r in rows if r["promoted_us"]]


def test_summary_is_incremental_and_bounded(scene_file):
    """Fed update by update (any cuts), the summary equals the one-shot summary, and it holds
    accumulators only for live tracks."""
    from aemot_core.track_summary import TrackSummary

    ev = np.load(scene_file)
    parts: list[str] = []
    acc = TrackSummary(parts.append)
    tr = Tracker(make_config(validation={"mode": "rule"}), W, H)
    for a in range(0, ev.shape[0], 997):
        u: TrackUpdates = tr.process(ev[a:a + 997])
        acc.add(u.samples, u.lifecycle)
        assert acc.ids.shape[0] == tr.stats["live_valid"] + tr.stats["live_candidates"]
    acc.finish()
    full: list[str] = []
    one = TrackSummary(full.append)
    u = _direct(ev)
    one.add(u.samples, u.lifecycle)
    one.finish()
    assert len(parts) > 10
    assert "".join(parts) == "".join(full)


def test_summary_must_be_csv(scene_file, tmp_path):
    r = _track(scene_file, "-o", tmp_path / "t.csv", "--summary", tmp_path / "s.parquet", *RULE,
               ok=False)
    _one_line_error(r, "summary")
