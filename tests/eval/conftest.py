"""Hand-made tiny labelled scenes and tracks for the metric tests (no simulation)."""

from __future__ import annotations

import numpy as np

from aemot_core.events import EVENT_DTYPE
from aemot_core.outputs import SAMPLE_DTYPE, TrackStatus
from aemot_core.sim import GT_DTYPE, Scene

DURATION_MS = 50


def tiny_scene(objects: dict[int, dict], duration_ms: int = DURATION_MS) -> Scene:
    """Objects: id -> {"x": f(t_ms) or const, "y": ..., "a": float, "visible": f(t_ms) -> bool,
    "emit": f(t_ms) -> bool}. One labelled event per object per ms while it emits."""
    gt_rows, ev_rows = [], []
    for oid, o in objects.items():
        for k in range(duration_ms + 1):
            x = o["x"](k) if callable(o["x"]) else o["x"]
            y = o["y"](k) if callable(o["y"]) else o["y"]
            vis = o.get("visible", lambda k: True)(k)
            gt_rows.append((k * 1000, oid, x, y, 0.0, 0.0, o.get("a", 2.0), 1.5, 0.0, int(vis)))
            if o.get("emit", lambda k: True)(k) and k < duration_ms:
                ev_rows.append((int(round(x)), int(round(y)), 1, k * 1000 + 500, oid))
    gt = np.array(gt_rows, GT_DTYPE)
    gt = gt[np.lexsort((gt["id"], gt["t_us"]))]
    ev_rows.sort(key=lambda r: r[3])
    ev = np.zeros(len(ev_rows), EVENT_DTYPE)
    lab = np.zeros(len(ev_rows), np.int32)
    for i, (x, y, p, t, oid) in enumerate(ev_rows):
        ev[i] = (x, y, p, t)
        lab[i] = oid
    meta = {"width": 100, "height": 60, "duration_us": duration_ms * 1000, "gt_step_us": 1000,
            "preset": "tiny", "seed": 0}
    return Scene(ev, lab, gt, meta)


def track(track_id: int, t_ms, x, y, status: str = "valid") -> np.ndarray:
    """Rows of one track at times ``t_ms`` (iterable) with positions x(t), y(t) or constants."""
    t_ms = list(t_ms)
    rows = np.zeros(len(t_ms), SAMPLE_DTYPE)
    rows["t_us"] = np.asarray(t_ms, np.int64) * 1000
    rows["track_id"] = track_id
    rows["status"] = int(TrackStatus.VALID if status == "valid" else TrackStatus.CANDIDATE)
    rows["x"] = [x(k) if callable(x) else x for k in t_ms]
    rows["y"] = [y(k) if callable(y) else y for k in t_ms]
    rows["lambda1"] = 1.0
    rows["lambda2"] = 1.0
    return rows


def two_objects() -> Scene:
    return tiny_scene({1: {"x": 20.0, "y": 20.0}, 2: {"x": 60.0, "y": 40.0}})


ALL = range(DURATION_MS + 1)
