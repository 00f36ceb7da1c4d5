"""The input filters for real sensors (``input_filter``: refractory period, hot pixels)."""

from __future__ import annotations

import numpy as np
import pytest

from aemot_core.config import load_config
from aemot_core.events import EVENT_DTYPE
from aemot_core.outputs import TrackStatus
from aemot_core.prefilter import HOT_BLOCK_US
from aemot_core.runner import run_offline
from aemot_core.synthetic import Blob, scene
from aemot_core.tracker import Tracker

W, H = 128, 96


def _events(x, y, t, p=None):
    ev = np.zeros(len(t), EVENT_DTYPE)
    ev["x"], ev["y"], ev["t"] = x, y, t
    ev["p"] = 1 if p is None else p
    return ev


def _tracker(**flt):
    cfg = load_config(overrides={"input_filter": flt, "validation": {"mode": "rule"},
                                 "output": {"record_assignments": True}})
    return Tracker(cfg, W, H)


def test_refractory_keeps_one_event_per_period_per_pixel():
    # pixel (5, 5) every 100 µs, pixel (6, 5) every 1000 µs; period 500 µs
    t1 = np.arange(0, 10_000, 100)
    t2 = np.arange(0, 10_000, 1000)
    ev = np.sort(np.concatenate([_events(5, 5, t1), _events(6, 5, t2)]), order="t")
    tr = _tracker(refractory_us=500)
    upd = tr.process(ev)
    kept = upd.assignments != -2
    k1 = ev["t"][kept & (ev["x"] == 5)]
    assert np.array_equal(k1, np.arange(0, 10_000, 500))
    assert kept[ev["x"] == 6].all()
    assert tr.stats["filtered"]["refractory"] == len(t1) - 20
    assert tr.stats["events"] == int(kept.sum())


def test_filters_do_not_depend_on_batching():
    rng = np.random.default_rng(1)
    n = 20_000
    ev = _events(rng.integers(0, 8, n), rng.integers(0, 8, n), np.sort(rng.integers(0, 900_000, n)))
    hot = _events(3, 3, np.arange(0, 900_000, 500))
    ev = np.sort(np.concatenate([ev, hot]), order="t")
    whole = _tracker(refractory_us=300, hot_pixel_rate_hz=1000)
    a = whole.process(ev).assignments
    cut = _tracker(refractory_us=300, hot_pixel_rate_hz=1000)
    parts = [cut.process(ev[i:i + 777]).assignments for i in range(0, len(ev), 777)]
    assert np.array_equal(a, np.concatenate(parts))
    assert whole.stats["filtered"] == cut.stats["filtered"]


def test_hot_pixel_is_dropped_after_one_block_and_released_when_it_calms():
    # a 2 kHz pixel for 1 s, then 10 Hz; a second pixel at 50 Hz all along (never hot)
    hot = np.concatenate([np.arange(0, 1_000_000, 500), np.arange(1_000_000, 2_000_000, 100_000)])
    calm = np.arange(0, 2_000_000, 20_000)
    ev = np.sort(np.concatenate([_events(10, 10, hot), _events(20, 20, calm)]), order="t")
    tr = _tracker(hot_pixel_rate_hz=1000)
    kept = tr.process(ev).assignments != -2
    hk = ev["t"][kept & (ev["x"] == 10)]
    # the first block passes, then nothing until the pixel calms down
    assert hk[(hk > HOT_BLOCK_US + 1000) & (hk < 1_000_000)].size == 0
    assert hk[hk < HOT_BLOCK_US].size >= 0.9 * HOT_BLOCK_US / 500
    assert hk[hk >= 1_000_000 + 2 * HOT_BLOCK_US].size >= 5
    assert kept[ev["x"] == 20].all()


def test_moving_object_passes_the_filters():
    """A bee-like blob at 300 px/s is tracked the same way with the real-sensor filters on."""
    ev, _ = scene([Blob(x0=10, y0=40, vx=300, vy=20, a=2.0, b=1.5, rate_hz=20_000,
                        t_end_us=300_000)], 2000, 300_000, W, H, seed=2)

    def valid_rows(**flt):
        cfg = load_config(overrides={"input_filter": flt, "validation": {"mode": "rule"}})
        rows = []
        run_offline(Tracker(cfg, W, H), [ev], verdict_delay_events=1000,
                    on_updates=lambda u: rows.append(u.samples[u.samples["status"] == TrackStatus.VALID]))
        return np.concatenate(rows)

    plain = valid_rows()
    filtered = valid_rows(refractory_us=200, hot_pixel_rate_hz=500)
    assert len(plain) > 150
    assert len(filtered) >= 0.9 * len(plain)
    assert len(np.unique(filtered["track_id"])) == 1


@pytest.mark.parametrize("key, value", [("refractory_us", -1), ("hot_pixel_rate_hz", -5.0)])
def test_negative_settings_are_refused(key, value):
    from aemot_core.config import ConfigError
    with pytest.raises((ConfigError, ValueError)):
        load_config(overrides={"input_filter": {key: value}})
