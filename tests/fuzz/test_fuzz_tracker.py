"""Fuzzing the core input validation (aemot_core.validate.check_events, Tracker.process):
random structured arrays of any numeric dtype with NaN/inf, out-of-range coordinates,
timestamps going back or jumping by hours, huge values.

* ``on_invalid="raise"``: only InputError, and the tracker stays usable;
* ``on_invalid="drop"``: never raises, dropped + accepted == input length, later valid events
  still process and the tracker state stays finite.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from aemot_core.errors import InputError
from aemot_core.events import EVENT_DTYPE, make_events
from aemot_core.tracker import Tracker
from aemot_core.validate import DropCounts, check_events

W, H = 64, 48
pytestmark = pytest.mark.timeout(180)
SET = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])

NUMERIC = ["i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8", "f4", "f8", "<f2", ">i4", ">f8", "?"]
HOUR_US = 3_600_000_000


def _cast(v: float, dt: np.dtype) -> float:
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.asarray(v).astype(dt))


def column(dtype: str, n: int):
    dt = np.dtype(dtype)
    if dt.kind == "f":
        elems = st.one_of(st.floats(-2.0, 100.0, width=8 * dt.itemsize if dt.itemsize > 2 else 16),
                          st.sampled_from([np.nan, np.inf, -np.inf, 1e30, -1e30, 2.0 ** 63]))
        elems = elems.map(lambda v: _cast(v, dt))
        return hnp.arrays(dt, n, elements=elems)
    if dt.kind == "b":
        return hnp.arrays(dt, n)
    info = np.iinfo(dt)
    small = st.integers(max(info.min, -3), min(info.max, 100))
    return hnp.arrays(dt, n, elements=st.one_of(small, small, st.integers(info.min, info.max)))


@st.composite
def event_arrays(draw, max_n=40):
    """Structured arrays with fields x, y, p, t (random names among the aliases, random
    dtypes and order), values mostly near the sensor, sometimes wild."""
    n = draw(st.integers(0, max_n))
    names = {"x": "x", "y": "y", "p": draw(st.sampled_from(["p", "polarity", "pol"])),
             "t": draw(st.sampled_from(["t", "t_us", "ts", "timestamp"]))}
    order = draw(st.permutations(["x", "y", "p", "t"]))
    # float16 t is covered by its own test below
    dtypes = {k: draw(st.sampled_from(NUMERIC if k != "t" else [d for d in NUMERIC if d != "<f2"]))
              for k in order}
    cols = {k: draw(column(dtypes[k], n)) for k in order}
    if dtypes["t"][-1] in "1248" and np.dtype(dtypes["t"]).kind in "iu" and draw(st.booleans()):
        # realistic time: mostly increasing, with steps back and jumps of hours
        steps = draw(hnp.arrays(np.int64, n, elements=st.one_of(
            st.integers(0, 1000), st.integers(-5000, 0), st.just(HOUR_US), st.just(-HOUR_US))))
        t = np.cumsum(steps) + draw(st.integers(0, 10 ** 12))
        info = np.iinfo(np.dtype(dtypes["t"]))
        cols["t"] = np.clip(t, info.min, info.max).astype(dtypes["t"])
    dt = np.dtype([(names[k], dtypes[k]) for k in order])
    ev = np.zeros(n, dt)
    for k in order:
        ev[names[k]] = cols[k]
    return ev


def valid_events(n: int, t0: int, rng: np.random.Generator) -> np.ndarray:
    """n clean events from t0 on (a small moving blob plus noise)."""
    t = t0 + np.cumsum(rng.integers(1, 50, n))
    x = np.clip(20 + (np.arange(n) // 50) + rng.integers(-2, 3, n), 0, W - 1)
    y = np.clip(20 + rng.integers(-2, 3, n), 0, H - 1)
    return make_events(x, y, rng.integers(0, 2, n), t)


def assert_columns_ok(cols, last_t):
    assert cols.x.dtype == np.int32 and cols.y.dtype == np.int32
    assert cols.p.dtype == np.int8 and cols.t.dtype == np.int64
    if cols.t.size:
        assert ((cols.x >= 0) & (cols.x < W) & (cols.y >= 0) & (cols.y < H)).all()
        assert set(np.unique(cols.p).tolist()) <= {-1, 1}
        assert (np.diff(cols.t) >= 0).all()
        if last_t is not None:
            assert cols.t[0] >= last_t


# ---------------------------------------------------------------- check_events

@settings(max_examples=200, **SET)
@given(ev=event_arrays(), last_t=st.one_of(st.none(), st.integers(-10 ** 12, 10 ** 13)))
def test_check_events_raise_only_input_error(ev, last_t):
    try:
        cols = check_events(ev, W, H, last_t, "raise")
    except InputError as e:
        assert "event" in str(e) or "timestamp" in str(e), e
        return
    assert cols.keep is None and cols.t.shape[0] == ev.shape[0]
    assert_columns_ok(cols, last_t)


@settings(max_examples=200, **SET)
@given(ev=event_arrays(), last_t=st.one_of(st.none(), st.integers(-10 ** 12, 10 ** 13)))
def test_check_events_drop_never_raises(ev, last_t):
    drops = DropCounts()
    cols = check_events(ev, W, H, last_t, "drop", drops)
    assert cols.t.shape[0] + drops.total() == ev.shape[0]
    if cols.keep is not None:
        assert int(cols.keep.sum()) == cols.t.shape[0]
    assert_columns_ok(cols, last_t)


@settings(max_examples=30, **SET)
@given(bad=st.one_of(
    st.just(None), st.integers(), st.lists(st.integers(), max_size=5),
    st.just(np.zeros(5)), st.just(np.zeros((2, 3), EVENT_DTYPE)),
    st.just(np.zeros(3, [("x", "i4"), ("y", "i4"), ("t", "i8")])),            # no p
    st.just(np.zeros(3, [("x", "U3"), ("y", "i4"), ("p", "i1"), ("t", "i8")])),
    st.just(np.zeros(3, [("x", "O"), ("y", "i4"), ("p", "i1"), ("t", "i8")])),
    st.just(np.zeros(3, [("x", "c16"), ("y", "i4"), ("p", "i1"), ("t", "i8")])),
    st.just(np.zeros(3, [("x", "i4"), ("y", "i4"), ("p", "i1"), ("t", "M8[us]")])),
), policy=st.sampled_from(["raise", "drop"]))
def test_check_events_wrong_shapes_and_dtypes(bad, policy):
    with pytest.raises(InputError):
        check_events(bad, W, H, None, policy, DropCounts())


@pytest.mark.parametrize("policy", ["raise", "drop"])
@pytest.mark.parametrize("field", ["x", "t"])
def test_check_events_subarray_field(field, policy):
    dt = [(f, "i8", (2,)) if f == field else (f, "i8") for f in "xypt"]
    with pytest.raises(InputError):
        check_events(np.zeros(3, dt), W, H, None, policy, DropCounts())


@pytest.mark.parametrize("policy", ["raise", "drop"])
@pytest.mark.parametrize("n", [0, 3])
def test_check_events_float16_t(n, policy):
    import warnings
    ev = np.zeros(n, [("x", "i2"), ("y", "i2"), ("p", "i1"), ("t", "<f2")])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cols = check_events(ev, W, H, None, policy, DropCounts())
    assert cols.t.shape[0] == n


# ---------------------------------------------------------------- Tracker.process

_TRACKERS: dict[str, Tracker] = {}


def fresh_tracker(on_invalid: str) -> Tracker:
    return Tracker(width=W, height=H, on_invalid=on_invalid)


def assert_finite_state(tr: Tracker):
    snap = tr.snapshot()
    for f in ("x", "y", "lambda1", "lambda2"):
        assert np.isfinite(snap[f]).all(), (f, snap[f])


@settings(max_examples=30, **SET)
@given(batches=st.lists(event_arrays(max_n=60), min_size=1, max_size=3),
       seed=st.integers(0, 2 ** 32 - 1))
def test_tracker_drop_mode(batches, seed):
    rng = np.random.default_rng(seed)
    tr = fresh_tracker("drop")
    t0 = 0
    total = 0
    for ev in batches:
        good = valid_events(200, t0, rng)
        tr.process(good)
        tr.process(ev)
        total += good.shape[0] + ev.shape[0]
        st_ = tr.stats
        assert st_["events"] + st_["dropped"] == st_["events_input"] == total, st_
        assert_finite_state(tr)
        t0 = max(tr.t_us or 0, 0) + 1
    # valid events after the garbage are all accepted and processed
    before = tr.stats
    after_good = valid_events(300, t0, rng)
    upd = tr.process(after_good)
    st_ = tr.stats
    assert upd.n_events == 300
    assert st_["dropped"] == before["dropped"]
    assert st_["events"] == before["events"] + 300
    assert_finite_state(tr)


@settings(max_examples=30, **SET)
@given(ev=event_arrays(max_n=60), seed=st.integers(0, 2 ** 32 - 1))
def test_tracker_raise_mode(ev, seed):
    rng = np.random.default_rng(seed)
    tr = fresh_tracker("raise")
    tr.process(valid_events(200, 0, rng))
    before = tr.stats
    try:
        tr.process(ev)
    except InputError:
        assert tr.stats["events"] == before["events"], "a rejected batch was partly processed"
    assert_finite_state(tr)
    t0 = max(tr.t_us or 0, 0) + 1
    tr.process(valid_events(200, t0, rng))
    assert_finite_state(tr)


@settings(max_examples=20, **SET)
@given(jump=st.sampled_from([HOUR_US, 24 * HOUR_US, 10 ** 15, 2 ** 62 - 10 ** 9]),
       seed=st.integers(0, 2 ** 32 - 1))
def test_time_jump_forward(jump, seed):
    """A jump of hours (or to near the end of int64 µs) is legal and keeps the state finite."""
    rng = np.random.default_rng(seed)
    tr = fresh_tracker("raise")
    tr.process(valid_events(400, 0, rng))
    tr.process(valid_events(400, int(tr.t_us) + jump, rng))
    assert_finite_state(tr)
    assert tr.stats["events"] == 800


@settings(max_examples=20, **SET)
@given(new_w=st.integers(W + 1, 4 * W), new_h=st.integers(H + 1, 4 * H),
       policy=st.sampled_from(["raise", "drop"]), seed=st.integers(0, 2 ** 32 - 1))
def test_sensor_size_change_mid_stream(new_w, new_h, policy, seed):
    """Events of a bigger sensor after a valid start: InputError naming the sensor size
    (raise) or counted as out_of_range (drop)."""
    rng = np.random.default_rng(seed)
    tr = fresh_tracker(policy)
    tr.process(valid_events(200, 0, rng))
    n = 50
    t = int(tr.t_us) + 1 + np.arange(n)
    big = make_events(rng.integers(0, new_w, n), rng.integers(0, new_h, n), np.ones(n), t)
    big["x"][0], big["y"][0] = new_w - 1, new_h - 1       # at least one outside
    outside = int(((big["x"] >= W) | (big["y"] >= H)).sum())
    if policy == "raise":
        with pytest.raises(InputError, match=f"{W}x{H} sensor"):
            tr.process(big)
        assert tr.stats["events"] == 200
    else:
        tr.process(big)
        assert tr.stats["dropped_by_category"]["out_of_range"] == outside
        assert tr.stats["events"] == 200 + n - outside
    assert_finite_state(tr)
