"""Association room: the spatial grid, the gates, and which tracks an event belongs to.

Every live track sits in one list of the grid vector: a fine cell (``grid_cell_px``) when its
bounding radius (gate + polarity offset) fits in one, else a coarse cell (``COARSE`` fine
cells), else the overflow list. An event therefore only visits the 3 x 3 fine cells, the
3 x 3 coarse cells around it and the overflow list. Every track whose gate can hold the
event is visited, ties go to the lower track id and a full match list keeps the lowest ids,
so the grid geometry never changes results (except where an option reads the visited set
itself: ``nearest_clock_refresh = local``, and ``gate = euclidean``, whose radius
forgetting runs on the visited valid tracks within the pre-gate). The
walk reads only the association mirror ``ta`` (one cache line per track), which
:func:`_refresh_gate` keeps in step with the track state.

Invariant (checked by :func:`aemot_core.kernel.invariants.check_invariants`): every change of
a track's position, polarity offset, shape, status or event count is followed by
:func:`_refresh_gate`, so ``ta``, ``tf[:, TF.GR]`` and the track's cell always match its state.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from aemot_core import _jitcache
from aemot_core._jitcache import KERNEL

_jitcache.check()

from aemot_core.ekf import IX_DX, IX_DY, IX_L1, IX_L2, IX_TH, IX_X, IX_Y, rotate  # noqa: E402
from aemot_core.outputs import TrackStatus  # noqa: E402
from aemot_core.params import PF, PI, ClockRefresh  # noqa: E402
from aemot_core.tracks import COARSE, SC, TA, TF, TI, GateKind  # noqa: E402

#: walk passes: 3 x 3 fine cells, 3 x 3 coarse cells, the overflow list
N_PASSES = 19


# ----------------------------------------------------------------------------- grid lists

@njit(inline='always', **KERNEL)
def _grid_geometry(pi):
    """``(cell_px, ncx, ncy, mcx, mcy)``: fine cell side, fine / coarse cells along x, y.

    Reads ``pi``; modifies nothing.
    """
    return pi[PI.GRID_CELL_PX], pi[PI.NCX], pi[PI.NCY], pi[PI.MCX], pi[PI.MCY]


@njit(**KERNEL)
def _grid_kind(pi, c):
    """Which list grid entry ``c`` is: 0 a fine cell, 1 a coarse cell, 2 the overflow list.

    Reads ``pi`` (grid geometry); modifies nothing.
    """
    nfine = pi[PI.NCX] * pi[PI.NCY]
    if c < nfine:
        return 0
    if c < nfine + pi[PI.MCX] * pi[PI.MCY]:
        return 1
    return 2


@njit(**KERNEL)
def _grid_count(sc, pi, c, d):
    """Add ``d`` to the count of tracks in coarse cells or in the overflow list, per ``c``'s list.

    Modifies ``sc[SC.N_COARSE]`` or ``sc[SC.N_OVERFLOW]`` (a fine cell counts nowhere).
    """
    k = _grid_kind(pi, c)
    if k == 1:
        sc[SC.N_COARSE] += d
    elif k == 2:
        sc[SC.N_OVERFLOW] += d


@njit(inline='always', **KERNEL)
def _set_next(ti, ta, i, n):
    """Make ``n`` slot ``i``'s next slot in its cell list.

    Modifies ``ti[i, TI.NXT]`` and the link in the mirror, ``ta[i, TA.LINK]`` (gate kind kept).
    """
    ti[i, TI.NXT] = n
    ta[i, TA.LINK] = float(4 * n + (int(ta[i, TA.LINK]) & 3))


@njit(**KERNEL)
def _grid_remove(ti, ta, grid, sc, pi, i):
    """Unlink slot ``i`` from its cell list (nothing when it is in none).

    Modifies ``grid`` (the cell head), the neighbours' ``TI.NXT`` / ``TI.PRV`` / ``TA.LINK``,
    slot ``i``'s ``TI.CELL`` (-1), ``TI.NXT``, ``TI.PRV``, ``TA.LINK`` and the list counts in
    ``sc``.
    """
    c = ti[i, TI.CELL]
    if c < 0:
        return
    _grid_count(sc, pi, c, -1)
    p = ti[i, TI.PRV]
    n = ti[i, TI.NXT]
    if p >= 0:
        _set_next(ti, ta, p, n)
    else:
        grid[c] = n
    if n >= 0:
        ti[n, TI.PRV] = p
    ti[i, TI.CELL] = -1
    _set_next(ti, ta, i, -1)
    ti[i, TI.PRV] = -1


@njit(inline='always', **KERNEL)
def _grid_insert(ti, grid, sc, pi, i, c):
    """Push slot ``i`` (in no list) on the front of grid list ``c``.

    Modifies ``grid[c]``, the old head's ``TI.PRV``, slot ``i``'s ``TI.NXT`` / ``TI.PRV`` /
    ``TI.CELL`` and the list counts in ``sc``; the caller writes ``ta[i, TA.LINK]``.
    """
    _grid_count(sc, pi, c, 1)
    h = grid[c]
    ti[i, TI.NXT] = h
    ti[i, TI.PRV] = -1
    if h >= 0:
        ti[h, TI.PRV] = i
    grid[c] = i
    ti[i, TI.CELL] = c


# ----------------------------------------------------------------------------- gates

@njit(inline='always', **KERNEL)
def _cos_sin(tf, i, exact):
    """cos θ, sin θ of slot ``i``'s current θ, from the pair carried in ``TF.COS``/``TF.SIN``.

    See :func:`aemot_core.ekf.rotate` (``exact`` computes them directly). Used by the gate and
    by the EKF update. Modifies ``tf[i, TF.COS / TF.SIN / TF.THC]`` (the pair, now at θ).
    """
    th = tf[i, IX_TH]
    c, s = rotate(tf[i, TF.COS], tf[i, TF.SIN], tf[i, TF.THC], th, exact)
    tf[i, TF.COS] = c
    tf[i, TF.SIN] = s
    tf[i, TF.THC] = th
    return c, s


@njit(inline='always', **KERNEL)
def _gate(ti, tf, pi, pf, i, c, s):
    """The gate of slot ``i`` from its state, given ``c, s`` = cos θ, sin θ.

    Reads the state ``tf[i]`` (shape, offset, ``TF.ER``, ``TF.YOUNG_R``), ``TI.STATUS`` and
    ``TI.NEV`` (the gate kind) and the association parameters; modifies nothing.

    Returns
    -------
    ga, gb, gc : float
        The quadratic form e'Me (M11, M12, M22) of the Mahalanobis gate; for a young candidate
        ``ga`` is the square of its radius (``TF.YOUNG_R``).
    r : float
        Bounding radius (px): the gate's radius (at most ``pregate_px``) plus |Δ|.
    kind : GateKind
    """
    l1 = tf[i, IX_L1]
    l2 = tf[i, IX_L2]
    if pi[PI.MAHALANOBIS_FORM_INVERSE_SQUARED]:
        i1 = 1.0 / (l1 * l1)
        i2 = 1.0 / (l2 * l2)
    else:
        i1 = 1.0 / l1
        i2 = 1.0 / l2
    ga = c * c * i1 + s * s * i2
    gb = c * s * (i1 - i2)
    gc = s * s * i1 + c * c * i2
    lmax = max(l1, l2)
    if ti[i, TI.STATUS] == TrackStatus.VALID:
        kind = GateKind.VALID
        if pi[PI.GATE_EUCLIDEAN]:
            r = tf[i, TF.ER]
        elif pi[PI.MAHALANOBIS_FORM_INVERSE_SQUARED]:
            r = math.sqrt(pf[PF.GATE_THRESHOLD]) * lmax
        else:
            r = math.sqrt(pf[PF.GATE_THRESHOLD] * lmax)
    elif ti[i, TI.NEV] <= pi[PI.YOUNG_CANDIDATE_EVENTS]:
        # a young candidate's gate is a circle of its own radius: its square in place of M11
        kind = GateKind.YOUNG
        r = tf[i, TF.YOUNG_R]
        ga = r * r
    elif pi[PI.MAHALANOBIS_FORM_INVERSE_SQUARED]:
        kind = GateKind.CANDIDATE
        r = math.sqrt(pf[PF.CANDIDATE_GATE_THRESHOLD]) * lmax
    else:
        kind = GateKind.CANDIDATE
        r = math.sqrt(pf[PF.CANDIDATE_GATE_THRESHOLD] * lmax)
    if r > pf[PF.PREGATE_PX]:
        r = pf[PF.PREGATE_PX]
    dx = tf[i, IX_DX]
    dy = tf[i, IX_DY]
    r += math.sqrt(dx * dx + dy * dy)
    return ga, gb, gc, r, kind


@njit(inline='always', **KERNEL)
def _background_density(sc, pi):
    """Background events per second per pixel: the unassociated rate over the sensor area.

    Reads ``sc[SC.BG_RATE_MHZ]`` (kept by
    :func:`~aemot_core.kernel.management._count_background`); modifies nothing. Here, below
    management, because the gate (:func:`_gate_shrink`) and the promotion tests both use it.
    """
    return sc[SC.BG_RATE_MHZ] * 1e-3 / (pi[PI.WIDTH] * pi[PI.HEIGHT])


@njit(inline='always', **KERNEL)
def _gate_shrink(tf, sc, pi, pf, i, g):
    """How much to tighten slot ``i``'s gate ``g`` where the background outweighs the track.

    The track's expected event density at Mahalanobis distance d² is its rate (1 / mean
    interval) x exp(-d²/2) / (2 pi λ1 λ2); the background's is :func:`_background_density`. Beyond d² = 2 ln(peak / background) an event is more likely noise, so
    the gate becomes that (between ``gate_min_threshold`` and ``g``). Returns the factor
    ``g / gate`` (>= 1) for the quadratic form; 1 while the rate or the background is unknown.
    Reads ``tf[i]`` and ``sc``; modifies nothing.
    """
    dtm = tf[i, TF.DTMEAN]
    bg = _background_density(sc, pi)
    if dtm <= 0.0 or bg <= 0.0:
        return 1.0
    peak = 1.0 / (dtm * 2.0 * math.pi * tf[i, IX_L1] * tf[i, IX_L2])
    ge = 2.0 * math.log(peak / bg) if peak > bg else 0.0
    ge = max(ge, pf[PF.GATE_MIN_THRESHOLD])
    if ge >= g:
        return 1.0
    return g / ge


@njit(inline='always', **KERNEL)
def _refresh_gate(ti, tf, ta, grid, sc, pi, pf, i):
    """Recompute slot ``i``'s gate, bounding radius, mirror line and grid cell from its state.

    Reads what :func:`_gate` reads. Modifies ``ta[i]`` (whole line), ``tf[i, TF.GR]``, the
    cos/sin pair (:func:`_cos_sin`) and, when the cell changes, the grid lists
    (:func:`_grid_remove`, :func:`_grid_insert`).
    """
    c, s = _cos_sin(tf, i, (ti[i, TI.NEV] & 63) == 0)
    ga, gb, gc, r, kind = _gate(ti, tf, pi, pf, i, c, s)
    if pf[PF.GATE_MIN_THRESHOLD] > 0.0 and kind != GateKind.YOUNG and \
            pi[PI.MAHALANOBIS_FORM_INVERSE_SQUARED]:
        g = pf[PF.GATE_THRESHOLD] if kind == GateKind.VALID else pf[PF.CANDIDATE_GATE_THRESHOLD]
        f = _gate_shrink(tf, sc, pi, pf, i, g)
        if f > 1.0:
            ga *= f
            gb *= f
            gc *= f
            d = math.sqrt(tf[i, IX_DX] * tf[i, IX_DX] + tf[i, IX_DY] * tf[i, IX_DY])
            r = (r - d) / math.sqrt(f) + d
    ta[i, TA.GA] = ga
    ta[i, TA.GB] = gb
    ta[i, TA.GC] = gc
    tf[i, TF.GR] = r
    px = tf[i, IX_X]
    py = tf[i, IX_Y]
    # the rest of the association mirror (the link is written below)
    ta[i, TA.X] = px
    ta[i, TA.Y] = py
    ta[i, TA.DX] = tf[i, IX_DX]
    ta[i, TA.DY] = tf[i, IX_DY]
    newc = _cell_of(pi, px, py, r)
    if newc != ti[i, TI.CELL]:
        _grid_remove(ti, ta, grid, sc, pi, i)
        _grid_insert(ti, grid, sc, pi, i, newc)
    ta[i, TA.LINK] = float(4 * ti[i, TI.NXT] + kind)


@njit(inline='always', **KERNEL)
def _cell_of(pi, px, py, r):
    """The grid list of a track at ``(px, py)`` whose bounding radius is ``r`` (px).

    The fine cell of the centre when ``r`` fits in a cell, else the coarse cell, else (or when
    the centre is off the grid) the overflow list. Reads ``pi``; modifies nothing.
    """
    cell, ncx, ncy, mcx, mcy = _grid_geometry(pi)
    nfine = ncx * ncy
    newc = nfine + mcx * mcy  # overflow list
    if px >= 0.0 and py >= 0.0 and px < ncx * cell and py < ncy * cell:
        if r <= cell:
            # px, py >= 0: truncation is floor (a float // would call fmod)
            newc = min(int(py / cell), ncy - 1) * ncx + min(int(px / cell), ncx - 1)
        elif r <= COARSE * cell:
            cc = COARSE * cell
            newc = nfine + min(int(py / cc), mcy - 1) * mcx + min(int(px / cc), mcx - 1)
    return newc


# ----------------------------------------------------------------------------- the event

@njit(inline='always', **KERNEL)
def _nearer(ti, i, d2, best, best_d2):
    """``(best, best_d2)`` after looking at slot ``i`` at squared distance ``d2``.

    The nearer one wins; on a tie the lower track id (so the grid layout never matters).
    Reads ``ti[:, TI.TID]``; modifies nothing.
    """
    if d2 < best_d2 or (d2 == best_d2 and ti[i, TI.TID] < ti[best, TI.TID]):
        return i, d2
    return best, best_d2


@njit(inline='always', **KERNEL)
def _add_match(ti, matched, base, n, mm, i):
    """Add slot ``i`` to the ``n`` matches at ``matched[base:base + n]``; the new count.

    At most ``mm`` are kept: once full, ``i`` replaces the match of the highest track id when
    its own id is lower. So the matches are the ``mm`` lowest ids among the hits whatever the
    order the grid visits them in, and the grid geometry cannot change which tracks an event
    updates. Reads ``ti[:, TI.TID]``; modifies ``matched[base:base + mm]``.
    """
    if n < mm:
        matched[base + n] = i
        return n + 1
    worst = base
    for a in range(base + 1, base + mm):
        if ti[matched[a], TI.TID] > ti[matched[worst], TI.TID]:
            worst = a
    if ti[i, TI.TID] < ti[matched[worst], TI.TID]:
        matched[worst] = i
    return n


@njit(inline='always', **KERNEL)
def _walk_params(pi, pf):
    """The parameters of :func:`_walk_grid`, read once per driver call (not once per event).

    LLVM cannot hoist these loads out of the event loop itself (``pi`` / ``pf`` might alias
    the state arrays written in it); reading them per event cost +1.1 % instructions per event
    (callgrind, steady swarm).
    Reads ``pi`` / ``pf``; modifies nothing.

    Returns
    -------
    tuple
        ``(max_matches, cell_px, ncx, ncy, mcx, mcy, pregate², gate threshold, candidate gate
        threshold, Euclidean gate?)``.
    """
    cell, ncx, ncy, mcx, mcy = _grid_geometry(pi)
    return (pi[PI.MAX_MATCHES], cell, ncx, ncy, mcx, mcy,
            pf[PF.PREGATE_PX] * pf[PF.PREGATE_PX], pf[PF.GATE_THRESHOLD],
            pf[PF.CANDIDATE_GATE_THRESHOLD], pi[PI.GATE_EUCLIDEAN] != 0)


@njit(inline='always', **KERNEL)
def _walk_grid(ti, tf, ta, grid, sc, pf, wp, xi, yi, sig, t, matched):
    """Gate one event against the tracks listed near it: valid tracks, then candidates.

    Visits the 3 x 3 fine cells, the 3 x 3 coarse cells and the overflow list (the last two
    only when non-empty). A valid track matches when the event is inside its gate (the
    quadratic form in ``ta``, or with ``gate = euclidean`` the dynamic radius); candidates are
    gated only while no valid track matched (young ones by their own radius). At most
    ``max_matches`` of each: those of the lowest track ids (:func:`_add_match`).

    ``wp`` is :func:`_walk_params`. Reads ``ta``, ``ti[:, TI.TID]`` (ties), ``ti[:, TI.TLAST]``
    and ``tf`` (Euclidean gate only).
    Modifies ``matched`` (valid matches at ``[0, nv)``, candidates at ``[mm, mm + nc)``) and,
    with ``gate = euclidean``, ``tf[i, TF.ER]`` of the valid tracks it gates.

    Returns
    -------
    nv, nc : int
        Valid and candidate matches.
    best_v, best_vd, best_c, best_cd : int, float, int, float
        The nearest visited valid track and candidate (slot, squared distance), ties to the
        lower track id; -1 / inf when none.
    """
    mm, cell, ncx, ncy, mcx, mcy, pre2, gate_thr, cand_thr, gate_euclid = wp
    nfine = ncx * ncy
    overflow = nfine + mcx * mcy
    ccell = COARSE * cell
    ex = float(xi)
    ey = float(yi)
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
    any_coarse = sc[SC.N_COARSE] > 0
    any_over = sc[SC.N_OVERFLOW] > 0
    for pass_ in range(N_PASSES):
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
            rx = ex - sig * ta[i, TA.DX] - ta[i, TA.X]
            ry = ey - sig * ta[i, TA.DY] - ta[i, TA.Y]
            d2 = rx * rx + ry * ry
            link = int(ta[i, TA.LINK])
            kind = link & 3
            is_valid = kind == GateKind.VALID
            if is_valid:
                best_v, best_vd = _nearer(ti, i, d2, best_v, best_vd)
            else:
                best_c, best_cd = _nearer(ti, i, d2, best_c, best_cd)
            if d2 <= pre2:
                if is_valid:
                    if gate_euclid:
                        g = math.exp(-pf[PF.EUCLIDEAN_ALPHA_PER_S] * (t - ti[i, TI.TLAST]) * 1e-6)
                        r = g * tf[i, TF.ER] + (1.0 - g) * 2.5 * max(tf[i, IX_L1], tf[i, IX_L2])
                        if r < pf[PF.EUCLIDEAN_MIN_RADIUS_PX]:
                            r = pf[PF.EUCLIDEAN_MIN_RADIUS_PX]
                        tf[i, TF.ER] = r
                        hit = d2 < r * r
                    else:
                        m = ta[i, TA.GA] * rx * rx + 2.0 * ta[i, TA.GB] * rx * ry + \
                            ta[i, TA.GC] * ry * ry
                        hit = m < gate_thr
                    if hit:
                        nv = _add_match(ti, matched, 0, nv, mm, i)
                elif nv == 0:
                    if kind == GateKind.CANDIDATE:
                        m = ta[i, TA.GA] * rx * rx + 2.0 * ta[i, TA.GB] * rx * ry + \
                            ta[i, TA.GC] * ry * ry
                        hit = m < cand_thr
                    else:
                        hit = d2 < ta[i, TA.GA]
                    if hit:
                        nc = _add_match(ti, matched, mm, nc, mm, i)
            i = link >> 2
    return nv, nc, best_v, best_vd, best_c, best_cd


@njit(inline='always', **KERNEL)
def _nearest_global(ti, tf, grid, sc, pi, ex, ey, sig):
    """The nearest valid track and candidate over every live track, with no distance limit.

    The reference's nearest-track clock refresh (``nearest_clock_refresh = global``). Reads the
    live list, ``tf`` (position, offset), ``TI.STATUS`` and ``TI.TID``; modifies nothing.
    Returns ``(best_v, best_vd, best_c, best_cd)`` as :func:`_walk_grid`.
    """
    glive = pi[PI.G_LIVE]
    best_v = -1
    best_vd = np.inf
    best_c = -1
    best_cd = np.inf
    for j in range(sc[SC.N_LIVE]):
        i = grid[glive + j]
        if ti[i, TI.STATUS] == TrackStatus.LOST:
            continue
        rx = ex - sig * tf[i, IX_DX] - tf[i, IX_X]
        ry = ey - sig * tf[i, IX_DY] - tf[i, IX_Y]
        d2 = rx * rx + ry * ry
        if ti[i, TI.STATUS] == TrackStatus.VALID:
            best_v, best_vd = _nearer(ti, i, d2, best_v, best_vd)
        else:
            best_c, best_cd = _nearer(ti, i, d2, best_c, best_cd)
    return best_v, best_vd, best_c, best_cd


@njit(inline='always', **KERNEL)
def _sort_by_track_id(ti, matched, base, nm):
    """Sort ``matched[base:base + nm]`` by track id (insertion sort: ``nm`` is small).

    Matched tracks are handled in track-id order, so that the grid layout never changes the
    order of the rows they produce. Reads ``ti[:, TI.TID]``; modifies ``matched``.
    """
    for a in range(base + 1, base + nm):
        v = matched[a]
        b = a - 1
        while b >= base and ti[matched[b], TI.TID] > ti[v, TI.TID]:
            matched[b + 1] = matched[b]
            b -= 1
        matched[b + 1] = v


@njit(inline='always', **KERNEL)
def _associate(ti, tf, ta, grid, sc, pi, pf, wp, xi, yi, sig, t, matched):
    """Associate one event: which tracks it updates, and the nearest track.

    Valid tracks first; candidates only when no valid track matched (:func:`_walk_grid`, with
    ``wp`` = :func:`_walk_params`).
    Reads and modifies as :func:`_walk_grid`, then sorts the matches
    (:func:`_sort_by_track_id`).

    Returns
    -------
    nm : int
        Matched tracks: ``matched[base:base + nm]``, in track-id order (0 = unassociated).
    base : int
        0 for valid matches, ``max_matches`` for candidates.
    nearest : int
        The slot whose clock the nearest-track refresh moves (a matched valid track, else a
        matched candidate, else the nearest track of either kind), -1 when none.
    """
    mm = wp[0]
    nv, nc, best_v, best_vd, best_c, best_cd = _walk_grid(ti, tf, ta, grid, sc, pf, wp, xi, yi,
                                                          sig, t, matched)
    if pi[PI.NEAREST_CLOCK_REFRESH] == ClockRefresh.GLOBAL:
        best_v, best_vd, best_c, best_cd = _nearest_global(ti, tf, grid, sc, pi, float(xi),
                                                           float(yi), sig)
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
    _sort_by_track_id(ti, matched, base, nm)
    return nm, base, nearest


@njit(inline='always', **KERNEL)
def _refresh_nearest_clock(ti, pi, nearest, t):
    """The nearest-track clock refresh (reference §6.4): move its clock to ``t``, not its state.

    Modifies ``ti[nearest, TI.TLAST]`` when the option is on and the track still lives.
    """
    if pi[PI.NEAREST_CLOCK_REFRESH] != ClockRefresh.OFF and nearest >= 0 and \
            ti[nearest, TI.STATUS] != TrackStatus.EMPTY:
        ti[nearest, TI.TLAST] = t
