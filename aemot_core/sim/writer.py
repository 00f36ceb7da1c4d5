"""The labelled-scene directory layout: written by ``aemot simulate``, read by ``aemot eval``.

A scene is a directory with four files::

    scene/
      events.npy    EVENT_DTYPE (x <u2, y <u2, p i1 in {-1,+1}, t <i8 µs), sorted by t
      labels.npy    int32, one per event (same order): 0 = not an object, k > 0 = object id k
      gt.csv        ground-truth trajectories, one row per object per sample
      meta.json     sensor size, duration, provenance, parameters, counts

``gt.csv`` columns (header line required, extra columns ignored)::

    t_us,id,x,y,vx,vy,a,b,theta,visible

* ``t_us`` sample time (µs), every ``meta.gt_step_us`` (1000 for simulated scenes), rows sorted by
  (t_us, id); an object has rows only while it exists;
* ``id`` the object id (the value of its events in ``labels.npy``, > 0);
* ``x, y`` centre in pixels (x = column, y = row, pixel centres at integers), ``vx, vy`` px/s;
* ``a >= b`` semi-axes of the object outline (px), ``theta`` major-axis angle from +x towards +y
  in [0, pi) (rad); use NaN where unknown (evaluation only needs ``a`` for its gate, NaN -> the
  minimum gate);
* ``visible`` 1 if the centre is in the frame and the object is to be tracked, else 0.

``meta.json`` needs at least ``width``, ``height`` and ``duration_us``; ``gt_step_us`` defaults
to 1000; everything else is provenance (``preset``, ``seed``, ``generator``, ``parameters``,
``counts``, ``event_rate_split``...).

Converting a real labelled recording: write its events (sorted by t) with
:func:`aemot_core.io.write_events` or ``numpy.save`` as ``events.npy``, the per-event object ids
as ``labels.npy`` (background -> 0), and ground-truth centres per object every 1 ms to
``gt.csv`` -- if only labelled events exist, the centre can be the mean position of the object's
events in a short window and ``a``/``b`` twice their standard deviations along the principal axes.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from aemot_core.errors import InputError
from aemot_core.events import EVENT_DTYPE
from aemot_core.sim.renderer import GT_DTYPE, Scene

log = logging.getLogger(__name__)

GT_COLUMNS = ["t_us", "id", "x", "y", "vx", "vy", "a", "b", "theta", "visible"]
_GT_DECIMALS = {"x": 3, "y": 3, "vx": 2, "vy": 2, "a": 3, "b": 3, "theta": 4}


def write_gt_csv(path: str | Path, gt: np.ndarray) -> None:
    """Write ground-truth rows (:data:`~aemot_core.sim.GT_DTYPE`) as ``gt.csv``."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    cols = {}
    for name in GT_COLUMNS:
        v = gt[name]
        if name in _GT_DECIMALS:
            v = np.round(v.astype(np.float64), _GT_DECIMALS[name])
        cols[name] = pa.array(v)
    table = pa.table(cols)
    with open(path, "wb") as fh:
        fh.write((",".join(GT_COLUMNS) + "\n").encode())
        pacsv.write_csv(table, fh, pacsv.WriteOptions(include_header=False,
                                                      quoting_style="none"))


def read_gt_csv(path: str | Path) -> np.ndarray:
    """Read ``gt.csv`` into a :data:`~aemot_core.sim.GT_DTYPE` array sorted by (t_us, id).

    Raises
    ------
    InputError
        Missing file or column, or an unparsable value (the message names the file).
    """
    import pyarrow.csv as pacsv

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: ground-truth file not found")
    try:
        table = pacsv.read_csv(path)
    except Exception as e:  # pyarrow raises its own ArrowInvalid family
        raise InputError(f"{path}: cannot parse as CSV: {e}") from e
    missing = [c for c in GT_COLUMNS if c not in table.column_names]
    if missing:
        raise InputError(f"{path}: header lacks column(s) {missing}; gt.csv needs "
                         f"{','.join(GT_COLUMNS)}")
    gt = np.zeros(table.num_rows, GT_DTYPE)
    for name in GT_COLUMNS:
        col = table.column(name).to_numpy(zero_copy_only=False)
        try:
            gt[name] = col.astype(GT_DTYPE[name])
        except (TypeError, ValueError) as e:
            raise InputError(f"{path}: column {name!r}: {e}") from e
    order = np.lexsort((gt["id"], gt["t_us"]))
    return gt[order]


def write_scene(scene: Scene, directory: str | Path) -> Path:
    """Write a :class:`~aemot_core.sim.Scene` to ``directory`` (created if needed)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    np.save(d / "events.npy", np.ascontiguousarray(scene.events, dtype=EVENT_DTYPE))
    np.save(d / "labels.npy", np.ascontiguousarray(scene.labels, dtype=np.int32))
    write_gt_csv(d / "gt.csv", scene.gt)
    (d / "meta.json").write_text(json.dumps(scene.meta, indent=2) + "\n", encoding="utf-8")
    log.info("wrote scene %s (%d events, %d gt rows)", d, scene.events.size, scene.gt.size)
    return d


def read_scene(directory: str | Path, mmap: bool = False) -> Scene:
    """Read a scene directory (see the module docstring for the layout).

    Parameters
    ----------
    directory : path
    mmap : bool
        Memory-map ``events.npy`` and ``labels.npy`` instead of loading them.

    Raises
    ------
    InputError
        A file is missing or inconsistent (event/label counts, dtype, meta keys).
    """
    d = Path(directory)
    if not d.is_dir():
        raise InputError(f"{d}: not a scene directory (expected events.npy, labels.npy, "
                         "gt.csv, meta.json; make one with `aemot simulate`)")
    for name in ("events.npy", "labels.npy", "gt.csv", "meta.json"):
        if not (d / name).is_file():
            raise InputError(f"{d}: missing {name}")
    try:
        meta: dict[str, Any] = json.loads((d / "meta.json").read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise InputError(f"{d / 'meta.json'}: invalid JSON: {e}") from e
    for key in ("width", "height", "duration_us"):
        if key not in meta:
            raise InputError(f"{d / 'meta.json'}: missing key {key!r}")
    meta.setdefault("gt_step_us", 1000)
    mode = "r" if mmap else None
    ev = np.load(d / "events.npy", mmap_mode=mode)
    if ev.dtype.names is None or not {"x", "y", "p", "t"} <= set(ev.dtype.names):
        raise InputError(f"{d / 'events.npy'}: dtype {ev.dtype} lacks fields x, y, p, t")
    if ev.dtype != EVENT_DTYPE:
        ev = np.asarray(ev)[["x", "y", "p", "t"]].astype(EVENT_DTYPE)
    labels = np.load(d / "labels.npy", mmap_mode=mode)
    if labels.shape != (ev.shape[0],):
        raise InputError(f"{d / 'labels.npy'}: {labels.shape[0] if labels.ndim else 0} labels "
                         f"for {ev.shape[0]} events")
    gt = read_gt_csv(d / "gt.csv")
    return Scene(ev, labels.astype(np.int32, copy=False), gt, meta)
