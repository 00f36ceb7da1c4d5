"""Deterministic test doubles for the service plumbing tests (never used by the product).

``FakeTracker`` follows the core's API (aemot_core/API.md) closely enough for the services:
a sample row every ``SAMPLE_EVERY`` events and a patch request every ``REQUEST_EVERY`` events,
and its outputs depend on *when* verdicts were applied (the ``q`` column counts the verdicts
applied so far, and promoted tracks turn valid), so any change of verdict timing shows in
``tracks.csv``. It is vectorised, so load tests can push millions of events through it.

``FakeClassifier`` answers a deterministic probability from the patch content, optionally
after a delay (``AEMOT_TEST_CLF_DELAY_MS``), so that requests are in flight when a test kills
a worker.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np

from aemot_core.errors import InputError
from aemot_core.outputs import (
    LIFECYCLE_DTYPE,
    PATCH_REQUEST_DTYPE,
    PATCH_SIZE,
    SAMPLE_DTYPE,
    LifecycleKind,
    Reason,
    TrackStatus,
)

SAMPLE_EVERY = 100
REQUEST_EVERY = 250
N_TRACKS = 7


@dataclass
class FakeUpdates:
    samples: np.ndarray = field(default_factory=lambda: np.zeros(0, SAMPLE_DTYPE))
    lifecycle: np.ndarray = field(default_factory=lambda: np.zeros(0, LIFECYCLE_DTYPE))
    requests: np.ndarray = field(default_factory=lambda: np.zeros(0, PATCH_REQUEST_DTYPE))
    patches: np.ndarray = field(
        default_factory=lambda: np.zeros((0, PATCH_SIZE, PATCH_SIZE), np.float32))
    n_events: int = 0


class FakeTracker:
    """Stand-in for :class:`aemot_core.tracker.Tracker` (see the module docstring)."""

    def __init__(self, config: Any = None, width: int = 64, height: int = 64) -> None:
        self.width, self.height = width, height
        self._n = 0
        self._t: int | None = None
        self.verdicts = 0
        self.promoted: set[int] = set()
        self.requests = 0
        self.applied: list[tuple[int, int, float]] = []  # (at index, track id, prob)

    @property
    def events_processed(self) -> int:
        return self._n

    @property
    def t_us(self) -> int | None:
        return self._t

    @property
    def stats(self) -> dict[str, Any]:
        return {"events": self._n, "requests": self.requests, "verdicts_applied": self.verdicts,
                "promoted": len(self.promoted), "live_valid": len(self.promoted),
                "live_candidates": N_TRACKS - len(self.promoted)}

    def prepare(self, events: np.ndarray) -> SimpleNamespace:
        t = events["t"]
        if t.shape[0] and ((self._t is not None and t[0] < self._t) or np.any(np.diff(t) < 0)):
            raise InputError("time goes backwards")
        return SimpleNamespace(t=t, ev=events)

    def process(self, events: np.ndarray) -> FakeUpdates:
        cols = self.prepare(events)
        upd, _ = self.process_columns(cols, 0, cols.t.shape[0], False)
        return upd

    def process_columns(self, cols: SimpleNamespace, start: int, stop: int,
                        stop_on_request: bool) -> tuple[FakeUpdates, int]:
        g0 = self._n
        idx = np.arange(g0, g0 + (stop - start), dtype=np.int64)  # global index of each event
        req_mask = (idx + 1) % REQUEST_EVERY == 0
        if stop_on_request and req_mask.any():
            last = int(np.flatnonzero(req_mask)[0])
            idx = idx[: last + 1]
            req_mask = req_mask[: last + 1]
            stop = start + last + 1
        t = cols.t[start:stop]
        samp_mask = (idx + 1) % SAMPLE_EVERY == 0
        si = np.flatnonzero(samp_mask)
        s = np.zeros(si.shape[0], SAMPLE_DTYPE)
        s["t_us"] = t[si]
        s["track_id"] = 1 + (idx[si] // SAMPLE_EVERY) % N_TRACKS
        s["status"] = [TrackStatus.VALID if tid in self.promoted else TrackStatus.CANDIDATE
                       for tid in s["track_id"]]
        s["x"] = idx[si] % 640
        s["n_events"] = idx[si] + 1
        s["q"] = self.verdicts
        ri = np.flatnonzero(req_mask)
        r = np.zeros(ri.shape[0], PATCH_REQUEST_DTYPE)
        r["track_id"] = 1 + (idx[ri] // REQUEST_EVERY) % N_TRACKS
        r["t_us"] = t[ri]
        r["event_index"] = idx[ri]
        r["n_events"] = idx[ri] + 1
        r["seq"] = idx[ri] // REQUEST_EVERY
        r["status"] = TrackStatus.CANDIDATE
        patches = np.zeros((ri.shape[0], PATCH_SIZE, PATCH_SIZE), np.float32)
        patches[:, 14, 14] = (idx[ri] // REQUEST_EVERY) % 10  # -> probability (k % 10) / 10
        self.requests += ri.shape[0]
        self._n += stop - start
        if stop > start:
            self._t = int(t[-1])
        return FakeUpdates(samples=s, requests=r, patches=patches, n_events=stop - start), stop

    def apply_verdicts(self, track_ids: Any, probabilities: Any) -> FakeUpdates:
        ids = np.asarray(track_ids, np.int64).reshape(-1)
        probs = np.asarray(probabilities, np.float64).reshape(-1)
        rows = []
        for tid, p in zip(ids.tolist(), probs.tolist()):
            self.verdicts += 1
            self.applied.append((self._n, tid, p))
            if p >= 0.5 and tid not in self.promoted:
                self.promoted.add(tid)
                rows.append((self._t or 0, tid, int(LifecycleKind.PROMOTE),
                             int(Reason.CLASSIFIER_ACCEPT), 0.0, 0.0, self._n))
        return FakeUpdates(lifecycle=np.array(rows, LIFECYCLE_DTYPE))


def fake_probability(patches: np.ndarray) -> np.ndarray:
    """The fake classifier's answer: centre pixel / 10."""
    p = np.asarray(patches, np.float32).reshape(-1, PATCH_SIZE, PATCH_SIZE)
    return (p[:, 14, 14] / 10.0).astype(np.float32)


class FakeClassifier:
    """Deterministic verdicts (:func:`fake_probability`), optionally slow."""

    def __init__(self) -> None:
        self.delay_s = float(os.environ.get("AEMOT_TEST_CLF_DELAY_MS", "0")) / 1e3
        self.threshold = 0.5

    def predict(self, patches: np.ndarray) -> np.ndarray:
        if self.delay_s:
            time.sleep(self.delay_s)
        return fake_probability(patches)


def offline_reference(events: np.ndarray, D: int, chunk: int = 7919) -> tuple[FakeTracker, list]:
    """What run_offline does with the fake core and classifier (window semantics of API.md)."""
    tr = FakeTracker()
    samples = []
    pending: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    from aemot_core.runner import step_windows

    for s in range(0, events.shape[0], chunk):
        for upd, closed in step_windows(tr, events[s:s + chunk], D):
            samples.append(upd.samples)
            if upd.requests.shape[0]:
                win = upd.requests["event_index"] // D if D else upd.requests["event_index"]
                for w in np.unique(win):
                    sel = win == w
                    pending.setdefault(int(w), []).append(
                        (upd.requests["track_id"][sel], fake_probability(upd.patches[sel])))
            if closed is not None and closed in pending:
                for ids, probs in pending.pop(closed):
                    tr.apply_verdicts(ids, probs)
    for w in sorted(pending):
        for ids, probs in pending.pop(w):
            tr.apply_verdicts(ids, probs)
    return tr, samples


def make_events(n: int, t0: int = 1_000_000, dt_us: int = 1) -> np.ndarray:
    """``n`` valid events in a 64x64 sensor, 1 event per ``dt_us``."""
    from aemot_core.events import EVENT_DTYPE

    ev = np.zeros(n, EVENT_DTYPE)
    i = np.arange(n)
    ev["x"] = i % 64
    ev["y"] = (i // 64) % 64
    ev["p"] = np.where(i % 2, 1, -1)
    ev["t"] = t0 + i * dt_us
    return ev


class FakeCamera:
    """A 'live camera' for the source's plug-in point: ``chunks`` chunks of ``size`` events."""

    live = True

    def __init__(self, chunks: str = "5", size: str = "1000", period_ms: str = "5") -> None:
        self.width = 64
        self.height = 64
        self.chunks, self.size, self.period_s = int(chunks), int(size), float(period_ms) / 1e3

    def __iter__(self):
        for k in range(self.chunks):
            time.sleep(self.period_s)
            yield make_events(self.size, t0=1_000_000 + k * self.size)
