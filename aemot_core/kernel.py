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
from aemot_core._jitcache import KERNEL

_jitcache.check()

from aemot_core.detector import detector_event
from aemot_core.ekf import (
    IX_DX, IX_DY, IX_L1, IX_L2, IX_TH, IX_VX, IX_VY, IX_X, IX_Y, OP, canonical_shape, predict_row, rotate,
    update_row,
)
from aemot_core.outputs import PATCH_SIZE
from aemot_core.tracks import (
    F_COS, F_DTMEAN, F_ER, F_S1, F_S2, F_SIN, F_THC, F_GR, I_CELL, I_LIVEPOS, I_NEV, I_NSINCE, I_NXT, I_PN,
    I_PRV, I_CROWDED, I_PTAU, I_RCOUNT, I_REQSEQ, I_RHEAD, I_STATUS, I_TCREATED, I_TID, I_TLAST, I_VCOUNT,
    I_VHEAD, COARSE, OPATCH, ORING, OV, SC_CREATED, SC_DEL_BASE, SC_DELETED, SC_DETECT_ATTEMPTS,
    SC_EVENT_INDEX, SC_LAST_T, SC_N_FREE, SC_N_LIVE, SC_N_UNASSOC, SC_NEXT_EVAL, SC_NEXT_ID,
    SC_NEXT_SAMPLE, SC_PREDICT_ONLY, SC_PROMOTED, SC_REQUESTS, SC_STARTED, SC_UNASSOCIATED,
    SC_UPDATES, SC_VERDICTS, SC_VERDICTS_STALE, SC_MIN_DEADLINE,
    SC_NEXT_CROWD, SC_COASTED, SC_N_COARSE, SC_N_OVERFLOW,
    A_X, A_Y, A_DX, A_DY, A_GA, A_GB, A_GC, A_LINK, KIND_VALID, KIND_CANDIDATE, KIND_YOUNG,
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
    """Scalar parameters, packed into two arrays for the kernels.

    numba passes a NamedTuple of ~70 scalars to every helper as ~70 separate arguments;
    two arrays (``pi`` int64 for ints and flags, ``pf`` float64) cost two. Use
    :func:`pack_params` to build them and the ``PI_*`` / ``PF_*`` indices to read them.
    """
    width: int
    height: int
    det_enabled: bool
    half: int
    alpha_s: float
    cadence: int
    det_thr: float
    min_active: int
    min_contrib: int
    min_aniso: float
    sae_pol: int
    max_tracks: int
    init_flow_vel: bool
    init_speed: float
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
    gate_euclid: bool
    mahal_sq: bool
    gate_thr: float
    cand_thr: float
    young_events: int
    young_r: float
    euc_min_r: float
    euc_alpha: float
    pregate: float
    refresh_mode: int
    cell_px: int
    ncx: int
    ncy: int
    max_matches: int
    eval_us: int
    margin: float
    valid_to_us: float
    cand_to_us: float
    valid_rate_f: float
    cand_rate_f: float
    min_ev_to: int
    max_ratio: float
    dt_w: float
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
    sample_us: int
    record_assign: bool
    rule_buffered: bool
    rule_verdict_events: int
    classifier_and_rule: bool
    coast: int
    crowd_us: int
    coast_max_s: float


PI_WIDTH = 0
PI_HEIGHT = 1
PI_DET_ENABLED = 2
PI_HALF = 3
PI_CADENCE = 4
PI_MIN_ACTIVE = 5
PI_MIN_CONTRIB = 6
PI_SAE_POL = 7
PI_MAX_TRACKS = 8
PI_INIT_FLOW_VEL = 9
PI_RING_LEN = 10
PI_VEL_MODE = 11
PI_ALIGNED_AFTER = 12
PI_G_CONSISTENT = 13
PI_JOSEPH = 14
PI_GATE_EUCLID = 15
PI_MAHAL_SQ = 16
PI_YOUNG_EVENTS = 17
PI_REFRESH_MODE = 18
PI_CELL_PX = 19
PI_NCX = 20
PI_NCY = 21
PI_MAX_MATCHES = 22
PI_EVAL_US = 23
PI_MIN_EV_TO = 24
PI_RULE_MODE = 25
PI_PATCH_EVENTS = 26
PI_BUF_SIZE = 27
PI_REJECT_MAJORITY = 28
PI_PATCH_PER_EVENT = 29
PI_RULE_MIN_EV = 30
PI_EMIT_PATCHES = 31
PI_SAMPLE_US = 32
PI_RECORD_ASSIGN = 33
PI_RULE_BUFFERED = 34
PI_RULE_VERDICT_EVENTS = 35
PI_CLASSIFIER_AND_RULE = 36
PI_COAST = 37
PI_CROWD_US = 38
N_PI = 39

PF_ALPHA_S = 0
PF_DET_THR = 1
PF_MIN_ANISO = 2
PF_INIT_SPEED = 3
PF_LAM_INIT = 4
PF_LAM_MIN = 5
PF_LAM_MAX = 6
PF_Q_VEL_ALIGNED = 7
PF_ALIGNED_RATIO = 8
PF_GATE_THR = 9
PF_CAND_THR = 10
PF_YOUNG_R = 11
PF_EUC_MIN_R = 12
PF_EUC_ALPHA = 13
PF_PREGATE = 14
PF_MARGIN = 15
PF_VALID_TO_US = 16
PF_CAND_TO_US = 17
PF_VALID_RATE_F = 18
PF_CAND_RATE_F = 19
PF_MAX_RATIO = 20
PF_DT_W = 21
PF_VTHR = 22
PF_PATCH_ALPHA = 23
PF_RULE_PVAR = 24
PF_RULE_LAM = 25
PF_RULE_SPEED = 26
PF_COAST_MAX_S = 27
N_PF = 28


# extra entries after the KParams fields
PI_G_FREE = N_PI          # offset of the free stack in the grid vector
PI_G_LIVE = N_PI + 1      # offset of the live list in the grid vector
PI_MCX = N_PI + 2         # coarse grid cells along x
PI_MCY = N_PI + 3         # coarse grid cells along y
PF_P0 = N_PF              # 10 initial variances
PF_Q = N_PF + 10          # 10 process-noise densities


def pack_params(prm: KParams, p0, qdiag, g_free: int, g_live: int, mcx: int, mcy: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(pi, pf)`` arrays holding the fields of ``prm`` plus the extra entries."""
    pi = np.array([int(getattr(prm, f)) for f in _PI_FIELDS] + [g_free, g_live, mcx, mcy],
                  dtype=np.int64)
    pf = np.array([float(getattr(prm, f)) for f in _PF_FIELDS] + list(p0) + list(qdiag),
                  dtype=np.float64)
    return pi, pf


_PI_FIELDS = ('width', 'height', 'det_enabled', 'half', 'cadence', 'min_active', 'min_contrib', 'sae_pol', 'max_tracks', 'init_flow_vel', 'ring_len', 'vel_mode', 'aligned_after', 'g_consistent', 'joseph', 'gate_euclid', 'mahal_sq', 'young_events', 'refresh_mode', 'cell_px', 'ncx', 'ncy', 'max_matches', 'eval_us', 'min_ev_to', 'rule_mode', 'patch_events', 'buf_size', 'reject_majority', 'patch_per_event', 'rule_min_ev', 'emit_patches', 'sample_us', 'record_assign', 'rule_buffered', 'rule_verdict_events', 'classifier_and_rule', 'coast', 'crowd_us')
_PF_FIELDS = ('alpha_s', 'det_thr', 'min_aniso', 'init_speed', 'lam_init', 'lam_min', 'lam_max', 'q_vel_aligned', 'aligned_ratio', 'gate_thr', 'cand_thr', 'young_r', 'euc_min_r', 'euc_alpha', 'pregate', 'margin', 'valid_to_us', 'cand_to_us', 'valid_rate_f', 'cand_rate_f', 'max_ratio', 'dt_w', 'vthr', 'patch_alpha', 'rule_pvar', 'rule_lam', 'rule_speed', 'coast_max_s')


# Helpers take the three track arrays (ti, tf, grid) and the two parameter arrays (pi, pf):
# numba reference-counts every array argument at every call, so fewer arrays = faster calls.

# ----------------------------------------------------------------------------- grid / live list

@njit(**KERNEL)
def _grid_kind(pi, c):
    """0 fine cell, 1 coarse cell, 2 overflow list."""
    nfine = pi[PI_NCX] * pi[PI_NCY]
    if c < nfine:
        return 0
    if c < nfine + pi[PI_MCX] * pi[PI_MCY]:
        return 1
    return 2


@njit(**KERNEL)
def _grid_count(sc, pi, c, d):
    k = _grid_kind(pi, c)
    if k == 1:
        sc[SC_N_COARSE] += d
    elif k == 2:
        sc[SC_N_OVERFLOW] += d


@njit(inline='always', **KERNEL)
def _set_next(ti, ta, i, n):
    """Slot ``i``'s next slot in its cell list is ``n``, in ``ti`` and in the mirror."""
    ti[i, I_NXT] = n
    ta[i, A_LINK] = float(4 * n + (int(ta[i, A_LINK]) & 3))


@njit(**KERNEL)
def _grid_remove(ti, ta, grid, sc, pi, i):
    c = ti[i, I_CELL]
    if c < 0:
        return
    _grid_count(sc, pi, c, -1)
    p = ti[i, I_PRV]
    n = ti[i, I_NXT]
    if p >= 0:
        _set_next(ti, ta, p, n)
    else:
        grid[c] = n
    if n >= 0:
        ti[n, I_PRV] = p
    ti[i, I_CELL] = -1
    _set_next(ti, ta, i, -1)
    ti[i, I_PRV] = -1


@njit(inline='always', **KERNEL)
def _cos_sin(tf, i, exact):
    """cos θ, sin θ of slot ``i``'s current θ, from the pair carried in ``F_COS``/``F_SIN``
    (see :func:`aemot_core.ekf.rotate`); the pair is updated."""
    th = tf[i, IX_TH]
    c, s = rotate(tf[i, F_COS], tf[i, F_SIN], tf[i, F_THC], th, exact)
    tf[i, F_COS] = c
    tf[i, F_SIN] = s
    tf[i, F_THC] = th
    return c, s


@njit(inline='always', **KERNEL)
def _refresh_gate(ti, tf, ta, grid, sc, pi, pf, i):
    """Recompute the gate quadratic form, bounding radius and grid cell of slot ``i``."""
    l1 = tf[i, IX_L1]
    l2 = tf[i, IX_L2]
    c, s = _cos_sin(tf, i, (ti[i, I_NEV] & 63) == 0)
    if pi[PI_MAHAL_SQ]:
        i1 = 1.0 / (l1 * l1)
        i2 = 1.0 / (l2 * l2)
    else:
        i1 = 1.0 / l1
        i2 = 1.0 / l2
    ta[i, A_GA] = c * c * i1 + s * s * i2
    ta[i, A_GB] = c * s * (i1 - i2)
    ta[i, A_GC] = s * s * i1 + c * c * i2
    lmax = max(l1, l2)
    if ti[i, I_STATUS] == VALID:
        kind = KIND_VALID
        if pi[PI_GATE_EUCLID]:
            r = tf[i, F_ER]
        elif pi[PI_MAHAL_SQ]:
            r = math.sqrt(pf[PF_GATE_THR]) * lmax
        else:
            r = math.sqrt(pf[PF_GATE_THR] * lmax)
    elif ti[i, I_NEV] <= pi[PI_YOUNG_EVENTS]:
        kind = KIND_YOUNG
        r = pf[PF_YOUNG_R]
    elif pi[PI_MAHAL_SQ]:
        kind = KIND_CANDIDATE
        r = math.sqrt(pf[PF_CAND_THR]) * lmax
    else:
        kind = KIND_CANDIDATE
        r = math.sqrt(pf[PF_CAND_THR] * lmax)
    if r > pf[PF_PREGATE]:
        r = pf[PF_PREGATE]
    dx = tf[i, IX_DX]
    dy = tf[i, IX_DY]
    r += math.sqrt(dx * dx + dy * dy)
    tf[i, F_GR] = r
    px = tf[i, IX_X]
    py = tf[i, IX_Y]
    # the rest of the association mirror (tracks.A_*; the link is written below)
    ta[i, A_X] = px
    ta[i, A_Y] = py
    ta[i, A_DX] = dx
    ta[i, A_DY] = dy
    cell = pi[PI_CELL_PX]
    ncx = pi[PI_NCX]
    ncy = pi[PI_NCY]
    mcx = pi[PI_MCX]
    mcy = pi[PI_MCY]
    nfine = ncx * ncy
    newc = nfine + mcx * mcy  # overflow list
    if px >= 0.0 and py >= 0.0 and px < ncx * cell and py < ncy * cell:
        if r <= cell:
            # px, py >= 0: truncation is floor (a float // would call fmod)
            newc = min(int(py / cell), ncy - 1) * ncx + min(int(px / cell), ncx - 1)
        elif r <= COARSE * cell:
            cc = COARSE * cell
            newc = nfine + min(int(py / cc), mcy - 1) * mcx + min(int(px / cc), mcx - 1)
    if newc != ti[i, I_CELL]:
        _grid_remove(ti, ta, grid, sc, pi, i)
        _grid_count(sc, pi, newc, 1)
        h = grid[newc]
        ti[i, I_NXT] = h
        ti[i, I_PRV] = -1
        if h >= 0:
            ti[h, I_PRV] = i
        grid[newc] = i
        ti[i, I_CELL] = newc
    ta[i, A_LINK] = float(4 * ti[i, I_NXT] + kind)


# ----------------------------------------------------------------------------- lifecycle

@njit(**KERNEL)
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


@njit(**KERNEL)
def _create(ti, tf, ta, grid, sc, pi, pf, t, ex, ey, vx, vy, reason, life, counts):
    nf = sc[SC_N_FREE]
    if nf <= 0:
        return -1
    gfree = pi[PI_G_FREE]
    i = grid[gfree + nf - 1]
    sc[SC_N_FREE] = nf - 1
    tid = sc[SC_NEXT_ID]
    sc[SC_NEXT_ID] = tid + 1
    ti[i, :] = 0
    ti[i, I_STATUS] = CANDIDATE
    ti[i, I_TID] = tid
    ti[i, I_TLAST] = t
    ti[i, I_TCREATED] = t
    ti[i, I_PTAU] = t
    ti[i, I_CELL] = -1
    ti[i, I_NXT] = -1
    ti[i, I_PRV] = -1
    tf[i, :] = 0.0
    tf[i, F_DTMEAN] = -1.0
    tf[i, F_ER] = pf[PF_EUC_MIN_R]
    tf[i, IX_X] = ex
    tf[i, IX_Y] = ey
    tf[i, IX_VX] = vx
    tf[i, IX_VY] = vy
    tf[i, IX_L1] = pf[PF_LAM_INIT]
    tf[i, IX_L2] = pf[PF_LAM_INIT]
    tf[i, F_COS] = 1.0   # θ = 0
    for a in range(10):
        tf[i, OP + 11 * a] = pf[PF_P0 + a]
    _refresh_gate(ti, tf, ta, grid, sc, pi, pf, i)
    n = sc[SC_N_LIVE]
    grid[pi[PI_G_LIVE] + n] = i
    ti[i, I_LIVEPOS] = n
    sc[SC_N_LIVE] = n + 1
    sc[SC_CREATED] += 1
    _note_deadline(ti, tf, sc, pi, pf, i)
    _life_row(life, counts, t, tid, K_CREATE, reason, ex, ey, 0)
    return i


@njit(**KERNEL)
def _delete(ti, tf, ta, grid, sc, pi, i, t, reason, life, counts):
    _grid_remove(ti, ta, grid, sc, pi, i)
    # the live list stays in track-id order (creation appends the newest id): close the gap
    glive = pi[PI_G_LIVE]
    n = sc[SC_N_LIVE] - 1
    for pos in range(ti[i, I_LIVEPOS], n):
        j = grid[glive + pos + 1]
        grid[glive + pos] = j
        ti[j, I_LIVEPOS] = pos
    grid[glive + n] = -1
    ti[i, I_LIVEPOS] = -1
    sc[SC_N_LIVE] = n
    ti[i, I_STATUS] = EMPTY
    nf = sc[SC_N_FREE]
    grid[pi[PI_G_FREE] + nf] = i
    sc[SC_N_FREE] = nf + 1
    sc[SC_DELETED] += 1
    sc[SC_DEL_BASE + reason] += 1
    _life_row(life, counts, t, ti[i, I_TID], K_DELETE, reason, tf[i, IX_X], tf[i, IX_Y],
              ti[i, I_NEV])


@njit(**KERNEL)
def _promote(ti, tf, ta, grid, sc, pi, pf, i, t, reason, life, counts):
    ti[i, I_STATUS] = VALID
    sc[SC_PROMOTED] += 1
    _refresh_gate(ti, tf, ta, grid, sc, pi, pf, i)
    _note_deadline(ti, tf, sc, pi, pf, i)
    _life_row(life, counts, t, ti[i, I_TID], K_PROMOTE, reason, tf[i, IX_X], tf[i, IX_Y],
              ti[i, I_NEV])


# ----------------------------------------------------------------------------- patches

@njit(**KERNEL)
def _round_half_away(v):
    if v >= 0.0:
        return int(math.floor(v + 0.5))
    return -int(math.floor(-v + 0.5))


@njit(**KERNEL)
def _patch_read(ti, tf, pf, pi, i, out):
    """Write the decayed patch of slot ``i`` (as of its last event) into ``out`` (float32)."""
    t_ref = ti[i, I_TLAST]
    f = math.exp(-pf[PF_PATCH_ALPHA] * (t_ref - ti[i, I_PTAU]) * 1e-6)
    lazy = not pi[PI_PATCH_PER_EVENT]
    for r in range(PATCH_SIZE):
        for c in range(PATCH_SIZE):
            v = tf[i, OPATCH + PATCH_SIZE * r + c] * f
            out[r, c] = v
            if lazy:
                # reference semantics: the decay is applied to the stored patch, clock moves
                tf[i, OPATCH + PATCH_SIZE * r + c] = v
    if lazy:
        ti[i, I_PTAU] = t_ref


# ----------------------------------------------------------------------------- evaluation

@njit(inline='always', **KERNEL)
def _state_check(tf, pi, pf, i):
    """Reason to delete slot ``i`` from its state alone, or 0."""
    # one test for all: a NaN or inf anywhere makes the sum non-finite (finite values of a
    # working filter are far from overflowing it)
    tot = tf[i, OP] + tf[i, OP + 11]
    for j in range(10):
        tot += tf[i, j]
    if not math.isfinite(tot):
        return R_NUMERIC
    m = pf[PF_MARGIN]
    px = tf[i, IX_X]
    py = tf[i, IX_Y]
    # reference: p_x < 1 or p_x > W - 1 (margin 1 px)
    if px < m or px > pi[PI_WIDTH] - m or py < m or py > pi[PI_HEIGHT] - m:
        return R_OUT_OF_FRAME
    l1 = tf[i, IX_L1]
    l2 = tf[i, IX_L2]
    mr = pf[PF_MAX_RATIO]
    if l1 > mr * l2 or l2 > mr * l1:
        return R_DEGENERATE
    return 0


@njit(inline='always', **KERNEL)
def _timeouts(ti, tf, pi, pf, i):
    """Inactivity thresholds of slot ``i`` (µs): ``(fixed, rate)``, inf where a rule is off."""
    n = ti[i, I_NEV]
    dtm_us = tf[i, F_DTMEAN] * 1e6
    fixed = np.inf
    rate = np.inf
    if ti[i, I_STATUS] == VALID:
        if n > pi[PI_MIN_EV_TO]:
            fixed = pf[PF_VALID_TO_US]
            if dtm_us > 0.0:
                rate = pf[PF_VALID_RATE_F] * dtm_us
    else:
        fixed = pf[PF_CAND_TO_US]
        if not pi[PI_RULE_MODE] and n > pi[PI_MIN_EV_TO] and dtm_us > 0.0:
            rate = pf[PF_CAND_RATE_F] * dtm_us
    return fixed, rate


@njit(**KERNEL)
def _timeout_check(ti, tf, pi, pf, i, t_now):
    """Reason to delete slot ``i`` for inactivity at ``t_now``, or 0 (fixed timeout first)."""
    gap = float(t_now - ti[i, I_TLAST])
    fixed, rate = _timeouts(ti, tf, pi, pf, i)
    if gap > fixed:
        return R_TIMEOUT
    if gap > rate:
        return R_RATE_TIMEOUT
    return 0


NO_DEADLINE = 1 << 62


@njit(inline='always', **KERNEL)
def _deadline(ti, tf, pi, pf, i):
    """Latest evaluation time (µs) at which :func:`_timeout_check` cannot yet fire for slot ``i``.

    A timeout fires when ``t_now - t_last > thr`` for an integer gap and a real threshold, i.e.
    exactly when ``t_now > t_last + floor(thr)``. ``NO_DEADLINE`` when no rule applies.
    """
    fixed, rate = _timeouts(ti, tf, pi, pf, i)
    thr = min(fixed, rate)
    if not (thr < 1e18):
        return NO_DEADLINE
    return ti[i, I_TLAST] + int(math.floor(thr))


@njit(inline='always', **KERNEL)
def _note_deadline(ti, tf, sc, pi, pf, i):
    """Lower the stream's evaluation bound to slot ``i``'s deadline after its state changed."""
    d = _deadline(ti, tf, pi, pf, i)
    if d < sc[SC_MIN_DEADLINE]:
        sc[SC_MIN_DEADLINE] = d


@njit(**KERNEL)
def _evaluate(ti, tf, ta, grid, sc, pi, pf, t_now, life, counts):
    """Timeout checks at tick ``t_now``; also recomputes the bound ``sc[SC_MIN_DEADLINE]``."""
    glive = pi[PI_G_LIVE]
    lo = NO_DEADLINE
    k = 0
    while k < sc[SC_N_LIVE]:   # in track-id order; a deletion closes the gap at k
        i = grid[glive + k]
        reason = _timeout_check(ti, tf, pi, pf, i, t_now)
        if reason != 0:
            _delete(ti, tf, ta, grid, sc, pi, i, t_now, reason, life, counts)
            continue
        d = _deadline(ti, tf, pi, pf, i)
        if d < lo:
            lo = d
        k += 1
    sc[SC_MIN_DEADLINE] = lo


@njit(**KERNEL)
def _crowding(ti, tf, grid, sc, pi, pf):
    """Flag the valid tracks whose gate overlaps another valid track's gate (``I_CROWDED``).

    Gates are compared by their bounding circles (``F_GR``, radius including the polarity
    offset); a pair is flagged only if it would separate within ``coast_max_s`` at its
    relative speed, and (``coast`` = 2) only while the two approach each other. Pairwise
    over the valid tracks, so independent of the spatial grid.
    """
    glive = pi[PI_G_LIVE]
    n = sc[SC_N_LIVE]
    for k in range(n):
        ti[grid[glive + k], I_CROWDED] = 0
    tmax = pf[PF_COAST_MAX_S]
    for ka in range(n):
        ia = grid[glive + ka]
        if ti[ia, I_STATUS] != VALID:
            continue
        xa = tf[ia, IX_X]
        ya = tf[ia, IX_Y]
        ra = tf[ia, F_GR]
        for kb in range(ka + 1, n):
            ib = grid[glive + kb]
            if ti[ib, I_STATUS] != VALID:
                continue
            dx = xa - tf[ib, IX_X]
            dy = ya - tf[ib, IX_Y]
            r = ra + tf[ib, F_GR]
            if dx * dx + dy * dy < r * r:
                wx = tf[ia, IX_VX] - tf[ib, IX_VX]
                wy = tf[ia, IX_VY] - tf[ib, IX_VY]
                if 4.0 * r * r < tmax * tmax * (wx * wx + wy * wy) and \
                        (pi[PI_COAST] == 1 or dx * wx + dy * wy < 0.0):
                    ti[ia, I_CROWDED] = 1
                    ti[ib, I_CROWDED] = 1


@njit(**KERNEL)
def emit_samples(ti, tf, grid, sc, pi, t_tick, samples, counts):
    """Append one row per live track at ``t_tick`` to ``samples``."""
    glive = pi[PI_G_LIVE]
    k = counts[C_SAMPLES]
    for j in range(sc[SC_N_LIVE]):
        i = grid[glive + j]
        l1, l2, th = canonical_shape(tf[i, IX_L1], tf[i, IX_L2], tf[i, IX_TH])
        row = samples[k]
        row.t_us = t_tick
        row.track_id = ti[i, I_TID]
        row.status = ti[i, I_STATUS]
        row.x = tf[i, IX_X]
        row.y = tf[i, IX_Y]
        row.vx = tf[i, IX_VX]
        row.vy = tf[i, IX_VY]
        row.lambda1 = l1
        row.lambda2 = l2
        row.theta = th
        row.n_events = ti[i, I_NEV]
        row.q = tf[i, 7]
        row.dx = tf[i, IX_DX]
        row.dy = tf[i, IX_DY]
        row.var_x = tf[i, OP]
        row.var_y = tf[i, OP + 11]
        dtm = tf[i, F_DTMEAN]
        row.event_rate_hz = 1.0 / dtm if dtm > 0.0 else 0.0
        k += 1
    counts[C_SAMPLES] = k


# ----------------------------------------------------------------------------- verdicts

@njit(**KERNEL)
def _apply_verdict(ti, tf, ta, grid, sc, pi, pf, slot, track_id, prob, t_now, life, counts):
    """Push one verdict into a track's FIFO and apply the decision rules.

    Returns 0 (stale: the track is gone), 1 (recorded), 2 (promoted), 3 (deleted).
    """
    if slot < 0 or ti[slot, I_STATUS] == EMPTY or ti[slot, I_TID] != track_id:
        sc[SC_VERDICTS_STALE] += 1
        return 0
    sc[SC_VERDICTS] += 1
    i = slot
    B = pi[PI_BUF_SIZE]
    h = ti[i, I_VHEAD]
    bit = 1 if prob >= pf[PF_VTHR] else 0
    if bit and pi[PI_CLASSIFIER_AND_RULE] and not pi[PI_RULE_MODE] and \
            not _rule_holds(ti, tf, pi, pf, i):
        bit = 0
    ti[i, OV + h] = bit
    ti[i, I_VHEAD] = (h + 1) % B
    if ti[i, I_VCOUNT] < B:
        ti[i, I_VCOUNT] += 1
    if ti[i, I_VCOUNT] < B:
        return 1
    tot = 0
    for j in range(B):
        tot += ti[i, OV + j]
    if ti[i, I_STATUS] == VALID:
        if tot == 0:
            _delete(ti, tf, ta, grid, sc, pi, i, t_now, R_CLASSIFIER_REJECT, life, counts)
            return 3
        return 1
    if tot == B:
        _promote(ti, tf, ta, grid, sc, pi, pf, i, t_now, R_CLASSIFIER_ACCEPT, life, counts)
        return 2
    if (pi[PI_REJECT_MAJORITY] and 2 * tot <= B) or tot == 0:
        _delete(ti, tf, ta, grid, sc, pi, i, t_now, R_CLASSIFIER_REJECT, life, counts)
        return 3
    return 1


@njit(**KERNEL)
def apply_verdicts(ti, tf, ta, grid, sc, pi, pf, ids, probs, t_now, life, counts):
    """Apply many verdicts in order (slot lookup by track id over the live list)."""
    glive = pi[PI_G_LIVE]
    for j in range(ids.shape[0]):
        slot = -1
        tid = ids[j]
        for k in range(sc[SC_N_LIVE]):
            i = grid[glive + k]
            if ti[i, I_TID] == tid:
                slot = i
                break
        _apply_verdict(ti, tf, ta, grid, sc, pi, pf, slot, tid, probs[j], t_now, life, counts)


# ----------------------------------------------------------------------------- per-track work

@njit(inline='always', **KERNEL)
def _predict(ti, tf, pi, pf, i, t):
    """EKF prediction of slot ``i`` to time ``t`` (µs), with the mean-interval bookkeeping."""
    dt = (t - ti[i, I_TLAST]) * 1e-6
    ti[i, I_TLAST] = t
    if dt < 0.0:
        dt = 0.0
    dm = tf[i, F_DTMEAN]
    if dm < 0.0:
        tf[i, F_DTMEAN] = dt
    else:
        w = pf[PF_DT_W]
        tf[i, F_DTMEAN] = (1.0 - w) * dm + w * dt
    vm = 0
    if ti[i, I_NEV] > pi[PI_ALIGNED_AFTER]:
        vm = pi[PI_VEL_MODE]
    predict_row(tf, i, dt, pf, PF_Q, vm, pf[PF_Q_VEL_ALIGNED], pf[PF_ALIGNED_RATIO])


@njit(inline='always', **KERNEL)
def _update(ti, tf, pi, pf, i, ex, ey, sigma):
    """EKF update of slot ``i`` with one event, then push it into the ring buffer.

    The G pseudo-measurement sums the body-frame squared residuals of the newest
    ``min(count, L - 1)`` ring entries; ``F_S1``/``F_S2`` hold that sum, kept up to date as
    entries come and go and recomputed exactly from the ring whenever the head wraps (so
    rounding cannot accumulate).
    """
    L = pi[PI_RING_LEN]
    cnt = ti[i, I_RCOUNT]
    n_old = cnt if cnt < L - 1 else L - 1
    c, s = _cos_sin(tf, i, False)
    u1sq, u2sq = update_row(tf, i, ex, ey, sigma, tf[i, F_S1], tf[i, F_S2], n_old,
                            pi[PI_G_CONSISTENT] != 0, pi[PI_JOSEPH] != 0, pf[PF_LAM_MIN],
                            pf[PF_LAM_MAX], c, s)
    if u1sq < 0.0:
        return  # singular innovation covariance: no update (the predict already happened)
    h = ti[i, I_RHEAD]
    if cnt >= L - 1:
        # the oldest entry of the summed window leaves it (it is still in the ring at h - L + 1)
        o = h + 1 if h + 1 < L else 0
        tf[i, F_S1] -= tf[i, ORING + 2 * o]
        tf[i, F_S2] -= tf[i, ORING + 2 * o + 1]
    tf[i, ORING + 2 * h] = u1sq
    tf[i, ORING + 2 * h + 1] = u2sq
    tf[i, F_S1] += u1sq
    tf[i, F_S2] += u2sq
    h = h + 1 if h + 1 < L else 0
    ti[i, I_RHEAD] = h
    if cnt < L:
        ti[i, I_RCOUNT] = cnt + 1
    if h == 0:
        n = ti[i, I_RCOUNT]
        n = n if n < L - 1 else L - 1
        s1 = 0.0
        s2 = 0.0
        pos = 0
        for _ in range(n):
            pos = pos - 1 if pos > 0 else L - 1
            s1 += tf[i, ORING + 2 * pos]
            s2 += tf[i, ORING + 2 * pos + 1]
        tf[i, F_S1] = s1
        tf[i, F_S2] = s2


@njit(inline='always', **KERNEL)
def _touch(ti, tf, ta, grid, sc, pi, pf, i, ex, ey, sigma, t):
    """Bookkeeping after a predict or predict+update of slot ``i`` with one event.

    Adds the event to the patch (centred on the post-filter position), counts it, refreshes
    the gate. Returns an action code for the driver: ``> 0`` delete with that reason,
    ``-1`` promote by the without-classifier rule, ``-2`` emit a patch request, ``-3`` apply
    a rule verdict (buffered rule mode), ``-4`` both of the last two, 0 nothing.
    """
    c = _round_half_away(ex - tf[i, IX_X] + 14.0)
    r = _round_half_away(ey - tf[i, IX_Y] + 14.0)
    if c >= 0 and r >= 0 and c < PATCH_SIZE and r < PATCH_SIZE:
        k = OPATCH + PATCH_SIZE * r + c
        if pi[PI_PATCH_PER_EVENT]:
            # exact per-event forgetting: store sigma exp(alpha (t - tau)), rebase when large
            age = (t - ti[i, I_PTAU]) * 1e-6 * pf[PF_PATCH_ALPHA]
            if age > 30.0:
                f = math.exp(-age)
                for q in range(PATCH_SIZE * PATCH_SIZE):
                    tf[i, OPATCH + q] *= f
                ti[i, I_PTAU] = t
                age = 0.0
            tf[i, k] += sigma * math.exp(age)
        else:
            if ti[i, I_PN] == 0:
                ti[i, I_PTAU] = t
            tf[i, k] += sigma
        ti[i, I_PN] += 1
    ti[i, I_NEV] += 1
    ti[i, I_NSINCE] += 1
    reason = _state_check(tf, pi, pf, i)
    if reason != 0:
        return reason
    _refresh_gate(ti, tf, ta, grid, sc, pi, pf, i)
    buffered = pi[PI_RULE_BUFFERED] != 0
    if pi[PI_RULE_MODE] and not buffered and ti[i, I_STATUS] == CANDIDATE and \
            _rule_holds(ti, tf, pi, pf, i):
        return -1
    rule_due = pi[PI_RULE_MODE] and buffered and \
        ti[i, I_NEV] % pi[PI_RULE_VERDICT_EVENTS] == 0
    if ti[i, I_NSINCE] >= pi[PI_PATCH_EVENTS]:
        ti[i, I_NSINCE] = 0
        if pi[PI_EMIT_PATCHES]:
            return -4 if rule_due else -2
    return -3 if rule_due else 0


@njit(**KERNEL)
def _rule_holds(ti, tf, pi, pf, i):
    """The paper's without-classifier test: small position covariance, small blob, speed."""
    vx = tf[i, IX_VX]
    vy = tf[i, IX_VY]
    return (tf[i, OP] < pf[PF_RULE_PVAR] and tf[i, OP + 11] < pf[PF_RULE_PVAR]
            and tf[i, IX_L1] < pf[PF_RULE_LAM] and tf[i, IX_L2] < pf[PF_RULE_LAM]
            and ti[i, I_NEV] >= pi[PI_RULE_MIN_EV]
            and math.sqrt(vx * vx + vy * vy) >= pf[PF_RULE_SPEED])


@njit(**KERNEL)
def _request(ti, tf, pi, pf, i, t, k_global, reqs, patches, counts, sc):
    q = counts[C_REQ]
    _patch_read(ti, tf, pf, pi, i, patches[q])
    reqs[q].track_id = ti[i, I_TID]
    reqs[q].t_us = t
    reqs[q].event_index = k_global
    reqs[q].n_events = ti[i, I_NEV]
    reqs[q].seq = ti[i, I_REQSEQ]
    reqs[q].status = ti[i, I_STATUS]
    ti[i, I_REQSEQ] += 1
    counts[C_REQ] = q + 1
    sc[SC_REQUESTS] += 1


# ----------------------------------------------------------------------------- driver

@njit(nogil=True, **KERNEL)
def run_events(ev_x, ev_y, ev_p, ev_t, start, stop, stop_on_request, ti, tf, ta, grid,
               sae_t, sae_init, flow, flow_set, sc, pi, pf,
               samples, life, reqs, patches, assign, assign_offset, counts, matched):
    """Process events ``start:stop`` of the given columns.

    Returns the index one past the last event fully processed; ``counts[3]`` says why it
    stopped (``STOP_*``). Output rows are appended to ``samples``, ``life``, ``reqs`` /
    ``patches`` at positions ``counts[0..2]``; with ``record_assign``, event ``k``'s
    assignment goes to ``assign[k - assign_offset]``.
    """
    cap_s = samples.shape[0]
    cap_l = life.shape[0]
    cap_r = reqs.shape[0]
    mm = pi[PI_MAX_MATCHES]
    # matched: int64 scratch (>= 2 max_matches): valid matches in [0, mm), candidates in [mm, 2 mm)
    cell = pi[PI_CELL_PX]
    ncx = pi[PI_NCX]
    ncy = pi[PI_NCY]
    mcx = pi[PI_MCX]
    mcy = pi[PI_MCY]
    nfine = ncx * ncy
    overflow = nfine + mcx * mcy
    ccell = COARSE * cell
    glive = pi[PI_G_LIVE]
    pre2 = pf[PF_PREGATE] * pf[PF_PREGATE]
    young2 = pf[PF_YOUNG_R] * pf[PF_YOUNG_R]
    gate_thr = pf[PF_GATE_THR]
    cand_thr = pf[PF_CAND_THR]
    gate_euclid = pi[PI_GATE_EUCLID] != 0
    refresh = pi[PI_REFRESH_MODE]
    sample_us = pi[PI_SAMPLE_US]
    eval_us = pi[PI_EVAL_US]
    record = pi[PI_RECORD_ASSIGN] != 0
    coast = pi[PI_COAST] != 0
    crowd_us = pi[PI_CROWD_US]
    counts[3] = STOP_DONE
    k = start
    while k < stop:
        t = ev_t[k]
        if sc[SC_STARTED] == 0:
            sc[SC_NEXT_SAMPLE] = (t // sample_us + 1) * sample_us
            sc[SC_NEXT_EVAL] = (t // eval_us + 1) * eval_us
            sc[SC_NEXT_CROWD] = (t // crowd_us + 1) * crowd_us
            sc[SC_STARTED] = 1
        # crowding tick (coasting through crossings); flags only, no output rows
        if coast and sc[SC_NEXT_CROWD] <= t:
            _crowding(ti, tf, grid, sc, pi, pf)
            sc[SC_NEXT_CROWD] = (t // crowd_us + 1) * crowd_us
        # 1. ticks due before this event, in time order (evaluation first on a tie)
        while sc[SC_NEXT_EVAL] <= t or sc[SC_NEXT_SAMPLE] <= t:
            ne = sc[SC_NEXT_EVAL]
            ns = sc[SC_NEXT_SAMPLE]
            if ne <= t and ne <= ns:
                if ne > sc[SC_MIN_DEADLINE]:
                    # some track may time out at this tick: check them all
                    if cap_l - counts[C_LIFE] < sc[SC_N_LIVE] + 8:
                        counts[3] = STOP_LIFE_FULL
                        return k
                    _evaluate(ti, tf, ta, grid, sc, pi, pf, ne, life, counts)
                if sc[SC_N_LIVE] == 0:
                    sc[SC_NEXT_EVAL] = (t // eval_us + 1) * eval_us
                else:
                    sc[SC_NEXT_EVAL] = ne + eval_us
            elif sc[SC_N_LIVE] == 0:
                sc[SC_NEXT_SAMPLE] = (t // sample_us + 1) * sample_us
            else:
                if cap_s - counts[C_SAMPLES] < sc[SC_N_LIVE]:
                    counts[3] = STOP_SAMPLES_FULL
                    return k
                emit_samples(ti, tf, grid, sc, pi, ns, samples, counts)
                sc[SC_NEXT_SAMPLE] = ns + sample_us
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
        cx = xi // cell
        cy = yi // cell
        mx = xi // ccell
        my = yi // ccell
        any_coarse = sc[SC_N_COARSE] > 0
        any_over = sc[SC_N_OVERFLOW] > 0
        for pass_ in range(19):
            # 3 x 3 fine cells, 3 x 3 coarse cells, then the overflow list (skipped when empty)
            if pass_ < 9:
                gx = cx + (pass_ % 3) - 1
                gy = cy + (pass_ // 3) - 1
                if gx < 0 or gy < 0 or gx >= ncx or gy >= ncy:
                    continue
                i = grid[gy * ncx + gx]
            elif pass_ < 18:
                if not any_coarse:
                    continue
                gx = mx + ((pass_ - 9) % 3) - 1
                gy = my + ((pass_ - 9) // 3) - 1
                if gx < 0 or gy < 0 or gx >= mcx or gy >= mcy:
                    continue
                i = grid[nfine + gy * mcx + gx]
            else:
                if not any_over:
                    continue
                i = grid[overflow]
            while i >= 0:
                # everything but the Euclidean gate reads the track's mirror line only
                rx = ex - sig * ta[i, A_DX] - ta[i, A_X]
                ry = ey - sig * ta[i, A_DY] - ta[i, A_Y]
                d2 = rx * rx + ry * ry
                link = int(ta[i, A_LINK])
                kind = link & 3
                is_valid = kind == KIND_VALID
                if is_valid:
                    if d2 < best_vd or (d2 == best_vd and ti[i, I_TID] < ti[best_v, I_TID]):
                        best_vd = d2
                        best_v = i
                elif d2 < best_cd or (d2 == best_cd and ti[i, I_TID] < ti[best_c, I_TID]):
                    best_cd = d2
                    best_c = i
                if d2 <= pre2:
                    if is_valid:
                        if gate_euclid:
                            g = math.exp(-pf[PF_EUC_ALPHA] * (t - ti[i, I_TLAST]) * 1e-6)
                            r = g * tf[i, F_ER] + (1.0 - g) * 2.5 * max(tf[i, IX_L1], tf[i, IX_L2])
                            if r < pf[PF_EUC_MIN_R]:
                                r = pf[PF_EUC_MIN_R]
                            tf[i, F_ER] = r
                            hit = d2 < r * r
                        else:
                            m = ta[i, A_GA] * rx * rx + 2.0 * ta[i, A_GB] * rx * ry + \
                                ta[i, A_GC] * ry * ry
                            hit = m < gate_thr
                        if hit and nv < mm:
                            matched[nv] = i
                            nv += 1
                    elif nv == 0:
                        if kind == KIND_CANDIDATE:
                            m = ta[i, A_GA] * rx * rx + 2.0 * ta[i, A_GB] * rx * ry + \
                                ta[i, A_GC] * ry * ry
                            hit = m < cand_thr
                        else:
                            hit = d2 < young2
                        if hit and nc < mm:
                            matched[mm + nc] = i
                            nc += 1
                i = link >> 2

        if refresh == 2:
            # global nearest: every live track, no distance limit (reference behaviour)
            best_v = -1
            best_vd = np.inf
            best_c = -1
            best_cd = np.inf
            for j in range(sc[SC_N_LIVE]):
                i = grid[glive + j]
                rx = ex - sig * tf[i, IX_DX] - tf[i, IX_X]
                ry = ey - sig * tf[i, IX_DY] - tf[i, IX_Y]
                d2 = rx * rx + ry * ry
                if ti[i, I_STATUS] == VALID:
                    if d2 < best_vd or (d2 == best_vd and ti[i, I_TID] < ti[best_v, I_TID]):
                        best_vd = d2
                        best_v = i
                elif d2 < best_cd or (d2 == best_cd and ti[i, I_TID] < ti[best_c, I_TID]):
                    best_cd = d2
                    best_c = i

        # 3. update / predict-only / detection
        produced = False
        assigned = 0
        if nv > 0:
            nearest = best_v
        elif nc > 0:
            nearest = best_c
        elif best_cd < best_vd:
            nearest = best_c
        else:
            nearest = best_v
        nm = nv if nv > 0 else nc
        base = 0 if nv > 0 else mm
        # handle several matched tracks in track-id order, so that the grid layout never
        # changes the order of the rows they produce (insertion sort, nm is small)
        for a in range(base + 1, base + nm):
            v = matched[a]
            b = a - 1
            while b >= base and ti[matched[b], I_TID] > ti[v, I_TID]:
                matched[b + 1] = matched[b]
                b -= 1
            matched[b + 1] = v
        if nm >= 1:
            single = nm == 1
            if single:
                sc[SC_UPDATES] += 1
                assigned = ti[matched[base], I_TID]
            else:
                # ambiguous: predict-only on every matched track (coasting through crossings)
                sc[SC_PREDICT_ONLY] += 1
                assigned = -1
            for j in range(nm):
                i = matched[base + j]
                if ti[i, I_STATUS] == EMPTY:
                    continue
                _predict(ti, tf, pi, pf, i, t)
                if single:
                    if coast and ti[i, I_CROWDED] != 0 and ti[i, I_STATUS] == VALID:
                        sc[SC_COASTED] += 1
                    else:
                        _update(ti, tf, pi, pf, i, ex, ey, sig)
                act = _touch(ti, tf, ta, grid, sc, pi, pf, i, ex, ey, sig, t)
                if act > 0:
                    _delete(ti, tf, ta, grid, sc, pi, i, t, act, life, counts)
                    continue
                _note_deadline(ti, tf, sc, pi, pf, i)
                if act == -1:
                    _promote(ti, tf, ta, grid, sc, pi, pf, i, t, R_RULE_ACCEPT, life, counts)
                else:
                    if act == -2 or act == -4:
                        _request(ti, tf, pi, pf, i, t, k_global, reqs, patches, counts, sc)
                        produced = True
                    if act == -3 or act == -4:
                        ok = _rule_holds(ti, tf, pi, pf, i)
                        _apply_verdict(ti, tf, ta, grid, sc, pi, pf, i, ti[i, I_TID],
                                       1.0 if ok else 0.0, t, life, counts)
        else:
            sc[SC_UNASSOCIATED] += 1
            pol = pi[PI_SAE_POL]
            if pi[PI_DET_ENABLED] and (pol == 0 or (pol > 0) == (sig > 0)):
                sae_t[yi, xi] = t
                sae_init[yi, xi] = 1
                sc[SC_N_UNASSOC] += 1
                if sc[SC_N_UNASSOC] >= pi[PI_CADENCE]:
                    sc[SC_N_UNASSOC] = 0
                    if sc[SC_N_LIVE] < pi[PI_MAX_TRACKS]:
                        sc[SC_DETECT_ATTEMPTS] += 1
                        fired, fvx, fvy = detector_event(
                            sae_t, sae_init, flow, flow_set, xi, yi, t, pi[PI_HALF],
                            pf[PF_ALPHA_S], pi[PI_MIN_CONTRIB], pi[PI_MIN_ACTIVE], pf[PF_DET_THR],
                            pf[PF_MIN_ANISO])
                        if fired:
                            vx0 = 0.0
                            vy0 = 0.0
                            if pi[PI_INIT_FLOW_VEL]:
                                vx0 = fvx * pf[PF_INIT_SPEED]
                                vy0 = fvy * pf[PF_INIT_SPEED]
                            _create(ti, tf, ta, grid, sc, pi, pf, t, ex, ey, vx0, vy0, R_DETECTED,
                                    life, counts)

        # 4. nearest-track clock refresh (reference §6.4), without propagating the state
        if refresh != 0 and nearest >= 0 and ti[nearest, I_STATUS] != EMPTY:
            ti[nearest, I_TLAST] = t

        if record:
            assign[k - assign_offset] = assigned
        sc[SC_EVENT_INDEX] = k_global + 1
        sc[SC_LAST_T] = t
        k += 1
        if produced and stop_on_request:
            counts[3] = STOP_REQUEST
            return k
    return k
