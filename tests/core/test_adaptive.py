"""The scale- and rate-adaptive defaults on the cases that broke the bee-tuned tracker (#13).

Each case is a seeded synthetic stream (:mod:`aemot_core.synthetic`) with the default
configuration, validated by the without-classifier rule or by an always-positive classifier:

* a 2 px point source drifting at 5 px/s and emitting 30 events/s (a star on an EVK4) in
  20 k events/s of background noise is tracked for most of its life (for its whole life by one
  track: not yet, a strict xfail says why);
* a 30 px blob moving at 10,000 px/s (2 M events/s, leading and trailing edges of opposite
  polarity 18 px apart) is one track with one identity;
* a 40 px car-like object with separated ON/OFF edges at 80 px/s is one track;
* a hot pixel firing at 1 kHz is never valid, with the rule or with a classifier that accepts
  everything;
* v1 (the ``v1`` preset) fails the first three, which is why they are tests.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from aemot_core.config import load_config
from aemot_core.events import EVENT_DTYPE
from aemot_core.outputs import TrackStatus
from aemot_core.runner import run_offline
from aemot_core.synthetic import Blob, scene
from aemot_core.tracker import Tracker


def _hot_pixel(x, y, rate_hz, duration_us, seed):
    rng = np.random.default_rng(seed)
    n = rng.poisson(rate_hz * duration_us * 1e-6)
    ev = np.zeros(n, EVENT_DTYPE)
    ev["x"], ev["y"] = x, y
    ev["p"] = np.where(rng.random(n) < 0.5, 1, -1)
    ev["t"] = np.sort(rng.integers(0, duration_us, n))
    return ev


def _run(events, width, height, preset="default", mode="rule"):
    cfg = load_config(preset=preset, overrides={"validation": {"mode": mode}})
    tr = Tracker(cfg, width, height)
    rows = []
    accept = (lambda p: np.ones(p.shape[0])) if mode == "classifier" else None
    run_offline(tr, [events], classify=accept, verdict_delay_events=1000,
                on_updates=lambda u: rows.append(u.samples[u.samples["status"] == TrackStatus.VALID]))
    return np.concatenate(rows), tr


def _coverage(valid, blob, gate_px, t_from_us=None):
    """Share of the blob's 1 ms ticks (in frame) with a valid track within ``gate_px``, the ids
    of those tracks, and the valid rows farther than ``gate_px`` from the blob."""
    t0 = blob.t_start_us if t_from_us is None else t_from_us
    ticks = np.arange((t0 // 1000 + 1) * 1000, blob.t_end_us, 1000)
    by_t = {}
    for r in valid:
        by_t.setdefault(int(r["t_us"]), []).append(r)
    hit = 0
    ids = set()
    far = 0
    for t in ticks:
        bx, by = blob.position(t)
        rows = by_t.get(int(t), [])
        near = [r for r in rows if math.hypot(r["x"] - bx, r["y"] - by) < gate_px]
        if near:
            hit += 1
            ids.update(int(r["track_id"]) for r in near)
        far += len(rows) - len(near)
    return hit / ticks.shape[0], ids, far


STAR = Blob(x0=400, y0=300, vx=5.0, vy=2.0, a=0.8, b=0.8, rate_hz=30.0, offset_px=0.0,
            t_start_us=0, t_end_us=10_000_000)
FAST = Blob(x0=20, y0=200, vx=10_000.0, vy=1_500.0, a=7.0, b=7.0, rate_hz=2_000_000.0,
            offset_px=9.0, t_start_us=0, t_end_us=60_000)
CAR = Blob(x0=30, y0=150, vx=80.0, vy=-15.0, a=12.0, b=6.0, theta=math.atan2(-15, 80),
           rate_hz=6_000.0, offset_px=12.0, t_start_us=0, t_end_us=3_000_000)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_point_source_is_tracked(seed):
    """Tracked for most of its 10 s life (v1's 5-10 ms timeouts kill it between its 33 ms-apart
    events: never valid)."""
    ev, _ = scene([STAR], 20_000.0, STAR.t_end_us, 1280, 720, seed=seed)
    valid, _ = _run(ev, 1280, 720)
    cover, ids, far = _coverage(valid, STAR, 8.0)
    assert cover >= 0.6 and len(ids) <= 2, (cover, ids, far)
    valid_v1, _ = _run(ev, 1280, 720, "v1")
    assert _coverage(valid_v1, STAR, 8.0)[0] < 0.05


@pytest.mark.xfail(strict=True, reason="GAP (#13): a 30 events/s point source is not yet held for "
                   "its whole life by one track on every seed (coverage 0.64-0.91, 1-2 identities "
                   "over seeds 0-3): with events 33 ms apart its lambda drifts up (position and "
                   "shape process noise are per second, so each gap adds more than the source's own "
                   "size), its contrast over the background then falls below the keep threshold "
                   "and the rule deletes it; a new candidate takes ~0.5 s to be promoted again.")
def test_point_source_tracked_for_its_whole_life():
    """Acquired within its first second (30 events), then never lost, one identity."""
    for seed in range(4):
        ev, _ = scene([STAR], 20_000.0, STAR.t_end_us, 1280, 720, seed=seed)
        valid, _ = _run(ev, 1280, 720)
        cover, ids, far = _coverage(valid, STAR, 8.0, t_from_us=1_000_000)
        assert cover == 1.0 and len(ids) == 1 and far == 0, (seed, cover, ids, far)


@pytest.mark.parametrize("preset,tracked", [("default", True), ("v1", False)])
def test_fast_large_blob_is_one_track(preset, tracked):
    """30 px at 10,000 px/s across a 640 x 480 sensor in 60 ms: one identity for >= 90 % of its
    crossing; v1 splits it into many short tracks."""
    ev, _ = scene([FAST], 200_000.0, FAST.t_end_us, 640, 480, seed=0)
    valid, tr = _run(ev, 640, 480, preset)
    cover, ids, far = _coverage(valid, FAST, 25.0)
    if tracked:
        assert cover >= 0.9 and len(ids) == 1 and far == 0, (cover, ids, far)
    else:
        assert cover < 0.5 or len(ids) > 1


@pytest.mark.parametrize("preset,tracked", [("default", True), ("v1", False)])
def test_car_with_separated_edges_is_one_track(preset, tracked):
    """A 40 px object whose ON and OFF edges lie 24 px apart, at 80 px/s on a DAVIS346: one
    track (its polarity offset spans the edges), never a second valid track on it."""
    ev, _ = scene([CAR], 3_000.0, CAR.t_end_us, 346, 260, seed=0)
    valid, _ = _run(ev, 346, 260, preset)
    cover, ids, far = _coverage(valid, CAR, 30.0)
    if tracked:
        assert cover >= 0.9 and len(ids) == 1 and far == 0, (cover, ids, far)
        per_tick = np.unique(valid["t_us"], return_counts=True)[1]
        assert per_tick.max() == 1
    else:
        assert cover < 0.5 or len(ids) > 1


@pytest.mark.parametrize("mode,noise_hz", [("rule", 100_000.0), ("classifier", 20_000.0)])
def test_hot_pixel_is_never_valid(mode, noise_hz):
    """A pixel firing at 1 kHz among background noise: no valid track on it - with the rule
    (among 100 k events/s of noise: no valid track at all), and with a classifier that
    accepts every patch (max_pixel_share; sparse noise, so that no noise track the
    always-positive classifier promoted wanders over the pixel)."""
    ev = np.concatenate([_hot_pixel(640, 240, 1000.0, 2_000_000, seed=1),
                         scene([], noise_hz, 2_000_000, 1280, 720, seed=2)[0]])
    ev = ev[np.argsort(ev["t"], kind="stable")]
    valid, tr = _run(ev, 1280, 720, mode=mode)
    on_pixel = np.hypot(valid["x"] - 640, valid["y"] - 240) < 3.0
    assert not on_pixel.any(), np.unique(valid["track_id"][on_pixel])
    if mode == "rule":
        assert valid.shape[0] == 0, np.unique(valid["track_id"])
    # candidates were born on the hot pixel and never promoted
    assert tr.stats["created"] > 0


def _ids_near(valid, blob, t0, t1, gate=10.0):
    out = set()
    for r in valid[(valid["t_us"] >= t0) & (valid["t_us"] < t1)]:
        bx, by = blob.position(r["t_us"])
        if math.hypot(r["x"] - bx, r["y"] - by) < gate:
            out.add(int(r["track_id"]))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reacquisition_keeps_the_id_through_a_20ms_occlusion(seed):
    """A 500 px/s bee hidden for 20 ms continues as the same valid track (reacquire_ms); with
    re-acquisition off it comes back under a new id."""
    before = Blob(x0=100, y0=300, vx=500, vy=50, a=2.0, b=1.5, theta=0.1, rate_hz=10_000,
                  t_start_us=0, t_end_us=100_000)
    after = Blob(x0=100 + 500 * 0.12, y0=300 + 50 * 0.12, vx=500, vy=50, a=2.0, b=1.5,
                 theta=0.1, rate_hz=10_000, t_start_us=120_000, t_end_us=300_000)
    ev, _ = scene([before, after], 20_000.0, 300_000, 640, 480, seed=seed)
    for reacquire, same in ((50.0, True), (0.0, False)):
        cfg = load_config(overrides={"validation": {"mode": "rule"},
                                     "management": {"reacquire_ms": reacquire}})
        tr = Tracker(cfg, 640, 480)
        s = tr.process(ev).samples
        valid = s[s["status"] == TrackStatus.VALID]
        ids_before = _ids_near(valid, before, 50_000, 100_000)
        ids_after = _ids_near(valid, after, 160_000, 300_000)
        assert len(ids_before) == 1 and len(ids_after) == 1, (reacquire, ids_before, ids_after)
        assert (ids_before == ids_after) is same, (reacquire, ids_before, ids_after)
        assert tr.check_invariants() == []


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reacquisition_does_not_swap_ids_at_a_crossing(seed):
    """Two bees crossing at 90° at 1500 px/s keep their own ids, each on its own side after the
    crossing (a re-acquired track continues the lost track whose prediction it is in, not the
    other one)."""
    a = Blob(x0=100, y0=100, vx=1500, vy=1500, a=2.0, b=1.5, theta=math.pi / 4,
             rate_hz=10_000, t_end_us=200_000)
    b = Blob(x0=400, y0=100, vx=-1500, vy=1500, a=2.0, b=1.5, theta=3 * math.pi / 4,
             rate_hz=10_000, t_end_us=200_000)
    ev, _ = scene([a, b], 20_000.0, 200_000, 640, 480, seed=seed)
    cfg = load_config(overrides={"validation": {"mode": "rule"}})
    tr = Tracker(cfg, 640, 480)
    s = tr.process(ev).samples
    valid = s[s["status"] == TrackStatus.VALID]
    a_before, a_after = _ids_near(valid, a, 40_000, 80_000), _ids_near(valid, a, 140_000, 200_000)
    b_before, b_after = _ids_near(valid, b, 40_000, 80_000), _ids_near(valid, b, 140_000, 200_000)
    assert len(a_before) == len(b_before) == 1 and a_before != b_before
    # after the crossing no identity moved to the other object
    assert not (a_after & b_before) and not (b_after & a_before), (a_before, a_after, b_before, b_after)


def test_local_contrast_rejects_foliage_blobs():
    """``rule_min_local_contrast`` (default 8): compact blobs inside simulated foliage are seldom
    promoted, because their surroundings fire as densely as they do (four 1 s foliage-only
    scenes, 480 x 360; with the test off, ~20 false valid tracks per scene)."""
    from aemot_core.sim import preset_spec, simulate

    def valid_ids(events, w, h, kappa):
        cfg = load_config(overrides={"validation": {"mode": "rule",
                                                    "rule_min_local_contrast": kappa}})
        tr = Tracker(cfg, w, h)
        ids = set()
        run_offline(tr, [events], verdict_delay_events=1000,
                    on_updates=lambda u: ids.update(
                        u.samples["track_id"][u.samples["status"] == TrackStatus.VALID].tolist()))
        return len(ids)

    on = off = 0
    for seed in (3, 4, 5, 6):
        sc = simulate(preset_spec("clutter", {"width": 480, "height": 360, "duration_s": 1.0},
                                  seed=seed), seed=seed)
        assert load_config().validation.rule_min_local_contrast == 8.0
        on += valid_ids(sc.events, 480, 360, 8.0)
        off += valid_ids(sc.events, 480, 360, 0.0)
    assert off >= 40, off      # the scenes do make foliage tracks without the test
    assert on <= 0.75 * off, (on, off)


def test_likelihood_gate_keeps_a_dim_point_source_compact():
    """``association.gate_min_threshold`` (off by default): the gate of a 30 events/s star in
    20 k events/s of noise shrinks to where the star outweighs the noise, so its shape stays
    near its size; with the fixed gate noise inflates λ1 to several px."""
    def lam1_p95(seed, gmin):
        ev, _ = scene([STAR], 20_000.0, STAR.t_end_us, 1280, 720, seed=seed)
        cfg = load_config(overrides={"validation": {"mode": "rule"},
                                     "association": {"gate_min_threshold": gmin}})
        rows = []
        run_offline(Tracker(cfg, 1280, 720), [ev], verdict_delay_events=1000,
                    on_updates=lambda u: rows.append(u.samples[u.samples["status"] == TrackStatus.VALID]))
        v = np.concatenate(rows)
        bx, by = STAR.position(v["t_us"])
        near = v[np.hypot(v["x"] - bx, v["y"] - by) < 8.0]
        return float(np.percentile(near["lambda1"], 95))

    fixed = [lam1_p95(s, 0.0) for s in (0, 1)]
    shrunk = [lam1_p95(s, 5.99) for s in (0, 1)]
    assert max(shrunk) < 3.0, shrunk
    assert min(fixed) > 1.5 * max(shrunk), (fixed, shrunk)


def test_stop_and_go_keeps_the_id():
    """An object that stops and dims for 200 ms (a foot in its stance phase: 300 events/s, the
    rule rejects it) and then moves on keeps its id with the defaults (``reacquire_ms`` 300,
    ``reacquire_rejected``) on 3 of 4 seeds; with v1.x's 50 ms and deletion at rejection, never."""
    from aemot_core.config import load_config as _cfg

    def same_id(seed, management):
        parts = [Blob(x0=100, y0=200, vx=150, vy=0, a=6, b=4, rate_hz=8000, offset_px=3.0,
                      t_start_us=0, t_end_us=400_000),
                 Blob(x0=160, y0=200, vx=0, vy=0, a=6, b=4, rate_hz=300, offset_px=0.0,
                      t_start_us=400_000, t_end_us=600_000),
                 Blob(x0=160, y0=200, vx=150, vy=0, a=6, b=4, rate_hz=8000, offset_px=3.0,
                      t_start_us=600_000, t_end_us=1_000_000)]
        ev, _ = scene(parts, 5000, 1_000_000, 640, 480, seed=seed)
        cfg = _cfg(overrides={"validation": {"mode": "rule"}, "management": management})
        rows = []
        run_offline(Tracker(cfg, 640, 480), [ev], verdict_delay_events=1000,
                    on_updates=lambda u: rows.append(u.samples[u.samples["status"] == TrackStatus.VALID]))
        v = np.concatenate(rows)
        before = set(v["track_id"][(v["t_us"] > 200_000) & (v["t_us"] < 400_000)].tolist())
        after = set(v["track_id"][v["t_us"] > 800_000].tolist())
        return len(before) == 1 and before == after

    assert sum(same_id(s, {}) for s in range(4)) >= 3
    old = {"reacquire_ms": 50.0, "reacquire_rejected": False}
    assert not any(same_id(s, old) for s in range(4))
