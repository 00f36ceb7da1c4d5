"""Tracker service: one camera's events in, track updates and lifecycle events out.

Subscribes to ``aemot/v1/<site>/<camera>/events``, runs the core
(:class:`aemot_core.tracker.Tracker`), and publishes track updates on ``.../tracks`` and
lifecycle rows on ``.../lifecycle`` (:mod:`services.tracker.publishing`), sending patch requests
to the classifier workers (:mod:`services.tracker.dispatch`) and applying their verdicts as the
verdict mode says (:mod:`services.tracker.verdicts`; ``services/README.md``, *Verdict modes*).

The pieces:

* :class:`TrackerService` (here): the input stream — decoding, which source's run a batch
  belongs to (:class:`services.common.continuity.Continuity`, shared with the sink), duplicates
  and gaps, the source's liveliness (a source that vanished without an end of stream may come
  back within ``source_grace_s`` and continue its stream), merging waiting batches into one
  core call, acknowledging processed batches (credit flow control, so the source never
  overruns it), and the end of a stream;
* **integrity** (issue #16): the stream has one owner — the declared ``source_id``, or the
  first source that sends a batch while holding its liveliness token, until its end of stream
  (or until it is gone for ``source_grace_s``); batches of any other producer are counted,
  logged, reported in the status and never processed or acknowledged. A seq more than
  ``max_seq_jump`` ahead, and a batch that fails :class:`~services.tracker.plausibility.BatchCheck`
  (polarity, declared size, time jump, header), are rejected alone; a batch re-sent with a seq
  already processed but a different header is a *conflict* (two producers under one id). With
  ``exit_on_eos`` the tracker exits 3 when anything was lost, rejected or ignored, unless
  ``allow_loss``;
* :class:`~services.tracker.verdicts.VerdictWindows`: the core and the verdict windows;
* :class:`~services.tracker.publishing.TrackOutput`: the two output streams, id offset, sink
  credits;
* :mod:`services.tracker.health`: the status (healthy/detail) and the summary.

At the end of the stream the tracker drains: waits for outstanding verdicts (up to
``drain_timeout_s``), publishes everything, sends end-of-stream markers with totals on both of
its streams, and (``exit_on_eos``) waits for the sinks to acknowledge them before exiting.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any

import numpy as np

from aemot_core.errors import AemotError, ConfigError
from aemot_core.events import EVENT_DTYPE
from schemas import keys
from schemas.codec import Decoder
from schemas.messages import EndOfStream, EventBatch
from services.common.continuity import Arrival, Change, Continuity, Order, ProducerWatch
from services.common.flow import Acker
from services.common.runtime import CheckFailed, ServiceRuntime, load_factory, release_pending
from services.config import TrackerServiceConfig
from services.tracker import health
from services.tracker.dispatch import Dispatcher
from services.tracker.plausibility import BatchCheck
from services.tracker.publishing import MAX_ROWS_PER_MESSAGE, TrackOutput
from services.tracker.verdicts import VerdictWindows

log = logging.getLogger(__name__)

__all__ = ["MAX_ROWS_PER_MESSAGE", "TrackerService", "TrackerServiceConfig", "load_core", "main"]


def load_core(cfg: TrackerServiceConfig) -> tuple[Any, Any]:
    """Return ``(factory, core_config)``: the tracker factory and its AemotConfig.

    Raises
    ------
    ConfigError
        Unknown plug-in, or a bad tracker configuration.
    ModelError
        The classifier model cannot be read or was trained on another patch geometry.
    """
    from aemot_core.config import tracking_config

    def make_config(model_thr, model_validation):
        # the same configuration as `aemot track` with the same options
        thr = cfg.threshold if cfg.threshold is not None else model_thr
        return tracking_config(cfg.core_config, cfg.preset, cfg.set_overrides, cfg.validation,
                               thr, cfg.sample_us, model_validation)

    if cfg.validation == "classifier":
        from aemot_core.classifier.model import classifier_and_config

        # the workers' model: its patch geometry must be the tracker's; it lends its threshold
        # and recommended evidence thresholds
        _, core_cfg = classifier_and_config(cfg.model_path, make_config)
    else:
        core_cfg = make_config(None, None)
    return load_factory(cfg.tracker_impl, "tracker implementation"), core_cfg


#: recent batch headers kept to recognise a conflicting re-send (two producers under one id)
RECENT_HEADERS = 512

#: a second producer or a rejected batch keeps the status unhealthy this long (s)
REPORT_S = 30.0


class _Stream:
    """The current input stream (one source run): its totals and plausibility state."""

    def __init__(self, src: str, first_index: int = 0, check: BatchCheck | None = None) -> None:
        self.src = src
        self.first_index = first_index  # global index of the first event seen
        self.next_index = first_index   # global index after the last accepted batch
        self.events = 0
        self.batches = 0
        self.rejected_batches = 0
        self.rejected_events = 0
        self.ended: EndOfStream | None = None
        self.check = check
        #: seq -> (first_index, n, t0_us, t1_us) of recent batches taken
        self.headers: dict[int, tuple[int, int, int, int]] = {}

    def remember(self, msg: EventBatch) -> None:
        """Keep the header of a batch taken (bounded)."""
        self.headers[msg.seq] = (msg.first_index, msg.n, msg.t0_us, msg.t1_us)
        if len(self.headers) > RECENT_HEADERS:
            for k in sorted(self.headers)[: len(self.headers) - RECENT_HEADERS]:
                del self.headers[k]


class TrackerService:
    """The tracker service's state machine, driven by :func:`main`'s loop.

    Parameters
    ----------
    cfg : TrackerServiceConfig
        Configuration.
    session : zenoh.Session
        Open session.
    stop : threading.Event
        Set on SIGINT/SIGTERM.
    rt : ServiceRuntime
        Identity and counters.
    """

    def __init__(self, cfg: TrackerServiceConfig, session: Any, stop: threading.Event,
                 rt: ServiceRuntime) -> None:
        import zenoh

        self.cfg = cfg
        self.stop = stop
        self.rt = rt
        self.counters = rt.counters
        self.counters.update(events=0, batches=0, gaps=0, rejected_batches=0, samples=0,
                             lifecycle=0, verdicts_applied=0, verdicts_late=0,
                             verdicts_failed=0, boundary_wait_s=0.0, streams=0,
                             events_missing=0, duplicate_batches=0, sources_back=0,
                             joined_at_seq=0, joined_at_event=0, id_offset=0,
                             foreign_batches=0, rejected_events=0, implausible_seq=0,
                             conflicting_batches=0, time_jumps_followed=0)
        #: batches ignored per foreign producer (bounded: the first 100 producer ids)
        self.foreign: dict[str, int] = {}
        #: plausibility rejections per kind (see services.tracker.plausibility)
        self.rejected_kinds: dict[str, int] = {}
        self._last_problem = {"foreign": -1e9, "rejected": -1e9}
        self.factory, self.core_cfg = load_core(cfg)
        classify = (self.core_cfg.validation.mode == "classifier"
                    and self.core_cfg.validation.emit_patches != "never")
        self.decoder = Decoder("events")
        rt.decoders.append(self.decoder)
        site, cam = rt.site, cfg.camera
        self.events_key = keys.events_key(site, cam)
        self.inbox: queue.Queue[tuple[bytes, int]] = queue.Queue(maxsize=cfg.inbox)
        self.acker = Acker(session, site, cam, "events", rt.instance_id, "tracker")
        rt.defer(self.acker.close)
        self.dispatcher: Dispatcher | None = None
        if classify:
            self.dispatcher = Dispatcher(session, site, rt.instance_id, cfg.max_in_flight,
                                         cfg.request_timeout_s, cfg.max_attempts,
                                         cfg.max_pending_rows)
            rt.decoders.append(self.dispatcher.decoder)
            rt.defer(self.dispatcher.close)
        self.output = TrackOutput(session, rt, cam, cfg.publish_period_ms, cfg.tracks_window,
                                  self._while_waiting, stop.is_set,
                                  replay=cfg.tracks_replay, sink_timeout_s=cfg.sink_timeout_s,
                                  hold_for_sinks=cfg.sink_grace_s if cfg.wait_subscribers
                                  else None)
        rt.decoders += [self.output.gate_tracks.decoder, self.output.gate_life.decoder]
        self.verdicts = VerdictWindows(cfg.verdict_mode, cfg.verdict_delay_events,
                                       cfg.verdict_max_lag_events, cfg.verdict_timeout_s,
                                       cfg.request_rows, self.dispatcher, stop, self._emit,
                                       self.acker.tick, self.counters)
        # indirect=False: the (short) callback runs on zenoh's receive thread, not in a Python
        # thread fed by a channel: one thread wake-up and GIL hand-over less per batch
        self.sub = session.declare_subscriber(
            self.events_key, zenoh.handlers.Callback(self._on_sample, indirect=False))
        rt.defer(self.sub.undeclare)
        # who holds a source token; a source that dies without an end of stream: its token goes
        self.sources = ProducerWatch(session, site, "source")
        rt.defer(self.sources.close)
        self.cont = Continuity(owner=cfg.source_id, max_jump=cfg.max_seq_jump)
        #: a batch that jumps in time, held until the next batch says whether it is real
        self.held: EventBatch | None = None
        self._held_problem: tuple[str, str] | None = None
        self.stream: _Stream | None = None
        self.streams_done = 0
        self._stall_logged = False

    @property
    def tracker(self) -> Any:
        """The core of the current stream (None before the first)."""
        return self.verdicts.tracker

    # --------------------------------------------------------------- zenoh callback
    def _on_sample(self, sample: Any) -> None:
        # zenoh callback thread: copy the payload out and hand it over. The source's credit
        # window keeps this queue far from full; if a producer ignores credits, put() blocks
        # and zenoh back-pressure reaches it (BLOCK), nothing is dropped.
        self.inbox.put((sample.payload.to_bytes(), time.time_ns()))

    # --------------------------------------------------------------- loop helpers
    def pump(self, timeout: float = 0.0) -> None:
        """Handle dispatcher events (replies, joins) and send queued requests."""
        self.verdicts.pump(timeout)

    def publish(self, force: bool = False) -> None:
        """Publish buffered samples if the period elapsed (or ``force``)."""
        self.output.publish(self.tracker, force)

    def _while_waiting(self, timeout: float) -> None:
        self.acker.tick()
        self.pump(timeout)

    def _emit(self, upd: Any) -> None:
        tr = self.tracker
        self.output.add(upd, tr.t_us if tr is not None and tr.t_us is not None else 0)
        if upd.requests.shape[0]:
            self.verdicts.submit(upd.requests, upd.patches)

    def check_source_gone(self) -> None:
        """Report a source that vanished without an end of stream; end its stream after grace.

        Called when the inbox is empty. While the source is gone (up to ``source_grace_s``) the
        stream stays open, the tracker keeps its state and keeps acknowledging where it is, and
        the status says the stream is stalled; a source restarted under the same id continues
        the stream there (see the source's ``resume``). After the grace (at least 0.5 s, so
        data still in flight on another callback thread arrives first) the stream ends with
        ``reason=error`` so sinks still close complete files.
        """
        while self.sources.back:
            src = self.sources.back.pop()
            st = self.stream
            if st is not None and st.ended is None and st.src == src:
                self.counters["sources_back"] += 1
                self._stall_logged = False
                log.warning("source %s is back: its stream continues after seq %d (%d events)",
                            src, self.cont.next_seq - 1, st.first_index + st.events)
        st = self.stream
        if st is None or st.ended is not None:
            return
        gone = self.sources.gone.get(st.src)
        if gone is None:
            return
        down = time.monotonic() - gone
        if not self._stall_logged:
            self._stall_logged = True
            self.counters["sources_lost"] = self.counters.get("sources_lost", 0) + 1
            log.warning("source %s disappeared without an end of stream (crashed?) after seq "
                        "%d (%d events): stream stalled, waiting %.1f s for it to come back",
                        st.src, self.cont.next_seq - 1, st.first_index + st.events,
                        self.cfg.source_grace_s)
        if down >= max(0.5, self.cfg.source_grace_s):
            log.warning("source %s did not come back within %.1f s: ending the stream after "
                        "%d events", st.src, self.cfg.source_grace_s, st.events)
            self._stall_logged = False
            self.finish_stream(None, reason="error")

    def wait_ready(self) -> None:
        """Wait for ``wait_workers`` workers and ``wait_subscribers`` sinks (bounded).

        Keeps heartbeating the events acker meanwhile, so the source keeps this tracker in its
        consumer set.
        """
        cfg = self.cfg
        if not cfg.wait_subscribers and not (cfg.wait_workers and self.dispatcher is not None):
            return
        log.info("waiting for %d track subscriber(s) and %d classifier worker(s)",
                 cfg.wait_subscribers, cfg.wait_workers if self.dispatcher is not None else 0)
        deadline = time.monotonic() + cfg.wait_timeout_s
        sinks = self.output.gate_tracks

        def ready() -> bool:
            subs = (len(sinks.consumers()) >= cfg.wait_subscribers
                    and (not cfg.wait_subscribers or self.output.tracks.matching))
            workers = (self.dispatcher is None
                       or len(self.dispatcher.workers) >= cfg.wait_workers)
            return subs and workers

        while not ready() and not self.stop.is_set() and time.monotonic() < deadline:
            self._while_waiting(0.02)
        if not ready():
            log.warning("not ready after %.0f s (sinks %d/%d, workers %d/%d); starting anyway",
                        cfg.wait_timeout_s, len(sinks.consumers()), cfg.wait_subscribers,
                        len(self.dispatcher.workers) if self.dispatcher else 0, cfg.wait_workers)

    # --------------------------------------------------------------- events
    def warm_up(self) -> None:
        """Run the core once on a few synthetic events so JIT compilation is not on the clock."""
        t0 = time.monotonic()
        ev = np.zeros(64, EVENT_DTYPE)
        ev["x"] = np.arange(64) % 32 + 16
        ev["y"] = np.arange(64) // 2 % 32 + 16
        ev["p"] = 1
        ev["t"] = np.arange(64) * 10
        tr = self.factory(self.core_cfg, width=64, height=64)
        upd = tr.process(ev)
        if upd.requests.shape[0]:
            tr.apply_verdicts(upd.requests["track_id"], np.ones(upd.requests.shape[0]))
        log.info("core warmed up in %.2f s", time.monotonic() - t0)

    def _new_stream(self, msg: EventBatch) -> None:
        """The first batch of a source's run: a fresh core, ids above every id published."""
        self.acker.reset()  # acks of an earlier stream of the same source id
        width = msg.width or self.cfg.width
        height = msg.height or self.cfg.height
        check = BatchCheck(msg.width, msg.height, int(self.cfg.max_time_jump_s * 1e6),
                           follow=self.cfg.time_jump == "follow")
        self.stream = _Stream(msg.src, msg.first_index, check)
        # track ids of later streams (a restart of this tracker joins mid-stream) start above
        # every id published before: ids never collide in a sink
        self.output.set_id_offset(max(self.output.max_id_out,
                                      msg.first_index if msg.seq else 0))
        if msg.seq != 0:
            self.counters["joined_at_seq"] = msg.seq
            self.counters["joined_at_event"] = msg.first_index
            log.warning("joined stream %s at seq %d, event %d (a restart? events before it "
                        "were not seen here); track ids start above %d", msg.src, msg.seq,
                        msg.first_index, self.output.id_offset)
        if not width or not height:
            raise ConfigError(f"stream from {msg.src} does not give the sensor size; start the "
                              f"tracker with --width and --height")
        self.verdicts.reset(self.factory(self.core_cfg, width=int(width), height=int(height)))
        log.info("new stream from %s: %dx%d, validation %s, verdicts %s (D=%d)", msg.src,
                 width, height, self.core_cfg.validation.mode,
                 self.cfg.verdict_mode if self.dispatcher is not None else "none",
                 self.cfg.verdict_delay_events)

    def handle(self, items: list[tuple[bytes, int]]) -> None:
        """Decode and process messages from the events key, in order.

        Consecutive event batches of one stream are concatenated and processed by one core
        call (results do not depend on chunking; it saves the per-call overhead when batches
        are small or the tracker is catching up).
        """
        group: list[EventBatch] = []
        for payload, _recv_ns in items:
            msg = self.decoder(payload, ("event_batch", "end_of_stream"), self.events_key)
            if msg is None:
                continue
            src, seq = msg.src, msg.seq  # type: ignore[attr-defined]
            arr = self.cont.classify(src, seq)
            if arr.change is Change.FOREIGN:
                self._foreign(msg, "the stream belongs to "
                              + (f"the declared source {self.cfg.source_id}"
                                 if self.cfg.source_id else f"source {self.cont.src}"))
                continue
            if arr.change is not Change.SAME:
                if (arr.change in (Change.FIRST, Change.NEW_PUBLISHER) and not self.cfg.source_id
                        and not self.sources.holds_token(src)):
                    self._foreign(msg, f"it holds no liveliness token alive/source/{src}")
                    continue
                self._flush(group)
                st = self.stream
                if st is not None and st.ended is None:
                    log.warning("stream from %s replaced by %s before its end%s", st.src, src,
                                " (it restarted a new stream)"
                                if arr.change is Change.RESTARTED else "")
                    self.finish_stream(None)
                if isinstance(msg, EndOfStream):
                    if arr.change is Change.AGAIN:
                        continue  # duplicate end of an ended stream
                    # an end of stream as the first message seen of a run
                    self.stream = _Stream(src, msg.count)
                else:
                    assert isinstance(msg, EventBatch)
                    self._new_stream(msg)
                self.cont.start(src, seq, restarted=arr.change is Change.RESTARTED)
            elif arr.order is Order.DUPLICATE:
                # re-sent after a restart (the source replays what was not acknowledged)
                self.cont.skip_duplicate()
                self.counters["duplicate_batches"] += 1
                if isinstance(msg, EventBatch):
                    self._check_conflict(msg)
                continue
            elif arr.order is Order.IMPLAUSIBLE:
                self.cont.implausible += 1
                self.counters["implausible_seq"] += 1
                self.decoder.count_external(
                    "implausible_seq", f"batch seq {seq} from {src} is {arr.missing} messages "
                    f"ahead of the expected {self.cont.next_seq} (more than --max-seq-jump "
                    f"{self.cfg.max_seq_jump}): rejected", src)
                self._last_problem["rejected"] = time.monotonic()
                continue
            if isinstance(msg, EndOfStream):
                if self.held is not None:  # the last batch: the real stream's own
                    self._take(group, [self._release_held("it was the stream's last batch")])
                self._account(arr, seq, src)
                self._flush(group)
                self.finish_stream(msg)
                continue
            assert isinstance(msg, EventBatch)
            take = self._screen(msg)
            self._account(arr, seq, src, taken=any(m is msg for m in take))
            self._take(group, take)
        self._flush(group)

    def _account(self, arr: Any, seq: int, src: str, taken: bool = True) -> None:
        """Tell the continuity about an owner's message: taken, or rejected for its content."""
        if arr.order is Order.GAP:
            self.counters["gaps"] += arr.missing
            self.decoder.count_external("seq_gap", f"events seq {seq} where "
                                        f"{self.cont.next_seq} was expected", src)
        if taken:
            self.cont.accept(arr, seq)
        else:
            self.cont.reject(seq)

    def _take(self, group: list[EventBatch], batches: list[EventBatch]) -> None:
        st = self.stream
        assert st is not None
        for m in batches:
            st.remember(m)
            group.append(m)

    def _foreign(self, msg: Any, why: str) -> None:
        """A message of a producer that does not own the stream: counted, reported, ignored."""
        src = msg.src
        self.counters["foreign_batches"] += 1
        if src in self.foreign or len(self.foreign) < 100:
            self.foreign[src] = self.foreign.get(src, 0) + 1
        self._last_problem["foreign"] = time.monotonic()
        self.decoder.count_external(
            "foreign_producer", f"second producer {src} on {self.events_key} ({msg.type} seq "
            f"{msg.seq}) ignored: {why}", src)

    def _screen(self, msg: EventBatch) -> list[EventBatch]:
        """The batches to take now for an owner's batch in order (BatchCheck; see
        :mod:`services.tracker.plausibility` for the held time jumps)."""
        st = self.stream
        if st is None or st.check is None:
            return [msg]
        chk = st.check
        ev = msg.events()
        held = self.held
        if held is not None:
            self.held = None
            hev = held.events()
            if msg.seq == held.seq:  # another batch for the held seq
                if self._problem(msg, ev, chk.last_t) is None:
                    self._reject(held, self._held_problem)
                    chk.accept(ev)
                    return [msg]
                self.held = held  # both implausible: this one is rejected, the held one waits
                self._reject(msg, self._problem(msg, ev, chk.last_t))
                return []
            if msg.seq == held.seq + 1 and \
                    self._problem(msg, ev, int(hev["t"][-1]) if hev.shape[0] else None) is None:
                # the next batch continues from the held one: the stream itself jumped
                self.counters["time_jumps_confirmed"] = \
                    self.counters.get("time_jumps_confirmed", 0) + 1
                log.warning("stream %s jumped %.3g s in event time at batch %d (the next batch "
                            "continues from there): taken", msg.src,
                            (int(hev["t"][0]) - (chk.last_t or 0)) / 1e6, held.seq)
                self.cont.accept(Arrival(Change.SAME, Order.NEXT), held.seq)
                chk.accept(hev)
                chk.accept(ev)
                return [held, msg]
            self._reject(held, self._held_problem)
        problem = self._problem(msg, ev, chk.last_t)
        if problem is None:
            chk.accept(ev)
            return [msg]
        if problem[0] == "time_jump":
            self.held, self._held_problem = msg, problem  # until the next batch tells
            self.cont.reject(msg.seq)  # (so that the next one is not a gap)
            return []
        self._reject(msg, problem)
        return []

    def _release_held(self, why: str) -> EventBatch:
        held = self.held
        assert held is not None and self.stream is not None and self.stream.check is not None
        self.held = None
        log.warning("stream %s: batch %d jumped in event time; taken (%s)", held.src, held.seq,
                    why)
        self.cont.accept(Arrival(Change.SAME, Order.NEXT), held.seq)
        self.stream.check.accept(held.events())
        return held

    def _problem(self, msg: EventBatch, ev: np.ndarray,
                 last_t: int | None) -> tuple[str, str] | None:
        st = self.stream
        assert st is not None and st.check is not None
        before = st.check.followed
        problem = st.check.problem(ev, msg.t0_us, msg.t1_us, msg.width, msg.height, last_t)
        if st.check.followed != before:
            self.counters["time_jumps_followed"] += 1
            log.warning("stream %s: batch %d jumps in event time (>%g s); following it "
                        "(--time-jump follow)", msg.src, msg.seq, self.cfg.max_time_jump_s)
        return problem

    def _reject(self, msg: EventBatch, problem: tuple[str, str] | None) -> None:
        """Reject an owner's batch for its content, alone: counted, reported, acknowledged
        (so a run of bad batches cannot stall the source's credits)."""
        st = self.stream
        assert st is not None and problem is not None
        kind, text = problem
        st.rejected_batches += 1
        st.rejected_events += msg.n
        self.rejected_kinds[kind] = self.rejected_kinds.get(kind, 0) + 1
        self.counters["rejected_batches"] += 1
        self.counters["rejected_events"] += msg.n
        self._last_problem["rejected"] = time.monotonic()
        self.decoder.count_external(kind, f"batch {msg.seq} from {msg.src} rejected: {text}",
                                    msg.src)
        if msg.seq >= self.cont.next_seq:
            self.cont.reject(msg.seq)
        self.acker.ack(st.src, msg.seq, st.next_index)

    def _check_conflict(self, msg: EventBatch) -> None:
        """A duplicate whose header differs from the batch taken with that seq: two producers
        publish under one id (or a forged re-send). Loud: counted and reported."""
        st = self.stream
        known = st.headers.get(msg.seq) if st is not None else None
        if known is not None and known != (msg.first_index, msg.n, msg.t0_us, msg.t1_us):
            self.counters["conflicting_batches"] += 1
            self._last_problem["foreign"] = time.monotonic()
            self.decoder.count_external(
                "conflicting_batch", f"a second batch {msg.seq} from {msg.src} differs from the "
                f"one processed (events {msg.first_index}+{msg.n} vs {known[0]}+{known[1]}): "
                f"two producers use the id {msg.src}", msg.src)

    def _flush(self, group: list[EventBatch]) -> None:
        """Process a group of consecutive batches of the current stream, then ack the last."""
        if not group:
            return
        st = self.stream
        assert st is not None
        if not self.output.stamp_pending:
            self.output.stamp_pending = group[0].stamp_ns
        # several batches: join their raw bytes (one memcpy; np.concatenate of the structured
        # arrays costs ~1.5 ms per 32 batches in dtype promotion and field-wise copies)
        events = group[0].events() if len(group) == 1 else \
            np.frombuffer(b"".join([m.ev for m in group]), dtype=EVENT_DTYPE)
        try:
            self.verdicts.process(events)
        except AemotError as e:
            if len(group) == 1:
                self._reject_core(group[0], e)
            else:  # find the bad batch: the core validated before changing any state
                for m in group:
                    try:
                        self.verdicts.process(m.events())
                    except AemotError as e1:
                        self._reject_core(m, e1)
        n = sum(m.n for m in group)
        st.events += n
        st.batches += len(group)
        st.next_index = group[-1].first_index + group[-1].n
        self.counters["events"] += n
        self.counters["batches"] += len(group)
        self.publish()
        # (seq, count): the count is the stream's global index after the batch, where a
        # restarted source resumes (it skips that many events of its file)
        self.acker.ack(st.src, group[-1].seq, st.next_index)
        group.clear()

    def _reject_core(self, msg: EventBatch, err: Exception) -> None:
        assert self.stream is not None
        self.stream.rejected_batches += 1
        self.counters["rejected_batches"] += 1
        self.rejected_kinds["core"] = self.rejected_kinds.get("core", 0) + 1
        self._last_problem["rejected"] = time.monotonic()
        self.decoder.count_external("rejected_batch", f"batch {msg.seq}: {err}", msg.src)

    def finish_stream(self, eos: EndOfStream | None, reason: str | None = None) -> None:
        """End of the input stream: drain verdicts, publish everything, send end markers.

        ``eos`` is the source's end of stream, or None when the stream ends otherwise (this
        service stops, or the source vanished: ``reason="error"``).
        """
        st = self.stream
        if reason is None:
            reason = "eof" if eos is not None and eos.reason == "eof" else "shutdown"
        if self.held is not None:  # a time jump nothing confirmed
            held, self.held = self.held, None
            self._reject(held, self._held_problem)
        if st is not None:
            self.cont.end()
            st.ended = eos or EndOfStream(src=st.src, stream="events", seq=self.cont.next_seq,
                                          count=st.events, reason="shutdown")
            gaps = self.cont.run_gaps
            missing = eos.count - st.first_index - st.events - st.rejected_events \
                if eos is not None else 0
            if eos is not None and (missing > 0 or gaps):
                self.counters["events_missing"] += max(missing, 0)
                log.error("stream %s ended: source sent %d events in %d messages, received %d "
                          "(from event %d) with %d missing messages", st.src, eos.count,
                          eos.seq, st.events + st.rejected_events, st.first_index, gaps)
            elif eos is not None:
                log.info("stream %s ended (%s): %d events in %d batches, all received", st.src,
                         eos.reason, st.events, st.batches)
        self.verdicts.drain(self.cfg.drain_timeout_s)
        self.publish(force=True)
        tr = self.tracker
        self.output.end(reason, tr.events_processed if tr is not None else 0)
        if st is not None and eos is not None:
            self.acker.ack(st.src, eos.seq, eos.count, done=True)
        self.streams_done += 1
        self.counters["streams"] = self.streams_done
        if tr is not None:
            for k, v in tr.stats.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    self.counters[f"core_{k}"] = v

    def wait_sinks(self) -> bool:
        """Wait until every track consumer acknowledged the end markers."""
        return self.output.wait_acked(1.0 if self.stop.is_set() else self.cfg.drain_timeout_s)

    def update_health(self) -> None:
        """Set the status queryable's ``healthy``/``detail`` from the current state."""
        self.rt.healthy, self.rt.detail = health.tracker_health(self)

    def summary(self) -> dict[str, Any]:
        """Counters for the shutdown line / status."""
        return health.tracker_summary(self)


def main(cfg: TrackerServiceConfig, session: Any, stop: threading.Event,
         rt: ServiceRuntime) -> dict[str, Any]:
    """Run the tracker service until stopped (or the first stream ended, with ``exit_on_eos``).

    Raises
    ------
    CheckFailed
        With ``exit_on_eos``, if events were missing from the stream.
    """
    rt.camera = cfg.camera
    svc = TrackerService(cfg, session, stop, rt)
    svc.warm_up()
    svc.acker.announce()
    rt.announce()
    svc.wait_ready()
    log.info("tracker %s ready on %s", rt.instance_id, svc.events_key)
    last_status = time.monotonic()
    while not stop.is_set():
        try:
            items = [svc.inbox.get(timeout=0.02)]
        except queue.Empty:
            svc.pump()
            svc.publish()
            svc.output.resend()
            svc.acker.tick()
            svc.check_source_gone()
            release_pending()
        else:
            n = 0
            while n < cfg.coalesce_messages:  # take what is already waiting, bounded
                try:
                    items.append(svc.inbox.get_nowait())
                except queue.Empty:
                    break
                n += 1
            svc.handle(items)
            items = []  # (no payload stays referenced while idle)
            svc.pump()
        if time.monotonic() - last_status > 1.0:
            last_status = time.monotonic()
            svc.update_health()
            if svc.dispatcher is not None:
                for k, v in svc.dispatcher.snapshot().items():
                    if isinstance(v, (int, float)):
                        rt.counters[f"clf_{k}"] = v
        if cfg.exit_on_eos and svc.streams_done:
            break
    if svc.stream is not None and svc.stream.ended is None:
        log.info("stopping mid-stream: flushing what was processed")
        items = []
        while True:  # process what was already received before the stop
            try:
                items.append(svc.inbox.get_nowait())
            except queue.Empty:
                break
        svc.handle(items)
        if svc.stream is not None and svc.stream.ended is None:
            svc.finish_stream(None)
    rt.state = "draining"
    if svc.streams_done:
        svc.wait_sinks()
    out = svc.summary()
    problems = health.run_problems(out)
    if problems:
        log.error("the run %s: %s", "was not complete" if not cfg.allow_loss else
                  "was not complete (--allow-loss)", "; ".join(problems))
    if cfg.exit_on_eos and problems and not cfg.allow_loss and not stop.is_set():
        raise CheckFailed("; ".join(problems), out)  # (a stopped run exits 0, as documented)
    return out
