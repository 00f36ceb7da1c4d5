"""Wire schemas: round trips, hot-path encoders, counted rejections, JSON Schemas, key layout."""

from __future__ import annotations

import json

import msgpack
import numpy as np
import pytest

from aemot_core.errors import ConfigError, SchemaError
from aemot_core.outputs import LIFECYCLE_DTYPE, PATCH_REQUEST_DTYPE, SAMPLE_DTYPE
from schemas import keys
from schemas.codec import (
    Decoder,
    WireSchemaError,
    decode,
    encode,
    encode_event_batch,
    encode_lifecycle,
    encode_patch_request,
    encode_track_update,
    encode_verdicts,
)
from schemas.export import main as export_main
from schemas.export import render
from schemas.messages import (
    MESSAGE_TYPES,
    Ack,
    EndOfStream,
    EventBatch,
    LifecycleUpdate,
    PatchRequest,
    ServiceError,
    ServiceStatus,
    TrackUpdate,
    Verdicts,
)
from tests.services.fakes import make_events


def test_event_batch_round_trip_keeps_bytes_and_order() -> None:
    ev = make_events(10_000)
    payload = encode_event_batch("src-1", 3, 40_000, ev, 64, 64, 123)
    msg = decode(payload, ("event_batch", "end_of_stream"))
    assert isinstance(msg, EventBatch)
    assert (msg.seq, msg.first_index, msg.n, msg.width, msg.height) == (3, 40_000, 10_000, 64, 64)
    assert msg.t0_us == ev["t"][0] and msg.t1_us == ev["t"][-1]
    np.testing.assert_array_equal(msg.events(), ev)
    assert len(payload) < 13 * 10_000 + 200  # one bin field, no lists


def test_hot_path_encoders_equal_model_encoding() -> None:
    s = np.zeros(3, SAMPLE_DTYPE)
    s["track_id"] = [1, 2, 3]
    life = np.zeros(2, LIFECYCLE_DTYPE)
    meta = np.zeros(2, PATCH_REQUEST_DTYPE)
    patches = np.ones((2, 28, 28), np.float32)
    cases = [
        (encode_track_update("t1", 0, 5, 10, s, 1, 2, 7, 6),
         TrackUpdate(src="t1", seq=0, t_us=5, events_processed=10, n=3, live_valid=1,
                     live_candidates=2, stamp_ns=7, src_stamp_ns=6, samples=s.tobytes())),
        (encode_lifecycle("t1", 1, 5, life, 7, 6),
         LifecycleUpdate(src="t1", seq=1, t_us=5, n=2, stamp_ns=7, src_stamp_ns=6,
                         rows=life.tobytes())),
        (encode_patch_request("t1", 9, 1, meta, patches, 7),
         PatchRequest(src="t1", request_id=9, attempt=1, n=2, stamp_ns=7, meta=meta.tobytes(),
                      patches=patches.tobytes())),
        (encode_verdicts("w1", 9, np.array([0.5, 1.0], np.float32), "m.onnx", 4, 11),
         Verdicts(worker="w1", request_id=9, n=2, model="m.onnx", batch=4, infer_us=11,
                  prob=np.array([0.5, 1.0], np.float32).tobytes())),
    ]
    for payload, model in cases:
        assert decode(payload) == model
        assert decode(encode(model)) == model


def test_every_model_round_trips() -> None:
    msgs = [
        EndOfStream(src="s", stream="events", seq=4, count=10),
        Ack(consumer="c", role="tracker", stream="events", seq=-1),
        ServiceStatus(role="sink", id="k", site="lab", state="running", counters={"a": 1}),
        ServiceError(code="schema", message="bad"),
    ]
    for m in msgs:
        assert decode(encode(m)) == m
    assert set(MESSAGE_TYPES) == {"event_batch", "end_of_stream", "track_update", "lifecycle",
                                  "patch_request", "verdicts", "ack", "status", "error"}


@pytest.mark.parametrize("payload, kind", [
    (b"\xc1", "not_msgpack"),
    (msgpack.packb([1, 2, 3]), "not_a_map"),
    (msgpack.packb({"type": "ack"}), "no_version"),
    (msgpack.packb({"v": 2, "type": "event_batch"}), "unknown_version"),
    (msgpack.packb({"v": True, "type": "ack"}), "unknown_version"),
    (msgpack.packb({"v": 1, "type": "nope"}), "unknown_type"),
    (msgpack.packb({"v": 1, "type": "ack", "consumer": "c", "role": "r", "stream": "events"}),
     "invalid"),
])
def test_bad_messages_raise_a_named_schema_error(payload: bytes, kind: str) -> None:
    with pytest.raises(SchemaError) as err:
        decode(payload)
    assert isinstance(err.value, WireSchemaError) and err.value.kind == kind
    assert str(err.value)


def test_bin_length_and_extra_fields_are_checked() -> None:
    ev = make_events(10)
    d = msgpack.unpackb(encode_event_batch("s", 0, 0, ev, 64, 64, 1))
    d["n"] = 11
    with pytest.raises(SchemaError, match="130 bytes but n=11"):
        decode(msgpack.packb(d))
    d["n"] = 10
    d["extra"] = 1
    with pytest.raises(SchemaError, match="extra"):
        decode(msgpack.packb(d))
    d.pop("extra")
    d["ev"] = "x" * 130  # str is not bin (strict)
    with pytest.raises(SchemaError):
        decode(msgpack.packb(d))
    d["ev"] = ev.tobytes()
    d["t1_us"] = d["t0_us"] - 1
    with pytest.raises(SchemaError, match="t1_us"):
        decode(msgpack.packb(d))


def test_decoder_counts_and_keeps_going() -> None:
    dec = Decoder("events", log_every_s=1000)
    good = encode(EndOfStream(src="s", stream="events", seq=0, count=0))
    assert dec(b"junk") is None
    assert dec(msgpack.packb({"v": 7, "type": "end_of_stream"})) is None
    assert dec(good, "event_batch") is None  # unexpected on this key
    assert dec(good) is not None
    assert dict(dec.errors) == {"not_msgpack": 1, "unknown_version": 1, "unexpected_type": 1}
    assert dec.rejected == 3 and dec.accepted == 1


def test_json_schemas_are_current_and_describe_the_binary_layouts() -> None:
    assert export_main(["--check"]) == 0, "run python -m schemas.export"
    files = render()
    ev = json.loads(files["event_batch.schema.json"])
    assert ev["properties"]["ev"]["format"] == "binary"
    assert "13 bytes" in ev["properties"]["ev"]["description"]
    assert ev["properties"]["v"]["const"] == 1
    assert ev["additionalProperties"] is False


def test_key_layout() -> None:
    assert keys.events_key("lab", "cam0") == "aemot/v1/lab/cam0/events"
    assert keys.tracks_key("*", "*") == "aemot/v1/*/*/tracks"
    assert keys.classify_key("lab", "w1") == "aemot/v1/lab/classify/w1"
    assert keys.alive_key("lab", "classifier", "*") == "aemot/v1/lab/alive/classifier/*"
    assert keys.status_key("lab", "sink", "k") == "aemot/v1/lab/status/sink/k"
    assert keys.ack_key("lab", "cam0", "events", "t") == "aemot/v1/lab/cam0/ack/events/t"
    assert keys.parse_camera_key("aemot/v1/lab/cam0/tracks") == ("lab", "cam0", "tracks")
    for bad in ("a/b", "", "x*", "alive"):
        with pytest.raises(ConfigError):
            keys.events_key("lab", bad)
    with pytest.raises(ConfigError):
        keys.alive_key("lab", "painter", "x")
