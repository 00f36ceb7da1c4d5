"""Labelled patch datasets: the file format, hand-labelled PNG folders, and event labelling.

Dataset file (``.npz``, written by :func:`save_dataset`, no pickles)
-------------------------------------------------------------------
``patches``
    float32 ``(n, 28, 28)``: the **raw** decayed intensity patches :math:`J` as the tracker
    sent them (row = y, column = x, centre ``[14, 14]``), not normalised, so that a future
    normalisation can be trained from the same file. Stored with zip deflate: the patches are
    sparse and compress to about 10-25 % of 3 kB each.
``labels``
    int8 ``(n,)``: 1 = the candidate follows a real object, 0 = it does not.
``meta``
    :data:`SAMPLE_META_DTYPE` ``(n,)``: per-sample provenance (scene index into
    ``provenance["scenes"]``, track id, request sequence number, time, event index, the
    majority object id and the label purity; -1 / NaN where unknown, e.g. for PNG folders).
``provenance``
    0-d unicode array holding a JSON object: format name and version, creation time, the
    scenes (path, content hash, configuration), the labelling rule and its parameters, and
    ``patch_version``, the patch geometry of the patches (1 = sensor frame, 2 = track frame,
    :func:`aemot_core.outputs.patch_version`; absent = 1, the only one before version 2).

PNG folders (hand labelling)
----------------------------
``ROOT/true/*.png`` (positives) and ``ROOT/false/*.png`` (negatives) - the layout of the
original AEMOT training code; ``pos``/``neg``, ``positive``/``negative`` and ``1``/``0`` are
accepted too. Each image is 8-bit grayscale 28×28, row = y. Grey value ``v`` encodes
``z = (v - 128) / 127`` (clipped to [-1, 1]), so 128 is "no events", 255 is the strongest
positive polarity, 1 (or 0) the strongest negative one; :func:`export_png_folder` writes that
encoding, and images exported by the original code (``v = 255 (J / 2m + 0.5)``) read back to
within one grey level.

Labelling rule for tracker patches (:func:`label_windows`)
----------------------------------------------------------
For each patch request, take the events that the track absorbed since its previous request
(since its creation for the first one): events uniquely associated to it, per
``TrackUpdates.assignments``. With ``n`` such events carrying labels, ``n0`` of them background
(label 0) and ``n*`` of them from the most frequent object id: **positive** if
``n* / n >= pos_purity``, **negative** if ``n0 / n >= neg_purity``, otherwise the sample is
ambiguous (two objects merged, or a track drifting off its object) and is discarded; so are
requests whose window has fewer than ``min_events`` labelled events. A negative label
(:data:`DONT_CARE`, e.g. a real recording's don't-care areas) counts in ``n`` for neither class,
so windows made mostly of such events are discarded. Predict-only events (several tracks in
the gate, assignment -1) do not say which tracks got them and are not counted.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aemot_core.classifier.normalize import normalize_patches
from aemot_core.errors import FormatError, InputError
from aemot_core.outputs import PATCH_SIZE

logger = logging.getLogger(__name__)

#: Name and version of the dataset file format.
DATASET_FORMAT = "aemot-patch-dataset"
DATASET_VERSION = 1

#: Event label "don't care" (any negative label): an event neither of an object nor of the
#: background, e.g. inside a real recording's don't-care area (:func:`label_windows`).
DONT_CARE = -1

#: Per-sample provenance of a dataset.
SAMPLE_META_DTYPE = np.dtype(
    [
        ("scene", "<i4"),          # index into provenance["scenes"], -1 = unknown
        ("track_id", "<i8"),       # -1 = unknown
        ("seq", "<i8"),            # per-track request number, -1 = unknown
        ("t_us", "<i8"),           # time of the request (µs), -1 = unknown
        ("event_index", "<i8"),    # global index of the event that completed the batch
        ("n_events", "<i8"),       # events given to the track so far
        ("status", "i1"),          # TrackStatus at request time, 0 = unknown
        ("object_id", "<i8"),      # majority non-background label in the window, 0 = none
        ("purity", "<f4"),         # fraction of window events with the sample's class label
        ("n_window", "<i4"),       # labelled events in the window
    ]
)

_POS_DIRS = ("true", "pos", "positive", "1")
_NEG_DIRS = ("false", "neg", "negative", "0")


def empty_meta(n: int) -> np.ndarray:
    """A :data:`SAMPLE_META_DTYPE` array of ``n`` rows with every field "unknown"."""
    meta = np.zeros(n, dtype=SAMPLE_META_DTYPE)
    for name in ("scene", "track_id", "seq", "t_us", "event_index", "n_events"):
        meta[name] = -1
    meta["purity"] = np.nan
    return meta


@dataclass
class PatchDataset:
    """Labelled raw patches with their provenance.

    Attributes
    ----------
    patches : numpy.ndarray
        float32 ``(n, 28, 28)``, raw patches (row = y, column = x).
    labels : numpy.ndarray
        int8 ``(n,)``, 1 = object, 0 = not an object.
    meta : numpy.ndarray
        :data:`SAMPLE_META_DTYPE` ``(n,)``.
    provenance : dict
        JSON-serialisable description of where the samples come from.
    """

    patches: np.ndarray
    labels: np.ndarray
    meta: np.ndarray
    provenance: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.patches = np.ascontiguousarray(self.patches, dtype=np.float32)
        self.labels = np.ascontiguousarray(self.labels, dtype=np.int8)
        n = self.labels.shape[0]
        if self.patches.shape != (n, PATCH_SIZE, PATCH_SIZE):
            raise InputError(
                f"patches must have shape ({n}, 28, 28) to match {n} labels, "
                f"got {self.patches.shape}"
            )
        if not np.isin(self.labels, (0, 1)).all():
            raise InputError("labels must be 0 (not an object) or 1 (object)")
        if self.meta.dtype != SAMPLE_META_DTYPE or self.meta.shape != (n,):
            raise InputError(f"meta must be a SAMPLE_META_DTYPE array of shape ({n},)")

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    @property
    def n_positive(self) -> int:
        """Number of positive samples."""
        return int(self.labels.sum())

    @property
    def n_negative(self) -> int:
        """Number of negative samples."""
        return len(self) - self.n_positive

    @property
    def patch_version(self) -> int:
        """The patch geometry of the patches (provenance ``patch_version``; 1 if absent)."""
        return int(self.provenance.get("patch_version", 1))

    def content_hash(self) -> str:
        """SHA-256 of the patches and labels (independent of file compression and metadata)."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.patches, dtype="<f4").tobytes())
        h.update(self.labels.tobytes())
        return h.hexdigest()

    def groups(self) -> np.ndarray:
        """Group id per sample for leakage-free splits (one group per scene and track).

        Samples whose track is unknown (PNG folders) get a group of their own.

        Returns
        -------
        numpy.ndarray
            int64 ``(n,)``.
        """
        n = len(self)
        known = self.meta["track_id"] >= 0
        keys = np.stack([self.meta["scene"].astype(np.int64), self.meta["track_id"]], axis=1)
        groups = np.arange(n, dtype=np.int64) + (1 << 40)
        if known.any():
            _, inv = np.unique(keys[known], axis=0, return_inverse=True)
            groups[known] = inv.reshape(-1)
        return groups

    @staticmethod
    def concat(datasets: list[PatchDataset]) -> PatchDataset:
        """Merge datasets; scene indices are renumbered and provenances listed under ``parts``."""
        if not datasets:
            raise InputError("nothing to concatenate: no datasets given")
        versions = sorted({d.patch_version for d in datasets})
        if len(versions) > 1:
            raise InputError(
                f"cannot merge datasets of different patch geometries (patch versions "
                f"{versions}): a model is trained on one; collect them all with the same "
                f"validation.patch_frame")
        if len(datasets) == 1:
            return datasets[0]
        metas, scenes, parts = [], [], []
        for ds in datasets:
            m = ds.meta.copy()
            ds_scenes = list(ds.provenance.get("scenes", []))
            m["scene"] = np.where(m["scene"] >= 0, m["scene"] + len(scenes), -1)
            scenes += ds_scenes
            metas.append(m)
            parts.append({k: v for k, v in ds.provenance.items() if k != "scenes"})
        prov = {
            "format": DATASET_FORMAT,
            "version": DATASET_VERSION,
            "created": _now_iso(),
            "source": "concat",
            "scenes": scenes,
            "parts": parts,
            "patch_version": versions[0],
        }
        return PatchDataset(
            np.concatenate([d.patches for d in datasets]),
            np.concatenate([d.labels for d in datasets]),
            np.concatenate(metas),
            prov,
        )

    def summary(self) -> str:
        """One line: counts and scenes."""
        return (
            f"{len(self)} patches ({self.n_positive} positive, {self.n_negative} negative) "
            f"from {len(self.provenance.get('scenes', [])) or 'no'} scene(s)"
        )


def _now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()


def save_dataset(ds: PatchDataset, path: str | Path) -> Path:
    """Write a dataset as a compressed ``.npz`` (format in the module docstring).

    Parameters
    ----------
    ds : PatchDataset
        The dataset.
    path : str or pathlib.Path
        Output file; ``.npz`` is appended by numpy when missing, so pass it explicitly.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    prov = dict(ds.provenance)
    prov.setdefault("format", DATASET_FORMAT)
    prov.setdefault("version", DATASET_VERSION)
    prov["content_sha256"] = ds.content_hash()
    prov["n"] = len(ds)
    prov["n_positive"] = ds.n_positive
    np.savez_compressed(
        path,
        patches=ds.patches,
        labels=ds.labels,
        meta=ds.meta,
        provenance=np.array(json.dumps(prov, sort_keys=True)),
    )
    logger.info("wrote %s: %s", path, ds.summary())
    return path


def load_dataset(path: str | Path) -> PatchDataset:
    """Read a dataset written by :func:`save_dataset`, or a PNG folder (a directory).

    Raises
    ------
    FormatError
        If the file is missing, not an ``.npz`` or lacks / misshapes a required array.
    """
    path = Path(path)
    if path.is_dir():
        return dataset_from_png_folder(path)
    if not path.exists():
        raise FormatError(f"dataset {path} does not exist (make one with `aemot patches`)")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("patches", "labels") if k not in z.files]
            if missing:
                raise FormatError(
                    f"dataset {path} lacks array(s) {missing}; it is not an AEMOT patch dataset "
                    "(make one with `aemot patches`)"
                )
            patches, labels = z["patches"], z["labels"]
            meta = z["meta"] if "meta" in z.files else empty_meta(labels.shape[0])
            prov = json.loads(str(z["provenance"])) if "provenance" in z.files else {}
    except FormatError:
        raise
    except Exception as e:  # zipfile.BadZipFile, ValueError, OSError, json errors
        raise FormatError(f"dataset {path} cannot be read as an .npz file: {e}") from e
    try:
        return PatchDataset(patches, labels, meta, prov)
    except InputError as e:
        raise FormatError(f"dataset {path}: {e}") from e


def _decode_png(path: Path) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            im = im.convert("L")
            a = np.asarray(im, dtype=np.float32)
    except (UnidentifiedImageError, OSError) as e:
        raise FormatError(f"{path}: not a readable image: {e}") from e
    if a.shape != (PATCH_SIZE, PATCH_SIZE):
        raise FormatError(
            f"{path}: image is {a.shape[1]}x{a.shape[0]} pixels; patch images must be 28x28 "
            "(row = y, centred on the track)"
        )
    return np.clip((a - 128.0) / 127.0, -1.0, 1.0)


def dataset_from_png_folder(root: str | Path, patch_version: int = 1) -> PatchDataset:
    """Build a dataset from hand-labelled 28×28 PNG images.

    Parameters
    ----------
    root : str or pathlib.Path
        Folder with a positive sub-folder (``true``, ``pos``, ``positive`` or ``1``) and a
        negative one (``false``, ``neg``, ``negative`` or ``0``); ``*.png`` files in each,
        read in sorted name order.
    patch_version : int
        The patch geometry of the images (default 1: sensor frame, as the original AEMOT
        training images and :func:`export_png_folder` of a version-1 dataset; pass 2 for
        images exported from a track-frame dataset).

    Returns
    -------
    PatchDataset
        Patches decoded as ``z = (v - 128) / 127`` (already normalised; normalisation is
        idempotent on them), labels from the sub-folder, provenance listing the file names.

    Raises
    ------
    FormatError
        If a sub-folder is missing, has no images, or an image is not 28×28.
    """
    root = Path(root)
    if not root.is_dir():
        raise FormatError(f"{root} is not a folder of labelled patch images")
    subdirs = {p.name.lower(): p for p in root.iterdir() if p.is_dir()}
    pos = next((subdirs[d] for d in _POS_DIRS if d in subdirs), None)
    neg = next((subdirs[d] for d in _NEG_DIRS if d in subdirs), None)
    if pos is None or neg is None:
        raise FormatError(
            f"{root}: expected sub-folders 'true/' (object patches) and 'false/' (not-object "
            f"patches) holding 28x28 PNGs; found {sorted(subdirs) or 'none'}"
        )
    patches, labels, files = [], [], []
    for folder, label in ((pos, 1), (neg, 0)):
        paths = sorted(folder.glob("*.png")) + sorted(folder.glob("*.PNG"))
        if not paths:
            raise FormatError(f"{folder}: no .png images")
        for p in paths:
            patches.append(_decode_png(p))
            labels.append(label)
            files.append(str(p.relative_to(root)))
    prov = {
        "format": DATASET_FORMAT,
        "version": DATASET_VERSION,
        "created": _now_iso(),
        "source": "png-folder",
        "root": str(root.resolve()),
        "files": files,
        "png_encoding": "z = clip((v - 128) / 127, -1, 1)",
        "scenes": [],
        "patch_version": int(patch_version),
    }
    ds = PatchDataset(np.stack(patches), np.array(labels), empty_meta(len(labels)), prov)
    logger.info("read %s: %s", root, ds.summary())
    return ds


def export_png_folder(ds: PatchDataset, root: str | Path) -> int:
    """Write a dataset as ``ROOT/true/*.png`` and ``ROOT/false/*.png`` for inspection or relabelling.

    Each patch is normalised (:func:`normalize_patches`) and encoded as
    ``v = 128 + round(127 z)``. File names are ``{index:06d}_s{scene}_t{track}_q{seq}.png``.

    Returns
    -------
    int
        Number of images written.
    """
    from PIL import Image

    root = Path(root)
    (root / "true").mkdir(parents=True, exist_ok=True)
    (root / "false").mkdir(parents=True, exist_ok=True)
    z = normalize_patches(ds.patches).reshape(-1, PATCH_SIZE, PATCH_SIZE)
    v = (128.0 + np.floor(127.0 * z + 0.5)).astype(np.uint8)
    for i in range(len(ds)):
        m = ds.meta[i]
        name = f"{i:06d}_s{int(m['scene'])}_t{int(m['track_id'])}_q{int(m['seq'])}.png"
        sub = "true" if ds.labels[i] else "false"
        Image.fromarray(v[i], mode="L").save(root / sub / name)
    return len(ds)


@dataclass(frozen=True)
class LabelRule:
    """Parameters of the labelling rule (see the module docstring).

    Attributes
    ----------
    pos_purity : float
        Minimum fraction of window events from the majority object for a positive.
    neg_purity : float
        Minimum fraction of background events for a negative.
    min_events : int
        Minimum labelled events in the window; fewer -> discarded.
    """

    pos_purity: float = 0.7
    neg_purity: float = 0.7
    min_events: int = 10

    def __post_init__(self) -> None:
        if not (0.5 < self.pos_purity <= 1.0 and 0.5 < self.neg_purity <= 1.0):
            raise InputError("pos_purity and neg_purity must be in (0.5, 1]")
        if self.min_events < 1:
            raise InputError("min_events must be >= 1")


def label_windows(
    req_track: np.ndarray,
    req_event_index: np.ndarray,
    ev_index: np.ndarray,
    ev_track: np.ndarray,
    ev_label: np.ndarray,
    rule: LabelRule = LabelRule(),
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Label patch requests by the event labels their track absorbed since its previous request.

    Parameters
    ----------
    req_track, req_event_index : numpy.ndarray
        int64 ``(m,)``: track id and global event index of each request.
    ev_index, ev_track, ev_label : numpy.ndarray
        int64 ``(k,)``: global index, track id (> 0) and ground-truth label (0 = background,
        > 0 object id, negative = :data:`DONT_CARE`: counted in the window, for neither class)
        of every event uniquely associated to a track, in any order.
    rule : LabelRule
        Purity thresholds.

    Returns
    -------
    label : numpy.ndarray
        int8 ``(m,)``: 1 positive, 0 negative, -1 discarded (ambiguous or too few events).
    object_id : numpy.ndarray
        int64 ``(m,)``: majority object id in the window (0 if none).
    purity : numpy.ndarray
        float32 ``(m,)``: fraction of window events supporting the assigned class (for
        discarded samples, the larger of the two fractions); NaN for an empty window.
    n_window : numpy.ndarray
        int32 ``(m,)``: labelled events in the window.
    """
    m = req_track.shape[0]
    label = np.full(m, -1, dtype=np.int8)
    object_id = np.zeros(m, dtype=np.int64)
    purity = np.full(m, np.nan, dtype=np.float32)
    n_window = np.zeros(m, dtype=np.int32)
    if m == 0:
        return label, object_id, purity, n_window
    ev_label = np.where(ev_label >= 0, ev_label, DONT_CARE).astype(np.int64)
    # Sort events by (track, index) once; each track's events are then a contiguous run.
    order = np.lexsort((ev_index, ev_track))
    et, ei, el = ev_track[order], ev_index[order], ev_label[order]
    tracks, starts = np.unique(et, return_index=True)
    ends = np.append(starts[1:], et.shape[0])
    run = {int(t): (int(s), int(e)) for t, s, e in zip(tracks, starts, ends)}
    req_order = np.lexsort((req_event_index, req_track))
    prev_track, prev_index = None, -1
    for j in req_order:
        t, idx = int(req_track[j]), int(req_event_index[j])
        if t != prev_track:
            prev_track, prev_index = t, -1
        s, e = run.get(t, (0, 0))
        lo = s + int(np.searchsorted(ei[s:e], prev_index, side="right"))
        hi = s + int(np.searchsorted(ei[s:e], idx, side="right"))
        prev_index = idx
        labels_w = el[lo:hi]
        n = labels_w.shape[0]
        n_window[j] = n
        if n == 0:
            continue
        n_bg = int(np.count_nonzero(labels_w == 0))
        obj = labels_w[labels_w > 0]
        n_obj = 0
        if obj.shape[0]:
            ids, counts = np.unique(obj, return_counts=True)
            best = int(np.argmax(counts))  # ties -> smallest id (deterministic)
            object_id[j], n_obj = int(ids[best]), int(counts[best])
        f_obj, f_bg = n_obj / n, n_bg / n
        purity[j] = max(f_obj, f_bg)
        if n < rule.min_events:
            continue
        if f_obj >= rule.pos_purity:
            label[j] = 1
        elif f_bg >= rule.neg_purity:
            label[j] = 0
    return label, object_id, purity, n_window
