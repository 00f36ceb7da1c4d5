"""Slow checks: the swarm preset at full size (budget and realism of the event-rate split)."""

from __future__ import annotations

import time

import pytest

from aemot_core.sim import preset_spec, simulate


@pytest.mark.slow
def test_swarm_3s_budget_and_split():
    t0 = time.perf_counter()
    sc = simulate(preset_spec("swarm", {"duration_s": 3.0}), seed=1)
    wall = time.perf_counter() - t0
    assert wall < 60.0, f"swarm 3 s took {wall:.1f} s"
    split = sc.meta["event_rate_split"]
    assert 0.8 < split["total_me_per_s"] < 1.25          # the paper: ~1 Me/s
    assert 0.35 < split["object_fraction"] < 0.65
    assert 0.25 < split["foliage_fraction"] < 0.55
    assert 0.05 < split["shot_noise_fraction"] + split["hot_pixel_fraction"] < 0.2
    vis = sc.meta["visible_objects"]
    assert 70 < vis["mean"] < 90 and vis["min"] > 50 and vis["max"] < 120  # paper: 70-110
