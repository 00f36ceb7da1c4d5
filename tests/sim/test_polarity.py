"""Polarity and leading/trailing-edge structure of rendered moving blobs."""

from __future__ import annotations

import numpy as np
import pytest

from aemot_core.sim import simulate
from tests.sim.conftest import flat_spec, moving_blob


def _dx_by_polarity(scene):
    """Event x minus the object's centre at the event time, split by polarity."""
    ev = scene.events
    x_c = 15.0 + 400.0 * ev["t"] * 1e-6
    dx = ev["x"] - x_c
    mid = (ev["t"] > 20_000) & (ev["t"] < 150_000)  # blob fully inside the frame
    return dx[mid & (ev["p"] > 0)], dx[mid & (ev["p"] < 0)]


@pytest.mark.parametrize("luminance, leading", [(2.5, 1), (0.35, -1)])
def test_leading_and_trailing_edges(luminance, leading):
    sc = simulate(flat_spec([moving_blob(luminance)]), seed=0)
    on, off = _dx_by_polarity(sc)
    assert on.size > 100 and off.size > 100
    lead, trail = (on, off) if leading > 0 else (off, on)
    # the leading edge brightens (bright blob) / darkens (dark blob), the trailing edge the reverse
    assert np.mean(lead > 0) > 0.95
    assert np.mean(trail < 0) > 0.95
    # edges sit near the outline (a = 4 px plus the 1 px soft edge), not in the middle
    assert 2.0 < np.median(lead) < 6.0
    assert -6.0 < np.median(trail) < -2.0
    # balanced: a blob that enters and leaves a flat scene gives as many ON as OFF events
    assert 0.8 < on.size / off.size < 1.25


def test_static_blob_is_silent_and_wings_flicker():
    still = simulate(flat_spec([moving_blob(0.35, vx=0.0, x_px=48.0)]), seed=0)
    assert still.events.size == 0
    flick = simulate(flat_spec([moving_blob(0.35, vx=0.0, x_px=48.0, wing_opacity=0.6,
                                            wing_freq_hz=200.0)]), seed=0)
    ev = flick.events
    assert ev.size > 200
    assert np.all(flick.labels == 1)
    # flicker at 200 Hz: both polarities, and events spread over the whole scene
    assert (ev["p"] > 0).sum() > 50 and (ev["p"] < 0).sum() > 50
    assert np.histogram(ev["t"], bins=10, range=(0, 200_000))[0].min() > 0


def test_lower_threshold_gives_more_events():
    n25 = simulate(flat_spec([moving_blob(0.35)], contrast=0.25, refractory_us=0.0),
                   seed=0).events.size
    n125 = simulate(flat_spec([moving_blob(0.35)], contrast=0.125, refractory_us=0.0),
                    seed=0).events.size
    assert 1.7 < n125 / n25 < 2.4


def test_refractory_period_respected():
    sc = simulate(flat_spec([moving_blob(0.2, vx=1500.0, x_px=5.0)], contrast=0.1,
                            refractory_us=300.0), seed=0)
    ev = sc.events
    key = ev["y"].astype(np.int64) * 1000 + ev["x"]
    order = np.lexsort((ev["t"], key))
    k, t = key[order], ev["t"][order]
    same = k[1:] == k[:-1]
    gaps = np.diff(t)[same]
    assert gaps.size > 100
    assert gaps.min() >= 299  # floor() of interpolated times may lose < 1 µs
