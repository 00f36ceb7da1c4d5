"""The per-event AEMOT driver (numba). Private: use :class:`aemot_core.tracker.Tracker`.

Per event, in this order (reference-algorithm §1, with the documented fixes):

1. sample ticks and evaluation ticks whose time has come (``t_tick <= t``) run first, so a
   sample at tick T reflects every event with t < T; evaluation applies the timeouts;
2. association against valid tracks, then (only if none matched) candidates;
3. exactly one match: EKF predict + update; several: predict-only on *the matched tracks*
   (bug B1 not reproduced); none: the event goes to the SAE and, every
   ``cadence_events``-th time, to the detector, which may create a candidate;
4. the nearest-track clock refresh (option);
5. per touched track: patch insertion, counters, state checks (numeric, out of frame,
   degenerate shape), the without-classifier promotion rule, and a patch request every
   ``patch_events`` events.

The driver stops early (returning the number of events consumed) when an output buffer could
overflow or, on request, right after an event that produced a patch request; the caller then
drains the buffers and calls again. All state lives in the caller's arrays, so splitting a
stream anywhere gives identical results.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from aemot_core import _jitcache

_jitcache.check()

from aemot_core.detector import detector_event
from aemot_core.ekf import (
    IX_DX, IX_DY, IX_L1, IX_L2, IX_TH, IX_VX, IX_VY, IX_X, IX_Y, canonical_shape, ekf_predict,
    ekf_update,
)
from aemot_core.outputs import PATCH_SIZE
from aemot_core.tracks import (
    F_DTMEAN, F_ER, F_GA, F_GB, F_GC, F_GR, I_CELL, I_LIVEPOS, I_NEV, I_NSINCE, I_NXT, I_PN,
    I_PRV, I_PTAU, I_RCOUNT, I_REQSEQ, I_RHEAD, I_STATUS, I_TCREATED, I_TID, I_TLAST, I_VCOUNT,
    I_VHEAD, SC_CREATED, SC_DEL_BASE, SC_DELETED, SC_DETECT_ATTEMPTS, SC_EVENT_INDEX,
    SC_LAST_T, SC_N_FREE, SC_N_LIVE, SC_N_UNASSOC, SC_NEXT_EVAL, SC_NEXT_ID, SC_NEXT_SAMPLE,
    SC_PREDICT_ONLY, SC_PROMOTED, SC_REQUESTS, SC_STARTED, SC_UNASSOCIATED, SC_UPDATES,
    SC_VERDICTS, SC_VERDICTS_STALE,
)

# status codes (TrackStatus)
EMPTY = 0
CANDIDATE = 1
VALID = 2
# lifecycle kinds / reasons (outputs.LifecycleKind / Reason)
K_CREATE = 1
K_PROMOTE = 2
K_DELETE = 3
R_DETECTED = 1
R_CLASSIFIER_ACCEPT = 2
R_RULE_ACCEPT = 3
R_OUT_OF_FRAME = 4
R_TIMEOUT = 5
R_RATE_TIMEOUT = 6
R_DEGENERATE = 7
R_CLASSIFIER_REJECT = 8
R_NUMERIC = 9
R_SEEDED = 10

# counts[] indices
C_SAMPLES = 0
C_LIFE = 1
C_REQ = 2

# stop reasons returned in counts[3]
STOP_DONE = 0
STOP_SAMPLES_FULL = 1
STOP_LIFE_FULL = 2
STOP_REQ_FULL = 3
STOP_REQUEST = 4


class KParams(NamedTuple):
    """Scalar parameters unpacked from :class:`~aemot_core.config.AemotConfig`."""

    width: int
    height: int
    # detector
    det_enabled: bool
    half: int
    alpha_s: float
    cadence: int
    det_thr: float
    min_active: int
    min_contrib: int
    min_aniso: float
    sae_pol: int          # 0 all, 1 positive only, -1 negative only
    max_tracks: int
    init_flow_vel: bool
    init_speed: float
    # filter
    ring_len: int
    lam_init: float
    lam_min: float
    lam_max: float
    vel_mode: int
    q_vel_aligned: float
    aligned_ratio: float
    aligned_after: int
    g_consistent: bool
    joseph: bool
    # association
    gate_euclid: bool
    mahal_sq: bool
    gate_thr: float
    cand_thr: float
    young_events: int
    young_r: float
    euc_min_r: float
    euc_alpha: float
    pregate: float
    refresh_mode: int     # 0 off, 1 local, 2 global
    cell_px: int
    ncx: int
    ncy: int
    max_matches: int
    # management
    eval_us: int
    margin: float
    valid_to_us: float
    cand_to_us: float
    valid_rate_f: float
    cand_rate_f: float
    min_ev_to: int
    max_ratio: float
    dt_w: float
    # validation
    rule_mode: bool
    patch_events: int
    buf_size: int
    vthr: float
    reject_majority: bool
    patch_alpha: float
    patch_per_event: bool
    rule_pvar: float
    rule_lam: float
    rule_speed: float
    rule_min_ev: int
    emit_patches: bool
    # output
    sample_us: int
    record_assign: bool


# Helpers take the individual arrays they need (never the TrackBank tuple: numba would
# reference-count all of its arrays at every block boundary, ~1 µs per call).

# ----------------------------------------------------------------------------- grid / live list

@njit(cache=True)
def _grid_remove(ti, cell_head, i):
    c = ti[i, I_CELL]
    if c < 0:
        return
    p = ti[i, I_PRV]
    n = ti[i, I_NXT]
    if p >= 0:
        ti[p, I_NXT] = n
    else:
        cell_head[c] = n
    if n >= 0:
        ti[n, I_PRV] = p
    ti[i, I_CELL] = -1
    ti[i, I_NXT] = -1
    ti[i, I_PRV] = -1


@njit(cache=True)
def _grid_insert(ti, cell_head, i, c):
    h = cell_head[c]
    ti[i, I_NXT] = h
    ti[i, I_PRV] = -1
    if h >= 0:
        ti[h, I_PRV] = i
    cell_head[c] = i
    ti[i, I_CELL] = c


@njit(cache=True)
def _refresh_gate(ti, tf, x, cell_head, prm, i):
    """Recompute the gate quadratic form, bounding radius and grid cell of slot ``i``."""
    l1 = x[i, IX_L1]
    l2 = x[i, IX_L2]
    th = x[i, IX_TH]
    c = math.cos(th)
    s = math.sin(th)
    if prm.mahal_sq:
        i1 = 1.0 / (l1 * l1)
        i2 = 1.0 / (l2 * l2)
    else:
        i1 = 1.0 / l1
        i2 = 1.0 / l2
    tf[i, F_GA] = c * c * i1 + s * s * i2
    tf[i, F_GB] = c * s * (i1 - i2)
    tf[i, F_GC] = s * s * i1 + c * c * i2
    lmax = max(l1, l2)
    if ti[i, I_STATUS] == VALID:
        if prm.gate_euclid:
            r = tf[i, F_ER]
        elif prm.mahal_sq:
            r = math.sqrt(prm.gate_thr) * lmax
        else:
            r = math.sqrt(prm.gate_thr * lmax)
    else:
        if ti[i, I_NEV] <= prm.young_events:
            r = prm.young_r
        elif prm.mahal_sq:
            r = math.sqrt(prm.cand_thr) * lmax
        else:
            r = math.sqrt(prm.cand_thr * lmax)
    if r > prm.pregate:
        r = prm.pregate
    dx = x[i, IX_DX]
    dy = x[i, IX_DY]
    r += math.sqrt(dx * dx + dy * dy)
    tf[i, F_GR] = r
    px = x[i, IX_X]
    py = x[i, IX_Y]
    newc = prm.ncx * prm.ncy  # overflow list
    if r <= prm.cell_px and px >= 0.0 and py >= 0.0 and px < prm.ncx * prm.cell_px and \
            py < prm.ncy * prm.cell_px:
        newc = int(py // prm.cell_px) * prm.ncx + int(px // prm.cell_px)
    if newc != ti[i, I_CELL]:
        _grid_remove(ti, cell_head, i)
        _grid_insert(ti, cell_head, i, newc)


@njit(cache=True)
def _live_add(ti, live, sc, i):
    n = sc[SC_N_LIVE]
    live[n] = i
    ti[i, I_LIVEPOS] = n
    sc[SC_N_LIVE] = n + 1


@njit(cache=True)
def _live_remove(ti, live, sc, i):
    n = sc[SC_N_LIVE] - 1
    pos = ti[i, I_LIVEPOS]
    last = live[n]
    live[pos] = last
    ti[last, I_LIVEPOS] = pos
    live[n] = -1
    ti[i, I_LIVEPOS] = -1
    sc[SC_N_LIVE] = n


# ----------------------------------------------------------------------------- lifecycle

@njit(cache=True)
def _life_row(life, counts, t, tid, kind, reason, x, y, n_ev):
    k = counts[C_LIFE]
    life[k].t_us = t
    life[k].track_id = tid
    life[k].kind = kind
    life[k].reason = reason
    life[k].x = x
    life[k].y = y
    life[k].n_events = n_ev
    counts[C_LIFE] = k + 1


@njit(cache=True)
def _create(ti, tf, x, P, patch, vbuf, cell_head, free, live, sc, prm, p0, t, ex, ey, vx, vy,
            reason, life, counts):
    nf = sc[SC_N_FREE]
    if nf <= 0:
        return -1
    i = free[nf - 1]
    sc[SC_N_FREE] = nf - 1
    tid = sc[SC_NEXT_ID]
    sc[SC_NEXT_ID] = tid + 1
    for j in range(ti.shape[1]):
        ti[i, j] = 0
    ti[i, I_STATUS] = CANDIDATE
    ti[i, I_TID] = tid
    ti[i, I_TLAST] = t
    ti[i, I_TCREATED] = t
    ti[i, I_PTAU] = t
    ti[i, I_CELL] = -1
    ti[i, I_NXT] = -1
    ti[i, I_PRV] = -1
    for j in range(tf.shape[1]):
        tf[i, j] = 0.0
    tf[i, F_DTMEAN] = -1.0
    tf[i, F_ER] = prm.euc_min_r
    for j in range(10):
        x[i, j] = 0.0
    x[i, IX_X] = ex
    x[i, IX_Y] = ey
    x[i, IX_VX] = vx
    x[i, IX_VY] = vy
    x[i, IX_L1] = prm.lam_init
    x[i, IX_L2] = prm.lam_init
    for a in range(10):
        for b in range(10):
            P[i, a, b] = 0.0
        P[i, a, a] = p0[a]
    patch[i, :, :] = 0.0
    vbuf[i, :] = 0
    _refresh_gate(ti, tf, x, cell_head, prm, i)
    _live_add(ti, live, sc, i)
    sc[SC_CREATED] += 1
    _life_row(life, counts, t, tid, K_CREATE, reason, ex, ey, 0)
    return i


@njit(cache=True)
def _delete(ti, x, cell_head, free, live, sc, i, t, reason, life, counts):
    _grid_remove(ti, cell_head, i)
    _live_remove(ti, live, sc, i)
    ti[i, I_STATUS] = EMPTY
    nf = sc[SC_N_FREE]
    free[nf] = i
    sc[SC_N_FREE] = nf + 1
    sc[SC_DELETED] += 1
    sc[SC_DEL_BASE + reason] += 1
    _life_row(life, counts, t, ti[i, I_TID], K_DELETE, reason, x[i, IX_X], x[i, IX_Y],
              ti[i, I_NEV])


@njit(cache=True)
def _promote(ti, tf, x, cell_head, sc, prm, i, t, reason, life, counts):
    ti[i, I_STATUS] = VALID
    sc[SC_PROMOTED] += 1
    _refresh_gate(ti, tf, x, cell_head, prm, i)
    _life_row(life, counts, t, ti[i, I_TID], K_PROMOTE, reason, x[i, IX_X], x[i, IX_Y],
              ti[i, I_NEV])


# ----------------------------------------------------------------------------- patches

@njit(cache=True)
def _round_half_away(v):
    if v >= 0.0:
        return int(math.floor(v + 0.5))
    return -int(math.floor(-v + 0.5))


@njit(cache=True)
def _patch_add(ti, x, patch, prm, i, ex, ey, sigma, t):
    c = _round_half_away(ex - x[i, IX_X] + 14.0)
    r = _round_half_away(ey - x[i, IX_Y] + 14.0)
    if c < 0 or r < 0 or c >= PATCH_SIZE or r >= PATCH_SIZE:
        return
    if prm.patch_per_event:
        # exact per-event forgetting: store sigma * exp(alpha (t - tau)), rebase when large
        age = (t - ti[i, I_PTAU]) * 1e-6 * prm.patch_alpha
        if age > 30.0:
            f = math.exp(-age)
            for a in range(PATCH_SIZE):
                for b in range(PATCH_SIZE):
                    patch[i, a, b] *= f
            ti[i, I_PTAU] = t
            age = 0.0
        patch[i, r, c] += sigma * math.exp(age)
    else:
        if ti[i, I_PN] == 0:
            ti[i, I_PTAU] = t
        patch[i, r, c] += sigma
    ti[i, I_PN] += 1


@njit(cache=True)
def _patch_read(ti, patch, prm, i, out):
    """Write the decayed patch of slot ``i`` (as of its last event) into ``out`` (float32)."""
    t_ref = ti[i, I_TLAST]
    f = math.exp(-prm.patch_alpha * (t_ref - ti[i, I_PTAU]) * 1e-6)
    if prm.patch_per_event:
        for r in range(PATCH_SIZE):
            for c in range(PATCH_SIZE):
                out[r, c] = patch[i, r, c] * f
    else:
        # reference semantics: the decay is applied to the stored patch, then the clock moves
        for r in range(PATCH_SIZE):
            for c in range(PATCH_SIZE):
                v = patch[i, r, c] * f
                patch[i, r, c] = v
                out[r, c] = v
        ti[i, I_PTAU] = t_ref


# ----------------------------------------------------------------------------- evaluation

@njit(cache=True)
def _state_check(x, P, prm, i):
    """Reason to delete slot ``i`` from its state alone, or 0."""
    for j in range(10):
        if not math.isfinite(x[i, j]):
            return R_NUMERIC
    if not (math.isfinite(P[i, 0, 0]) and math.isfinite(P[i, 1, 1])):
        return R_NUMERIC
    m = prm.margin
    px = x[i, IX_X]
    py = x[i, IX_Y]
    # reference: p_x < 1 or p_x > W - 1 (margin 1 px)
    if px < m or px > prm.width - m or py < m or py > prm.height - m:
        return R_OUT_OF_FRAME
    l1 = x[i, IX_L1]
    l2 = x[i, IX_L2]
    if l1 > prm.max_ratio * l2 or l2 > prm.max_ratio * l1:
        return R_DEGENERATE
    return 0


@njit(cache=True)
def _timeout_check(ti, tf, prm, i, t_now):
    """Reason to delete slot ``i`` for inactivity at ``t_now``, or 0."""
    gap = float(t_now - ti[i, I_TLAST])
    n = ti[i, I_NEV]
    dtm_us = tf[i, F_DTMEAN] * 1e6
    if ti[i, I_STATUS] == VALID:
        if n > prm.min_ev_to:
            if gap > prm.valid_to_us:
                return R_TIMEOUT
            if dtm_us > 0.0 and gap > prm.valid_rate_f * dtm_us:
                return R_RATE_TIMEOUT
    else:
        if gap > prm.cand_to_us:
            return R_TIMEOUT
        if not prm.rule_mode and n > prm.min_ev_to and dtm_us > 0.0 and \
                gap > prm.cand_rate_f * dtm_us:
            return R_RATE_TIMEOUT
    return 0


@njit(cache=True)
def _evaluate(ti, tf, x, cell_head, free, live, sc, prm, t_now, life, counts):
    n = sc[SC_N_LIVE]
    for k in range(n - 1, -1, -1):
        i = live[k]
        reason = _timeout_check(ti, tf, prm, i, t_now)
        if reason != 0:
            _delete(ti, x, cell_head, free, live, sc, i, t_now, reason, life, counts)


@njit(cache=True)
def emit_samples(ti, tf, x, P, live, sc, t_tick, samples, counts):
    """Append one row per live track at ``t_tick`` to ``samples``."""
    n = sc[SC_N_LIVE]
    k = counts[C_SAMPLES]
    for j in range(n):
        i = live[j]
        l1, l2, th = canonical_shape(x[i, IX_L1], x[i, IX_L2], x[i, IX_TH])
        row = samples[k]
        row.t_us = t_tick
        row.track_id = ti[i, I_TID]
        row.status = ti[i, I_STATUS]
        row.x = x[i, IX_X]
        row.y = x[i, IX_Y]
        row.vx = x[i, IX_VX]
        row.vy = x[i, IX_VY]
        row.lambda1 = l1
        row.lambda2 = l2
        row.theta = th
        row.n_events = ti[i, I_NEV]
        row.q = x[i, 7]
        row.dx = x[i, IX_DX]
        row.dy = x[i, IX_DY]
        row.var_x = P[i, 0, 0]
        row.var_y = P[i, 1, 1]
        dtm = tf[i, F_DTMEAN]
        row.event_rate_hz = 1.0 / dtm if dtm > 0.0 else 0.0
        k += 1
    counts[C_SAMPLES] = k


# ----------------------------------------------------------------------------- verdicts

@njit(cache=True)
def _apply_verdict(ti, tf, x, vbuf, cell_head, free, live, sc, prm, slot, track_id, prob,
                   t_now, life, counts):
    """Push one verdict into a track's FIFO and apply the decision rules.

    Returns 0 (stale: the track is gone), 1 (recorded), 2 (promoted), 3 (deleted).
    """
    if slot < 0 or ti[slot, I_STATUS] == EMPTY or ti[slot, I_TID] != track_id:
        sc[SC_VERDICTS_STALE] += 1
        return 0
    sc[SC_VERDICTS] += 1
    i = slot
    B = prm.buf_size
    bit = 1 if prob >= prm.vthr else 0
    h = ti[i, I_VHEAD]
    vbuf[i, h] = bit
    ti[i, I_VHEAD] = (h + 1) % B
    if ti[i, I_VCOUNT] < B:
        ti[i, I_VCOUNT] += 1
    if ti[i, I_VCOUNT] < B:
        return 1
    tot = 0
    for j in range(B):
        tot += vbuf[i, j]
    if ti[i, I_STATUS] == VALID:
        if tot == 0:
            _delete(ti, x, cell_head, free, live, sc, i, t_now, R_CLASSIFIER_REJECT, life,
                    counts)
            return 3
        return 1
    if tot == B:
        _promote(ti, tf, x, cell_head, sc, prm, i, t_now, R_CLASSIFIER_ACCEPT, life, counts)
        return 2
    if (prm.reject_majority and 2 * tot <= B) or tot == 0:
        _delete(ti, x, cell_head, free, live, sc, i, t_now, R_CLASSIFIER_REJECT, life, counts)
        return 3
    return 1


@njit(cache=True)
def apply_verdicts(ti, tf, x, vbuf, cell_head, free, live, sc, prm, ids, probs, t_now, life,
                   counts):
    """Apply many verdicts in order (slot lookup by track id over the live list)."""
    for j in range(ids.shape[0]):
        slot = -1
        tid = ids[j]
        for k in range(sc[SC_N_LIVE]):
            i = live[k]
            if ti[i, I_TID] == tid:
                slot = i
                break
        _apply_verdict(ti, tf, x, vbuf, cell_head, free, live, sc, prm, slot, tid, probs[j],
                       t_now, life, counts)


# ----------------------------------------------------------------------------- per-track work

@njit(cache=True)
def _predict(ti, tf, x, P, prm, qdiag, i, t):
    dt = (t - ti[i, I_TLAST]) * 1e-6
    ti[i, I_TLAST] = t
    if dt < 0.0:
        dt = 0.0
    dm = tf[i, F_DTMEAN]
    if dm < 0.0:
        tf[i, F_DTMEAN] = dt
    else:
        tf[i, F_DTMEAN] = (1.0 - prm.dt_w) * dm + prm.dt_w * dt
    vm = 0
    if ti[i, I_NEV] > prm.aligned_after:
        vm = prm.vel_mode
    ekf_predict(x[i], P[i], dt, qdiag, vm, prm.q_vel_aligned, prm.aligned_ratio)


@njit(cache=True)
def _update(ti, x, P, ring, prm, i, ex, ey, sigma, scratch):
    L = prm.ring_len
    cnt = ti[i, I_RCOUNT]
    n_old = cnt if cnt < L - 1 else L - 1
    s1 = 0.0
    s2 = 0.0
    h = ti[i, I_RHEAD]
    for j in range(n_old):
        pos = (h - 1 - j) % L
        s1 += ring[i, pos, 0]
        s2 += ring[i, pos, 1]
    u1sq, u2sq = ekf_update(x[i], P[i], ex, ey, sigma, s1, s2, n_old, prm.g_consistent,
                            prm.joseph, prm.lam_min, prm.lam_max, scratch)
    if u1sq < 0.0:
        return  # singular innovation covariance: no update (the predict already happened)
    ring[i, h, 0] = u1sq
    ring[i, h, 1] = u2sq
    ti[i, I_RHEAD] = (h + 1) % L
    if cnt < L:
        ti[i, I_RCOUNT] = cnt + 1


@njit(cache=True)
def _touch(ti, tf, x, P, patch, cell_head, free, live, sc, prm, i, ex, ey, sigma, t, k_global,
           life, counts, reqs, patches):
    """Bookkeeping after a predict or predict+update of slot ``i`` with one event.

    Returns True when it emitted a patch request.
    """
    _patch_add(ti, x, patch, prm, i, ex, ey, sigma, t)
    ti[i, I_NEV] += 1
    ti[i, I_NSINCE] += 1
    reason = _state_check(x, P, prm, i)
    if reason != 0:
        _delete(ti, x, cell_head, free, live, sc, i, t, reason, life, counts)
        return False
    _refresh_gate(ti, tf, x, cell_head, prm, i)
    if prm.rule_mode and ti[i, I_STATUS] == CANDIDATE:
        vx = x[i, IX_VX]
        vy = x[i, IX_VY]
        if P[i, 0, 0] < prm.rule_pvar and P[i, 1, 1] < prm.rule_pvar and \
                x[i, IX_L1] < prm.rule_lam and x[i, IX_L2] < prm.rule_lam and \
                ti[i, I_NEV] >= prm.rule_min_ev and \
                math.sqrt(vx * vx + vy * vy) >= prm.rule_speed:
            _promote(ti, tf, x, cell_head, sc, prm, i, t, R_RULE_ACCEPT, life, counts)
    if ti[i, I_NSINCE] >= prm.patch_events:
        ti[i, I_NSINCE] = 0
        if prm.emit_patches:
            q = counts[C_REQ]
            _patch_read(ti, patch, prm, i, patches[q])
            reqs[q].track_id = ti[i, I_TID]
            reqs[q].t_us = t
            reqs[q].event_index = k_global
            reqs[q].n_events = ti[i, I_NEV]
            reqs[q].seq = ti[i, I_REQSEQ]
            reqs[q].status = ti[i, I_STATUS]
            ti[i, I_REQSEQ] += 1
            counts[C_REQ] = q + 1
            sc[SC_REQUESTS] += 1
            return True
    return False


# ----------------------------------------------------------------------------- driver

@njit(cache=True)
def run_events(ev_x, ev_y, ev_p, ev_t, start, stop, stop_on_request,
               ti, tf, x, P, ring, patch, vbuf, cell_head, free, live,
               sae_t, sae_init, flow, flow_set, sc, prm, vecs,
               samples, life, reqs, patches, assign, assign_offset, counts):
    """Process events ``start:stop`` of the given columns.

    Returns the index one past the last event fully processed; ``counts[3]`` says why it
    stopped (``STOP_*``). Output rows are appended to ``samples``, ``life``, ``reqs`` /
    ``patches`` at positions ``counts[0..2]``; with ``prm.record_assign``, event ``k``'s
    assignment goes to ``assign[k - assign_offset]``.
    """
    p0 = vecs[0]
    qdiag = vecs[1]
    cap_s = samples.shape[0]
    cap_l = life.shape[0]
    cap_r = reqs.shape[0]
    mm = prm.max_matches
    matched_v = np.empty(mm, np.int64)
    matched_c = np.empty(mm, np.int64)
    scratch = np.zeros((3, 10, 3))
    overflow = prm.ncx * prm.ncy
    pre2 = prm.pregate * prm.pregate
    young2 = prm.young_r * prm.young_r
    counts[3] = STOP_DONE
    k = start
    while k < stop:
        t = ev_t[k]
        if sc[SC_STARTED] == 0:
            sc[SC_NEXT_SAMPLE] = (t // prm.sample_us + 1) * prm.sample_us
            sc[SC_NEXT_EVAL] = (t // prm.eval_us + 1) * prm.eval_us
            sc[SC_STARTED] = 1
        # 1. ticks due before this event, in time order (evaluation first on a tie)
        while True:
            ne = sc[SC_NEXT_EVAL]
            ns = sc[SC_NEXT_SAMPLE]
            if ne <= t and ne <= ns:
                if cap_l - counts[C_LIFE] < sc[SC_N_LIVE] + 8:
                    counts[3] = STOP_LIFE_FULL
                    return k
                _evaluate(ti, tf, x, cell_head, free, live, sc, prm, ne, life, counts)
                if sc[SC_N_LIVE] == 0:
                    sc[SC_NEXT_EVAL] = (t // prm.eval_us + 1) * prm.eval_us
                else:
                    sc[SC_NEXT_EVAL] = ne + prm.eval_us
            elif ns <= t:
                if sc[SC_N_LIVE] == 0:
                    sc[SC_NEXT_SAMPLE] = (t // prm.sample_us + 1) * prm.sample_us
                    continue
                if cap_s - counts[C_SAMPLES] < sc[SC_N_LIVE]:
                    counts[3] = STOP_SAMPLES_FULL
                    return k
                emit_samples(ti, tf, x, P, live, sc, ns, samples, counts)
                sc[SC_NEXT_SAMPLE] = ns + prm.sample_us
            else:
                break
        if cap_l - counts[C_LIFE] < mm + 8:
            counts[3] = STOP_LIFE_FULL
            return k
        if cap_r - counts[C_REQ] < mm + 1:
            counts[3] = STOP_REQ_FULL
            return k

        xi = ev_x[k]
        yi = ev_y[k]
        sig = 1.0 if ev_p[k] > 0 else -1.0
        ex = float(xi)
        ey = float(yi)
        k_global = sc[SC_EVENT_INDEX]

        # 2. association: valid tracks first; candidates only while no valid track matched
        nv = 0
        nc = 0
        best_v = -1
        best_vd = np.inf
        best_c = -1
        best_cd = np.inf
        cx = xi // prm.cell_px
        cy = yi // prm.cell_px
        for pass_ in range(10):
            if pass_ < 9:
                gx = cx + (pass_ % 3) - 1
                gy = cy + (pass_ // 3) - 1
                if gx < 0 or gy < 0 or gx >= prm.ncx or gy >= prm.ncy:
                    continue
                i = cell_head[gy * prm.ncx + gx]
            else:
                i = cell_head[overflow]
            while i >= 0:
                rx = ex - sig * x[i, IX_DX] - x[i, IX_X]
                ry = ey - sig * x[i, IX_DY] - x[i, IX_Y]
                d2 = rx * rx + ry * ry
                st = ti[i, I_STATUS]
                if st == VALID:
                    if d2 < best_vd or (d2 == best_vd and ti[i, I_TID] < ti[best_v, I_TID]):
                        best_vd = d2
                        best_v = i
                else:
                    if d2 < best_cd or (d2 == best_cd and ti[i, I_TID] < ti[best_c, I_TID]):
                        best_cd = d2
                        best_c = i
                if d2 <= pre2:
                    if st == VALID:
                        if prm.gate_euclid:
                            g = math.exp(-prm.euc_alpha * (t - ti[i, I_TLAST]) * 1e-6)
                            r = g * tf[i, F_ER] + (1.0 - g) * 2.5 * max(x[i, IX_L1], x[i, IX_L2])
                            if r < prm.euc_min_r:
                                r = prm.euc_min_r
                            tf[i, F_ER] = r
                            hit = d2 < r * r
                        else:
                            m = tf[i, F_GA] * rx * rx + 2.0 * tf[i, F_GB] * rx * ry + \
                                tf[i, F_GC] * ry * ry
                            hit = m < prm.gate_thr
                        if hit and nv < mm:
                            matched_v[nv] = i
                            nv += 1
                    elif nv == 0:
                        if ti[i, I_NEV] > prm.young_events:
                            m = tf[i, F_GA] * rx * rx + 2.0 * tf[i, F_GB] * rx * ry + \
                                tf[i, F_GC] * ry * ry
                            hit = m < prm.cand_thr
                        else:
                            hit = d2 < young2
                        if hit and nc < mm:
                            matched_c[nc] = i
                            nc += 1
                i = ti[i, I_NXT]

        if prm.refresh_mode == 2:
            # global nearest: every live track, no distance limit (reference behaviour)
            best_v = -1
            best_vd = np.inf
            best_c = -1
            best_cd = np.inf
            for j in range(sc[SC_N_LIVE]):
                i = live[j]
                rx = ex - sig * x[i, IX_DX] - x[i, IX_X]
                ry = ey - sig * x[i, IX_DY] - x[i, IX_Y]
                d2 = rx * rx + ry * ry
                if ti[i, I_STATUS] == VALID:
                    if d2 < best_vd or (d2 == best_vd and ti[i, I_TID] < ti[best_v, I_TID]):
                        best_vd = d2
                        best_v = i
                else:
                    if d2 < best_cd or (d2 == best_cd and ti[i, I_TID] < ti[best_c, I_TID]):
                        best_cd = d2
                        best_c = i

        # 3. update / predict-only / detection
        produced = False
        assigned = 0
        nearest = -1
        if nv > 0:
            nearest = best_v
        elif nc > 0:
            nearest = best_c
        elif best_cd < best_vd:
            nearest = best_c
        else:
            nearest = best_v
        if nv == 1 or (nv == 0 and nc == 1):
            i = matched_v[0] if nv == 1 else matched_c[0]
            _predict(ti, tf, x, P, prm, qdiag, i, t)
            _update(ti, x, P, ring, prm, i, ex, ey, sig, scratch)
            sc[SC_UPDATES] += 1
            assigned = ti[i, I_TID]
            if _touch(ti, tf, x, P, patch, cell_head, free, live, sc, prm, i, ex, ey, sig, t,
                      k_global, life, counts, reqs, patches):
                produced = True
        elif nv > 1 or nc > 1:
            # ambiguous: predict-only on every matched track (coasting through interactions)
            assigned = -1
            sc[SC_PREDICT_ONLY] += 1
            nm = nv if nv > 0 else nc
            for j in range(nm):
                i = matched_v[j] if nv > 0 else matched_c[j]
                if ti[i, I_STATUS] == EMPTY:
                    continue
                _predict(ti, tf, x, P, prm, qdiag, i, t)
                if _touch(ti, tf, x, P, patch, cell_head, free, live, sc, prm, i, ex, ey, sig,
                          t, k_global, life, counts, reqs, patches):
                    produced = True
        else:
            sc[SC_UNASSOCIATED] += 1
            if prm.det_enabled and (prm.sae_pol == 0 or (prm.sae_pol > 0) == (sig > 0)):
                sae_t[yi, xi] = t
                sae_init[yi, xi] = 1
                sc[SC_N_UNASSOC] += 1
                if sc[SC_N_UNASSOC] >= prm.cadence:
                    sc[SC_N_UNASSOC] = 0
                    if sc[SC_N_LIVE] < prm.max_tracks:
                        sc[SC_DETECT_ATTEMPTS] += 1
                        fired, fvx, fvy = detector_event(
                            sae_t, sae_init, flow, flow_set, xi, yi, t, prm.half, prm.alpha_s,
                            prm.min_contrib, prm.min_active, prm.det_thr, prm.min_aniso)
                        if fired:
                            vx0 = 0.0
                            vy0 = 0.0
                            if prm.init_flow_vel:
                                vx0 = fvx * prm.init_speed
                                vy0 = fvy * prm.init_speed
                            _create(ti, tf, x, P, patch, vbuf, cell_head, free, live, sc, prm,
                                    p0, t, ex, ey, vx0, vy0, R_DETECTED, life, counts)

        # 4. nearest-track clock refresh (reference §6.4), without propagating the state
        if prm.refresh_mode != 0 and nearest >= 0 and ti[nearest, I_STATUS] != EMPTY:
            ti[nearest, I_TLAST] = t

        if prm.record_assign:
            assign[k - assign_offset] = assigned
        sc[SC_EVENT_INDEX] = k_global + 1
        sc[SC_LAST_T] = t
        k += 1
        if produced and stop_on_request:
            counts[3] = STOP_REQUEST
            return k
    return k
