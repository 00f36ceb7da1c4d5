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
4. calibrate (``calibrate``, on by default): fit a class-balanced Platt scaling
   ``logit' = a logit + b`` (``a > 0``) on the validation patches (:func:`fit_platt`) and fold
   it into the output layer, so the model's probability is calibrated for equal class priors
   and ``logit(p)`` is the per-patch log-likelihood ratio (object vs not) that the evidence
   promotion adds up;
5. choose the decision threshold on the validation set (``threshold_rule``; by default
   ``"neutral"`` = 0.5 for a calibrated model, the point of no evidence either way; or
   ``"f0.5"``, class-balanced F-beta with beta = 0.5, see :func:`choose_threshold`);
6. report accuracy (at the threshold and at 0.5), ROC-AUC, precision and recall and the
   calibration (:func:`reliability`) on the test set, which played no part in 3-5;
7. build the ONNX model with the metrics and the provenance in its ``metadata_props``
   (including ``patch_version``, the patch geometry of the dataset).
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
THRESHOLD_RULES = ("neutral", "f0.5", "youden", "accuracy", "precision90")

#: The default rule (``aemot train-classifier``, the shipped default model): 0.5, which for a
#: calibrated model (the default) is the probability carrying no evidence.
DEFAULT_THRESHOLD_RULE = "neutral"

#: Name of the calibration written to the metadata (``calibration``).
CALIBRATION = "platt-balanced"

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
        ``"neutral"`` (the default: 0.5, the probability of no evidence for a calibrated
        model), ``"f0.5"`` (maximise the class-balanced F-beta score with beta = 0.5 on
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
        Track-frame patches (version 2) are already turned to the track's axis and polarity,
        so for them only the symmetries that keep that frame are used: the identity and the
        mirror across the major axis (rows), ``augment_codes``.
    calibrate : bool
        Fit and fold a class-balanced Platt scaling on the validation split (step 4).
    sensor_noise : float
        Each epoch, show this share of the training patches with sensor-like perturbations
        (:func:`perturb_patches`: some of their pixels dropped, a few noise events added),
        so the model does not learn one simulator's event statistics; 0 disables.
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
    calibrate: bool = True
    sensor_noise: float = 0.0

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


#: Index map of a patch axis that reverses offsets around the centre (index 14): d -> -d.
_REV = (28 - np.arange(28)) % 28


def _per_code(z: np.ndarray, codes: np.ndarray, transform) -> np.ndarray:
    """Apply ``transform(patches (k, 28, 28), code) -> (k, 28, 28)`` to the patches of each
    code; ``z`` float32 ``(n, 784)`` is not modified; returns float32 ``(n, 784)``."""
    a = z.reshape(-1, 28, 28)
    out = np.empty_like(a)
    for code in np.unique(codes):
        sel = np.flatnonzero(codes == code)
        out[sel] = transform(a[sel], int(code))
    return out.reshape(-1, 784)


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
    def one(b: np.ndarray, code: int) -> np.ndarray:
        if code & 4:
            b = b.transpose(0, 2, 1)
        for _ in range(code & 3):  # quarter turn: (r, c) -> (c, -r)
            b = b.transpose(0, 2, 1)[:, :, _REV]
        return -b if code & 8 else b

    return _per_code(z, codes, one)


def augment_track_frame(z: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """Apply one of the 4 symmetries of the track frame (patch version 2) to each patch.

    A version-2 patch has the track's major axis along the columns and the ON side of its
    polarity offset towards +columns; the sign of the minor axis is arbitrary. The symmetries
    that keep that frame: mirroring the rows (minor axis), and mirroring the columns together
    with flipping the polarity (the ON side stays on the right).

    Parameters
    ----------
    z : numpy.ndarray
        float32 ``(n, 784)`` normalised patches (centre at [14, 14]).
    codes : numpy.ndarray
        int ``(n,)`` in [0, 4): bit 0 = mirror the rows, bit 1 = mirror the columns and flip the
        polarity. Code 0 is the identity.

    Returns
    -------
    numpy.ndarray
        float32 ``(n, 784)``.
    """
    def one(b: np.ndarray, code: int) -> np.ndarray:
        if code & 1:
            b = b[:, _REV, :]
        return -b[:, :, _REV] if code & 2 else b

    return _per_code(z, codes, one)


def perturb_patches(z: np.ndarray, rng: np.random.Generator, share: float) -> np.ndarray:
    """Sensor-like perturbations of normalised patches (training augmentation).

    A random ``share`` of the patches gets: every non-zero pixel dropped with a probability
    drawn per patch from U(0, 0.3) (fewer events: a dimmer object, another contrast
    threshold), then Poisson(3) noise pixels of random sign and magnitude U(0.1, 0.5) at
    uniform positions (shot noise, hot pixels), then the normalisation again (max |z| = 1).

    Parameters
    ----------
    z : numpy.ndarray
        float32 ``(n, 784)`` normalised patches (not modified).
    rng : numpy.random.Generator
        Source of randomness.
    share : float
        Share of the patches perturbed, in [0, 1].

    Returns
    -------
    numpy.ndarray
        float32 ``(n, 784)``, in [-1, 1].
    """
    out = z.copy()
    sel = np.flatnonzero(rng.random(z.shape[0]) < share)
    if sel.size == 0:
        return out
    b = out[sel]
    drop = rng.uniform(0.0, 0.3, (sel.size, 1))
    b[rng.random(b.shape) < drop] = 0.0
    n_noise = rng.poisson(3.0, sel.size)
    rows = np.repeat(np.arange(sel.size), n_noise)
    cols = rng.integers(0, b.shape[1], rows.size)
    b[rows, cols] += (rng.choice(np.array([-1.0, 1.0], np.float32), rows.size)
                      * rng.uniform(0.1, 0.5, rows.size)).astype(np.float32)
    m = np.abs(b).max(axis=1, keepdims=True)
    np.divide(b, m, out=b, where=m > 0)
    out[sel] = np.clip(b, -1.0, 1.0)
    return out


def augment_codes(patch_version: int) -> tuple[int, object]:
    """``(number of codes, augment function)`` for a patch geometry (see :class:`TrainSettings`)."""
    from aemot_core.outputs import PATCH_VERSION_TRACK

    if patch_version == PATCH_VERSION_TRACK:
        return 4, augment_track_frame
    return 16, augment_patches


def fit_platt(y: np.ndarray, p: np.ndarray, iterations: int = 50,
              weight: np.ndarray | None = None) -> tuple[float, float]:
    """Class-balanced Platt scaling: ``(a, b)`` with ``sigmoid(a logit(p) + b)`` calibrated.

    Maximises the class-balanced log-likelihood (both classes weigh the same in total, so the
    result is calibrated for equal priors: ``logit`` of it is the log-likelihood ratio) by
    Newton's method on the two parameters.

    Parameters
    ----------
    y : numpy.ndarray
        0/1 labels, both classes present.
    p : numpy.ndarray
        The network's probabilities (clipped to [1e-7, 1 - 1e-7]).
    iterations : int
        Newton steps at most.
    weight : numpy.ndarray, optional
        Relative sample weights within a class (:func:`_class_weights`).

    Returns
    -------
    (float, float)
        ``a`` (> 0: calibration keeps the order of the scores) and ``b``.

    Raises
    ------
    InputError
        One class missing, or the fit gives ``a <= 0`` (scores that do not separate the
        classes cannot be calibrated into evidence).
    """
    y = np.asarray(y, dtype=np.float64)
    if y.min() == y.max():
        raise InputError("calibration needs validation patches of both classes")
    pc = np.clip(np.asarray(p, dtype=np.float64), 1e-7, 1 - 1e-7)
    x = np.log(pc / (1 - pc))
    w = _class_weights(y.astype(np.int64), weight)
    a, b = 1.0, 0.0
    for _ in range(iterations):
        q = 1 / (1 + np.exp(-(a * x + b)))
        g = w * (q - y)
        h = w * q * (1 - q)
        grad = np.array([(g * x).sum(), g.sum()])
        hess = np.array([[(h * x * x).sum(), (h * x).sum()], [(h * x).sum(), h.sum()]])
        hess += 1e-9 * np.eye(2) * max(hess.trace(), 1.0)
        step = np.linalg.solve(hess, grad)
        a, b = a - step[0], b - step[1]
        if np.abs(step).max() < 1e-9:
            break
    if not (a > 0 and np.isfinite(a) and np.isfinite(b)):
        raise InputError(f"calibration failed (a = {a:.3g}): the validation scores do not "
                         f"separate the classes")
    return float(a), float(b)


def reliability(y: np.ndarray, p: np.ndarray, bins: int = 10) -> dict:
    """Class-balanced reliability of probabilities ``p`` for labels ``y``.

    Per equal-width bin of ``p``: the mean ``p`` and the balanced frequency of objects
    ``f = (n1 / N1) / (n1 / N1 + n0 / N0)`` (what ``p`` should be for a model calibrated for
    equal priors); ``ece`` is the mean ``|p - f|`` weighted by the bin's balanced mass.

    Returns
    -------
    dict
        ``bins``: list of ``[p_lo, p_hi, mean_p, balanced_frequency, n]``; ``ece``.
    """
    y = np.asarray(y).astype(np.int64)
    p = np.asarray(p, dtype=np.float64)
    n1, n0 = max(int((y == 1).sum()), 1), max(int((y == 0).sum()), 1)
    edges = np.linspace(0, 1, bins + 1)
    idx = np.clip(np.searchsorted(edges, p, side="right") - 1, 0, bins - 1)
    rows, ece, mass_total = [], 0.0, 0.0
    for k in range(bins):
        sel = idx == k
        if not sel.any():
            continue
        r1, r0 = (y[sel] == 1).sum() / n1, (y[sel] == 0).sum() / n0
        f = r1 / (r1 + r0)
        mp = float(p[sel].mean())
        mass = 0.5 * (r1 + r0)
        ece += mass * abs(mp - f)
        mass_total += mass
        rows.append([round(edges[k], 2), round(edges[k + 1], 2), round(mp, 4), round(float(f), 4),
                     int(sel.sum())])
    return {"bins": rows, "ece": round(ece / max(mass_total, 1e-12), 4)}


def choose_threshold(y: np.ndarray, p: np.ndarray, rule: str) -> float:
    """Decision threshold on probabilities ``p`` for labels ``y`` by ``rule``.

    Called on the model's own held-out validation patches (never on tracking results), so the
    threshold is a property of the model and its training data, not of an evaluation scene.

    Rules (``prob >= threshold`` is a positive; TPR / FPR = per-class rates on ``y``):

    ``"neutral"`` (default)
        0.5: for a model calibrated for equal priors (:func:`fit_platt`) the probability at
        which a patch is evidence for neither class; the evidence promotion then adds
        ``logit(p)`` per verdict.
    ``"f0.5"``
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
    if rule == "neutral" or y.min() == y.max():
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


def _class_weights(y: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
    """Per-sample weights making both classes weigh the same in total (mean weight 1).

    ``base`` (optional, > 0) are relative weights within a class (e.g. a scarce source weighed
    up); the classes are balanced on their sums.
    """
    n = y.shape[0]
    b = np.ones(n) if base is None else np.asarray(base, dtype=np.float64)
    s_pos = max(float(b[y == 1].sum()), 1e-12)
    s_neg = max(float(b[y == 0].sum()), 1e-12)
    return b * np.where(y == 1, n / (2.0 * s_pos), n / (2.0 * s_neg))


def _snapshot(est) -> tuple[list[np.ndarray], list[np.ndarray]]:
    return [c.copy() for c in est.coefs_], [b.copy() for b in est.intercepts_]


def train_classifier(
    ds: PatchDataset,
    settings: TrainSettings = TrainSettings(),
    *,
    extra_metadata: dict | None = None,
    sample_weight: np.ndarray | None = None,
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
    sample_weight : numpy.ndarray, optional
        float ``(n,)`` > 0: relative weight of each sample within its class (e.g. scarce real
        recordings weighed up), in training, epoch selection and calibration; the classes are
        still balanced. Test metrics are unweighted.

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
    if sample_weight is not None:
        sample_weight = np.asarray(sample_weight, dtype=np.float64)
        if sample_weight.shape != y_all.shape or not (sample_weight > 0).all():
            raise InputError(f"sample_weight must hold {y_all.shape[0]} positive weights")
    base_tr = None if sample_weight is None else sample_weight[train_idx]
    base_va = None if sample_weight is None else sample_weight[val_idx]
    w_tr, w_va = _class_weights(y_tr, base_tr), _class_weights(y_va, base_va)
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
        n_codes, augment = augment_codes(ds.patch_version)
        for epoch in range(settings.max_epochs):
            x_ep = (augment(x_tr, aug_rng.integers(0, n_codes, x_tr.shape[0]))
                    if settings.augment else x_tr)
            if settings.sensor_noise > 0:
                x_ep = perturb_patches(x_ep, aug_rng, settings.sensor_noise)
            est.partial_fit(x_ep, y_tr, sample_weight=w_tr, classes=np.array([0, 1]))
            loss = _log_loss(y_va, est.predict_proba(x_va)[:, 1], w_va)
            history.append(round(loss, 5))
            if loss < best_loss - 1e-5:
                best_loss, best_epoch, best = loss, epoch, _snapshot(est)
            elif epoch - best_epoch >= settings.patience:
                break
        est.coefs_, est.intercepts_ = best  # type: ignore[misc]
        p_va = est.predict_proba(x_va)[:, 1]
        calibration = None
        if settings.calibrate:
            raw_test = reliability(y_te, est.predict_proba(x_te)[:, 1])
            a, b = fit_platt(y_va, p_va, weight=base_va)
            # fold into the output unit: sigmoid(a (h W + c) + b) = sigmoid(h (a W) + (a c + b))
            est.coefs_[-1] = est.coefs_[-1] * a
            est.intercepts_[-1] = est.intercepts_[-1] * a + b
            p_va = est.predict_proba(x_va)[:, 1]
            calibration = {"method": CALIBRATION, "a": a, "b": b,
                           "fitted_on": "validation split, classes weighted equally",
                           "test_before": raw_test}
        p_te = est.predict_proba(x_te)[:, 1]
    threshold = choose_threshold(y_va, p_va, settings.threshold_rule)
    test = binary_metrics(y_te, p_te, threshold)
    if calibration is not None:
        calibration["test_after"] = reliability(y_te, p_te)
    seconds = time.perf_counter() - t0
    metrics = {
        "threshold": threshold,
        "threshold_rule": settings.threshold_rule,
        "calibration": calibration,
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
    out = {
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
        "patch_version": str(ds.patch_version),
        "architecture": "784-128-64-1 relu relu sigmoid",
        "trainer": f"sklearn.MLPClassifier adam (scikit-learn {sklearn.__version__})",
        "train_settings": json.dumps(s.__dict__, sort_keys=True),
        "epochs": str(m["epochs"]),
        "best_epoch": str(m["best_epoch"]),
        "aemot_version": __version__,
        "python": platform.python_version(),
    }
    cal = m.get("calibration")
    if cal is not None:
        out.update({"calibration": cal["method"], "calibration_a": f"{cal['a']:.6f}",
                    "calibration_b": f"{cal['b']:.6f}",
                    "calibration_ece_test": f"{cal['test_after']['ece']:.4f}"})
    return out


def _trim(obj: object, limit: int = 50) -> object:
    """Shorten long lists (e.g. thousands of PNG file names) for the JSON card."""
    if isinstance(obj, dict):
        return {k: _trim(v, limit) for k, v in obj.items()}
    if isinstance(obj, list):
        if len(obj) > limit:
            return [_trim(v, limit) for v in obj[:limit]] + [f"... {len(obj) - limit} more"]
        return [_trim(v, limit) for v in obj]
    return obj


def dedupe_configs(provenance: dict) -> dict:
    """A copy of a dataset provenance with one tracker configuration instead of one per scene.

    The configuration is large: every ``config`` entry, at any depth of ``parts`` (datasets
    merged from merged datasets), is removed and the first one found (depth first) is kept at
    the top level. ``provenance`` is not modified.
    """
    found: list[dict] = []

    def strip(node: dict) -> dict:
        node = dict(node)
        cfg = node.pop("config", None)
        if cfg is not None:
            found.append(cfg)
        if "parts" in node:
            node["parts"] = [strip(p) if isinstance(p, dict) else p for p in node["parts"]]
        return node

    out = strip(provenance)
    if found:
        out["config"] = found[0]
    return out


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
    prov = dedupe_configs(ds.provenance)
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
