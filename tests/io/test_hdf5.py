"""HDF5 reader on files written here in Prophesee's and per-field layouts."""

from __future__ import annotations

import numpy as np
import pytest

from aemot_core.errors import FormatError
from aemot_core.events import EVENT_DTYPE
from aemot_core.io import detect_format, open_events, read_events

h5py = pytest.importorskip("h5py")
hdf5plugin = pytest.importorskip("hdf5plugin")


@pytest.fixture
def events():
    rng = np.random.default_rng(5)
    n = 20_011
    ev = np.empty(n, EVENT_DTYPE)
    ev["x"], ev["y"] = rng.integers(0, 1280, n), rng.integers(0, 720, n)
    ev["p"] = rng.choice([-1, 1], n)
    ev["t"] = 5_000_000 + np.sort(rng.integers(0, 2_000_000, n))
    return ev


def _prophesee(path, ev, **compression):
    cd = np.empty(ev.shape[0], [("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])
    cd["x"], cd["y"], cd["p"], cd["t"] = ev["x"], ev["y"], ev["p"] > 0, ev["t"]
    with h5py.File(path, "w") as f:
        f.attrs["geometry"] = "1280x720"
        f.attrs["format"] = "EVT3"
        g = f.create_group("CD")
        g.create_dataset("events", data=cd, chunks=(4096,), **compression)
        g.create_dataset("indexes", data=np.zeros(2, [("id", "<u8"), ("ts", "<i8")]))


@pytest.mark.parametrize("compression", [{}, dict(hdf5plugin.Zstd()), dict(hdf5plugin.Blosc())],
                         ids=["plain", "zstd", "blosc"])
def test_prophesee_layout(tmp_path, events, compression):
    path = tmp_path / "rec.hdf5"
    _prophesee(path, events, **compression)
    assert detect_format(path) == "hdf5"
    src = open_events(path, chunk_events=1000)
    assert (src.width, src.height, src.n_events) == (1280, 720, events.shape[0])
    assert np.array_equal(np.concatenate(list(src)), events)


def test_per_field_layout_with_t_offset(tmp_path, events):
    path = tmp_path / "dsec.h5"
    with h5py.File(path, "w") as f:
        g = f.create_group("events")
        g.create_dataset("x", data=events["x"])
        g.create_dataset("y", data=events["y"])
        g.create_dataset("p", data=(events["p"] > 0).astype(np.uint8))
        g.create_dataset("t", data=(events["t"] - 5_000_000).astype(np.uint32))
        f.create_dataset("t_offset", data=np.int64(5_000_000))
    got, meta = read_events(path)
    assert meta["width"] is None and np.array_equal(got, events)


def test_hdf5_without_events_and_truncated(tmp_path, events):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f.create_dataset("image", data=np.zeros((4, 4)))
    with pytest.raises(FormatError, match="no event data"):
        open_events(path)
    good = tmp_path / "rec.h5"
    _prophesee(good, events)
    data = good.read_bytes()
    cut = tmp_path / "cut.h5"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="cut.h5"):
        read_events(cut)
