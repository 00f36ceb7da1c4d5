"""Invariants of the one patch normalisation."""

from __future__ import annotations

import numpy as np
import pytest

from aemot_core.classifier import normalize_patches
from aemot_core.classifier.synthetic import labelled_patches
from aemot_core.errors import InputError


def test_range_shape_dtype_and_max_abs_is_one(rng):
    patches = rng.normal(0, 5, (50, 28, 28)).astype(np.float32)
    z = normalize_patches(patches)
    assert z.shape == (50, 784) and z.dtype == np.float32
    assert np.abs(z).max() <= 1.0
    np.testing.assert_allclose(np.abs(z).max(axis=1), 1.0, rtol=0, atol=1e-7)


def test_scale_invariant_and_sign_preserving(rng):
    patches, _ = labelled_patches(20, 20, seed=1)
    z = normalize_patches(patches)
    for k in (1e-6, 0.37, 12.0, 3e4):
        np.testing.assert_allclose(normalize_patches(patches * k), z, atol=1e-6)
    np.testing.assert_array_equal(np.sign(z), np.sign(patches.reshape(-1, 784)))
    np.testing.assert_allclose(normalize_patches(-patches), -z, atol=0)


def test_empty_patch_is_zero_not_nan():
    z = normalize_patches(np.zeros((3, 28, 28), np.float32))
    assert np.isfinite(z).all() and not z.any()


def test_non_finite_entries_count_as_zero():
    p = np.zeros((2, 28, 28), np.float32)
    p[0, 3, 4] = np.nan
    p[0, 14, 14] = 2.0
    p[1, 0, 0] = np.inf
    z = normalize_patches(p)
    assert np.isfinite(z).all()
    assert z[0, 14 * 28 + 14] == 1.0 and z[0, 3 * 28 + 4] == 0.0
    assert not z[1].any()


def test_golden_patch_row_major_layout():
    # Row = y, column = x: J[r, c] lands at 28 r + c.
    p = np.zeros((28, 28), np.float32)
    p[14, 15] = 4.0      # one pixel right of the centre
    p[13, 14] = -2.0     # one pixel above the centre
    p[0, 27] = 1.0
    z = normalize_patches(p)
    expected = np.zeros(784, np.float32)
    expected[14 * 28 + 15] = 1.0
    expected[13 * 28 + 14] = -0.5
    expected[27] = 0.25
    np.testing.assert_array_equal(z[0], expected)


def test_accepted_shapes_agree_and_input_untouched(rng):
    p = rng.normal(size=(4, 28, 28)).astype(np.float32)
    keep = p.copy()
    a = normalize_patches(p)
    np.testing.assert_array_equal(a, normalize_patches(p.reshape(4, 784)))
    np.testing.assert_array_equal(a[1:2], normalize_patches(p[1]))
    np.testing.assert_array_equal(a, normalize_patches(p.astype(np.float64)))
    np.testing.assert_array_equal(p, keep)
    assert normalize_patches(np.zeros((0, 28, 28))).shape == (0, 784)


def test_idempotent(rng):
    z = normalize_patches(rng.normal(size=(5, 28, 28)))
    np.testing.assert_allclose(normalize_patches(z), z, atol=1e-7)


@pytest.mark.parametrize("shape", [(28,), (27, 28), (3, 28, 27), (3, 783), (2, 1, 28, 28)])
def test_wrong_shape_is_an_input_error(shape):
    with pytest.raises(InputError, match="shape"):
        normalize_patches(np.zeros(shape, np.float32))
