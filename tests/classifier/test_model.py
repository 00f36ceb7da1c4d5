"""ONNX export round trip, batched inference and clear errors for bad model files."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
from onnx import helper

from aemot_core.classifier import PatchClassifier, default_model_path, normalize_patches
from aemot_core.classifier.model import (
    ConstantClassifier,
    build_mlp_onnx,
    read_model_metadata,
    save_model,
)
from aemot_core.classifier.normalize import NORMALISATION
from aemot_core.classifier.synthetic import labelled_patches
from aemot_core.errors import ModelError


def test_export_round_trip_matches_training_model(trained, model_file):
    patches, _ = labelled_patches(300, 300, seed=99)
    z = normalize_patches(patches)
    ref = trained.estimator.predict_proba(z)[:, 1]
    clf = PatchClassifier(model_file)
    got = clf.predict_normalised(z)
    assert got.dtype == np.float32 and got.shape == (600,)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-5)
    # predict = normalise + the same network (empty patches are forced to 0 on purpose)
    full = clf.predict(patches)
    nonempty = z.any(axis=1)
    assert (~nonempty).sum() > 0 and (full[~nonempty] == 0).all()
    np.testing.assert_allclose(full[nonempty], ref[nonempty], rtol=0, atol=1e-5)
    # The probabilities are not degenerate (the test would pass trivially on a constant).
    assert ref.min() < 0.1 and ref.max() > 0.9


def test_round_trip_with_random_weights_and_extreme_inputs(rng):
    layers = [
        (rng.normal(0, 0.05, (784, 128)), rng.normal(0, 0.1, 128)),
        (rng.normal(0, 0.1, (128, 64)), rng.normal(0, 0.1, 64)),
        (rng.normal(0, 0.3, (64, 1)), rng.normal(0, 0.1, 1)),
    ]
    model = build_mlp_onnx(layers, {"threshold": 0.7})
    z = normalize_patches(rng.normal(size=(64, 28, 28)))
    h = z.astype(np.float64)
    for i, (w, b) in enumerate(layers):
        h = h @ w + b
        h = np.maximum(h, 0) if i < 2 else 1 / (1 + np.exp(-h))
    import onnxruntime as ort

    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    out = sess.run(["prob"], {"patch": z})[0]
    assert out.shape == (64, 1)
    np.testing.assert_allclose(out[:, 0], h[:, 0], atol=1e-5)


def test_batched_inference_is_batch_independent(model_file):
    patches, _ = labelled_patches(50, 50, seed=5)
    big = PatchClassifier(model_file).predict(patches)
    small = PatchClassifier(model_file, batch_size=7).predict(patches)
    np.testing.assert_allclose(small, big, atol=1e-6)
    one_by_one = np.array([PatchClassifier(model_file).predict(p)[0] for p in patches[:5]])
    np.testing.assert_allclose(one_by_one, big[:5], atol=1e-6)


def test_inference_separates_synthetic_classes_and_handles_edge_batches(model_file):
    clf = PatchClassifier(model_file, intra_op_num_threads=2)
    patches, labels = labelled_patches(200, 200, seed=11)
    prob = clf(patches)
    assert ((prob >= clf.threshold) == (labels == 1)).mean() > 0.95
    assert clf.predict(np.zeros((0, 28, 28), np.float32)).shape == (0,)
    mixed = np.concatenate([np.zeros((2, 28, 28), np.float32), patches[:3]])
    prob_mixed = clf.predict(mixed)
    assert prob_mixed[:2].tolist() == [0.0, 0.0]  # no events, no object
    np.testing.assert_allclose(prob_mixed[2:], prob[:3], atol=1e-6)


def test_metadata_records_training(model_file, trained):
    clf = PatchClassifier(model_file)
    md = read_model_metadata(model_file)
    assert md == clf.metadata
    for key in ("threshold", "accuracy", "roc_auc", "n_train", "dataset_sha256", "seed",
                "date", "normalisation", "input_layout", "train_settings"):
        assert key in md, key
    assert md["normalisation"] == NORMALISATION
    assert clf.threshold == pytest.approx(trained.metrics["threshold"], abs=1e-6)
    assert 0 < clf.threshold < 1
    assert float(md["accuracy"]) == pytest.approx(trained.metrics["test"]["accuracy"], abs=1e-6)


def test_nchw_input_layout_is_accepted(tmp_path, trained, model_file):
    # A model exported from another framework with a [N, 1, 28, 28] input (Flatten inside).
    proto = onnx.load(str(model_file))
    g = proto.graph
    flat = helper.make_node("Flatten", ["img"], ["patch"], axis=1)
    g.node.insert(0, flat)
    new_in = helper.make_tensor_value_info("img", onnx.TensorProto.FLOAT, ["N", 1, 28, 28])
    del g.input[:]
    g.input.append(new_in)
    path = tmp_path / "nchw.onnx"
    onnx.save(proto, str(path))
    patches, _ = labelled_patches(10, 10, seed=2)
    np.testing.assert_allclose(PatchClassifier(path).predict(patches),
                               PatchClassifier(model_file).predict(patches), atol=1e-6)


def _write(tmp_path, name, data: bytes):
    p = tmp_path / name
    p.write_bytes(data)
    return p


def test_missing_empty_corrupt_and_truncated_files(tmp_path, model_file):
    with pytest.raises(ModelError, match="does not exist"):
        PatchClassifier(tmp_path / "nope.onnx")
    with pytest.raises(ModelError, match="not a file"):
        PatchClassifier(tmp_path)
    with pytest.raises(ModelError, match="empty"):
        PatchClassifier(_write(tmp_path, "empty.onnx", b""))
    with pytest.raises(ModelError, match="aemot train-classifier"):
        PatchClassifier(_write(tmp_path, "junk.onnx", b"\x00\xffnot a model" * 50))
    data = model_file.read_bytes()
    with pytest.raises(ModelError, match="corrupt|checker|graph"):
        PatchClassifier(_write(tmp_path, "trunc.onnx", data[: len(data) // 3]))


def _mlp(rng, n_in=784, n_out=1):
    return [(rng.normal(size=(n_in, 8)), np.zeros(8)), (rng.normal(size=(8, n_out)), np.zeros(n_out))]


def test_wrong_input_shape_is_refused(tmp_path, rng):
    layers = _mlp(rng)
    model = build_mlp_onnx(layers)
    g = model.graph
    g.input[0].type.tensor_type.shape.dim[1].dim_value = 100
    path = tmp_path / "in100.onnx"
    onnx.save(model, str(path))
    with pytest.raises(ModelError, match=r"expected \[N, 784\]"):
        PatchClassifier(path)


def test_wrong_output_shape_is_refused(tmp_path, rng):
    model = build_mlp_onnx(_mlp(rng))
    out = model.graph.output[0]
    out.type.tensor_type.shape.dim[1].dim_value = 3
    path = tmp_path / "out3.onnx"
    onnx.save(model, str(path))
    with pytest.raises(ModelError, match="one probability per patch"):
        PatchClassifier(path)


def test_builder_rejects_non_chaining_layers(rng):
    with pytest.raises(ModelError, match="784"):
        build_mlp_onnx(_mlp(rng, n_in=100))
    with pytest.raises(ModelError, match="1 output"):
        build_mlp_onnx(_mlp(rng, n_out=3))


@pytest.mark.parametrize(
    ("props", "match"),
    [
        ({"normalisation": "zscore-v9"}, "does not implement"),
        ({"normalisation": None}, "does not name its patch normalisation"),
        ({"threshold": "1.5"}, "threshold"),
        ({"threshold": "high"}, "threshold"),
    ],
)
def test_bad_metadata_is_refused(tmp_path, rng, props, match):
    model = build_mlp_onnx(_mlp(rng), {"threshold": 0.5})
    kept = {p.key: p.value for p in model.metadata_props}
    for k, v in props.items():
        if v is None:
            kept.pop(k)
        else:
            kept[k] = v
    del model.metadata_props[:]
    helper.set_model_props(model, kept)
    path = save_model(model, tmp_path / "bad.onnx")
    with pytest.raises(ModelError, match=match):
        PatchClassifier(path)


def test_default_model_path_is_in_the_package():
    p = default_model_path()
    assert p.name == "default.onnx" and p.parent.name == "models"
    assert p.parent.parent.name == "classifier"


def test_constant_control_classifier():
    c = ConstantClassifier(1.0)
    assert c.predict(np.zeros((4, 28, 28))).tolist() == [1.0] * 4
    assert c(np.zeros((3, 784))).shape == (3,)
    with pytest.raises(ModelError):
        ConstantClassifier(2.0)
