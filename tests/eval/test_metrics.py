"""Metric correctness on hand-made cases (numbers computed by hand in the comments)."""

from __future__ import annotations

import numpy as np
import pytest

from aemot_core.evaluate import EvalSettings, evaluate, hota
from tests.eval.conftest import ALL, tiny_scene, track, two_objects


def _cat(*parts):
    return np.concatenate(parts)


def test_perfect_tracks():
    res = evaluate(two_objects(), _cat(track(7, ALL, 20.0, 20.0), track(8, ALL, 60.0, 40.0)))
    p = res["paper"]
    assert res["counts"]["samples"] == 10                 # 50 ms / 5 ms
    assert p["labelled"]["mean"] == 2.0
    assert p["precision"]["mean"] == 1.0 and p["precision"]["std"] == 0.0
    assert p["recall"]["mean"] == 1.0 and p["true_tracks"]["mean"] == 2.0
    assert p["false_tracks"]["mean"] == 0.0
    m = res["mot"]
    assert m["mota"] == 1.0 and m["idf1"] == 1.0 and m["num_switches"] == 0
    assert m["motp"] == pytest.approx(0.0)
    assert res["hota"]["hota"] == pytest.approx(1.0)
    # first event at 0.5 ms, next track row at 1 ms
    assert res["latency"]["acquired"] == 2 and res["latency"]["max_ms"] == pytest.approx(0.5)


def test_spurious_track_drops_precision_by_hand():
    # 2 true + 1 false at every sample: precision 2/3, recall 1; MOTA = 1 - 10 FP / 20 GT
    tr = _cat(track(7, ALL, 20.0, 20.0), track(8, ALL, 60.0, 40.0), track(9, ALL, 90.0, 5.0))
    res = evaluate(two_objects(), tr)
    p = res["paper"]
    assert p["precision"]["mean"] == pytest.approx(2 / 3)
    assert p["precision"]["std"] == pytest.approx(0.0)
    assert p["recall"]["mean"] == 1.0
    assert p["false_tracks"]["mean"] == 1.0
    assert res["mot"]["mota"] == pytest.approx(0.5)
    assert res["mot"]["num_false_positives"] == 10


def test_spurious_track_half_the_time():
    # the false track lives 0..24 ms: samples 5, 10, 15, 20, 25 ms (last row 1 ms old) see it
    # -> precision (5 * 2/3 + 5 * 1) / 10 = 0.8333, std = 1/6
    tr = _cat(track(7, ALL, 20.0, 20.0), track(8, ALL, 60.0, 40.0),
              track(9, range(25), 90.0, 5.0))
    p = evaluate(two_objects(), tr)["paper"]
    assert p["precision"]["mean"] == pytest.approx(5 / 6)
    assert p["precision"]["std"] == pytest.approx(1 / 6)
    assert p["false_tracks"]["mean"] == pytest.approx(0.5)


def test_identity_change_is_one_switch():
    scene = tiny_scene({1: {"x": 20.0, "y": 20.0}})
    tr = _cat(track(7, range(23), 20.0, 20.0), track(8, range(23, 51), 20.0, 20.0))
    res = evaluate(scene, tr)
    assert res["mot"]["num_switches"] == 1
    assert res["paper"]["precision"]["mean"] == 1.0 and res["paper"]["recall"]["mean"] == 1.0
    assert res["mot"]["idf1"] < 1.0


def test_identity_swap_between_two_objects():
    # tracks 1 and 2 exchange objects after 25 ms: each object changes hypothesis once
    a, b = (20.0, 20.0), (60.0, 40.0)
    t1 = track(1, ALL, lambda k: a[0] if k <= 25 else b[0], lambda k: a[1] if k <= 25 else b[1])
    t2 = track(2, ALL, lambda k: b[0] if k <= 25 else a[0], lambda k: b[1] if k <= 25 else a[1])
    res = evaluate(two_objects(), _cat(t1, t2))
    assert res["mot"]["num_switches"] == 2
    assert res["paper"]["precision"]["mean"] == 1.0   # the paper metric is identity-blind
    assert res["hota"]["assa"] < 0.8


def test_candidates_do_not_count():
    tr = _cat(track(7, ALL, 20.0, 20.0), track(8, ALL, 60.0, 40.0),
              track(9, ALL, 90.0, 5.0, status="candidate"))
    assert evaluate(two_objects(), tr)["paper"]["precision"]["mean"] == 1.0


@pytest.mark.parametrize("a, offset, matched", [(2.0, 9.0, True), (2.0, 11.0, False),
                                                (8.0, 15.0, True), (8.0, 17.0, False)])
def test_gate_is_max_of_10px_and_2a(a, offset, matched):
    scene = tiny_scene({1: {"x": 30.0, "y": 30.0, "a": a}})
    p = evaluate(scene, track(5, ALL, 30.0 + offset, 30.0))["paper"]
    assert p["recall"]["mean"] == (1.0 if matched else 0.0)
    assert p["precision"]["mean"] == (1.0 if matched else 0.0)


def test_one_to_one_matching_duplicate_is_false():
    scene = tiny_scene({1: {"x": 30.0, "y": 30.0}})
    tr = _cat(track(5, ALL, 30.5, 30.0), track(6, ALL, 29.0, 30.0))
    p = evaluate(scene, tr)["paper"]
    assert p["true_tracks"]["mean"] == 1.0 and p["false_tracks"]["mean"] == 1.0


def test_object_without_events_is_not_labelled():
    # object 2 is visible but silent from 20 ms on: labelled 2 for samples 5..20, then 1
    scene = tiny_scene({1: {"x": 20.0, "y": 20.0},
                        2: {"x": 60.0, "y": 40.0, "emit": lambda k: k < 20}})
    tr = _cat(track(7, ALL, 20.0, 20.0), track(8, ALL, 60.0, 40.0))
    res = evaluate(scene, tr)
    p = res["paper"]
    assert p["labelled"]["mean"] == pytest.approx((4 * 2 + 6 * 1) / 10)
    assert p["recall"]["mean"] == 1.0
    assert p["precision"]["mean"] == 1.0            # the track on the silent object is ignored
    assert p["ignored_tracks"]["mean"] == pytest.approx(0.6)
    strict = evaluate(scene, tr, EvalSettings(unlabelled_tracks="false"))["paper"]
    assert strict["precision"]["mean"] == pytest.approx((4 * 1 + 6 * 0.5) / 10)


def test_stale_track_rows_are_not_used():
    scene = tiny_scene({1: {"x": 20.0, "y": 20.0}})
    p = evaluate(scene, track(7, range(21), 20.0, 20.0))["paper"]   # deleted after 20 ms
    assert p["recall"]["mean"] == pytest.approx(4 / 10)
    assert p["precision"]["n"] == 4                  # undefined (no tracks) at 25..50 ms


def test_latency():
    # events from 0 ms; candidate 0..11 ms, valid from 12 ms -> 12 ms
    scene = tiny_scene({1: {"x": 20.0, "y": 20.0}})
    tr = _cat(track(7, range(12), 20.0, 20.0, status="candidate"),
              track(7, range(12, 51), 20.0, 20.0))
    lat = evaluate(scene, tr)["latency"]
    assert lat["acquired"] == 1 and lat["mean_ms"] == pytest.approx(12.0 - 0.5)


def test_latency_clock_starts_when_the_centre_is_in():
    # entering object: events from 0 ms, centre in the frame at the 10 ms sample (so it entered
    # after 9 ms); first event after 9 ms is at 9.5 ms, track valid at 14 ms -> 4.5 ms
    scene = tiny_scene({1: {"x": 20.0, "y": 20.0, "visible": lambda k: k >= 10}})
    lat = evaluate(scene, track(7, range(14, 51), 20.0, 20.0))["latency"]
    assert lat["mean_ms"] == pytest.approx(4.5)


def test_hota_hand_case():
    # one object, one track, similarity 1 in 2 frames and 0.5 in 2 frames:
    # alpha <= 0.5 -> everything matched (A = 1, DetA = 1); alpha > 0.5 -> half the frames
    # (DetA = 2 / (2 + 2 + 2) = 1/3, AssA = 2/(4 + 4 - 2) = 1/3)
    f = [(np.array([1]), np.array([1]), np.array([[s]])) for s in (1.0, 1.0, 0.5, 0.5)]
    h = hota(f)
    alphas = np.arange(0.05, 0.99, 0.05)
    per = np.where(alphas <= 0.5 + 1e-9, 1.0, 1 / 3)
    assert h["hota"] == pytest.approx(float(per.mean()))
    assert h["deta"] == pytest.approx(float(per.mean()))
