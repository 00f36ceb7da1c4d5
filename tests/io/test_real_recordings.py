"""Every shared real recording reads to exactly its events.npy, whole and in tiny chunks."""

from __future__ import annotations

import numpy as np
import pytest

from aemot_core.events import EVENT_DTYPE
from aemot_core.io import open_events, read_events

from .conftest import NEEDS_REAL, RECORDINGS, reference

pytestmark = NEEDS_REAL

#: Formats whose files in the shared data store the sensor size in their header/stream info.
#: (The N-CARS DAT header has no size; meta.json's 120x100 comes from the dataset docs.)
HEADER_HAS_SIZE = {"evt2", "evt3", "aedat4", "rosbag1", "rosbag2"}

IDS = [i for i, _ in RECORDINGS]
PATHS = [p for _, p in RECORDINGS]


@pytest.mark.parametrize("path", PATHS, ids=IDS)
def test_reads_exactly_events_npy(path):
    ref, meta = reference(path)
    events, info = read_events(path)
    assert events.dtype == EVENT_DTYPE
    assert events.shape == ref.shape
    assert np.array_equal(events, ref)
    assert info["n_events"] == meta["n_events"]
    if info["format"] in HEADER_HAS_SIZE:
        assert (info["width"], info["height"]) == (meta["width"], meta["height"])
    else:
        assert info["width"] is None and info["height"] is None


@pytest.mark.parametrize("path", PATHS, ids=IDS)
def test_tiny_chunks_give_the_same_events(path):
    ref, _ = reference(path)
    chunk = 97 if ref.shape[0] < 200_000 else 4099
    chunks = list(open_events(path, chunk_events=chunk))
    assert all(c.shape[0] == chunk for c in chunks[:-1])
    assert 0 < chunks[-1].shape[0] <= chunk
    assert np.array_equal(np.concatenate(chunks), ref)


def test_chunk_of_one_event_evt3():
    path = next((p for p in PATHS if p.suffix == ".raw" and "evt3" in p.name), None)
    if path is None:
        pytest.skip("no EVT3 RAW recording")
    ref, _ = reference(path)
    chunks = list(open_events(path, chunk_events=1))
    assert len(chunks) == ref.shape[0]
    assert np.array_equal(np.concatenate(chunks), ref)


def test_source_is_re_iterable():
    path = PATHS[0]
    src = open_events(path, chunk_events=10_000)
    first = src.read_all()
    second = np.concatenate(list(src))
    assert np.array_equal(first, second)


def test_given_size_overrides_header(caplog):
    path = next(p for p in PATHS if p.suffix == ".aedat4")
    src = open_events(path, width=2000, height=2000)
    assert (src.width, src.height) == (2000, 2000)
    assert "header says" in caplog.text


def test_events_npy_takes_size_from_meta_json():
    path = PATHS[0]
    folder = path if path.is_dir() else path.parent
    ref, meta = reference(path)
    src = open_events(folder / "events.npy")
    assert (src.width, src.height) == (meta["width"], meta["height"])
    assert src.size_source == "sidecar meta.json"
    assert np.array_equal(src.read_all(), ref)
