"""Credit-based flow control between a stream publisher and its consumers.

Zenoh's ``CongestionControl.BLOCK`` never drops, but its back-pressure only reaches the
publisher after the consumer's receive queue is full, and a full ``FifoChannel`` stalls *every*
subscriber of the consumer's session (zenoh-notes §5.3). So streams that must not lose data and
must run "as fast as the consumer takes them" use explicit credits on top of BLOCK:

* each consumer publishes :class:`~schemas.messages.Ack` messages on
  ``aemot/v1/<site>/<camera>/ack/<stream>/<consumer>``: ``seq = -1`` to announce itself, then the
  highest sequence number it has *processed*, repeated as a heartbeat while idle;
* the publisher (:class:`CreditGate`) sends message ``seq`` only when
  ``seq <= min(acked) + window`` over the live consumers, so at most ``window`` messages are ever
  queued per consumer, and its receive queue never fills;
* a consumer leaves the set when its liveliness token disappears (crash, or lease expiry of a
  hung process) or its heartbeat stops for ``stale_s``; a consumer that joins mid-stream starts at
  the current position (it does not hold the stream back for messages it never saw);
* with ``replay=True`` (the event source) a consumer that comes back under the id of one that
  left (a restarted tracker) rejoins at the departed one's last ack when the publisher can still
  re-send from there (:attr:`CreditGate.replay_from`), and :meth:`CreditGate.take_rewind` tells
  the publisher to re-send from that seq;
* a publisher restarted under its old id learns from the consumers' acks where they are
  (:meth:`CreditGate.resume_point`) and can continue the stream there.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

from schemas import keys
from schemas.codec import Decoder
from schemas.messages import Ack

log = logging.getLogger(__name__)


@dataclass
class _Consumer:
    role: str
    seq: int
    count: int
    done: bool
    last_seen: float
    ours: bool = False


class CreditGate:
    """Publisher side of the credit protocol.

    Parameters
    ----------
    session : zenoh.Session
        Open session.
    site, camera, stream : str
        Which stream (``stream`` in ``events``, ``tracks``, ``lifecycle``).
    publisher_id : str
        This publisher's instance id (acks for other publishers are ignored).
    window : int or None
        Credit window in messages; ``None`` = never wait (acks are still tracked for draining).
    stale_s : float
        A consumer whose last ack is older than this is dropped from the set.
    """

    def __init__(self, session: Any, site: str, camera: str, stream: str, publisher_id: str,
                 window: int | None, stale_s: float = 10.0, replay: bool = False) -> None:
        import zenoh

        self.replay = replay
        #: accept acks beyond ``last_sent`` (a restarted publisher deciding whether to resume)
        self.accept_ahead = False
        #: oldest seq the publisher can still re-send (None = nothing); set by the publisher
        self.replay_from: int | None = None
        self._rewind: int | None = None
        self._gone: dict[str, int] = {}
        self.rejoined = 0
        self.window = window
        self.stale_s = stale_s
        self.publisher_id = publisher_id
        self.stream = stream
        self.last_sent = -1
        self._consumers: dict[str, _Consumer] = {}
        self._cond = threading.Condition()
        self.decoder = Decoder(f"{stream}-ack")
        self.joined = 0
        self.left = 0
        self._site = site
        # on zenoh's receive thread (indirect=False): an ack per consumer batch, no thread hop
        self._sub = session.declare_subscriber(
            keys.ack_key(site, camera, stream, "*"),
            zenoh.handlers.Callback(self._on_ack, indirect=False))
        self._alive = session.liveliness().declare_subscriber(
            keys.alive_key(site, "*", "*"), self._on_alive)
        self._zenoh = zenoh

    # ---- callbacks (zenoh threads: short, no zenoh calls) ----
    def _on_ack(self, sample: Any) -> None:
        msg = self.decoder(sample.payload, "ack", str(sample.key_expr))
        if msg is None:
            return
        assert isinstance(msg, Ack)
        now = time.monotonic()
        with self._cond:
            c = self._consumers.get(msg.consumer)
            # an ack beyond what this run sent is about a previous run of a publisher with our
            # id (it crashed and restarted): only a resuming publisher uses it
            ours = (msg.publisher == self.publisher_id and msg.seq >= 0
                    and (msg.seq <= self.last_sent or self.accept_ahead))
            if c is None:
                base = msg.seq if ours else self.last_sent
                gone = self._gone.pop(msg.consumer, None)
                if (not ours and gone is not None and self.replay and gone < self.last_sent
                        and self.replay_from is not None and gone + 1 >= self.replay_from):
                    # a restarted consumer (same id): re-send what its predecessor never acked
                    base = gone
                    self._rewind = gone + 1 if self._rewind is None else min(self._rewind,
                                                                             gone + 1)
                    self.rejoined += 1
                    log.warning("%s consumer %s (%s) came back: re-sending from seq %d (%d "
                                "message(s))", self.stream, msg.consumer, msg.role, gone + 1,
                                self.last_sent - gone)
                elif not ours and gone is not None and gone < self.last_sent:
                    log.warning("%s consumer %s (%s) came back; messages %d..%d it never "
                                "acknowledged can no longer be re-sent", self.stream,
                                msg.consumer, msg.role, gone + 1, self.last_sent)
                c = _Consumer(msg.role, base, msg.count if ours else 0, msg.done and ours, now,
                              ours)
                self._consumers[msg.consumer] = c
                self.joined += 1
                log.info("%s consumer %s (%s) joined at seq %d", self.stream, msg.consumer,
                         msg.role, base)
            else:
                c.last_seen = now
                if ours:
                    c.seq = max(c.seq, msg.seq)
                    c.count = msg.count
                    c.done = c.done or msg.done
                    c.ours = True
            self._cond.notify_all()

    def _on_alive(self, sample: Any) -> None:
        if sample.kind != self._zenoh.SampleKind.DELETE:
            return
        instance = keys.last_chunk(sample.key_expr)
        with self._cond:
            c = self._consumers.pop(instance, None)
            if c is not None:
                self._gone[instance] = c.seq
                self.left += 1
                log.warning("%s consumer %s is gone (liveliness)", self.stream, instance)
            self._cond.notify_all()

    # ---- publisher API ----
    def _prune(self, now: float) -> None:
        for cid, c in list(self._consumers.items()):
            if now - c.last_seen > self.stale_s:
                del self._consumers[cid]
                self._gone[cid] = c.seq
                self.left += 1
                log.warning("%s consumer %s dropped: no ack for %.1f s", self.stream, cid,
                            now - c.last_seen)

    def consumers(self) -> dict[str, int]:
        """``{consumer id: acked seq}`` of the live consumers."""
        with self._cond:
            return {k: c.seq for k, c in self._consumers.items()}

    def take_rewind(self) -> int | None:
        """The seq to re-send from for a consumer that came back (once), or None."""
        with self._cond:
            r, self._rewind = self._rewind, None
            return r

    def resume_point(self) -> tuple[int, int] | None:
        """``(seq, count)`` of the least advanced consumer still in a stream of this publisher.

        Consumers acknowledge ``(publisher, seq, count)``; after a restart of the publisher
        under the same id, this is where the previous run's stream can continue (``seq + 1``,
        ``count`` records in). None when no consumer is in an unfinished stream of ours.
        """
        with self._cond:
            ours = [(c.seq, c.count) for c in self._consumers.values()
                    if c.seq >= 0 and not c.done and c.ours]
            return min(ours) if ours else None

    def start_fresh(self) -> None:
        """Forget acks of a previous run (the publisher starts a new stream, not resuming)."""
        with self._cond:
            self.accept_ahead = False
            for c in self._consumers.values():
                if c.seq > self.last_sent:
                    c.seq, c.count, c.done, c.ours = self.last_sent, 0, False, False

    def wait_consumers(self, n: int, timeout_s: float | None, stop: threading.Event) -> bool:
        """Block until at least ``n`` consumers announced themselves; False on timeout/stop."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._cond:
            while len(self._consumers) < n:
                if stop.is_set():
                    return False
                left = 0.1 if deadline is None else min(0.1, deadline - time.monotonic())
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def wait_credit(self, seq: int, stop: threading.Event, need_consumer: bool = False) -> float:
        """Block until message ``seq`` may be sent; return the seconds spent waiting.

        With ``need_consumer`` the gate also waits while no consumer is present (a stream that
        must not run ahead of nobody, e.g. ``--speed max``). Returns early when ``stop`` is set.
        """
        if self.window is None:
            return 0.0
        t0 = time.monotonic()
        with self._cond:
            while not stop.is_set():
                now = time.monotonic()
                self._prune(now)
                if self._rewind is not None:
                    break  # a consumer came back: the publisher re-sends first
                if not self._consumers:
                    if not need_consumer:
                        break
                elif seq <= min(c.seq for c in self._consumers.values()) + self.window:
                    break
                self._cond.wait(0.05)
        return time.monotonic() - t0

    def has_credit(self, seq: int, need_consumer: bool = False) -> bool:
        """Non-blocking :meth:`wait_credit`: may message ``seq`` be sent now?"""
        if self.window is None:
            return True
        with self._cond:
            self._prune(time.monotonic())
            if not self._consumers:
                return not need_consumer
            return seq <= min(c.seq for c in self._consumers.values()) + self.window

    def sent(self, seq: int) -> None:
        """Record that ``seq`` was published."""
        with self._cond:
            self.last_sent = max(self.last_sent, seq)

    def wait_acked(self, seq: int, timeout_s: float, stop: threading.Event | None = None) -> bool:
        """Block until every live consumer acknowledged ``seq`` (True) or timeout/stop (False)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                self._prune(time.monotonic())
                if all(c.seq >= seq for c in self._consumers.values()):
                    return True
                left = deadline - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return False
                self._cond.wait(min(left, 0.05))

    def close(self) -> None:
        """Undeclare the subscribers."""
        self._sub.undeclare()
        self._alive.undeclare()


class Acker:
    """Consumer side of the credit protocol: announces, acknowledges, heartbeats.

    Parameters
    ----------
    session : zenoh.Session
        Open session.
    site, camera, stream : str
        The consumed stream.
    consumer_id, role : str
        This consumer's identity (its liveliness token is ``alive/<role>/<consumer_id>``).
    heartbeat_s : float
        Repeat the last ack at least this often.
    """

    def __init__(self, session: Any, site: str, camera: str, stream: str, consumer_id: str,
                 role: str, heartbeat_s: float = 0.25) -> None:
        import zenoh

        from schemas.codec import encode

        self._encode = encode
        self._pub = session.declare_publisher(
            keys.ack_key(site, camera, stream, consumer_id),
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
        )
        self.consumer_id = consumer_id
        self.role = role
        self.stream = stream
        self.heartbeat_s = heartbeat_s
        self.publisher = ""
        self.seq = -1
        self.count = 0
        self.done = False
        self._last_sent = 0.0
        self.sent = 0

    def _send(self) -> None:
        msg = Ack(consumer=self.consumer_id, role=self.role, stream=self.stream,  # type: ignore[arg-type]
                  publisher=self.publisher, seq=self.seq, count=self.count, done=self.done,
                  stamp_ns=time.time_ns())
        self._pub.put(self._encode(msg))
        self._last_sent = time.monotonic()
        self.sent += 1

    def announce(self) -> None:
        """Send ``seq = -1`` (joined, nothing processed)."""
        self._send()

    def ack(self, publisher: str, seq: int, count: int, done: bool = False) -> None:
        """Acknowledge that everything up to ``seq`` of ``publisher`` was processed."""
        if publisher != self.publisher:
            self.publisher, self.seq, self.count, self.done = publisher, -1, 0, False
        self.seq = max(self.seq, seq)
        self.count = count
        self.done = self.done or done
        self._send()

    def reset(self) -> None:
        """Start over (a new stream of a publisher with the same id, e.g. after its restart)."""
        self.publisher, self.seq, self.count, self.done = "", -1, 0, False

    def tick(self) -> None:
        """Heartbeat if nothing was sent for ``heartbeat_s``."""
        if time.monotonic() - self._last_sent >= self.heartbeat_s:
            self._send()

    def close(self) -> None:
        """Undeclare the publisher."""
        self._pub.undeclare()
