"""Training of the patch classifier (scikit-learn MLP, exported to ONNX by our own builder).

The network is the paper's: 784 → 128 → 64 → 1, ReLU hidden units, a logistic output unit
(sigmoid), log-loss (= binary cross-entropy) and Adam. scikit-learn's
:class:`~sklearn.neural_network.MLPClassifier` implements exactly that for a binary target,
so no PyTorch is needed; its weights are copied into the ONNX graph of
:func:`aemot_core.classifier.model.build_mlp_onnx`.

Procedure (:func:`train_classifier`), all seeded:

1. split the samples into train / validation / test **by group** (one group per scene and
   track, :meth:`PatchDataset.groups`), separately for each class, so that patches of one
   track never sit on both sides of a split (they are strongly correlated);
2. weight the classes to balance them (the loss is per-class averaged);
3. run Adam epochs (``partial_fit``), keep the weights of the epoch with the lowest
   validation log-loss, stop after ``patience`` epochs without improvement;
   (optionally showing each patch under a random centre-preserving symmetry each epoch);
4. choose the decision threshold on the validation set (``threshold_rule``, by default
   ``"f0.5"``: class-balanced F-beta with beta = 0.5, see :func:`choose_threshold`);
5. report accuracy (at the threshold and at 0.5), ROC-AUC, precision and recall on the test
   set, which played no part in 3 or 4;
6. build the ONNX model with the metrics and the provenance in its ``metadata_props``.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import platform
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from aemot_core.classifier.dataset import PatchDataset
from aemot_core.classifier.model import build_mlp_onnx
from aemot_core.classifier.normalize import INPUT_LAYOUT, NORMALISATION, normalize_patches
from aemot_core.errors import InputError

logger = logging.getLogger(__name__)

#: Hidden layer sizes of the paper's network.
HIDDEN = (128, 64)

#: Threshold rules :func:`train_classifier` understands (see :func:`choose_threshold`).
THRESHOLD_RULES = ("f0.5", "youden", "accuracy", "precision90")

#: The default rule (``aemot train-classifier``, the shipped default model).
DEFAULT_THRESHOLD_RULE = "f0.5"

#: beta of the ``"f0.5"`` rule: precision weighs 1/beta = 2 times as much as recall.
F_BETA = 0.5


@dataclass(frozen=True)
class TrainSettings:
    """Training hyper-parameters (all recorded in the model metadata).

    Attributes
    ----------
    seed : int
        Seeds the split, the weight initialisation and the mini-batch order.
    test_fraction, val_fraction : float
        Fractions of each class (counted in samples, assigned by whole groups) held out for
        the test report and for epoch selection / threshold choice.
    max_epochs : int
        Upper bound on Adam epochs.
    patience : int
        Stop after this many epochs without a lower validation loss.
    batch_size : int
        Mini-batch size.
    learning_rate : float
        Adam step size.
    l2 : float
        L2 penalty (scikit-learn ``alpha``).
    threshold_rule : str
        ``"f0.5"`` (the default: maximise the class-balanced F-beta score with beta = 0.5 on
        validation, i.e. precision counts twice as much as recall), ``"youden"`` (maximise
        TPR - FPR on validation; the default before), ``"accuracy"`` (maximise balanced
        accuracy; the same as Youden), ``"precision90"`` (lowest threshold whose validation
        precision is >= 0.9), or a number in (0, 1) given as a string, used as is. See
        :func:`choose_threshold` for why the default favours precision.
    n_threads : int
        BLAS threads during training.
    augment : bool
        Each epoch, show every training patch under a random one of the 16 symmetries that
        keep the track centre ([14, 14]) fixed: 4 rotations x transpose x polarity sign
        (:func:`augment_patches`). Objects and clutter move in every direction and come in
        both contrasts, so the class does not change; validation and test are not augmented.
    """

    seed: int = 0
    test_fraction: float = 0.2
    val_fraction: float = 0.15
    max_epochs: int = 80
    patience: int = 10
    batch_size: int = 256
    learning_rate: float = 1e-3
    l2: float = 1e-4
    threshold_rule: str = DEFAULT_THRESHOLD_RULE
    n_threads: int = 1
    augment: bool = True

    def __post_init__(self) -> None:
        if not (0 < self.test_fraction < 0.5 and 0 < self.val_fraction < 0.5):
            raise InputError("test_fraction and val_fraction must be in (0, 0.5)")
        if self.max_epochs < 1 or self.patience < 1 or self.batch_size < 1:
            raise InputError("max_epochs, patience and batch_size must be >= 1")
        if self.threshold_rule not in THRESHOLD_RULES:
            try:
                thr = float(self.threshold_rule)
            except ValueError:
                thr = -1.0
            if not 0 < thr < 1:
                raise InputError(
                    f"threshold_rule must be one of {THRESHOLD_RULES} or a number in (0, 1), "
                    f"got {self.threshold_rule!r}"
                )


@dataclass
class TrainResult:
    """What :func:`train_classifier` returns.

    Attributes
    ----------
    model : onnx.ModelProto
        The exported model (metadata filled in).
    estimator : sklearn.neural_network.MLPClassifier
        The trained scikit-learn model (for the export round-trip check).
    metrics : dict
        Test-set metrics, the threshold, sizes, epochs and timing.
    split : dict
        ``{"train": idx, "val": idx, "test": idx}`` sample indices.
    """

    model: object
    estimator: object
    metrics: dict
    split: dict = field(default_factory=dict)


def group_split(
    labels: np.ndarray, groups: np.ndarray, fractions: tuple[float, ...], seed: int
) -> list[np.ndarray]:
    """Split sample indices into parts of roughly the given fractions, by whole groups.

    Each class is split on its own (a group belongs to the class of its majority label) so
    that every part keeps the class balance.

    Parameters
    ----------
    labels : numpy.ndarray
        int ``(n,)`` class labels.
    groups : numpy.ndarray
        int ``(n,)`` group ids.
    fractions : tuple of float
        Fractions of the held-out parts (e.g. test, validation); the rest is the last part.
    seed : int
        Seed of the group shuffle.

    Returns
    -------
    list of numpy.ndarray
        ``len(fractions) + 1`` sorted index arrays, disjoint, covering all samples.
    """
    rng = np.random.default_rng(seed)
    uniq, inv = np.unique(groups, return_inverse=True)
    inv = inv.reshape(-1)
    size = np.bincount(inv, minlength=uniq.shape[0])
    pos = np.bincount(inv, weights=labels.astype(float), minlength=uniq.shape[0])
    group_class = (pos * 2 >= size).astype(np.int64)
    part_of_group = np.full(uniq.shape[0], len(fractions), dtype=np.int64)
    for cls in (0, 1):
        g = np.flatnonzero(group_class == cls)
        g = g[rng.permutation(g.shape[0])]
        total = size[g].sum()
        cum = np.cumsum(size[g]) - size[g]  # samples before this group
        bounds = np.cumsum(fractions) * total
        for k in range(len(fractions) - 1, -1, -1):
            part_of_group[g[cum < bounds[k]]] = k
    part = part_of_group[inv]
    return [np.flatnonzero(part == k) for k in range(len(fractions) + 1)]


def augment_patches(z: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """Apply one of 16 centre-preserving symmetries to each normalised patch.

    Parameters
    ----------
    z : numpy.ndarray
        float32 ``(n, 784)`` normalised patches (row-major 28×28, centre at [14, 14]).
    codes : numpy.ndarray
        int ``(n,)`` in [0, 16): bits 0-1 = number of quarter turns, bit 2 = transpose,
        bit 3 = polarity sign flip. Code 0 is the identity.

    Returns
    -------
    numpy.ndarray
        float32 ``(n, 784)``.

    Notes
    -----
    The patch spans offsets -14..+13 around the centre, so a plain ``numpy.rot90`` would move
    the centre to [14, 13]; the index map ``i -> (28 - i) mod 28`` reverses offsets and keeps
    it, wrapping the single row/column at offset -14 (rarely non-zero) onto itself.
    """
    a = z.reshape(-1, 28, 28)
    out = np.empty_like(a)
    rev = (28 - np.arange(28)) % 28  # offset d -> -d around index 14
    for code in np.unique(codes):
        sel = np.flatnonzero(codes == code)
        b = a[sel]
        if code & 4:
            b = b.transpose(0, 2, 1)
        for _ in range(int(code) & 3):  # quarter turn: (r, c) -> (c, -r)
            b = b.transpose(0, 2, 1)[:, :, rev]
        if code & 8:
            b = -b
        out[sel] = b
    return out.reshape(-1, 784)


def choose_threshold(y: np.ndarray, p: np.ndarray, rule: str) -> float:
    """Decision threshold on probabilities ``p`` for labels ``y`` by ``rule``.

    Called on the model's own held-out validation patches (never on tracking results), so the
    threshold is a property of the model and its training data, not of an evaluation scene.

    Rules (``prob >= threshold`` is a positive; TPR / FPR = per-class rates on ``y``):

    ``"f0.5"`` (default)
        Maximise F_beta = (1 + beta²) P R / (beta² P + R) with beta = 0.5 (:data:`F_BETA`),
        where R = TPR and P is the **class-balanced** precision TPR / (TPR + FPR), i.e. the
        precision the classifier would have if both classes were equally frequent. Balanced, because the class mix of a patch dataset is an
        artefact of which scenes were collected and how long their tracks lived (a clutter-only
        scene adds only negatives), and training already weighs the classes equally
        (:func:`_class_weights`); the plain precision would move the threshold with that mix
        (``"precision90"`` is met by almost any threshold when 63 % of the patches are
        positive).
    ``"youden"`` / ``"accuracy"``
        Maximise TPR - FPR (= balanced accuracy - 1/2): recall and specificity weigh the same.
    ``"precision90"``
        Lowest threshold whose (plain) validation precision is >= 0.9.
    a number in (0, 1)
        Used as is.

    Why the default favours precision: the threshold is applied per patch, but the tracker
    decides per *track*, from a FIFO of the last ``validation.buffer_size`` (15) verdicts, one
    per 50 events: promote when all 15 are positive, delete a candidate when at most half are
    (``candidate_reject="majority"``). The per-patch operating point compounds, unevenly:

    * a false candidate is promoted only by 15 positives in a row. Independent errors at a
      per-patch false-positive rate f would give f**15 (≈ 1e-25 at f = 2 %), so the false
      tracks that do get promoted are the ones whose patches *persistently* look like an
      object (correlated errors, e.g. a bee-sized piece of foliage). Those sit in the upper
      tail of the negative score distribution, and only a higher per-patch threshold removes
      them: per-patch precision is what buys track precision;
    * a true track is not lost by a few negative verdicts: it is deleted only when at most 7
      of 15 are positive, which at a per-patch recall r ≈ 0.94 is practically impossible; it
      is promoted later instead. With independent verdicts the expected number of verdicts to
      the first run of 15 positives is (1 - r**15) / ((1 - r) r**15): 21 at r = 0.962 (the
      Youden point of the default model), 25 at r = 0.942 (its F0.5 point), 39 at r = 0.90,
      against the minimum of 15. Measured verdicts are correlated (the errors are on the first
      few requests of a track), so the delay is smaller; it is still a cost per track, paid as
      latency and as the recall of short-lived objects.

    So per-patch recall is cheaper than per-patch precision, but not free, and it gets
    expensive quickly as r falls (the r**15 term): beta = 0.5 weighs precision twice, a
    moderate and conventional choice; it is not tuned on any tracking result. The track-level
    FIFO cannot be simulated on the validation split itself: patches collected with oracle
    verdicts end negative tracks after at most 15 requests (median 2), so there are almost no
    negative tracks long enough to be promoted at any threshold.

    Parameters
    ----------
    y : numpy.ndarray
        0/1 labels.
    p : numpy.ndarray
        Predicted probabilities.
    rule : str
        See :attr:`TrainSettings.threshold_rule`.

    Returns
    -------
    float
        Threshold in (0, 1); ``prob >= threshold`` is a positive.
    """
    if rule not in THRESHOLD_RULES:
        return float(rule)
    if y.min() == y.max():
        return 0.5
    cand = np.unique(np.clip(p, 1e-6, 1 - 1e-6))
    # Midpoints between consecutive distinct scores, so the threshold generalises.
    cand = np.concatenate([[1e-6], (cand[1:] + cand[:-1]) / 2, [1 - 1e-6]]) if cand.size > 1 \
        else np.array([0.5])
    pred = p[None, :] >= cand[:, None]
    tp = (pred & (y == 1)).sum(axis=1)
    fp = (pred & (y == 0)).sum(axis=1)
    tpr = tp / max(int((y == 1).sum()), 1)
    fpr = fp / max(int((y == 0).sum()), 1)
    if rule in ("youden", "accuracy", "f0.5"):
        if rule == "f0.5":
            b2 = F_BETA * F_BETA
            bal_precision = np.where(tpr + fpr > 0, tpr / np.maximum(tpr + fpr, 1e-300), 0.0)
            denom = b2 * bal_precision + tpr
            score = np.where(denom > 0, (1 + b2) * bal_precision * tpr
                             / np.maximum(denom, 1e-300), 0.0)
        else:
            score = tpr - fpr
        best = np.flatnonzero(score >= score.max() - 1e-12)
        return float(cand[best[best.size // 2]])  # a maximiser, in the middle of the ties
    precision = np.where(tp + fp > 0, tp / np.maximum(tp + fp, 1), 0.0)
    ok = np.flatnonzero(precision >= 0.9)
    return float(cand[ok[0]]) if ok.size else float(cand[-1])


def binary_metrics(y: np.ndarray, p: np.ndarray, threshold: float) -> dict:
    """Accuracy, balanced accuracy, precision, recall at ``threshold`` and ROC-AUC."""
    from sklearn.metrics import roc_auc_score

    pred = p >= threshold
    tp = int((pred & (y == 1)).sum())
    fp = int((pred & (y == 0)).sum())
    fn = int((~pred & (y == 1)).sum())
    tn = int((~pred & (y == 0)).sum())
    n_pos, n_neg = tp + fn, tn + fp
    auc = float(roc_auc_score(y, p)) if 0 < n_pos < y.shape[0] else float("nan")
    return {
        "accuracy": (tp + tn) / max(y.shape[0], 1),
        "balanced_accuracy": 0.5 * (tp / max(n_pos, 1) + tn / max(n_neg, 1)),
        "precision": tp / max(tp + fp, 1),
        "recall": tp / max(n_pos, 1),
        "roc_auc": auc,
        "accuracy_at_0.5": float(((p >= 0.5) == (y == 1)).mean()) if y.shape[0] else float("nan"),
        "n": int(y.shape[0]),
        "n_positive": n_pos,
    }


def _log_loss(y: np.ndarray, p: np.ndarray, w: np.ndarray) -> float:
    p = np.clip(p.astype(np.float64), 1e-7, 1 - 1e-7)
    return float(-(w * (y * np.log(p) + (1 - y) * np.log(1 - p))).sum() / w.sum())


def _class_weights(y: np.ndarray) -> np.ndarray:
    """Per-sample weights making both classes weigh the same in total (mean weight 1)."""
    n = y.shape[0]
    n_pos = max(int(y.sum()), 1)
    n_neg = max(n - int(y.sum()), 1)
    return np.where(y == 1, n / (2.0 * n_pos), n / (2.0 * n_neg))


def _snapshot(est) -> tuple[list[np.ndarray], list[np.ndarray]]:
    return [c.copy() for c in est.coefs_], [b.copy() for b in est.intercepts_]


def train_classifier(
    ds: PatchDataset,
    settings: TrainSettings = TrainSettings(),
    *,
    extra_metadata: dict | None = None,
) -> TrainResult:
    """Train the paper's MLP on a patch dataset and export it to ONNX.

    Parameters
    ----------
    ds : PatchDataset
        Labelled raw patches (normalised here with the one shared normalisation).
    settings : TrainSettings
        Hyper-parameters and seed.
    extra_metadata : dict, optional
        More ``metadata_props`` entries (e.g. the command line).

    Returns
    -------
    TrainResult
        Model, estimator, test metrics, split.

    Raises
    ------
    InputError
        If a class has fewer than 10 samples or a split part ends up without both classes.
    """
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.neural_network import MLPClassifier
    from threadpoolctl import threadpool_limits

    y_all = ds.labels.astype(np.int64)
    if ds.n_positive < 10 or ds.n_negative < 10:
        raise InputError(
            f"need at least 10 positive and 10 negative patches to train, got "
            f"{ds.n_positive} and {ds.n_negative}"
        )
    t0 = time.perf_counter()
    x_all = normalize_patches(ds.patches)
    test_idx, val_idx, train_idx = group_split(
        y_all, ds.groups(), (settings.test_fraction, settings.val_fraction), settings.seed
    )
    for name, idx in (("train", train_idx), ("validation", val_idx), ("test", test_idx)):
        if np.unique(y_all[idx]).shape[0] < 2:
            raise InputError(
                f"the {name} split has only one class ({idx.shape[0]} samples); the dataset "
                "needs more tracks of each class"
            )
    x_tr, y_tr = x_all[train_idx], y_all[train_idx]
    x_va, y_va = x_all[val_idx], y_all[val_idx]
    x_te, y_te = x_all[test_idx], y_all[test_idx]
    w_tr, w_va = _class_weights(y_tr), _class_weights(y_va)
    est = MLPClassifier(
        hidden_layer_sizes=HIDDEN,
        activation="relu",
        solver="adam",
        alpha=settings.l2,
        batch_size=min(settings.batch_size, x_tr.shape[0]),
        learning_rate_init=settings.learning_rate,
        shuffle=True,
        random_state=settings.seed,
    )
    best_loss, best_epoch, best = np.inf, -1, None
    history = []
    with threadpool_limits(limits=settings.n_threads), warnings.catch_warnings():
        # partial_fit does exactly one epoch per call; "did not converge" is expected.
        warnings.simplefilter("ignore", ConvergenceWarning)
        aug_rng = np.random.default_rng([settings.seed, 1])
        for epoch in range(settings.max_epochs):
            x_ep = (augment_patches(x_tr, aug_rng.integers(0, 16, x_tr.shape[0]))
                    if settings.augment else x_tr)
            est.partial_fit(x_ep, y_tr, sample_weight=w_tr, classes=np.array([0, 1]))
            loss = _log_loss(y_va, est.predict_proba(x_va)[:, 1], w_va)
            history.append(round(loss, 5))
            if loss < best_loss - 1e-5:
                best_loss, best_epoch, best = loss, epoch, _snapshot(est)
            elif epoch - best_epoch >= settings.patience:
                break
        est.coefs_, est.intercepts_ = best  # type: ignore[misc]
        p_va = est.predict_proba(x_va)[:, 1]
        p_te = est.predict_proba(x_te)[:, 1]
    threshold = choose_threshold(y_va, p_va, settings.threshold_rule)
    test = binary_metrics(y_te, p_te, threshold)
    seconds = time.perf_counter() - t0
    metrics = {
        "threshold": threshold,
        "threshold_rule": settings.threshold_rule,
        "test": test,
        "validation": binary_metrics(y_va, p_va, threshold),
        "n_train": int(train_idx.shape[0]),
        "n_val": int(val_idx.shape[0]),
        "n_test": int(test_idx.shape[0]),
        "epochs": len(history),
        "best_epoch": best_epoch + 1,
        "val_loss_history": history,
        "train_seconds": round(seconds, 2),
    }
    meta = _metadata(ds, settings, metrics)
    meta.update({k: str(v) for k, v in (extra_metadata or {}).items()})
    layers = list(zip(est.coefs_, est.intercepts_))
    model = build_mlp_onnx(layers, meta)
    logger.info(
        "trained in %.1f s, %d epochs (best %d): test accuracy %.4f, ROC-AUC %.4f, "
        "threshold %.3f", seconds, len(history), best_epoch + 1, test["accuracy"],
        test["roc_auc"], threshold,
    )
    return TrainResult(
        model, est, metrics, {"train": train_idx, "val": val_idx, "test": test_idx}
    )


def _training_date() -> str:
    """UTC date of training, or ``SOURCE_DATE_EPOCH`` (reproducible builds) when set."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    when = (
        _dt.datetime.fromtimestamp(int(epoch), _dt.UTC)
        if epoch and epoch.isdigit()
        else _dt.datetime.now(_dt.UTC)
    )
    return when.replace(microsecond=0).isoformat()


def _metadata(ds: PatchDataset, s: TrainSettings, m: dict) -> dict[str, str]:
    import sklearn

    from aemot_core import __version__

    t = m["test"]
    scenes = [
        {k: sc.get(k) for k in ("name", "path", "seed", "preset", "sha256") if k in sc}
        for sc in ds.provenance.get("scenes", [])
    ]
    return {
        "threshold": f"{m['threshold']:.6f}",
        "threshold_rule": s.threshold_rule,
        "accuracy": f"{t['accuracy']:.6f}",
        "balanced_accuracy": f"{t['balanced_accuracy']:.6f}",
        "roc_auc": f"{t['roc_auc']:.6f}",
        "precision": f"{t['precision']:.6f}",
        "recall": f"{t['recall']:.6f}",
        "n_train": str(m["n_train"]),
        "n_val": str(m["n_val"]),
        "n_test": str(m["n_test"]),
        "n_positive": str(ds.n_positive),
        "n_negative": str(ds.n_negative),
        "dataset_sha256": ds.content_hash(),
        "dataset_scenes": json.dumps(scenes, sort_keys=True),
        "seed": str(s.seed),
        "date": _training_date(),
        "normalisation": NORMALISATION,
        "input_layout": INPUT_LAYOUT,
        "architecture": "784-128-64-1 relu relu sigmoid",
        "trainer": f"sklearn.MLPClassifier adam (scikit-learn {sklearn.__version__})",
        "train_settings": json.dumps(s.__dict__, sort_keys=True),
        "epochs": str(m["epochs"]),
        "best_epoch": str(m["best_epoch"]),
        "aemot_version": __version__,
        "python": platform.python_version(),
    }


def _trim(obj: object, limit: int = 50) -> object:
    """Shorten long lists (e.g. thousands of PNG file names) for the JSON card."""
    if isinstance(obj, dict):
        return {k: _trim(v, limit) for k, v in obj.items()}
    if isinstance(obj, list):
        if len(obj) > limit:
            return [_trim(v, limit) for v in obj[:limit]] + [f"... {len(obj) - limit} more"]
        return [_trim(v, limit) for v in obj]
    return obj


def write_model_card(model_path, result: TrainResult, ds: PatchDataset, metadata: dict):
    """Write ``MODEL.json`` next to a model: metadata, metrics and the dataset provenance.

    Parameters
    ----------
    model_path : str or pathlib.Path
        The ``.onnx`` file; the card gets the same name with ``.json``.
    result : TrainResult
        The training result (metrics).
    ds : PatchDataset
        The training dataset (its provenance is copied, long lists shortened).
    metadata : dict
        The model's ``metadata_props``.

    Returns
    -------
    pathlib.Path
        The card written.
    """
    from pathlib import Path

    model_path = Path(model_path)
    m = result.metrics
    prov = dict(ds.provenance)
    # The tracker configuration is large: keep one copy (the first), not one per scene.
    parts = [dict(p) for p in prov.get("parts", [])]
    configs = [prov.pop("config", None)] + [p.pop("config", None) for p in parts]
    config = next((c for c in configs if c is not None), None)
    if parts:
        prov["parts"] = parts
    if config is not None:
        prov["config"] = config
    card = {
        "model": model_path.name,
        "metadata": metadata,
        "metrics": {k: v for k, v in m.items() if k != "val_loss_history"},
        "val_loss_history": m["val_loss_history"],
        "dataset_provenance": _trim(prov),
    }
    card_path = model_path.with_suffix(".json")
    card_path.write_text(json.dumps(card, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return card_path
