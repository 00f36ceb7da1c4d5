"""Optional input filters for real sensors: a refractory period and hot-pixel suppression.

Both run on validated columns before the tracker kernel (:meth:`aemot_core.tracker.Tracker.prepare`)
and carry their state across batches, so the result does not depend on how a stream is cut.
A filtered event is treated like a dropped one: it never reaches the kernel, its assignment is
-2 and it is counted in the tracker's ``stats["filtered"]``.

* **Refractory period** (``input_filter.refractory_us``): an event is dropped when the same pixel
  (either polarity) had a *kept* event less than this long ago. A pixel that fires continuously
  still passes one event per period; bursts of one edge crossing collapse to one event.
* **Hot pixels** (``input_filter.hot_pixel_rate_hz``): event time is cut into blocks of
  ``HOT_BLOCK_US``; at the end of a block a pixel whose rate over the block reached the threshold
  is hot for the next block, and stays hot while its rate stays above half of it. Events of a
  hot pixel are dropped (they are still counted, so a pixel that calms down is released). A
  moving object's pixels fire only while it passes, so only pixels that fire for a whole block
  are caught; the first block of a stream passes hot pixels through (the tracker's
  ``validation.max_pixel_share`` keeps them from becoming valid tracks).
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numba import njit

from aemot_core._jitcache import KERNEL

#: length (µs of event time) of the blocks over which pixel rates are measured
HOT_BLOCK_US = 200_000
#: ``last_t`` value of a pixel with no kept event yet
NEVER = -(1 << 62)


class FS(IntEnum):
    """Indices into the filter's int64 state vector."""

    BLOCK_T0 = 0     # µs, start of the current hot-pixel block
    STARTED = 1      # a first event has been seen
    REFRACTORY = 2   # events dropped by the refractory period
    HOT = 3          # events dropped as a hot pixel's
    HOT_PIXELS = 4   # pixels flagged hot now


FS_SIZE = 8


class FilterState:
    """The per-pixel maps and counters of the input filters of one stream."""

    def __init__(self, width: int, height: int):
        self.last_t = np.full((height, width), NEVER, np.int64)
        self.counts = np.zeros((height, width), np.int32)
        self.hot = np.zeros((height, width), np.uint8)
        self.st = np.zeros(FS_SIZE, np.int64)

    def stats(self) -> dict[str, int]:
        """Events dropped so far by each filter and the pixels now flagged hot."""
        return {"refractory": int(self.st[FS.REFRACTORY]), "hot_pixel": int(self.st[FS.HOT]),
                "hot_pixels_now": int(self.st[FS.HOT_PIXELS])}


@njit(**KERNEL)
def _close_block(counts, hot, rate_hz, span_us, st):
    """End a hot-pixel block of ``span_us``: flag or release every pixel, reset the counts.

    Modifies ``counts`` (zeroed), ``hot`` and ``st[FS.HOT_PIXELS]``.
    """
    on = rate_hz * span_us * 1e-6
    off = 0.5 * on
    h, w = counts.shape
    n_hot = 0
    for y in range(h):
        for x in range(w):
            c = counts[y, x]
            if hot[y, x] != 0:
                if c < off:
                    hot[y, x] = 0
            elif c >= on:
                hot[y, x] = 1
            if hot[y, x] != 0:
                n_hot += 1
            counts[y, x] = 0
    st[FS.HOT_PIXELS] = n_hot


@njit(**KERNEL)
def filter_events(x, y, t, refractory_us, hot_rate_hz, last_t, counts, hot, st, keep):
    """Decide, event by event, which of the columns ``x, y, t`` pass the input filters.

    ``refractory_us`` <= 0 and ``hot_rate_hz`` <= 0 switch the filters off. Writes ``keep``
    (bool, one per event); modifies the filter state (``last_t``, ``counts``, ``hot``, ``st``).
    Returns the number of events kept.
    """
    n_keep = 0
    for k in range(x.shape[0]):
        xi = x[k]
        yi = y[k]
        tk = t[k]
        if hot_rate_hz > 0.0:
            if st[FS.STARTED] == 0:
                st[FS.STARTED] = 1
                st[FS.BLOCK_T0] = tk
            elif tk - st[FS.BLOCK_T0] >= HOT_BLOCK_US:
                _close_block(counts, hot, hot_rate_hz, tk - st[FS.BLOCK_T0], st)
                st[FS.BLOCK_T0] = tk
            if counts[yi, xi] < 2_000_000_000:
                counts[yi, xi] += 1
            if hot[yi, xi] != 0:
                keep[k] = False
                st[FS.HOT] += 1
                continue
        if refractory_us > 0:
            if tk - last_t[yi, xi] < refractory_us:
                keep[k] = False
                st[FS.REFRACTORY] += 1
                continue
            last_t[yi, xi] = tk
        keep[k] = True
        n_keep += 1
    return n_keep
