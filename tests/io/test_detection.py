"""Format detection by content (misnamed files) as well as by extension."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from aemot_core.errors import FormatError
from aemot_core.io import detect_format, open_events, read_events, write_events

from .conftest import NEEDS_REAL, RECORDINGS, reference

EXPECTED = {".raw": None, ".dat": "dat", ".aedat4": "aedat4", ".bag": "rosbag1",
            ".db3": "rosbag2"}


@NEEDS_REAL
@pytest.mark.parametrize("path", [p for _, p in RECORDINGS], ids=[i for i, _ in RECORDINGS])
def test_misnamed_real_file_is_detected_by_content(tmp_path, path):
    if path.is_dir():
        assert detect_format(path) == "rosbag2"
        return
    fmt = detect_format(path)
    expected = EXPECTED[path.suffix] or ("evt2" if "evt2" in path.name else "evt3")
    assert fmt == expected
    misnamed = tmp_path / "recording.bin"
    shutil.copy(path, misnamed)
    assert detect_format(misnamed) == expected
    ref, _ = reference(path)
    assert np.array_equal(read_events(misnamed)[0], ref)


@pytest.mark.parametrize("ext,fmt", [(".npy", "npy"), (".npz", "npz"), (".csv", "csv")])
def test_written_files_detected_under_any_name(tmp_path, ext, fmt):
    ev = np.zeros(3, [("x", "<u2"), ("y", "<u2"), ("p", "i1"), ("t", "<i8")])
    ev["t"] = [1, 2, 3]
    ev["p"] = 1
    write_events(tmp_path / f"a{ext}", ev)
    shutil.copy(tmp_path / f"a{ext}", tmp_path / "a.data")
    assert detect_format(tmp_path / f"a{ext}") == fmt
    assert detect_format(tmp_path / "a.data") == fmt


@pytest.mark.parametrize(
    "header,fmt",
    [
        (b"% evt 3.0\n% end\n", "evt3"),
        (b"% evt 2.0\n", "evt2"),
        (b"% format EVT3;height=720;width=1280\n% end\n", "evt3"),
        (b"% Date 2020\n% plugin_name hal_plugin_gen41_evk3\n", "evt3"),
        (b"% Date 2020\n% plugin_name hal_plugin_gen3_fx3\n", "evt2"),
        (b"% Data file containing Event2D events.\n% Version 2\n", "dat"),
    ],
)
def test_percent_headers(tmp_path, header, fmt):
    path = tmp_path / "x.unknown"
    path.write_bytes(header + b"\x00\x08" + bytes(64))
    assert detect_format(path) == fmt


def test_raw_geometry_from_header(tmp_path):
    path = tmp_path / "g.raw"
    word = (0x8 << 12).to_bytes(2, "little")  # EVT3 TIME_HIGH = 0, no events
    path.write_bytes(b"% evt 3.0\n% geometry 320x320\n% end\n" + word * 4)
    src = open_events(path)
    assert (src.format, src.width, src.height) == ("evt3", 320, 320)
    assert src.read_all().shape == (0,)


def test_unsupported_variants_say_so(tmp_path):
    evt21 = tmp_path / "a.raw"
    evt21.write_bytes(b"% evt 2.1\n% end\n" + bytes(8))
    with pytest.raises(FormatError, match="EVT 2.1"):
        detect_format(evt21)
    aedat2 = tmp_path / "a.aedat"
    aedat2.write_bytes(b"#!AER-DAT2.0\r\n" + bytes(16))
    with pytest.raises(FormatError, match="AEDAT 2.0"):
        detect_format(aedat2)
