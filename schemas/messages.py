"""Versioned wire messages (schema version 1) exchanged by the AEMOT services.

Every message is **one msgpack map** whose keys are the field names below. Two fields are common
to all messages:

``v``
    the schema version (an integer, ``1`` for everything in this module). A reader rejects any
    other version with a :class:`~aemot_core.errors.SchemaError`; a change of any field's meaning
    or layout bumps it (and the ``v1`` chunk of the key layout).
``type``
    the message kind (``"event_batch"``, ``"track_update"``, ...): several kinds share a key
    (a stream and its end-of-stream marker), and the reader dispatches on it.

Bulk arrays are never msgpack lists: they travel as one msgpack ``bin`` field holding the packed,
little-endian bytes of a fixed numpy structured dtype (13 bytes per event for
:data:`~aemot_core.events.EVENT_DTYPE`). The dtypes are part of the schema; they are spelled out
in each field's description (and hence in the published JSON Schemas, ``schemas/json/``), so a
reader in another language can decode them with a struct definition. The header of each message
is validated (types, ranges, and that each ``bin`` length equals ``n`` times the row size);
the array content itself is not inspected on the wire (the tracker validates events itself).

All timestamps named ``*_ns`` are wall-clock ``time.time_ns()`` of the sender (nanoseconds since
the Unix epoch; used only for latency accounting); ``t*_us`` are event (sensor) times in µs.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from aemot_core.events import EVENT_DTYPE
from aemot_core.outputs import LIFECYCLE_DTYPE, PATCH_REQUEST_DTYPE, PATCH_SIZE, SAMPLE_DTYPE

#: The schema version every message in this module carries in ``v``.
SCHEMA_VERSION = 1

#: Patch payload dtype: float32, row-major ``(n, 28, 28)`` (row = y, column = x).
PATCH_DTYPE = np.dtype("<f4")
#: Verdict payload dtype: one float32 probability per patch.
PROB_DTYPE = np.dtype("<f4")

_ID_PATTERN = r"^[A-Za-z0-9_.\-]{1,64}$"


def _describe(dtype: np.dtype) -> str:
    """Spell a packed structured dtype for the JSON Schema descriptions."""
    fields = ", ".join(f"{name}:{dtype.fields[name][0].str}" for name in dtype.names or ())
    return f"packed little-endian rows of {dtype.itemsize} bytes: [{fields}]"


class _Message(BaseModel):
    """Base of every wire message: frozen, unknown fields rejected."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    v: Literal[1] = Field(SCHEMA_VERSION, description="Schema version; readers reject others.")


def _check_bin(name: str, data: bytes, n: int, itemsize: int) -> None:
    if len(data) != n * itemsize:
        raise ValueError(
            f"field {name!r} holds {len(data)} bytes but n={n} rows of {itemsize} bytes "
            f"need {n * itemsize}"
        )


class EventBatch(_Message):
    """A batch of events from one camera (key ``aemot/v1/<site>/<camera>/events``).

    Sent with ``CongestionControl.BLOCK`` and priority ``DATA``; about 10k events per message.
    ``seq`` counts messages on the key (event batches and the final :class:`EndOfStream` share one
    counter, starting at 0), so a gap is a lost message.
    """

    type: Literal["event_batch"] = "event_batch"
    src: str = Field(..., pattern=_ID_PATTERN, description="Publishing source instance id.")
    seq: int = Field(..., ge=0, description="Message sequence number on this key (0, 1, 2, ...).")
    first_index: int = Field(..., ge=0, description="Global index of the batch's first event in the stream.")
    n: int = Field(..., ge=0, description="Number of events in `ev`.")
    t0_us: int = Field(..., description="Timestamp of the first event (µs).")
    t1_us: int = Field(..., description="Timestamp of the last event (µs), >= t0_us.")
    width: int = Field(..., ge=0, le=65535, description="Sensor width in pixels (0 = unknown).")
    height: int = Field(..., ge=0, le=65535, description="Sensor height in pixels (0 = unknown).")
    stamp_ns: int = Field(..., ge=0, description="Wall clock when the batch was published (ns).")
    ev: bytes = Field(..., description="Events: " + _describe(EVENT_DTYPE) + "; t in µs, p in {-1,+1}.")

    @model_validator(mode="after")
    def _check(self) -> EventBatch:
        _check_bin("ev", self.ev, self.n, EVENT_DTYPE.itemsize)
        if self.t1_us < self.t0_us:
            raise ValueError(f"t1_us={self.t1_us} < t0_us={self.t0_us}")
        return self

    def events(self) -> np.ndarray:
        """The events as a read-only :data:`~aemot_core.events.EVENT_DTYPE` array (no copy)."""
        return np.frombuffer(self.ev, dtype=EVENT_DTYPE, count=self.n)


class EndOfStream(_Message):
    """The last message of a stream (on the stream's own key), with totals for checking.

    A consumer that has seen every ``seq`` before ``seq`` of this message and ``count`` records
    knows it received the whole stream.
    """

    type: Literal["end_of_stream"] = "end_of_stream"
    src: str = Field(..., pattern=_ID_PATTERN, description="Publishing instance id.")
    stream: Literal["events", "tracks", "lifecycle"] = Field(..., description="Which stream ends.")
    seq: int = Field(..., ge=0, description="Sequence number of this message (= data messages sent).")
    count: int = Field(..., ge=0, description="Records sent in the stream (events, samples or lifecycle rows).")
    reason: Literal["eof", "shutdown", "error"] = Field("eof", description="Why the stream ended.")
    upstream_events: int = Field(0, ge=0, description="tracks/lifecycle: events the tracker processed.")
    stamp_ns: int = Field(0, ge=0, description="Wall clock at sending (ns).")


class TrackUpdate(_Message):
    """Track samples (state, covariance summary, status) from a tracker.

    Key ``aemot/v1/<site>/<camera>/tracks``, priority ``DATA_HIGH``, ``BLOCK``. Contains every
    sample row the tracker produced since the previous update, in production order (the rows of
    ``tracks.csv``).
    """

    type: Literal["track_update"] = "track_update"
    src: str = Field(..., pattern=_ID_PATTERN, description="Tracker instance id.")
    seq: int = Field(..., ge=0, description="Message sequence number on this key.")
    t_us: int = Field(..., description="Event time of the last event processed (µs).")
    events_processed: int = Field(..., ge=0, description="Events the tracker has processed so far.")
    n: int = Field(..., ge=0, description="Rows in `samples`.")
    live_valid: int = Field(0, ge=0, description="Valid tracks alive now.")
    live_candidates: int = Field(0, ge=0, description="Candidate tracks alive now.")
    stamp_ns: int = Field(..., ge=0, description="Wall clock when published (ns).")
    src_stamp_ns: int = Field(0, ge=0, description="Publish wall clock (ns) of the oldest event batch whose events are first reflected in this update (0 = none): event-to-track latency = receive time - src_stamp_ns.")
    samples: bytes = Field(..., description="Samples: " + _describe(SAMPLE_DTYPE) + "; status 1 = candidate, 2 = valid.")

    @model_validator(mode="after")
    def _check(self) -> TrackUpdate:
        _check_bin("samples", self.samples, self.n, SAMPLE_DTYPE.itemsize)
        return self

    def rows(self) -> np.ndarray:
        """The samples as a read-only :data:`~aemot_core.outputs.SAMPLE_DTYPE` array."""
        return np.frombuffer(self.samples, dtype=SAMPLE_DTYPE, count=self.n)


class LifecycleUpdate(_Message):
    """Track lifecycle changes (create / promote / delete), published as soon as they happen.

    Key ``aemot/v1/<site>/<camera>/lifecycle``, priority ``INTERACTIVE_HIGH`` (above bulk events
    and samples), ``BLOCK``.
    """

    type: Literal["lifecycle"] = "lifecycle"
    src: str = Field(..., pattern=_ID_PATTERN, description="Tracker instance id.")
    seq: int = Field(..., ge=0, description="Message sequence number on this key.")
    t_us: int = Field(..., description="Event time of the last event processed (µs).")
    n: int = Field(..., ge=0, description="Rows in `rows`.")
    stamp_ns: int = Field(..., ge=0, description="Wall clock when published (ns).")
    src_stamp_ns: int = Field(0, ge=0, description="As in track_update.")
    rows: bytes = Field(..., description="Lifecycle rows: " + _describe(LIFECYCLE_DTYPE) + "; kind 1 create, 2 promote, 3 delete; reason = aemot_core.outputs.Reason.")

    @model_validator(mode="after")
    def _check(self) -> LifecycleUpdate:
        _check_bin("rows", self.rows, self.n, LIFECYCLE_DTYPE.itemsize)
        return self

    def records(self) -> np.ndarray:
        """The rows as a read-only :data:`~aemot_core.outputs.LIFECYCLE_DTYPE` array."""
        return np.frombuffer(self.rows, dtype=LIFECYCLE_DTYPE, count=self.n)


class PatchRequest(_Message):
    """Patches to classify, sent by a tracker as the payload of a ``get`` on one worker's key.

    Key ``aemot/v1/<site>/classify/<worker>`` (one queryable per worker). The reply is a
    :class:`Verdicts` (or a ``reply_err`` carrying a :class:`ServiceError`).
    """

    type: Literal["patch_request"] = "patch_request"
    src: str = Field(..., pattern=_ID_PATTERN, description="Requesting tracker instance id.")
    request_id: int = Field(..., ge=0, description="Tracker-unique request id, echoed in the reply.")
    attempt: int = Field(0, ge=0, description="0 for the first send, 1, 2, ... for retries.")
    n: int = Field(..., ge=1, description="Number of patches.")
    stamp_ns: int = Field(..., ge=0, description="Wall clock when sent (ns).")
    meta: bytes = Field(..., description="Request rows: " + _describe(PATCH_REQUEST_DTYPE) + ".")
    patches: bytes = Field(..., description=f"Raw (not normalised) decayed intensity patches, float32 little-endian, row-major (n, {PATCH_SIZE}, {PATCH_SIZE}), row = y, column = x, centre at [14, 14].")

    @model_validator(mode="after")
    def _check(self) -> PatchRequest:
        _check_bin("meta", self.meta, self.n, PATCH_REQUEST_DTYPE.itemsize)
        _check_bin("patches", self.patches, self.n, PATCH_SIZE * PATCH_SIZE * PATCH_DTYPE.itemsize)
        return self

    def meta_rows(self) -> np.ndarray:
        """The request rows as a :data:`~aemot_core.outputs.PATCH_REQUEST_DTYPE` array."""
        return np.frombuffer(self.meta, dtype=PATCH_REQUEST_DTYPE, count=self.n)

    def patch_array(self) -> np.ndarray:
        """The patches as a read-only float32 ``(n, 28, 28)`` array."""
        return np.frombuffer(self.patches, dtype=PATCH_DTYPE).reshape(self.n, PATCH_SIZE, PATCH_SIZE)


class Verdicts(_Message):
    """A worker's answer to one :class:`PatchRequest`: one probability per patch, same order."""

    type: Literal["verdicts"] = "verdicts"
    worker: str = Field(..., pattern=_ID_PATTERN, description="Answering worker instance id.")
    request_id: int = Field(..., ge=0, description="The request's id.")
    n: int = Field(..., ge=1, description="Number of probabilities (= the request's n).")
    model: str = Field("", max_length=200, description="Model name / file the worker runs.")
    batch: int = Field(1, ge=1, description="Patches in the inference batch this request was part of.")
    infer_us: int = Field(0, ge=0, description="Inference time of that batch (µs).")
    prob: bytes = Field(..., description="Probabilities, float32 little-endian, one per patch, in [0, 1].")

    @model_validator(mode="after")
    def _check(self) -> Verdicts:
        _check_bin("prob", self.prob, self.n, PROB_DTYPE.itemsize)
        return self

    def probabilities(self) -> np.ndarray:
        """The probabilities as a read-only float32 array."""
        return np.frombuffer(self.prob, dtype=PROB_DTYPE, count=self.n)


class Ack(_Message):
    """Flow-control acknowledgement from a stream consumer (credit-based back-pressure).

    Key ``aemot/v1/<site>/<camera>/ack/<stream>/<consumer>``. A consumer announces itself with
    ``seq = -1`` when it starts, then acknowledges the highest ``seq`` it has *processed*, and
    repeats the last ack as a heartbeat at least every 0.5 s. A publisher with a credit window
    ``W`` never has more than ``W`` messages beyond the slowest live consumer's ack.
    """

    type: Literal["ack"] = "ack"
    consumer: str = Field(..., pattern=_ID_PATTERN, description="Consumer instance id.")
    role: str = Field(..., pattern=_ID_PATTERN, description="Consumer role (tracker, sink, ...).")
    stream: Literal["events", "tracks", "lifecycle"] = Field(..., description="Acknowledged stream.")
    publisher: str = Field("", pattern=r"^[A-Za-z0-9_.\-]{0,64}$", description="Publisher instance whose seq is acked ('' before the first message).")
    seq: int = Field(..., ge=-1, description="Highest sequence number processed (-1 = none yet).")
    count: int = Field(0, ge=0, description="Records processed so far.")
    done: bool = Field(False, description="True once the consumer processed the end of stream.")
    stamp_ns: int = Field(0, ge=0, description="Wall clock at sending (ns).")


class ServiceStatus(_Message):
    """Health and counters of one service instance: the reply of ``.../status/<role>/<id>``."""

    type: Literal["status"] = "status"
    role: str = Field(..., pattern=_ID_PATTERN, description="source, tracker, classifier, sink, router.")
    id: str = Field(..., pattern=_ID_PATTERN, description="Instance id.")
    site: str = Field(..., pattern=_ID_PATTERN, description="Site id.")
    camera: str = Field("", description="Camera id ('' if not camera-bound).")
    state: Literal["starting", "running", "draining", "stopped"] = Field(..., description="Lifecycle state of the service.")
    healthy: bool = Field(True, description="False when the service is degraded (see `detail`).")
    detail: str = Field("", max_length=2000, description="Human-readable health detail.")
    version: str = Field("", description="aemot package version.")
    pid: int = Field(0, ge=0)
    host: str = Field("")
    uptime_s: float = Field(0.0, ge=0)
    counters: dict[str, int | float] = Field(default_factory=dict, description="Monotonic counters and gauges.")
    errors: dict[str, int] = Field(default_factory=dict, description="Rejected messages by error kind.")


class ServiceError(_Message):
    """Error payload of a ``reply_err`` (e.g. a malformed patch request sent to a worker)."""

    type: Literal["error"] = "error"
    code: Literal["schema", "model", "overloaded", "internal", "shutting_down"] = Field(..., description="Error class.")
    message: str = Field(..., max_length=4000, description="What was wrong and how to fix it.")
    request_id: int = Field(-1, ge=-1, description="Request id when known.")


#: Every message model by its ``type`` tag.
MESSAGE_TYPES: dict[str, type[_Message]] = {
    "event_batch": EventBatch,
    "end_of_stream": EndOfStream,
    "track_update": TrackUpdate,
    "lifecycle": LifecycleUpdate,
    "patch_request": PatchRequest,
    "verdicts": Verdicts,
    "ack": Ack,
    "status": ServiceStatus,
    "error": ServiceError,
}

#: Zenoh encoding schema names (``Encoding("application/msgpack").with_schema(...)``).
ENCODING_SCHEMA = {name: f"aemot.{cls.__name__}.v{SCHEMA_VERSION}" for name, cls in MESSAGE_TYPES.items()}
