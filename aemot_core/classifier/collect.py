"""Patch datasets from labelled scenes: run the tracker, keep the patches it asks to validate.

A *labelled scene* is a folder with ``events.npy`` (:data:`~aemot_core.events.EVENT_DTYPE`)
and ``labels.npy`` (int, one per event, 0 = background, > 0 object id, negative = don't care,
:data:`~aemot_core.classifier.dataset.DONT_CARE`), as written by ``aemot simulate`` (plus
``meta.json`` with ``width`` / ``height``); or any event file read by
:func:`aemot_core.io.read_events` with a separate per-event label array; or a real recording
with a hand-made ground truth (``benchmarks/real/<recording>``), whose events are labelled by
:func:`label_events_by_gt` (:func:`load_real_scene`).

The tracker runs in classifier mode with ``output.record_assignments`` on. Events are fed in
blocks of ``verdict_delay_events``; after each block the block's patch requests are labelled by
:func:`~aemot_core.classifier.dataset.label_windows` (events the track absorbed since its
previous request) and answered by the chosen *verdict source*, which decides which candidates
get promoted and hence which patches the tracker sends later:

``oracle`` (default)
    a perfect classifier from the labels: probability 1 for a request labelled positive,
    0 for negative and ambiguous ones. The patches then follow the distribution the tracker produces with a good
    classifier (young candidates, promoted tracks, and rejected clutter).
``model``
    an existing ONNX model (hard-negative mining with the current default, say).
``accept`` / ``none``
    every request accepted / no verdicts at all (candidates never promoted).
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from aemot_core.classifier.dataset import (
    DATASET_FORMAT,
    DATASET_VERSION,
    DONT_CARE,
    SAMPLE_META_DTYPE,
    LabelRule,
    PatchDataset,
    _now_iso,
    label_windows,
)
from aemot_core.errors import FormatError, InputError
from aemot_core.outputs import PATCH_SIZE, patch_version

logger = logging.getLogger(__name__)

VerdictSource = Literal["oracle", "model", "accept", "none"]
VERDICT_SOURCES = ("oracle", "model", "accept", "none")


@dataclass(frozen=True)
class LabelledScene:
    """Events with per-event labels and the sensor size.

    Attributes
    ----------
    events : numpy.ndarray
        EVENT_DTYPE ``(n,)``, sorted by time.
    labels : numpy.ndarray
        int64 ``(n,)``.
    width, height : int
        Sensor size (px).
    name : str
        Short name for the provenance.
    info : dict
        JSON-serialisable provenance (path, hashes, the scene's ``meta.json``...).
    """

    events: np.ndarray
    labels: np.ndarray
    width: int
    height: int
    name: str
    info: dict


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def load_labelled_scene(
    path: str | Path,
    labels_path: str | Path | None = None,
    width: int | None = None,
    height: int | None = None,
    **read_kwargs,
) -> LabelledScene:
    """Load a labelled scene folder, or an event file plus a label file.

    Parameters
    ----------
    path : str or pathlib.Path
        A scene folder (``events.npy``, ``labels.npy``, optional ``meta.json``) or an event
        file in any format :func:`aemot_core.io.read_events` reads.
    labels_path : str or pathlib.Path, optional
        ``.npy`` of per-event labels; required when ``path`` is a file.
    width, height : int, optional
        Sensor size; default from ``meta.json`` / the file header, else the event extent.
    **read_kwargs
        Reader options for an event file (``format``, ``columns``, ``time_unit``, ``topic``),
        passed to :func:`aemot_core.io.read_events`.

    Returns
    -------
    LabelledScene

    Raises
    ------
    InputError
        If the labels are missing or do not have one entry per event.
    """
    from aemot_core.io import read_events

    path = Path(path)
    meta: dict = {}
    if path.is_dir():
        ev_path = path / "events.npy"
        if labels_path is None:
            labels_path = path / "labels.npy"
        if (path / "meta.json").exists():
            meta = json.loads((path / "meta.json").read_text(encoding="utf-8"))
    else:
        ev_path = path
    if labels_path is None or not Path(labels_path).exists():
        raise InputError(
            f"{path}: no per-event labels ({labels_path or 'pass --labels FILE.npy'}); a "
            "patch dataset needs labels.npy (0 = background, > 0 object id) next to events.npy"
        )
    events, fmeta = read_events(ev_path, **read_kwargs)
    labels = np.load(labels_path, allow_pickle=False)
    if labels.ndim != 1 or labels.shape[0] != events.shape[0]:
        raise InputError(
            f"{labels_path}: {labels.shape} labels for {events.shape[0]} events; need one "
            "integer label per event"
        )
    if labels.dtype.kind not in "iu":
        raise InputError(f"{labels_path}: labels must be integers, got {labels.dtype}")
    sensor = meta.get("sensor", {}) if isinstance(meta.get("sensor"), dict) else {}
    w = width or meta.get("width") or sensor.get("width") or fmeta.get("width")
    h = height or meta.get("height") or sensor.get("height") or fmeta.get("height")
    if not w or not h:
        w = int(events["x"].max()) + 1 if events.size else 1
        h = int(events["y"].max()) + 1 if events.size else 1
        logger.warning("%s: sensor size unknown, using the event extent %dx%d", path, w, h)
    info = {
        "name": path.name if path.is_dir() else path.stem,
        "path": str(path.resolve()),
        "events_sha256": _sha256_file(ev_path),
        "labels_sha256": _sha256_file(Path(labels_path)),
        "n_events": int(events.shape[0]),
        "width": int(w),
        "height": int(h),
    }
    for key in ("seed", "preset", "duration_s", "generator", "format", "aemot_version"):
        if key in meta:
            info[key] = meta[key]
    return LabelledScene(events, labels.astype(np.int64), int(w), int(h), info["name"], info)


#: :func:`label_events_by_gt`: an event within this many object radii of a ground-truth centre
#: belongs to the object; up to :data:`GT_DONT_CARE_RADII` radii it is don't care (the object's
#: outline is only roughly a disc), beyond it is background.
GT_OBJECT_RADII = 1.0
GT_DONT_CARE_RADII = 1.5
#: Radius (px) of a ground-truth object whose rows give none.
GT_DEFAULT_RADIUS_PX = 10.0


def label_events_by_gt(events: np.ndarray, gt) -> np.ndarray:
    """Per-event labels of a real recording from its hand-made ground truth.

    Parameters
    ----------
    events : numpy.ndarray
        EVENT_DTYPE ``(n,)``, sorted by time, on the recording's own clock (the ground truth's).
    gt : aemot_core.evaluate.RealGroundTruth
        Object centres every ``gt_step_us`` with radius and visibility, don't-care discs, and the
        scored span ``t_first_us``..``t_last_us`` (:func:`aemot_core.evaluate.read_real_gt`).

    Returns
    -------
    numpy.ndarray
        int64 ``(n,)``: the object id for an event within :data:`GT_OBJECT_RADII` radii of a
        *visible* object's centre (linearly interpolated between consecutive rows; the nearest
        row within half a step at the ends of a run); :data:`DONT_CARE` within
        :data:`GT_DONT_CARE_RADII` radii of any object (visible or not), inside a don't-care
        disc (rows valid for +-half a step), or outside the scored span; 0 (background)
        otherwise. Nothing is modified.
    """
    n = events.shape[0]
    t = events["t"].astype(np.int64)
    x = events["x"].astype(np.float64)
    y = events["y"].astype(np.float64)
    step = int(gt.meta["gt_step_us"])
    half = step // 2
    labels = np.zeros(n, np.int64)
    best = np.full(n, np.inf)          # distance to the nearest claiming object, in radii
    outside = (t < int(gt.meta["t_first_us"])) | (t > int(gt.meta["t_last_us"]))
    rows = gt.gt
    for oid in np.unique(rows["id"]):
        r = rows[rows["id"] == oid]
        r = r[np.argsort(r["t_us"], kind="stable")]
        rt = r["t_us"].astype(np.int64)
        lo = int(np.searchsorted(t, rt[0] - half, side="left"))
        hi = int(np.searchsorted(t, rt[-1] + half, side="right"))
        if hi <= lo:
            continue
        te = t[lo:hi]
        j = np.clip(np.searchsorted(rt, te, side="right") - 1, 0, rt.shape[0] - 1)
        j1 = np.minimum(j + 1, rt.shape[0] - 1)
        gap = rt[j1] - rt[j]
        inner = (j1 > j) & (gap == step) & (te >= rt[j])
        w = np.where(inner, (te - rt[j]) / np.maximum(gap, 1), 0.0)
        # outside a run of consecutive rows: the nearest row, if within half a step
        near = np.where(np.abs(te - rt[j1]) < np.abs(te - rt[j]), j1, j)
        ok = inner | (np.abs(te - rt[near]) <= half)
        k0 = np.where(inner, j, near)
        k1 = np.where(inner, j1, near)
        cx = r["x"][k0] + w * (r["x"][k1] - r["x"][k0])
        cy = r["y"][k0] + w * (r["y"][k1] - r["y"][k0])
        rad = np.where(np.isfinite(r["a"][k0]) & (r["a"][k0] > 0), r["a"][k0],
                       GT_DEFAULT_RADIUS_PX)
        vis = (r["visible"][k0] > 0) & (r["visible"][k1] > 0)
        d = np.hypot(x[lo:hi] - cx, y[lo:hi] - cy) / rad
        d = np.where(ok, d, np.inf)
        seg = slice(lo, hi)
        claim_obj = vis & (d <= GT_OBJECT_RADII) & (d < best[seg])
        claim_dc = (d <= GT_DONT_CARE_RADII) & ~claim_obj & (labels[seg] == 0)
        lab = labels[seg]
        lab[claim_dc] = DONT_CARE
        lab[claim_obj] = int(oid)
        labels[seg] = lab
        b = best[seg]
        b[claim_obj] = d[claim_obj]
        best[seg] = b
    dc = gt.dontcare
    if dc.size:
        # event buckets: the ms whose row is nearest (rows valid for +-half a step)
        order = np.argsort(dc["t_us"], kind="stable")
        dc = dc[order]
        for tk in np.unique(dc["t_us"]):
            lo = int(np.searchsorted(t, tk - half, side="left"))
            hi = int(np.searchsorted(t, tk + half, side="right"))
            if hi <= lo:
                continue
            disc = dc[dc["t_us"] == tk]
            xe, ye = x[lo:hi, None], y[lo:hi, None]
            inside = (np.hypot(xe - disc["x"][None, :], ye - disc["y"][None, :])
                      <= disc["a"][None, :]).any(axis=1)
            lab = labels[lo:hi]
            lab[inside & (lab == 0)] = DONT_CARE
            labels[lo:hi] = lab
    labels[outside] = DONT_CARE
    return labels


def load_real_scene(gt_dir: str | Path, events_path: str | Path) -> LabelledScene:
    """A real recording as a labelled scene: its events, labelled by its ground truth.

    Parameters
    ----------
    gt_dir : str or pathlib.Path
        The recording's ground-truth folder (``gt.csv``, ``dontcare.csv``, ``meta.json`` with
        the sensor size), e.g. ``benchmarks/real/traffic-davis346-aedat4``.
    events_path : str or pathlib.Path
        Its events (``events.npy`` of the shared recording, or any file
        :func:`aemot_core.io.read_events` reads), on the ground truth's clock.

    Returns
    -------
    LabelledScene
        Labels from :func:`label_events_by_gt`; ``info`` names the recording and the hashes.

    Raises
    ------
    InputError
        Missing or malformed ground truth, unknown sensor size.
    """
    from aemot_core.evaluate import read_real_gt
    from aemot_core.io import read_events

    gt_dir, events_path = Path(gt_dir), Path(events_path)
    gt = read_real_gt(gt_dir)
    events, fmeta = read_events(events_path)
    w = gt.meta.get("width") or fmeta.get("width")
    h = gt.meta.get("height") or fmeta.get("height")
    if not w or not h:
        raise InputError(f"{gt_dir / 'meta.json'}: no sensor width/height for the recording")
    labels = label_events_by_gt(events, gt)
    name = gt.meta.get("recording", gt_dir.name)
    info = {
        "name": name,
        "path": str(events_path.resolve()),
        "ground_truth": str(gt_dir.resolve()),
        "events_sha256": _sha256_file(events_path),
        "gt_sha256": _sha256_file(gt_dir / "gt.csv"),
        "n_events": int(events.shape[0]),
        "width": int(w),
        "height": int(h),
        "kind": "real",
        "event_labels": {"object": int((labels > 0).sum()), "background": int((labels == 0).sum()),
                         "dont_care": int((labels < 0).sum())},
        "labelling": f"object within {GT_OBJECT_RADII} r_px of a visible GT centre, don't care "
                     f"to {GT_DONT_CARE_RADII} r_px, in don't-care discs and outside the span",
    }
    return LabelledScene(events, labels, int(w), int(h), name, info)


class _PendingEvents:
    """Per-track labelled events not yet covered by a patch request (bounded by live tracks)."""

    def __init__(self) -> None:
        self.index = np.zeros(0, np.int64)
        self.track = np.zeros(0, np.int64)
        self.label = np.zeros(0, np.int64)

    def add(self, index: np.ndarray, track: np.ndarray, label: np.ndarray) -> None:
        self.index = np.concatenate([self.index, index])
        self.track = np.concatenate([self.track, track])
        self.label = np.concatenate([self.label, label])

    def consume(self, req_track: np.ndarray, req_index: np.ndarray) -> None:
        """Drop events of each requesting track up to its last request in this block."""
        if req_track.size == 0 or self.index.size == 0:
            return
        tracks, inv = np.unique(req_track, return_inverse=True)
        last = np.full(tracks.shape[0], -1, np.int64)
        np.maximum.at(last, inv.reshape(-1), req_index)
        pos = np.searchsorted(tracks, self.track)
        pos_c = np.minimum(pos, tracks.shape[0] - 1)
        hit = tracks[pos_c] == self.track
        keep = ~hit | (self.index > last[pos_c])
        self.index, self.track, self.label = self.index[keep], self.track[keep], self.label[keep]

    def forget(self, dead_tracks: np.ndarray) -> None:
        if dead_tracks.size and self.index.size:
            keep = ~np.isin(self.track, dead_tracks)
            self.index, self.track, self.label = (
                self.index[keep], self.track[keep], self.label[keep])


def collect_patches(
    scene: LabelledScene,
    config=None,
    *,
    verdicts: VerdictSource = "oracle",
    classifier: Callable[[np.ndarray], np.ndarray] | None = None,
    rule: LabelRule | None = None,
    verdict_delay_events: int = 1000,
    max_events: int | None = None,
    scene_index: int = 0,
    on_block: Callable[[int], None] | None = None,
    thin_after: int | None = None,
    thin_stride: int = 8,
) -> tuple[PatchDataset, dict]:
    """Run the tracker on a labelled scene and return the labelled patches it sent.

    Parameters
    ----------
    scene : LabelledScene
        Events, labels and sensor size.
    config : AemotConfig, optional
        Tracker configuration (default: the ``bees`` preset); validation mode, patch emission
        and assignment recording are forced on.
    verdicts : {"oracle", "model", "accept", "none"}
        Verdict source (module docstring).
    classifier : callable, optional
        ``patches (n, 28, 28) -> probabilities (n,)``; required for ``verdicts="model"``.
    rule : LabelRule, optional
        Labelling thresholds (default :class:`LabelRule`).
    verdict_delay_events : int
        Events per block; requests are answered at the end of their block.
    max_events : int, optional
        Stop after this many events.
    scene_index : int
        Value of ``meta["scene"]`` for these samples.
    on_block : callable, optional
        Called with the number of events of each processed block (progress bars).
    thin_after, thin_stride : int, optional
        Keep every request of a track up to request number ``thin_after`` and then only every
        ``thin_stride``-th (None: keep all). A long-lived track asks for hundreds of verdicts
        that look alike, while promotion is decided by the first few; thinning keeps the
        dataset about tracks, not about the longest ones. The tracker still gets a verdict for
        every request.

    Returns
    -------
    dataset : PatchDataset
        Positives and negatives (ambiguous requests dropped); provenance lists the scene.
    stats : dict
        Request counts (total, positive, negative, discarded) and the tracker's stats.
    """
    from aemot_core.config import load_config
    from aemot_core.tracker import Tracker

    rule = rule if rule is not None else LabelRule()
    if verdicts not in VERDICT_SOURCES:
        raise InputError(f"verdicts must be one of {VERDICT_SOURCES}, got {verdicts!r}")
    if verdicts == "model" and classifier is None:
        raise InputError("verdicts='model' needs a classifier")
    if verdict_delay_events < 1:
        raise InputError("verdict_delay_events must be >= 1")
    if thin_after is not None and (thin_after < 0 or thin_stride < 1):
        raise InputError("thin_after must be >= 0 and thin_stride >= 1")
    cfg = config if config is not None else load_config(None, preset="bees")
    cfg = cfg.with_overrides({
        "validation": {"mode": "classifier", "emit_patches": "always"},
        "output": {"record_assignments": True},
    })
    tr = Tracker(cfg, width=scene.width, height=scene.height)
    n = scene.events.shape[0] if max_events is None else min(max_events, scene.events.shape[0])
    pending = _PendingEvents()
    reqs, patches, labs, objs, purs, nwin = [], [], [], [], [], []
    for start in range(0, n, verdict_delay_events):
        stop = min(start + verdict_delay_events, n)
        upd = tr.process(scene.events[start:stop])
        a = upd.assignments
        if a is None:
            raise InputError("the tracker returned no assignments (record_assignments ignored?)")
        hit = np.flatnonzero(a > 0)
        pending.add(start + hit, a[hit].astype(np.int64), scene.labels[start + hit])
        r = upd.requests
        if r.shape[0]:
            lab, obj, pur, nw = label_windows(
                r["track_id"], r["event_index"], pending.index, pending.track, pending.label, rule
            )
            pending.consume(r["track_id"], r["event_index"])
            reqs.append(r)
            patches.append(upd.patches)
            labs.append(lab)
            objs.append(obj)
            purs.append(pur)
            nwin.append(nw)
            prob = _verdicts(verdicts, classifier, upd.patches, lab)
            if prob is not None:
                vu = tr.apply_verdicts(r["track_id"], prob)
                pending.forget(vu.lifecycle["track_id"][vu.lifecycle["kind"] == 3])
        pending.forget(upd.lifecycle["track_id"][upd.lifecycle["kind"] == 3])
        if on_block is not None:
            on_block(stop - start)
    if reqs:
        r_all = np.concatenate(reqs)
        p_all = np.concatenate(patches)
        lab_all = np.concatenate(labs)
        obj_all, pur_all, nw_all = np.concatenate(objs), np.concatenate(purs), np.concatenate(nwin)
    else:
        r_all = np.zeros(0, dtype=[("track_id", "<i8"), ("t_us", "<i8"), ("event_index", "<i8"),
                                   ("n_events", "<i8"), ("seq", "<i8"), ("status", "i1")])
        p_all = np.zeros((0, PATCH_SIZE, PATCH_SIZE), np.float32)
        lab_all = np.zeros(0, np.int8)
        obj_all = np.zeros(0, np.int64)
        pur_all = np.zeros(0, np.float32)
        nw_all = np.zeros(0, np.int32)
    keep = lab_all >= 0
    if thin_after is not None:
        seq = r_all["seq"]
        keep &= (seq < thin_after) | ((seq - thin_after) % thin_stride == 0)
    meta = np.zeros(int(keep.sum()), dtype=SAMPLE_META_DTYPE)
    meta["scene"] = scene_index
    for name in ("track_id", "seq", "t_us", "event_index", "n_events", "status"):
        meta[name] = r_all[name][keep]
    meta["object_id"] = obj_all[keep]
    meta["purity"] = pur_all[keep]
    meta["n_window"] = nw_all[keep]
    stats = {
        "requests": int(lab_all.shape[0]),
        "positive": int((lab_all == 1).sum()),
        "negative": int((lab_all == 0).sum()),
        "discarded": int((lab_all < 0).sum()),
        "kept": int(keep.sum()),
        "events": int(n),
        "tracker": _jsonable(tr.stats),
    }
    prov = {
        "format": DATASET_FORMAT,
        "version": DATASET_VERSION,
        "created": _now_iso(),
        "source": "tracker",
        "scenes": [dict(scene.info, collect=stats)],
        "labelling": dict(asdict(rule), window="events absorbed since the previous request"),
        "verdicts": verdicts,
        "verdict_delay_events": verdict_delay_events,
        "thinning": None if thin_after is None else {"after": thin_after, "stride": thin_stride},
        "config": cfg.model_dump(mode="json"),
        "patch_version": patch_version(cfg.validation.patch_frame),
    }
    ds = PatchDataset(p_all[keep], lab_all[keep], meta, prov)
    logger.info("%s: %d requests -> %d positive, %d negative, %d discarded", scene.name,
                stats["requests"], stats["positive"], stats["negative"], stats["discarded"])
    return ds, stats


def _verdicts(source: str, classifier, patches, lab) -> np.ndarray | None:
    if source == "none":
        return None
    if source == "accept":
        return np.ones(patches.shape[0], np.float32)
    if source == "model":
        return np.asarray(classifier(patches), dtype=np.float32)
    # Oracle: accept exactly the windows labelled positive (ambiguous ones are rejected).
    return (lab == 1).astype(np.float32)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    return obj


def collect_from_paths(
    paths: list[str | Path],
    config=None,
    *,
    labels_path: str | Path | None = None,
    **kwargs,
) -> PatchDataset:
    """:func:`collect_patches` over several scenes, merged into one dataset."""
    parts = []
    for i, p in enumerate(paths):
        try:
            scene = load_labelled_scene(p, labels_path)
        except (OSError, ValueError) as e:
            if isinstance(e, InputError):
                raise
            raise FormatError(f"{p}: cannot read the scene: {e}") from e
        ds, _ = collect_patches(scene, config, scene_index=0, **kwargs)
        parts.append(ds)
    return PatchDataset.concat(parts)
