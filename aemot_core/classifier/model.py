"""ONNX model of the validation classifier: build, save, load, and batched inference.

The network is the paper's (§ "Intensity Patch Classification"): a multilayer perceptron
784 → 128 → 64 → 1 with ReLU hidden units and a sigmoid output, i.e. the probability that a
normalised 28×28 intensity patch belongs to a real object. We build the ONNX graph ourselves
from the weight matrices (``MatMul``/``Add``/``Relu``/``Sigmoid``), so no converter is
involved and the runtime needs only ``onnxruntime``.

Graph contract (what :class:`PatchClassifier` accepts):

* one float32 input, shape ``[N, 784]`` (also ``[N, 28, 28]`` or ``[N, 1, 28, 28]``), with a
  dynamic or fixed batch dimension; the input is the *normalised* patch :math:`z` of
  :func:`aemot_core.classifier.normalize.normalize_patches`;
* first output: the probability, shape ``[N, 1]`` or ``[N]``;
* ``metadata_props``: ``normalisation`` (required; must be one this code implements),
  ``patch_version`` (the patch geometry the model was trained on,
  :data:`~aemot_core.outputs.PATCH_VERSION_SENSOR` = 1 or
  :data:`~aemot_core.outputs.PATCH_VERSION_TRACK` = 2; absent = 1, the only geometry before
  version 2 existed), ``threshold`` (decision threshold in (0, 1); 0.5 if absent),
  ``threshold_rule`` (how training chose it, informative only), optionally the calibration
  (``calibration``, ``calibration_a``, ``calibration_b``: informative, already folded into the
  graph) and the recommended evidence thresholds (``evidence_promote``, ``evidence_reject``,
  see :meth:`PatchClassifier.validation_defaults`), plus training provenance
  (``accuracy``, ``roc_auc``, ``n_train``, ``dataset_sha256``, ``seed``, ``date``, ...).

Models built by :func:`build_mlp_onnx` name the input ``patch`` and the output ``prob``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from aemot_core.classifier.normalize import (
    INPUT_LAYOUT,
    KNOWN_NORMALISATIONS,
    N_INPUTS,
    NORMALISATION,
    as_patch_stack,
    normalize_patches,
)
from aemot_core.errors import ModelError
from aemot_core.outputs import PATCH_VERSION_SENSOR, PATCH_VERSION_TRACK, patch_version

logger = logging.getLogger(__name__)

#: Input and output names of the graphs we build.
INPUT_NAME = "patch"
OUTPUT_NAME = "prob"

#: ONNX opset and IR version we write: old enough for onnxruntime >= 1.17.
OPSET = 17
IR_VERSION = 8

#: Threshold used when a model carries none in its metadata.
DEFAULT_THRESHOLD = 0.5

_FIX_HINT = (
    "train a compatible model with `aemot train-classifier DATASET -o model.onnx`, or omit "
    "the model path to use the default model shipped with aemot"
)


#: Patch geometry versions this code knows -> the ``validation.patch_frame`` that makes them.
PATCH_FRAMES = {PATCH_VERSION_SENSOR: "sensor", PATCH_VERSION_TRACK: "track"}

#: Shipped model per patch frame: the current default (track frame, patch version 2) and the
#: version-1 model (sensor frame), which ``--preset v1`` uses to reproduce version 1.
_SHIPPED = {"track": "default.onnx", "sensor": "v1.onnx"}

#: Validation settings a model may recommend in its metadata (see
#: :meth:`PatchClassifier.validation_defaults`).
RECOMMENDED_KEYS = ("evidence_promote", "evidence_reject")


def default_model_path(patch_frame: str = "track") -> Path:
    """Return the path of the model shipped in the package for a patch frame.

    Parameters
    ----------
    patch_frame : {"track", "sensor"}
        ``validation.patch_frame`` of the tracker: ``"track"`` (patch version 2, the default
        configuration) gives ``models/default.onnx``; ``"sensor"`` (version 1, ``--preset v1``)
        gives ``models/v1.onnx``, the version-1 default model.

    Returns
    -------
    pathlib.Path
        The model file (it may be missing in a source tree where it has not been trained yet;
        :class:`PatchClassifier` then says so).

    Raises
    ------
    ModelError
        If ``patch_frame`` is not one of the known frames.
    """
    if patch_frame not in _SHIPPED:
        raise ModelError(f"unknown patch frame {patch_frame!r}; expected one of {list(_SHIPPED)}")
    return Path(__file__).resolve().parent / "models" / _SHIPPED[patch_frame]


def build_mlp_onnx(
    layers: Sequence[tuple[np.ndarray, np.ndarray]],
    metadata: Mapping[str, object] | None = None,
    *,
    graph_name: str = "aemot_patch_classifier",
) -> onnx.ModelProto:  # noqa: F821 - onnx is imported lazily
    """Build the ONNX graph of a ReLU multilayer perceptron with a sigmoid output.

    Parameters
    ----------
    layers : sequence of (W, b)
        Dense layers in order; ``W`` has shape ``(n_in, n_out)`` (the scikit-learn
        ``coefs_`` layout, ``h = x @ W + b``), ``b`` shape ``(n_out,)``. The first ``n_in``
        must be 784 and the last ``n_out`` must be 1. Hidden layers get ReLU, the last gets a
        sigmoid.
    metadata : mapping, optional
        Written to ``metadata_props`` (values converted with ``str``). ``normalisation`` and
        ``input_layout`` default to the current ones.
    graph_name : str
        Name of the ONNX graph.

    Returns
    -------
    onnx.ModelProto
        Checked model, input ``patch`` float32 ``[N, 784]``, output ``prob`` float32
        ``[N, 1]``, batch dimension ``N`` dynamic.

    Raises
    ------
    ModelError
        If the layer shapes do not chain from 784 inputs to 1 output.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    if not layers:
        raise ModelError("build_mlp_onnx needs at least one (W, b) layer")
    n_in = N_INPUTS
    initializers = []
    nodes = []
    current = INPUT_NAME
    for i, (w, b) in enumerate(layers):
        w = np.asarray(w, dtype=np.float32)
        b = np.asarray(b, dtype=np.float32).reshape(-1)
        if w.ndim != 2 or w.shape[0] != n_in or b.shape != (w.shape[1],):
            raise ModelError(
                f"layer {i}: weight shape {w.shape} / bias shape {b.shape} do not follow from "
                f"{n_in} inputs; expected W (n_in={n_in}, n_out) and b (n_out,)"
            )
        n_in = w.shape[1]
        wn, bn = f"W{i}", f"b{i}"
        initializers += [numpy_helper.from_array(w, wn), numpy_helper.from_array(b, bn)]
        last = i == len(layers) - 1
        nodes.append(helper.make_node("MatMul", [current, wn], [f"mm{i}"]))
        nodes.append(helper.make_node("Add", [f"mm{i}", bn], ["logit" if last else f"a{i}"]))
        if last:
            nodes.append(helper.make_node("Sigmoid", ["logit"], [OUTPUT_NAME]))
        else:
            nodes.append(helper.make_node("Relu", [f"a{i}"], [f"h{i}"]))
            current = f"h{i}"
    if n_in != 1:
        raise ModelError(f"the last layer must have 1 output (a probability), it has {n_in}")
    graph = helper.make_graph(
        nodes,
        graph_name,
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, ["N", N_INPUTS])],
        [helper.make_tensor_value_info(OUTPUT_NAME, TensorProto.FLOAT, ["N", 1])],
        initializer=initializers,
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        producer_name="aemot",
        ir_version=IR_VERSION,
    )
    meta = {"normalisation": NORMALISATION, "input_layout": INPUT_LAYOUT}
    meta.update({k: str(v) for k, v in (metadata or {}).items()})
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    return model


def save_model(model: onnx.ModelProto, path: str | Path) -> Path:  # noqa: F821
    """Write an ONNX model to ``path`` (parent folders are created) and return the path."""
    import onnx

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save_model(model, str(path))
    return path


def add_model_metadata(path: str | Path, metadata: Mapping[str, object]) -> Path:
    """Add or replace ``metadata_props`` entries of an ONNX model file (the graph is unchanged).

    Parameters
    ----------
    path : str or pathlib.Path
        The model file; rewritten in place.
    metadata : mapping
        Entries to set (values converted with ``str``).

    Returns
    -------
    pathlib.Path
        The file.

    Raises
    ------
    ModelError
        The file is missing or not a valid ONNX model.
    """
    from onnx import helper

    path = Path(path)
    proto = _load_proto(path)
    props = {p.key: p.value for p in proto.metadata_props}
    props.update({k: str(v) for k, v in metadata.items()})
    del proto.metadata_props[:]
    helper.set_model_props(proto, props)
    return save_model(proto, path)


def _load_proto(path: Path) -> onnx.ModelProto:  # noqa: F821
    """Parse and check an ONNX file, turning every failure into a :class:`ModelError`."""
    import onnx

    if not path.exists():
        if path in (default_model_path(f) for f in _SHIPPED):
            raise ModelError(
                f"the default classifier model {path} is not installed; reinstall aemot, pass "
                "--classifier MODEL.onnx, or use --no-classifier"
            )
        raise ModelError(f"classifier model {path} does not exist; {_FIX_HINT}")
    if not path.is_file():
        raise ModelError(f"classifier model {path} is not a file; {_FIX_HINT}")
    data = path.read_bytes()
    if not data:
        raise ModelError(f"classifier model {path} is empty (0 bytes); {_FIX_HINT}")
    try:
        proto = onnx.load_model_from_string(data)
    except Exception as e:  # protobuf raises DecodeError or RuntimeWarning-like errors
        raise ModelError(
            f"classifier model {path} is not a readable ONNX file (corrupt or truncated?): "
            f"{e}; {_FIX_HINT}"
        ) from e
    if not proto.graph.node:
        raise ModelError(f"classifier model {path} has no graph (not an ONNX model?); {_FIX_HINT}")
    try:
        onnx.checker.check_model(proto)
    except Exception as e:
        raise ModelError(f"classifier model {path} fails the ONNX checker: {e}; {_FIX_HINT}") from e
    return proto


def _dims(value_info: onnx.ValueInfoProto) -> list[int | None]:  # noqa: F821
    """Static dims of a tensor value (None for a symbolic or unknown dim)."""
    shape = value_info.type.tensor_type.shape
    return [d.dim_value if d.HasField("dim_value") else None for d in shape.dim]


def _input_shape_for(path: Path, proto: onnx.ModelProto) -> tuple[int, ...]:  # noqa: F821
    """Check the graph's input/output signature; return the trailing input shape."""
    from onnx import TensorProto

    init_names = {t.name for t in proto.graph.initializer}
    inputs = [i for i in proto.graph.input if i.name not in init_names]
    if len(inputs) != 1:
        raise ModelError(
            f"classifier model {path} has {len(inputs)} inputs "
            f"({[i.name for i in inputs]}); it must have exactly one (the patch batch)"
        )
    inp = inputs[0]
    if inp.type.tensor_type.elem_type != TensorProto.FLOAT:
        raise ModelError(
            f"classifier model {path}: input {inp.name!r} must be float32, it is "
            f"{TensorProto.DataType.Name(inp.type.tensor_type.elem_type)}"
        )
    dims = _dims(inp)
    tail = tuple(dims[1:])
    accepted = {(N_INPUTS,), (28, 28), (1, 28, 28)}
    if tail not in accepted:
        raise ModelError(
            f"classifier model {path}: input {inp.name!r} has shape {['N' if d is None else d for d in dims]};"
            f" expected [N, 784] (or [N, 28, 28] / [N, 1, 28, 28]): the model was not made for "
            f"28x28 AEMOT patches; {_FIX_HINT}"
        )
    if not proto.graph.output:
        raise ModelError(f"classifier model {path} has no output")
    out = proto.graph.output[0]
    odims = _dims(out)
    if not (len(odims) == 1 or (len(odims) == 2 and odims[1] == 1)):
        raise ModelError(
            f"classifier model {path}: output {out.name!r} has shape "
            f"{['N' if d is None else d for d in odims]}; expected [N, 1] or [N] (one "
            f"probability per patch); {_FIX_HINT}"
        )
    return tail  # type: ignore[return-value]


def read_model_metadata(path: str | Path) -> dict[str, str]:
    """Return the ``metadata_props`` of an ONNX model file as a dict of strings.

    Raises
    ------
    ModelError
        If the file is missing or not a valid ONNX model.
    """
    proto = _load_proto(Path(path))
    return {p.key: p.value for p in proto.metadata_props}


class PatchClassifier:
    """Batched onnxruntime inference of the patch classifier.

    Parameters
    ----------
    model_path : str or pathlib.Path, optional
        ONNX model file; ``None`` selects the shipped model for ``patch_frame``
        (:func:`default_model_path`).
    patch_frame : {"track", "sensor"}, optional
        The tracker's ``validation.patch_frame``. When given, a model trained on another patch
        geometry is refused (its ``patch_version`` must be the frame's, see
        :func:`aemot_core.outputs.patch_version`); ``None`` does not check (the caller does,
        :meth:`check_patch_frame`) and selects the track-frame default model.
    intra_op_num_threads : int
        onnxruntime threads for one inference call (default 1: the tracker and the service
        run one classifier per process, and cores are better spent on other processes).
    batch_size : int
        Largest number of patches sent to onnxruntime in one call (bounds memory).

    Attributes
    ----------
    path : pathlib.Path
        The model file.
    metadata : dict[str, str]
        The model's ``metadata_props``.
    threshold : float
        Decision threshold from the metadata (``prob >= threshold`` means "object").
    normalisation : str
        The normalisation named by the model (one of the known ones).
    patch_version : int
        The patch geometry the model was trained on (metadata ``patch_version``, 1 if absent).

    Raises
    ------
    ModelError
        If the file is missing, corrupt, has the wrong input or output shape, names an unknown
        normalisation or patch version, was trained on another patch geometry than
        ``patch_frame`` makes, or has a bad threshold or recommended setting. The message says
        what is wrong and how to fix it.

    Examples
    --------
    >>> clf = PatchClassifier()                       # doctest: +SKIP
    >>> prob = clf.predict(updates.patches)          # doctest: +SKIP
    >>> accepted = prob >= clf.threshold              # doctest: +SKIP
    """

    def __init__(
        self,
        model_path: str | Path | None = None,
        *,
        patch_frame: str | None = None,
        intra_op_num_threads: int = 1,
        batch_size: int = 16384,
    ) -> None:
        import onnxruntime as ort

        if intra_op_num_threads < 1:
            raise ModelError(f"intra_op_num_threads must be >= 1, got {intra_op_num_threads}")
        if batch_size < 1:
            raise ModelError(f"batch_size must be >= 1, got {batch_size}")
        self.path = (Path(model_path) if model_path is not None
                     else default_model_path(patch_frame or "track"))
        proto = _load_proto(self.path)
        self._tail = _input_shape_for(self.path, proto)
        self.metadata = {p.key: p.value for p in proto.metadata_props}
        norm = self.metadata.get("normalisation")
        if norm is None:
            raise ModelError(
                f"classifier model {self.path} does not name its patch normalisation "
                f"(metadata_props 'normalisation'); if it was trained on z = J / max|J| "
                f"patches, add metadata_props normalisation={NORMALISATION!r}; otherwise "
                f"{_FIX_HINT}"
            )
        if norm not in KNOWN_NORMALISATIONS:
            raise ModelError(
                f"classifier model {self.path} was trained with normalisation {norm!r}, which "
                f"this version of aemot does not implement (known: {list(KNOWN_NORMALISATIONS)})"
                f"; upgrade aemot or {_FIX_HINT}"
            )
        self.normalisation = norm
        self.patch_version = self._parse_patch_version(self.metadata.get("patch_version"))
        if patch_frame is not None:
            self.check_patch_frame(patch_frame)
        self.threshold = self._parse_threshold(self.metadata.get("threshold"))
        self._recommended = self._parse_recommended()
        #: How the training chose :attr:`threshold` (metadata ``threshold_rule``, e.g.
        #: ``"f0.5"``); None for models that do not say.
        self.threshold_rule = self.metadata.get("threshold_rule")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(intra_op_num_threads)
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.log_severity_level = 3
        try:
            self._session = ort.InferenceSession(
                proto.SerializeToString(), sess_options=opts, providers=["CPUExecutionProvider"]
            )
        except Exception as e:
            raise ModelError(
                f"onnxruntime cannot load classifier model {self.path}: {e}; {_FIX_HINT}"
            ) from e
        self._input_name = self._session.get_inputs()[0].name
        self._output_name = self._session.get_outputs()[0].name
        self.batch_size = int(batch_size)
        self.intra_op_num_threads = int(intra_op_num_threads)
        logger.info(
            "classifier %s loaded (normalisation %s, patch version %d, threshold %.3f, "
            "threads %d)", self.path, norm, self.patch_version, self.threshold,
            self.intra_op_num_threads,
        )

    def _parse_patch_version(self, raw: str | None) -> int:
        if raw is None:
            return PATCH_VERSION_SENSOR  # models made before version 2 existed
        try:
            v = int(raw)
        except ValueError:
            v = -1
        if v not in PATCH_FRAMES:
            raise ModelError(
                f"classifier model {self.path} was trained on patch version {raw!r}, which this "
                f"version of aemot does not make (known: {sorted(PATCH_FRAMES)}); upgrade aemot "
                f"or {_FIX_HINT}"
            )
        return v

    def check_patch_frame(self, patch_frame: str) -> None:
        """Refuse the model if the tracker's patches have another geometry than its training's.

        Parameters
        ----------
        patch_frame : {"track", "sensor"}
            The tracker's ``validation.patch_frame``.

        Raises
        ------
        ModelError
            The model's ``patch_version`` is not ``patch_version(patch_frame)``; the message
            names both geometries and the two ways out (a matching model, or the matching
            ``validation.patch_frame``).
        """
        want = patch_version(patch_frame)
        if self.patch_version == want:
            return
        own = PATCH_FRAMES[self.patch_version]
        raise ModelError(
            f"classifier model {self.path} was trained on patch version {self.patch_version} "
            f"(validation.patch_frame={own}) but the tracker makes version-{want} patches "
            f"(validation.patch_frame={patch_frame}): the model would misread them. Use a model "
            f"trained on version-{want} patches (omit the model path for the shipped one, or "
            f"retrain with `aemot patches` and `aemot train-classifier` under this "
            f"configuration), or track with --set validation.patch_frame={own}"
        )

    def _parse_recommended(self) -> dict[str, float]:
        out = {}
        for key in RECOMMENDED_KEYS:
            raw = self.metadata.get(key)
            if raw is None:
                continue
            try:
                v = float(raw)
            except ValueError:
                v = math.nan
            if not (v > 0 and math.isfinite(v)):
                raise ModelError(
                    f"classifier model {self.path}: metadata {key} {raw!r} is not a positive "
                    f"number; fix the metadata or {_FIX_HINT}"
                )
            out[key] = v
        return out

    def validation_defaults(self) -> dict[str, float]:
        """The validation settings the model recommends, to apply under the user's own.

        Returns
        -------
        dict
            ``evidence_promote`` / ``evidence_reject`` (``validation`` section) where the
            metadata holds them: the thresholds of the evidence test measured for this model
            (calibrated output, false-promotion rate of whole clutter tracks; the card says
            how). Empty for models that recommend nothing. The decision threshold is
            :attr:`threshold`, applied as before.
        """
        return dict(self._recommended)

    def _parse_threshold(self, raw: str | None) -> float:
        if raw is None:
            logger.warning(
                "classifier model %s has no 'threshold' metadata; using %.2f",
                self.path, DEFAULT_THRESHOLD,
            )
            return DEFAULT_THRESHOLD
        try:
            thr = float(raw)
        except ValueError:
            thr = math.nan
        if not 0.0 < thr < 1.0:
            raise ModelError(
                f"classifier model {self.path}: metadata threshold {raw!r} is not a number in "
                f"(0, 1); fix the metadata or {_FIX_HINT}"
            )
        return thr

    def predict_normalised(self, z: np.ndarray) -> np.ndarray:
        """Probabilities for already-normalised inputs.

        Parameters
        ----------
        z : numpy.ndarray
            float32, shape ``(n, 784)``, the output of
            :func:`~aemot_core.classifier.normalize.normalize_patches`.

        Returns
        -------
        numpy.ndarray
            float32, shape ``(n,)``, probabilities in [0, 1].
        """
        z = np.ascontiguousarray(z, dtype=np.float32)
        if z.ndim != 2 or z.shape[1] != N_INPUTS:
            raise ModelError(f"normalised input must have shape (n, 784), got {z.shape}")
        n = z.shape[0]
        out = np.empty(n, dtype=np.float32)
        for start in range(0, n, self.batch_size):
            block = z[start:start + self.batch_size]
            feed = block.reshape((block.shape[0],) + self._tail)
            res = self._session.run([self._output_name], {self._input_name: feed})[0]
            out[start:start + block.shape[0]] = np.asarray(res, dtype=np.float32).reshape(-1)
        return out

    def predict(self, patches: np.ndarray) -> np.ndarray:
        """Probability that each raw patch shows a real object.

        Parameters
        ----------
        patches : numpy.ndarray
            Raw decayed intensity patches, float, shape ``(n, 28, 28)`` (row = y, column = x)
            as in ``TrackUpdates.patches``; ``(28, 28)`` and ``(n, 784)`` are accepted too.
            ``n`` may be 0.

        Returns
        -------
        numpy.ndarray
            float32, shape ``(n,)``, probabilities in [0, 1]. An all-zero patch (no events
            since the patch was last emptied) carries no evidence of an object and gets 0
            whatever the network says (the C++ reference also answers "not an object" there,
            by way of a NaN input, reference-algorithm §15 B3).
        """
        z = normalize_patches(patches)
        prob = self.predict_normalised(z)
        prob[~z.any(axis=1)] = 0.0
        return prob

    __call__ = predict

    def __repr__(self) -> str:
        return (
            f"PatchClassifier({str(self.path)!r}, normalisation={self.normalisation!r}, "
            f"patch_version={self.patch_version}, threshold={self.threshold:.3f})"
        )


class ConstantClassifier:
    """Control verdict source returning the same probability for every patch (A/B checks).

    Parameters
    ----------
    probability : float
        Value returned for every patch (1.0 = always accept).
    threshold : float
        Exposed like :attr:`PatchClassifier.threshold`.
    """

    def __init__(self, probability: float = 1.0, threshold: float = DEFAULT_THRESHOLD) -> None:
        if not 0.0 <= probability <= 1.0:
            raise ModelError(f"probability must be in [0, 1], got {probability}")
        self.probability = float(probability)
        self.threshold = float(threshold)
        self.metadata: dict[str, str] = {"kind": "constant"}

    def predict(self, patches: np.ndarray) -> np.ndarray:
        """Return ``probability`` for each of the ``n`` patches (float32, shape ``(n,)``)."""
        n = as_patch_stack(patches).shape[0]
        return np.full(n, self.probability, dtype=np.float32)

    __call__ = predict


def classifier_and_config(model_path, make_config):
    """Load the classifier a tracker configuration needs, and that configuration.

    The one place where ``aemot track`` and the tracker service pair a model with a tracker
    configuration: the model is chosen for the configuration's ``validation.patch_frame``
    (when no path is given) and refused if it was trained on another patch geometry; its
    threshold and recommended validation settings go into the configuration.

    Parameters
    ----------
    model_path : str or pathlib.Path or None
        The model; None = the shipped model for the configuration's patch frame.
    make_config : callable
        ``make_config(model_threshold, model_validation) -> AemotConfig``: builds the tracker
        configuration given the model's threshold (float or None) and its recommended
        ``validation`` settings (dict or None; :meth:`PatchClassifier.validation_defaults`),
        applying the caller's own precedence (e.g. :func:`aemot_core.config.tracking_config`).

    Returns
    -------
    (PatchClassifier, AemotConfig)

    Raises
    ------
    ModelError
        The model cannot be loaded or does not fit the configuration's patch geometry.
    ConfigError
        From ``make_config``.
    """
    frame = make_config(None, None).validation.patch_frame
    clf = PatchClassifier(model_path, patch_frame=frame)
    cfg = make_config(float(clf.threshold), clf.validation_defaults() or None)
    clf.check_patch_frame(cfg.validation.patch_frame)
    return clf, cfg
