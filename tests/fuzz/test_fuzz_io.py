"""Fuzzing the file readers: random bytes, magic + garbage, truncated and bit-flipped copies
of the real recordings, under every extension. Property (``conftest.check_read``): events
come back in EVENT_DTYPE, sorted, inside the reported sensor - or FormatError/InputError
naming the file. Never another exception, never a hang."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fuzz.conftest import EXTENSIONS, NEEDS_REAL, REAL_FILES, check_read, fresh_path

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                      HealthCheck.too_slow])

#: content prefixes that get random bytes past format detection into each reader
MAGICS = (
    b"", b"\x93NUMPY", b"\x93NUMPY\x01\x00v\x00{'descr': [('x', '<u2')], ",
    b"PK\x03\x04", b"\x89HDF\r\n\x1a\n", b"#!AER-DAT4.0\r\n", b"#!AER-DAT2.0\r\n",
    b"#ROSBAG V2.0\n", b"SQLite format 3\x00", b"\x89MCAP0\r\n",
    b"% evt 3.0\n% end\n", b"% evt 2.0\n% end\n", b"% evt 2.1\n", b"% format EVT3;height=720;width=1280\n% end\n",
    b"% Data file containing Event2D events.\n% Version 2\n% Height 240\n% Width 304\n",
    b"% height 10\n% width 10\n", b"x,y,p,t\n", b"t,x,y,p\n1,2,3,4\n", b"1 2 1 100\n",
)


@pytest.mark.timeout(120)
@settings(max_examples=150, **SETTINGS)
@given(data=st.binary(max_size=3000), ext=st.sampled_from(EXTENSIONS + (".txt", "")))
def test_random_bytes(fuzz_dir, data, ext):
    p = fresh_path(fuzz_dir, ext)
    p.write_bytes(data)
    check_read(p)


@pytest.mark.timeout(120)
@settings(max_examples=200, **SETTINGS)
@given(magic=st.sampled_from(MAGICS), data=st.binary(max_size=3000),
       ext=st.sampled_from(EXTENSIONS))
def test_magic_then_garbage(fuzz_dir, magic, data, ext):
    p = fresh_path(fuzz_dir, ext)
    p.write_bytes(magic + data)
    check_read(p)


@pytest.mark.timeout(120)
@settings(max_examples=150, **SETTINGS)
@given(text=st.text(alphabet="0123456789-+.,; \t\nxyptenaif", max_size=400),
       header=st.sampled_from(["", "x,y,p,t\n", "t,x,y,p\n", "x y p t\n"]))
def test_random_csv_text(fuzz_dir, text, header):
    p = fresh_path(fuzz_dir, ".csv")
    p.write_text(header + text)
    check_read(p)


_MAX_PREFIX = 300_000   # bytes of a recording used per example (keeps the suite fast)


def _source_bytes(i: int) -> tuple[bytes, str]:
    src = REAL_FILES[i % len(REAL_FILES)]
    with open(src, "rb") as f:
        return f.read(_MAX_PREFIX), src.suffix


@NEEDS_REAL
@pytest.mark.timeout(240)
@settings(max_examples=80, **SETTINGS)
@given(i=st.integers(0, 10_000), frac=st.floats(0.0, 1.0), same_ext=st.booleans(),
       ext=st.sampled_from(EXTENSIONS))
def test_truncated_real(fuzz_dir, i, frac, same_ext, ext):
    blob, own_ext = _source_bytes(i)
    cut = int(len(blob) * frac)
    p = fresh_path(fuzz_dir, own_ext if same_ext else ext)
    p.write_bytes(blob[:cut])
    check_read(p)


@NEEDS_REAL
@pytest.mark.timeout(240)
@settings(max_examples=120, **SETTINGS)
@given(i=st.integers(0, 10_000), flips=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 7)),
                                               min_size=1, max_size=8),
       head_only=st.booleans(), keep=st.sampled_from([4096, 65536, _MAX_PREFIX]))
def test_bitflipped_real(fuzz_dir, i, flips, head_only, keep):
    blob, own_ext = _source_bytes(i)
    buf = bytearray(blob[:keep])
    span = min(len(buf), 512) if head_only else len(buf)
    for where, bit in flips:
        buf[min(int(where * span), len(buf) - 1)] ^= 1 << bit
    p = fresh_path(fuzz_dir, own_ext)
    p.write_bytes(bytes(buf))
    check_read(p)
