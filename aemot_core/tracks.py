"""Track state as a struct of fixed-capacity arrays (the "track bank").

One slot per track, ``capacity = detector.max_tracks``. A slot's ``status`` is
:class:`~aemot_core.outputs.TrackStatus` (EMPTY / CANDIDATE / VALID); freed slots are reused
through a free stack, track ids are never reused. Live slots are also kept in a compact
``live`` list (swap-remove) so that periodic work costs O(live tracks), and in a uniform
spatial grid (linked lists per cell) so that association costs O(tracks nearby). The grid never
changes results: a track sits in the cell of its centre when its whole gate (plus its polarity
offset) fits within one cell, otherwise in an overflow list that every event scans.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from aemot_core.outputs import PATCH_SIZE

# indices into the int64 scalar array ``sc``
SC_NEXT_ID = 0
SC_N_UNASSOC = 1
SC_NEXT_SAMPLE = 2
SC_NEXT_EVAL = 3
SC_EVENT_INDEX = 4
SC_N_LIVE = 5
SC_N_FREE = 6
SC_STARTED = 7
SC_LAST_T = 8
SC_CREATED = 9
SC_PROMOTED = 10
SC_DELETED = 11
SC_REQUESTS = 12
SC_DETECT_ATTEMPTS = 13
SC_UPDATES = 14
SC_PREDICT_ONLY = 15
SC_UNASSOCIATED = 16
SC_VERDICTS = 17
SC_VERDICTS_STALE = 18
SC_DEL_BASE = 32  # + Reason value
SC_SIZE = 64


# columns of the per-track int64 table ``ti``
I_STATUS = 0     # TrackStatus
I_TID = 1        # track id, unique over the stream
I_TLAST = 2      # µs, last predict/update or clock refresh
I_TCREATED = 3   # µs
I_NEV = 4        # events given to the track
I_NSINCE = 5     # events since the last patch request
I_RHEAD = 6      # ring buffer: next write position
I_RCOUNT = 7     # ring buffer: entries held
I_PTAU = 8       # µs, patch decay reference time
I_PN = 9         # events added to the patch
I_VHEAD = 10     # verdict FIFO: next write position
I_VCOUNT = 11    # verdict FIFO: entries held
I_REQSEQ = 12    # patch requests issued
I_CELL = 13      # grid cell, -1 = not in the grid
I_NXT = 14       # next slot in the cell list
I_PRV = 15       # previous slot in the cell list
I_LIVEPOS = 16   # position in the live list
N_TI = 17

# columns of the per-track float64 table ``tf``
F_DTMEAN = 0     # s, EMA of the inter-event time; < 0 = unset
F_GA = 1         # gate quadratic form e'Me: M11
F_GB = 2         # M12
F_GC = 3         # M22
F_GR = 4         # px, bounding radius of the gate + |Δ|
F_ER = 5         # px, dynamic Euclidean radius (gate = 'euclidean')
N_TF = 6


class TrackBank(NamedTuple):
    """Per-track arrays (N = capacity, L = ring length, B = verdict buffer size).

    Scalars per track are packed into two tables (``ti`` int64, ``tf`` float64, columns
    ``I_*`` / ``F_*``) because numba reference-counts every array of a tuple it passes around:
    a handful of arrays passed individually is ~50x cheaper per call than a tuple of thirty.
    """

    ti: np.ndarray         # int64 (N, N_TI)
    tf: np.ndarray         # float64 (N, N_TF)
    x: np.ndarray          # float64 (N, 10) EKF state
    P: np.ndarray          # float64 (N, 10, 10) covariance
    ring: np.ndarray       # float64 (N, L, 2) body-frame squared residuals u1², u2²
    patch: np.ndarray      # float64 (N, 28, 28) intensity patch J
    vbuf: np.ndarray       # int8 (N, B) verdict FIFO (0/1)
    cell_head: np.ndarray  # int64 (n_cells + 1,) first slot per cell; last = overflow list
    free: np.ndarray       # int64 (N,) free-slot stack
    live: np.ndarray       # int64 (N,) compact list of live slots

    @property
    def status(self) -> np.ndarray:
        return self.ti[:, I_STATUS]

    @property
    def tid(self) -> np.ndarray:
        return self.ti[:, I_TID]


def grid_shape(width: int, height: int, cell_px: int) -> tuple[int, int]:
    """Number of grid cells along x and y."""
    return (width + cell_px - 1) // cell_px, (height + cell_px - 1) // cell_px


def make_track_bank(capacity: int, ring_len: int, buffer_size: int, width: int, height: int,
                    cell_px: int) -> TrackBank:
    """Allocate an empty track bank (all slots free)."""
    n = capacity
    ncx, ncy = grid_shape(width, height, cell_px)
    ti = np.zeros((n, N_TI), np.int64)
    ti[:, I_CELL] = -1
    ti[:, I_NXT] = -1
    ti[:, I_PRV] = -1
    ti[:, I_LIVEPOS] = -1
    tf = np.zeros((n, N_TF), np.float64)
    tf[:, F_DTMEAN] = -1.0
    return TrackBank(
        ti=ti,
        tf=tf,
        x=np.zeros((n, 10), np.float64),
        P=np.zeros((n, 10, 10), np.float64),
        ring=np.zeros((n, ring_len, 2), np.float64),
        patch=np.zeros((n, PATCH_SIZE, PATCH_SIZE), np.float64),
        vbuf=np.zeros((n, buffer_size), np.int8),
        cell_head=np.full(ncx * ncy + 1, -1, np.int64),
        # pop from the end: slot 0 is used first
        free=np.arange(n - 1, -1, -1, dtype=np.int64),
        live=np.full(n, -1, np.int64),
    )


def make_scalars(capacity: int) -> np.ndarray:
    """The int64 scalar state array (see ``SC_*``)."""
    sc = np.zeros(SC_SIZE, np.int64)
    sc[SC_NEXT_ID] = 1
    sc[SC_N_FREE] = capacity
    return sc
