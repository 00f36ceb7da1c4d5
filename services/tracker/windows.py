"""Stepping the core so that verdict windows close exactly where the offline runner closes them.

:func:`aemot_core.runner.run_offline` answers the requests emitted in the accepted-event-index
window ``[k*D, (k+1)*D)`` when the tracker reaches index ``(k+1)*D`` (``D = 0``: right after the
event that produced the request). :func:`step_windows` cuts one incoming batch at exactly those
indices, so the service can wait for and apply the window's verdicts there; the cut points depend
only on the global event index, never on how the stream was batched on the wire.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np


def step_windows(tr: Any, events: np.ndarray, D: int) -> Iterator[tuple[Any, int | None]]:
    """Process ``events`` with ``tr``, yielding ``(updates, closed_window)`` per step.

    Parameters
    ----------
    tr : aemot_core.tracker.Tracker
        The core (with ``on_invalid="raise"``, so accepted index = input index).
    events : numpy.ndarray
        EVENT_DTYPE batch (validated here first, so a bad batch raises before any state changes).
    D : int
        ``verdict_delay_events``.

    Yields
    ------
    updates : TrackUpdates
        What the step produced.
    closed_window : int or None
        ``k`` when the step ended exactly at index ``(k+1)*D`` (``D > 0``), or the event index of
        the event that produced a request (``D = 0``); None otherwise.
    """
    n = int(events.shape[0])
    if n == 0:
        return
    if D > 0:
        tr.prepare(events)  # validation only: raises InputError on a bad batch
        pos = 0
        while pos < n:
            done = int(tr.events_processed)
            boundary = (done // D + 1) * D
            end = min(n, pos + boundary - done)
            upd = tr.process(events[pos:end])
            pos = end
            yield upd, (boundary // D - 1) if int(tr.events_processed) == boundary else None
        return
    cols = tr.prepare(events)
    pos = 0
    m = int(cols.t.shape[0])
    while pos < m:
        upd, pos = tr.process_columns(cols, pos, m, stop_on_request=True)
        if upd.requests.shape[0]:
            yield upd, int(upd.requests["event_index"][-1])
        else:
            yield upd, None
