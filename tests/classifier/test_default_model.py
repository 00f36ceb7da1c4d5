"""The default model shipped in the package: loads, is documented, and works on held-out patches."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from aemot_core.classifier import NORMALISATION, PatchClassifier, default_model_path
from aemot_core.classifier.build_default import TRAINING_SCENES
from aemot_core.classifier.dataset import load_dataset
from aemot_core.classifier.train import DEFAULT_THRESHOLD_RULE, binary_metrics

DATA = Path(__file__).parent / "data" / "swarm_s1_sample.npz"


def test_default_model_loads_with_provenance():
    clf = PatchClassifier()
    assert clf.path == default_model_path() and clf.path.stat().st_size < 600_000
    md = clf.metadata
    assert md["normalisation"] == NORMALISATION and 0 < clf.threshold < 1
    assert float(md["roc_auc"]) > 0.95
    seeds = {s["seed"] for s in json.loads(md["dataset_scenes"])}
    assert seeds == {seed for _, seed, _ in TRAINING_SCENES}
    card = json.loads(default_model_path().with_suffix(".json").read_text())
    assert card["metadata"]["dataset_sha256"] == md["dataset_sha256"]


def test_default_model_threshold_rule_is_recorded():
    """The shipped threshold comes from the precision-favouring 'f0.5' rule on the model's own
    validation split (train.choose_threshold); the metadata, the settings and the card agree."""
    clf = PatchClassifier()
    md = clf.metadata
    assert clf.threshold_rule == md["threshold_rule"] == DEFAULT_THRESHOLD_RULE == "f0.5"
    assert json.loads(md["train_settings"])["threshold_rule"] == "f0.5"
    card = json.loads(default_model_path().with_suffix(".json").read_text())
    assert card["metrics"]["threshold_rule"] == "f0.5"
    assert card["metrics"]["threshold"] == pytest.approx(clf.threshold, abs=1e-6)
    # Above the Youden point of the same network (0.456), i.e. on the precision side.
    assert 0.6 < clf.threshold < 0.9
    assert card["metrics"]["validation"]["precision"] > 0.99
    assert card["metrics"]["validation"]["recall"] > 0.9


def test_default_model_on_held_out_simulator_patches():
    # 150 + 150 tracker patches from swarm seed 1, a scene the model never saw.
    ds = load_dataset(DATA)
    assert ds.n_positive == 150 and ds.n_negative == 150
    assert 9001 > max(s["seed"] for s in ds.provenance["scenes"])
    clf = PatchClassifier()
    m = binary_metrics(ds.labels, clf.predict(ds.patches), clf.threshold)
    assert m["roc_auc"] > 0.97
    assert m["balanced_accuracy"] > 0.9
    assert clf.predict(np.zeros((1, 28, 28), np.float32))[0] == 0.0
