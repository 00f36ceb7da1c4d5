"""The streaming tracker: ``Tracker(config).process(events) -> TrackUpdates``.

The only stateful wrapper around the numba driver (:mod:`aemot_core.kernel`). It validates
input, owns the preallocated state (detector maps, track bank, scalars, output buffers), and
turns driver output into :class:`TrackUpdates`. It never calls a classifier: in
``validation.mode = "classifier"`` it emits *patch requests*; verdicts come back through
:meth:`Tracker.apply_verdicts` whenever they arrive (possibly much later, possibly never).

Processing a stream in one call or split at arbitrary points gives identical results.
Memory is fixed at construction (maps ~ 22 bytes/pixel, ~ 11 KB per track slot) and does not
grow with stream length.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from aemot_core import kernel as K
from aemot_core.config import AemotConfig
from aemot_core.detector import N_SEED, make_detector_maps, seed_scratch
from aemot_core.errors import ConfigError, InputError
from aemot_core.kernel import Count, Stop
from aemot_core.outputs import (
    LIFECYCLE_DTYPE, PATCH_REQUEST_DTYPE, PATCH_SIZE, SAMPLE_DTYPE, Reason, TrackStatus, concat_rows,
    copy_rows,
)
from aemot_core.params import pack_params
from aemot_core.prefilter import FilterState, filter_events
from aemot_core.tracks import SC, make_scalars, make_track_bank
from aemot_core.validate import DropCounts, EventColumns, check_events

log = logging.getLogger(__name__)

@dataclass
class TrackUpdates:
    """What one call produced.

    Attributes
    ----------
    samples : SAMPLE_DTYPE (n,)
        Track states at sample ticks, sorted by (t_us, track_id).
    lifecycle : LIFECYCLE_DTYPE (m,)
        Create / promote / delete rows in the order they happened.
    requests : PATCH_REQUEST_DTYPE (r,)
        Patch requests, in order.
    patches : float32 (r, 28, 28)
        Raw decayed intensity patches of the requests (row = y, column = x, centre [14, 14]).
    assignments : int64 (n_input,) or None
        Per input event: id of the track it updated, 0 = unassociated, -1 = several tracks
        (predict-only), -2 = dropped by validation. Only with ``output.record_assignments``.
    n_events : int
        Input events consumed (accepted + dropped).
    """

    samples: np.ndarray = field(default_factory=lambda: np.zeros(0, SAMPLE_DTYPE))
    lifecycle: np.ndarray = field(default_factory=lambda: np.zeros(0, LIFECYCLE_DTYPE))
    requests: np.ndarray = field(default_factory=lambda: np.zeros(0, PATCH_REQUEST_DTYPE))
    patches: np.ndarray = field(
        default_factory=lambda: np.zeros((0, PATCH_SIZE, PATCH_SIZE), np.float32))
    assignments: np.ndarray | None = None
    n_events: int = 0

    @staticmethod
    def concat(parts: list["TrackUpdates"]) -> "TrackUpdates":
        """Merge several updates in order."""
        if not parts:
            return TrackUpdates()
        if len(parts) == 1:
            return parts[0]
        assigns = [p.assignments for p in parts if p.assignments is not None]
        return TrackUpdates(
            samples=concat_rows([p.samples for p in parts], SAMPLE_DTYPE),
            lifecycle=concat_rows([p.lifecycle for p in parts], LIFECYCLE_DTYPE),
            requests=concat_rows([p.requests for p in parts], PATCH_REQUEST_DTYPE),
            patches=np.concatenate([p.patches for p in parts]),
            assignments=np.concatenate(assigns) if assigns else None,
            n_events=sum(p.n_events for p in parts),
        )


# shared empty outputs (read-only, so that no caller can be surprised by the sharing)
_NO_LIFE = np.zeros(0, LIFECYCLE_DTYPE)
_NO_REQUESTS = np.zeros(0, PATCH_REQUEST_DTYPE)
_NO_PATCHES = np.zeros((0, PATCH_SIZE, PATCH_SIZE), np.float32)
for _a in (_NO_LIFE, _NO_REQUESTS, _NO_PATCHES):
    _a.flags.writeable = False


class Tracker:
    """Asynchronous multi-object tracker over an event stream.

    Parameters
    ----------
    config : AemotConfig, optional
        Defaults to the paper's bee configuration.
    width, height : int
        Sensor size (px).
    on_invalid : {"raise", "drop"}
        What to do with bad events: raise :class:`InputError` (default) or drop and count
        them (``stats["dropped"]``).

    Examples
    --------
    >>> tr = Tracker(width=1280, height=720)            # doctest: +SKIP
    >>> upd = tr.process(events)                        # doctest: +SKIP
    >>> tr.apply_verdicts(upd.requests["track_id"], probs)   # doctest: +SKIP
    """

    def __init__(self, config: AemotConfig | None = None, width: int = 1280, height: int = 720,
                 on_invalid: str = "raise") -> None:
        if config is None:
            config = AemotConfig()
        if not isinstance(config, AemotConfig):
            raise ConfigError(f"config must be an AemotConfig, got {type(config).__name__}; "
                              f"build one with aemot_core.config.load_config()")
        if not (isinstance(width, (int, np.integer)) and isinstance(height, (int, np.integer))
                and 0 < width <= 65535 and 0 < height <= 65535):
            raise ConfigError(f"sensor size must be positive integers <= 65535, got "
                              f"{width!r} x {height!r}")
        if on_invalid not in ("raise", "drop"):
            raise ConfigError(f"on_invalid must be 'raise' or 'drop', got {on_invalid!r}")
        self.config = config
        self.width = int(width)
        self.height = int(height)
        self.on_invalid = on_invalid
        self._pi, self._pf = pack_params(config, self.width, self.height)
        cap = config.detector.max_tracks
        self._maps = make_detector_maps(self.width, self.height)
        self._matched = np.empty(2 * config.association.max_matches, np.int64)  # kernel scratch
        # scratch of the footprint seed (ages and pixels of its largest window), the Seed vector
        self._ages = seed_scratch(config.detector.seed_max_radius_px)
        self._seed = np.zeros(N_SEED, np.float64)
        self._bank = make_track_bank(cap, config.filter.ring_buffer_len,
                                     config.validation.buffer_size, self.width, self.height,
                                     config.association.grid_cell_px)
        self._sc = make_scalars(cap)
        self._samples = np.zeros(max(65536, 4 * cap), SAMPLE_DTYPE)
        self._life = np.zeros(max(8192, 4 * cap + 1024), LIFECYCLE_DTYPE)
        rcap = max(256, 4 * config.association.max_matches)
        self._reqs = np.zeros(rcap, PATCH_REQUEST_DTYPE)
        self._patches = np.zeros((rcap, PATCH_SIZE, PATCH_SIZE), np.float32)
        self._counts = np.zeros(4, np.int64)
        self._no_assign = np.zeros(1, np.int64)
        self.drops = DropCounts()
        self._n_input = 0
        flt = config.input_filter
        self._filter = FilterState(self.width, self.height) \
            if flt.refractory_us > 0 or flt.hot_pixel_rate_hz > 0 else None

    # ------------------------------------------------------------------ properties
    @property
    def events_processed(self) -> int:
        """Global index of the next accepted event (accepted events so far)."""
        return int(self._sc[SC.EVENT_INDEX])

    @property
    def t_us(self) -> int | None:
        """Time (µs) of the last event processed, or None before the first."""
        return int(self._sc[SC.LAST_T]) if self._sc[SC.STARTED] else None

    @property
    def stats(self) -> dict[str, Any]:
        sc = self._sc
        st = self._bank.status
        return {
            "events": int(sc[SC.EVENT_INDEX]),
            "events_input": self._n_input,
            "dropped": self.drops.total(),
            "dropped_by_category": self.drops.as_dict(),
            "filtered": self._filter.stats() if self._filter is not None else {},
            "created": int(sc[SC.CREATED]),
            "promoted": int(sc[SC.PROMOTED]),
            "deleted": int(sc[SC.DELETED]),
            "deleted_by_reason": {r.name.lower(): int(sc[SC.DEL_BASE + r.value]) for r in Reason
                                  if sc[SC.DEL_BASE + r.value]},
            "live_valid": int((st == TrackStatus.VALID).sum()),
            "live_candidates": int((st == TrackStatus.CANDIDATE).sum()),
            "live_lost": int((st == TrackStatus.LOST).sum()),
            "reacquired": int(sc[SC.REACQUIRED]),
            "requests": int(sc[SC.REQUESTS]),
            "verdicts_applied": int(sc[SC.VERDICTS]),
            "verdicts_stale": int(sc[SC.VERDICTS_STALE]),
            "updates": int(sc[SC.UPDATES]),
            "predict_only_events": int(sc[SC.PREDICT_ONLY]),
            "coasted_events": int(sc[SC.COASTED]),
            "unassociated": int(sc[SC.UNASSOCIATED]),
            "detection_attempts": int(sc[SC.DETECT_ATTEMPTS]),
        }

    # ------------------------------------------------------------------ processing
    def prepare(self, events: np.ndarray) -> EventColumns:
        """Validate ``events`` (see :func:`aemot_core.validate.check_events`) and count them.

        Every batch enters the tracker through here, once.
        """
        cols = check_events(events, self.width, self.height, self.t_us, self.on_invalid,
                            self.drops, index_offset=self._n_input)
        self._n_input += int(events.shape[0])
        if self._filter is not None and cols.t.shape[0]:
            cols = self._apply_filter(cols)
        return cols

    def _apply_filter(self, cols: EventColumns) -> EventColumns:
        """The input filters (``config.input_filter``) on validated columns; filtered events
        leave like dropped ones (``keep`` over the input)."""
        f, flt = self._filter, self.config.input_filter
        passed = np.empty(cols.t.shape[0], np.bool_)
        n = filter_events(cols.x, cols.y, cols.t, int(flt.refractory_us),
                          float(flt.hot_pixel_rate_hz), f.last_t, f.counts, f.hot, f.st, passed)
        if n == cols.t.shape[0]:
            return cols
        if cols.keep is None:
            keep = passed
        else:
            keep = cols.keep.copy()
            keep[np.flatnonzero(keep)] = passed
        return EventColumns(np.ascontiguousarray(cols.x[passed]), np.ascontiguousarray(cols.y[passed]),
                            np.ascontiguousarray(cols.p[passed]), np.ascontiguousarray(cols.t[passed]),
                            keep)

    def process(self, events: np.ndarray) -> TrackUpdates:
        """Process a batch of events of any length; return what it produced."""
        cols = self.prepare(events)
        n_in = int(events.shape[0])
        upd, _ = self.process_columns(cols, 0, cols.t.shape[0], stop_on_request=False)
        upd.n_events = n_in
        if self.config.output.record_assignments and cols.keep is not None:
            full = np.full(n_in, -2, np.int64)
            full[cols.keep] = upd.assignments
            upd.assignments = full
        return upd

    def process_columns(self, cols: EventColumns, start: int, stop: int,
                        stop_on_request: bool) -> tuple[TrackUpdates, int]:
        """Low level: run validated columns ``start:stop``; return (updates, next index).

        With ``stop_on_request`` it returns right after the first event that produced a patch
        request (so a verdict can be applied before the next event).
        """
        parts: list[TrackUpdates] = []
        rec = self.config.output.record_assignments
        assign = np.zeros(max(stop - start, 0), np.int64) if rec else self._no_assign
        pos = start
        while True:
            self._counts[:] = 0
            b = self._bank
            new_pos = K.run_events(cols.x, cols.y, cols.p, cols.t, pos, stop, stop_on_request,
                                   b.ti, b.tf, b.ta, b.grid, *self._maps, self._sc, self._pi, self._pf,
                                   self._samples, self._life, self._reqs, self._patches,
                                   assign, start, self._counts, self._matched,
                                   self._ages, self._seed)
            parts.append(self._drain())
            pos = new_pos
            reason = int(self._counts[Count.STOP])
            if pos >= stop or reason in (Stop.DONE, Stop.REQUEST):
                break
        upd = TrackUpdates.concat(parts)
        if rec:
            upd.assignments = assign[: pos - start]
        upd.n_events = pos - start
        return upd, pos

    def _drain(self) -> TrackUpdates:
        ns, nl, nr = (int(self._counts[c]) for c in (Count.SAMPLES, Count.LIFE, Count.REQUESTS))
        # rows come out by tick, and by track id within a tick (the live list is kept in id order)
        if nl == 0 and nr == 0:  # the common case: empty arrays are not copied
            return TrackUpdates(samples=copy_rows(self._samples[:ns]), lifecycle=_NO_LIFE,
                                requests=_NO_REQUESTS, patches=_NO_PATCHES)
        return TrackUpdates(samples=copy_rows(self._samples[:ns]),
                            lifecycle=copy_rows(self._life[:nl]),
                            requests=copy_rows(self._reqs[:nr]),
                            patches=self._patches[:nr].copy())

    # ------------------------------------------------------------------ verdicts
    def apply_verdicts(self, track_ids, probabilities) -> TrackUpdates:
        """Apply classifier verdicts (probability that each track is an object of interest).

        Verdicts for tracks that no longer exist are ignored and counted as stale. Returns the
        lifecycle rows (promotions / deletions) they caused, stamped with the current time.
        """
        ids = np.asarray(track_ids, dtype=np.int64).reshape(-1)
        probs = np.asarray(probabilities, dtype=np.float64).reshape(-1)
        if ids.shape != probs.shape:
            raise InputError(f"apply_verdicts: {ids.shape[0]} track ids but {probs.shape[0]} "
                             f"probabilities")
        if not np.isfinite(probs).all():
            i = int(np.flatnonzero(~np.isfinite(probs))[0])
            raise InputError(f"apply_verdicts: probability {probs[i]!r} for track {ids[i]} "
                             f"is not finite")
        if ids.shape[0] == 0:
            return TrackUpdates()
        t_now = self.t_us if self.t_us is not None else 0
        self._counts[:] = 0
        b = self._bank
        K.apply_verdicts(b.ti, b.tf, b.ta, b.grid, self._sc, self._pi, self._pf, ids, probs, t_now,
                         self._life, self._counts)
        return TrackUpdates(lifecycle=self._life[: int(self._counts[Count.LIFE])].copy())

    # ------------------------------------------------------------------ inspection
    def snapshot(self) -> np.ndarray:
        """SAMPLE_DTYPE rows of every live track as of now (t_us = last event time; lost tracks
        kept for re-acquisition have none)."""
        n = int(self._sc[SC.N_LIVE])
        out = np.zeros(n, SAMPLE_DTYPE)
        counts = np.zeros(4, np.int64)
        b = self._bank
        K.emit_samples(b.ti, b.tf, b.grid, self._sc, self._pi, self.t_us or 0, out, counts)
        out = out[: int(counts[0])]
        return out[np.argsort(out["track_id"], kind="stable")]

    def check_invariants(self) -> list[str]:
        """The kernel-state invariants that do not hold now (empty when all hold).

        For tests and debugging: see :mod:`aemot_core.kernel.invariants` (slot partition,
        live-list order, grid lists, every gate refreshed after its track's state changed).
        Costs O(grid cells + live tracks); call it between :meth:`process` calls.
        """
        from aemot_core.kernel.invariants import check_invariants

        return check_invariants(self._bank, self._sc, self._pi, self._pf)

    def live_patch(self, track_id: int) -> np.ndarray | None:
        """Current raw intensity patch of a live track (a copy), or None."""
        slots = np.flatnonzero((self._bank.tid == track_id) & (self._bank.status != 0))
        if slots.size == 0:
            return None
        return self._bank.patch[slots[0]].astype(np.float32)
