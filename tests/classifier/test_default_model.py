"""The models shipped in the package: they load, are documented, and work on held-out patches."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from aemot_core.classifier import NORMALISATION, PatchClassifier, default_model_path
from aemot_core.classifier.build_default import (
    REAL_TRAINING,
    THRESHOLD_SCENES,
    TRAINING_SCENES,
)
from aemot_core.classifier.dataset import load_dataset
from aemot_core.classifier.train import DEFAULT_THRESHOLD_RULE, binary_metrics, reliability

DATA = Path(__file__).parent / "data"
#: quality.py / README evaluation seeds (benchmarks/quality.py SEEDS, the unseen swarm seed)
EVALUATION_SEEDS = set(range(1, 30))
REPORT_SPLIT = {"dvxplorer-person-1", "pedestrians-gen41-evt3-tiny", "ncars-sample"}


def _card(path: Path) -> dict:
    return json.loads(path.with_suffix(".json").read_text())


def test_default_model_loads_with_provenance():
    clf = PatchClassifier()
    assert clf.path == default_model_path() and clf.path.stat().st_size < 600_000
    md = clf.metadata
    assert md["normalisation"] == NORMALISATION and clf.patch_version == 2
    assert float(md["roc_auc"]) > 0.95
    scenes = json.loads(md["dataset_scenes"])
    sim_seeds = {s["seed"] for s in scenes if "seed" in s}
    assert sim_seeds == {seed for _, seed, _ in TRAINING_SCENES}
    assert all(9001 <= s <= 9099 for s in sim_seeds)
    assert not sim_seeds & EVALUATION_SEEDS
    names = {s["name"] for s in scenes}
    assert set(REAL_TRAINING) <= names and not names & REPORT_SPLIT
    card = _card(default_model_path())
    assert card["metadata"]["dataset_sha256"] == md["dataset_sha256"]


def test_default_model_is_calibrated_with_neutral_threshold():
    """Platt-calibrated for equal priors (logit p = the per-patch log-likelihood ratio), so
    0.5 is the neutral threshold; the card records the calibration and its reliability."""
    clf = PatchClassifier()
    md = clf.metadata
    assert clf.threshold == 0.5 and clf.threshold_rule == DEFAULT_THRESHOLD_RULE == "neutral"
    assert md["calibration"] == "platt-balanced" and float(md["calibration_a"]) > 0
    cal = _card(default_model_path())["metrics"]["calibration"]
    assert cal["test_after"]["ece"] <= cal["test_before"]["ece"] + 0.01
    assert cal["test_after"]["ece"] < 0.05


def test_default_model_recommends_measured_evidence_thresholds():
    clf = PatchClassifier()
    rec = clf.validation_defaults()
    md = clf.metadata
    ev = _card(default_model_path())["metrics"]["evidence"]
    assert rec == {"evidence_promote": ev["evidence_promote"],
                   "evidence_reject": ev["evidence_reject"]}
    assert float(md["evidence_alpha"]) == ev["target_alpha"]
    measured = json.loads(md["evidence_measured"])
    assert measured["alpha"] <= ev["target_alpha"] and measured["clutter_tracks"] > 1000
    # measured on the reserved threshold scenes, never on training or evaluation seeds
    seeds = {s for _, s, _ in THRESHOLD_SCENES}
    assert all(9101 <= s <= 9199 for s in seeds)
    assert not seeds & {s for _, s, _ in TRAINING_SCENES} and not seeds & EVALUATION_SEEDS
    assert len(ev["scenes"]) == len(THRESHOLD_SCENES) + 1


def test_default_model_on_held_out_track_frame_patches():
    # 150 + 150 tracker patches (track frame) from swarm / clutter / traffic / people / sparks
    # scenes of seeds no training or threshold choice used (data/make_heldout.py)
    ds = load_dataset(DATA / "heldout_track_frame.npz")
    assert ds.n_positive == 150 and ds.n_negative == 150 and ds.patch_version == 2
    assert max(s["seed"] for s in ds.provenance["scenes"]) < 9001
    clf = PatchClassifier(patch_frame="track")
    prob = clf.predict(ds.patches)
    m = binary_metrics(ds.labels, prob, clf.threshold)
    assert m["roc_auc"] > 0.95
    assert m["balanced_accuracy"] > 0.85
    assert reliability(ds.labels, prob)["ece"] < 0.15
    assert clf.predict(np.zeros((1, 28, 28), np.float32))[0] == 0.0


def test_version1_model_on_its_own_held_out_patches():
    """models/v1.onnx is version 1's default model (sensor frame, FIFO threshold 0.73)."""
    ds = load_dataset(DATA / "swarm_s1_sample.npz")
    assert ds.n_positive == 150 and ds.n_negative == 150 and ds.patch_version == 1
    clf = PatchClassifier(patch_frame="sensor")
    assert clf.path == default_model_path("sensor") and clf.threshold == pytest.approx(0.73, abs=0.01)
    assert clf.threshold_rule == "f0.5"
    m = binary_metrics(ds.labels, clf.predict(ds.patches), clf.threshold)
    assert m["roc_auc"] > 0.97
    assert m["balanced_accuracy"] > 0.9
