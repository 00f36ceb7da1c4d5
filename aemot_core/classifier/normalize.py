"""The one patch normalisation, shared by dataset building, training and inference.

The tracker hands out raw decayed intensity patches :math:`J` (float32, shape ``(28, 28)``,
row = y, column = x, track centre at ``[14, 14]``; reference-algorithm §8.1). The classifier
sees

.. math:: z = J / \\max_{r,c} |J_{rc}| \\in [-1, 1],

flattened row-major (element ``28 r + c``). This equals the C++ reference's
``J/(2m) + 0.5`` followed by ``(v - 0.5) / 0.5`` (the same map, without the round trip).

Two deliberate departures from the reference:

* an all-zero patch gives :math:`z = 0` (the reference divides by zero and feeds NaN to the
  network, §15 B3);
* non-finite entries (which the tracker never produces) count as 0 instead of poisoning the
  whole patch.

The normalisation is versioned: :data:`NORMALISATION` is written into every model's metadata
and :class:`~aemot_core.classifier.model.PatchClassifier` refuses a model whose normalisation
it does not implement. Change the maths here only together with a new version name.
"""

from __future__ import annotations

import numpy as np

from aemot_core.errors import InputError
from aemot_core.outputs import PATCH_SIZE

#: Name of the normalisation implemented by :func:`normalize_patches` (stored in models).
NORMALISATION = "maxabs-v1"

#: Normalisations this code can apply (a model naming another one is refused).
KNOWN_NORMALISATIONS = (NORMALISATION,)

#: Number of network inputs (28 * 28).
N_INPUTS = PATCH_SIZE * PATCH_SIZE

#: How a flattened patch is laid out; stored in model metadata.
INPUT_LAYOUT = "z[28*r + c] = J[r, c] / max|J|; r = row = y, c = column = x; centre [14, 14]"


def as_patch_stack(patches: np.ndarray) -> np.ndarray:
    """Coerce raw patches to a float32 array of shape ``(n, 784)`` (no scaling).

    Parameters
    ----------
    patches : array_like
        One patch ``(28, 28)``, a stack ``(n, 28, 28)``, or already flattened ``(n, 784)``.

    Returns
    -------
    numpy.ndarray
        float32, shape ``(n, 784)``, C-contiguous (a copy when a conversion was needed).

    Raises
    ------
    InputError
        If the shape is none of the above.
    """
    a = np.asarray(patches)
    if a.dtype.kind not in "fiub":
        raise InputError(f"patches must be numeric, got dtype {a.dtype}")
    if a.ndim == 2 and a.shape == (PATCH_SIZE, PATCH_SIZE):
        a = a.reshape(1, N_INPUTS)
    elif a.ndim == 3 and a.shape[1:] == (PATCH_SIZE, PATCH_SIZE):
        a = a.reshape(a.shape[0], N_INPUTS)
    elif not (a.ndim == 2 and a.shape[1] == N_INPUTS):
        raise InputError(
            f"patches must have shape (28, 28), (n, 28, 28) or (n, 784); got {a.shape}"
        )
    return np.ascontiguousarray(a, dtype=np.float32)


def normalize_patches(patches: np.ndarray) -> np.ndarray:
    """Normalise raw intensity patches for the classifier (THE one normalisation).

    Parameters
    ----------
    patches : array_like
        Raw decayed intensity patches :math:`J`: ``(28, 28)``, ``(n, 28, 28)`` or ``(n, 784)``,
        any real dtype; row = y, column = x.

    Returns
    -------
    numpy.ndarray
        float32, shape ``(n, 784)``, values in ``[-1, 1]``: each patch divided by its largest
        absolute value, flattened row-major. All-zero patches (and non-finite entries) give 0;
        never NaN. Scale-invariant: ``normalize_patches(k * J) == normalize_patches(J)`` for
        ``k > 0``.

    Raises
    ------
    InputError
        If the shape is not one of the accepted ones.
    """
    a = as_patch_stack(patches)  # may be the caller's memory: never written to
    if not np.isfinite(a).all():
        a = np.where(np.isfinite(a), a, np.float32(0.0))
    m = np.abs(a).max(axis=1, keepdims=True) if a.shape[0] else np.zeros((0, 1), np.float32)
    z = np.zeros_like(a)
    # Divide only where the patch has content: an empty patch stays exactly 0 (REF bug B3).
    np.divide(a, m, out=z, where=m > 0)
    # Float rounding can leave |z| a hair above 1 for subnormal maxima; clip keeps the contract.
    np.clip(z, -1.0, 1.0, out=z)
    return z
