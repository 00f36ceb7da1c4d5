"""Bad event input (validate.py) and the tracker constructor.

Bad input raises :class:`InputError` naming the problem and the first offending row, before
anything reaches numba, and leaves the tracker as it was; with ``on_invalid="drop"`` the bad
events are removed and counted and the result equals that of the clean stream.
"""

from __future__ import annotations

import numpy as np
import pytest

from aemot_core.config import AemotConfig
from aemot_core.errors import ConfigError, InputError
from aemot_core.events import EVENT_DTYPE, make_events
from aemot_core.tracker import Tracker
from tests.core.helpers import H, W, assert_updates_equal, make_config, one_blob, run_chunks

F8 = np.dtype([("x", "f8"), ("y", "f8"), ("p", "f8"), ("t", "f8")])


def f8_events(x, y, p, t):
    ev = np.zeros(len(x), F8)
    ev["x"], ev["y"], ev["p"], ev["t"] = x, y, p, t
    return ev


def primed_tracker(**kw):
    """A tracker that has processed 10 good events (t = 0..900 µs)."""
    tr = Tracker(make_config(**kw), W, H)
    tr.process(make_events(np.arange(10) + 50, np.full(10, 60), np.ones(10), np.arange(10) * 100))
    return tr


BAD_BATCHES = {
    "x_out_of_range": (make_events([1, W, 3], [1, 2, 3], [1, 1, 1], [1000, 1001, 1002]),
                       r"event 11 \(row 1 of this batch\) is outside the 200x150 sensor.*x=.*200"),
    "y_out_of_range": (make_events([1, 2, 3], [1, 2, H + 7], [1, 1, 1], [1000, 1001, 1002]),
                       r"event 12 \(row 2 of this batch\) is outside"),
    "x_negative": (np.array([(-1, 5, 1, 1000)], dtype=[("x", "i8"), ("y", "i8"), ("p", "i8"),
                                                        ("t", "i8")]),
                   r"event 10 \(row 0 of this batch\) is outside"),
    "x_not_on_pixel": (f8_events([1, 2.5], [1, 1], [1, 1], [1000, 1001]),
                       r"row 1 of this batch\) is outside .* or not on a pixel"),
    "t_backwards_in_batch": (make_events([1, 2, 3, 4], [1, 1, 1, 1], [1, 1, 1, 1],
                                         [1000, 1200, 1100, 1300]),
                             r"event 12 \(row 2 of this batch\) goes back in time: t=1100 µs after t=1200"),
    "t_backwards_across_batches": (make_events([1], [1], [1], [899]),
                                   r"event 10 \(row 0 of this batch\) goes back in time: t=899 µs after t=900"),
    "nan_x": (f8_events([1, np.nan], [1, 1], [1, 1], [1000, 1001]),
              r"event 11 \(row 1 of this batch\) has a non-finite value"),
    "inf_t": (f8_events([1, 2, 3], [1, 1, 1], [1, 1, 1], [1000, np.inf, 1002]),
              r"row 1 of this batch\) has a non-finite value"),
    "nan_p": (f8_events([1, 2], [1, 1], [np.nan, 1], [1000, 1001]),
              r"row 0 of this batch\) has a non-finite value"),
    "fractional_t": (f8_events([1, 2], [1, 1], [1, 1], [1000, 1000.5]),
                     r"event 11: timestamp .*1000.5.* not a whole number of microseconds"),
    "string_field": (np.zeros(2, [("x", "U4"), ("y", "u2"), ("p", "i1"), ("t", "i8")]),
                     r"field 'x' has non-numeric dtype"),
    "object_field": (np.zeros(2, [("x", "u2"), ("y", "u2"), ("p", "O"), ("t", "i8")]),
                     r"field 'p' has non-numeric dtype object"),
    "missing_field": (np.zeros(2, [("x", "u2"), ("y", "u2"), ("t", "i8")]),
                      r"events lack field 'p'.*got fields \['x', 'y', 't'\]"),
    "not_structured": (np.zeros((3, 4)), r"must be a numpy structured array"),
    "list": ([(1, 2, 1, 1000)], r"must be a numpy structured array.*got list"),
    "two_dimensional": (np.zeros((2, 2), EVENT_DTYPE), r"one-dimensional"),
}


@pytest.mark.parametrize("name", sorted(BAD_BATCHES))
def test_bad_batch_raises_input_error_and_leaves_state(name):
    """InputError with the problem and the first offending row; the tracker continues from
    where it was as if the bad batch had never been offered."""
    events, pattern = BAD_BATCHES[name]
    tr = primed_tracker(output={"record_assignments": True})
    before = (tr.events_processed, tr.t_us, tr.stats)
    with pytest.raises(InputError, match=pattern):
        tr.process(events)
    assert (tr.events_processed, tr.t_us, tr.stats) == before
    good = make_events([5, 6], [5, 6], [1, -1], [2000, 2001])
    ref = primed_tracker(output={"record_assignments": True})
    assert_updates_equal(tr.process(good), ref.process(good))
    assert tr.stats == ref.stats


@pytest.mark.parametrize("kind", ["float_1e30", "uint64_2_63"])
def test_timestamp_beyond_int64_is_named(kind):
    """A timestamp that does not fit int64 µs is reported as such, with its value and row."""
    tr = primed_tracker()
    if kind == "float_1e30":
        ev, value = f8_events([1, 2], [1, 1], [1, 1], [1000, 1e30]), "1e+30"
    else:
        ev = np.zeros(2, [("x", "u2"), ("y", "u2"), ("p", "i1"), ("t", "u8")])
        ev["t"] = [1000, 2 ** 63 + 5]
        value = str(2 ** 63 + 5)
    with pytest.raises(InputError, match=r"row 1 of this batch") as info:
        tr.process(ev)
    assert value in str(info.value)


def test_empty_batch_is_a_no_op():
    """An empty batch (a legal any-length batch) changes nothing, before or after events."""
    tr = Tracker(make_config(), W, H)
    upd = tr.process(np.zeros(0, EVENT_DTYPE))
    assert upd.n_events == 0 and upd.samples.shape[0] == 0 and tr.t_us is None
    tr = primed_tracker()
    stats = tr.stats
    upd = tr.process(np.zeros(0, F8))
    assert upd.n_events == 0 and tr.stats == stats and tr.t_us == 900


def _dirty(clean, rng):
    """``clean`` (as float64 fields) with bad rows inserted: NaN/inf, off-sensor, off-pixel,
    and late (time going back) events. Returns (dirty, is_bad, counts)."""
    n_bad = 200
    pos = np.sort(rng.integers(1, clean.shape[0], n_bad))
    kinds = rng.integers(0, 4, n_bad)
    rows = np.zeros(n_bad, F8)
    prev_t = clean["t"][pos - 1].astype(float)
    rows["t"] = prev_t
    rows["x"], rows["y"], rows["p"] = 100, 70, 1
    rows["x"][kinds == 0] = np.nan
    rows["t"][kinds == 0] = np.where(rng.random((kinds == 0).sum()) < 0.5, np.inf, prev_t[kinds == 0])
    rows["x"][kinds == 1] = W + rng.integers(0, 50, (kinds == 1).sum())
    rows["y"][kinds == 2] = 70.25
    rows["t"][kinds == 3] = prev_t[kinds == 3] - 1 - rng.integers(0, 500, (kinds == 3).sum())
    # keep only "late" rows that really are behind the stream so far
    base = np.zeros(clean.shape[0], F8)
    for f in "xypt":
        base[f] = clean[f]
    dirty = np.insert(base, pos, rows)
    is_bad = np.zeros(dirty.shape[0], bool)
    is_bad[pos + np.arange(n_bad)] = True
    counts = {"non_finite": int((kinds == 0).sum()), "out_of_range": int(((kinds == 1) | (kinds == 2)).sum()),
              "time_backwards": int((kinds == 3).sum())}
    return dirty, is_bad, counts


def test_drop_mode_equals_clean_stream():
    """on_invalid='drop': bad rows are removed and counted by category, assignments mark them
    -2, and every output equals the clean stream's, also when split into batches."""
    clean, _ = one_blob(duration_us=150_000, seed=8)
    rng = np.random.default_rng(3)
    dirty, is_bad, counts = _dirty(clean, rng)
    cfg = make_config(output={"record_assignments": True})
    ref_tr = Tracker(cfg, W, H)
    ref = ref_tr.process(clean)
    for cuts in ([], sorted(rng.integers(1, dirty.shape[0], 30).tolist())):
        tr = Tracker(cfg, W, H, on_invalid="drop")
        upd = run_chunks(tr, dirty, cuts)
        assert upd.n_events == dirty.shape[0]
        np.testing.assert_array_equal(upd.assignments[is_bad], -2)
        np.testing.assert_array_equal(upd.assignments[~is_bad], ref.assignments)
        upd.assignments = upd.assignments[~is_bad]
        assert_updates_equal(upd, ref)
        st = tr.stats
        assert st["dropped_by_category"] == counts
        assert st["dropped"] == is_bad.sum()
        assert st["events"] == clean.shape[0] and st["events_input"] == dirty.shape[0]
        assert tr.t_us == ref_tr.t_us


def test_drop_mode_all_bad_batch():
    """A batch that is entirely bad is dropped whole, counted, and changes nothing else."""
    tr = primed_tracker()
    tr.on_invalid = "drop"
    stats = tr.stats
    upd = tr.process(f8_events([np.nan, W + 1, 3], [1, 1, 1], [1, 1, 1], [1000, 1001, 5]))
    assert upd.n_events == 3 and upd.samples.shape[0] == 0
    assert tr.stats["dropped"] == 3 and tr.stats["events"] == stats["events"]
    assert tr.t_us == 900


def test_field_dtypes_aliases_and_polarity_encodings_are_equivalent():
    """int64 / float64 / uint16 fields, field aliases (polarity, timestamp), {0,1} polarity and
    a non-contiguous view all give the same result as EVENT_DTYPE."""
    ev, _ = one_blob(duration_us=60_000, seed=9)
    ref = Tracker(make_config(), W, H).process(ev)
    variants = []
    for dt in ([("x", "i8"), ("y", "i8"), ("p", "i8"), ("t", "i8")],
               [("t", "f8"), ("p", "f4"), ("y", "f8"), ("x", "f8")],
               [("x", "u2"), ("y", "u2"), ("polarity", "u1"), ("timestamp", "i8")]):
        v = np.zeros(ev.shape[0], dt)
        names = v.dtype.names
        v[names[[n[0] for n in names].index("x")]] = ev["x"]
        v["y"] = ev["y"]
        pname = "polarity" if "polarity" in names else "p"
        v[pname] = (ev["p"] > 0) if pname == "polarity" else ev["p"]   # {0,1} encoding
        v["timestamp" if "timestamp" in names else "t"] = ev["t"]
        variants.append(v)
    wide = np.zeros(ev.shape[0] * 2, EVENT_DTYPE)
    wide[::2] = ev
    variants.append(wide[::2])
    for v in variants:
        assert_updates_equal(Tracker(make_config(), W, H).process(v), ref)


@pytest.mark.parametrize("seed", range(4))
def test_random_garbage_never_crashes(seed):
    """Fuzz: random values of random dtypes. Raise mode gives InputError or a result; drop mode
    always a result, with consistent counters and finite track states."""
    rng = np.random.default_rng(seed)
    drop = Tracker(make_config(), W, H, on_invalid="drop")
    strict = Tracker(make_config(), W, H)
    t = 0
    for _ in range(30):
        n = int(rng.integers(0, 400))
        kind = rng.choice(["i8", "f8", "u2", "i4"])
        ev = np.zeros(n, [("x", kind), ("y", kind), ("p", "f8" if kind == "f8" else "i8"),
                          ("t", "f8" if kind == "f8" else "i8")])
        lo = 0 if kind == "u2" else -5
        ev["x"] = rng.integers(lo, W + 5, n)
        ev["y"] = rng.integers(lo, H + 5, n)
        ev["p"] = rng.integers(-1, 2, n)
        ev["t"] = t + np.sort(rng.integers(0, 20_000, n)) - (rng.random(n) < 0.05) * 30_000
        if kind == "f8" and n:
            ev["x"][rng.random(n) < 0.03] = np.nan
        t += 20_000
        drop.process(ev)
        try:
            strict.process(ev)
        except InputError:
            pass
    st = drop.stats
    assert st["events"] + st["dropped"] == st["events_input"]
    snap = drop.snapshot()
    for f in ("x", "y", "lambda1", "lambda2", "var_x", "var_y"):
        assert np.isfinite(snap[f]).all()


@pytest.mark.parametrize("kwargs,pattern", [
    ({"config": {"filter": {}}}, "config must be an AemotConfig"),
    ({"width": 0}, "sensor size must be positive integers"),
    ({"height": 70_000}, "sensor size"),
    ({"width": 200.0}, "sensor size"),
    ({"on_invalid": "ignore"}, "on_invalid must be 'raise' or 'drop'"),
])
def test_tracker_constructor_rejects_bad_arguments(kwargs, pattern):
    args = {"config": AemotConfig(), "width": W, "height": H}
    args.update(kwargs)
    with pytest.raises(ConfigError, match=pattern):
        Tracker(**args)


def test_fractional_timestamps_are_dropped_and_counted_in_drop_mode():
    """A float t with a fraction is no whole µs: raise names it, drop mode drops and counts it."""
    from aemot_core.validate import DropCounts, check_events

    ev = np.zeros(4, [("x", "i4"), ("y", "i4"), ("p", "i1"), ("t", "f8")])
    ev["t"] = [10.0, 20.5, 30.0, 40.0]
    drops = DropCounts()
    cols = check_events(ev, 50, 50, None, "drop", drops)
    assert cols.t.tolist() == [10, 30, 40]
    assert drops.total() == 1
    with pytest.raises(InputError, match="not a whole number"):
        check_events(ev, 50, 50, None, "raise", DropCounts())
