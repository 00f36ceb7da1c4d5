"""Validation classifier: does a candidate track's intensity patch show a real object?

Public API (``aemot_core/API.md``, section "Classifier")::

    normalize_patches(patches) -> float32 (n, 784) in [-1, 1]   # THE one normalisation
    PatchClassifier(model_path=None)   # None = the default model shipped in the package
        .predict(patches raw (n, 28, 28)) -> float32 probabilities (n,)
        .threshold                     # from the model metadata
    default_model_path() -> Path

Modules: :mod:`.normalize` (the normalisation), :mod:`.model` (ONNX build / load /
onnxruntime inference), :mod:`.dataset` (dataset files, PNG folders, labelling),
:mod:`.collect` (patch datasets from labelled scenes), :mod:`.train` (training),
:mod:`.synthetic` (seeded synthetic patches). onnx, onnxruntime, scikit-learn and Pillow are
imported only when used.
"""

from aemot_core.classifier.model import (
    ConstantClassifier,
    PatchClassifier,
    default_model_path,
    read_model_metadata,
)
from aemot_core.classifier.normalize import NORMALISATION, normalize_patches

__all__ = [
    "NORMALISATION",
    "ConstantClassifier",
    "PatchClassifier",
    "default_model_path",
    "normalize_patches",
    "read_model_metadata",
]
