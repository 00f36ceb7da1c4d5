"""Per-event labels and ground truth on simple scenes."""

from __future__ import annotations

import numpy as np

from aemot_core.sim import ExplicitObject, preset_spec, simulate
from tests.sim.conftest import flat_spec


def test_labels_match_objects_and_noise_is_background():
    objs = [ExplicitObject(x_px=10, y_px=16, vx_px_per_s=300, a_px=3, b_px=2, luminance=0.3),
            ExplicitObject(x_px=80, y_px=48, vx_px_per_s=-250, vy_px_per_s=-40, a_px=4,
                           b_px=2, luminance=2.5)]
    sc = simulate(flat_spec(objs, noise=True), seed=1)
    ev, lab = sc.events, sc.labels
    assert set(np.unique(lab).tolist()) == {0, 1, 2}
    t = ev["t"] * 1e-6
    for k, o in enumerate(objs, start=1):
        cx = o.x_px + o.vx_px_per_s * t
        cy = o.y_px + o.vy_px_per_s * t
        d = np.hypot(ev["x"] - cx, ev["y"] - cy)
        # every event of object k lies on object k (outline + soft edge + a pixel)
        assert d[lab == k].max() <= o.a_px + 1.6
        # and almost every event on object k is labelled k (the rest is noise)
        on_obj = d <= o.a_px + 1.0
        assert on_obj.sum() > 100
        assert np.mean(lab[on_obj] == k) > 0.97
    # unlabelled events are exactly the noise: their count matches shot + hot noise
    by = sc.meta["counts"]["by_source"]
    assert (lab == 0).sum() == by["shot_noise"] + by["hot_pixel"] + by["background"]
    assert by["background"] == 0


def test_shot_noise_rate():
    spec = flat_spec([], width=200, height=100, duration_s=0.5,
                     noise={"shot_rate_hz": 2.0, "n_hot_pixels": 0})
    n = simulate(spec, seed=2).events.size
    expected = 2.0 * 200 * 100 * 0.5
    assert abs(n - expected) < 5 * np.sqrt(expected)


def test_ground_truth_consistency():
    spec = preset_spec("dense", {"width": 200, "height": 150, "duration_s": 0.3,
                                 "objects": {"n_visible": 8, "crossings_per_s": 30.0}})
    sc = simulate(spec, seed=7)
    gt = sc.gt
    assert np.all(gt["a"] >= gt["b"]) and np.all(gt["b"] > 0)
    assert np.all((gt["theta"] >= 0) & (gt["theta"] < np.pi))
    assert np.all(np.diff(gt["t_us"]) >= 0) and np.all(gt["t_us"] % 1000 == 0)
    # velocities integrate to positions (trapezoid over each 1 ms step)
    for oid in np.unique(gt["id"])[:5]:
        g = gt[gt["id"] == oid]
        step = np.diff(g["t_us"]) == 1000
        dx = np.diff(g["x"])[step]
        vmean = 0.5 * (g["vx"][1:] + g["vx"][:-1])[step] * 1e-3
        assert np.allclose(dx, vmean, atol=2e-3)
    # visible <=> centre in the frame
    inside = ((gt["x"] >= 0) & (gt["x"] <= 199) & (gt["y"] >= 0) & (gt["y"] <= 149))
    assert np.array_equal(gt["visible"] == 1, inside)
    roles = sc.meta["counts"]["objects_by_role"]
    assert roles.get("crossing", 0) >= 3
    # a forced crossing: two centres coincide (within 1.5 px) at some sample
    t = gt["t_us"]
    found = False
    for tt in np.unique(t)[::2]:
        g = gt[(t == tt) & (gt["visible"] == 1)]
        if g.size > 1:
            d = np.hypot(g["x"][:, None] - g["x"][None], g["y"][:, None] - g["y"][None])
            d[np.diag_indices_from(d)] = np.inf
            if d.min() < 1.5:
                found = True
                break
    assert found


def test_population_reaches_target_and_turns_over():
    spec = preset_spec("dense", {"width": 200, "height": 150, "duration_s": 0.5,
                                 "objects": {"n_visible": 8, "crossings_per_s": 0.0,
                                             "close_passes_per_s": 0.0}})
    sc = simulate(spec, seed=8)
    assert abs(sc.meta["visible_objects"]["mean"] - 8) < 1.0
    gt = sc.gt
    first = {int(i): int(gt["t_us"][gt["id"] == i].min()) for i in np.unique(gt["id"])}
    last = {int(i): int(gt["t_us"][gt["id"] == i].max()) for i in np.unique(gt["id"])}
    assert sum(1 for v in first.values() if v > 0) >= 3       # objects enter during the scene
    assert sum(1 for v in last.values() if v < 500_000) >= 3  # and leave
