"""EVT 2.0 / 3.0 decoders on streams encoded here from the public word layouts.

The encoders below are test-only and deliberately naive (one word at a time); they cover what
the shared samples may not: EVT 3.0 vectors of both sizes, time-high wrap-arounds (24-bit
EVT 3.0 counter), events before the first TIME_HIGH, and bounded memory on a larger file.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from aemot_core.errors import FormatError
from aemot_core.events import EVENT_DTYPE
from aemot_core.io import open_events, read_events
from aemot_core.io._raw import EvtStreamDecoder, raw_header_bytes


def encode_evt2(ev: np.ndarray) -> bytes:
    """EVT 2.0: a TIME_HIGH word wherever t >> 6 changes, then one CD word per event."""
    t = ev["t"].astype(np.int64)
    cd = (((ev["p"] > 0).astype(np.int64) << 28) | ((t & 0x3F) << 22)
          | (ev["x"].astype(np.int64) << 11) | ev["y"].astype(np.int64))
    th = t >> 6
    new = np.r_[True, th[1:] != th[:-1]]
    words = np.empty(t.size + int(new.sum()), np.int64)
    pos = np.arange(t.size) + np.cumsum(new)  # each CD word goes after its TIME_HIGH words
    words[pos] = cd
    words[pos[new] - 1] = (0x8 << 28) | (th[new] & 0x0FFFFFFF)
    return words.astype("<u4").tobytes()


def encode_evt3(ev: np.ndarray) -> bytes:
    """EVT 3.0 with ADDR_X for lone events and VECT_BASE_X + VECT_12/VECT_8 for runs."""
    words = []
    th = tl = y_cur = None
    i, n = 0, ev.shape[0]
    while i < n:
        x, y, p, t = (int(v) for v in ev[i].tolist())
        if (t >> 12) & 0xFFF != th:
            th = (t >> 12) & 0xFFF
            words.append((0x8 << 12) | th)
            tl = None
        if t & 0xFFF != tl:
            tl = t & 0xFFF
            words.append((0x6 << 12) | tl)
        if y != y_cur:
            y_cur = y
            words.append(y)
        # a run of events at x, x+1, ... with the same y, p, t -> vectors
        j = i + 1
        while (j < n and int(ev["t"][j]) == t and int(ev["y"][j]) == y
               and int(ev["p"][j]) == p and int(ev["x"][j]) == x + (j - i)):
            j += 1
        pol = 1 if p > 0 else 0
        if j - i == 1:
            words.append((0x2 << 12) | (pol << 11) | x)
        else:
            words.append((0x3 << 12) | (pol << 11) | x)
            left = j - i
            while left > 0:
                if left >= 12 or left > 8:
                    k = min(left, 12)
                    words.append((0x4 << 12) | ((1 << k) - 1))
                    left -= k
                else:
                    words.append((0x5 << 12) | ((1 << left) - 1))
                    left -= left
            # the vector base has moved past the run; nothing else depends on it
        i = j
    return np.asarray(words, "<u2").tobytes()


def synthetic_events(n: int, seed: int, t0: int = 1_000_000, width=640, height=480):
    rng = np.random.default_rng(seed)
    ev = np.empty(n, EVENT_DTYPE)
    ev["t"] = t0 + np.cumsum(rng.integers(0, 40, n))
    ev["y"] = rng.integers(0, height, n)
    ev["x"] = rng.integers(0, width - 40, n)
    ev["p"] = rng.choice([-1, 1], n)
    # make runs of neighbouring pixels firing together (vectors in EVT 3.0)
    for start in range(0, n - 30, 97):
        k = int(rng.integers(2, 30))
        ev["t"][start : start + k] = ev["t"][start]
        ev["y"][start : start + k] = ev["y"][start]
        ev["p"][start : start + k] = ev["p"][start]
        ev["x"][start : start + k] = ev["x"][start] + np.arange(k)
    ev["t"] = np.maximum.accumulate(ev["t"])
    return ev


def _order_as_decoded(ev):
    return ev[np.argsort(ev["t"], kind="stable")]


@pytest.mark.parametrize("version", ["evt2", "evt3"])
@pytest.mark.parametrize("chunk", [1, 13, 100_000])
def test_encoded_stream_round_trip(tmp_path, version, chunk):
    ev = synthetic_events(3000, seed=1)
    body = encode_evt2(ev) if version == "evt2" else encode_evt3(ev)
    path = tmp_path / f"s_{version}.raw"
    path.write_bytes(raw_header_bytes(version, 640, 480) + body)
    src = open_events(path, chunk_events=chunk)
    assert (src.format, src.width, src.height) == (version, 640, 480)
    assert np.array_equal(np.concatenate(list(src)), _order_as_decoded(ev))


@pytest.mark.parametrize("version,bits", [("evt3", 24), ("evt2", 34)])
def test_time_counter_wrap_is_unrolled(tmp_path, version, bits):
    ev = synthetic_events(4000, seed=2, t0=(1 << bits) - 40_000)
    assert ev["t"][0] < 1 << bits < ev["t"][-1]
    stored = ev.copy()
    stored["t"] &= (1 << bits) - 1  # what the camera's counter holds
    body = encode_evt3(stored) if version == "evt3" else encode_evt2(stored)
    path = tmp_path / "wrap.raw"
    path.write_bytes(raw_header_bytes(version, 640, 480) + body)
    assert np.array_equal(read_events(path)[0], ev)


def test_stream_decoder_any_split_gives_same_events():
    ev = synthetic_events(2000, seed=3)
    body = encode_evt3(ev)
    whole = np.concatenate(list(EvtStreamDecoder("evt3", "whole").decode(body)))
    dec = EvtStreamDecoder("evt3", "split")
    rng = np.random.default_rng(0)
    cuts = np.sort(rng.integers(0, len(body), 40))
    parts = [body[a:b] for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(body)], strict=True)]
    split = np.concatenate([e for part in parts for e in dec.decode(part)])
    dec.finish()
    assert np.array_equal(split, whole)


def test_events_before_first_time_high_are_dropped(caplog):
    lone = np.asarray([(0x0 << 12) | 5, (0x2 << 12) | 7], "<u2").tobytes()  # y, x: no time
    ev = synthetic_events(50, seed=4)
    dec = EvtStreamDecoder("evt3", "x")
    with caplog.at_level("INFO"):
        got = np.concatenate(list(dec.decode(lone + encode_evt3(ev))))
        dec.finish()
    assert np.array_equal(got, _order_as_decoded(ev))
    assert "before the first TIME_HIGH" in caplog.text


def test_stream_ending_inside_a_word():
    dec = EvtStreamDecoder("evt2", "stream")
    list(dec.decode(encode_evt2(synthetic_events(10, seed=5))[:-1]))
    with pytest.raises(FormatError, match="ends 3 byte"):
        dec.finish()


def test_memory_is_bounded_by_chunk_size(tmp_path):
    ev = synthetic_events(400_000, seed=6)
    path = tmp_path / "big.raw"
    path.write_bytes(raw_header_bytes("evt2", 640, 480) + encode_evt2(ev))
    file_bytes = path.stat().st_size  # ~2 MB
    del ev  # keep only the file
    chunk = 2000
    for _ in open_events(path, chunk_events=chunk):  # warm-up: numba loads its kernels
        pass
    tracemalloc.start()
    n = 0
    for part in open_events(path, chunk_events=chunk):
        n += part.shape[0]
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert n == 400_000
    # a bounded number of chunks in flight (look-ahead, carry, re-chunking), not the file
    assert peak < 25 * chunk * EVENT_DTYPE.itemsize < file_bytes / 3
