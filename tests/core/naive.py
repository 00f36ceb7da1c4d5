"""Plain-Python/numpy reference implementations, written from the paper and the spec.

Slow and obvious on purpose: the numba kernels are tested against these.
"""

from __future__ import annotations

import math

import numpy as np


def rot(th: float) -> np.ndarray:
    return np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])


def h_measure(x: np.ndarray, xi: np.ndarray, sigma: float) -> np.ndarray:
    """H = Λ⁻¹ (ξ - σΔ - p)."""
    R = rot(x[6])
    Lam = R @ np.diag([x[4], x[5]]) @ R.T
    return np.linalg.solve(Lam, xi - sigma * x[8:10] - x[0:2])


def g_measure(x: np.ndarray, past_u: np.ndarray) -> float:
    """G = Σ_j (u_j1²/λ1² + u_j2²/λ2²) with frozen body-frame residuals u_j."""
    return float(np.sum(past_u[:, 0] ** 2 / x[4] ** 2 + past_u[:, 1] ** 2 / x[5] ** 2))


def numeric_jacobian(f, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    y0 = np.atleast_1d(f(x))
    J = np.zeros((y0.size, x.size))
    for j in range(x.size):
        xp = x.copy()
        xm = x.copy()
        xp[j] += eps
        xm[j] -= eps
        J[:, j] = (np.atleast_1d(f(xp)) - np.atleast_1d(f(xm))) / (2 * eps)
    return J


def ekf_predict(x, P, dt, qdiag):
    """Constant velocity / constant rate prediction with isotropic noise."""
    F = np.eye(10)
    F[0, 2] = F[1, 3] = F[6, 7] = dt
    return F @ x, F @ P @ F.T + np.diag(qdiag) * dt


def ekf_update(x, P, xi, sigma, past_u, reference_count=True):
    """One EKF update with H (and G when past residuals exist), Jacobians by finite differences."""
    n_g = past_u.shape[0]
    f_h = lambda s: h_measure(s, xi, sigma)
    C = numeric_jacobian(f_h, x)
    h = f_h(x)
    z = np.zeros(2)
    R = np.eye(2)
    if n_g > 0:
        f_g = lambda s: g_measure(s, past_u)
        Cg = numeric_jacobian(f_g, x)
        n_t = n_g + 1 if reference_count else n_g
        C = np.vstack([C, Cg])
        h = np.concatenate([h, [f_g(x)]])
        z = np.concatenate([z, [2.0 * n_t]])
        R = np.diag([1.0, 1.0, 4.0 * n_t])
    S = C @ P @ C.T + R
    K = P @ C.T @ np.linalg.inv(S)
    xn = x + K @ (z - h)
    Pn = P - K @ S @ K.T
    return xn, Pn


def flow_direction(sae_t_us, sae_init, x, y, t_us, half, alpha_s):
    """Direction of the weighted TLS line through (x, y): eigenvector of the largest eigenvalue."""
    M = np.zeros((2, 2))
    for dy in range(-half, half + 1):
        for dx in range(-half, half + 1):
            if (dx, dy) == (0, 0) or not sae_init[y + dy, x + dx]:
                continue
            w = math.exp(-2 * alpha_s * (t_us - sae_t_us[y + dy, x + dx]) * 1e-6)
            a = np.array([dx, dy], float)
            M += w * np.outer(a, a)
    vals, vecs = np.linalg.eigh(M)
    v = vecs[:, np.argmax(vals)]
    if v[1] < 0 or (v[1] == 0 and v[0] < 0):
        v = -v
    return v


def detection_score(sae_t_us, flow, flow_set, x, y, t_us, half, alpha_s, v):
    M = np.zeros((2, 2))
    for dy in range(-half, half + 1):
        for dx in range(-half, half + 1):
            if (dx, dy) == (0, 0) or not flow_set[y + dy, x + dx]:
                continue
            w = math.exp(-2 * alpha_s * (t_us - sae_t_us[y + dy, x + dx]) * 1e-6)
            f = flow[y + dy, x + dx].astype(float)
            M += w * np.outer(f, f)
    vals, vecs = np.linalg.eigh(M)
    vbar = vecs[:, np.argmax(vals)]
    return abs(float(v @ vbar))


def gate_value(x, xi, sigma, form="inverse"):
    """e'Λ⁻¹e (reference) or e'Λ⁻²e (paper)."""
    R = rot(x[6])
    Lam = R @ np.diag([x[4], x[5]]) @ R.T
    e = xi - sigma * x[8:10] - x[0:2]
    Li = np.linalg.inv(Lam)
    M = Li if form == "inverse" else Li @ Li
    return float(e @ M @ e)


# ----------------------------------------------------------------------------- additions (tests)

def flow_direction_gated(sae_t_us, sae_init, x, y, t_us, half, alpha_s, min_contrib):
    """Spec §3.2-3.3: the direction, or None when a gate fails.

    Gates: the whole (2 half + 1)² window must lie inside the image, and at least
    ``min_contrib`` initialised pixels (centre included) must lie in it.
    """
    h, w = sae_init.shape
    if not (half <= x <= w - 1 - half and half <= y <= h - 1 - half):
        return None
    n_init = int(np.asarray(sae_init[y - half:y + half + 1, x - half:x + half + 1]).astype(bool).sum())
    if n_init < min_contrib:
        return None
    return flow_direction(sae_t_us, sae_init, x, y, t_us, half, alpha_s)


def anisotropy(sae_t_us, sae_init, x, y, t_us, half, alpha_s):
    """1 - λ_min/λ_max of the regression moment matrix M₁ (spec §3.3, optional guard)."""
    M = np.zeros((2, 2))
    for dy in range(-half, half + 1):
        for dx in range(-half, half + 1):
            if (dx, dy) == (0, 0) or not sae_init[y + dy, x + dx]:
                continue
            w = math.exp(-2 * alpha_s * (t_us - sae_t_us[y + dy, x + dx]) * 1e-6)
            M += w * np.outer([dx, dy], [dx, dy])
    vals = np.linalg.eigvalsh(M)
    return 0.0 if vals[1] <= 0 else 1.0 - max(vals[0], 0.0) / vals[1]


def count_directions(flow_set, x, y, half):
    """n_D of spec §3.4: neighbours holding a direction, centre excluded."""
    win = np.asarray(flow_set[y - half:y + half + 1, x - half:x + half + 1]).astype(bool)
    return int(win.sum()) - int(bool(flow_set[y, x]))


def aligned_velocity_noise(v, q_v, r, mode):
    """Spec §5.2 velocity block Q_v in its eigen form (written independently of the code's).

    ``aligned_reference`` (REF quirk, N = vvᵀ/|v|):
    Q_v = q_v [((2r - 1)|v| + (1 - r)) ûûᵀ + (1 - r) û⊥û⊥ᵀ];
    ``aligned_projector`` (N = vvᵀ/|v|²): Q_v = q_v [r ûûᵀ + (1 - r) û⊥û⊥ᵀ].
    """
    v = np.asarray(v, float)
    speed = float(np.hypot(v[0], v[1]))
    u = v / speed
    up = np.array([-u[1], u[0]])
    if mode == "aligned_reference":
        along = (2 * r - 1) * speed + (1 - r)
    elif mode == "aligned_projector":
        along = r
    else:
        raise ValueError(mode)
    return q_v * (along * np.outer(u, u) + (1 - r) * np.outer(up, up))


def ekf_predict_aligned(x, P, dt, qdiag, q_v, r, mode):
    """Prediction with the velocity block of Q replaced by :func:`aligned_velocity_noise`."""
    F = np.eye(10)
    F[0, 2] = F[1, 3] = F[6, 7] = dt
    Q = np.diag(np.asarray(qdiag, float))
    Q[2:4, 2:4] = aligned_velocity_noise(x[2:4], q_v, r, mode)
    return F @ x, F @ P @ F.T + Q * dt


def body_residual(x, xi, sigma):
    """u = R(θ)ᵀ (ξ - σΔ - p), the body-frame residual pushed into the G ring buffer."""
    return rot(x[6]).T @ (np.asarray(xi, float) - sigma * x[8:10] - x[0:2])


def canonical_shape(l1, l2, th):
    """(major, minor, θ in [0, π)) describing the same ellipse."""
    if l1 < l2:
        l1, l2, th = l2, l1, th + math.pi / 2
    return l1, l2, th % math.pi


def seed_footprint(sae_t_us, sae_init, x, y, t_us, half0, r_max, n_young, max_age_us):
    """The footprint seed as its docstring states it, with numpy; None when no footprint.

    Returns ``(cx, cy, sxx, sxy, syy, dx, dy, vx, vy, v_ok, n, tau_s)``. Sums run over the
    window in raster order (as the kernel's), so results agree to rounding.
    """
    h, w = sae_t_us.shape
    R = half0
    while True:
        st = R // 8 if R >= 16 else 1
        ys = np.arange(max(0, y - R), min(h - 1, y + R) + 1, st)
        xs = np.arange(max(0, x - R), min(w - 1, x + R) + 1, st)
        yy, xx = (a.ravel() for a in np.meshgrid(ys, xs, indexing="ij"))
        init = sae_init[yy, xx] != 0
        ages = (t_us - sae_t_us[yy, xx])[init]
        if ages.size < 3:
            return None
        k = min(max(n_young // (st * st), 3), ages.size) - 1
        tau = min(max(int(np.sort(ages)[k]), 1), max_age_us)
        fp = init & (t_us - sae_t_us[yy, xx] <= tau)
        px, py = xx[fp].astype(float), yy[fp].astype(float)
        c = np.array([float(x), float(y)])
        S = np.diag([1e12, 1e12])
        for _ in range(3):
            d = np.stack([px - c[0], py - c[1]], 1)
            keep = np.einsum("ni,ij,nj->n", d, np.linalg.inv(S), d) <= 9.0
            if keep.sum() < 3:
                return None
            q = np.stack([px[keep], py[keep]], 1)
            c = q.mean(0)
            S = (q - c).T @ (q - c) / len(q) + np.eye(2) * st * st / 12.0
        smaj = np.linalg.eigvalsh(S).max()
        if 2.5 * math.sqrt(smaj) > 0.8 * R and R < r_max:
            R = min(2 * R, r_max)
            continue
        break
    d = np.stack([px - c[0], py - c[1]], 1)
    keep = np.einsum("ni,ij,nj->n", d, np.linalg.inv(S), d) <= 9.0
    on = keep & (sae_init[yy, xx][fp] == 1)
    off = keep & (sae_init[yy, xx][fp] == 2)
    dx = dy = 0.0
    if on.sum() >= 3 and off.sum() >= 3:
        dx = 0.5 * (px[on].mean() - px[off].mean())
        dy = 0.5 * (py[on].mean() - py[off].mean())
    tt = -(t_us - sae_t_us[yy, xx][fp][keep]) * 1e-6
    dk = d[keep]
    Q = dk.T @ dk
    vx = vy = v_ok = 0.0
    if np.linalg.det(Q) > 1e-9:
        g = np.linalg.solve(Q, dk.T @ tt)
        m = len(tt)
        var_t = (tt * tt).mean() - tt.mean() ** 2
        explained = float(g @ (dk.T @ tt)) / m
        if g @ g > 0 and var_t > 0 and explained > 0.5 * var_t:
            vx, vy, v_ok = g[0] / (g @ g), g[1] / (g @ g), 1.0
    return (c[0], c[1], S[0, 0], S[0, 1], S[1, 1], dx, dy, vx, vy, v_ok, float(keep.sum()),
            tau * 1e-6)
