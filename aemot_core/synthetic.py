"""Seeded synthetic event streams for tests, benchmarks and demos.

These follow the tracker's own generative blob model (Gaussian events around a moving
centre, positive events ahead and negative behind), which makes them the right tool to test
the filter and association in isolation. Realistic rendered scenes (log-intensity pixels,
contrast thresholds, clutter) come from :mod:`aemot_core.sim`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aemot_core.events import EVENT_DTYPE


@dataclass(frozen=True)
class Blob:
    """A blob moving on a straight line (or any callable path).

    Attributes
    ----------
    x0, y0 : float       start position (px) at ``t_start_us``
    vx, vy : float       velocity (px/s)
    a, b : float         1-sigma semi-axes (px), a along ``theta``
    theta : float        orientation (rad)
    rate_hz : float      events per second it emits
    offset_px : float    polarity offset along the motion (positive events lead)
    t_start_us, t_end_us : int   active interval
    """

    x0: float
    y0: float
    vx: float
    vy: float
    a: float = 2.0
    b: float = 1.5
    theta: float = 0.0
    rate_hz: float = 20000.0
    offset_px: float = 1.0
    t_start_us: int = 0
    t_end_us: int = 1_000_000

    def position(self, t_us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dt = (np.asarray(t_us, dtype=np.float64) - self.t_start_us) * 1e-6
        return self.x0 + self.vx * dt, self.y0 + self.vy * dt


def blob_events(blob: Blob, rng: np.random.Generator, width: int, height: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """Sample one blob's events; returns (events, true centre xy at each event)."""
    dur = (blob.t_end_us - blob.t_start_us) * 1e-6
    n = rng.poisson(blob.rate_hz * dur)
    t = np.sort(rng.integers(blob.t_start_us, blob.t_end_us, size=n))
    cx, cy = blob.position(t)
    pol = np.where(rng.random(n) < 0.5, 1, -1)
    speed = np.hypot(blob.vx, blob.vy)
    ux, uy = (blob.vx / speed, blob.vy / speed) if speed > 0 else (1.0, 0.0)
    g = rng.standard_normal((n, 2)) * np.array([blob.a, blob.b])
    c, s = np.cos(blob.theta), np.sin(blob.theta)
    ex = c * g[:, 0] - s * g[:, 1] + pol * blob.offset_px * ux
    ey = s * g[:, 0] + c * g[:, 1] + pol * blob.offset_px * uy
    x = np.rint(cx + ex)
    y = np.rint(cy + ey)
    keep = (x >= 0) & (x < width) & (y >= 0) & (y < height)
    ev = np.zeros(int(keep.sum()), EVENT_DTYPE)
    ev["x"] = x[keep]
    ev["y"] = y[keep]
    ev["p"] = pol[keep]
    ev["t"] = t[keep]
    return ev, np.stack([cx[keep], cy[keep]], axis=1)


def noise_events(rate_hz: float, duration_us: int, rng: np.random.Generator, width: int,
                 height: int, t0_us: int = 0) -> np.ndarray:
    """Uniform background activity at ``rate_hz`` events/s over the whole sensor."""
    n = rng.poisson(rate_hz * duration_us * 1e-6)
    ev = np.zeros(n, EVENT_DTYPE)
    ev["x"] = rng.integers(0, width, n)
    ev["y"] = rng.integers(0, height, n)
    ev["p"] = np.where(rng.random(n) < 0.5, 1, -1)
    ev["t"] = np.sort(rng.integers(t0_us, t0_us + duration_us, n))
    return ev


def scene(blobs: list[Blob], noise_hz: float, duration_us: int, width: int, height: int,
          seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Merge blobs and noise into one time-sorted stream.

    Returns ``(events, labels)``: labels are 1 + blob index, 0 for noise.
    """
    rng = np.random.default_rng(seed)
    parts, labels = [], []
    for k, b in enumerate(blobs):
        ev, _ = blob_events(b, rng, width, height)
        parts.append(ev)
        labels.append(np.full(ev.shape[0], k + 1, np.int32))
    nz = noise_events(noise_hz, duration_us, rng, width, height)
    parts.append(nz)
    labels.append(np.zeros(nz.shape[0], np.int32))
    ev = np.concatenate(parts)
    lab = np.concatenate(labels)
    order = np.argsort(ev["t"], kind="stable")
    return ev[order], lab[order]


def swarm(n_blobs: int = 80, width: int = 1280, height: int = 720, duration_us: int = 1_000_000,
          noise_hz: float = 100_000.0, rate_hz: float = 10_000.0, seed: int = 0
          ) -> tuple[np.ndarray, np.ndarray, list[Blob]]:
    """``n_blobs`` blobs crossing the sensor at 100-1500 px/s plus uniform noise."""
    rng = np.random.default_rng(seed)
    blobs = []
    for _ in range(n_blobs):
        speed = rng.uniform(100, 1500)
        ang = rng.uniform(0, 2 * np.pi)
        blobs.append(Blob(x0=rng.uniform(50, width - 50), y0=rng.uniform(50, height - 50),
                          vx=speed * np.cos(ang), vy=speed * np.sin(ang),
                          a=rng.uniform(1.5, 3.0), b=rng.uniform(1.0, 1.5),
                          theta=ang, rate_hz=rate_hz, t_start_us=0, t_end_us=duration_us))
    ev, lab = scene(blobs, noise_hz, duration_us, width, height, seed=seed + 1)
    return ev, lab, blobs


def steady_swarm(n_visible: int = 80, width: int = 1280, height: int = 720,
                 duration_us: int = 1_000_000, noise_hz: float = 100_000.0,
                 rate_hz: float = 10_000.0, life_us: int = 300_000, seed: int = 0
                 ) -> tuple[np.ndarray, np.ndarray, list[Blob]]:
    """About ``n_visible`` blobs in view at every moment, plus uniform noise.

    Each blob lives ``life_us`` on a straight path at 100-1500 px/s that stays inside the
    sensor; start times are staggered so that the count in view is steady (unlike
    :func:`swarm`, whose blobs all start at once and leave the frame).
    """
    rng = np.random.default_rng(seed)
    n = int(round(n_visible * (duration_us + life_us) / life_us))
    life_s = life_us * 1e-6
    blobs = []
    for _ in range(n):
        t0 = int(rng.uniform(-life_us, duration_us))
        speed = rng.uniform(100, 1500)
        ang = rng.uniform(0, 2 * np.pi)
        # start where the whole path of this life stays 20 px inside the frame (a path too
        # long for the sensor is flown at a quarter of the speed)
        for scale in (1.0, 0.25):
            vx, vy = speed * scale * np.cos(ang), speed * scale * np.sin(ang)
            lo_x, hi_x = 20 - min(0.0, vx * life_s), width - 20 - max(0.0, vx * life_s)
            lo_y, hi_y = 20 - min(0.0, vy * life_s), height - 20 - max(0.0, vy * life_s)
            if lo_x < hi_x and lo_y < hi_y:
                break
        x0, y0 = rng.uniform(lo_x, hi_x), rng.uniform(lo_y, hi_y)
        if t0 < 0:  # already flying at t = 0: start it where it would be then
            x0, y0 = x0 - vx * t0 * 1e-6, y0 - vy * t0 * 1e-6
        blobs.append(Blob(x0=x0, y0=y0, vx=vx, vy=vy, a=rng.uniform(1.5, 3.0),
                          b=rng.uniform(1.0, 1.5), theta=ang, rate_hz=rate_hz,
                          t_start_us=max(t0, 0), t_end_us=min(t0 + life_us, duration_us)))
    ev, lab = scene(blobs, noise_hz, duration_us, width, height, seed=seed + 1)
    return ev, lab, blobs
