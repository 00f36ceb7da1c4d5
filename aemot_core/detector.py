"""Surface of Active Events (SAE), Field of Active Flow Directions, detection criterion.

Paper Sec. III; reference-algorithm §3. Maps are full-resolution arrays indexed ``[y, x]``:

* ``sae_t``  int64 — time (µs) of the last detector event at the pixel;
* ``sae_init`` uint8 — pixel has ever received a detector event: ``SAE_ON`` (1) or ``SAE_OFF`` (2),
  the polarity of its last one (0 = never);
* ``flow`` float32 (H, W, 2) — the stored unit flow direction (sign convention of the paper:
  second component positive, or first if the second is zero);
* ``flow_set`` uint8 — a direction is stored;
* ``tile_t`` int64 (one per ``TILE_PX`` tile) — time (µs) of the tile's last detection attempt.

For an event at ξ_k, the line through ξ_k fitted to the recent SAE pixels of its window by
weighted total least squares (weights exp(-2 α_S age)) has direction = principal eigenvector
of M₁ = Σ w a aᵀ; the detection fires when the event's direction is aligned with the dominant
direction V̄ of the neighbouring stored flow directions (principal eigenvector of
M₂ = Σ w V Vᵀ): |⟨v, V̄⟩| ≥ threshold (0.97 ⇔ the paper's γ = 0.2431).
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import NamedTuple

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from aemot_core import _jitcache
from aemot_core._jitcache import KERNEL

_jitcache.check()


#: ``sae_init`` values: the polarity of a pixel's last detector event (0 = none yet)
SAE_ON = 1
SAE_OFF = 2


class Seed(IntEnum):
    """Layout of the output vector of :func:`seed_footprint` (float64, ``len(Seed)`` values)."""

    CX = 0       # px, centroid of the footprint
    CY = 1
    SXX = 2      # px², covariance of the footprint pixels (+ 1/12 px² of pixel quantisation)
    SXY = 3
    SYY = 4
    DX = 5       # px, half the ON-minus-OFF centroid difference (0 when a polarity is missing)
    DY = 6
    VX = 7       # px/s, normal velocity of the time-surface plane (0 when not OK)
    VY = 8
    V_OK = 9     # 1 when the plane explains at least half of the footprint's time variance
    N = 10       # footprint pixels used
    TAU_S = 11   # s, the footprint's age limit (pixels / tau is a rate lower bound)


N_SEED = len(Seed)


class DetectorMaps(NamedTuple):
    sae_t: np.ndarray
    sae_init: np.ndarray
    flow: np.ndarray
    flow_set: np.ndarray
    tile_t: np.ndarray   # int64 (ceil(H / TILE_PX), ceil(W / TILE_PX)): µs of each tile's last detection attempt
    act_t: np.ndarray    # int64 (H, W): µs of the pixel's last event of any kind (the rule's local contrast); 0 = none


#: side (px) of the tiles whose detection attempts ``detector.tile_min_gap_ms`` spaces
TILE_PX = 16


def make_detector_maps(width: int, height: int) -> DetectorMaps:
    """Allocate zeroed detector maps for a ``width`` x ``height`` sensor."""
    return DetectorMaps(
        sae_t=np.zeros((height, width), dtype=np.int64),
        sae_init=np.zeros((height, width), dtype=np.uint8),
        flow=np.zeros((height, width, 2), dtype=np.float32),
        flow_set=np.zeros((height, width), dtype=np.uint8),
        tile_t=np.full(((height + TILE_PX - 1) // TILE_PX, (width + TILE_PX - 1) // TILE_PX),
                       -(1 << 62), dtype=np.int64),
        act_t=np.zeros((height, width), dtype=np.int64),
    )


@intrinsic
def _prefetch(typingctx, arr, idx):
    """Ask the CPU to fetch the cache line of ``arr[idx]`` (``idx`` a tuple of ints, in bounds).

    A hint only (``llvm.prefetch``, read, keep in all cache levels): nothing is read or
    written, so results cannot change. The SAE windows of a detection are rows far apart in
    memory; requesting all rows first lets their cache misses overlap.
    """
    sig = types.void(arr, idx)

    def codegen(context, builder, signature, args):
        aty = signature.args[0]
        ary = context.make_array(aty)(context, builder, args[0])
        inds = cgutils.unpack_tuple(builder, args[1], len(signature.args[1]))
        ptr = cgutils.get_item_pointer2(
            context, builder, data=ary.data, shape=cgutils.unpack_tuple(builder, ary.shape),
            strides=cgutils.unpack_tuple(builder, ary.strides), layout=aty.layout, inds=inds,
            wraparound=False, boundscheck=False)
        i8p = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        fn = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]),
            "llvm.prefetch.p0")
        builder.call(fn, [builder.bitcast(ptr, i8p), ir.Constant(i32, 0), ir.Constant(i32, 3),
                          ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return sig, codegen


@njit(inline='always', **KERNEL)
def _prefetch_window(maps_t, maps_init, maps_flow, maps_set, x, y, half):
    """Prefetch the rows of the detector window around ``(x, y)`` (inside the image) in all
    four maps (first and last pixel of each row). Modifies nothing."""
    for yy in range(y - half, y + half + 1):
        _prefetch(maps_t, (yy, x - half))
        _prefetch(maps_t, (yy, x + half))
        _prefetch(maps_init, (yy, x - half))
        _prefetch(maps_set, (yy, x - half))
        _prefetch(maps_flow, (yy, x - half, 0))
        _prefetch(maps_flow, (yy, x + half, 1))


@njit(**KERNEL)
def principal_direction(mxx, mxy, myy):
    """Unit principal eigenvector of [[mxx, mxy], [mxy, myy]] with the paper's sign convention.

    Returns ``(vx, vy, anisotropy)`` where anisotropy = 1 - λ_min/λ_max in [0, 1]
    (0 for an isotropic or zero matrix).
    """
    phi = 0.5 * math.atan2(2.0 * mxy, mxx - myy)
    vx = math.cos(phi)
    vy = math.sin(phi)
    if vy < 0.0 or (vy == 0.0 and vx < 0.0):
        vx = -vx
        vy = -vy
    tr = mxx + myy
    disc = math.sqrt(max(0.0, 0.25 * (mxx - myy) * (mxx - myy) + mxy * mxy))
    lmax = 0.5 * tr + disc
    lmin = 0.5 * tr - disc
    aniso = 0.0
    if lmax > 0.0:
        aniso = 1.0 - max(lmin, 0.0) / lmax
    return vx, vy, aniso


@njit(**KERNEL)
def sae_flow_direction(sae_t, sae_init, x, y, t_us, half, alpha_s, min_contrib):
    """Fit the flow direction at pixel (x, y) from its SAE window.

    Returns ``(ok, vx, vy, anisotropy)``; ``ok`` is False when the window leaves the image or
    fewer than ``min_contrib`` initialised pixels (centre included) are in it.
    """
    h, w = sae_t.shape
    if x < half or y < half or x > w - 1 - half or y > h - 1 - half:
        return False, 0.0, 0.0, 0.0
    # count first (bytes, no branch): a sparse window (most noise events) fails without
    # computing a weight
    n_init = 0
    for dy in range(-half, half + 1):
        for dx in range(-half, half + 1):
            n_init += sae_init[y + dy, x + dx] != 0
    if n_init < min_contrib:
        return False, 0.0, 0.0, 0.0
    mxx = 0.0
    mxy = 0.0
    myy = 0.0
    for dy in range(-half, half + 1):
        for dx in range(-half, half + 1):
            if sae_init[y + dy, x + dx] == 0:
                continue
            if dx == 0 and dy == 0:
                continue
            age = (t_us - sae_t[y + dy, x + dx]) * 1e-6
            wgt = math.exp(-2.0 * alpha_s * age)
            mxx += wgt * dx * dx
            mxy += wgt * dx * dy
            myy += wgt * dy * dy
    vx, vy, aniso = principal_direction(mxx, mxy, myy)
    return True, vx, vy, aniso


@njit(**KERNEL)
def detection_score(sae_t, flow, flow_set, x, y, t_us, half, alpha_s, min_active, vx, vy):
    """Alignment |⟨v, V̄⟩| of the event direction with its neighbourhood's dominant direction.

    Returns ``(ok, score)``; ``ok`` is False with fewer than ``min_active`` neighbours holding a
    direction (centre excluded). Weights use the SAE time of each neighbour.
    """
    # count first (bytes, no branch), so that a window with too few directions fails without
    # computing a weight
    n_dir = 0
    for dy in range(-half, half + 1):
        for dx in range(-half, half + 1):
            n_dir += flow_set[y + dy, x + dx] != 0
    n_dir -= flow_set[y, x] != 0   # the centre does not count
    if n_dir < min_active:
        return False, 0.0
    mxx = 0.0
    mxy = 0.0
    myy = 0.0
    for dy in range(-half, half + 1):
        for dx in range(-half, half + 1):
            if dx == 0 and dy == 0:
                continue
            if flow_set[y + dy, x + dx] == 0:
                continue
            age = (t_us - sae_t[y + dy, x + dx]) * 1e-6
            wgt = math.exp(-2.0 * alpha_s * age)
            fx = flow[y + dy, x + dx, 0]
            fy = flow[y + dy, x + dx, 1]
            mxx += wgt * fx * fx
            mxy += wgt * fx * fy
            myy += wgt * fy * fy
    bx, by, _ = principal_direction(mxx, mxy, myy)
    return True, abs(vx * bx + vy * by)


@njit(**KERNEL)
def detector_event(maps_t, maps_init, maps_flow, maps_set, x, y, t_us, half, alpha_s,
                   min_contrib, min_active, threshold, min_aniso):
    """Run direction estimation and the criterion at one (already SAE-written) event.

    Writes the event's flow direction into the field when one is estimated. Returns
    ``(fired, vx, vy)``.
    """
    h, w = maps_t.shape
    if x >= half and y >= half and x <= w - 1 - half and y <= h - 1 - half:
        _prefetch_window(maps_t, maps_init, maps_flow, maps_set, x, y, half)
    ok, vx, vy, aniso = sae_flow_direction(maps_t, maps_init, x, y, t_us, half, alpha_s,
                                           min_contrib)
    if not ok:
        return False, 0.0, 0.0
    if min_aniso > 0.0 and aniso < min_aniso:
        return False, 0.0, 0.0
    maps_flow[y, x, 0] = vx
    maps_flow[y, x, 1] = vy
    maps_set[y, x] = 1
    ok2, score = detection_score(maps_t, maps_flow, maps_set, x, y, t_us, half, alpha_s,
                                 min_active, vx, vy)
    if not ok2:
        return False, vx, vy
    return score >= threshold, vx, vy


# ----------------------------------------------------------------------------- seeding

@njit(**KERNEL)
def _kth_smallest(a, n, k):
    """The k-th smallest (0-based) of ``a[0:n]`` by quickselect; reorders ``a[0:n]``."""
    lo = 0
    hi = n - 1
    while lo < hi:
        piv = a[(lo + hi) // 2]
        i = lo
        j = hi
        while i <= j:
            while a[i] < piv:
                i += 1
            while a[j] > piv:
                j -= 1
            if i <= j:
                tmp = a[i]
                a[i] = a[j]
                a[j] = tmp
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return a[k]


#: packing of a window pixel in the seed's scratch: y << _PACK_Y | x << _PACK_X | polarity
_PACK_X = 2
_PACK_Y = 24
_PACK_MASK = (1 << (_PACK_Y - _PACK_X)) - 1


@njit(inline='always', **KERNEL)
def _inverse2(sxx, sxy, syy):
    """``(ixx, ixy, iyy)``: the inverse of the symmetric 2 x 2 matrix [[sxx, sxy], [sxy, syy]]."""
    det = sxx * syy - sxy * sxy
    return syy / det, -sxy / det, sxx / det


@njit(inline='always', **KERNEL)
def _footprint_pixel(ages, M, j, cx, cy, ixx, ixy, iyy):
    """Footprint pixel ``j`` of the seed's scratch: ``(inside, packed, x, y, x - cx, y - cy)``,
    ``inside`` when it lies within 3 sigma of the estimate (centre ``cx, cy``, inverse
    covariance ``ixx, ixy, iyy``). Reads ``ages``; modifies nothing."""
    v = ages[2 * M + j]
    yy = v >> _PACK_Y
    xx = (v >> _PACK_X) & _PACK_MASK
    ddx = xx - cx
    ddy = yy - cy
    inside = not (ixx * ddx * ddx + 2.0 * ixy * ddx * ddy + iyy * ddy * ddy > 9.0)
    return inside, v, xx, yy, ddx, ddy


def seed_scratch(r_max: int) -> np.ndarray:
    """The ``ages`` scratch of :func:`seed_footprint` for windows up to half-width ``r_max``."""
    return np.empty(3 * (2 * r_max + 1) ** 2, np.int64)


@njit(**KERNEL)
def seed_footprint(sae_t, sae_init, x, y, t_us, half0, r_max, n_young, max_age_us, ages, out):
    """Measure what a detection at ``(x, y, t_us)`` found: its footprint on the SAE.

    The footprint is the window's pixels that fired within the last tau, tau = the age of the
    ``n_young``-th youngest initialised pixel of the window (at most ``max_age_us``). Its
    centroid and covariance are computed, then recomputed twice over the pixels within 3 sigma
    of the previous estimate (robust to the odd noise pixel). The window starts at half-width
    ``half0`` and doubles, up to ``r_max``, while the footprint's 2.5-sigma extent reaches 0.8
    of its half-width (an object larger than the window). Windows of half-width >= 16 px are
    sampled every ``half // 8`` pixels (the moments need no more), so a seed reads at most
    ~300 pixels per pass. Over the same pixels: the ON and OFF centroids (the polarity offset
    is half their difference) and the least-squares plane t = t0 + g . (p - c) of the SAE
    times, whose normal velocity g / |g|² seeds the velocity when the plane explains at least
    half of the times' variance.

    Parameters
    ----------
    sae_t, sae_init : (H, W) int64, uint8
        The SAE (read only); ``sae_init`` holds ``SAE_ON`` / ``SAE_OFF``.
    ages : int64 (>= 3 (2 r_max + 1)²,)
        Scratch (overwritten); :func:`seed_scratch` allocates it.
    out : float64 (>= N_SEED,)
        Receives the :class:`Seed` values.

    Returns
    -------
    bool
        False when fewer than 3 pixels make a footprint (``out`` is then undefined).
    """
    h, w = sae_t.shape
    # scratch: [0, M) ages for the quickselect (reordered), [M, 2M) the same ages in window
    # order, [2M, 3M) the pixels (packed: y, x, polarity). The moment passes then visit only
    # the footprint's pixels, in the window's raster order (the sums are the same, bit for bit)
    M = ages.shape[0] // 3
    R = half0
    while True:
        st = R // 8 if R >= 16 else 1
        x0 = max(0, x - R)
        x1 = min(w - 1, x + R)
        y0 = max(0, y - R)
        y1 = min(h - 1, y + R)
        n = 0
        for yy in range(y0, y1 + 1, st):
            for xx in range(x0, x1 + 1, st):
                # without a branch (foliage makes it unpredictable): every pixel is written,
                # only an initialised one is kept (n advances)
                pol = sae_init[yy, xx]
                a = t_us - sae_t[yy, xx]
                ages[n] = a
                ages[M + n] = a
                ages[2 * M + n] = (yy << _PACK_Y) | (xx << _PACK_X) | pol
                n += pol != 0
        if n < 3:
            return False
        k = min(max(n_young // (st * st), 3), n) - 1
        tau = _kth_smallest(ages, n, k)
        if tau > max_age_us:
            tau = max_age_us
        if tau < 1:
            tau = 1
        # the footprint: the window's pixels no older than tau (kept in window order)
        nf = 0
        for j in range(n):
            a = ages[M + j]
            v = ages[2 * M + j]
            ages[M + nf] = a
            ages[2 * M + nf] = v
            nf += a <= tau
        cx = float(x)
        cy = float(y)
        sxx = 1e12
        sxy = 0.0
        syy = 1e12
        m = 0.0
        for _ in range(3):
            ixx, ixy, iyy = _inverse2(sxx, sxy, syy)
            m = 0.0
            ax = 0.0
            ay = 0.0
            axx = 0.0
            axy = 0.0
            ayy = 0.0
            for j in range(nf):
                inside, v, xx, yy, ddx, ddy = _footprint_pixel(ages, M, j, cx, cy, ixx, ixy, iyy)
                if not inside:
                    continue
                m += 1.0
                ax += xx
                ay += yy
                axx += xx * xx
                axy += xx * yy
                ayy += yy * yy
            if m < 3.0:
                return False
            cx = ax / m
            cy = ay / m
            q = float(st * st) / 12.0  # quantisation of a (sampled) pixel
            sxx = axx / m - cx * cx + q
            sxy = axy / m - cx * cy
            syy = ayy / m - cy * cy + q
        smaj = 0.5 * (sxx + syy) + math.sqrt(0.25 * (sxx - syy) * (sxx - syy) + sxy * sxy)
        if 2.5 * math.sqrt(smaj) > 0.8 * R and R < r_max:
            R = min(2 * R, r_max)
            continue
        break
    ixx, ixy, iyy = _inverse2(sxx, sxy, syy)
    non = 0.0
    noff = 0.0
    onx = 0.0
    ony = 0.0
    ofx = 0.0
    ofy = 0.0
    s_t = 0.0
    s_xt = 0.0
    s_yt = 0.0
    s_tt = 0.0
    qxx = 0.0
    qxy = 0.0
    qyy = 0.0
    for j in range(nf):
        inside, v, xx, yy, ddx, ddy = _footprint_pixel(ages, M, j, cx, cy, ixx, ixy, iyy)
        if not inside:
            continue
        if (v & 3) == SAE_ON:
            non += 1.0
            onx += xx
            ony += yy
        else:
            noff += 1.0
            ofx += xx
            ofy += yy
        tt = -ages[M + j] * 1e-6
        s_t += tt
        s_xt += ddx * tt
        s_yt += ddy * tt
        s_tt += tt * tt
        qxx += ddx * ddx
        qxy += ddx * ddy
        qyy += ddy * ddy
    out[Seed.CX] = cx
    out[Seed.CY] = cy
    out[Seed.SXX] = sxx
    out[Seed.SXY] = sxy
    out[Seed.SYY] = syy
    out[Seed.DX] = 0.0
    out[Seed.DY] = 0.0
    if non >= 3.0 and noff >= 3.0:
        out[Seed.DX] = 0.5 * (onx / non - ofx / noff)
        out[Seed.DY] = 0.5 * (ony / non - ofy / noff)
    # the plane: the offsets sum to ~0 around the centroid, so g = Q^-1 [sum dx t, sum dy t]
    out[Seed.VX] = 0.0
    out[Seed.VY] = 0.0
    out[Seed.V_OK] = 0.0
    dq = qxx * qyy - qxy * qxy
    if dq > 1e-9:
        gx = (qyy * s_xt - qxy * s_yt) / dq
        gy = (qxx * s_yt - qxy * s_xt) / dq
        g2 = gx * gx + gy * gy
        mt = s_t / m
        var_t = s_tt / m - mt * mt
        explained = (gx * s_xt + gy * s_yt) / m
        if g2 > 0.0 and var_t > 0.0 and explained > 0.5 * var_t:
            out[Seed.VX] = gx / g2
            out[Seed.VY] = gy / g2
            out[Seed.V_OK] = 1.0
    out[Seed.N] = m
    out[Seed.TAU_S] = tau * 1e-6
    return True
