"""Real recordings as labelled scenes: events labelled by a hand-made ground truth."""

from __future__ import annotations

import json

import numpy as np

from aemot_core.classifier.collect import label_events_by_gt, load_real_scene
from aemot_core.classifier.dataset import DONT_CARE
from aemot_core.evaluate import read_real_gt
from aemot_core.events import EVENT_DTYPE


def _gt_folder(tmp_path):
    """One object (id 4, r 10 px) moving +x at 1 px/ms from (50, 50), visible for t < 8 ms;
    a don't-care disc (r 5) at (150, 150); scored span 0-10 ms; 1 ms rows."""
    rows = ["t_us,id,x,y,visible,r_px"]
    rows += [f"{t * 1000},4,{50 + t},50,{int(t < 8)},10" for t in range(11)]
    (tmp_path / "gt.csv").write_text("\n".join(rows) + "\n")
    dc = ["t_us,id,x,y,r_px"] + [f"{t * 1000},1,150,150,5" for t in range(11)]
    (tmp_path / "dontcare.csv").write_text("\n".join(dc) + "\n")
    (tmp_path / "meta.json").write_text(json.dumps({
        "recording": "toy", "width": 200, "height": 200, "gt_step_us": 1000,
        "t_first_us": 0, "t_last_us": 10_000}))
    return tmp_path


def _events(rows):
    ev = np.zeros(len(rows), EVENT_DTYPE)
    for k, (t, x, y) in enumerate(rows):
        ev[k]["t"], ev[k]["x"], ev[k]["y"], ev[k]["p"] = t, x, y, 1
    return ev


def test_events_are_labelled_object_dont_care_or_background(tmp_path):
    gt = read_real_gt(_gt_folder(tmp_path))
    ev = _events([
        (2500, 52, 50),     # at the interpolated centre (52.5, 50): object 4
        (2500, 61, 50),     # 0.85 r from it: object
        (2500, 65, 50),     # 1.25 r: the ring between object and background -> don't care
        (2500, 80, 50),     # 2.75 r: background
        (3000, 150, 152),   # inside the don't-care disc
        (9000, 59, 50),     # at the centre, but the object is not visible then -> don't care
        (9000, 120, 120),   # background while the object is invisible
        (12000, 60, 50),    # after the scored span -> don't care
    ])
    labels = label_events_by_gt(ev, gt)
    assert labels.tolist() == [4, 4, DONT_CARE, 0, DONT_CARE, DONT_CARE, 0, DONT_CARE]


def test_load_real_scene_records_what_labelled_it(tmp_path):
    (tmp_path / "gt").mkdir()
    folder = _gt_folder(tmp_path / "gt")
    ev = _events([(1000, 51, 50), (1000, 100, 10), (2000, 150, 150)])
    np.save(tmp_path / "events.npy", ev)
    sc = load_real_scene(folder, tmp_path / "events.npy")
    assert (sc.width, sc.height, sc.name) == (200, 200, "toy")
    assert sc.labels.tolist() == [4, 0, DONT_CARE]
    assert sc.info["kind"] == "real"
    assert sc.info["event_labels"] == {"object": 1, "background": 1, "dont_care": 1}
