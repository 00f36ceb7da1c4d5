"""Management room: birth, promotion and death of tracks, timeouts, crowding, verdicts.

* births: :func:`_detect` (an unassociated event fires the detector) -> :func:`_create`;
* after every event a track gets: :func:`_manage_touched` (patch, counters, state checks,
  the without-classifier rule, patch requests, rule verdicts);
* at evaluation ticks: :func:`_evaluate` (timeouts; a lower bound on the next deadline lets
  most ticks skip the scan); at crowding ticks: :func:`_crowding`;
* verdicts (classifier or rule) go through one FIFO per track: :func:`_apply_verdict`.

Invariants kept here (checked by :func:`aemot_core.kernel.invariants.check_invariants`): the
live list holds the live slots in track-id order (creation appends the newest id, deletion
closes the gap), and the free stack and the live list partition the slots.
"""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np
from numba import njit

from aemot_core import _jitcache
from aemot_core._jitcache import KERNEL

_jitcache.check()

from aemot_core.detector import SAE_OFF, SAE_ON, TILE_PX, Seed, detector_event, seed_footprint  # noqa: E402
from aemot_core.ekf import IX_DX, IX_DY, IX_L1, IX_L2, IX_TH, IX_VX, IX_VY, IX_X, IX_Y, OP  # noqa: E402
from aemot_core.kernel.association import (  # noqa: E402
    _background_density,
    _grid_remove,
    _refresh_gate,
)
from aemot_core.kernel.codes import Count  # noqa: E402
from aemot_core.kernel.patches import _patch_add, _request  # noqa: E402
from aemot_core.outputs import LifecycleKind, Reason, TrackStatus  # noqa: E402
from aemot_core.params import PF, PI, CoastCrowded, DetectorPolarity, InitialVelocity  # noqa: E402
from aemot_core.tracks import OV, SC, TF, TI  # noqa: E402

#: "no timeout can fire" (a deadline later than any event time)
NO_DEADLINE = 1 << 62


#: events a track needs before ``rate_drop_factor`` can end it (its long-term rate is known)
RATE_DROP_MIN_EVENTS = 50


class Touch(IntEnum):
    """What the driver does with a track after :func:`_touch` (the reason comes with DELETE)."""

    KEEP = 0                  # nothing more
    DELETE = 1                # a state check failed
    PROMOTE = 2               # the immediate without-classifier rule holds
    REQUEST = 3               # emit a patch request
    VERDICT = 4               # apply a rule verdict (buffered rule mode)
    REQUEST_AND_VERDICT = 5   # both


class Verdict(IntEnum):
    """Outcome of :func:`_apply_verdict`."""

    STALE = 0      # the track is gone (or the slot holds another track): ignored, counted
    RECORDED = 1   # pushed into the FIFO, no decision
    PROMOTED = 2
    DELETED = 3


# ----------------------------------------------------------------------------- lifecycle rows

@njit(**KERNEL)
def _life_row(life, counts, t, tid, kind, reason, x, y, n_ev):
    """Append one lifecycle row (:data:`~aemot_core.outputs.LIFECYCLE_DTYPE`).

    Modifies ``life[counts[Count.LIFE]]`` and ``counts[Count.LIFE]``.
    """
    k = counts[Count.LIFE]
    life[k].t_us = t
    life[k].track_id = tid
    life[k].kind = kind
    life[k].reason = reason
    life[k].x = x
    life[k].y = y
    life[k].n_events = n_ev
    counts[Count.LIFE] = k + 1


@njit(**KERNEL)
def _create(ti, tf, ta, grid, sc, pi, pf, t, ex, ey, vx, vy, reason, life, counts):
    """Start a candidate at ``(ex, ey)`` with velocity ``(vx, vy)``; its slot, or -1 when full.

    Pops a slot from the free stack, gives it the next track id, the initial state and
    covariance, its gate (:func:`_refresh_gate`), appends it to the live list (ids increase,
    so the list stays in id order) and writes a CREATE row. Modifies ``ti[i]``, ``tf[i]``,
    ``ta[i]``, ``grid`` (free stack, live list, cell list), ``sc`` (``N_FREE``, ``NEXT_ID``,
    ``N_LIVE``, ``CREATED``, ``MIN_DEADLINE``, list counts) and ``life`` / ``counts``.
    """
    nf = sc[SC.N_FREE]
    if nf <= 0:
        return -1
    gfree = pi[PI.G_FREE]
    i = grid[gfree + nf - 1]
    sc[SC.N_FREE] = nf - 1
    tid = sc[SC.NEXT_ID]
    sc[SC.NEXT_ID] = tid + 1
    ti[i, :] = 0
    ti[i, TI.STATUS] = TrackStatus.CANDIDATE
    ti[i, TI.TID] = tid
    ti[i, TI.TLAST] = t
    ti[i, TI.TCREATED] = t
    ti[i, TI.PTAU] = t
    ti[i, TI.CELL] = -1
    ti[i, TI.NXT] = -1
    ti[i, TI.PRV] = -1
    tf[i, :] = 0.0
    tf[i, TF.DTMEAN] = -1.0
    tf[i, TF.ER] = pf[PF.EUCLIDEAN_MIN_RADIUS_PX]
    tf[i, TF.YOUNG_R] = pf[PF.YOUNG_CANDIDATE_RADIUS_PX]
    ti[i, TI.MODEPIX] = -1
    tf[i, IX_X] = ex
    tf[i, IX_Y] = ey
    tf[i, IX_VX] = vx
    tf[i, IX_VY] = vy
    tf[i, IX_L1] = pf[PF.LAMBDA_INIT_PX]
    tf[i, IX_L2] = pf[PF.LAMBDA_INIT_PX]
    tf[i, TF.COS] = 1.0   # θ = 0
    for a in range(10):
        tf[i, OP + 11 * a] = pf[PF.P0 + a]
    _refresh_gate(ti, tf, ta, grid, sc, pi, pf, i)
    n = sc[SC.N_LIVE]
    grid[pi[PI.G_LIVE] + n] = i
    ti[i, TI.LIVEPOS] = n
    sc[SC.N_LIVE] = n + 1
    sc[SC.CREATED] += 1
    _note_deadline(ti, tf, sc, pi, pf, i)
    _life_row(life, counts, t, tid, LifecycleKind.CREATE, reason, ex, ey, 0)
    return i


@njit(**KERNEL)
def _seed(ti, tf, ta, grid, sc, pi, pf, i, sd):
    """Give the new candidate ``i`` the shape, offset, velocity and rate a footprint measured.

    ``sd`` is the :class:`~aemot_core.detector.Seed` vector of
    :func:`~aemot_core.detector.seed_footprint`. λ1 ≥ λ2 and θ are the footprint covariance's
    principal axes (λ within ``[lambda_min_px, lambda_max_px]``); the polarity offset is half
    the ON-minus-OFF centroid difference; with ``initial_velocity = time_surface`` and a good
    plane, the velocity is the plane's normal velocity. Initial 1-sigmas scale with what was
    seeded (``seed_sd_fraction`` of λ1 for position and offset, of the speed for the velocity;
    ``seed_lambda_sd_fraction`` of λ1 for λ). The mean inter-event time starts at the
    footprint's tau / pixels (a lower bound of the source's rate), and the young-candidate
    radius at sqrt(candidate_gate_threshold) λ1 + |Δ| (at least young_candidate_min_radius_px).
    Modifies ``tf[i]`` and the gate (:func:`_refresh_gate`); the position was set by
    :func:`_create`.
    """
    sxx = sd[Seed.SXX]
    sxy = sd[Seed.SXY]
    syy = sd[Seed.SYY]
    tr = 0.5 * (sxx + syy)
    disc = math.sqrt(max(0.0, 0.25 * (sxx - syy) * (sxx - syy) + sxy * sxy))
    lo = pf[PF.LAMBDA_MIN_PX]
    hi = pf[PF.LAMBDA_MAX_PX]
    l1 = min(max(math.sqrt(max(tr + disc, 0.0)), lo), hi)
    l2 = min(max(math.sqrt(max(tr - disc, 0.0)), lo), hi)
    th = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    tf[i, IX_L1] = l1
    tf[i, IX_L2] = l2
    tf[i, IX_TH] = th
    tf[i, TF.COS] = math.cos(th)
    tf[i, TF.SIN] = math.sin(th)
    tf[i, TF.THC] = th
    dx = sd[Seed.DX]
    dy = sd[Seed.DY]
    tf[i, IX_DX] = dx
    tf[i, IX_DY] = dy
    f = pf[PF.SEED_SD_FRACTION]
    fl = pf[PF.SEED_LAMBDA_SD_FRACTION]
    vpos = (f * l1 + 1.0) ** 2
    vlam = (fl * l1 + 0.7) ** 2
    tf[i, OP + 11 * IX_X] = vpos
    tf[i, OP + 11 * IX_Y] = vpos
    tf[i, OP + 11 * IX_L1] = vlam
    tf[i, OP + 11 * IX_L2] = vlam
    tf[i, OP + 11 * IX_DX] = vpos
    tf[i, OP + 11 * IX_DY] = vpos
    if pi[PI.INITIAL_VELOCITY] == InitialVelocity.TIME_SURFACE and sd[Seed.V_OK] > 0.0:
        vx = sd[Seed.VX]
        vy = sd[Seed.VY]
        sp = math.sqrt(vx * vx + vy * vy)
        tf[i, IX_VX] = vx
        tf[i, IX_VY] = vy
        vv = (f * sp + math.sqrt(pf[PF.P0 + IX_VX])) ** 2
        tf[i, OP + 11 * IX_VX] = vv
        tf[i, OP + 11 * IX_VY] = vv
    if sd[Seed.TAU_S] > 0.0 and sd[Seed.N] > 0.0:
        tf[i, TF.DTMEAN] = sd[Seed.TAU_S] / sd[Seed.N]
    r = math.sqrt(pf[PF.CANDIDATE_GATE_THRESHOLD]) * l1 + math.sqrt(dx * dx + dy * dy)
    if r < pf[PF.YOUNG_CANDIDATE_MIN_RADIUS_PX]:
        r = pf[PF.YOUNG_CANDIDATE_MIN_RADIUS_PX]
    tf[i, TF.YOUNG_R] = r
    _refresh_gate(ti, tf, ta, grid, sc, pi, pf, i)
    _note_deadline(ti, tf, sc, pi, pf, i)


#: block length (µs) and EMA weight of the background-rate estimate
BG_BLOCK_US = 10_000
BG_EMA_DIV = 50   # weight 1/50 per 10 ms block: ~0.5 s memory


@njit(inline='always', **KERNEL)
def _count_background(sc, t):
    """Count one unassociated event at ``t`` in the background-rate estimate.

    The rate of each 10 ms block of event time enters an EMA (weight 1/50, so ~0.5 s of
    memory; the first block sets it). Modifies ``sc[SC.BG_T0 / BG_COUNT / BG_RATE_MHZ]``.
    """
    sc[SC.BG_COUNT] += 1
    t0 = sc[SC.BG_T0]
    if t - t0 >= BG_BLOCK_US:
        if sc[SC.STARTED] != 0 and t0 > 0:
            r = sc[SC.BG_COUNT] * 1_000_000_000 // (t - t0)
            if sc[SC.BG_RATE_MHZ] == 0:
                sc[SC.BG_RATE_MHZ] = r
            else:
                sc[SC.BG_RATE_MHZ] += (r - sc[SC.BG_RATE_MHZ]) // BG_EMA_DIV
        sc[SC.BG_T0] = t
        sc[SC.BG_COUNT] = 0


@njit(**KERNEL)
def _delete(ti, tf, ta, grid, sc, pi, i, t, reason, life, counts):
    """Delete slot ``i`` at ``t`` for ``reason`` (a :class:`~aemot_core.outputs.Reason`).

    Unlinks it from its cell, closes its gap in the live list (which stays in track-id
    order), pushes the slot on the free stack and writes a DELETE row. Modifies ``ti`` (slot
    ``i`` and the ``TI.LIVEPOS`` of the later live slots), ``ta`` / ``grid`` (lists), ``sc``
    (``N_LIVE``, ``N_FREE``, ``DELETED``, ``DEL_BASE + reason``, list counts) and ``life`` /
    ``counts``.
    """
    _grid_remove(ti, ta, grid, sc, pi, i)
    glive = pi[PI.G_LIVE]
    n = sc[SC.N_LIVE] - 1
    for pos in range(ti[i, TI.LIVEPOS], n):
        j = grid[glive + pos + 1]
        grid[glive + pos] = j
        ti[j, TI.LIVEPOS] = pos
    grid[glive + n] = -1
    ti[i, TI.LIVEPOS] = -1
    sc[SC.N_LIVE] = n
    ti[i, TI.STATUS] = TrackStatus.EMPTY
    nf = sc[SC.N_FREE]
    grid[pi[PI.G_FREE] + nf] = i
    sc[SC.N_FREE] = nf + 1
    sc[SC.DELETED] += 1
    sc[SC.DEL_BASE + reason] += 1
    _life_row(life, counts, t, ti[i, TI.TID], LifecycleKind.DELETE, reason, tf[i, IX_X],
              tf[i, IX_Y], ti[i, TI.NEV])


@njit(**KERNEL)
def _promote(ti, tf, ta, grid, sc, pi, pf, i, t, reason, life, counts):
    """Make candidate ``i`` valid at ``t`` for ``reason`` and write a PROMOTE row.

    Modifies ``ti[i, TI.STATUS]``, the gate (:func:`_refresh_gate`: ``ta[i]``, ``tf[i, TF.GR]``,
    the cell), ``sc`` (``PROMOTED``, ``MIN_DEADLINE``) and ``life`` / ``counts``.
    """
    if pf[PF.REACQUIRE_US] > 0.0:
        j = _lost_match(ti, tf, grid, sc, pi, pf, i, t)
        if j >= 0:
            _reacquire(ti, tf, ta, grid, sc, pi, pf, i, j, t, life, counts)
            return
    ti[i, TI.STATUS] = TrackStatus.VALID
    sc[SC.PROMOTED] += 1
    _refresh_gate(ti, tf, ta, grid, sc, pi, pf, i)
    _note_deadline(ti, tf, sc, pi, pf, i)
    _life_row(life, counts, t, ti[i, TI.TID], LifecycleKind.PROMOTE, reason, tf[i, IX_X],
              tf[i, IX_Y], ti[i, TI.NEV])


# ----------------------------------------------------------------------------- re-acquisition

@njit(**KERNEL)
def _lose(ti, ta, grid, sc, pi, i, t, reason):
    """A valid track ended at ``t`` for ``reason``: keep it LOST for re-acquisition.

    Out of the grid (no event associates to it, no sample is written for it), still in the live
    list (its slot and id are kept); deleted with ``reason`` if not re-acquired within
    ``reacquire_ms``. Modifies ``ti[i]`` (status, ``TI.TLOST``, ``TI.LOSTWHY``), the grid lists
    and ``sc`` (their counts).
    """
    _grid_remove(ti, ta, grid, sc, pi, i)
    ti[i, TI.STATUS] = TrackStatus.LOST
    ti[i, TI.TLOST] = t
    ti[i, TI.LOSTWHY] = reason


@njit(**KERNEL)
def _reject_valid(ti, tf, ta, grid, sc, pi, pf, i, t, reason, life, counts):
    """A verdict rejected valid track ``i``: LOST (``reacquire_rejected``, re-acquisition on)
    or deleted with ``reason``. Modifies what :func:`_lose` / :func:`_delete` modify."""
    if pi[PI.REACQUIRE_REJECTED] != 0 and pf[PF.REACQUIRE_US] > 0.0:
        _lose(ti, ta, grid, sc, pi, i, t, reason)
        _note_deadline(ti, tf, sc, pi, pf, i)
    else:
        _delete(ti, tf, ta, grid, sc, pi, i, t, reason, life, counts)


@njit(**KERNEL)
def _lost_match(ti, tf, grid, sc, pi, pf, i, t):
    """The LOST track candidate ``i`` (about to be promoted at ``t``) continues, or -1.

    A lost track ``j`` matches when the candidate's centre lies in ``j``'s gate around its
    prediction ``p_j + v_j dt`` (dt = t - its last event), the gate's covariance being
    Λ_j² + P_pp + P_vv dt² (isotropic share of the velocity uncertainty); the smallest
    normalised distance wins (ties: the lower id). Reads the live list and the tracks' state.
    """
    glive = pi[PI.G_LIVE]
    best = -1
    best_m = pf[PF.GATE_THRESHOLD]
    cx = tf[i, IX_X]
    cy = tf[i, IX_Y]
    for k in range(sc[SC.N_LIVE]):
        j = grid[glive + k]
        if ti[j, TI.STATUS] != TrackStatus.LOST:
            continue
        dt = (t - ti[j, TI.TLAST]) * 1e-6
        ex = cx - (tf[j, IX_X] + tf[j, IX_VX] * dt)
        ey = cy - (tf[j, IX_Y] + tf[j, IX_VY] * dt)
        c = math.cos(tf[j, IX_TH])
        s = math.sin(tf[j, IX_TH])
        l1 = tf[j, IX_L1]
        l2 = tf[j, IX_L2]
        grow = 0.5 * (tf[j, OP + 11 * IX_VX] + tf[j, OP + 11 * IX_VY]) * dt * dt
        a11 = c * c * l1 * l1 + s * s * l2 * l2 + tf[j, OP + 11 * IX_X] + grow
        a12 = c * s * (l1 * l1 - l2 * l2) + tf[j, OP + 1]
        a22 = s * s * l1 * l1 + c * c * l2 * l2 + tf[j, OP + 11 * IX_Y] + grow
        det = a11 * a22 - a12 * a12
        if det <= 0.0:
            continue
        m = (a22 * ex * ex - 2.0 * a12 * ex * ey + a11 * ey * ey) / det
        if m < best_m:
            best_m = m
            best = j
    return best


@njit(**KERNEL)
def _reacquire(ti, tf, ta, grid, sc, pi, pf, i, j, t, life, counts):
    """Candidate ``i`` continues lost track ``j``: ``j`` takes ``i``'s state and is valid again.

    The candidate's filter, patch, ring and verdict state move into slot ``j`` (which keeps its
    id, creation time, request sequence and place in the live list, so the list stays in id
    order); slot ``i`` is deleted (a DELETE row, reason ``REACQUIRED``) and ``j`` gets a PROMOTE
    row (reason ``REACQUIRED``). Modifies both slots, the grid, ``sc`` and ``life`` / ``counts``.
    """
    for q in range(tf.shape[1]):
        tf[j, q] = tf[i, q]
    for col in (TI.TLAST, TI.NEV, TI.NSINCE, TI.RHEAD, TI.RCOUNT, TI.PTAU, TI.PN, TI.VHEAD,
                TI.VCOUNT, TI.CROWDED, TI.MODEPIX, TI.MODEHITS, TI.TVERDICT, TI.MODEVOTE):
        ti[j, col] = ti[i, col]
    for q in range(OV, ti.shape[1]):
        ti[j, q] = ti[i, q]
    ti[j, TI.TLOST] = 0
    _delete(ti, tf, ta, grid, sc, pi, i, t, Reason.REACQUIRED, life, counts)
    ti[j, TI.STATUS] = TrackStatus.VALID
    sc[SC.REACQUIRED] += 1
    _refresh_gate(ti, tf, ta, grid, sc, pi, pf, j)
    _note_deadline(ti, tf, sc, pi, pf, j)
    _life_row(life, counts, t, ti[j, TI.TID], LifecycleKind.PROMOTE, Reason.REACQUIRED,
              tf[j, IX_X], tf[j, IX_Y], ti[j, TI.NEV])


# ----------------------------------------------------------------------------- births

@njit(inline='always', **KERNEL)
def _seed_stands_out(sc, pi, pf, sd):
    """Whether a footprint's pixel rate per area is ``seed_min_contrast`` x the background's.

    Rate: footprint pixels / tau; area: the 2-sigma ellipse, 4 pi sqrt(det Σ) (+ a quarter
    pixel). True while no background rate is known yet. Reads ``sc`` and ``sd``.
    """
    rho = _background_density(sc, pi)
    if rho <= 0.0:
        return True
    det = sd[Seed.SXX] * sd[Seed.SYY] - sd[Seed.SXY] * sd[Seed.SXY]
    area = 4.0 * math.pi * math.sqrt(max(det, 0.0) + 0.0625)
    return sd[Seed.N] >= pf[PF.SEED_MIN_CONTRAST] * rho * area * sd[Seed.TAU_S]


@njit(inline='always', **KERNEL)
def _detect(ti, tf, ta, grid, sc, pi, pf, sae_t, sae_init, flow, flow_set, tile_t, xi, yi, sig, t,
            life, counts, ages, sd):
    """An unassociated event: write it to the SAE and, every ``cadence_events``-th, detect.

    With ``tile_min_gap_ms``, an event whose ``TILE_PX`` tile had no attempt for that long is
    attempted too (``tile_t`` records each tile's last attempt). A detection
    (:func:`aemot_core.detector.detector_event`) creates a candidate while the bank has room: at the event (velocity zero or along the flow direction) with
    ``seed = point``; with ``seed = footprint`` from the footprint the detection found
    (:func:`aemot_core.detector.seed_footprint`, :func:`_seed`), unless that footprint does not
    stand out of the background (``seed_min_contrast``). The event also counts towards the
    background rate (:func:`_count_background`). Modifies ``sc`` (``UNASSOCIATED``,
    ``N_UNASSOC``, ``DETECT_ATTEMPTS``, the background estimate), the detector maps, the
    scratch ``ages`` / ``sd``, and on a detection what :func:`_create` / :func:`_seed` modify.
    """
    sc[SC.UNASSOCIATED] += 1
    _count_background(sc, t)
    pol = pi[PI.DETECTOR_POLARITY]
    if pi[PI.DETECTOR_ENABLED] and (pol == DetectorPolarity.ALL or (pol > 0) == (sig > 0)):
        sae_t[yi, xi] = t
        sae_init[yi, xi] = SAE_ON if sig > 0 else SAE_OFF
        sc[SC.N_UNASSOC] += 1
        due = sc[SC.N_UNASSOC] >= pi[PI.CADENCE_EVENTS]
        if due:
            sc[SC.N_UNASSOC] = 0
        gap = pi[PI.TILE_MIN_GAP_US]
        if gap > 0:
            # a tile quiet for gap_us gets an attempt at this event whatever the stream-wide
            # cadence (sparse sources in sparse tiles are not starved by busy ones)
            ty = yi // TILE_PX
            tx = xi // TILE_PX
            if due or t - tile_t[ty, tx] >= gap:
                tile_t[ty, tx] = t
                due = True
        if due:
            if sc[SC.N_LIVE] < pi[PI.MAX_TRACKS]:
                sc[SC.DETECT_ATTEMPTS] += 1
                fired, fvx, fvy = detector_event(
                    sae_t, sae_init, flow, flow_set, xi, yi, t, pi[PI.HALF_WINDOW_PX],
                    pf[PF.RECENCY_RATE_PER_S], pi[PI.MIN_CONTRIBUTIONS], pi[PI.MIN_ACTIVE_PIXELS],
                    pf[PF.DETECTION_THRESHOLD], pf[PF.MIN_ANISOTROPY])
                if not fired:
                    return
                vx0 = 0.0
                vy0 = 0.0
                if pi[PI.INITIAL_VELOCITY] == InitialVelocity.FLOW_DIRECTION:
                    vx0 = fvx * pf[PF.INITIAL_SPEED_PX_PER_S]
                    vy0 = fvy * pf[PF.INITIAL_SPEED_PX_PER_S]
                if not pi[PI.SEED_FOOTPRINT]:
                    _create(ti, tf, ta, grid, sc, pi, pf, t, float(xi), float(yi), vx0, vy0,
                            Reason.DETECTED, life, counts)
                    return
                if not seed_footprint(sae_t, sae_init, xi, yi, t, pi[PI.HALF_WINDOW_PX],
                                      pi[PI.SEED_MAX_RADIUS_PX], pi[PI.SEED_PIXELS],
                                      pi[PI.SEED_MAX_AGE_US], ages, sd):
                    return
                if pf[PF.SEED_MIN_CONTRAST] > 0.0 and not _seed_stands_out(sc, pi, pf, sd):
                    return
                i = _create(ti, tf, ta, grid, sc, pi, pf, t, sd[Seed.CX], sd[Seed.CY], 0.0, 0.0,
                            Reason.DETECTED, life, counts)
                if i >= 0:
                    _seed(ti, tf, ta, grid, sc, pi, pf, i, sd)


# ----------------------------------------------------------------------------- state checks

@njit(inline='always', **KERNEL)
def _state_check(tf, pi, pf, i):
    """Reason to delete slot ``i`` from its state alone, or 0. Reads ``tf[i]``; modifies nothing.

    Non-finite state (``NUMERIC``), centre within ``border_margin_px`` of the edge
    (``OUT_OF_FRAME``), or an axis ratio above ``max_lambda_ratio`` (``DEGENERATE_SHAPE``).
    """
    # one test for all: a NaN or inf anywhere makes the sum non-finite (finite values of a
    # working filter are far from overflowing it)
    tot = tf[i, OP] + tf[i, OP + 11]
    for j in range(10):
        tot += tf[i, j]
    if not math.isfinite(tot):
        return Reason.NUMERIC
    m = pf[PF.BORDER_MARGIN_PX]
    px = tf[i, IX_X]
    py = tf[i, IX_Y]
    # reference: p_x < 1 or p_x > W - 1 (margin 1 px)
    if px < m or px > pi[PI.WIDTH] - m or py < m or py > pi[PI.HEIGHT] - m:
        return Reason.OUT_OF_FRAME
    l1 = tf[i, IX_L1]
    l2 = tf[i, IX_L2]
    mr = pf[PF.MAX_LAMBDA_RATIO]
    if l1 > mr * l2 or l2 > mr * l1:
        return Reason.DEGENERATE_SHAPE
    return 0


@njit(inline='always', **KERNEL)
def _touch(ti, tf, ta, grid, sc, pi, pf, i, ex, ey, sigma, t, act_t):
    """Bookkeeping after a predict or predict + update of slot ``i`` with one event.

    Adds the event to the patch (centred on the post-filter position), counts it, checks the
    state and refreshes the gate. Modifies ``ti[i]`` (``NEV``, ``NSINCE``, patch clock),
    ``tf[i]`` (patch) and, unless a check fails, the gate (:func:`_refresh_gate`).

    Returns
    -------
    action : Touch
        What the caller does next.
    reason : int
        The :class:`~aemot_core.outputs.Reason` with ``Touch.DELETE``, else 0.
    """
    _patch_add(ti, tf, pi, pf, i, ex, ey, sigma, t)
    _count_pixel(ti, pi, i, ex, ey)
    ti[i, TI.NEV] += 1
    ti[i, TI.NSINCE] += 1
    reason = _state_check(tf, pi, pf, i)
    if reason != 0:
        return Touch.DELETE, reason
    f = pf[PF.RATE_DROP_FACTOR]
    if f > 0.0 and ti[i, TI.NEV] > RATE_DROP_MIN_EVENTS and \
            tf[i, TF.DTFAST] > f * tf[i, TF.DTMEAN]:
        return Touch.DELETE, Reason.RATE_TIMEOUT
    _refresh_gate(ti, tf, ta, grid, sc, pi, pf, i)
    rule = pi[PI.VALIDATION_MODE_RULE] != 0
    buffered = pi[PI.RULE_PROMOTION_BUFFERED] != 0
    candidate = ti[i, TI.STATUS] == TrackStatus.CANDIDATE
    if rule and not buffered and candidate and _promotable(ti, pf, i) and \
            _rule_holds(ti, tf, sc, pi, pf, i) and \
            _stands_out_locally(ti, tf, pi, pf, act_t, i, t):
        return Touch.PROMOTE, 0
    nev = ti[i, TI.NEV]
    rule_due = False
    if rule and buffered:
        gap = pi[PI.RULE_VERDICT_MAX_GAP_US]
        every = pi[PI.RULE_VERDICT_EVENTS]
        # by count, and for slow emitting candidates by time - once the first count's worth has
        # been seen (valid tracks by count only: a slow one rides out a short excursion)
        rule_due = nev % every == 0 or (gap > 0 and candidate and nev > every and
                                        t - ti[i, TI.TVERDICT] >= gap)
        if rule_due:
            ti[i, TI.TVERDICT] = t
    request_due = ti[i, TI.NSINCE] >= pi[PI.PATCH_EVENTS] or \
        (pi[PI.EARLY_REQUESTS] != 0 and candidate and (nev == 10 or nev == 20 or nev == 40))
    if request_due:
        ti[i, TI.NSINCE] = 0
        if pi[PI.EMIT_PATCHES]:
            return (Touch.REQUEST_AND_VERDICT if rule_due else Touch.REQUEST), 0
    return (Touch.VERDICT if rule_due else Touch.KEEP), 0


@njit(inline='always', **KERNEL)
def _manage_touched(ti, tf, ta, grid, sc, pi, pf, i, ex, ey, sig, t, k_global, life, reqs,
                    patches, counts, act_t):
    """Manage slot ``i`` after it got an event: :func:`_touch`, then act on its answer.

    Delete (a failed state check), or lower the stream's deadline bound and then promote (the
    immediate rule), emit a patch request and/or apply a rule verdict. Reads ``act_t`` (every
    pixel's last event) for the rule's local contrast. Modifies what those
    modify (the track, ``grid``, ``sc``, ``life`` / ``reqs`` / ``patches`` with ``counts``).
    Returns True when a patch request was written.
    """
    act, reason = _touch(ti, tf, ta, grid, sc, pi, pf, i, ex, ey, sig, t, act_t)
    if act == Touch.DELETE:
        _delete(ti, tf, ta, grid, sc, pi, i, t, reason, life, counts)
        return False
    _note_deadline(ti, tf, sc, pi, pf, i)
    if act == Touch.PROMOTE:
        _promote(ti, tf, ta, grid, sc, pi, pf, i, t, Reason.RULE_ACCEPT, life, counts)
        return False
    produced = False
    if act == Touch.REQUEST or act == Touch.REQUEST_AND_VERDICT:
        _request(ti, tf, pi, pf, i, t, k_global, reqs, patches, counts, sc)
        produced = True
    if act == Touch.VERDICT or act == Touch.REQUEST_AND_VERDICT:
        ok = _rule_holds(ti, tf, sc, pi, pf, i) and \
            _stands_out_locally(ti, tf, pi, pf, act_t, i, t)
        _apply_verdict(ti, tf, ta, grid, sc, pi, pf, i, ti[i, TI.TID], 1.0 if ok else 0.0, t,
                       life, counts, True)
    return produced


# ----------------------------------------------------------------------------- timeouts

@njit(inline='always', **KERNEL)
def _timeouts(ti, tf, pi, pf, i):
    """Inactivity thresholds of slot ``i`` (µs): ``(fixed, rate)``, inf where a rule is off.

    With ``timeouts = rate`` the one threshold is returned as ``fixed`` (its reason is
    ``TIMEOUT``). Reads ``ti[i]`` (status, events), ``tf[i, TF.DTMEAN]``; modifies nothing.
    """
    n = ti[i, TI.NEV]
    dtm_us = tf[i, TF.DTMEAN] * 1e6
    fixed = np.inf
    rate = np.inf
    if ti[i, TI.STATUS] == TrackStatus.LOST:
        # it ends reacquire_ms after it was lost
        return float(ti[i, TI.TLOST] - ti[i, TI.TLAST]) + pf[PF.REACQUIRE_US], rate
    if pi[PI.TIMEOUTS_RATE]:
        # one threshold: factor x the track's own mean interval, within [min, max]; a
        # candidate with no interval yet (started at a point) has the fixed candidate timeout
        if dtm_us <= 0.0:
            return pf[PF.CANDIDATE_TIMEOUT_US], rate
        if ti[i, TI.STATUS] == TrackStatus.VALID:
            thr = pf[PF.VALID_RATE_TIMEOUT_FACTOR] * dtm_us
        else:
            thr = pf[PF.CANDIDATE_RATE_TIMEOUT_FACTOR] * dtm_us
        thr = min(max(thr, pf[PF.TIMEOUT_MIN_US]), pf[PF.TIMEOUT_MAX_US])
        return thr, rate
    if ti[i, TI.STATUS] == TrackStatus.VALID:
        if n > pi[PI.MIN_EVENTS_FOR_TIMEOUT]:
            fixed = pf[PF.VALID_TIMEOUT_US]
            if dtm_us > 0.0:
                rate = pf[PF.VALID_RATE_TIMEOUT_FACTOR] * dtm_us
    else:
        fixed = pf[PF.CANDIDATE_TIMEOUT_US]
        if not pi[PI.VALIDATION_MODE_RULE] and n > pi[PI.MIN_EVENTS_FOR_TIMEOUT] and dtm_us > 0.0:
            rate = pf[PF.CANDIDATE_RATE_TIMEOUT_FACTOR] * dtm_us
    return fixed, rate


@njit(**KERNEL)
def _timeout_check(ti, tf, pi, pf, i, t_now):
    """Reason to delete slot ``i`` for inactivity at ``t_now``, or 0 (fixed timeout first).

    Reads as :func:`_timeouts` and ``ti[i, TI.TLAST]``; modifies nothing.
    """
    gap = float(t_now - ti[i, TI.TLAST])
    fixed, rate = _timeouts(ti, tf, pi, pf, i)
    if gap > fixed:
        return Reason.TIMEOUT
    if gap > rate:
        return Reason.RATE_TIMEOUT
    return 0


@njit(inline='always', **KERNEL)
def _deadline(ti, tf, pi, pf, i):
    """Latest evaluation time (µs) at which :func:`_timeout_check` cannot yet fire for slot ``i``.

    A timeout fires when ``t_now - t_last > thr`` for an integer gap and a real threshold, i.e.
    exactly when ``t_now > t_last + floor(thr)``. ``NO_DEADLINE`` when no rule applies. Reads
    as :func:`_timeout_check`; modifies nothing.
    """
    fixed, rate = _timeouts(ti, tf, pi, pf, i)
    thr = min(fixed, rate)
    if not (thr < 1e18):
        return NO_DEADLINE
    return ti[i, TI.TLAST] + int(math.floor(thr))


@njit(inline='always', **KERNEL)
def _note_deadline(ti, tf, sc, pi, pf, i):
    """Lower the stream's evaluation bound to slot ``i``'s deadline after its state changed.

    Modifies ``sc[SC.MIN_DEADLINE]`` (only ever lowers it; :func:`_evaluate` recomputes it).
    """
    d = _deadline(ti, tf, pi, pf, i)
    if d < sc[SC.MIN_DEADLINE]:
        sc[SC.MIN_DEADLINE] = d


@njit(**KERNEL)
def _evaluate(ti, tf, ta, grid, sc, pi, pf, t_now, life, counts):
    """Timeout checks at tick ``t_now``, in track-id order; recomputes ``sc[SC.MIN_DEADLINE]``.

    Modifies what :func:`_delete` modifies for every timed-out track, and
    ``sc[SC.MIN_DEADLINE]`` (the smallest deadline of the tracks left).
    """
    glive = pi[PI.G_LIVE]
    lo = NO_DEADLINE
    k = 0
    while k < sc[SC.N_LIVE]:   # in track-id order; a deletion closes the gap at k
        i = grid[glive + k]
        reason = _timeout_check(ti, tf, pi, pf, i, t_now)
        if reason != 0:
            if ti[i, TI.STATUS] == TrackStatus.VALID and pf[PF.REACQUIRE_US] > 0.0:
                _lose(ti, ta, grid, sc, pi, i, t_now, reason)
                d = _deadline(ti, tf, pi, pf, i)
                if d < lo:
                    lo = d
                k += 1
                continue
            _delete(ti, tf, ta, grid, sc, pi, i, t_now, ti[i, TI.LOSTWHY]
                    if ti[i, TI.STATUS] == TrackStatus.LOST else reason, life, counts)
            continue
        d = _deadline(ti, tf, pi, pf, i)
        if d < lo:
            lo = d
        k += 1
    sc[SC.MIN_DEADLINE] = lo


@njit(**KERNEL)
def _crowding(ti, tf, grid, sc, pi, pf):
    """Flag the valid tracks whose gate overlaps another valid track's gate (``TI.CROWDED``).

    Gates are compared by their bounding circles (``TF.GR``, radius including the polarity
    offset); a pair is flagged only if it would separate within ``coast_max_s`` at its
    relative speed, and (``coast_crowded = converging``) only while the two approach each
    other. Pairwise over the valid tracks, so independent of the spatial grid. Reads the live
    tracks' ``tf`` (position, velocity, ``TF.GR``) and status; modifies ``ti[:, TI.CROWDED]``.
    """
    glive = pi[PI.G_LIVE]
    n = sc[SC.N_LIVE]
    for k in range(n):
        ti[grid[glive + k], TI.CROWDED] = 0
    tmax = pf[PF.COAST_MAX_S]
    for ka in range(n):
        ia = grid[glive + ka]
        if ti[ia, TI.STATUS] != TrackStatus.VALID:
            continue
        xa = tf[ia, IX_X]
        ya = tf[ia, IX_Y]
        ra = tf[ia, TF.GR]
        for kb in range(ka + 1, n):
            ib = grid[glive + kb]
            if ti[ib, TI.STATUS] != TrackStatus.VALID:
                continue
            dx = xa - tf[ib, IX_X]
            dy = ya - tf[ib, IX_Y]
            r = ra + tf[ib, TF.GR]
            if dx * dx + dy * dy < r * r:
                wx = tf[ia, IX_VX] - tf[ib, IX_VX]
                wy = tf[ia, IX_VY] - tf[ib, IX_VY]
                if 4.0 * r * r < tmax * tmax * (wx * wx + wy * wy) and \
                        (pi[PI.COAST_CROWDED] == CoastCrowded.OVERLAP or dx * wx + dy * wy < 0.0):
                    ti[ia, TI.CROWDED] = 1
                    ti[ib, TI.CROWDED] = 1


# ----------------------------------------------------------------------------- verdicts

@njit(inline='always', **KERNEL)
def _count_pixel(ti, pi, i, ex, ey):
    """Count an event's pixel in slot ``i``'s majority vote (Boyer-Moore) over its pixels.

    A pixel holding more than half of the track's events ends up as ``TI.MODEPIX``, and
    ``TI.MODEHITS`` counts the events it got since it became the candidate. Modifies
    ``ti[i, TI.MODEPIX / MODEVOTE / MODEHITS]``.
    """
    pix = int(ey) * pi[PI.WIDTH] + int(ex)
    if pix == ti[i, TI.MODEPIX]:
        ti[i, TI.MODEVOTE] += 1
        ti[i, TI.MODEHITS] += 1
    elif ti[i, TI.MODEVOTE] == 0:
        ti[i, TI.MODEPIX] = pix
        ti[i, TI.MODEVOTE] = 1
        ti[i, TI.MODEHITS] = 1
    else:
        ti[i, TI.MODEVOTE] -= 1


@njit(inline='always', **KERNEL)
def _promotable(ti, pf, i):
    """False while more than ``max_pixel_share`` of slot ``i``'s events hit one pixel.

    A hot pixel is no object: its track's events nearly all come from one pixel, with some
    noise in its gate. Reads ``ti[i]``; modifies nothing.
    """
    return ti[i, TI.MODEHITS] <= pf[PF.MAX_PIXEL_SHARE] * ti[i, TI.NEV]


@njit(**KERNEL)
def _rule_holds(ti, tf, sc, pi, pf, i):
    """The paper's without-classifier test: small position covariance, small blob, speed.

    With ``rule_min_contrast`` a candidate also needs its event rate (1 / mean interval) to be
    at least that many times the background density (:func:`_background_density`) times its
    2-sigma area 4 pi λ1 λ2 (+ a quarter pixel); a valid track needs only
    ``rule_keep_contrast_fraction`` of that (hysteresis: a dim star whose blob widens for a
    while stays tracked, a track that swallowed diffuse clutter does not). Reads ``tf[i]``, ``ti[i, TI.NEV]`` and ``sc``;
    modifies nothing.
    """
    kappa = pf[PF.RULE_MIN_CONTRAST]
    if ti[i, TI.STATUS] == TrackStatus.VALID:
        kappa *= pf[PF.RULE_KEEP_CONTRAST_FRACTION]
    if kappa > 0.0:
        dtm = tf[i, TF.DTMEAN]
        if dtm <= 0.0:
            return False
        area = 4.0 * math.pi * (tf[i, IX_L1] * tf[i, IX_L2] + 0.0625)
        if 1.0 < dtm * kappa * _background_density(sc, pi) * area:
            return False
    vx = tf[i, IX_VX]
    vy = tf[i, IX_VY]
    pvar = pf[PF.RULE_MAX_POS_VAR_PX2]
    fr = pf[PF.RULE_MAX_POS_SD_FRACTION]
    if fr > 0.0:
        sd = fr * max(tf[i, IX_L1], tf[i, IX_L2])
        if sd * sd > pvar:
            pvar = sd * sd
    lam = pf[PF.RULE_MAX_LAMBDA_PX]
    return (tf[i, OP] < pvar and tf[i, OP + 11] < pvar
            and tf[i, IX_L1] < lam and tf[i, IX_L2] < lam
            and ti[i, TI.NEV] >= pi[PI.RULE_MIN_EVENTS]
            and math.sqrt(vx * vx + vy * vy) >= pf[PF.RULE_MIN_SPEED_PX_PER_S])


#: the local contrast's window: the time the track takes to emit this many events
LOCAL_WINDOW_EVENTS = 16
#: the ring is sampled on a lattice of at most (2 x this + 1)² points (cost bound for big tracks)
LOCAL_RING_SAMPLES = 8


@njit(**KERNEL)
def _stands_out_locally(ti, tf, pi, pf, act_t, i, t):
    """Whether slot ``i`` is ``rule_min_local_contrast`` times denser than its surroundings.

    Compares the track's events per second per pixel (1 / mean interval over its 2-sigma area
    4 pi λ1 λ2 + a quarter pixel) with the events around it (of any track or none): the pixels
    of ``act_t`` that fired within the last ``LOCAL_WINDOW_EVENTS`` mean intervals in the square ring between
    half-sizes r = ceil(2 λmax + 1) and 2 r (sampled every ``2 r // LOCAL_RING_SAMPLES`` px,
    so at most 17 x 17 reads). The mean interval cancels: the test is ``active x kappa
    x area <= ring pixels x LOCAL_WINDOW_EVENTS``. Valid tracks always pass (one on part of a
    large object, e.g. a walking person's torso, has the rest of the object in its ring). Pixel counts (not events) make the ring's rate a lower
    bound, so a busy surrounding is underestimated, never overestimated. Reads ``ti[i]``,
    ``tf[i]`` and ``act_t``; modifies nothing.
    """
    kappa = pf[PF.RULE_MIN_LOCAL_CONTRAST]
    if kappa <= 0.0 or ti[i, TI.STATUS] == TrackStatus.VALID:
        return True
    dtm = tf[i, TF.DTMEAN]
    if dtm <= 0.0:
        return False
    l1 = tf[i, IX_L1]
    l2 = tf[i, IX_L2]
    r_in = int(math.ceil(2.0 * max(l1, l2) + 1.0))
    r_out = 2 * r_in
    step = max(1, r_out // LOCAL_RING_SAMPLES)
    window = LOCAL_WINDOW_EVENTS * dtm * 1e6   # µs, like the SAE
    cx = int(math.floor(tf[i, IX_X] + 0.5))
    cy = int(math.floor(tf[i, IX_Y] + 0.5))
    w = pi[PI.WIDTH]
    h = pi[PI.HEIGHT]
    ring = 0
    active = 0
    for dy in range(-r_out, r_out + 1, step):
        y = cy + dy
        if y < 0 or y >= h:
            continue
        for dx in range(-r_out, r_out + 1, step):
            if abs(dx) <= r_in and abs(dy) <= r_in:
                continue
            x = cx + dx
            if x < 0 or x >= w:
                continue
            ring += 1
            a = act_t[y, x]
            if a != 0 and t - a < window:
                active += 1
    if ring == 0:
        return True
    area = 4.0 * math.pi * (l1 * l2 + 0.0625)
    return active * kappa * area <= ring * LOCAL_WINDOW_EVENTS


@njit(**KERNEL)
def _apply_verdict(ti, tf, ta, grid, sc, pi, pf, slot, track_id, prob, t_now, life, counts,
                   by_rule):
    """Push one verdict into a track's FIFO and apply the decision rules.

    A full FIFO promotes a candidate when all its verdicts are positive and deletes it when
    none are (or, with ``candidate_reject = majority``, at most half); a valid track is
    deleted when all are negative. Modifies ``ti[slot]`` (FIFO), ``sc`` (``VERDICTS`` or
    ``VERDICTS_STALE``) and what :func:`_promote` / :func:`_delete` modify.

    ``by_rule``: the verdict came from the without-classifier rule, so its promotions and
    deletions carry ``RULE_ACCEPT`` / ``RULE_REJECT`` (else ``CLASSIFIER_*``).

    Returns
    -------
    Verdict
    """
    if slot < 0 or ti[slot, TI.STATUS] == TrackStatus.EMPTY or \
            ti[slot, TI.STATUS] == TrackStatus.LOST or ti[slot, TI.TID] != track_id:
        sc[SC.VERDICTS_STALE] += 1
        return Verdict.STALE
    sc[SC.VERDICTS] += 1
    i = slot
    B = pi[PI.BUFFER_SIZE]
    h = ti[i, TI.VHEAD]
    bit = 1 if prob >= pf[PF.VALIDATION_THRESHOLD] else 0
    if bit and pi[PI.CLASSIFIER_AND_RULE] and not pi[PI.VALIDATION_MODE_RULE] and \
            not _rule_holds(ti, tf, sc, pi, pf, i):
        bit = 0
    accept = Reason.RULE_ACCEPT if by_rule else Reason.CLASSIFIER_ACCEPT
    reject = Reason.RULE_REJECT if by_rule else Reason.CLASSIFIER_REJECT
    if pi[PI.PROMOTION_EVIDENCE]:
        return _weigh_verdict(ti, tf, ta, grid, sc, pi, pf, i, prob, bit, t_now, life, counts,
                              accept, reject)
    ti[i, OV + h] = bit
    ti[i, TI.VHEAD] = (h + 1) % B
    if ti[i, TI.VCOUNT] < B:
        ti[i, TI.VCOUNT] += 1
    if ti[i, TI.VCOUNT] < B:
        return Verdict.RECORDED
    tot = 0
    for j in range(B):
        tot += ti[i, OV + j]
    if ti[i, TI.STATUS] == TrackStatus.VALID:
        if tot == 0:
            _reject_valid(ti, tf, ta, grid, sc, pi, pf, i, t_now, reject, life, counts)
            return Verdict.DELETED
        return Verdict.RECORDED
    if tot == B and _promotable(ti, pf, i):
        _promote(ti, tf, ta, grid, sc, pi, pf, i, t_now, accept, life, counts)
        return Verdict.PROMOTED
    if (pi[PI.CANDIDATE_REJECT_MAJORITY] and 2 * tot <= B) or tot == 0:
        _delete(ti, tf, ta, grid, sc, pi, i, t_now, reject, life, counts)
        return Verdict.DELETED
    return Verdict.RECORDED


@njit(inline='always', **KERNEL)
def _llr(pf, prob, bit):
    """A verdict's log-likelihood ratio for ``promotion = evidence``.

    ``logit(prob) - logit(threshold)`` (so a probability at the threshold is neutral), clipped
    to +-``evidence_clip``; a probability of exactly 0 or 1 (a rule verdict) gives the clip; a
    vetoed positive (``bit`` = 0, ``classifier_and_rule``) counts as a confident negative.
    Reads ``pf``.
    """
    cl = pf[PF.EVIDENCE_CLIP]
    if bit == 0 and prob >= pf[PF.VALIDATION_THRESHOLD]:
        return -cl
    if prob >= 1.0:
        return cl
    if prob <= 0.0:
        return -cl
    thr = pf[PF.VALIDATION_THRESHOLD]
    thr = min(max(thr, 1e-6), 1.0 - 1e-6)
    v = math.log(prob / (1.0 - prob)) - math.log(thr / (1.0 - thr))
    return min(max(v, -cl), cl)


@njit(**KERNEL)
def _weigh_verdict(ti, tf, ta, grid, sc, pi, pf, i, prob, bit, t_now, life, counts, accept,
                   reject):
    """``promotion = evidence``: add a verdict's weight to slot ``i``'s evidence and decide.

    A candidate is promoted when its evidence reaches ``evidence_promote`` (and its events are
    diverse enough, :func:`_promotable`) and deleted at ``-evidence_reject``; a valid track's
    evidence is capped at ``evidence_promote`` and it is deleted at ``-evidence_reject``.
    Modifies ``tf[i, TF.EVIDENCE]`` and what :func:`_promote` / :func:`_delete` modify.
    Returns a :class:`Verdict`.
    """
    ev = tf[i, TF.EVIDENCE] + _llr(pf, prob, bit)
    top = pf[PF.EVIDENCE_PROMOTE]
    if ti[i, TI.STATUS] == TrackStatus.VALID:
        tf[i, TF.EVIDENCE] = min(ev, top)
        if ev <= -pf[PF.EVIDENCE_REJECT]:
            _reject_valid(ti, tf, ta, grid, sc, pi, pf, i, t_now, reject, life, counts)
            return Verdict.DELETED
        return Verdict.RECORDED
    tf[i, TF.EVIDENCE] = ev
    if ev >= top and _promotable(ti, pf, i):
        tf[i, TF.EVIDENCE] = top
        _promote(ti, tf, ta, grid, sc, pi, pf, i, t_now, accept, life, counts)
        return Verdict.PROMOTED
    if ev <= -pf[PF.EVIDENCE_REJECT]:
        _delete(ti, tf, ta, grid, sc, pi, i, t_now, reject, life, counts)
        return Verdict.DELETED
    return Verdict.RECORDED


@njit(**KERNEL)
def apply_verdicts(ti, tf, ta, grid, sc, pi, pf, ids, probs, t_now, life, counts):
    """Apply many verdicts in order (slot lookup by track id over the live list).

    ``ids`` int64 (n,) track ids, ``probs`` float64 (n,) probabilities, ``t_now`` the time
    stamped on the rows they cause. Modifies what :func:`_apply_verdict` modifies.
    """
    glive = pi[PI.G_LIVE]
    for j in range(ids.shape[0]):
        slot = -1
        tid = ids[j]
        for k in range(sc[SC.N_LIVE]):
            i = grid[glive + k]
            if ti[i, TI.TID] == tid:
                slot = i
                break
        _apply_verdict(ti, tf, ta, grid, sc, pi, pf, slot, tid, probs[j], t_now, life, counts,
                       False)
