"""Fuzzing the wire decoders (schemas.codec): random bytes, valid messages of every type with
fields replaced by wrong types / oversized values, wrong or unknown versions, unknown fields,
truncated payloads. Property: ``decode`` returns a valid model or raises WireSchemaError with a
kind in ERROR_KINDS; ``Decoder`` never raises and counts every rejection."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aemot_core.errors import SchemaError
from aemot_core.events import EVENT_DTYPE
from aemot_core.outputs import LIFECYCLE_DTYPE, PATCH_REQUEST_DTYPE, SAMPLE_DTYPE
from schemas import codec
from schemas.messages import (
    Ack,
    EndOfStream,
    ServiceError,
    ServiceStatus,
)

pytestmark = pytest.mark.timeout(120)
SET = dict(deadline=None)


def _valid_payloads() -> dict[str, bytes]:
    ev = np.zeros(3, EVENT_DTYPE)
    ev["x"], ev["y"], ev["p"], ev["t"] = [1, 2, 3], [4, 5, 6], [1, -1, 1], [10, 20, 30]
    return {
        "event_batch": codec.encode_event_batch("cam0", 0, 0, ev, 64, 48, 123),
        "track_update": codec.encode_track_update("trk", 1, 30, 3, np.zeros(2, SAMPLE_DTYPE),
                                                  1, 1, 5, 4),
        "lifecycle": codec.encode_lifecycle("trk", 2, 30, np.zeros(2, LIFECYCLE_DTYPE), 5, 4),
        "patch_request": codec.encode_patch_request(
            "trk", 7, 0, np.zeros(2, PATCH_REQUEST_DTYPE), np.zeros((2, 28, 28), np.float32), 9),
        "verdicts": codec.encode_verdicts("w1", 7, np.array([0.1, 0.9], np.float32), "m", 2, 10),
        "end_of_stream": codec.encode(EndOfStream(src="cam0", stream="events", seq=3, count=3)),
        "ack": codec.encode(Ack(consumer="c", role="sink", stream="tracks", seq=2)),
        "status": codec.encode(ServiceStatus(role="tracker", id="t1", site="lab",
                                             state="running", counters={"a": 1, "b": 2.5},
                                             errors={"invalid": 1})),
        "error": codec.encode(ServiceError(code="schema", message="bad", request_id=3)),
    }


VALID = _valid_payloads()
TYPES = sorted(VALID)


def check_decode(payload, expect=None):
    """decode() either returns a consistent model or raises WireSchemaError (kind known)."""
    try:
        msg = codec.decode(payload, expect)
    except codec.WireSchemaError as e:
        assert isinstance(e, SchemaError)
        assert e.kind in codec.ERROR_KINDS, e.kind
        assert str(e), "empty error message"
        return None, e
    # accepted: the binary fields must agree with n
    sizes = {"ev": 13, "samples": SAMPLE_DTYPE.itemsize, "rows": LIFECYCLE_DTYPE.itemsize,
             "meta": PATCH_REQUEST_DTYPE.itemsize, "patches": 28 * 28 * 4, "prob": 4}
    for name, size in sizes.items():
        if name in type(msg).model_fields:
            assert len(getattr(msg, name)) == msg.n * size, (name, msg.n)
    return msg, None


def test_valid_payloads_decode():
    for kind, payload in VALID.items():
        msg, err = check_decode(payload)
        assert err is None and msg.type == kind, err


# values of every msgpack type, including oversized ones
SCALARS = (st.none() | st.booleans() | st.integers(-(2 ** 63), 2 ** 64 - 1)
           | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=30)
           | st.binary(max_size=40) | st.sampled_from([2 ** 64 - 1, -(2 ** 63), 10 ** 18])
           | st.just("x" * 5000) | st.just(b"\x00" * 100_000))
VALUES = st.recursive(SCALARS, lambda c: st.lists(c, max_size=4)
                      | st.dictionaries(st.text(max_size=8), c, max_size=4), max_leaves=10)


@settings(max_examples=200, **SET)
@given(data=st.binary(max_size=2000))
def test_random_bytes(data):
    msg, err = check_decode(data)
    # the decoder wrapper never raises and counts
    dec = codec.Decoder("fuzz", log_every_s=1e9)
    out = dec(data)
    assert (out is None) == (err is not None)
    assert dec.rejected + dec.accepted == 1


@settings(max_examples=200, **SET)
@given(obj=VALUES)
def test_random_msgpack_objects(obj):
    check_decode(msgpack.packb(obj, use_bin_type=True))


@settings(max_examples=300, **SET)
@given(kind=st.sampled_from(TYPES), data=st.data())
def test_wrong_field_types(kind, data):
    obj = msgpack.unpackb(VALID[kind], raw=False)
    keys = sorted(obj)
    n_changes = data.draw(st.integers(1, 3))
    for _ in range(n_changes):
        key = data.draw(st.sampled_from(keys + ["extra_field", "type", "v"]))
        action = data.draw(st.sampled_from(["replace", "delete"]))
        if action == "delete":
            obj.pop(key, None)
        else:
            obj[key] = data.draw(VALUES)
    msg, err = check_decode(msgpack.packb(obj, use_bin_type=True))
    if msg is not None:   # whatever was accepted must be a legal message
        assert msg.v == 1 and isinstance(msg.type, str)


@settings(max_examples=150, **SET)
@given(kind=st.sampled_from(TYPES),
       version=st.one_of(st.integers(-(2 ** 63), 2 ** 64 - 1).filter(lambda v: v != 1),
                         st.just(True), st.just(1.5), st.just("1"), st.just(b"\x01"),
                         st.none(), st.just([1])))
def test_wrong_versions(kind, version):
    obj = msgpack.unpackb(VALID[kind], raw=False)
    obj["v"] = version
    msg, err = check_decode(msgpack.packb(obj, use_bin_type=True))
    assert msg is None, f"version {version!r} accepted"
    assert err.kind == "unknown_version", err.kind


@pytest.mark.parametrize("kind", TYPES)
def test_float_version_rejected(kind):
    obj = msgpack.unpackb(VALID[kind], raw=False)
    obj["v"] = 1.0
    msg, err = check_decode(msgpack.packb(obj, use_bin_type=True))
    assert msg is None, f"v=1.0 accepted as {msg!r}"


@settings(max_examples=150, **SET)
@given(kind=st.sampled_from(TYPES), frac=st.floats(0.0, 1.0, exclude_max=True))
def test_truncated_payloads(kind, frac):
    payload = VALID[kind]
    cut = int(len(payload) * frac)
    msg, err = check_decode(payload[:cut])
    assert msg is None, "truncated payload accepted"


@settings(max_examples=150, **SET)
@given(kind=st.sampled_from(["event_batch", "track_update", "lifecycle", "patch_request",
                             "verdicts"]),
       n=st.one_of(st.integers(-5, 10), st.integers(2 ** 40, 2 ** 64 - 1)),
       extra=st.integers(-3, 50))
def test_binary_length_mismatch(kind, n, extra):
    obj = msgpack.unpackb(VALID[kind], raw=False)
    field = {"event_batch": "ev", "track_update": "samples", "lifecycle": "rows",
             "patch_request": "patches", "verdicts": "prob"}[kind]
    obj["n"] = n
    blob = obj[field]
    obj[field] = blob[: max(len(blob) + extra, 0)] if extra < 0 else blob + b"\x00" * extra
    msg, err = check_decode(msgpack.packb(obj, use_bin_type=True))
    # check_decode asserts length consistency on acceptance


@settings(max_examples=100, **SET)
@given(kind=st.sampled_from(TYPES), expect=st.sampled_from(TYPES))
def test_unexpected_type_counted(kind, expect):
    dec = codec.Decoder("fuzz", log_every_s=1e9)
    out = dec(VALID[kind], expect=expect)
    if kind == expect:
        assert out is not None and dec.accepted == 1
    else:
        assert out is None and dec.errors["unexpected_type"] == 1


@settings(max_examples=50, **SET)
@given(payload=st.one_of(st.text(max_size=10), st.none(), st.lists(st.integers()),
                         st.floats(), st.dictionaries(st.text(max_size=3), st.integers())))
def test_non_bytes_payload(payload):
    with pytest.raises(codec.WireSchemaError):
        codec.decode(payload)
    assert codec.Decoder("fuzz", log_every_s=1e9)(payload) is None


@pytest.mark.parametrize("payload", [-1, 256, 2 ** 70])
def test_int_payload_rejected(payload):
    assert codec.Decoder("fuzz", log_every_s=1e9)(payload) is None
    with pytest.raises(codec.WireSchemaError):
        codec.decode(payload)
