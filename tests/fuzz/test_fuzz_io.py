"""Fuzzing the file readers: random bytes, magic + garbage, truncated and bit-flipped copies
of the real recordings, under every extension. Property (``conftest.check_read``): events
come back in EVENT_DTYPE, sorted, inside the reported sensor - or FormatError/InputError
naming the file. Never another exception, never a hang."""

from __future__ import annotations

from pathlib import Path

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


# ----------------------------------------- formerly a bug: aedat panicked on a damaged header

_AEDAT4_CASES = [  # (recording, byte offset, bit) - one bit flipped in the header
    ("dvxplorer-person-1/dvxplorer_person_1.aedat4", 15, 0),     # was PanicException (slice range)
    ("dvxplorer-person-1/dvxplorer_person_1.aedat4", 159, 7),    # was PanicException (char boundary)
    ("dvxplorer-person-1/dvxplorer_person_1.aedat4", 91, 7),     # was interpreter abort, SIGABRT
    ("traffic-davis346-aedat4/traffic_davis346.aedat4", 224, 7),  # was interpreter abort, SIGABRT
]

_CHILD = """
import sys
from pathlib import Path
from aemot_core.errors import FormatError
from aemot_core.io import open_events
try:
    list(open_events(Path(sys.argv[1])))
except FormatError as e:
    print(e)
    sys.exit(0)
print("OK, no error")
"""


# One flipped bit in an AEDAT4 header used to make the `aedat` package (Rust, via pyo3) panic
# inside aedat.Decoder(path) - it reads the header's flatbuffer unchecked and its XML as
# unchecked UTF-8 - either as a pyo3 PanicException (a BaseException) or as an abort of the
# whole interpreter (SIGABRT). io/_aedat4.check_header now verifies the header in Python first.
# Still run in a child process: a regression must fail this test, not kill pytest.
@pytest.mark.timeout(120)
@pytest.mark.parametrize("rel,offset,bit", _AEDAT4_CASES)
def test_aedat4_header_bitflip(tmp_path, rel, offset, bit):
    import subprocess
    import sys

    from tests.fuzz.conftest import REAL_DIR
    src = REAL_DIR / rel
    if not src.exists():
        pytest.skip(f"{src} not found")
    buf = bytearray(src.read_bytes()[:65536])
    buf[offset] ^= 1 << bit
    p = tmp_path / "flipped.aedat4"
    p.write_bytes(bytes(buf))
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(p)], capture_output=True,
                          timeout=100, cwd=str(Path(__file__).resolve().parents[2]))
    assert proc.returncode == 0, (
        f"rc={proc.returncode}; stderr tail: {proc.stderr.decode(errors='replace')[-300:]}")
    out = proc.stdout.decode()
    assert "OK, no error" not in out
    assert str(p) in out and "not a readable AEDAT 4.0 file" in out, out


@pytest.mark.parametrize("content", [b"t,x,y,p\n1,2,3,4\n#", b"x,y,p,t\n1,2,1,4\n# end"])
def test_csv_comment_only_block_warns(tmp_path, content):
    import warnings

    from aemot_core.io import read_events
    p = tmp_path / "events.csv"
    p.write_bytes(content)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ev, _ = read_events(p)
    assert ev.shape[0] == 1
