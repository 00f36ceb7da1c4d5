"""Bounded samples of a measurement (latencies) for endless streams.

A service that reports percentiles of a per-message value over its whole run must not keep
every value: a Python list of floats costs 32 bytes a value (pointer + float object) and never
stops growing. Both classes here hold at most ``capacity`` float64 values in one numpy array
(8 bytes a value, allocated once):

* :class:`UniformSample`: a uniform subsample of every value added (percentiles of the whole
  run);
* :class:`RecentSample`: the newest ``capacity`` values (percentiles of the recent past).
"""

from __future__ import annotations

import numpy as np


class UniformSample:
    """Uniform subsample of a stream of values in bounded memory.

    Keeps every ``stride``-th value added; when ``capacity`` values are held it drops every
    other one and doubles ``stride``, so the kept values stay evenly spread over everything
    added (at least ``capacity // 2`` of them once that many were added).

    Parameters
    ----------
    capacity : int
        Most values held (even, >= 2).
    """

    def __init__(self, capacity: int = 200_000) -> None:
        if capacity < 2 or capacity % 2:
            raise ValueError(f"capacity must be an even number >= 2, got {capacity}")
        self._buf = np.empty(capacity, np.float64)
        self._n = 0
        self.seen = 0
        self.stride = 1

    def add(self, value: float) -> None:
        """Offer one value (kept if it falls on the stride)."""
        self.seen += 1
        if self.seen % self.stride:
            return
        self._buf[self._n] = value
        self._n += 1
        if self._n == self._buf.shape[0]:
            half = self._n // 2
            self._buf[:half] = self._buf[1:self._n:2].copy()
            self._n = half
            self.stride *= 2

    def values(self) -> np.ndarray:
        """The values held, oldest first (a view: copy it to keep it past the next add)."""
        return self._buf[:self._n]

    def __len__(self) -> int:
        return self._n


class RecentSample:
    """The newest ``capacity`` values of a stream (a ring buffer).

    Parameters
    ----------
    capacity : int
        Most values held (>= 1).
    """

    def __init__(self, capacity: int = 100_000) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self._buf = np.empty(capacity, np.float64)
        self._n = 0
        self._next = 0

    def add(self, value: float) -> None:
        """Add one value (replacing the oldest when full)."""
        self._buf[self._next] = value
        self._next = (self._next + 1) % self._buf.shape[0]
        self._n = min(self._n + 1, self._buf.shape[0])

    def values(self) -> np.ndarray:
        """The values held (in no particular order; a view when not yet full)."""
        return self._buf[:self._n]

    def __len__(self) -> int:
        return self._n
