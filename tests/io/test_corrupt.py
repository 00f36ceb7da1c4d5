"""Truncated or garbled copies of the real files raise FormatError naming the file and problem."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from aemot_core.errors import FormatError
from aemot_core.io import open_events, read_events

from .conftest import NEEDS_REAL, RECORDINGS, real_file

pytestmark = NEEDS_REAL


def _cut(src, dst, keep_fraction=None, keep_bytes=None, odd=True):
    data = src.read_bytes()
    n = keep_bytes if keep_bytes is not None else int(len(data) * keep_fraction)
    if odd and n % 2 == 0:
        n -= 1  # cut inside a word/record, as a copy interrupted at a random byte would
    dst.write_bytes(data[:n])
    return dst


def _garble(src, dst, at_fraction=0.5, n_bytes=400, seed=0):
    data = bytearray(src.read_bytes())
    start = int(len(data) * at_fraction)
    rng = np.random.default_rng(seed)
    data[start : start + n_bytes] = rng.integers(0, 256, n_bytes, dtype=np.uint8).tobytes()
    dst.write_bytes(bytes(data))
    return dst


def _raises(path, *words):
    with pytest.raises(FormatError) as info:
        read_events(path)
    msg = str(info.value)
    assert str(path) in msg
    for w in words:
        assert w in msg.lower(), msg
    return msg


@pytest.mark.parametrize("suffix,name", [(".raw", "evt2"), (".raw", "evt3"), (".dat", "dat"),
                                         (".aedat4", "aedat4"), (".bag", "bag"),
                                         (".db3", "db3"), (".npy", "npy")])
def test_truncated(tmp_path, suffix, name):
    if name in ("evt2", "evt3"):
        src = next((p for _, p in RECORDINGS if p.suffix == ".raw" and name in p.name), None)
        if src is None:
            pytest.skip(f"no {name} recording")
    elif name == "npy":
        src = real_file(".raw").parent / "events.npy"
    else:
        src = real_file(suffix)
    bad = _cut(src, tmp_path / f"cut{suffix}", keep_fraction=0.5)
    _raises(bad, "truncated" if name not in ("db3",) else "corrupt")


def test_raw_header_only(tmp_path):
    src = next(p for _, p in RECORDINGS if p.suffix == ".raw")
    data = src.read_bytes()
    end = data.index(b"\n% ") + 1  # inside the header, at a line boundary
    bad = tmp_path / "header.raw"
    bad.write_bytes(data[: end + 5])
    _raises(bad, "header")


@pytest.mark.parametrize("suffix,name", [(".raw", "evt2"), (".raw", "evt3"), (".dat", "dat"),
                                         (".aedat4", "aedat4"), (".bag", "bag"),
                                         (".db3", "db3")])
def test_garbled(tmp_path, suffix, name):
    if name in ("evt2", "evt3"):
        src = next((p for _, p in RECORDINGS if p.suffix == ".raw" and name in p.name), None)
        if src is None:
            pytest.skip(f"no {name} recording")
    else:
        src = real_file(suffix)
    bad = _garble(src, tmp_path / f"garbled{suffix}", n_bytes=2000 if name == "db3" else 400)
    msg = _raises(bad)
    assert any(w in msg.lower() for w in ("corrupt", "outside", "go back", "undefined"))


def test_undefined_evt2_word_is_reported_with_offset(tmp_path):
    src = next(p for _, p in RECORDINGS if p.suffix == ".raw" and "evt2" in p.name)
    data = bytearray(src.read_bytes())
    at = len(data) - 4000
    at -= (at - data.rindex(b"\n", 0, 400) - 1) % 4  # align to a word after the header
    data[at : at + 4] = (0x3 << 28).to_bytes(4, "little")  # type 0x3 is undefined in EVT 2.0
    bad = tmp_path / "undefined.raw"
    bad.write_bytes(bytes(data))
    _raises(bad, "undefined type", "byte")


def test_unsorted_beyond_a_second_is_refused(tmp_path):
    bad = np.load(real_file(".raw").parent / "events.npy")
    bad["t"][len(bad) // 2] -= 5_000_000
    path = tmp_path / "unsorted.npy"
    np.save(path, bad)
    msg = _raises(path, "go back")
    assert "--sort" in msg


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(FormatError, match="no such file"):
        open_events(tmp_path / "nope.raw")
    empty = tmp_path / "empty.raw"
    empty.write_bytes(b"")
    with pytest.raises(FormatError, match="empty"):
        open_events(empty)


def test_unknown_binary_format(tmp_path):
    path = tmp_path / "noise.bin"
    path.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(FormatError, match="unknown event-file format"):
        open_events(path)


def test_events_outside_given_sensor(tmp_path):
    src = real_file(".aedat4")
    shutil.copy(src, tmp_path / "x.aedat4")
    with pytest.raises(FormatError, match="outside the 10x10 sensor"):
        open_events(tmp_path / "x.aedat4", width=10, height=10).read_all()
