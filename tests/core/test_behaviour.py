"""Behaviour on seeded synthetic blobs (:mod:`aemot_core.synthetic`).

* a single moving blob is detected within a few ms and tracked with sub-pixel median error,
  with a shape within 20 % of the blob's;
* noise alone produces no valid track (rule mode; classifier mode without verdicts and with
  a constant-0 classifier);
* two blobs crossing in an X keep their identities;
* a blob leaving the frame is terminated with reason ``out_of_frame``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from aemot_core.outputs import LifecycleKind, Reason, TrackStatus
from aemot_core.runner import run_offline
from aemot_core.synthetic import Blob, noise_events, scene
from aemot_core.tracker import Tracker, TrackUpdates
from tests.core.helpers import H, W, make_config, one_blob

#: Rounding events to pixels adds the variance of a uniform on [-1/2, 1/2] to each axis.
PIXEL_VAR = 1.0 / 12.0


def _first_valid_track(upd: TrackUpdates) -> np.ndarray:
    life = upd.lifecycle
    promoted = life[life["kind"] == LifecycleKind.PROMOTE]
    assert promoted.shape[0] >= 1, life
    tid = promoted["track_id"][0]
    s = upd.samples
    return s[(s["track_id"] == tid) & (s["status"] == TrackStatus.VALID)]


# (gate form, blob a, blob b): the REF Λ⁻¹ gate truncates the tails along the major axis at
# sqrt(13.82/λ) σ (2.6 σ at λ = 2), so with it we use a 2 x 1.5 px blob; with the PAPER Λ⁻²
# gate (3.7 σ) a clearly elongated 3 x 1.5 px blob.
@pytest.mark.parametrize("form,a,b", [("inverse", 2.0, 1.5), ("inverse_squared", 3.0, 1.5)])
@pytest.mark.parametrize("seed", [0, 3])
def test_single_blob_detected_and_tracked(form, a, b, seed):
    """Detection within 10 ms; median position error < 0.5 px over the first valid track's
    life; velocity within 10 %; polarity offset within 0.2 px of the blob's 1 px.

    Shape: λ1, λ2 within 20 % (the issue's tolerance) of sqrt(a² + 1/12), sqrt(b² + 1/12): the
    events are rounded to pixels, which adds 1/12 px² per axis. Measured biases stay well
    inside it: the REF G count (2(n+1) for n terms) shrinks λ by ~2.5 %, and the Λ⁻¹ gate's
    tail truncation a further ~5 % on λ1 for a = 2 (8 seeds: -3 to -11 %)."""
    cfg = make_config(validation={"mode": "rule"}, association={"mahalanobis_form": form})
    ev, blob = one_blob(duration_us=250_000, seed=seed, a=a, b=b, theta=math.atan2(60, 300))
    tr = Tracker(cfg, W, H)
    upd = tr.process(ev)
    life = upd.lifecycle
    created = life[life["kind"] == LifecycleKind.CREATE]
    assert created["t_us"][0] - blob.t_start_us <= 10_000
    trk = _first_valid_track(upd)
    assert trk.shape[0] >= 200   # valid over most of the 250 ms (1 sample / ms)
    bx, by = blob.position(trk["t_us"])
    err = np.hypot(trk["x"] - bx, trk["y"] - by)
    assert np.median(err) < 0.5
    late = trk[trk["t_us"] > 50_000]  # after convergence from lambda_init = 10 px
    l1, l2 = np.median(late["lambda1"]), np.median(late["lambda2"])
    assert l1 == pytest.approx(math.sqrt(a * a + PIXEL_VAR), rel=0.2)
    assert l2 == pytest.approx(math.sqrt(b * b + PIXEL_VAR), rel=0.2)
    u = np.array([blob.vx, blob.vy]) / math.hypot(blob.vx, blob.vy)
    np.testing.assert_allclose([np.median(late["dx"]), np.median(late["dy"])],
                               blob.offset_px * u, atol=0.2)
    if a / b >= 2:   # orientation is only well defined for an elongated blob
        dth = (np.median(late["theta"]) - blob.theta + math.pi / 2) % math.pi - math.pi / 2
        assert abs(dth) < 0.1
    # velocity within 10 %
    assert np.median(late["vx"]) == pytest.approx(blob.vx, rel=0.1)


def _noise(rate_hz, seed, duration_us=300_000):
    return noise_events(rate_hz, duration_us, np.random.default_rng(seed), W, H)


@pytest.mark.parametrize("seed", [0, 1])
def test_noise_alone_no_valid_track_rule_mode(seed):
    """Uniform noise at 100 kHz (3.3 ev/px/s) in rule mode: candidates, but no promotion.

    (Denser noise, ~400 kHz on this sensor, does get promoted by the paper's rule, whose
    only tests are position variance and size: that is a known weakness of the fallback.)
    """
    tr = Tracker(make_config(validation={"mode": "rule"}), W, H)
    upd = tr.process(_noise(100_000, seed))
    assert tr.stats["created"] > 20          # the detector did fire on noise
    assert tr.stats["promoted"] == 0
    assert not (upd.samples["status"] == TrackStatus.VALID).any()
    assert not (upd.lifecycle["kind"] == LifecycleKind.PROMOTE).any()


@pytest.mark.parametrize("classifier", ["none", "constant_0"])
def test_noise_alone_no_valid_track_classifier_mode(classifier):
    """Dense noise (400 kHz) in classifier mode: without verdicts, or with every verdict 0.0,
    nothing is promoted; the constant-0 verdicts are applied (and reject some candidates)."""
    tr = Tracker(make_config(), W, H)
    parts: list[TrackUpdates] = []
    classify = None if classifier == "none" else (lambda p: np.zeros(p.shape[0]))
    run_offline(tr, [_noise(400_000, 5)], classify=classify, verdict_delay_events=500,
                on_updates=parts.append)
    upd = TrackUpdates.concat(parts)
    st = tr.stats
    assert st["created"] > 50 and st["requests"] > 100
    assert st["promoted"] == 0
    assert not (upd.samples["status"] == TrackStatus.VALID).any()
    if classifier == "none":
        assert st["verdicts_applied"] == 0
    else:
        assert st["verdicts_applied"] + st["verdicts_stale"] == st["requests"]
        assert st["deleted_by_reason"].get("classifier_reject", 0) >= 1


def _crossing(speed, half_angle, seed, form="inverse", coast="off"):
    """Two blobs meeting at the sensor centre, paths at ±half_angle below the horizontal; return
    the nearest valid track id of each blob 25 px before and 25 px after the crossing."""
    ca, sa = math.cos(half_angle), math.sin(half_angle)
    t_c = int(60 / speed * 1e6)      # each starts 60 px from the crossing point
    T = 2 * t_c
    A = Blob(x0=100 - 60 * ca, y0=75 - 60 * sa, vx=speed * ca, vy=speed * sa, theta=half_angle,
             t_end_us=T)
    B = Blob(x0=100 + 60 * ca, y0=75 - 60 * sa, vx=-speed * ca, vy=speed * sa,
             theta=math.pi - half_angle, t_end_us=T)
    ev, _ = scene([A, B], 0.0, T, W, H, seed=seed)
    tr = Tracker(make_config(validation={"mode": "rule"},
                             association={"mahalanobis_form": form,
                                          "coast_crowded": coast}), W, H)
    valid = tr.process(ev).samples
    valid = valid[valid["status"] == TrackStatus.VALID]

    def nearest(blob, t):
        t = t // 1000 * 1000
        rows = valid[valid["t_us"] == t]
        bx, by = blob.position(t)
        d = np.hypot(rows["x"] - bx, rows["y"] - by)
        assert rows.shape[0] and d.min() < 2.0, f"no valid track on the blob at t={t}"
        return int(rows["track_id"][np.argmin(d)])

    dt = int(25 / speed * 1e6)       # blobs 2 x 25 px apart along their paths
    before = [nearest(blob, t_c - dt) for blob in (A, B)]
    after = [nearest(blob, t_c + dt) for blob in (A, B)]
    return before, after


@pytest.mark.parametrize("form", ["inverse", "inverse_squared"])
@pytest.mark.parametrize("seed", [0, 1])
def test_fast_crossing_keeps_identities(form, seed):
    """X crossing at 1200 px/s (120° between the paths): each blob's nearest valid track has
    the same id 25 px before and 25 px after the crossing, and the two ids differ."""
    before, after = _crossing(1200.0, math.pi / 6, seed, form)
    assert before[0] != before[1]
    assert after == before


@pytest.mark.xfail(strict=True, reason=(
    "BUG: identities swap ('bounce') at X crossings below ~800 px/s (0/10 seeds keep them at "
    "400 px/s, any gate form / clock refresh / velocity noise): while the gates overlap, a "
    "blob's events inside both gates are predict-only but its events on the far side update "
    "its track alone, so each track is pulled away from the other, stalls, and then captures "
    "the other blob after the crossing. With the default coast_crowded='off'; the option "
    "fixes it (test below) but costs identity switches on the simulated swarm."))
@pytest.mark.parametrize("form", ["inverse", "inverse_squared"])
def test_moderate_crossing_keeps_identities(form):
    """X crossing at 400 px/s, 90° between the paths (a bee-like speed)."""
    before, after = _crossing(400.0, math.pi / 4, 0, form)
    assert before[0] != before[1]
    assert after == before


@pytest.mark.parametrize("coast,speed,angle,seed", [
    ("converging", 400.0, math.pi / 4, 0), ("converging", 400.0, math.pi / 4, 3),
    ("overlap", 250.0, math.pi / 4, 1), ("converging", 800.0, math.pi / 6, 2)])
def test_slow_crossing_keeps_identities_with_coasting(coast, speed, angle, seed):
    """With ``association.coast_crowded`` a valid track whose gate overlaps another valid
    gate coasts (predict-only) through the crossing: identities survive slow X crossings."""
    before, after = _crossing(speed, angle, seed, coast=coast)
    assert before[0] != before[1]
    assert after == before


def test_coasting_flags_only_approaching_pairs():
    """Two blobs side by side at the same velocity are never coasted (relative speed 0), so
    both keep updating and stay tracked; the 'converging' mode coasts nothing here either."""
    A = Blob(x0=40, y0=70, vx=400.0, vy=0.0, theta=0.0, t_end_us=250_000)
    B = Blob(x0=40, y0=82, vx=400.0, vy=0.0, theta=0.0, t_end_us=250_000)
    ev, _ = scene([A, B], 0.0, 250_000, W, H, seed=5)
    for coast in ("overlap", "converging"):
        tr = Tracker(make_config(validation={"mode": "rule"},
                                 association={"coast_crowded": coast}), W, H)
        tr.process(ev)
        assert tr.stats["coasted_events"] == 0


@pytest.mark.parametrize("edge", ["right", "top", "left"])
def test_blob_leaving_frame_is_terminated_out_of_frame(edge):
    """The valid track of a blob leaving through an edge is deleted with reason out_of_frame,
    at the border (1 px margin), within 5 ms of the blob's centre crossing it."""
    v = {"right": (500.0, 0.0), "top": (0.0, -500.0), "left": (-400.0, 100.0)}[edge]
    blob = Blob(x0=100, y0=75, vx=v[0], vy=v[1], theta=math.atan2(v[1], v[0]),
                t_end_us=300_000)
    ev, _ = scene([blob], 0.0, 300_000, W, H, seed=4)
    tr = Tracker(make_config(validation={"mode": "rule"}), W, H)
    life = tr.process(ev).lifecycle
    prom = life[life["kind"] == LifecycleKind.PROMOTE]
    assert prom.shape[0] == 1
    tid = prom["track_id"][0]
    dels = life[(life["kind"] == LifecycleKind.DELETE) & (life["track_id"] == tid)]
    assert dels.shape[0] == 1
    row = dels[0]
    assert row["reason"] == Reason.OUT_OF_FRAME
    t_exit = {"right": (W - 100) / 500, "top": 75 / 500, "left": 100 / 400}[edge] * 1e6
    assert t_exit - 5000 < row["t_us"] < t_exit + 5000
    if edge == "right":
        assert row["x"] > W - 1
    elif edge == "top":
        assert row["y"] < 1
    else:
        assert row["x"] < 1
    assert tr.stats["live_valid"] == 0
    assert tr.stats["deleted_by_reason"]["out_of_frame"] >= 1


def _vanishing_blob(refresh, mode="rule"):
    """A blob tracked for 100 ms, then gone, with sparse noise (5 kHz) for 200 ms more."""
    blob = Blob(x0=60, y0=75, vx=300, vy=0, t_end_us=100_000)
    ev, _ = scene([blob], 5_000.0, 300_000, W, H, seed=1)
    tr = Tracker(make_config(validation={"mode": mode},
                             association={"nearest_clock_refresh": refresh}), W, H)
    life = tr.process(ev).lifecycle
    tid = life["track_id"][life["kind"] == LifecycleKind.PROMOTE][0]
    dele = life[(life["kind"] == LifecycleKind.DELETE) & (life["track_id"] == tid)]
    return tr, tid, dele


@pytest.mark.parametrize("refresh", ["off", "local"])
def test_lost_track_times_out(refresh):
    """Without the global clock refresh, the valid track of a vanished blob is deleted for
    inactivity within 10 ms (valid timeout), despite the background noise."""
    _, _, dele = _vanishing_blob(refresh)
    assert dele.shape[0] == 1
    assert dele["reason"][0] in (Reason.TIMEOUT, Reason.RATE_TIMEOUT)
    assert 100_000 < dele["t_us"][0] <= 110_000


def test_global_clock_refresh_keeps_lone_track_alive():
    """Documented REF behaviour (spec §6.4, option nearest_clock_refresh='global', the default):
    the nearest track's clock is refreshed by every event anywhere, so a lone valid track
    outlives its blob for as long as noise arrives (here 200 ms), its state frozen."""
    tr, tid, dele = _vanishing_blob("global")
    assert dele.shape[0] == 0
    snap = tr.snapshot()
    row = snap[snap["track_id"] == tid][0]
    assert row["status"] == TrackStatus.VALID
    assert abs(row["x"] - 90.0) < 5.0       # where the blob vanished (60 + 300 * 0.1)
