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

from enum import IntEnum
from typing import NamedTuple

import numpy as np

from aemot_core.ekf import OP, OX, ROW_LEN
from aemot_core.outputs import PATCH_SIZE

class SC(IntEnum):
    """Indices into the int64 scalar array ``sc`` (stream clocks, counters, list sizes)."""

    NEXT_ID = 0
    N_UNASSOC = 1
    NEXT_SAMPLE = 2
    NEXT_EVAL = 3
    EVENT_INDEX = 4
    N_LIVE = 5
    N_FREE = 6
    STARTED = 7
    LAST_T = 8
    CREATED = 9
    PROMOTED = 10
    DELETED = 11
    REQUESTS = 12
    DETECT_ATTEMPTS = 13
    UPDATES = 14
    PREDICT_ONLY = 15
    UNASSOCIATED = 16
    VERDICTS = 17
    VERDICTS_STALE = 18
    MIN_DEADLINE = 19  # µs, no timeout can fire at an evaluation tick <= this (a lower bound)
    NEXT_CROWD = 20    # µs, next crowding tick
    COASTED = 21       # events given predict-only to a crowded valid track
    N_COARSE = 22      # tracks listed in coarse cells
    N_OVERFLOW = 23    # tracks in the overflow list
    BG_T0 = 24         # µs, start of the current block of the background-rate estimate
    BG_COUNT = 25      # unassociated events in that block
    BG_RATE_MHZ = 26   # background rate: unassociated events per second x 1000 (EMA over blocks)
    REACQUIRED = 27    # lost valid tracks continued by a promoted candidate
    DEL_BASE = 32      # + Reason value: deletions by reason


SC_SIZE = 64


class TI(IntEnum):
    """Columns of the per-track int64 table ``ti``."""

    STATUS = 0     # TrackStatus
    TID = 1        # track id, unique over the stream
    TLAST = 2      # µs, last predict/update or clock refresh
    TCREATED = 3   # µs
    NEV = 4        # events given to the track
    NSINCE = 5     # events since the last patch request
    RHEAD = 6      # ring buffer: next write position
    RCOUNT = 7     # ring buffer: entries held
    PTAU = 8       # µs, patch decay reference time
    PN = 9         # events added to the patch
    VHEAD = 10     # verdict FIFO: next write position
    VCOUNT = 11    # verdict FIFO: entries held
    REQSEQ = 12    # patch requests issued
    CELL = 13      # grid cell, -1 = not in the grid
    NXT = 14       # next slot in the cell list
    PRV = 15       # previous slot in the cell list
    LIVEPOS = 16   # position in the live list
    CROWDED = 17   # valid track whose gate overlapped another valid gate at the last crowding tick
    MODEPIX = 18   # the Boyer-Moore majority candidate among the pixels (y * width + x) of its events
    MODEHITS = 19  # events on MODEPIX since it became the candidate (its vote count is MODEHITS - others)
    TVERDICT = 20  # µs, time of the last rule verdict
    MODEVOTE = 21  # the Boyer-Moore vote of MODEPIX
    TLOST = 22     # µs, when a valid track timed out and became LOST (re-acquisition)
    LOSTWHY = 23   # the Reason it became LOST for: its deletion reason if never re-acquired


N_TI = 24


class TF(IntEnum):
    """Columns of the per-track float64 table ``tf`` after the EKF row of :mod:`aemot_core.ekf`.

    A row is: the EKF row (state ``IX_*``, covariance at ``OP``, scratch), these floats, the
    intensity patch at ``OPATCH`` and the ring buffer at ``ORING``.
    """

    DTMEAN = ROW_LEN + 0   # s, EMA of the inter-event time; < 0 = unset
    GR = ROW_LEN + 1       # px, bounding radius of the gate + |Δ| (the gate form is in ``ta``)
    ER = ROW_LEN + 2       # px, dynamic Euclidean radius (gate = 'euclidean')
    S1 = ROW_LEN + 3       # px², Σ u_j1² over the ring entries the next update's G uses
    S2 = ROW_LEN + 4       # px², Σ u_j2² (running sums, recomputed exactly at every wrap)
    COS = ROW_LEN + 5      # cos θ_c, sin θ_c, θ_c: the orientation whose cos/sin are known
    SIN = ROW_LEN + 6
    THC = ROW_LEN + 7
    EVIDENCE = ROW_LEN + 8   # accumulated log-likelihood ratio of the verdicts (promotion='evidence')
    YOUNG_R = ROW_LEN + 9    # px, the young-candidate gate radius
    DTFAST = ROW_LEN + 10    # s, fast EMA (weight 1/10) of the inter-event time: the recent rate


OPATCH = ROW_LEN + 11     # intensity patch J, 28 x 28 row-major
ORING = OPATCH + PATCH_SIZE * PATCH_SIZE   # ring buffer: (u1², u2²) pairs
N_TF_FIXED = ORING

# the verdict FIFO lives in ``ti`` after the scalar columns
OV = N_TI


class TA(IntEnum):
    """Columns of the association mirror ``ta`` (float64, one 64-byte cache line per track).

    All that the per-event grid walk reads of a track, including the cell-list link. Written
    by :func:`aemot_core.kernel.association._refresh_gate` (which runs after every change of a
    track's position, polarity offset, gate, status or event count) and by the grid list
    operations. Position, offset and link are copies of ``tf`` / ``ti`` values, but a ``tf``
    row is ~8.5 KB (EKF row, patch, ring): on a crowded scene reading them there cost several
    cache and TLB misses per visited track. The gate form e'Me is kept only here.
    """

    X = 0          # px, centre
    Y = 1
    DX = 2         # px, polarity offset Δ
    DY = 3
    GA = 4         # gate quadratic form e'Me: M11 (a young candidate: its radius squared)
    GB = 5         # M12
    GC = 6         # M22
    LINK = 7       # 4 * (next slot in the cell list, = TI.NXT) + gate kind (GateKind), as a float


N_TA = 8


class GateKind(IntEnum):
    """Which gate a track's association uses (the low 2 bits of ``TA.LINK``)."""

    YOUNG = 0       # young candidate: a radius of its own (TF.YOUNG_R)
    CANDIDATE = 1   # candidate gate
    VALID = 2       # valid gate


class TrackBank(NamedTuple):
    """Per-track state in four arrays (N = capacity, L = ring length, B = verdict buffer size).

    numba reference-counts every array passed to a function call, at every call: a helper
    taking fourteen arrays costs ~0.2 µs a call. So per-track state is packed into one int64
    table ``ti`` (columns :class:`TI`, then the verdict FIFO at ``OV``), one float64 table
    ``tf`` (EKF row, then :class:`TF`, the patch at ``OPATCH`` and the ring at ``ORING``), the
    association mirror ``ta`` (columns :class:`TA`, one cache line per track) and one int64
    ``grid`` vector (cell heads, free stack, live list). The properties below are views.
    """

    ti: np.ndarray     # int64 (N, N_TI + B)
    tf: np.ndarray     # float64 (N, ORING + 2 L)
    ta: np.ndarray     # float64 (N, N_TA), 64-byte aligned
    grid: np.ndarray   # int64 (n_cells + 1 + 2 N,)
    n_cells: int

    @property
    def status(self) -> np.ndarray:
        return self.ti[:, TI.STATUS]

    @property
    def tid(self) -> np.ndarray:
        return self.ti[:, TI.TID]

    @property
    def x(self) -> np.ndarray:
        return self.tf[:, OX:OX + 10]

    @property
    def P(self) -> np.ndarray:
        return self.tf[:, OP:OP + 100].reshape(-1, 10, 10)

    @property
    def patch(self) -> np.ndarray:
        return self.tf[:, OPATCH:ORING].reshape(-1, PATCH_SIZE, PATCH_SIZE)

    @property
    def ring(self) -> np.ndarray:
        return self.tf[:, ORING:].reshape(self.tf.shape[0], -1, 2)

    @property
    def vbuf(self) -> np.ndarray:
        return self.ti[:, OV:]

    @property
    def cell_head(self) -> np.ndarray:
        return self.grid[: self.n_cells + 1]

    @property
    def free(self) -> np.ndarray:
        n = self.ti.shape[0]
        return self.grid[self.n_cells + 1: self.n_cells + 1 + n]

    @property
    def live(self) -> np.ndarray:
        n = self.ti.shape[0]
        return self.grid[self.n_cells + 1 + n:]


#: the coarse grid's cell is this many fine cells wide
COARSE = 4


def grid_shape(width: int, height: int, cell_px: int) -> tuple[int, int]:
    """Number of fine grid cells along x and y."""
    return (width + cell_px - 1) // cell_px, (height + cell_px - 1) // cell_px


def n_grid_cells(width: int, height: int, cell_px: int) -> int:
    """Fine plus coarse cells (the overflow list is the next index)."""
    ncx, ncy = grid_shape(width, height, cell_px)
    mcx, mcy = grid_shape(width, height, cell_px * COARSE)
    return ncx * ncy + mcx * mcy


def make_track_bank(capacity: int, ring_len: int, buffer_size: int, width: int, height: int,
                    cell_px: int) -> TrackBank:
    """Allocate an empty track bank (all slots free)."""
    n = capacity
    n_cells = n_grid_cells(width, height, cell_px)
    ti = np.zeros((n, N_TI + buffer_size), np.int64)
    ti[:, TI.CELL] = -1
    ti[:, TI.NXT] = -1
    ti[:, TI.PRV] = -1
    ti[:, TI.LIVEPOS] = -1
    tf = np.zeros((n, ORING + 2 * ring_len), np.float64)
    tf[:, TF.DTMEAN] = -1.0
    # the mirror starts on a cache-line boundary, so that each row is exactly one line
    raw = np.zeros(n * N_TA + 8, np.float64)
    skip = (-raw.ctypes.data % 64) // 8
    ta = raw[skip: skip + n * N_TA].reshape(n, N_TA)
    ta[:, TA.LINK] = -4.0  # no next slot
    grid = np.full(n_cells + 1 + 2 * n, -1, np.int64)
    # free stack (pop from the end: slot 0 is used first)
    grid[n_cells + 1: n_cells + 1 + n] = np.arange(n - 1, -1, -1, dtype=np.int64)
    return TrackBank(ti=ti, tf=tf, ta=ta, grid=grid, n_cells=n_cells)


def make_scalars(capacity: int) -> np.ndarray:
    """The int64 scalar state array (indexed by :class:`SC`)."""
    sc = np.zeros(SC_SIZE, np.int64)
    sc[SC.NEXT_ID] = 1
    sc[SC.N_FREE] = capacity
    return sc
