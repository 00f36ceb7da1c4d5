"""Memory is fixed at construction: nothing grows with the stream; max_tracks is a hard bound."""

from __future__ import annotations

import numpy as np
import pytest

from aemot_core.synthetic import swarm
from aemot_core.tracker import Tracker
from tests.core.helpers import H, W, make_config


def _arrays(obj, prefix="tr"):
    """Every ndarray reachable from the tracker's attributes (incl. NamedTuples of arrays)."""
    out = {}
    items = vars(obj).items() if hasattr(obj, "__dict__") else []
    for name, val in items:
        if isinstance(val, np.ndarray):
            out[f"{prefix}.{name}"] = val
        elif isinstance(val, tuple) and hasattr(val, "_fields"):
            for f in val._fields:
                a = getattr(val, f)
                if isinstance(a, np.ndarray):
                    out[f"{prefix}.{name}.{f}"] = a
    return out


@pytest.fixture(scope="module")
def long_stream():
    ev, _, _ = swarm(n_blobs=12, width=W, height=H, duration_us=1_500_000, noise_hz=40_000.0,
                     rate_hz=8_000.0, seed=4)
    return ev


def test_arrays_do_not_grow(long_stream):
    """After 1.5 s of swarm + noise (~200 k events, in chunks): the same array objects, with
    the same shapes and sizes, as right after construction; and the same total."""
    tr = Tracker(make_config(), W, H)
    before = {k: (id(a), a.shape, a.nbytes) for k, a in _arrays(tr).items()}
    assert len(before) >= 15 and any(".ti" in k for k in before)
    total_before = sum(v[2] for v in before.values())
    for k in range(0, long_stream.shape[0], 7919):
        tr.process(long_stream[k:k + 7919])
    after = {k: (id(a), a.shape, a.nbytes) for k, a in _arrays(tr).items()}
    assert after == before
    assert sum(v[2] for v in after.values()) == total_before
    st = tr.stats
    assert st["events"] == long_stream.shape[0]
    assert st["created"] > 20 and st["deleted"] > 10, "slots must have been recycled"


@pytest.mark.parametrize("max_tracks", [1, 4])
def test_track_bank_respects_max_tracks(long_stream, max_tracks):
    """Never more than detector.max_tracks live tracks (valid + candidates), in every sample
    tick, and the bank has exactly that capacity; freed slots are reused with new ids."""
    # refresh "off": with the REF global clock refresh a lone track whose blob is gone is kept
    # alive by the noise (see test_behaviour), and slots would never be freed here
    cfg = make_config(detector={"max_tracks": max_tracks}, validation={"mode": "rule"},
                      association={"nearest_clock_refresh": "off"})
    tr = Tracker(cfg, W, H)
    assert tr._bank.status.shape[0] == max_tracks
    worst = 0
    for k in range(0, long_stream.shape[0], 20_000):
        upd = tr.process(long_stream[k:k + 20_000])
        if upd.samples.shape[0]:
            _, per_tick = np.unique(upd.samples["t_us"], return_counts=True)
            worst = max(worst, int(per_tick.max()))
        st = tr.stats
        assert st["live_valid"] + st["live_candidates"] <= max_tracks
        assert tr.snapshot().shape[0] <= max_tracks
    assert worst == max_tracks, "the bound must have been reached"
    st = tr.stats
    assert st["created"] > max_tracks          # slots were freed and reused
    assert st["created"] - st["deleted"] == st["live_valid"] + st["live_candidates"]
