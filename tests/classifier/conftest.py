"""Shared fixtures: a small synthetic patch dataset and a model trained on it (once per session)."""

from __future__ import annotations

import numpy as np
import pytest

from aemot_core.classifier.dataset import PatchDataset, empty_meta
from aemot_core.classifier.model import save_model
from aemot_core.classifier.synthetic import labelled_patches
from aemot_core.classifier.train import TrainSettings, train_classifier


@pytest.fixture(scope="session")
def synthetic_dataset() -> PatchDataset:
    patches, labels = labelled_patches(400, 400, seed=7)
    return PatchDataset(patches, labels, empty_meta(labels.shape[0]), {"source": "synthetic"})


@pytest.fixture(scope="session")
def trained(synthetic_dataset):
    return train_classifier(synthetic_dataset, TrainSettings(seed=3, max_epochs=25))


@pytest.fixture(scope="session")
def model_file(trained, tmp_path_factory):
    return save_model(trained.model, tmp_path_factory.mktemp("model") / "m.onnx")


@pytest.fixture()
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
