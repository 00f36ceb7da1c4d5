"""Small, fast scene specifications shared by the simulator tests."""

from __future__ import annotations

import pytest

from aemot_core.sim import ExplicitObject, make_spec


def flat_spec(objects, *, width=96, height=64, duration_s=0.2, noise=False, mismatch=0.0,
              refractory_us=100.0, contrast=0.25, **extra):
    """A flat (untextured) background, no foliage, optional noise, explicit objects only."""
    data = {
        "width": width, "height": height, "duration_s": duration_s,
        "sensor": {"contrast_on": contrast, "contrast_off": contrast,
                   "contrast_sigma": mismatch, "refractory_us": refractory_us},
        "background": {"texture_log_std": (), "texture_scale_px": ()},
        "objects": {"n_visible": 0, "explicit": tuple(objects)},
        "noise": (noise if isinstance(noise, dict) else
                  {"shot_rate_hz": 0.5, "n_hot_pixels": 2} if noise
                  else {"shot_rate_hz": 0.0, "n_hot_pixels": 0}),
    }
    data.update(extra)
    return make_spec(data)


def moving_blob(luminance: float, vx: float = 400.0, **kw) -> ExplicitObject:
    """One blob crossing a 96 x 64 frame left to right along y = 32."""
    args = {"x_px": 15.0, "y_px": 32.0, "vx_px_per_s": vx, "vy_px_per_s": 0.0, "a_px": 4.0, "b_px": 2.5,
                "luminance": luminance}
    args.update(kw)
    return ExplicitObject(**args)


@pytest.fixture(scope="session")
def busy_spec():
    """Everything on at once (texture, foliage, random paths with wings, crossings, noise)."""
    return make_spec({
        "preset": "test-busy", "width": 160, "height": 120, "duration_s": 0.15,
        "objects": {"n_visible": 6, "crossings_per_s": 20.0, "close_passes_per_s": 20.0,
                    "wing_fraction": 0.5, "time_pad_s": 0.5},
        "foliage": {"enabled": True, "region": (0.5, 0.5, 1.0, 1.0), "edge_roughness_px": 8.0},
        "noise": {"shot_rate_hz": 1.0, "n_hot_pixels": 3},
    })
