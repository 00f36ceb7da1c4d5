"""Spreading patch requests over the live classifier workers, with retries.

Zenoh has no load balancing and no competing-consumer queue (zenoh-notes §3), so the tracker does
it: it keeps the live set from the liveliness tokens ``.../alive/classifier/*``, and sends each
request as a ``get`` to **one** worker's own key ``.../classify/<worker>``, choosing the worker
with the fewest requests in flight (ties: the one that was sent the least so far, so an idle pool
is used round-robin). A worker takes at most ``max_in_flight`` requests at a time; the rest wait
in a local queue and go out as soon as a slot frees or a worker joins (a new worker gets work on
the next loop tick after its token arrives, i.e. within milliseconds).

A request whose ``get`` ends without a verdict (worker killed: zenoh finalises the query within
milliseconds; worker hung: the query times out after ``request_timeout_s``, and its token goes
away at lease expiry; or a ``reply_err``) is re-queued and sent to another worker, up to
``max_attempts``; a worker that failed is skipped for a short back-off. Only after
``max_attempts`` does the request fail (counted). Nothing is lost while any worker is alive.

With no live worker, requests wait in the queue (bounded by ``max_pending``; beyond it the oldest
are dropped and counted) and are sent when a worker appears.

All state lives in the tracker's main thread: zenoh callbacks (liveliness, replies, query end)
only push events onto :attr:`Dispatcher.events`, which the main thread drains with
:meth:`Dispatcher.handle`.
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from schemas import keys
from schemas.codec import Decoder, encode_patch_request
from schemas.messages import ENCODING_SCHEMA, ServiceError, Verdicts

log = logging.getLogger(__name__)


@dataclass
class Request:
    """One patch request (one ``get``): rows emitted together by one tracker step.

    Attributes
    ----------
    rid : int
        Tracker-unique id.
    meta : numpy.ndarray
        PATCH_REQUEST_DTYPE rows.
    patches : numpy.ndarray
        float32 ``(n, 28, 28)``.
    order : numpy.ndarray
        int64 emission order of each row (global over the run).
    window : int
        Verdict window of the rows (sync mode), ``-1`` if unused.
    """

    rid: int
    meta: np.ndarray
    patches: np.ndarray
    order: np.ndarray
    window: int = -1
    attempt: int = 0
    worker: str = ""
    sent_at: float = 0.0
    created: float = field(default_factory=time.monotonic)
    tried: list[str] = field(default_factory=list)
    payload: bytes = b""


@dataclass
class Result:
    """A finished request: probabilities (float32, one per row) or None when it failed."""

    request: Request
    prob: np.ndarray | None
    worker: str
    rtt_s: float


@dataclass
class _Worker:
    wid: str
    in_flight: int = 0
    sent: int = 0
    answered: int = 0
    failed: int = 0
    backoff_until: float = 0.0
    joined: float = field(default_factory=time.monotonic)


class Dispatcher:
    """Least-outstanding dispatch of :class:`Request` objects to classifier workers.

    Parameters
    ----------
    session : zenoh.Session
        Open session.
    site : str
        Site of the worker pool.
    tracker_id : str
        This tracker's id (the ``src`` of requests).
    max_in_flight : int
        Requests in flight per worker.
    request_timeout_s : float
        ``get`` timeout (a hung worker's request fails after this and is retried).
    max_attempts : int
        Sends per request before it fails.
    max_pending : int
        Queued rows (not requests) beyond which the oldest queued requests are dropped.
    """

    def __init__(self, session: Any, site: str, tracker_id: str, max_in_flight: int = 4,
                 request_timeout_s: float = 2.0, max_attempts: int = 5,
                 max_pending: int = 200_000) -> None:
        import zenoh

        self._zenoh = zenoh
        self.session = session
        self.site = site
        self.tracker_id = tracker_id
        self.max_in_flight = max_in_flight
        self.request_timeout_s = request_timeout_s
        self.max_attempts = max_attempts
        self.max_pending = max_pending
        self.events: queue.Queue[tuple[Any, ...]] = queue.Queue()
        self.workers: dict[str, _Worker] = {}
        self.pending: deque[Request] = deque()
        self.pending_rows = 0
        self.in_flight: dict[int, Request] = {}
        self.decoder = Decoder("verdicts")
        self._ids = itertools.count()
        self._encoding = zenoh.Encoding("application/msgpack").with_schema(
            ENCODING_SCHEMA["patch_request"])
        self.counters: dict[str, int | float] = {
            "requests": 0, "rows": 0, "sent": 0, "answered": 0, "retries": 0, "failed": 0,
            "dropped": 0, "worker_errors": 0, "workers_joined": 0, "workers_left": 0}
        self.per_worker: dict[str, int] = {}
        self.rtts: deque[float] = deque(maxlen=10_000)
        self._alive = session.liveliness().declare_subscriber(
            keys.alive_key(site, "classifier", "*"), self._on_alive, history=True)
        self._lock = threading.Lock()

    # ----------------------------------------------------------------- zenoh callbacks
    def _on_alive(self, sample: Any) -> None:
        wid = keys.last_chunk(sample.key_expr)
        self.events.put(("join" if sample.kind == self._zenoh.SampleKind.PUT else "leave", wid))

    # ----------------------------------------------------------------- main-thread API
    def submit(self, meta: np.ndarray, patches: np.ndarray, order: np.ndarray,
               window: int = -1, chunk: int = 64) -> list[Request]:
        """Queue rows for classification, cut into requests of at most ``chunk`` rows."""
        out = []
        for s in range(0, meta.shape[0], chunk):
            r = Request(next(self._ids), meta[s:s + chunk].copy(),
                        np.ascontiguousarray(patches[s:s + chunk], dtype=np.float32),
                        order[s:s + chunk].copy(), window)
            self.pending.append(r)
            self.pending_rows += r.meta.shape[0]
            self.counters["requests"] += 1
            self.counters["rows"] += r.meta.shape[0]
            out.append(r)
        while self.pending_rows > self.max_pending and len(self.pending) > 1:
            old = self.pending.popleft()
            self.pending_rows -= old.meta.shape[0]
            self.counters["dropped"] += 1
            self.events.put(("dropped", old.rid, old))
            log.warning("pending verdict queue over %d rows: dropped request %d (%d rows)",
                        self.max_pending, old.rid, old.meta.shape[0])
        return out

    @property
    def live(self) -> list[str]:
        """Ids of the live workers."""
        return sorted(self.workers)

    @property
    def outstanding(self) -> int:
        """Requests queued or in flight."""
        return len(self.pending) + len(self.in_flight)

    def _pick(self, now: float, avoid: list[str]) -> _Worker | None:
        best: _Worker | None = None
        best_key: tuple[int, int, int] | None = None
        for w in self.workers.values():
            if w.in_flight >= self.max_in_flight or w.backoff_until > now:
                continue
            key = (w.in_flight, 1 if w.wid in avoid else 0, w.sent)
            if best_key is None or key < best_key:
                best, best_key = w, key
        return best

    def pump(self) -> int:
        """Send queued requests to workers with free slots; return how many were sent."""
        if not self.pending or not self.workers:
            return 0
        now = time.monotonic()
        sent = 0
        while self.pending:
            req = self.pending[0]
            w = self._pick(now, req.tried)
            if w is None:
                break
            self.pending.popleft()
            self.pending_rows -= req.meta.shape[0]
            self._send(req, w, now)
            sent += 1
        return sent

    def _send(self, req: Request, w: _Worker, now: float) -> None:
        zenoh = self._zenoh
        req.worker = w.wid
        req.sent_at = now
        req.tried.append(w.wid)
        payload = encode_patch_request(self.tracker_id, req.rid, req.attempt, req.meta,
                                       req.patches, time.time_ns())
        rid, attempt, wid = req.rid, req.attempt, w.wid
        events = self.events
        got = [False]

        def on_reply(reply: Any) -> None:
            ok = reply.ok
            if ok is not None:
                got[0] = True
                events.put(("reply", rid, attempt, wid, ok.payload.to_bytes()))
            else:
                got[0] = True
                events.put(("error", rid, attempt, wid, reply.err.payload.to_bytes()))

        def on_done() -> None:
            if not got[0]:
                events.put(("noreply", rid, attempt, wid))

        self.in_flight[rid] = req
        w.in_flight += 1
        w.sent += 1
        self.counters["sent"] += 1
        try:
            self.session.get(keys.classify_key(self.site, wid),
                             # indirect=False: the reply callback (a queue put) runs on
                             # zenoh's own thread; the default starts a Python thread per get
                             # (~0.7 ms of the tracker's main thread each, measured)
                             zenoh.handlers.Callback(on_reply, on_done, indirect=False),
                             payload=payload, encoding=self._encoding,
                             timeout=self.request_timeout_s,
                             target=zenoh.QueryTarget.BEST_MATCHING,
                             consolidation=zenoh.ConsolidationMode.NONE)
        except Exception as e:  # noqa: BLE001 - zenoh raises ZError (and others) while closing
            log.warning("get to worker %s failed: %s", wid, e)
            events.put(("noreply", rid, attempt, wid))

    def handle(self, ev: tuple[Any, ...]) -> Result | None:
        """Process one callback event; return a :class:`Result` when a request finished."""
        kind = ev[0]
        if kind == "join":
            wid = ev[1]
            if wid not in self.workers:
                self.workers[wid] = _Worker(wid)
                self.counters["workers_joined"] += 1
                log.info("classifier worker %s joined (%d live)", wid, len(self.workers))
            return None
        if kind == "leave":
            wid = ev[1]
            if self.workers.pop(wid, None) is not None:
                self.counters["workers_left"] += 1
                log.warning("classifier worker %s left (%d live)", wid, len(self.workers))
            return None
        if kind == "dropped":
            return Result(ev[2], None, "", 0.0)
        rid, attempt, wid = ev[1], ev[2], ev[3]
        req = self.in_flight.get(rid)
        if req is None or req.attempt != attempt:
            return None  # a late answer to a request already finished or re-sent
        w = self.workers.get(wid)
        if kind == "reply":
            msg = self.decoder(ev[4], "verdicts", keys.classify_key(self.site, wid))
            if isinstance(msg, Verdicts) and msg.request_id == rid and msg.n == req.meta.shape[0]:
                del self.in_flight[rid]
                rtt = time.monotonic() - req.sent_at
                self.rtts.append(rtt)
                if w is not None:
                    w.in_flight -= 1
                    w.answered += 1
                self.counters["answered"] += 1
                self.per_worker[wid] = self.per_worker.get(wid, 0) + 1
                return Result(req, np.array(msg.probabilities(), dtype=np.float32), wid, rtt)
            if msg is not None:
                self.decoder.count_external(
                    "mismatch", f"verdicts for request {getattr(msg, 'request_id', '?')} with "
                    f"n={getattr(msg, 'n', '?')} do not match request {rid}", wid)
            why = "bad verdicts"
        elif kind == "error":
            self.counters["worker_errors"] += 1
            why = _err_text(ev[4])
        else:
            why = "no reply (worker gone or timed out)"
        # failed attempt: free the slot, back off that worker, retry elsewhere
        del self.in_flight[rid]
        if w is not None:
            w.in_flight -= 1
            w.failed += 1
            w.backoff_until = time.monotonic() + 0.2
        req.attempt += 1
        if req.attempt >= self.max_attempts:
            self.counters["failed"] += 1
            log.error("request %d failed after %d attempts (last: %s on %s)", rid, req.attempt,
                      why, wid)
            return Result(req, None, wid, 0.0)
        self.counters["retries"] += 1
        log.info("request %d: %s on worker %s; retrying (attempt %d)", rid, why, wid,
                 req.attempt + 1)
        self.pending.appendleft(req)
        self.pending_rows += req.meta.shape[0]
        return None

    def snapshot(self) -> dict[str, Any]:
        """Counters plus per-worker answered counts and RTT percentiles (ms)."""
        out: dict[str, Any] = dict(self.counters)
        out["live_workers"] = len(self.workers)
        out["pending"] = len(self.pending)
        out["in_flight"] = len(self.in_flight)
        if self.rtts:
            a = np.asarray(self.rtts) * 1e3
            out["rtt_ms_p50"] = round(float(np.percentile(a, 50)), 3)
            out["rtt_ms_p99"] = round(float(np.percentile(a, 99)), 3)
        return out

    def close(self) -> None:
        """Undeclare the liveliness subscriber."""
        self._alive.undeclare()


def _err_text(payload: bytes) -> str:
    from schemas.codec import WireSchemaError, decode

    try:
        msg = decode(payload, "error")
    except WireSchemaError:
        return f"worker error ({len(payload)} bytes, undecodable)"
    assert isinstance(msg, ServiceError)
    return f"worker error {msg.code}: {msg.message}"
