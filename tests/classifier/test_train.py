"""Training: quality on separable synthetic data, reproducibility, leakage-free splits."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest
from onnx import numpy_helper

from aemot_core.classifier.dataset import PatchDataset, empty_meta
from aemot_core.classifier.train import (
    DEFAULT_THRESHOLD_RULE,
    THRESHOLD_RULES,
    TrainSettings,
    choose_threshold,
    group_split,
    train_classifier,
)
from aemot_core.errors import InputError


def test_learns_synthetic_patches(trained):
    t = trained.metrics["test"]
    assert t["accuracy"] >= 0.93
    assert t["roc_auc"] > 0.98
    assert trained.metrics["n_test"] > 100
    assert 1 <= trained.metrics["best_epoch"] <= trained.metrics["epochs"]


def test_architecture_is_the_papers(trained):
    shapes = [tuple(numpy_helper.to_array(t).shape) for t in trained.model.graph.initializer]
    assert shapes == [(784, 128), (128,), (128, 64), (64,), (64, 1), (1,)]
    ops = [n.op_type for n in trained.model.graph.node]
    assert ops == ["MatMul", "Add", "Relu", "MatMul", "Add", "Relu", "MatMul", "Add", "Sigmoid"]


def test_same_seed_same_weights_other_seed_differs(synthetic_dataset, monkeypatch):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
    sub = PatchDataset(synthetic_dataset.patches[:300], synthetic_dataset.labels[:300],
                       synthetic_dataset.meta[:300], {})
    a = train_classifier(sub, TrainSettings(seed=1, max_epochs=3))
    b = train_classifier(sub, TrainSettings(seed=1, max_epochs=3))
    c = train_classifier(sub, TrainSettings(seed=2, max_epochs=3))
    wa = [numpy_helper.to_array(t) for t in a.model.graph.initializer]
    wb = [numpy_helper.to_array(t) for t in b.model.graph.initializer]
    wc = [numpy_helper.to_array(t) for t in c.model.graph.initializer]
    assert all(np.array_equal(x, y) for x, y in zip(wa, wb))
    assert not np.array_equal(wa[0], wc[0])
    md = {p.key: p.value for p in a.model.metadata_props}
    assert md["date"].startswith("2023-11-14")
    onnx.checker.check_model(a.model)


def test_group_split_keeps_tracks_together_and_classes_balanced():
    rng = np.random.default_rng(0)
    groups = np.repeat(np.arange(100), rng.integers(1, 20, 100))
    labels = (groups % 3 == 0).astype(np.int8)
    parts = group_split(labels, groups, (0.2, 0.15), seed=4)
    assert sum(p.size for p in parts) == labels.size
    assert np.unique(np.concatenate(parts)).size == labels.size
    sets = [set(groups[p]) for p in parts]
    assert not (sets[0] & sets[1]) and not (sets[0] & sets[2]) and not (sets[1] & sets[2])
    for p, frac in zip(parts[:2], (0.2, 0.15)):
        for cls in (0, 1):
            share = (labels[p] == cls).sum() / (labels == cls).sum()
            assert abs(share - frac) < 0.12


def test_track_groups_from_meta_do_not_leak(synthetic_dataset):
    meta = empty_meta(len(synthetic_dataset))
    meta["scene"] = 0
    meta["track_id"] = np.arange(len(synthetic_dataset)) // 8
    ds = PatchDataset(synthetic_dataset.patches, synthetic_dataset.labels, meta, {})
    res = train_classifier(ds, TrainSettings(max_epochs=2))
    tr, te = set(meta["track_id"][res.split["train"]]), set(meta["track_id"][res.split["test"]])
    assert not tr & te


def test_threshold_rules():
    y = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    p = np.array([0.1, 0.2, 0.3, 0.6, 0.4, 0.7, 0.8, 0.9])
    thr = choose_threshold(y, p, "youden")
    assert 0.3 < thr <= 0.4 or 0.6 < thr <= 0.7
    thr90 = choose_threshold(y, p, "precision90")
    pred = p >= thr90
    assert (y[pred] == 1).all()
    assert choose_threshold(y, p, "0.25") == 0.25


def _overlapping_scores(n_pos=2000, n_neg=1000, seed=0):
    rng = np.random.default_rng(seed)
    y = np.r_[np.ones(n_pos, np.int64), np.zeros(n_neg, np.int64)]
    logit = np.r_[rng.normal(1.0, 1.0, n_pos), rng.normal(-1.0, 1.0, n_neg)]
    return y, 1 / (1 + np.exp(-logit))


def test_neutral_rule_is_the_default_of_a_calibrated_model():
    """A calibrated model (the default) decides at 0.5, the probability of no evidence."""
    assert DEFAULT_THRESHOLD_RULE == "neutral" == TrainSettings().threshold_rule
    assert TrainSettings().calibrate
    y, p = _overlapping_scores()
    assert choose_threshold(y, p, "neutral") == 0.5


def test_f05_rule_favours_precision():
    assert {"f0.5", "youden", "accuracy", "precision90"} <= set(THRESHOLD_RULES)
    y, p = _overlapping_scores()
    thr_f, thr_y = choose_threshold(y, p, "f0.5"), choose_threshold(y, p, "youden")
    # Equal-variance classes at logit +-1: Youden's point is near logit 0, F0.5 above it.
    assert abs(np.log(thr_y / (1 - thr_y))) < 0.4
    assert thr_f > thr_y + 0.1
    fpr = lambda t: (p[y == 0] >= t).mean()
    tpr = lambda t: (p[y == 1] >= t).mean()
    assert fpr(thr_f) < fpr(thr_y) and tpr(thr_f) < tpr(thr_y)
    # The chosen point maximises the class-balanced F0.5 over a grid (up to the grid step).
    def f05(t):
        prec = tpr(t) / (tpr(t) + fpr(t))
        return 1.25 * prec * tpr(t) / (0.25 * prec + tpr(t))
    assert f05(thr_f) >= max(f05(t) for t in np.linspace(0.01, 0.9, 90)) - 1e-3


def test_f05_rule_does_not_depend_on_the_class_mix():
    """Balanced precision: repeating every negative 5 times leaves the f0.5 threshold alone
    (plain precision, as in 'precision90', would move it)."""
    y, p = _overlapping_scores()
    neg = y == 0
    y5 = np.r_[y, np.repeat(y[neg], 4)]
    p5 = np.r_[p, np.repeat(p[neg], 4)]
    assert choose_threshold(y5, p5, "f0.5") == pytest.approx(choose_threshold(y, p, "f0.5"))
    assert choose_threshold(y5, p5, "precision90") != choose_threshold(y, p, "precision90")


def test_refuses_tiny_or_one_class_data():
    p = np.zeros((30, 28, 28), np.float32)
    with pytest.raises(InputError, match="at least 10"):
        train_classifier(PatchDataset(p, np.zeros(30), empty_meta(30), {}))
    with pytest.raises(InputError, match="threshold_rule"):
        TrainSettings(threshold_rule="best")


def test_model_card_keeps_one_tracker_configuration():
    from aemot_core.classifier.train import dedupe_configs

    prov = {"source": "concat", "parts": [
        {"source": "concat", "parts": [{"name": "a", "config": {"k": 1}},
                                       {"name": "b", "config": {"k": 2}}]},
        {"name": "c", "config": {"k": 3}}]}
    out = dedupe_configs(prov)
    assert out["config"] == {"k": 1}
    assert "config" not in json.dumps(out["parts"])
    assert [p["name"] for p in out["parts"][0]["parts"]] == ["a", "b"]
    assert prov["parts"][1]["config"] == {"k": 3}      # the input is left alone
