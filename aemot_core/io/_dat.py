"""Prophesee DAT files (TD / CD events): header parsing and a vectorised numpy decoder.

Layout (Prophesee's public DAT description): a text header of ``%`` lines (``% Version 2``,
optionally ``% Width``/``% Height`` or ``% geometry WxH``), then, for version >= 1, two bytes
(event type, event size), then fixed-size little-endian records of 8 bytes::

    uint32 t        µs (wraps at 2**32; unrolled here)
    uint32 data     version >= 2: x = bits 0-13, y = bits 14-27, p = bits 28-31
                    version < 2:  x = bits 0-8,  y = bits 9-16,  p = bit 17

Only event types 0x00 (Event2D/TD) and 0x0C (EventCD) are events; other types (triggers,
boxes) are refused with a clear error. Why not a library: faery cannot read this file type
("unsupported type 2d"), evlib does not parse DAT headers, expelliarmus (GPL-3.0, last release
2023) reads it but is not a dependency we want for a 4-line bit unpacking.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator

import numpy as np

from aemot_core.errors import FormatError
from aemot_core.io._raw import geometry_from_header, parse_percent_header
from aemot_core.io._source import EventSource, pack_events

logger = logging.getLogger(__name__)

_RECORD = np.dtype([("t", "<u4"), ("data", "<u4")])
_EVENT_TYPES = {0x00: "Event2D (TD)", 0x0C: "EventCD"}


class DatSource(EventSource):
    """Prophesee DAT reader (memory-bounded, vectorised)."""

    format = "dat"

    def __init__(self, path, chunk_events, width=None, height=None):
        super().__init__(path, chunk_events, width, height)
        try:
            with open(self.path, "rb") as fp:
                self.header, offset = parse_percent_header(fp, self.path)
                try:
                    self.version = int(self.header.get("version", "0").split()[0])
                except ValueError:
                    self.version = 0
                ev_type, ev_size = 0x00, 8
                if self.version >= 1:
                    pair = fp.read(2)
                    if len(pair) < 2:
                        raise FormatError(f"{self.path}: DAT file ends right after its header "
                                          "(truncated)")
                    ev_type, ev_size = pair[0], pair[1]
                    offset += 2
        except OSError as e:
            raise FormatError(f"{self.path}: cannot read ({e})") from e
        if ev_type not in _EVENT_TYPES:
            raise FormatError(
                f"{self.path}: DAT event type 0x{ev_type:02x} is not a change-detection event "
                "type (0x00 TD or 0x0C CD); only event DAT files can be read"
            )
        if ev_size != 8:
            raise FormatError(
                f"{self.path}: DAT event size {ev_size} bytes, expected 8; the header is "
                "corrupt or the file is of another kind"
            )
        self._offset = offset
        self.width, self.height = geometry_from_header(self.header, self.path)
        size = os.path.getsize(self.path) - offset
        if size % 8:
            raise FormatError(
                f"{self.path}: truncated DAT file: {size} data bytes is not a whole number "
                f"of 8-byte events ({size % 8} byte(s) of a last event); the end is missing"
            )
        self.n_events = size // 8
        if self.version >= 2:
            self._masks = (0x3FFF, 0, 0x3FFF, 14, 28)
        else:
            self._masks = (0x1FF, 0, 0xFF, 9, 17)

    def _blocks(self) -> Iterator[np.ndarray]:
        x_mask, _, y_mask, y_shift, p_shift = self._masks
        last_t: int | None = None
        wraps = 0
        with open(self.path, "rb") as fp:
            fp.seek(self._offset)
            done = 0
            while True:
                rec = np.fromfile(fp, dtype=_RECORD, count=self.chunk_events)
                if rec.size == 0:
                    break
                t = rec["t"].astype(np.int64)
                # The 32-bit µs counter wraps every 71.6 min: a step from its top quarter to
                # its bottom quarter. Other drops are damage or disorder, left to the
                # time-order check (which a false wrap would defeat).
                prev = np.r_[t[0] if last_t is None else last_t, t[:-1]]
                steps = np.cumsum((prev >= 3 << 30) & (t < 1 << 30)) + wraps
                last_t, wraps = int(t[-1]), int(steps[-1])
                d = rec["data"]
                out = pack_events(d & x_mask, (d >> y_shift) & y_mask, (d >> p_shift) & 1,
                                  t + steps * (np.int64(1) << 32))
                done += rec.size
                yield out
