"""Patch geometry and normalisation versions, the shipped models per frame, calibration, and
what reaches the network."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from onnx import helper

from aemot_core.classifier import PatchClassifier, default_model_path
from aemot_core.classifier.model import (
    add_model_metadata,
    build_mlp_onnx,
    classifier_and_config,
    read_model_metadata,
    save_model,
)
from aemot_core.classifier.synthetic import labelled_patches
from aemot_core.classifier.train import (
    TrainSettings,
    augment_track_frame,
    fit_platt,
    reliability,
    train_classifier,
)
from aemot_core.config import tracking_config
from aemot_core.errors import InputError, ModelError


def _model(tmp_path, rng, name="m.onnx", **props):
    layers = [(rng.normal(0, 0.05, (784, 16)), rng.normal(0, 0.1, 16)),
              (rng.normal(0, 0.3, (16, 1)), np.zeros(1))]
    model = build_mlp_onnx(layers, {"threshold": 0.5})
    kept = {p.key: p.value for p in model.metadata_props}
    for k, v in props.items():
        if v is None:
            kept.pop(k, None)
        else:
            kept[k] = str(v)
    del model.metadata_props[:]
    helper.set_model_props(model, kept)
    return save_model(model, tmp_path / name)


def test_patch_geometry_mismatch_is_refused_with_the_fix(tmp_path, rng):
    v1 = _model(tmp_path, rng, "v1.onnx", patch_version=1)
    v2 = _model(tmp_path, rng, "v2.onnx", patch_version=2)
    old = _model(tmp_path, rng, "old.onnx")          # made before patch versions: version 1
    assert PatchClassifier(v1, patch_frame="sensor").patch_version == 1
    assert PatchClassifier(v2, patch_frame="track").patch_version == 2
    assert PatchClassifier(old).patch_version == 1
    for path in (v1, old):
        with pytest.raises(ModelError, match=r"patch version 1 \(validation.patch_frame=sensor\)"
                                             r".*version-2 patches.*patch_frame=sensor"):
            PatchClassifier(path, patch_frame="track")
    with pytest.raises(ModelError, match="trained on patch version 2 .* version-1 patches"):
        PatchClassifier(v2, patch_frame="sensor")
    with pytest.raises(ModelError, match="patch version '7', which this version of aemot does "
                                         "not make"):
        PatchClassifier(_model(tmp_path, rng, "v7.onnx", patch_version=7))


@pytest.mark.parametrize("norm", ["maxabs-v0", "zscore-v1"])
def test_an_old_or_unknown_normalisation_version_is_refused(tmp_path, rng, norm):
    path = _model(tmp_path, rng, normalisation=norm, patch_version=2)
    with pytest.raises(ModelError, match=f"normalisation '{norm}', which this version of aemot "
                                         f"does not implement"):
        PatchClassifier(path, patch_frame="track")


def test_shipped_model_per_patch_frame():
    assert default_model_path().name == "default.onnx" == default_model_path("track").name
    assert default_model_path("sensor").name == "v1.onnx"
    with pytest.raises(ModelError, match="unknown patch frame"):
        default_model_path("world")
    v1 = PatchClassifier(patch_frame="sensor")
    assert v1.path == default_model_path("sensor") and v1.patch_version == 1
    assert v1.validation_defaults() == {}     # version 1 recommends nothing: the FIFO rule
    v2 = PatchClassifier(patch_frame="track")
    assert v2.path == default_model_path() and v2.patch_version == 2


def test_classifier_and_config_pairs_model_and_tracker(tmp_path, rng):
    def make(preset="default", set_=()):
        return lambda thr, mv: tracking_config(None, preset, set_, "classifier", thr, None, mv)

    clf, cfg = classifier_and_config(None, make())
    rec = clf.validation_defaults()
    assert clf.path == default_model_path() and cfg.validation.patch_frame == "track"
    assert cfg.validation.threshold == pytest.approx(clf.threshold)
    assert set(rec) == {"evidence_promote", "evidence_reject"}
    assert cfg.validation.evidence_promote == rec["evidence_promote"]
    # the user's own setting beats the model's recommendation
    _, cfg2 = classifier_and_config(None, make(set_=("validation.evidence_promote=3.5",)))
    assert cfg2.validation.evidence_promote == 3.5
    assert cfg2.validation.evidence_reject == rec["evidence_reject"]
    # --preset v1 (sensor frame) gets the version-1 model and its FIFO threshold
    clf1, cfg1 = classifier_and_config(None, make("v1"))
    assert clf1.path == default_model_path("sensor")
    assert (cfg1.validation.patch_frame, cfg1.validation.promotion) == ("sensor", "fifo")
    assert cfg1.validation.threshold == pytest.approx(clf1.threshold)
    with pytest.raises(ModelError, match="version-2 patches"):
        classifier_and_config(default_model_path("sensor"), make())


def test_track_refuses_a_model_of_the_other_geometry_in_one_line(tmp_path):
    from aemot_core.cli import main
    from aemot_core.synthetic import Blob, scene

    ev, _ = scene([Blob(x0=50, y0=50, vx=100, vy=0)], noise_hz=100, duration_us=20_000,
                  width=100, height=100, seed=0)
    np.save(tmp_path / "ev.npy", ev)
    res = CliRunner().invoke(main, ["track", str(tmp_path / "ev.npy"), "-o",
                                    str(tmp_path / "t.csv"), "--width", "100", "--height", "100",
                                    "--classifier", str(default_model_path("sensor"))])
    assert res.exit_code != 0
    assert "trained on patch version 1" in res.output and "Traceback" not in res.output
    ok = CliRunner().invoke(main, ["track", str(tmp_path / "ev.npy"), "-o",
                                   str(tmp_path / "t1.csv"), "--width", "100", "--height", "100",
                                   "--preset", "v1", "--classifier",
                                   str(default_model_path("sensor"))])
    assert ok.exit_code == 0, ok.output


def test_non_finite_patches_never_reach_the_network(tmp_path, rng):
    path = _model(tmp_path, rng, patch_version=2)
    clf = PatchClassifier(path)
    patches, _ = labelled_patches(20, 20, seed=4)
    bad = patches.copy()
    bad[:, 3, 4] = np.nan
    bad[:, 10, 11] = np.inf
    bad[:, 20, 2] = -np.inf
    clean = patches.copy()
    clean[:, 3, 4] = clean[:, 10, 11] = clean[:, 20, 2] = 0.0
    got = clf.predict(bad)
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got, clf.predict(clean), atol=1e-6)
    # a patch of nothing but non-finite values carries no evidence: probability 0
    assert clf.predict(np.full((1, 28, 28), np.nan, np.float32)).tolist() == [0.0]
    # the network itself would have answered NaN (what the guard prevents)
    z = bad.reshape(-1, 784).astype(np.float32)
    assert np.isnan(clf.predict_normalised(z)).all()


def test_platt_recovers_the_log_likelihood_ratio():
    # classes N(+-1, 1) on a score x: the LLR is 2x; scores given as p = sigmoid(x)
    rng = np.random.default_rng(0)
    y = np.r_[np.ones(4000), np.zeros(20000)].astype(np.int64)   # unequal mix: balanced fit
    x = np.r_[rng.normal(1, 1, 4000), rng.normal(-1, 1, 20000)]
    a, b = fit_platt(y, 1 / (1 + np.exp(-x)))
    assert a == pytest.approx(2.0, abs=0.08) and b == pytest.approx(0.0, abs=0.08)
    cal = 1 / (1 + np.exp(-(a * x + b)))
    assert reliability(y, cal)["ece"] < 0.02 < reliability(y, 1 / (1 + np.exp(-x)))["ece"]
    with pytest.raises(InputError, match="do not separate"):
        fit_platt(y, 1 / (1 + np.exp(x)))     # anti-correlated scores
    with pytest.raises(InputError, match="both classes"):
        fit_platt(np.ones(10, np.int64), np.full(10, 0.7))


def test_calibration_is_folded_into_the_graph_and_monotone(synthetic_dataset, tmp_path):
    s = dict(seed=3, max_epochs=6)
    raw = train_classifier(synthetic_dataset, TrainSettings(calibrate=False, **s))
    cal = train_classifier(synthetic_dataset, TrainSettings(**s))
    c = cal.metrics["calibration"]
    assert c["a"] > 0 and cal.metrics["threshold"] == 0.5
    assert cal.metrics["threshold_rule"] == "neutral" and raw.metrics["calibration"] is None
    md = {p.key: p.value for p in cal.model.metadata_props}
    assert md["calibration"] == "platt-balanced" and float(md["calibration_a"]) == \
        pytest.approx(c["a"], abs=1e-6)
    patches, _ = labelled_patches(200, 200, seed=21)
    p_raw = PatchClassifier(save_model(raw.model, tmp_path / "raw.onnx")).predict(patches)
    p_cal = PatchClassifier(save_model(cal.model, tmp_path / "cal.onnx")).predict(patches)
    nz = p_raw > 0
    # the calibrated output is sigmoid(a logit(raw) + b): same order, a monotone map
    lr = np.log(np.clip(p_raw[nz], 1e-7, 1 - 1e-7) / (1 - np.clip(p_raw[nz], 1e-7, 1 - 1e-7)))
    np.testing.assert_allclose(p_cal[nz], 1 / (1 + np.exp(-(c["a"] * lr + c["b"]))), atol=2e-4)
    order = np.argsort(p_raw[nz], kind="stable")
    assert (np.diff(p_cal[nz][order]) >= -1e-6).all()


def test_track_frame_augmentation_keeps_the_frame():
    rng = np.random.default_rng(1)
    z = rng.normal(size=(4, 784)).astype(np.float32)
    z[:, 14 * 28 + 20] = 5.0                  # an ON blob right of the centre, on the axis
    out = augment_track_frame(z, np.arange(4))
    a = out.reshape(4, 28, 28)
    np.testing.assert_array_equal(out[0], z[0])
    assert a[1, 14, 20] == 5.0                # mirrored rows: the axis stays
    assert a[2, 14, 8] == -5.0 and a[3, 14, 8] == -5.0   # columns mirrored with polarity
    np.testing.assert_array_equal(augment_track_frame(out, np.arange(4)), z)   # involutions


def test_add_model_metadata_keeps_the_graph(tmp_path, rng):
    path = _model(tmp_path, rng, patch_version=2)
    patches, _ = labelled_patches(5, 5, seed=1)
    before = PatchClassifier(path).predict(patches)
    add_model_metadata(path, {"evidence_promote": 6.5, "evidence_reject": "4"})
    clf = PatchClassifier(path)
    np.testing.assert_array_equal(clf.predict(patches), before)
    assert clf.validation_defaults() == {"evidence_promote": 6.5, "evidence_reject": 4.0}
    assert read_model_metadata(path)["patch_version"] == "2"
    add_model_metadata(path, {"evidence_promote": "-1"})
    with pytest.raises(ModelError, match="evidence_promote '-1' is not a positive number"):
        PatchClassifier(path)


def test_datasets_of_two_geometries_do_not_mix():
    from aemot_core.classifier.dataset import PatchDataset, empty_meta

    p, y = labelled_patches(10, 10, seed=0)
    d1 = PatchDataset(p, y, empty_meta(20), {"patch_version": 1})
    d2 = PatchDataset(p, y, empty_meta(20), {"patch_version": 2})
    assert PatchDataset.concat([d2, d2]).patch_version == 2
    with pytest.raises(InputError, match="different patch geometries"):
        PatchDataset.concat([d1, d2])
    assert json.loads(json.dumps(d2.provenance))["patch_version"] == 2
