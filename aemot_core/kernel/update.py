"""Update room: EKF predict / update of the tracks an event matched, then their management.

The EKF numerics are :mod:`aemot_core.ekf` (one track row in place); this module adds what a
track row carries around them: the mean inter-event time, the velocity-noise switch, and the
ring buffer of body-frame residuals whose running sums feed the G pseudo-measurement.
"""

from __future__ import annotations

from numba import njit

from aemot_core import _jitcache
from aemot_core._jitcache import KERNEL

_jitcache.check()

from aemot_core.ekf import VelocityNoise, predict_row, update_row  # noqa: E402
from aemot_core.kernel.association import _cos_sin  # noqa: E402
from aemot_core.kernel.management import _manage_touched  # noqa: E402
from aemot_core.outputs import TrackStatus  # noqa: E402
from aemot_core.params import PF, PI, CoastCrowded  # noqa: E402
from aemot_core.tracks import ORING, SC, TF, TI  # noqa: E402


#: weight of the newest interval in the recent-rate EMA ``TF.DTFAST`` (~10 events of memory)
DTFAST_WEIGHT = 0.1


@njit(inline='always', **KERNEL)
def _predict(ti, tf, pi, pf, i, t):
    """EKF prediction of slot ``i`` to time ``t`` (µs), with the mean-interval bookkeeping.

    Reads the filter parameters; modifies ``tf[i]`` (state, covariance, ``TF.DTMEAN``) and
    ``ti[i, TI.TLAST]`` (= ``t``). Does not refresh the gate: the caller's
    :func:`~aemot_core.kernel.management._touch` does.
    """
    dt = (t - ti[i, TI.TLAST]) * 1e-6
    ti[i, TI.TLAST] = t
    if dt < 0.0:
        dt = 0.0
    dm = tf[i, TF.DTMEAN]
    if dm < 0.0:
        tf[i, TF.DTMEAN] = dt
    else:
        w = pf[PF.DT_EMA_WEIGHT]
        if pi[PI.TIMEOUTS_RATE]:
            # the running mean of the first 1/w intervals (the seeded prior counts as one), then
            # the EMA: the rate timeouts need the mean soon, not after ~1/w events
            wn = 1.0 / (ti[i, TI.NEV] + 2.0)
            if wn > w:
                w = wn
        tf[i, TF.DTMEAN] = (1.0 - w) * dm + w * dt
    df = tf[i, TF.DTFAST]
    tf[i, TF.DTFAST] = dt if df <= 0.0 else df + DTFAST_WEIGHT * (dt - df)
    vm = pi[PI.VELOCITY_NOISE]
    if vm == VelocityNoise.SPEED_SCALED:
        predict_row(tf, i, dt, pf, PF.Q, vm, pf[PF.Q_VEL_PER_SPEED2], 0.0)
    else:
        if ti[i, TI.NEV] <= pi[PI.ALIGNED_AFTER_EVENTS]:
            vm = VelocityNoise.ISOTROPIC
        predict_row(tf, i, dt, pf, PF.Q, vm, pf[PF.Q_VEL_ALIGNED], pf[PF.ALIGNED_RATIO])


@njit(inline='always', **KERNEL)
def _update(ti, tf, pi, pf, i, ex, ey, sigma):
    """EKF update of slot ``i`` with one event, then push it into the ring buffer.

    The G pseudo-measurement sums the body-frame squared residuals of the newest
    ``min(count, L - 1)`` ring entries; ``TF.S1``/``TF.S2`` hold that sum, kept up to date as
    entries come and go and recomputed exactly from the ring whenever the head wraps (so
    rounding cannot accumulate).

    Modifies ``tf[i]`` (state, covariance, scratch, cos/sin pair, ring, ``TF.S1/S2``) and
    ``ti[i, TI.RHEAD / TI.RCOUNT]``. A singular innovation covariance skips the update.
    """
    L = pi[PI.RING_BUFFER_LEN]
    cnt = ti[i, TI.RCOUNT]
    n_old = cnt if cnt < L - 1 else L - 1
    c, s = _cos_sin(tf, i, False)
    u1sq, u2sq = update_row(tf, i, ex, ey, sigma, tf[i, TF.S1], tf[i, TF.S2], n_old,
                            pi[PI.G_COUNT_CONSISTENT] != 0, pi[PI.COVARIANCE_UPDATE_JOSEPH] != 0,
                            pf[PF.LAMBDA_MIN_PX], pf[PF.LAMBDA_MAX_PX], c, s)
    if u1sq < 0.0:
        return  # singular innovation covariance: no update (the predict already happened)
    h = ti[i, TI.RHEAD]
    if cnt >= L - 1:
        # the oldest entry of the summed window leaves it (it is still in the ring at h - L + 1)
        o = h + 1 if h + 1 < L else 0
        tf[i, TF.S1] -= tf[i, ORING + 2 * o]
        tf[i, TF.S2] -= tf[i, ORING + 2 * o + 1]
    tf[i, ORING + 2 * h] = u1sq
    tf[i, ORING + 2 * h + 1] = u2sq
    tf[i, TF.S1] += u1sq
    tf[i, TF.S2] += u2sq
    h = h + 1 if h + 1 < L else 0
    ti[i, TI.RHEAD] = h
    if cnt < L:
        ti[i, TI.RCOUNT] = cnt + 1
    if h == 0:
        n = ti[i, TI.RCOUNT]
        n = n if n < L - 1 else L - 1
        s1 = 0.0
        s2 = 0.0
        pos = 0
        for _ in range(n):
            pos = pos - 1 if pos > 0 else L - 1
            s1 += tf[i, ORING + 2 * pos]
            s2 += tf[i, ORING + 2 * pos + 1]
        tf[i, TF.S1] = s1
        tf[i, TF.S2] = s2


@njit(inline='always', **KERNEL)
def _update_matched(ti, tf, ta, grid, sc, pi, pf, matched, base, nm, ex, ey, sig, t, k_global,
                    life, reqs, patches, counts, act_t):
    """Give one event to the ``nm >= 1`` tracks it matched, in track-id order, and manage each.

    Exactly one match: EKF predict + update (predict-only for a crowded valid track when
    coasting). Several: predict-only on every matched track (the reference's bug B1 is not
    reproduced). Each touched track is then managed
    (:func:`~aemot_core.kernel.management._manage_touched`: patch, counters, state checks,
    promotion, patch request, rule verdict).

    Reads ``matched[base:base + nm]`` and ``act_t`` (every pixel's last event: the rule's
    local contrast). Modifies the touched tracks (``ti``, ``tf``, ``ta``,
    ``grid``), ``sc`` (``UPDATES`` or ``PREDICT_ONLY``, ``COASTED`` and the management
    counters) and the ``life`` / ``reqs`` / ``patches`` buffers with ``counts``.

    Returns
    -------
    assigned : int
        The updated track's id, or -1 (several tracks, predict-only).
    produced : bool
        A patch request was written.
    """
    single = nm == 1
    if single:
        sc[SC.UPDATES] += 1
        assigned = ti[matched[base], TI.TID]
    else:
        # ambiguous: predict-only on every matched track (coasting through crossings)
        sc[SC.PREDICT_ONLY] += 1
        assigned = -1
    coast = pi[PI.COAST_CROWDED] != CoastCrowded.OFF
    produced = False
    for j in range(nm):
        i = matched[base + j]
        if ti[i, TI.STATUS] == TrackStatus.EMPTY:
            continue
        _predict(ti, tf, pi, pf, i, t)
        if single:
            if coast and ti[i, TI.CROWDED] != 0 and ti[i, TI.STATUS] == TrackStatus.VALID:
                sc[SC.COASTED] += 1
            else:
                _update(ti, tf, pi, pf, i, ex, ey, sig)
        if _manage_touched(ti, tf, ta, grid, sc, pi, pf, i, ex, ey, sig, t, k_global, life, reqs,
                           patches, counts, act_t):
            produced = True
    return assigned, produced
