"""Offline driver: a tracker, a stream of event chunks and a verdict source.

Verdict timing is deterministic and independent of chunking. With ``D =
verdict_delay_events``:

* ``D > 0``: the requests emitted while the global (accepted) event index is in
  ``[k D, (k + 1) D)`` are classified together (one batch) and their verdicts applied, in
  request order, just before event ``(k + 1) D`` is processed. This mirrors a classifier
  service that answers within about ``D`` events, and batches well.
* ``D = 0``: every request is answered right after the event that produced it (the
  reference's synchronous classification; slower, one classifier call per such event).

At the end of the stream the requests of the last, partial window are answered too, so no
request is left pending.

Without a verdict source (``classify=None``) there are no windows to respect: the stream is
cut every :data:`OUTPUT_STEP_EVENTS` events only, so that outputs stream out while tracking
goes on (results never depend on where the stream is cut). Cutting at ``D = 1000`` there cost
one Python round trip per 1000 events for nothing (2,830 steps on the 2.8 M-event swarm).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from aemot_core.config import VERDICT_DELAY_EVENTS
from aemot_core.tracker import Tracker, TrackUpdates

log = logging.getLogger(__name__)

Classify = Callable[[np.ndarray], np.ndarray]

#: events per step of :func:`run_offline` without a verdict source (updates handed to
#: ``on_updates`` about every 50 ms of tracking)
OUTPUT_STEP_EVENTS = 1 << 16


@dataclass
class RunStats:
    events: int = 0
    chunks: int = 0
    requests: int = 0
    verdict_batches: int = 0


def _answer(tracker: Tracker, classify: Classify | None, reqs: list[np.ndarray],
            patches: list[np.ndarray], stats: RunStats) -> TrackUpdates | None:
    if classify is None or not reqs:
        return None
    r = np.concatenate(reqs) if len(reqs) > 1 else reqs[0]
    p = np.concatenate(patches) if len(patches) > 1 else patches[0]
    if r.shape[0] == 0:
        return None
    probs = np.asarray(classify(p), dtype=np.float64).reshape(-1)
    if probs.shape[0] != r.shape[0]:
        raise ValueError(f"classifier returned {probs.shape[0]} probabilities for "
                         f"{r.shape[0]} patches")
    stats.verdict_batches += 1
    return tracker.apply_verdicts(r["track_id"], probs)


def step_windows(tracker: Tracker, events: np.ndarray, D: int
                 ) -> Iterator[tuple[TrackUpdates, int | None]]:
    """Process one batch in verdict-window steps, yielding ``(updates, closed)`` per step.

    The batch is validated once (a bad batch raises before any state changes, or, with
    ``on_invalid="drop"``, its bad events are dropped) and cut at exactly the global
    accepted-event indices where verdicts are due, so the cuts never depend on how the stream
    was batched. ``closed`` is ``k`` when the step ended at index ``(k + 1) D`` (``D > 0``), the
    event index of the requesting event (``D = 0``), otherwise None. Each step's updates are
    expressed in input events (assignments of dropped events are -2).

    Used by :func:`run_offline` and by the tracker service.
    """
    n_in = int(events.shape[0])
    cols = tracker.prepare(events)
    n = cols.t.shape[0]
    keep = getattr(cols, "keep", None)
    keep_idx = None if keep is None else np.flatnonzero(keep)
    in_pos = 0

    def to_input(upd: TrackUpdates, a: int, b: int) -> TrackUpdates:
        # express a segment of accepted events [a, b) in input events (drops = -2)
        nonlocal in_pos
        if keep_idx is None:
            return upd
        end = n_in if b >= n else int(keep_idx[b - 1]) + 1 if b > a else in_pos
        if upd.assignments is not None:
            full = np.full(end - in_pos, -2, np.int64)
            full[keep_idx[a:b] - in_pos] = upd.assignments
            upd.assignments = full
        upd.n_events = end - in_pos
        in_pos = end
        return upd

    if n == 0:
        if n_in:  # every event dropped: report them
            upd, _ = tracker.process_columns(cols, 0, 0, stop_on_request=False)
            yield to_input(upd, 0, 0), None
        return
    pos = 0
    while pos < n:
        start = pos
        if D == 0:
            upd, pos = tracker.process_columns(cols, pos, n, stop_on_request=True)
            closed = int(upd.requests["event_index"][-1]) if upd.requests.shape[0] else None
        else:
            g = int(tracker.events_processed)
            boundary = (g // D + 1) * D
            upd, pos = tracker.process_columns(cols, pos, min(n, pos + boundary - g),
                                               stop_on_request=False)
            closed = boundary // D - 1 if int(tracker.events_processed) == boundary else None
        yield to_input(upd, start, pos), closed


def run_offline(tracker: Tracker, chunks: Iterable[np.ndarray], classify: Classify | None = None,
                verdict_delay_events: int = VERDICT_DELAY_EVENTS,
                on_updates: Callable[[TrackUpdates], None] | None = None,
                on_chunk: Callable[[int], None] | None = None) -> RunStats:
    """Run ``tracker`` over ``chunks``, answering its patch requests with ``classify``.

    Parameters
    ----------
    tracker : Tracker
    chunks : iterable of event arrays
        Any chunking; results do not depend on it.
    classify : callable, optional
        ``classify(patches float32 (n, 28, 28)) -> probabilities (n,)``. None: requests are
        never answered (validation mode "rule" does not need any).
    verdict_delay_events : int
        D, see the module docstring (not used without ``classify``).
    on_updates : callable, optional
        Receives every :class:`TrackUpdates` (samples, lifecycle rows, requests) in order.
    on_chunk : callable, optional
        Receives the number of input events of each chunk once it is processed (progress).
    """
    if verdict_delay_events < 0:
        raise ValueError(f"verdict_delay_events must be >= 0, got {verdict_delay_events}")
    D = int(verdict_delay_events) if classify is not None else OUTPUT_STEP_EVENTS
    stats = RunStats()
    pend_r: list[np.ndarray] = []
    pend_p: list[np.ndarray] = []
    emit = on_updates if on_updates is not None else (lambda u: None)

    def flush() -> None:
        out = _answer(tracker, classify, pend_r, pend_p, stats)
        pend_r.clear()
        pend_p.clear()
        if out is not None and out.lifecycle.shape[0]:
            emit(out)

    for chunk in chunks:
        n_in = int(chunk.shape[0])
        for upd, closed in step_windows(tracker, chunk, D):
            emit(upd)
            if upd.requests.shape[0]:
                stats.requests += upd.requests.shape[0]
                pend_r.append(upd.requests)
                pend_p.append(upd.patches)
            if closed is not None:
                flush()
        stats.events += n_in
        stats.chunks += 1
        if on_chunk is not None:
            on_chunk(n_in)
    flush()
    return stats
