"""Bounded memory of the sink on endless streams (the 10-minute soak's sink RSS creep).

What grew, and what these tests hold down:

* the open pyarrow ``ParquetWriter`` keeps the metadata of every row group it wrote until it
  writes the footer (~15 KB per row group of samples, C++ heap, invisible to tracemalloc): a
  Parquet part is closed after ``part_row_groups`` row groups;
* Python state per message: the whole-run latency sample (was a list of floats), the set of
  valid track ids (grew with every track ever promoted).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import tracemalloc
from collections.abc import Callable
from types import SimpleNamespace

import numpy as np
import pyarrow.parquet as pq
import pytest

from aemot_core.outputs import SAMPLE_DTYPE, TrackStatus
from schemas.codec import encode_track_update
from services.common.samples import RecentSample, UniformSample
from services.sink.service import DistinctIds, Sink, SinkConfig
from services.sink.writers import PART_ROW_GROUPS, ParquetStreamWriter


class _Mallinfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
        "fordblks", "keepcost")]


def _malloc_in_use() -> Callable[[], int]:
    """Bytes the C heap has handed out (glibc ``mallinfo2``); skip where there is none."""
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    fn = getattr(libc, "mallinfo2", None)
    if fn is None:
        pytest.skip("needs glibc >= 2.33 (mallinfo2)")
    fn.restype = _Mallinfo2

    def in_use() -> int:
        m = fn()
        return m.uordblks + m.hblkhd
    return in_use


def _rows(n: int, t0: int) -> np.ndarray:
    s = np.zeros(n, SAMPLE_DTYPE)
    s["t_us"] = t0 + np.arange(n)
    s["track_id"] = np.arange(n) % 5 + 1
    s["status"] = TrackStatus.VALID
    s["x"] = np.arange(n) * 0.5
    return s


def _heap_growth_per_row_group(tmp_path, part_row_groups: int) -> float:
    """C heap bytes held per row group written, measured over row groups 500..1500."""
    in_use = _malloc_in_use()
    w = ParquetStreamWriter(tmp_path, "tracks", flush_s=1e9, part_row_groups=part_row_groups)
    for i in range(1500):
        w.write(_rows(50, 50 * i))
        w.flush()
        if i == 499:
            before = in_use()
    grown = in_use() - before
    w.close()
    assert sum(pq.read_metadata(p).num_rows for p in w.files) == 1500 * 50
    return grown / 1000


def test_parquet_memory_is_bounded_by_the_row_group_cap(tmp_path) -> None:
    # the measurement sees the footer metadata of an open part grow (so the test can fail) ...
    uncapped = _heap_growth_per_row_group(tmp_path / "uncapped", 10**9)
    assert uncapped > 4000, uncapped
    # ... and the default cap (128) closes parts before it adds up (1500 row groups: 12 parts)
    capped = _heap_growth_per_row_group(tmp_path / "capped", PART_ROW_GROUPS)
    assert capped < 500, capped


def test_parquet_part_closes_after_part_row_groups(tmp_path) -> None:
    w = ParquetStreamWriter(tmp_path, "tracks", flush_s=1e9, part_row_groups=3)
    for i in range(7):
        w.write(_rows(10, 10 * i))
        w.flush()
    w.close()
    assert [p.name for p in w.files] == [f"tracks-{k:05d}.parquet" for k in range(3)]
    assert [pq.read_metadata(p).num_row_groups for p in w.files] == [3, 3, 1]
    assert sum(pq.read_metadata(p).num_rows for p in w.files) == 70
    assert not list(tmp_path.glob("*.wal"))


class _FakeSession:
    """Just enough of a zenoh session for the sink's ackers."""

    def declare_publisher(self, *args, **kwargs) -> SimpleNamespace:
        return SimpleNamespace(put=lambda data: None, undeclare=lambda: None)


def test_sink_python_state_stays_bounded_over_many_messages(tmp_path) -> None:
    # CSV: written per message, so nothing is buffered that would blur the measurement
    cfg = SinkConfig(out_dir=tmp_path, camera="cam0", site_filter="t", formats=("csv",),
                     lifecycle=False)
    sink = Sink(cfg, _FakeSession(),
                SimpleNamespace(site="t", counters={}, decoders=[], instance_id="sink"))
    # generations of 600 rows (default 1 M) so that these 36 k rows see many of them
    sink.stream_for("t", "cam0").ids_valid = DistinctIds(generation=600)
    rows = _rows(3, 0)

    def run(first: int, last: int) -> None:
        for i in range(first, last):
            rows["t_us"] += 3
            rows["track_id"] = 3 * i + np.arange(3)   # new valid tracks all the time
            sink.handle("aemot/v1/t/cam0/tracks",
                        encode_track_update("trk", i, 0, 0, rows, 3, 0, 1, 1 + i), 10**9)
            if i % 500 == 0:   # what main() does every summary_s
                sink.summary_line(sink.streams[("t", "cam0")], 5.0)

    run(0, 2000)   # warm-up
    tracemalloc.start()
    before, _ = tracemalloc.get_traced_memory()
    run(2000, 12_000)
    after, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    st = sink.streams[("t", "cam0")]
    out = sink.close()["t/cam0"]
    # a list of every latency (32 B each) and a set of every valid id (~60 B each, 3 per
    # message) would have added ~0.3 + 1.8 MB over these 10 000 messages
    assert after - before < 200_000, after - before
    assert out["samples"] == 12_000 * 3 and out["valid_track_ids"] == 3 * 12_000
    assert out["latency_samples"] == len(st.latency_ms) == 12_000


def test_distinct_ids_counts_exactly_while_forgetting_old_ids() -> None:
    ids = DistinctIds(generation=100)
    for i in range(1000):
        # ids 0..9 stay alive the whole time, one new id per message
        ids.update(np.array([i % 10, 10 + i]), 10)
    assert len(ids) == 10 + 1000
    assert len(ids._new) + len(ids._old) <= 2 * (10 + 10 + 1)


def test_uniform_sample_is_bounded_and_spread_over_everything_added() -> None:
    s = UniformSample(capacity=1000)
    for x in range(100_000):
        s.add(float(x))
    v = s.values()
    assert 500 <= len(s) <= 1000 and s._buf.shape == (1000,)
    assert np.all(np.diff(v) == s.stride)                   # evenly spaced
    assert v[0] < s.stride and v[-1] > 100_000 - s.stride   # over the whole run
    with pytest.raises(ValueError):
        UniformSample(capacity=3)


def test_recent_sample_keeps_the_newest_values() -> None:
    s = RecentSample(capacity=100)
    for x in range(1050):
        s.add(float(x))
    assert len(s) == 100 and sorted(s.values()) == list(range(950, 1050))
    r = RecentSample(capacity=10)
    r.add(1.0)
    assert r.values().tolist() == [1.0]
