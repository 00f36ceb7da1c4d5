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


# ------------------------------------------------------------------------------- internals


def _sample_times(meta: dict[str, Any], s: EvalSettings) -> np.ndarray:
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
             per_sample: bool = False) -> dict[str, Any]:
    """Score ``tracks`` against a labelled scene (rules in the module docstring).

    Parameters
    ----------
    scene : aemot_core.sim.Scene
        Events, labels, ground truth and meta (e.g. from :func:`aemot_core.sim.read_scene`).
    tracks : numpy.ndarray
        :data:`~aemot_core.outputs.SAMPLE_DTYPE` rows (e.g. from :func:`load_tracks`).
    settings : EvalSettings, optional
    per_sample : bool
        Also return the per-sample series (t_us, labelled, true, false, ignored, precision,
        recall) under ``"samples"``.

    Returns
    -------
    dict
        ``settings``, ``counts``, ``paper`` (Table I quantities: mean/std/n of labelled, true,
        false, ignored, precision, recall), ``mot`` (py-motmetrics), ``hota``, ``latency``.
    """
    import motmetrics as mm

    s = settings or EvalSettings()
    meta = scene.meta
    gt = scene.gt
    gt_step = int(meta.get("gt_step_us", 1000))
    t_begin = int(meta.get("t_start_us", 0))
    if s.period_us % gt_step or t_begin % gt_step:
        raise InputError(f"period_us={s.period_us} and t_start_us={t_begin} must be multiples "
                         f"of the ground-truth step {gt_step} µs")
    tau = _sample_times(meta, s)
    max_age = s.max_track_age_us if s.max_track_age_us is not None else _infer_age(tracks)
    present = _window_presence(scene.events, scene.labels, tau, s)
    gt_at = _gt_rows_at(gt, tau)
    trk_at = _tracks_at_samples(tracks, tau, max_age, s.extrapolate)
    n = tau.size
    lab = np.zeros(n, int)
    tp = np.zeros(n, int)
    fp = np.zeros(n, int)
    ign = np.zeros(n, int)
    acc = mm.MOTAccumulator(auto_id=True)
    hota_frames = []
    for k in range(n):
        g = gt_at[k]
        vis = g[g["visible"] > 0]
        is_lab = np.array([(k, int(i)) in present for i in vis["id"]], bool)
        lab_rows = vis[is_lab]
        other = np.concatenate([vis[~is_lab], g[g["visible"] == 0]])
        ids, tx, ty = trk_at[k]
        gate = s.gate(lab_rows["a"])
        r, _, _ = _match(tx, ty, lab_rows["x"], lab_rows["y"], gate)
        matched = np.zeros(ids.size, bool)
        matched[r] = True
        ignored = np.zeros(ids.size, bool)
        if s.unlabelled_tracks == "ignore" and other.size and (~matched).any():
            um = np.flatnonzero(~matched)
            r2, _, _ = _match(tx[um], ty[um], other["x"], other["y"], s.gate(other["a"]))
            ignored[um[r2]] = True
        lab[k] = lab_rows.size
        tp[k] = r.size
        ign[k] = int(ignored.sum())
        fp[k] = ids.size - r.size - ign[k]
        keep = ~ignored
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
        "precision": _mean_std(precision),
        "recall": _mean_std(recall),
    }
    mot = _mot_summary(mm, acc) if n else {}
    lat = _latency(scene, tracks, s)
    result: dict[str, Any] = {
        "settings": {**asdict(s), "max_track_age_us_used": int(max_age)},
        "scene": {k: meta.get(k) for k in ("preset", "seed", "width", "height", "duration_us",
                                           "generator")},
        "counts": {
            "samples": int(n),
            "samples_with_tracks": int((n_id > 0).sum()),
            "samples_with_labelled": int((lab > 0).sum()),
            "track_rows": int(tracks.size),
            "tracks": int(np.unique(tracks["track_id"]).size) if tracks.size else 0,
            "tracks_ever_valid": int(np.unique(tracks["track_id"][
                tracks["status"] == int(TrackStatus.VALID)]).size) if tracks.size else 0,
            "objects_labelled": int(len({i for _, i in present})),
        },
        "paper": paper,
        "mot": mot,
        "hota": hota(hota_frames) if n else {},
        "latency": lat,
    }
    if per_sample:
        result["samples"] = {"t_us": tau.tolist(), "labelled": lab.tolist(),
                             "true": tp.tolist(), "false": fp.tolist(), "ignored": ign.tolist(),
                             "precision": [None if not np.isfinite(v) else float(v)
                                           for v in precision],
                             "recall": [None if not np.isfinite(v) else float(v)
                                        for v in recall]}
    return result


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
    """Ground-truth rows by sample index (contiguous times, one searchsorted for all)."""

    def __init__(self, gt: np.ndarray, step: int) -> None:
        self.gt = gt
        self.step = step
        t = np.ascontiguousarray(gt["t_us"])
        n = int(t[-1] // step) + 2 if t.size else 1
        grid = np.arange(n + 1, dtype=np.int64) * step
        self.lo = np.searchsorted(t, grid, "left")
        self.hi = np.searchsorted(t, grid, "right")

    def rows(self, k: int) -> np.ndarray:
        if k < 0 or k >= self.lo.size:
            return self.gt[:0]
        return self.gt[self.lo[k]:self.hi[k]]

    def at(self, t_us: int) -> np.ndarray:
        """Rows at ``t_us``, linearly interpolated between the bracketing samples."""
        k = int(t_us // self.step)
        r0 = self.rows(k)
        if t_us == k * self.step or r0.size == 0:
            return r0
        r1 = self.rows(k + 1)
        _, i0, i1 = np.intersect1d(r0["id"], r1["id"], return_indices=True)
        out = r0[i0].copy()
        w = (t_us - k * self.step) / self.step
        out["x"] = r0["x"][i0] * (1 - w) + r1["x"][i1] * w
        out["y"] = r0["y"][i0] * (1 - w) + r1["y"][i1] * w
        return out


def _latency(scene: Any, tracks: np.ndarray, s: EvalSettings) -> dict[str, Any]:
    labels = np.asarray(scene.labels)
    m = labels > 0
    ids_all = labels[m]
    t_all = np.asarray(scene.events["t"])[m]
    if ids_all.size == 0:
        return {"objects_with_events": 0, "acquired": 0}
    step = int(scene.meta.get("gt_step_us", 1000))
    uid, counts = np.unique(ids_all, return_counts=True)
    n_ev = dict(zip(uid.tolist(), counts.tolist()))
    # start of the clock: the first labelled event once the centre is in the frame (a track
    # cannot exist before that; objects entering the frame fire events earlier)
    gv = scene.gt[scene.gt["visible"] > 0]
    t_vis = np.full(int(max(ids_all.max(), gv["id"].max() if gv.size else 0)) + 1, 1 << 62,
                    np.int64)
    vid, vfirst = np.unique(gv["id"], return_index=True)  # gt sorted by t
    t_vis[vid] = gv["t_us"][vfirst]
    after = t_all >= t_vis[ids_all] - step
    fid, fidx = np.unique(ids_all[after], return_index=True)  # events sorted by t
    t_first = dict(zip(fid.tolist(), t_all[after][fidx].tolist()))
    acquired: dict[int, int] = {}
    valid = tracks[tracks["status"] == int(TrackStatus.VALID)] if tracks.size else tracks
    if valid.size:
        order = np.argsort(valid["t_us"], kind="stable")
        valid = valid[order]
        times, starts = np.unique(valid["t_us"], return_index=True)
        ends = np.r_[starts[1:], valid.size]
        gidx = _GtIndex(scene.gt, step)
        t_first_arr = np.full(int(max(t_first, default=0)) + 1, 1 << 62, np.int64)
        for i, v in t_first.items():
            t_first_arr[i] = v
        done = np.zeros_like(t_first_arr, dtype=bool)
        for t, a, b in zip(times.tolist(), starts, ends):
            g = gidx.at(int(t))
            g = g[g["visible"] > 0]
            if g.size == 0:
                continue
            gid = g["id"].astype(np.int64)
            known = gid < t_first_arr.size
            pending = np.zeros(gid.size, bool)
            pending[known] = (~done[gid[known]]) & (t_first_arr[gid[known]] <= t)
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
                    done[oid] = True
    lat_ms = np.array([(acquired[i] - t_first[i]) / 1000.0 for i in acquired], float)
    big = [i for i in t_first if n_ev[i] >= s.latency_min_events]
    big_acq = sum(1 for i in big if i in acquired)
    out: dict[str, Any] = {
        "definition": "first labelled event with the centre in the frame -> first matched "
                      "valid track sample, per object",
        "objects_with_events": int(len(t_first)),
        "acquired": int(len(acquired)),
        "objects_with_min_events": int(len(big)),
        "acquired_with_min_events": int(big_acq),
        "min_events": int(s.latency_min_events),
    }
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
    lines.append(f"scene   {scene_name}  ({sc.get('preset')}, {sc.get('width')}x{sc.get('height')}"
                 f", {(sc.get('duration_us') or 0) / 1e6:.3f} s, seed {sc.get('seed')})")
    lines.append(f"tracks  {tracks_name}  ({c['tracks']} tracks, {c['tracks_ever_valid']} ever "
                 f"valid, {c['track_rows']} rows)")
    lines.append(
        f"every {s['period_us'] / 1000:g} ms ({c['samples']} samples): valid tracks vs labelled "
        f"objects (visible, >= {s['min_window_events']} labelled event(s) in the window); "
        f"Hungarian on centre distance, gate max({s['gate_min_px']:g} px, "
        f"{s['gate_axis_factor']:g} a); tracks on unlabelled objects: {s['unlabelled_tracks']}")
    lines.append("")
    lines.append(f"{'':18s}{'mean':>9s}{'std':>9s}")
    for key, label, fmt in (("labelled", "labelled objects", ".2f"),
                            ("true_tracks", "true tracks", ".2f"),
                            ("false_tracks", "false tracks", ".2f"),
                            ("precision", "precision", ".3f"),
                            ("recall", "recall", ".3f"),
                            ("ignored_tracks", "ignored tracks", ".2f")):
        lines.append(f"{label:18s}{_f(p[key]['mean'], fmt):>9s}{_f(p[key]['std'], fmt):>9s}")
    lines.append("")
    lines.append("Table I row: " + table_i_row(res))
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
    lines.append("latency (first labelled event -> first matched valid track, per object)")
    if lat.get("objects_with_events"):
        share = (lat["acquired_with_min_events"] / lat["objects_with_min_events"]
                 if lat["objects_with_min_events"] else float("nan"))
        lines.append(f"  objects with events {lat['objects_with_events']}, acquired "
                     f"{lat['acquired']}; with >= {lat['min_events']} events: "
                     f"{lat['acquired_with_min_events']}/{lat['objects_with_min_events']} "
                     f"({share:.0%})")
        if "mean_ms" in lat:
            lines.append(f"  mean {lat['mean_ms']:.1f} ms, median {lat['median_ms']:.1f} ms, "
                         f"p90 {lat['p90_ms']:.1f} ms, max {lat['max_ms']:.1f} ms")
    else:
        lines.append("  no labelled events")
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
