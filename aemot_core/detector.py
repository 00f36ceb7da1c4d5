"""Surface of Active Events (SAE), Field of Active Flow Directions, detection criterion.

Paper Sec. III; reference-algorithm §3. Maps are full-resolution arrays indexed ``[y, x]``:

* ``sae_t``  int64 — time (µs) of the last detector event at the pixel;
* ``sae_init`` uint8 — pixel has ever received a detector event;
* ``flow`` float32 (H, W, 2) — the stored unit flow direction (sign convention of the paper:
  second component positive, or first if the second is zero);
* ``flow_set`` uint8 — a direction is stored.

For an event at ξ_k, the line through ξ_k fitted to the recent SAE pixels of its window by
weighted total least squares (weights exp(-2 α_S age)) has direction = principal eigenvector
of M₁ = Σ w a aᵀ; the detection fires when the event's direction is aligned with the dominant
direction V̄ of the neighbouring stored flow directions (principal eigenvector of
M₂ = Σ w V Vᵀ): |⟨v, V̄⟩| ≥ threshold (0.97 ⇔ the paper's γ = 0.2431).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from aemot_core import _jitcache
from aemot_core._jitcache import KERNEL

_jitcache.check()


class DetectorMaps(NamedTuple):
    sae_t: np.ndarray
    sae_init: np.ndarray
    flow: np.ndarray
    flow_set: np.ndarray


def make_detector_maps(width: int, height: int) -> DetectorMaps:
    """Allocate zeroed detector maps for a ``width`` x ``height`` sensor."""
    return DetectorMaps(
        sae_t=np.zeros((height, width), dtype=np.int64),
        sae_init=np.zeros((height, width), dtype=np.uint8),
        flow=np.zeros((height, width, 2), dtype=np.float32),
        flow_set=np.zeros((height, width), dtype=np.uint8),
    )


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
    n_init = 0
    mxx = 0.0
    mxy = 0.0
    myy = 0.0
    for dy in range(-half, half + 1):
        for dx in range(-half, half + 1):
            if sae_init[y + dy, x + dx] == 0:
                continue
            n_init += 1
            if dx == 0 and dy == 0:
                continue
            age = (t_us - sae_t[y + dy, x + dx]) * 1e-6
            wgt = math.exp(-2.0 * alpha_s * age)
            mxx += wgt * dx * dx
            mxy += wgt * dx * dy
            myy += wgt * dy * dy
    if n_init < min_contrib:
        return False, 0.0, 0.0, 0.0
    vx, vy, aniso = principal_direction(mxx, mxy, myy)
    return True, vx, vy, aniso


@njit(**KERNEL)
def detection_score(sae_t, flow, flow_set, x, y, t_us, half, alpha_s, min_active, vx, vy):
    """Alignment |⟨v, V̄⟩| of the event direction with its neighbourhood's dominant direction.

    Returns ``(ok, score)``; ``ok`` is False with fewer than ``min_active`` neighbours holding a
    direction (centre excluded). Weights use the SAE time of each neighbour.
    """
    n_dir = 0
    mxx = 0.0
    mxy = 0.0
    myy = 0.0
    for dy in range(-half, half + 1):
        for dx in range(-half, half + 1):
            if dx == 0 and dy == 0:
                continue
            if flow_set[y + dy, x + dx] == 0:
                continue
            n_dir += 1
            age = (t_us - sae_t[y + dy, x + dx]) * 1e-6
            wgt = math.exp(-2.0 * alpha_s * age)
            fx = flow[y + dy, x + dx, 0]
            fy = flow[y + dy, x + dx, 1]
            mxx += wgt * fx * fx
            mxy += wgt * fx * fy
            myy += wgt * fy * fy
    if n_dir < min_active:
        return False, 0.0
    bx, by, _ = principal_direction(mxx, mxy, myy)
    return True, abs(vx * bx + vy * by)


@njit(**KERNEL)
def detector_event(maps_t, maps_init, maps_flow, maps_set, x, y, t_us, half, alpha_s,
                   min_contrib, min_active, threshold, min_aniso):
    """Run direction estimation and the criterion at one (already SAE-written) event.

    Writes the event's flow direction into the field when one is estimated. Returns
    ``(fired, vx, vy)``.
    """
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
