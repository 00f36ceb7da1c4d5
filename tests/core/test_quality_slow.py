"""Slow quality checks over many seeds (``pytest -m slow``): rates, not single runs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aemot_core.outputs import TrackStatus
from aemot_core.tracker import Tracker
from tests.core.helpers import H, W, make_config, one_blob
from tests.core.test_behaviour import _crossing, _first_valid_track

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("form", ["inverse", "inverse_squared"])
def test_fast_crossing_identity_rate(form):
    """1200 px/s X crossings (120°): identities kept in at least 9 of 12 seeds."""
    kept = 0
    for seed in range(12):
        try:
            before, after = _crossing(1200.0, math.pi / 6, seed, form)
        except AssertionError:      # no valid track on a blob at the reference times
            continue
        kept += before[0] != before[1] and after == before
    assert kept >= 9


@pytest.mark.parametrize("form,a,b", [("inverse", 2.0, 1.5), ("inverse_squared", 3.0, 1.5)])
def test_single_blob_accuracy_over_seeds(form, a, b):
    """Over 10 seeds: median position error < 0.4 px and, over the last 100 ms, λ within 15 %
    in every seed. (Orientation is unobservable while λ1 ≈ λ2, so from the isotropic
    lambda_init the shape of an elongated blob can take ~150 ms to converge: seed 6 with
    a = 3 has λ2 26 % high over 50-250 ms.)"""
    cfg = make_config(validation={"mode": "rule"}, association={"mahalanobis_form": form})
    for seed in range(10):
        ev, blob = one_blob(duration_us=250_000, seed=seed, a=a, b=b, theta=math.atan2(60, 300))
        trk = _first_valid_track(Tracker(cfg, W, H).process(ev))
        bx, by = blob.position(trk["t_us"])
        assert np.median(np.hypot(trk["x"] - bx, trk["y"] - by)) < 0.4, seed
        late = trk[trk["t_us"] > 150_000]
        assert np.median(late["lambda1"]) == pytest.approx(math.sqrt(a * a + 1 / 12), rel=0.15)
        assert np.median(late["lambda2"]) == pytest.approx(math.sqrt(b * b + 1 / 12), rel=0.15)
        assert np.all(late["status"] == TrackStatus.VALID)
