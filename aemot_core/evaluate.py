"""Tracking quality against a labelled scene (``aemot eval SCENE tracks.csv``).

Inputs: a scene directory (layout in :mod:`aemot_core.sim.writer`: ``events.npy``,
``labels.npy``, ``gt.csv``, ``meta.json``) and a ``tracks.csv`` (contract in
:mod:`aemot_core.outputs`).

The paper's metric (Apps et al., ICRA 2025, Sec. "Performance Metrics", Table I)
----------------------------------------------------------------------------------
Precision and recall are computed every ``period_us`` (5 ms, 200 Hz) and averaged over time. The
paper leaves the matching rule open (reference-algorithm §14 A1); this module fixes it as:

* **sample times** ``tau_k = t_begin + k * period_us`` for ``k = 1, 2, ...`` up to the end of the
  scene (``t_begin`` = ``meta["t_start_us"]``, default 0);
* **labelled objects** at ``tau_k``: ground-truth objects with ``visible = 1`` at ``tau_k`` that
  produced at least ``min_window_events`` (1) labelled events in ``(tau_k - period_us, tau_k]``;
* **identified objects** at ``tau_k``: tracks whose latest ``tracks.csv`` row at or before
  ``tau_k`` is at most ``max_track_age_us`` old and has ``status = valid`` (candidates never
  count); the position is that row's ``x, y`` extrapolated to ``tau_k`` with its ``vx, vy``;
* **matching**: one-to-one Hungarian assignment (``scipy.optimize.linear_sum_assignment``)
  on the Euclidean distance between track position and ground-truth centre, maximising the
  number of pairs within the gate first and then minimising the summed distance; the gate of
  object ``j`` is ``max(gate_min_px, gate_axis_factor * a_j)`` = ``max(10 px, 2 a)`` by default
  (``a`` = semi-major axis: a bee-sized object gets 10 px, a large one its own size);
* **true tracks** = matched pairs; **false tracks** = identified tracks left unmatched, except
  (default ``unlabelled_tracks="ignore"``) those that lie within the gate of a ground-truth
  object that exists at ``tau_k`` but is not labelled then (no events in the window, or centre
  just outside the frame): such a track is on a real object and is reported as *ignored*
  rather than false (``"false"`` counts them as false tracks);
* per sample: ``precision = true / (true + false)`` (undefined without tracks),
  ``recall = true / labelled`` (undefined without labelled objects); the summary gives mean and
  standard deviation (ddof 0) over the samples where each is defined, as in Table I.

Standard MOT metrics
--------------------
The same frames, labelled objects, identified (non-ignored) tracks and gate feed a
``motmetrics.MOTAccumulator`` (distances beyond the gate are NaN): MOTA, MOTP (mean matched
distance in px), IDF1/IDP/IDR, ID switches, fragmentations, FP, FN, mostly tracked/lost.
HOTA is not in py-motmetrics 1.4; :func:`hota` is an own implementation of Luiten et al.
(IJCV 2021) with the similarity ``max(0, 1 - d / gate)``, averaged over alpha = 0.05...0.95.

Real recordings (ground truth without labels)
---------------------------------------------
A hand-made ground truth of a real recording (``benchmarks/real/<recording>/``, made as in
``../shared/docs/ground-truth.md``) has no per-event labels: a directory with

* ``gt.csv``: ``t_us,id,x,y,visible[,r_px]``, one row per object every ``gt_step_us`` (1 ms) on
  the recording's own clock while it is in the scene; ``visible = 1``: to be tracked now,
  ``0``: there but not scored (too faint, clipped by the border); ``r_px`` the object's radius
  (optional, NaN/absent -> the minimum gate);
* ``dontcare.csv`` (optional): ``t_us,id,x,y,r_px``, areas (faint or ambiguous things, shadows,
  burning sparklers) where a valid track is neither a true nor a false track;
* ``meta.json`` (optional): ``width``, ``height``, ``t_first_us``, ``t_last_us`` (the recording's
  time span), ``gt_step_us``; without it the span is that of the ``gt.csv`` rows.

:func:`read_real_gt` reads it into a :class:`RealGroundTruth`, which :func:`evaluate` takes in
place of a scene. The rules differ from a labelled scene only where labels are missing:

* **sample times** are the multiples of ``period_us`` in ``(t_first_us, t_last_us]``;
* **labelled objects** at ``tau_k`` are the rows with ``visible = 1`` at ``tau_k``;
* the **gate** of an object is ``max(gate_min_px, gate_axis_factor * r_px)`` with
  ``gate_axis_factor = 1`` for real ground truth (``aemot eval``'s default; ``--gate-px G``
  makes it G for every object);
* after the matching (and the unlabelled-object pass), every remaining valid track within
  ``r_px`` of a don't-care row at ``tau_k`` is a **don't-care track**: neither true nor false
  (any number of tracks per area), left out of precision, MOT and HOTA;
* **latency** starts at an object's first ``visible = 1`` row.

Identities
----------
Per object, the number of distinct track ids matched to it over the samples (the paper metric's
matching); ``identities.per_object_mean`` is the mean over the objects matched at least once
(1.0 = one track per object), ``objects_matched`` of ``objects_labelled``.

Latency
-------
Per object (first appearance overall, not per visibility episode): the time from its first
labelled event after the last ground-truth sample before its centre was first in the frame (a
track cannot exist earlier; an entering object fires events before its centre is in) to the first
track sample (at the resolution of ``tracks.csv``, 1 ms by default)
at which a *valid* track is matched to it (Hungarian, same gate, against every visible object at
that time, ground truth interpolated linearly between its samples).
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from scipy.optimize import linear_sum_assignment

from aemot_core.errors import InputError
from aemot_core.outputs import CONTRACT_COLUMNS, SAMPLE_DTYPE, TRACK_COLUMNS, TrackStatus

log = logging.getLogger(__name__)

_BIG = 1e9
_ALPHAS = np.arange(0.05, 0.99, 0.05)


@dataclass(frozen=True)
class EvalSettings:
    """Parameters of the evaluation (defaults = the documented rule above).

    Attributes
    ----------
    period_us : int
        Sample period, µs (paper: 5 ms).
    gate_min_px : float
        Smallest matching gate, px.
    gate_axis_factor : float
        The gate of an object is ``max(gate_min_px, gate_axis_factor * a)``.
    min_window_events : int
        Labelled events an object needs in a window to count as labelled.
    max_track_age_us : int or None
        Oldest track row used at a sample time; None = 1.5 x the median row spacing of
        ``tracks.csv`` (at least 1 µs).
    extrapolate : bool
        Move the track row to the sample time with its velocity.
    unlabelled_tracks : {"ignore", "false"}
        What a track on an existing but unlabelled object counts as.
    latency_min_events : int
        Objects with at least this many labelled events enter the "acquired" fraction.
    """

    period_us: int = 5000
    gate_min_px: float = 10.0
    gate_axis_factor: float = 2.0
    min_window_events: int = 1
    max_track_age_us: int | None = None
    extrapolate: bool = True
    unlabelled_tracks: Literal["ignore", "false"] = "ignore"
    latency_min_events: int = 100

    def gate(self, a: np.ndarray) -> np.ndarray:
        """Matching gate (px) for objects of semi-major axis ``a`` (NaN -> the minimum)."""
        a = np.asarray(a, float)
        g = self.gate_axis_factor * np.where(np.isfinite(a), a, 0.0)
        return np.maximum(self.gate_min_px, g)


# --------------------------------------------------------------------------------------- io


def load_tracks(path: str | Path) -> np.ndarray:
    """Read a ``tracks.csv`` into :data:`~aemot_core.outputs.SAMPLE_DTYPE` rows.

    Fast path with pyarrow; on any problem falls back to
    :func:`aemot_core.outputs.read_tracks_csv`, whose errors name the line and the fix.
    """
    from aemot_core.outputs import read_tracks_csv

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: tracks file not found")
    try:
        import pyarrow.csv as pacsv

        table = pacsv.read_csv(path, convert_options=pacsv.ConvertOptions(
            column_types={"status": "string"}))
        names = table.column_names
        if any(c not in names for c in CONTRACT_COLUMNS):
            raise ValueError("header")
        out = np.zeros(table.num_rows, SAMPLE_DTYPE)
        for name in TRACK_COLUMNS:
            if name not in names:
                if out.dtype[name].kind == "f":
                    out[name] = np.nan
                continue
            if name == "status":
                import pyarrow.compute as pc

                st = table.column(name)
                is_valid = pc.equal(st, "valid").to_numpy(zero_copy_only=False)
                is_cand = pc.equal(st, "candidate").to_numpy(zero_copy_only=False)
                if not (is_valid | is_cand).all():
                    raise ValueError("status")
                out[name] = np.where(is_valid, int(TrackStatus.VALID),
                                     int(TrackStatus.CANDIDATE))
            else:
                col = table.column(name).to_numpy(zero_copy_only=False)
                if col.dtype.kind not in "iuf":
                    raise ValueError(name)
                out[name] = col
        return out
    except Exception:  # noqa: BLE001 - any failure: let the strict reader explain it
        return read_tracks_csv(path)


REAL_GT_COLUMNS = ["t_us", "id", "x", "y", "visible"]
DONTCARE_COLUMNS = ["t_us", "id", "x", "y", "r_px"]


@dataclass(frozen=True)
class RealGroundTruth:
    """Hand-made ground truth of a real recording (no per-event labels; see the module docs).

    Attributes
    ----------
    gt : numpy.ndarray
        :data:`~aemot_core.sim.GT_DTYPE` rows sorted by (t_us, id); ``a = b = r_px`` (NaN when
        not given), ``vx, vy, theta`` NaN.
    dontcare : numpy.ndarray
        :data:`~aemot_core.sim.GT_DTYPE` rows of the don't-care areas (``a`` = their radius,
        ``visible`` 0).
    meta : dict
        ``width``, ``height`` (None when unknown), ``t_first_us``, ``t_last_us``,
        ``gt_step_us``, plus whatever the ``meta.json`` says (``recording``, ``objects``...).
    source : str
        Where it was read from.
    """

    gt: np.ndarray
    dontcare: np.ndarray
    meta: dict
    source: str = ""


def _read_rows_csv(path: Path, required: list[str], optional: list[str]) -> np.ndarray:
    """Rows of a ground-truth CSV as GT_DTYPE (``r_px`` -> ``a`` and ``b``)."""
    import pyarrow.csv as pacsv

    from aemot_core.sim import GT_DTYPE

    try:
        table = pacsv.read_csv(path)
    except Exception as e:  # noqa: BLE001 - pyarrow raises its own ArrowInvalid family
        raise InputError(f"{path}: cannot parse as CSV: {e}") from e
    missing = [c for c in required if c not in table.column_names]
    if missing:
        raise InputError(f"{path}: header lacks column(s) {missing}; expected "
                         f"{','.join(required + optional)} (optional: {','.join(optional)})")
    out = np.zeros(table.num_rows, GT_DTYPE)
    for name in ("vx", "vy", "a", "b", "theta"):
        out[name] = np.nan
    if table.num_rows == 0:        # a header alone (a negative recording): typed as null
        return out
    for name in required + [c for c in optional if c in table.column_names]:
        col = table.column(name).to_numpy(zero_copy_only=False)
        if col.dtype.kind not in "iuf":
            raise InputError(f"{path}: column {name!r} is not numeric (e.g. {col[0]!r})")
        if name in ("t_us", "id", "visible") and col.size and col.dtype.kind == "f":
            if not np.all(np.isfinite(col)) or np.any(col != np.round(col)):
                raise InputError(f"{path}: column {name!r} must hold integers")
        if name in ("x", "y") and col.size and not np.all(np.isfinite(col)):
            bad = int(np.flatnonzero(~np.isfinite(col))[0]) + 2
            raise InputError(f"{path}: line {bad}: {name} is not a finite number")
        if name == "r_px":
            if col.size and np.any(col[np.isfinite(col)] < 0):
                raise InputError(f"{path}: column 'r_px' must be >= 0 (the object's radius)")
            out["a"] = col
            out["b"] = col
        else:
            out[name] = col
    if "visible" in required and out.size and not np.isin(out["visible"], (0, 1)).all():
        raise InputError(f"{path}: column 'visible' must be 0 or 1")
    if out.size and (out["id"] <= 0).any():
        raise InputError(f"{path}: object ids must be > 0")
    return out[np.lexsort((out["id"], out["t_us"]))]


def read_real_gt(path: str | Path, dontcare: str | Path | None = None) -> RealGroundTruth:
    """Read the ground truth of a real recording (layout in the module docstring).

    Parameters
    ----------
    path : path
        A directory holding ``gt.csv`` (and optionally ``dontcare.csv``, ``meta.json``), or a
        ``gt.csv`` file (its directory's ``dontcare.csv`` and ``meta.json`` are used too).
    dontcare : path, optional
        A don't-care file to use instead of the one beside ``gt.csv``.

    Raises
    ------
    InputError
        A file is missing or malformed; the time span is unknown (no ``meta.json`` and no rows);
        the rows are not on the ``gt_step_us`` grid.
    """
    import json

    p = Path(path)
    gt_file = p / "gt.csv" if p.is_dir() else p
    if not gt_file.is_file():
        raise InputError(f"{gt_file}: ground-truth file not found (a real recording's ground "
                         f"truth is a gt.csv with columns {','.join(REAL_GT_COLUMNS)}[,r_px])")
    folder = gt_file.parent
    meta: dict[str, Any] = {}
    if (folder / "meta.json").is_file():
        try:
            meta = json.loads((folder / "meta.json").read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise InputError(f"{folder / 'meta.json'}: invalid JSON: {e}") from e
        if not isinstance(meta, dict):
            raise InputError(f"{folder / 'meta.json'}: expected a JSON object")
    gt = _read_rows_csv(gt_file, REAL_GT_COLUMNS, ["r_px"])
    dc_file = Path(dontcare) if dontcare is not None else folder / "dontcare.csv"
    if dontcare is not None and not dc_file.is_file():
        raise InputError(f"{dc_file}: don't-care file not found")
    from aemot_core.sim import GT_DTYPE

    dc = (_read_rows_csv(dc_file, DONTCARE_COLUMNS, []) if dc_file.is_file()
          else np.zeros(0, GT_DTYPE))
    dc["visible"] = 0
    step = int(meta.get("gt_step_us", 1000))
    if step <= 0:
        raise InputError(f"{folder / 'meta.json'}: gt_step_us must be > 0")
    for name, rows, f in (("gt", gt, gt_file), ("dontcare", dc, dc_file)):
        if rows.size and (rows["t_us"] % step).any():
            bad = rows["t_us"][(rows["t_us"] % step) != 0][0]
            raise InputError(f"{f}: t_us {bad} is not a multiple of the ground-truth step "
                             f"{step} µs (rows are every {step} µs on the recording's clock)")
    if "t_first_us" not in meta or "t_last_us" not in meta:
        if gt.size == 0:
            raise InputError(f"{gt_file}: no rows and no meta.json beside it: the recording's "
                             f"time span is unknown (write meta.json with t_first_us, "
                             f"t_last_us)")
        meta.setdefault("t_first_us", int(gt["t_us"][0]) - step)
        meta.setdefault("t_last_us", int(gt["t_us"][-1]))
    if int(meta["t_last_us"]) <= int(meta["t_first_us"]):
        raise InputError(f"{folder / 'meta.json'}: t_last_us must be after t_first_us")
    meta["gt_step_us"] = step
    meta.setdefault("width", None)
    meta.setdefault("height", None)
    meta["duration_us"] = int(meta["t_last_us"]) - int(meta["t_first_us"])
    return RealGroundTruth(gt, dc, meta, str(gt_file))


def is_real_gt_dir(path: str | Path) -> bool:
    """True for a real recording's ground-truth directory: a ``gt.csv`` without
    ``labels.npy`` and ``events.npy`` (a scene directory missing its labels is not one)."""
    p = Path(path)
    return (p.is_dir() and (p / "gt.csv").is_file() and not (p / "labels.npy").exists()
            and not (p / "events.npy").exists())


#: Gate factor on the object size: 2 x the semi-major axis ``a`` of a simulated object, 1 x the
#: radius ``r_px`` of a real recording's hand-made object (ground-truth.md: "a gate about the
#: object's radius, at least 8-10 px").
GATE_AXIS_FACTOR = {"scene": 2.0, "real": 1.0}
#: The paper's sample period (200 Hz), ms.
DEFAULT_PERIOD_MS = 5.0


def settings_for(ref: Any, period_ms: float | None = None, gate_px: float | None = None,
                 gate_min_px: float = 10.0, gate_axis_factor: float | None = None,
                 **kwargs: Any) -> EvalSettings:
    """The evaluation settings ``aemot eval`` uses for ``ref`` (a scene or real ground truth).

    Parameters
    ----------
    ref : aemot_core.sim.Scene or RealGroundTruth
        Read only (a real ground truth's ``meta["eval_period_ms"]`` is its default period).
    period_ms : float, optional
        Sample period; default :data:`DEFAULT_PERIOD_MS` or the real ground truth's own.
    gate_px : float, optional
        One fixed gate for every object (overrides ``gate_min_px`` and ``gate_axis_factor``).
    gate_min_px, gate_axis_factor : float
        Gate ``max(gate_min_px, gate_axis_factor * size)``; the factor defaults to
        :data:`GATE_AXIS_FACTOR` of the reference's kind.
    **kwargs
        Other :class:`EvalSettings` fields.
    """
    real = isinstance(ref, RealGroundTruth)
    if period_ms is None:
        period_ms = float(ref.meta.get("eval_period_ms", DEFAULT_PERIOD_MS)) if real \
            else DEFAULT_PERIOD_MS
    factor = GATE_AXIS_FACTOR["real" if real else "scene"] if gate_axis_factor is None \
        else gate_axis_factor
    return EvalSettings(period_us=int(round(period_ms * 1000)),
                        gate_min_px=gate_min_px if gate_px is None else gate_px,
                        gate_axis_factor=factor if gate_px is None else 0.0, **kwargs)


# ------------------------------------------------------------------------------- internals


def _sample_times(meta: dict[str, Any], s: EvalSettings, real: bool = False) -> np.ndarray:
    if real:                                # multiples of the period on the recording's clock
        t0, t1 = int(meta["t_first_us"]), int(meta["t_last_us"])
        k0 = t0 // s.period_us + 1
        k1 = t1 // s.period_us
        return s.period_us * np.arange(k0, k1 + 1, dtype=np.int64)
    t_begin = int(meta.get("t_start_us", 0))
    dur = int(meta["duration_us"])
    n = dur // s.period_us
    return t_begin + s.period_us * np.arange(1, n + 1, dtype=np.int64)


def _gt_rows_at(gt: np.ndarray, tau: np.ndarray) -> list[np.ndarray]:
    lo = np.searchsorted(gt["t_us"], tau, side="left")
    hi = np.searchsorted(gt["t_us"], tau, side="right")
    return [gt[a:b] for a, b in zip(lo, hi)]


def _window_presence(events: np.ndarray, labels: np.ndarray, tau: np.ndarray,
                     s: EvalSettings) -> set[tuple[int, int]]:
    """{(k, id)}: object ``id`` has >= min_window_events labelled events in window k."""
    m = np.asarray(labels) > 0
    if not m.any() or tau.size == 0:
        return set()
    t = np.asarray(events["t"])[m]
    ids = np.asarray(labels)[m].astype(np.int64)
    t_begin = tau[0] - s.period_us
    k = np.ceil((t - t_begin) / s.period_us).astype(np.int64) - 1  # index into tau
    ok = (k >= 0) & (k < tau.size)
    key = k[ok] * (int(ids.max()) + 1) + ids[ok]
    uk, cnt = np.unique(key, return_counts=True)
    uk = uk[cnt >= s.min_window_events]
    base = int(ids.max()) + 1
    return {(int(v // base), int(v % base)) for v in uk}


def _infer_age(tracks: np.ndarray) -> int:
    if tracks.size < 2:
        return 1000
    order = np.lexsort((tracks["t_us"], tracks["track_id"]))
    t = tracks["t_us"][order]
    same = tracks["track_id"][order][1:] == tracks["track_id"][order][:-1]
    d = np.diff(t)[same]
    d = d[d > 0]
    if d.size == 0:
        return 1000
    return max(1, int(1.5 * float(np.median(d))))


def _tracks_at_samples(tracks: np.ndarray, tau: np.ndarray, max_age: int, extrapolate: bool
                       ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per sample time: (track ids, x, y) of identified (valid) tracks.

    Row i of a track is the track's latest row for the sample times in
    ``[t_i, min(t_next, t_i + max_age + 1))``; vectorised over all rows.
    """
    res: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = [
        (np.zeros(0, np.int64), np.zeros(0), np.zeros(0)) for _ in range(tau.size)]
    if tracks.size == 0 or tau.size == 0:
        return res
    order = np.lexsort((tracks["t_us"], tracks["track_id"]))
    tr = tracks[order]
    t = np.ascontiguousarray(tr["t_us"])
    tid = np.ascontiguousarray(tr["track_id"])
    last = np.r_[tid[1:] != tid[:-1], True]
    t_next = np.where(last, np.iinfo(np.int64).max, np.r_[t[1:], 0])
    end = np.minimum(t_next, t + max_age + 1)            # exclusive
    k0 = np.searchsorted(tau, t, side="left")
    k1 = np.searchsorted(tau, end, side="left")
    cnt = np.maximum(k1 - k0, 0)
    rows = np.repeat(np.arange(t.size), cnt)
    if rows.size == 0:
        return res
    ks = np.repeat(k0, cnt) + (np.arange(rows.size) - np.repeat(np.cumsum(cnt) - cnt, cnt))
    r = tr[rows]
    ok = r["status"] == int(TrackStatus.VALID)
    r, ks = r[ok], ks[ok]
    age = tau[ks] - r["t_us"]
    x = r["x"].astype(float)
    y = r["y"].astype(float)
    if extrapolate:
        x = x + np.where(np.isfinite(r["vx"]), r["vx"], 0.0) * age * 1e-6
        y = y + np.where(np.isfinite(r["vy"]), r["vy"], 0.0) * age * 1e-6
    ids = r["track_id"].astype(np.int64)
    o = np.lexsort((ids, ks))
    ks, ids, x, y = ks[o], ids[o], x[o], y[o]
    bounds = np.searchsorted(ks, np.arange(tau.size + 1))
    for i in np.flatnonzero(np.diff(bounds)):
        a, b = bounds[i], bounds[i + 1]
        res[i] = (ids[a:b], x[a:b], y[a:b])
    return res


def _match(tx: np.ndarray, ty: np.ndarray, gx: np.ndarray, gy: np.ndarray, gate: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gated Hungarian matching; returns (track idx, object idx, distance) of the pairs."""
    if tx.size == 0 or gx.size == 0:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    d = np.hypot(tx[:, None] - gx[None, :], ty[:, None] - gy[None, :])
    cost = np.where(d <= gate[None, :], d, _BIG)
    r, c = linear_sum_assignment(cost)
    ok = cost[r, c] < _BIG
    return r[ok], c[ok], d[r[ok], c[ok]]


def _mean_std(v: np.ndarray) -> dict[str, float | int | None]:
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "n": int(v.size)}


# ----------------------------------------------------------------------------------- HOTA


def hota(frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> dict[str, float]:
    """HOTA, DetA, AssA, LocA (Luiten et al., IJCV 2021), own implementation.

    Parameters
    ----------
    frames : list of (gt_ids, track_ids, similarity)
        Per frame: int arrays of the ids present and a (n_gt, n_tracks) similarity in [0, 1].

    Returns
    -------
    dict
        Averages over alpha = 0.05, 0.10, ..., 0.95 of HOTA, DetA, AssA and LocA.
    """
    gt_u = np.unique(np.concatenate([f[0] for f in frames])) if frames else np.zeros(0, int)
    tr_u = np.unique(np.concatenate([f[1] for f in frames])) if frames else np.zeros(0, int)
    if gt_u.size == 0 or tr_u.size == 0:
        return {"hota": 0.0, "deta": 0.0, "assa": 0.0, "loca": 0.0}
    gi = {int(v): i for i, v in enumerate(gt_u)}
    ti = {int(v): i for i, v in enumerate(tr_u)}
    pot = np.zeros((gt_u.size, tr_u.size))
    gcount = np.zeros(gt_u.size)
    tcount = np.zeros(tr_u.size)
    idx_frames = []
    for g_ids, t_ids, sim in frames:
        gix = np.array([gi[int(v)] for v in g_ids], int)
        tix = np.array([ti[int(v)] for v in t_ids], int)
        idx_frames.append((gix, tix, sim))
        gcount[gix] += 1
        tcount[tix] += 1
        if gix.size and tix.size:
            denom = sim.sum(0)[None, :] + sim.sum(1)[:, None] - sim
            iou = np.where(denom > 1e-12, sim / np.where(denom > 1e-12, denom, 1.0), 0.0)
            pot[np.ix_(gix, tix)] += iou
    align = pot / np.maximum(1e-12, gcount[:, None] + tcount[None, :] - pot)
    na = _ALPHAS.size
    tp = np.zeros(na)
    fn = np.zeros(na)
    fp = np.zeros(na)
    loc = np.zeros(na)
    keys: list[list[np.ndarray]] = [[] for _ in range(na)]   # matched (gt, track) pair keys
    ntr = tr_u.size
    for gix, tix, sim in idx_frames:
        if gix.size == 0 or tix.size == 0:
            fn += gix.size
            fp += tix.size
            continue
        score = align[np.ix_(gix, tix)] * sim
        r, c = linear_sum_assignment(-score)
        for a, alpha in enumerate(_ALPHAS):
            ok = sim[r, c] >= alpha - 1e-12
            m = int(ok.sum())
            tp[a] += m
            fn[a] += gix.size - m
            fp[a] += tix.size - m
            loc[a] += sim[r[ok], c[ok]].sum()
            keys[a].append(gix[r[ok]].astype(np.int64) * ntr + tix[c[ok]])
    deta = tp / np.maximum(1.0, tp + fn + fp)
    assa = np.zeros(na)
    for a in range(na):
        if not keys[a]:
            continue
        uk, mc = np.unique(np.concatenate(keys[a]), return_counts=True)
        g, t = uk // ntr, uk % ntr
        ass = mc / np.maximum(1.0, gcount[g] + tcount[t] - mc)
        assa[a] = (mc * ass).sum() / max(1.0, tp[a])
    loca = np.maximum(1e-10, loc) / np.maximum(1e-10, tp)
    h = np.sqrt(deta * assa)
    return {"hota": float(h.mean()), "deta": float(deta.mean()), "assa": float(assa.mean()),
            "loca": float(loca.mean())}


# ------------------------------------------------------------------------------ evaluation


def evaluate(scene: Any, tracks: np.ndarray, settings: EvalSettings | None = None,
             per_sample: bool = False,
             on_samples: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Score ``tracks`` against a labelled scene or a real recording's ground truth.

    Parameters
    ----------
    scene : aemot_core.sim.Scene or RealGroundTruth
        Events, labels, ground truth and meta (e.g. from :func:`aemot_core.sim.read_scene`), or
        a real recording's hand-made ground truth (:func:`read_real_gt`); rules in the module
        docstring. Not modified.
    tracks : numpy.ndarray
        :data:`~aemot_core.outputs.SAMPLE_DTYPE` rows (e.g. from :func:`load_tracks`).
    settings : EvalSettings, optional
    per_sample : bool
        Also return the per-sample series (t_us, labelled, true, false, ignored, dontcare,
        precision, recall) under ``"samples"``.
    on_samples : callable, optional
        Called as ``on_samples(done, total)`` before every 200th scored sample (a progress
        bar).

    Returns
    -------
    dict
        ``settings``, ``counts``, ``paper`` (Table I quantities: mean/std/n of labelled, true,
        false, ignored, dontcare, precision, recall), ``identities``, ``mot``
        (py-motmetrics), ``hota``, ``latency``.
    """
    import motmetrics as mm

    s = settings or EvalSettings()
    real = isinstance(scene, RealGroundTruth)
    meta = scene.meta
    gt = scene.gt
    gt_step = int(meta.get("gt_step_us", 1000))
    t_begin = int(meta.get("t_start_us", 0))
    if s.period_us % gt_step or t_begin % gt_step:
        raise InputError(f"period_us={s.period_us} and t_start_us={t_begin} must be multiples "
                         f"of the ground-truth step {gt_step} µs")
    tau = _sample_times(meta, s, real)
    max_age = s.max_track_age_us if s.max_track_age_us is not None else _infer_age(tracks)
    gt_at = _gt_rows_at(gt, tau)
    if real:
        present = {(k, int(i)) for k, g in enumerate(gt_at) for i in g["id"][g["visible"] > 0]}
        dc_at = _gt_rows_at(scene.dontcare, tau)
    else:
        present = _window_presence(scene.events, scene.labels, tau, s)
        dc_at = [gt[:0]] * tau.size
    trk_at = _tracks_at_samples(tracks, tau, max_age, s.extrapolate)
    n = tau.size
    lab = np.zeros(n, int)
    tp = np.zeros(n, int)
    fp = np.zeros(n, int)
    ign = np.zeros(n, int)
    dcn = np.zeros(n, int)
    pairs: list[np.ndarray] = []        # (object id, track id) of every matched pair
    acc = mm.MOTAccumulator(auto_id=True)
    hota_frames = []
    for k in range(n):
        if on_samples is not None and k % 200 == 0:
            on_samples(k, n)
        g = gt_at[k]
        vis = g[g["visible"] > 0]
        is_lab = np.array([(k, int(i)) in present for i in vis["id"]], bool)
        lab_rows = vis[is_lab]
        other = np.concatenate([vis[~is_lab], g[g["visible"] == 0]])
        ids, tx, ty = trk_at[k]
        gate = s.gate(lab_rows["a"])
        r, c, _ = _match(tx, ty, lab_rows["x"], lab_rows["y"], gate)
        if r.size:
            pairs.append(np.stack([lab_rows["id"][c].astype(np.int64), ids[r]], 1))
        matched = np.zeros(ids.size, bool)
        matched[r] = True
        ignored = np.zeros(ids.size, bool)
        if s.unlabelled_tracks == "ignore" and other.size and (~matched).any():
            um = np.flatnonzero(~matched)
            r2, _, _ = _match(tx[um], ty[um], other["x"], other["y"], s.gate(other["a"]))
            ignored[um[r2]] = True
        dontcare = np.zeros(ids.size, bool)
        dc = dc_at[k]
        if dc.size and (~matched & ~ignored).any():
            um = np.flatnonzero(~matched & ~ignored)
            d = np.hypot(tx[um, None] - dc["x"][None, :], ty[um, None] - dc["y"][None, :])
            dontcare[um[(d <= np.nan_to_num(dc["a"], nan=0.0)[None, :]).any(1)]] = True
        lab[k] = lab_rows.size
        tp[k] = r.size
        ign[k] = int(ignored.sum())
        dcn[k] = int(dontcare.sum())
        fp[k] = ids.size - r.size - ign[k] - dcn[k]
        keep = ~ignored & ~dontcare
        hx, hy, hid = tx[keep], ty[keep], ids[keep]
        d = np.hypot(lab_rows["x"][:, None] - hx[None, :], lab_rows["y"][:, None] - hy[None, :])
        dist = np.where(d <= gate[:, None], d, np.nan)
        acc.update(lab_rows["id"].astype(np.int64).tolist(), hid.astype(np.int64).tolist(), dist)
        sim = np.clip(1.0 - d / gate[:, None], 0.0, 1.0)
        hota_frames.append((lab_rows["id"].astype(np.int64), hid.astype(np.int64), sim))
    n_id = tp + fp
    with np.errstate(invalid="ignore", divide="ignore"):
        precision = np.where(n_id > 0, tp / np.maximum(n_id, 1), np.nan)
        recall = np.where(lab > 0, tp / np.maximum(lab, 1), np.nan)
    paper = {
        "labelled": _mean_std(lab),
        "true_tracks": _mean_std(tp),
        "false_tracks": _mean_std(fp),
        "ignored_tracks": _mean_std(ign),
        "dontcare_tracks": _mean_std(dcn),
        "precision": _mean_std(precision),
        "recall": _mean_std(recall),
    }
    mot = _mot_summary(mm, acc) if n else {}
    if real:
        lat = _latency(gt, _first_visible(gt), None, tracks, s, gt_step)
        scene_info = {k: meta.get(k) for k in ("recording", "width", "height", "duration_us",
                                               "t_first_us", "t_last_us")}
        scene_info["kind"] = "real"
        scene_info["source"] = scene.source
    else:
        lat = _latency(gt, *_first_labelled(scene, gt_step), tracks, s, gt_step)
        scene_info = {k: meta.get(k) for k in ("preset", "seed", "width", "height",
                                               "duration_us", "generator")}
        scene_info["kind"] = "scene"
    valid = tracks["status"] == int(TrackStatus.VALID) if tracks.size else np.zeros(0, bool)
    result: dict[str, Any] = {
        "settings": {**asdict(s), "max_track_age_us_used": int(max_age)},
        "scene": scene_info,
        "counts": {
            "samples": int(n),
            "samples_with_tracks": int((n_id > 0).sum()),
            "samples_with_labelled": int((lab > 0).sum()),
            "track_rows": int(tracks.size),
            "tracks": int(np.unique(tracks["track_id"]).size) if tracks.size else 0,
            "tracks_ever_valid": int(np.unique(tracks["track_id"][valid]).size)
            if tracks.size else 0,
            "objects_labelled": int(len({i for _, i in present})),
        },
        "paper": paper,
        "identities": _identities(pairs, len({i for _, i in present})),
        "mot": mot,
        "hota": hota(hota_frames) if n else {},
        "latency": lat,
    }
    if per_sample:
        result["samples"] = {"t_us": tau.tolist(), "labelled": lab.tolist(),
                             "true": tp.tolist(), "false": fp.tolist(), "ignored": ign.tolist(),
                             "dontcare": dcn.tolist(),
                             "precision": [None if not np.isfinite(v) else float(v)
                                           for v in precision],
                             "recall": [None if not np.isfinite(v) else float(v)
                                        for v in recall]}
    return result


def _identities(pairs: list[np.ndarray], n_labelled: int) -> dict[str, Any]:
    """Distinct track ids matched to each object (over the samples)."""
    out: dict[str, Any] = {"objects_labelled": int(n_labelled), "objects_matched": 0,
                           "per_object_mean": None, "per_object_max": None, "per_object": {}}
    if not pairs:
        return out
    p = np.unique(np.concatenate(pairs), axis=0)
    obj, cnt = np.unique(p[:, 0], return_counts=True)
    out.update({"objects_matched": int(obj.size), "per_object_mean": float(cnt.mean()),
                "per_object_max": int(cnt.max()),
                "per_object": {str(int(o)): int(c) for o, c in zip(obj, cnt)}})
    return out


def _mot_summary(mm: Any, acc: Any) -> dict[str, Any]:
    names = ["mota", "motp", "idf1", "idp", "idr", "num_switches", "num_fragmentations",
             "num_false_positives", "num_misses", "num_matches", "num_objects",
             "mostly_tracked", "partially_tracked", "mostly_lost", "num_unique_objects",
             "precision", "recall"]
    mh = mm.metrics.create()
    df = mh.compute(acc, metrics=names, name="all")
    out: dict[str, Any] = {"library": f"py-motmetrics {mm.__version__}"}
    for name in names:
        v = df[name].iloc[0]
        if isinstance(v, (np.integer, int)):
            out[name] = int(v)
        else:
            fv = float(v)
            out[name] = fv if math.isfinite(fv) else None
    return out


class _GtIndex:
    """Ground-truth rows by sample index (contiguous times, one searchsorted for all).

    Sample ``k`` is time ``origin + k * step``; ``origin`` is the first row's time rounded down
    to the step (recordings keep absolute sensor clocks, e.g. 1.6e15 µs).
    """

    def __init__(self, gt: np.ndarray, step: int) -> None:
        self.gt = gt
        self.step = step
        t = np.ascontiguousarray(gt["t_us"])
        self.origin = int(t[0] // step) * step if t.size else 0
        n = int((t[-1] - self.origin) // step) + 2 if t.size else 1
        grid = self.origin + np.arange(n + 1, dtype=np.int64) * step
        self.lo = np.searchsorted(t, grid, "left")
        self.hi = np.searchsorted(t, grid, "right")

    def rows(self, k: int) -> np.ndarray:
        if k < 0 or k >= self.lo.size:
            return self.gt[:0]
        return self.gt[self.lo[k]:self.hi[k]]

    def at(self, t_us: int) -> np.ndarray:
        """Rows at ``t_us``, linearly interpolated between the bracketing samples."""
        k = int((t_us - self.origin) // self.step)
        r0 = self.rows(k)
        t_k = self.origin + k * self.step
        if t_us == t_k or r0.size == 0:
            return r0
        r1 = self.rows(k + 1)
        _, i0, i1 = np.intersect1d(r0["id"], r1["id"], return_indices=True)
        out = r0[i0].copy()
        w = (t_us - t_k) / self.step
        out["x"] = r0["x"][i0] * (1 - w) + r1["x"][i1] * w
        out["y"] = r0["y"][i0] * (1 - w) + r1["y"][i1] * w
        return out


def _first_labelled(scene: Any, step: int) -> tuple[dict[int, int], dict[int, int]]:
    """Per object of a labelled scene: the latency clock start and its labelled event count.

    The clock starts at the first labelled event once the centre is in the frame (a track
    cannot exist before that; objects entering the frame fire events earlier).
    """
    labels = np.asarray(scene.labels)
    m = labels > 0
    ids_all = labels[m]
    t_all = np.asarray(scene.events["t"])[m]
    if ids_all.size == 0:
        return {}, {}
    uid, counts = np.unique(ids_all, return_counts=True)
    n_ev = dict(zip(uid.tolist(), counts.tolist()))
    gv = scene.gt[scene.gt["visible"] > 0]
    t_vis = np.full(int(max(ids_all.max(), gv["id"].max() if gv.size else 0)) + 1, 1 << 62,
                    np.int64)
    vid, vfirst = np.unique(gv["id"], return_index=True)  # gt sorted by t
    t_vis[vid] = gv["t_us"][vfirst]
    after = t_all >= t_vis[ids_all] - step
    fid, fidx = np.unique(ids_all[after], return_index=True)  # events sorted by t
    return dict(zip(fid.tolist(), t_all[after][fidx].tolist())), n_ev


def _first_visible(gt: np.ndarray) -> dict[int, int]:
    """Per object of a real recording's ground truth: its first ``visible = 1`` row time."""
    gv = gt[gt["visible"] > 0]
    vid, vfirst = np.unique(gv["id"], return_index=True)  # gt sorted by t
    return dict(zip(vid.tolist(), gv["t_us"][vfirst].tolist()))


def _latency(gt: np.ndarray, t_first: dict[int, int], n_ev: dict[int, int] | None,
             tracks: np.ndarray, s: EvalSettings, step: int) -> dict[str, Any]:
    """Time from each object's clock start to the first matched valid track sample.

    ``n_ev`` (labelled events per object, scenes only) selects the objects of the "acquired
    with >= min events" share; None for real recordings.
    """
    if not t_first:
        return {"objects_with_events": 0, "acquired": 0}
    acquired: dict[int, int] = {}
    valid = tracks[tracks["status"] == int(TrackStatus.VALID)] if tracks.size else tracks
    if valid.size:
        order = np.argsort(valid["t_us"], kind="stable")
        valid = valid[order]
        times, starts = np.unique(valid["t_us"], return_index=True)
        ends = np.r_[starts[1:], valid.size]
        gidx = _GtIndex(gt, step)
        pending_ids = dict(t_first)
        for t, a, b in zip(times.tolist(), starts, ends):
            if not pending_ids:
                break
            g = gidx.at(int(t))
            g = g[g["visible"] > 0]
            if g.size == 0:
                continue
            gid = g["id"].astype(np.int64)
            pending = np.array([int(i) in pending_ids and pending_ids[int(i)] <= t
                                for i in gid], bool)
            if not pending.any():
                continue
            rows = valid[a:b]
            gate = s.gate(g["a"])
            # cheap pre-check: is any valid track within the gate of a pending object?
            d = np.hypot(rows["x"][:, None] - g["x"][pending][None, :],
                         rows["y"][:, None] - g["y"][pending][None, :])
            if not (d <= gate[pending][None, :]).any():
                continue
            _, c, _ = _match(rows["x"], rows["y"], g["x"], g["y"], gate)
            for j in c:
                if pending[j]:
                    oid = int(gid[j])
                    acquired[oid] = int(t)
                    pending_ids.pop(oid, None)
    lat_ms = np.array([(acquired[i] - t_first[i]) / 1000.0 for i in acquired], float)
    out: dict[str, Any] = {
        "definition": ("first labelled event with the centre in the frame -> first matched "
                       "valid track sample, per object") if n_ev is not None else
                      ("first visible ground-truth row -> first matched valid track sample, "
                       "per object"),
        "objects_with_events": int(len(t_first)),
        "acquired": int(len(acquired)),
    }
    if n_ev is not None:
        big = [i for i in t_first if n_ev.get(i, 0) >= s.latency_min_events]
        out.update({"objects_with_min_events": int(len(big)),
                    "acquired_with_min_events": int(sum(1 for i in big if i in acquired)),
                    "min_events": int(s.latency_min_events)})
    if lat_ms.size:
        out.update({"mean_ms": float(lat_ms.mean()), "median_ms": float(np.median(lat_ms)),
                    "p90_ms": float(np.percentile(lat_ms, 90)), "max_ms": float(lat_ms.max())})
    return out


# ---------------------------------------------------------------------------------- report


def _f(v: Any, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def format_report(res: dict[str, Any], scene_name: str = "", tracks_name: str = "") -> str:
    """The human-readable report of :func:`evaluate` (see ``aemot eval``)."""
    s = res["settings"]
    sc = res["scene"]
    c = res["counts"]
    p = res["paper"]
    lines = []
    if sc.get("kind") == "real":
        lines.append(f"ground truth  {scene_name}  (real recording {sc.get('recording') or '?'}"
                     f", {sc.get('width')}x{sc.get('height')}, "
                     f"{(sc.get('duration_us') or 0) / 1e6:.3f} s)")
    else:
        lines.append(f"scene   {scene_name}  ({sc.get('preset')}, {sc.get('width')}x"
                     f"{sc.get('height')}, {(sc.get('duration_us') or 0) / 1e6:.3f} s, seed "
                     f"{sc.get('seed')})")
    lines.append(f"tracks  {tracks_name}  ({c['tracks']} tracks, {c['tracks_ever_valid']} ever "
                 f"valid, {c['track_rows']} rows)")
    if s["gate_axis_factor"] == 0:
        gate_txt = f"gate {s['gate_min_px']:g} px"
    elif sc.get("kind") == "real":
        gate_txt = (f"gate max({s['gate_min_px']:g} px, {s['gate_axis_factor']:g} r_px)")
    else:
        gate_txt = f"gate max({s['gate_min_px']:g} px, {s['gate_axis_factor']:g} a)"
    what = ("visible objects" if sc.get("kind") == "real" else
            f"labelled objects (visible, >= {s['min_window_events']} labelled event(s) in the "
            f"window)")
    lines.append(
        f"every {s['period_us'] / 1000:g} ms ({c['samples']} samples): valid tracks vs {what}; "
        f"Hungarian on centre distance, {gate_txt}; tracks on unlabelled objects: "
        f"{s['unlabelled_tracks']}")
    lines.append("")
    lines.append(f"{'':18s}{'mean':>9s}{'std':>9s}")
    for key, label, fmt in (("labelled", "labelled objects", ".2f"),
                            ("true_tracks", "true tracks", ".2f"),
                            ("false_tracks", "false tracks", ".2f"),
                            ("precision", "precision", ".3f"),
                            ("recall", "recall", ".3f"),
                            ("ignored_tracks", "ignored tracks", ".2f"),
                            ("dontcare_tracks", "don't-care tracks", ".2f")):
        if key not in p:
            continue
        lines.append(f"{label:18s}{_f(p[key]['mean'], fmt):>9s}{_f(p[key]['std'], fmt):>9s}")
    lines.append("")
    lines.append("Table I row: " + table_i_row(res))
    ident = res.get("identities") or {}
    if ident:
        lines.append(f"identities per object {_f(ident['per_object_mean'], '.2f')} (max "
                     f"{_f(ident['per_object_max'], 'd')}; {ident['objects_matched']} of "
                     f"{ident['objects_labelled']} objects ever matched)")
    m = res.get("mot") or {}
    if m:
        lines.append("")
        lines.append(f"MOT ({m['library']}; same frames, objects and gate)")
        lines.append(f"  MOTA {_f(m['mota'], '.3f')}  MOTP {_f(m['motp'], '.2f')} px  "
                     f"IDF1 {_f(m['idf1'], '.3f')} (IDP {_f(m['idp'], '.3f')}, IDR "
                     f"{_f(m['idr'], '.3f')})  ID switches {m['num_switches']}  "
                     f"fragmentations {m['num_fragmentations']}")
        lines.append(f"  FP {m['num_false_positives']}  FN {m['num_misses']}  matches "
                     f"{m['num_matches']} of {m['num_objects']}  objects: mostly tracked "
                     f"{m['mostly_tracked']}, partially {m['partially_tracked']}, mostly lost "
                     f"{m['mostly_lost']} (of {m['num_unique_objects']})")
    h = res.get("hota") or {}
    if h:
        lines.append(f"  HOTA {h['hota']:.3f} (DetA {h['deta']:.3f}, AssA {h['assa']:.3f}, "
                     f"LocA {h['loca']:.3f}; own implementation, similarity 1 - d/gate)")
    lat = res["latency"]
    lines.append("")
    if sc.get("kind") == "real":
        lines.append("latency (first visible ground-truth row -> first matched valid track, "
                     "per object)")
    else:
        lines.append("latency (first labelled event -> first matched valid track, per object)")
    if lat.get("objects_with_events") and "objects_with_min_events" in lat:
        share = (lat["acquired_with_min_events"] / lat["objects_with_min_events"]
                 if lat["objects_with_min_events"] else float("nan"))
        lines.append(f"  objects with events {lat['objects_with_events']}, acquired "
                     f"{lat['acquired']}; with >= {lat['min_events']} events: "
                     f"{lat['acquired_with_min_events']}/{lat['objects_with_min_events']} "
                     f"({share:.0%})")
    elif lat.get("objects_with_events"):
        lines.append(f"  objects {lat['objects_with_events']}, acquired {lat['acquired']}")
    else:
        lines.append("  no labelled objects")
    if "mean_ms" in lat:
        lines.append(f"  mean {lat['mean_ms']:.1f} ms, median {lat['median_ms']:.1f} ms, "
                     f"p90 {lat['p90_ms']:.1f} ms, max {lat['max_ms']:.1f} ms")
    return "\n".join(lines)


def table_i_row(res: dict[str, Any]) -> str:
    """``True Tracks | False Tracks | Precision | Recall`` as ``mean (±std)`` like Table I."""
    p = res["paper"]

    def cell(key: str, fmt: str) -> str:
        v = p[key]
        if v["mean"] is None:
            return "-"
        return f"{format(v['mean'], fmt)} (±{format(v['std'], fmt)})"

    return (f"True Tracks {cell('true_tracks', '.2f')} | False Tracks "
            f"{cell('false_tracks', '.2f')} | Precision {cell('precision', '.2f')} | Recall "
            f"{cell('recall', '.2f')}")
