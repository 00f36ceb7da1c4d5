"""Detector kernels (spec §3) against the naive references in :mod:`tests.core.naive`.

* ``sae_flow_direction``: weighted TLS direction of random SAE windows, the paper's sign
  convention, the window-inside-image and min-contributions gates;
* ``detection_score``: alignment with the neighbourhood's dominant direction, the
  min-active-pixels gate;
* ``detector_event``: flow-field write, the inclusive ``>=`` threshold boundary, the optional
  anisotropy guard.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from aemot_core.detector import (
    detection_score,
    detector_event,
    make_detector_maps,
    principal_direction,
    sae_flow_direction,
)
from tests.core import naive

HALF = 5
ALPHA = 5.0
W, H = 40, 30


def random_window(rng, cx, cy, t_now, density=0.4, max_age_us=300_000, half=HALF):
    """Maps with a random set of initialised SAE pixels (ages up to ``max_age_us``) around (cx, cy)."""
    maps = make_detector_maps(W, H)
    for dy in range(-half, half + 1):
        for dx in range(-half, half + 1):
            if rng.random() < density:
                maps.sae_init[cy + dy, cx + dx] = 1
                maps.sae_t[cy + dy, cx + dx] = t_now - int(rng.integers(0, max_age_us))
    maps.sae_init[cy, cx] = 1
    maps.sae_t[cy, cx] = t_now
    return maps


def set_pixels(maps, pts, t_us):
    for (x, y) in pts:
        maps.sae_init[y, x] = 1
        maps.sae_t[y, x] = t_us


@pytest.mark.parametrize("seed", range(25))
def test_flow_direction_matches_naive_on_random_windows(seed):
    """Direction (incl. sign) and anisotropy equal the naive eigen-decomposition of M₁."""
    rng = np.random.default_rng(seed)
    t = 1_000_000
    cx, cy = int(rng.integers(HALF, W - HALF)), int(rng.integers(HALF, H - HALF))
    maps = random_window(rng, cx, cy, t, density=rng.uniform(0.1, 0.8))
    ok, vx, vy, aniso = sae_flow_direction(maps.sae_t, maps.sae_init, cx, cy, t, HALF, ALPHA, 3)
    ref = naive.flow_direction_gated(maps.sae_t, maps.sae_init, cx, cy, t, HALF, ALPHA, 3)
    assert ok == (ref is not None)
    if ref is None:
        return
    np.testing.assert_allclose([vx, vy], ref, atol=1e-9)
    assert math.hypot(vx, vy) == pytest.approx(1.0, abs=1e-12)
    assert aniso == pytest.approx(
        naive.anisotropy(maps.sae_t, maps.sae_init, cx, cy, t, HALF, ALPHA), abs=1e-9)


def test_flow_direction_weights_recent_pixels_more():
    """Two crossing lines: the more recent one (exp(-2 α age) weights) sets the direction."""
    t = 2_000_000
    maps = make_detector_maps(W, H)
    cx, cy = 20, 15
    horizontal = [(cx + d, cy) for d in range(-5, 6) if d]
    vertical = [(cx, cy + d) for d in range(-5, 6) if d]
    set_pixels(maps, horizontal, t - 10_000)     # 10 ms old: weight 0.90
    set_pixels(maps, vertical, t - 200_000)      # 200 ms old: weight 0.14
    set_pixels(maps, [(cx, cy)], t)
    ok, vx, vy, _ = sae_flow_direction(maps.sae_t, maps.sae_init, cx, cy, t, HALF, ALPHA, 3)
    assert ok
    np.testing.assert_allclose([vx, vy], [1.0, 0.0], atol=1e-12)
    # the same pixels, ages swapped: now vertical
    set_pixels(maps, horizontal, t - 200_000)
    set_pixels(maps, vertical, t - 10_000)
    ok, vx, vy, _ = sae_flow_direction(maps.sae_t, maps.sae_init, cx, cy, t, HALF, ALPHA, 3)
    assert ok
    np.testing.assert_allclose([abs(vx), vy], [0.0, 1.0], atol=1e-12)


@pytest.mark.parametrize("slope_deg", [-60.0, -30.0, -1.0, 20.0, 45.0, 89.0, 90.0, 135.0, 179.0])
def test_flow_direction_sign_convention(slope_deg):
    """PAPER convention: second component >= 0 (first > 0 when the second is 0)."""
    t = 500_000
    maps = make_detector_maps(W, H)
    cx, cy = 20, 15
    a = math.radians(slope_deg)
    pts = {(cx + round(k * math.cos(a)), cy + round(k * math.sin(a))) for k in range(-5, 6)}
    set_pixels(maps, pts, t)
    ok, vx, vy, _ = sae_flow_direction(maps.sae_t, maps.sae_init, cx, cy, t, HALF, ALPHA, 3)
    assert ok
    assert vy > 0 or (vy == 0 and vx > 0)
    ref = naive.flow_direction(maps.sae_t, maps.sae_init, cx, cy, t, HALF, ALPHA)
    np.testing.assert_allclose([vx, vy], ref, atol=1e-9)


def test_principal_direction_horizontal_points_right():
    """The zero-second-component case: (1, 0), never (-1, 0)."""
    vx, vy, aniso = principal_direction(4.0, 0.0, 1.0)
    assert (vx, vy) == (1.0, 0.0)
    assert aniso == pytest.approx(0.75)
    vx, vy, aniso = principal_direction(0.0, 0.0, 0.0)   # degenerate: defined, no NaN
    assert math.isfinite(vx) and math.isfinite(vy) and aniso == 0.0


@pytest.mark.parametrize("x,y,ok", [
    (HALF, 15, True), (HALF - 1, 15, False),
    (W - 1 - HALF, 15, True), (W - HALF, 15, False),
    (20, HALF, True), (20, HALF - 1, False),
    (20, H - 1 - HALF, True), (20, H - HALF, False),
])
def test_flow_direction_window_must_lie_inside_image(x, y, ok):
    """§3.2: h <= x <= W-1-h and h <= y <= H-1-h; otherwise no direction."""
    maps = make_detector_maps(W, H)
    maps.sae_init[:] = 1
    maps.sae_t[:] = 0
    maps.sae_t[y, :] = 1000    # a recent horizontal line through the event
    got = sae_flow_direction(maps.sae_t, maps.sae_init, x, y, 1000, HALF, ALPHA, 3)
    assert got[0] is ok
    assert (naive.flow_direction_gated(maps.sae_t, maps.sae_init, x, y, 1000, HALF, ALPHA, 3)
            is not None) is ok


@pytest.mark.parametrize("min_contrib", [2, 3, 5, 9])
def test_flow_direction_min_contributions_counts_centre(min_contrib):
    """§3.2: n_I includes the centre; exactly min_contrib passes, one fewer fails."""
    t = 100_000
    cx, cy = 20, 15
    others = [(cx + 1, cy), (cx - 2, cy + 1), (cx + 3, cy - 1), (cx - 4, cy - 2), (cx + 2, cy + 3),
              (cx - 1, cy - 4), (cx + 5, cy + 5), (cx - 5, cy + 4)]
    for n_others, expect in ((min_contrib - 1, True), (min_contrib - 2, False)):
        maps = make_detector_maps(W, H)
        set_pixels(maps, [(cx, cy)] + others[:n_others], t)
        # pixels just outside the window never count
        set_pixels(maps, [(cx + HALF + 1, cy), (cx, cy - HALF - 1)], t)
        ok, *_ = sae_flow_direction(maps.sae_t, maps.sae_init, cx, cy, t, HALF, ALPHA, min_contrib)
        assert ok is expect, (n_others, min_contrib)


def _field(rng, cx, cy, t, n_dirs, spread_rad, base_rad):
    """Maps with ``n_dirs`` neighbours holding directions near ``base_rad``."""
    maps = make_detector_maps(W, H)
    offs = [(dx, dy) for dy in range(-HALF, HALF + 1) for dx in range(-HALF, HALF + 1)
            if (dx, dy) != (0, 0)]
    for k in rng.permutation(len(offs))[:n_dirs]:
        dx, dy = offs[k]
        a = base_rad + rng.normal(0, spread_rad)
        maps.flow[cy + dy, cx + dx] = (math.cos(a), math.sin(a))
        maps.flow_set[cy + dy, cx + dx] = 1
        maps.sae_init[cy + dy, cx + dx] = 1
        maps.sae_t[cy + dy, cx + dx] = t - int(rng.integers(0, 200_000))
    return maps


@pytest.mark.parametrize("seed", range(15))
def test_detection_score_matches_naive(seed):
    """|<v, V̄>| with V̄ the principal eigenvector of Σ w V Vᵀ (weights from SAE times)."""
    rng = np.random.default_rng(100 + seed)
    t = 3_000_000
    cx, cy = 20, 15
    maps = _field(rng, cx, cy, t, int(rng.integers(3, 60)), rng.uniform(0.05, 1.5),
                  rng.uniform(0, math.pi))
    a = rng.uniform(0, 2 * math.pi)
    v = np.array([math.cos(a), math.sin(a)])
    ok, score = detection_score(maps.sae_t, maps.flow, maps.flow_set, cx, cy, t, HALF, ALPHA, 3,
                                v[0], v[1])
    assert ok
    ref = naive.detection_score(maps.sae_t, maps.flow, maps.flow_set, cx, cy, t, HALF, ALPHA, v)
    assert score == pytest.approx(ref, abs=1e-7)
    assert 0.0 <= score <= 1.0 + 1e-12


def test_detection_score_min_active_pixels_excludes_centre():
    """§3.4: n_D counts neighbours only; the centre's own direction never counts."""
    rng = np.random.default_rng(7)
    t = 1_000_000
    cx, cy = 20, 15
    maps = _field(rng, cx, cy, t, 3, 0.1, 0.5)
    maps.flow[cy, cx] = (1.0, 0.0)
    maps.flow_set[cy, cx] = 1
    assert naive.count_directions(maps.flow_set, cx, cy, HALF) == 3
    ok3, _ = detection_score(maps.sae_t, maps.flow, maps.flow_set, cx, cy, t, HALF, ALPHA, 3, 1.0, 0.0)
    ok4, s4 = detection_score(maps.sae_t, maps.flow, maps.flow_set, cx, cy, t, HALF, ALPHA, 4, 1.0, 0.0)
    assert ok3 and not ok4 and s4 == 0.0


def _expected_fire(maps, x, y, t, half, alpha, min_contrib, min_active, thr):
    """Naive §3.2-3.4 decision on copies of the maps: (fired, direction or None)."""
    v = naive.flow_direction_gated(maps.sae_t, maps.sae_init, x, y, t, half, alpha, min_contrib)
    if v is None:
        return False, None
    fl = maps.flow.copy()
    fs = maps.flow_set.copy()
    fl[y, x] = v
    fs[y, x] = 1
    if naive.count_directions(fs, x, y, half) < min_active:
        return False, v
    return naive.detection_score(maps.sae_t, fl, fs, x, y, t, half, alpha, v) >= thr, v


@pytest.mark.parametrize("seed", range(20))
def test_detector_event_matches_naive_decision(seed):
    """Random line-like SAE windows with random stored directions: same decision, same write."""
    rng = np.random.default_rng(300 + seed)
    t = 2_000_000
    cx, cy = 20, 15
    base = rng.uniform(0, math.pi)
    maps = _field(rng, cx, cy, t, int(rng.integers(0, 40)), rng.uniform(0.02, 0.6), base)
    for k in range(-5, 6):  # a line through the event at ``base`` + a random tilt
        a = base + rng.normal(0, 0.3)
        set_pixels(maps, [(cx + round(k * math.cos(a)), cy + round(k * math.sin(a)))],
                   t - int(rng.integers(0, 50_000)))
    thr = 0.97
    want, v = _expected_fire(maps, cx, cy, t, HALF, ALPHA, 3, 3, thr)
    flow_before = maps.flow.copy()
    fired, vx, vy = detector_event(maps.sae_t, maps.sae_init, maps.flow, maps.flow_set, cx, cy, t,
                                   HALF, ALPHA, 3, 3, thr, 0.0)
    assert fired == want
    np.testing.assert_allclose([vx, vy], v, atol=1e-9)
    # the event's direction is stored (float32), nothing else changes
    np.testing.assert_allclose(maps.flow[cy, cx], v, atol=1e-7)
    assert maps.flow_set[cy, cx] == 1
    flow_before[cy, cx] = maps.flow[cy, cx]
    np.testing.assert_array_equal(maps.flow, flow_before)


def test_detector_event_threshold_is_inclusive():
    """score == threshold fires (REF '>='); the next float above it does not."""
    rng = np.random.default_rng(11)
    t = 1_000_000
    cx, cy = 20, 15
    maps0 = _field(rng, cx, cy, t, 20, 0.2, 0.4)
    set_pixels(maps0, [(cx + k, cy + round(0.4 * k)) for k in range(-5, 6)], t - 1000)

    def fresh():
        return type(maps0)(*(a.copy() for a in maps0))

    m = fresh()
    ok, vx, vy, _ = sae_flow_direction(m.sae_t, m.sae_init, cx, cy, t, HALF, ALPHA, 3)
    assert ok
    m.flow[cy, cx] = (vx, vy)
    m.flow_set[cy, cx] = 1
    ok2, score = detection_score(m.sae_t, m.flow, m.flow_set, cx, cy, t, HALF, ALPHA, 3, vx, vy)
    assert ok2 and 0.5 < score < 1.0
    m = fresh()
    assert detector_event(m.sae_t, m.sae_init, m.flow, m.flow_set, cx, cy, t, HALF, ALPHA, 3, 3,
                          score, 0.0)[0]
    m = fresh()
    assert not detector_event(m.sae_t, m.sae_init, m.flow, m.flow_set, cx, cy, t, HALF, ALPHA, 3,
                              3, float(np.nextafter(score, 2.0)), 0.0)[0]


def test_detector_event_no_direction_writes_nothing():
    """A failed gate (too few contributions, window off the image) leaves the field untouched."""
    maps = make_detector_maps(W, H)
    set_pixels(maps, [(20, 15), (21, 15)], 1000)
    before = maps.flow_set.copy()
    fired, vx, vy = detector_event(maps.sae_t, maps.sae_init, maps.flow, maps.flow_set, 20, 15,
                                   1000, HALF, ALPHA, 3, 3, 0.97, 0.0)
    assert (fired, vx, vy) == (False, 0.0, 0.0)
    np.testing.assert_array_equal(maps.flow_set, before)
    set_pixels(maps, [(1, 1), (2, 1), (3, 1)], 1000)
    assert detector_event(maps.sae_t, maps.sae_init, maps.flow, maps.flow_set, 2, 1, 1000, HALF,
                          ALPHA, 3, 3, 0.97, 0.0) == (False, 0.0, 0.0)
    assert maps.flow_set.sum() == 0


def test_detector_event_anisotropy_guard():
    """min_anisotropy > 0 rejects a near-isotropic window (no direction stored); 0 disables."""
    maps = make_detector_maps(W, H)
    cx, cy = 20, 15
    ring = [(cx + dx, cy + dy) for dx in (-2, 0, 2) for dy in (-2, 0, 2)]   # isotropic cross+diag
    set_pixels(maps, ring, 1000)
    _, _, _, aniso = sae_flow_direction(maps.sae_t, maps.sae_init, cx, cy, 1000, HALF, ALPHA, 3)
    assert aniso < 1e-9
    fired, vx, vy = detector_event(maps.sae_t, maps.sae_init, maps.flow, maps.flow_set, cx, cy,
                                   1000, HALF, ALPHA, 3, 3, 0.97, 0.1)
    assert (fired, vx, vy) == (False, 0.0, 0.0) and maps.flow_set[cy, cx] == 0
    detector_event(maps.sae_t, maps.sae_init, maps.flow, maps.flow_set, cx, cy, 1000, HALF, ALPHA,
                   3, 3, 0.97, 0.0)
    assert maps.flow_set[cy, cx] == 1


@pytest.mark.parametrize("seed", range(6))
def test_kth_smallest_matches_sort(seed):
    """The footprint seed's quickselect picks the k-th smallest, ties included."""
    from aemot_core.detector import _kth_smallest

    rng = np.random.default_rng(seed)
    for n in (3, 5, 40, 441):
        a = rng.integers(0, 20 if seed % 2 else 10_000, n).astype(np.int64)
        for k in sorted({0, 1, n // 3, min(n - 1, 63)}):
            want = np.sort(a)[k]
            assert _kth_smallest(a.copy(), n, k) == want


def _blob_sae(rng, cx, cy, sd, n_ev, t_end, noise):
    """An SAE with a Gaussian blob of ON (right half) / OFF events and uniform noise pixels."""
    sae_t = np.zeros((120, 160), np.int64)
    sae_init = np.zeros((120, 160), np.uint8)
    for _ in range(noise):
        xx, yy = rng.integers(0, 160), rng.integers(0, 120)
        sae_t[yy, xx] = rng.integers(0, t_end)
        sae_init[yy, xx] = rng.integers(1, 3)
    ts = np.sort(rng.integers(t_end - 20_000, t_end, n_ev))
    for t in ts:
        xx = int(round(cx + sd[0] * rng.standard_normal()))
        yy = int(round(cy + sd[1] * rng.standard_normal()))
        if 0 <= xx < 160 and 0 <= yy < 120:
            sae_t[yy, xx] = t
            sae_init[yy, xx] = 1 if xx >= cx else 2
    return sae_t, sae_init


@pytest.mark.parametrize("seed,sd", [(0, (2.0, 2.0)), (1, (6.0, 3.0)), (2, (12.0, 9.0)),
                                     (3, (1.0, 1.0)), (4, (20.0, 14.0))])
def test_seed_footprint_matches_naive(seed, sd):
    """The footprint seed (passes over the compacted footprint) equals the plain numpy one
    on blobs from 1 to 20 px with noise, small (one window) to large (grown to r_max)."""
    from aemot_core.detector import N_SEED, seed_footprint, seed_scratch

    rng = np.random.default_rng(seed)
    sae_t, sae_init = _blob_sae(rng, 80.0, 60.0, sd, 600, 1_000_000, 400)
    out = np.zeros(N_SEED)
    for x, y in ((80, 60), (82, 57), (75, 66)):
        ok = seed_footprint(sae_t, sae_init, x, y, 1_000_000, 5, 32, 30, 500_000,
                            seed_scratch(32), out)
        want = naive.seed_footprint(sae_t, sae_init, x, y, 1_000_000, 5, 32, 30, 500_000)
        assert ok == (want is not None)
        if ok:
            np.testing.assert_allclose(out, want, rtol=1e-9, atol=1e-9)
