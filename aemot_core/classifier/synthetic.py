"""Seeded generators of synthetic raw intensity patches (tests, benchmarks, demos).

They imitate what the tracker accumulates (reference-algorithm §8.1): signed event counts on a
28×28 grid centred on the track, multiplied by a decay factor. They are *not* the training data
of the default model (that comes from simulator scenes run through the tracker, see
``aemot_core/classifier/README.md``); they only have to be separable in a plausible way.

* :func:`object_patches` - a small moving blob: a leading lobe of one polarity and a trailing
  lobe of the other, a few pixels apart along a random direction, plus sparse noise events.
* :func:`clutter_patches` - the negatives: uniform noise, long edges crossing the patch, and
  small mixed-polarity flicker without a leading/trailing structure.
"""

from __future__ import annotations

import numpy as np

from aemot_core.outputs import PATCH_SIZE

_C = PATCH_SIZE // 2  # the track centre sits at index [14, 14]


def _splat(patch: np.ndarray, r: np.ndarray, c: np.ndarray, pol: np.ndarray) -> None:
    """Add polarities at rounded (row, col) positions inside the patch (others ignored)."""
    ri = np.floor(r + 0.5).astype(np.int64)
    ci = np.floor(c + 0.5).astype(np.int64)
    ok = (ri >= 0) & (ri < PATCH_SIZE) & (ci >= 0) & (ci < PATCH_SIZE)
    np.add.at(patch, (ri[ok], ci[ok]), pol[ok])


def object_patches(n: int, rng: np.random.Generator) -> np.ndarray:
    """Patches of small moving bipolar blobs (positives).

    Parameters
    ----------
    n : int
        Number of patches.
    rng : numpy.random.Generator
        Source of randomness (the result is a pure function of its state).

    Returns
    -------
    numpy.ndarray
        float32, shape ``(n, 28, 28)``, raw (unnormalised) patches.
    """
    out = np.zeros((n, PATCH_SIZE, PATCH_SIZE), dtype=np.float32)
    for k in range(n):
        theta = rng.uniform(0, 2 * np.pi)
        sep = rng.uniform(1.0, 3.5)          # half distance between the lobes (px)
        sigma = rng.uniform(0.8, 2.2)        # lobe size (px)
        m = int(rng.integers(40, 300))       # events per lobe
        lead = 1.0 if rng.random() < 0.5 else -1.0
        off_r, off_c = rng.normal(0, 0.7, 2)  # the track is never exactly centred
        for sign in (1.0, -1.0):
            r = _C + off_r + sign * sep * np.sin(theta) + rng.normal(0, sigma, m)
            c = _C + off_c + sign * sep * np.cos(theta) + rng.normal(0, sigma, m)
            _splat(out[k], r, c, np.full(m, lead * sign, dtype=np.float32))
        n_noise = int(rng.integers(0, 30))
        _splat(
            out[k],
            rng.uniform(-0.5, PATCH_SIZE - 0.5, n_noise),
            rng.uniform(-0.5, PATCH_SIZE - 0.5, n_noise),
            rng.choice(np.array([-1.0, 1.0], dtype=np.float32), n_noise),
        )
        out[k] *= np.float32(rng.uniform(0.05, 1.0))  # lazy decay factor
    return out


def clutter_patches(n: int, rng: np.random.Generator) -> np.ndarray:
    """Patches of noise and clutter (negatives).

    Parameters
    ----------
    n : int
        Number of patches.
    rng : numpy.random.Generator
        Source of randomness.

    Returns
    -------
    numpy.ndarray
        float32, shape ``(n, 28, 28)``, raw patches; a few of them are all zero.
    """
    out = np.zeros((n, PATCH_SIZE, PATCH_SIZE), dtype=np.float32)
    signs = np.array([-1.0, 1.0], dtype=np.float32)
    for k in range(n):
        kind = rng.integers(0, 4)
        if kind == 0:  # uniform background noise
            m = int(rng.integers(10, 250))
            r = rng.uniform(-0.5, PATCH_SIZE - 0.5, m)
            c = rng.uniform(-0.5, PATCH_SIZE - 0.5, m)
            _splat(out[k], r, c, rng.choice(signs, m))
        elif kind == 1:  # a long edge (moving branch, shadow) crossing the patch
            m = int(rng.integers(100, 500))
            theta = rng.uniform(0, np.pi)
            s = rng.uniform(-20, 20, m)
            w = rng.normal(0, rng.uniform(0.5, 2.0), m) + rng.normal(0, 2.0)
            r = _C + s * np.sin(theta) + w * np.cos(theta)
            c = _C + s * np.cos(theta) - w * np.sin(theta)
            pol = np.full(m, rng.choice(signs), dtype=np.float32)
            _splat(out[k], r, c, pol)
        elif kind == 2:  # flicker: a blob whose events have random polarity
            m = int(rng.integers(40, 400))
            sigma = rng.uniform(0.8, 4.0)
            r = _C + rng.normal(0, sigma, m)
            c = _C + rng.normal(0, sigma, m)
            _splat(out[k], r, c, rng.choice(signs, m))
        # kind == 3: an empty patch (a track that absorbed nothing since its last request)
        out[k] *= np.float32(rng.uniform(0.05, 1.0))
    return out


def labelled_patches(
    n_pos: int, n_neg: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """A shuffled mix of :func:`object_patches` (label 1) and :func:`clutter_patches` (label 0).

    Parameters
    ----------
    n_pos, n_neg : int
        Numbers of positives and negatives.
    seed : int
        Seed of the generator.

    Returns
    -------
    patches : numpy.ndarray
        float32, shape ``(n_pos + n_neg, 28, 28)``.
    labels : numpy.ndarray
        int8, shape ``(n_pos + n_neg,)``, 1 = object, 0 = clutter.
    """
    rng = np.random.default_rng(seed)
    patches = np.concatenate([object_patches(n_pos, rng), clutter_patches(n_neg, rng)])
    labels = np.concatenate([np.ones(n_pos, np.int8), np.zeros(n_neg, np.int8)])
    order = rng.permutation(patches.shape[0])
    return patches[order], labels[order]
