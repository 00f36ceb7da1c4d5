"""Ticks: the clocks of event time — crowding checks, timeout evaluation, track samples.

Ticks whose time has come (``t_tick <= t``) run before the event at ``t``, so a sample at
tick T reflects every event with t < T. Evaluation runs before a sample on the same tick.
"""

from __future__ import annotations

from numba import njit

from aemot_core import _jitcache
from aemot_core._jitcache import KERNEL

_jitcache.check()

from aemot_core.ekf import (  # noqa: E402
    IX_DX, IX_DY, IX_L1, IX_L2, IX_Q, IX_TH, IX_VX, IX_VY, IX_X, IX_Y, OP, canonical_shape,
)
from aemot_core.kernel.codes import Count, Stop  # noqa: E402
from aemot_core.kernel.management import _crowding, _evaluate  # noqa: E402
from aemot_core.outputs import TrackStatus  # noqa: E402
from aemot_core.params import PI, CoastCrowded  # noqa: E402
from aemot_core.tracks import SC, TF, TI  # noqa: E402

#: lifecycle rows kept free beyond one per live track before an evaluation tick
LIFE_SLACK = 8


@njit(inline='always', **KERNEL)
def _next_tick(t, period):
    """The first multiple of ``period`` (µs) after ``t``; pure."""
    return (t // period + 1) * period


@njit(inline='always', **KERNEL)
def _tick_params(pi):
    """``(sample_us, evaluation_interval_us, crowding_check_us, coasting?)``, read once per
    driver call (see :func:`~aemot_core.kernel.association._walk_params`). Modifies nothing."""
    return (pi[PI.SAMPLE_US], pi[PI.EVALUATION_INTERVAL_US], pi[PI.CROWDING_CHECK_US],
            pi[PI.COAST_CROWDED] != CoastCrowded.OFF)


@njit(inline='always', **KERNEL)
def _run_ticks(ti, tf, ta, grid, sc, pi, pf, tp, t, samples, life, counts):
    """Run every tick due at or before event time ``t``, in time order.

    On the first event the clocks start at the next multiples of their periods. A crowding
    tick (with ``coast_crowded``) re-flags crowded tracks; evaluation ticks apply the timeouts
    (:func:`~aemot_core.kernel.management._evaluate`, skipped while no track can have timed
    out); sample ticks append one row per live track (:func:`emit_samples`). While no track
    lives, the clocks jump to the next multiple after ``t``. ``tp`` is :func:`_tick_params`.

    Modifies ``sc`` (the clocks, ``STARTED``), the ``samples`` / ``life`` buffers with
    ``counts``, ``ti[:, TI.CROWDED]`` and what timeouts delete.

    Returns
    -------
    Stop
        ``DONE``, or which buffer could overflow (nothing of the tick has run then: drain and
        call again with the same event).
    """
    sample_us, eval_us, crowd_us, coasting = tp
    if sc[SC.STARTED] == 0:
        sc[SC.NEXT_SAMPLE] = _next_tick(t, sample_us)
        sc[SC.NEXT_EVAL] = _next_tick(t, eval_us)
        sc[SC.NEXT_CROWD] = _next_tick(t, crowd_us)
        sc[SC.STARTED] = 1
    # crowding tick (coasting through crossings); flags only, no output rows
    if coasting and sc[SC.NEXT_CROWD] <= t:
        _crowding(ti, tf, grid, sc, pi, pf)
        sc[SC.NEXT_CROWD] = _next_tick(t, crowd_us)
    cap_s = samples.shape[0]
    cap_l = life.shape[0]
    while sc[SC.NEXT_EVAL] <= t or sc[SC.NEXT_SAMPLE] <= t:
        ne = sc[SC.NEXT_EVAL]
        ns = sc[SC.NEXT_SAMPLE]
        if ne <= t and ne <= ns:
            if ne > sc[SC.MIN_DEADLINE]:
                # some track may time out at this tick: check them all
                if cap_l - counts[Count.LIFE] < sc[SC.N_LIVE] + LIFE_SLACK:
                    return Stop.LIFE_FULL
                _evaluate(ti, tf, ta, grid, sc, pi, pf, ne, life, counts)
            if sc[SC.N_LIVE] == 0:
                sc[SC.NEXT_EVAL] = _next_tick(t, eval_us)
            else:
                sc[SC.NEXT_EVAL] = ne + eval_us
        elif sc[SC.N_LIVE] == 0:
            sc[SC.NEXT_SAMPLE] = _next_tick(t, sample_us)
        else:
            if cap_s - counts[Count.SAMPLES] < sc[SC.N_LIVE]:
                return Stop.SAMPLES_FULL
            emit_samples(ti, tf, grid, sc, pi, ns, samples, counts)
            sc[SC.NEXT_SAMPLE] = ns + sample_us
    return Stop.DONE


@njit(**KERNEL)
def emit_samples(ti, tf, grid, sc, pi, t_tick, samples, counts):
    """Append one row per live track at ``t_tick`` to ``samples``, in track-id order (LOST
    tracks, kept for re-acquisition, are not observed and get none).

    Reads the live tracks' ``ti`` / ``tf``; modifies ``samples`` from row
    ``counts[Count.SAMPLES]`` on, and that count. The caller ensures the room.
    """
    glive = pi[PI.G_LIVE]
    k = counts[Count.SAMPLES]
    for j in range(sc[SC.N_LIVE]):
        i = grid[glive + j]
        if ti[i, TI.STATUS] == TrackStatus.LOST:
            continue   # kept for re-acquisition, not observed: no sample
        l1, l2, th = canonical_shape(tf[i, IX_L1], tf[i, IX_L2], tf[i, IX_TH])
        row = samples[k]
        row.t_us = t_tick
        row.track_id = ti[i, TI.TID]
        row.status = ti[i, TI.STATUS]
        row.x = tf[i, IX_X]
        row.y = tf[i, IX_Y]
        row.vx = tf[i, IX_VX]
        row.vy = tf[i, IX_VY]
        row.lambda1 = l1
        row.lambda2 = l2
        row.theta = th
        row.n_events = ti[i, TI.NEV]
        row.q = tf[i, IX_Q]
        row.dx = tf[i, IX_DX]
        row.dy = tf[i, IX_DY]
        row.var_x = tf[i, OP]
        row.var_y = tf[i, OP + 11]
        dtm = tf[i, TF.DTMEAN]
        row.event_rate_hz = 1.0 / dtm if dtm > 0.0 else 0.0
        k += 1
    counts[Count.SAMPLES] = k
