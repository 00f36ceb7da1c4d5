"""Prophesee RAW files, EVT 2.0 and EVT 3.0: header parsing and numba stream decoders.

Why our own decoder (measured numbers in ``aemot_core/io/README.md``): of the libraries that
read RAW, expelliarmus mis-decodes our EVT 3.0 sample (spurious 4096 µs steps) and fails on
EVT 3.0 trigger words, and is GPL-3.0; evlib decodes correctly but at ~2 M events/s through
polars; faery decodes correctly at ~20 M events/s but only from a file path, so it cannot decode
the EVT 3.0 packets inside ROS bags, and gives no control over block boundaries. The word
layouts below are Prophesee's public EVT 2.0 / EVT 3.0 specifications; the decoders are a
few dozen lines each, stream the file in blocks and carry their state (time high bits, current
row, vector base) from one block to the next, so any block size gives the same events.

EVT 2.0 (32-bit little-endian words; type = bits 31..28)
    0x0 CD_OFF / 0x1 CD_ON: t low 6 bits = 27..22, x = 21..11, y = 10..0
    0x8 EVT_TIME_HIGH: bits 27..0 = t >> 6
    0xA EXT_TRIGGER, 0xE OTHERS, 0xF CONTINUED: not events (skipped)
    t = TIME_HIGH << 6 | t_low (34 bits; wrap-arounds are unrolled)

EVT 3.0 (16-bit little-endian words; type = bits 15..12)
    0x0 EVT_ADDR_Y: y = 10..0 (bit 11: system type)
    0x2 EVT_ADDR_X: pol = bit 11, x = 10..0 -> one event
    0x3 VECT_BASE_X: pol = bit 11, base x = 10..0
    0x4 VECT_12: 12-bit mask -> events at base+i for set bits i; base += 12
    0x5 VECT_8: 8-bit mask -> events at base+i; base += 8
    0x6 EVT_TIME_LOW: t bits 11..0
    0x8 EVT_TIME_HIGH: t bits 23..12 (24 bits in all; wrap-arounds are unrolled)
    0x7 CONTINUED_4, 0xA EXT_TRIGGER, 0xE OTHERS, 0xF CONTINUED_12: not events (skipped)

Events before the first TIME_HIGH word have no absolute time and are dropped, as Prophesee's
decoders do. Undefined word types mean a corrupt file and raise
:class:`~aemot_core.errors.FormatError` with the byte offset.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Iterator

import numba
import numpy as np

from aemot_core.errors import FormatError
from aemot_core.events import EVENT_DTYPE
from aemot_core.io._source import EventSource, copy_events

logger = logging.getLogger(__name__)

# Indices into the int64 decoder state vector (carried across blocks).
S_TIME_HIGH = 0  # last TIME_HIGH value, raw
S_HAVE_TIME = 1  # 1 once a TIME_HIGH has been seen
S_OFFSET_US = 2  # µs added for time-high wrap-arounds so far
S_N_BAD = 3  # undefined words seen
S_FIRST_BAD = 4  # word index (from the start of the stream) of the first undefined word, -1
S_WORDS = 5  # words consumed before the current block
S_Y = 6  # EVT3: current row
S_X_BASE = 7  # EVT3: vector base column
S_POL = 8  # EVT3: vector polarity (0/1)
S_TIME_LOW = 9  # EVT3: last TIME_LOW
S_N_DROPPED = 10  # events before the first TIME_HIGH (dropped)
S_LEN = 11

#: EVT3 can emit up to 12 events from one word (VECT_12); the kernel stops this far from the
#: end of its output buffer.
_MAX_EVENTS_PER_WORD = 12


def new_state() -> np.ndarray:
    """Return a fresh decoder state vector (int64, length :data:`S_LEN`)."""
    state = np.zeros(S_LEN, dtype=np.int64)
    state[S_FIRST_BAD] = -1
    return state


@numba.njit(cache=True, nogil=True)
def _evt2_decode(words, state, out):
    """Decode EVT 2.0 words into ``out``; return the number of events written.

    Parameters
    ----------
    words : uint32[:]
        A block of the EVT 2.0 stream.
    state : int64[S_LEN]
        Decoder state, read and updated in place (time high, wrap offset, error counters).
    out : EVENT_DTYPE[:]
        Output, at least ``words.size`` long (an EVT 2.0 word holds at most one event).

    Returns
    -------
    int
        Events written to ``out[:n]`` (t in µs, p in {-1, +1}).
    """
    n = 0
    th = state[S_TIME_HIGH]
    have = state[S_HAVE_TIME]
    off = state[S_OFFSET_US]
    dropped = 0
    for i in range(words.size):
        w = np.int64(words[i])
        typ = w >> 28
        if typ <= 1:
            if have:
                out[n].x = (w >> 11) & 0x7FF
                out[n].y = w & 0x7FF
                out[n].p = 1 if typ == 1 else -1
                out[n].t = off + (th << 6) + ((w >> 22) & 0x3F)
                n += 1
            else:
                dropped += 1
        elif typ == 0x8:
            new = w & 0x0FFFFFFF
            # A wrap-around goes from the top to the bottom quarter of the 28-bit range; any
            # other drop is damage or disorder, left to the time-order check.
            if have and new < (1 << 26) and th >= 3 * (1 << 26):
                off += np.int64(1) << 34
            th = new
            have = 1
        elif typ == 0xA or typ == 0xE or typ == 0xF:
            pass
        else:
            if state[S_FIRST_BAD] < 0:
                state[S_FIRST_BAD] = state[S_WORDS] + i
            state[S_N_BAD] += 1
    state[S_TIME_HIGH] = th
    state[S_HAVE_TIME] = have
    state[S_OFFSET_US] = off
    state[S_N_DROPPED] += dropped
    state[S_WORDS] += words.size
    return n


@numba.njit(cache=True, nogil=True)
def _evt3_decode(words, start, state, out):
    """Decode EVT 3.0 words from ``words[start:]`` into ``out`` until either is exhausted.

    Parameters
    ----------
    words : uint16[:]
        A block of the EVT 3.0 stream.
    start : int
        First word to decode.
    state : int64[S_LEN]
        Decoder state, read and updated in place (row, vector base, polarity, time, wraps).
    out : EVENT_DTYPE[:]
        Output buffer, at least :data:`_MAX_EVENTS_PER_WORD` long.

    Returns
    -------
    n : int
        Events written to ``out[:n]``.
    stop : int
        Index of the first word not decoded (``words.size`` when the block is done); call
        again from there with a fresh buffer.
    """
    n = 0
    cap = out.size - 12
    th = state[S_TIME_HIGH]
    have = state[S_HAVE_TIME]
    off = state[S_OFFSET_US]
    y = state[S_Y]
    xb = state[S_X_BASE]
    pol = state[S_POL]
    tl = state[S_TIME_LOW]
    dropped = 0
    i = start
    while i < words.size:
        if n > cap:
            break
        w = np.int64(words[i])
        typ = w >> 12
        t = off + (th << 12) + tl
        if typ == 0x0:
            y = w & 0x7FF
        elif typ == 0x2:
            if have:
                out[n].x = w & 0x7FF
                out[n].y = y
                out[n].p = 1 if (w >> 11) & 1 else -1
                out[n].t = t
                n += 1
            else:
                dropped += 1
        elif typ == 0x3:
            xb = w & 0x7FF
            pol = (w >> 11) & 1
        elif typ == 0x4 or typ == 0x5:
            nbits = 12 if typ == 0x4 else 8
            mask = w & ((1 << nbits) - 1)
            if have:
                p = 1 if pol else -1
                for b in range(nbits):
                    if (mask >> b) & 1:
                        out[n].x = xb + b
                        out[n].y = y
                        out[n].p = p
                        out[n].t = t
                        n += 1
            else:
                for b in range(nbits):
                    dropped += (mask >> b) & 1
            xb += nbits
        elif typ == 0x6:
            tl = w & 0xFFF
        elif typ == 0x8:
            new = w & 0xFFF
            if have and new < (1 << 10) and th >= 3 * (1 << 10):  # wrap: see EVT 2.0
                off += np.int64(1) << 24
            th = new
            have = 1
        elif typ == 0x7 or typ == 0xA or typ == 0xE or typ == 0xF:
            pass
        else:
            if state[S_FIRST_BAD] < 0:
                state[S_FIRST_BAD] = state[S_WORDS] + i
            state[S_N_BAD] += 1
        i += 1
    state[S_TIME_HIGH] = th
    state[S_HAVE_TIME] = have
    state[S_OFFSET_US] = off
    state[S_Y] = y
    state[S_X_BASE] = xb
    state[S_POL] = pol
    state[S_TIME_LOW] = tl
    state[S_N_DROPPED] += dropped
    state[S_WORDS] += i - start
    return n, i


class EvtStreamDecoder:
    """Stateful EVT 2.0 / 3.0 decoder for a byte stream that arrives in pieces.

    Used by the RAW reader (file blocks) and the ROS bag reader (one packet per message).

    Parameters
    ----------
    version : {"evt2", "evt3"}
        Encoding.
    source : str
        Named in error messages (file, or file and topic).
    chunk_events : int
        Size of the output arrays of EVT 3.0 decoding.
    """

    def __init__(self, version: str, source: str, chunk_events: int = 1_000_000) -> None:
        if version not in ("evt2", "evt3"):
            raise FormatError(f"{source}: unknown EVT version {version!r}")
        self.version = version
        self.word_bytes = 4 if version == "evt2" else 2
        self.source = source
        self.chunk_events = max(int(chunk_events), 64)
        self.state = new_state()
        self._tail = b""
        self._events_per_word = 1.0

    @property
    def byte_offset_base(self) -> int:
        """Bytes of the stream consumed so far (whole words)."""
        return int(self.state[S_WORDS]) * self.word_bytes

    def decode(self, data: bytes | np.ndarray) -> Iterator[np.ndarray]:
        """Decode the next piece of the stream; yield EVENT_DTYPE arrays (file order).

        A piece that ends inside a word keeps the partial word for the next call.
        """
        if isinstance(data, np.ndarray) and data.dtype != np.uint8:
            words = data
        else:
            buf = bytes(data) if not isinstance(data, bytes) else data
            if self._tail:
                buf = self._tail + buf
            usable = len(buf) - len(buf) % self.word_bytes
            self._tail = buf[usable:]
            words = np.frombuffer(buf, dtype="<u4" if self.word_bytes == 4 else "<u2",
                                  count=usable // self.word_bytes)
        if self.version == "evt2":
            out = np.empty(words.size, dtype=EVENT_DTYPE)
            n = _evt2_decode(words, self.state, out)
            if n:
                yield out[:n]  # a view: at most a few % of the buffer are non-event words
        else:
            start = 0
            while start < words.size:
                # Size the buffer from the events-per-word ratio seen so far (+25 %), so it
                # is neither mostly empty nor refilled often; the kernel stops when it is full.
                guess = int((words.size - start) * self._events_per_word * 1.25) + 64
                cap = min(self.chunk_events, guess) + _MAX_EVENTS_PER_WORD
                out = np.empty(cap, dtype=EVENT_DTYPE)
                first = start
                n, start = _evt3_decode(words, start, self.state, out)
                if start > first:
                    self._events_per_word = min(max(n / (start - first), 0.01), 12.0)
                if n:
                    yield out[:n] if n * 2 > cap else copy_events(out[:n])
        self.check()

    def check(self) -> None:
        """Raise FormatError if undefined words were seen (corrupt stream)."""
        if self.state[S_N_BAD]:
            offset = int(self.state[S_FIRST_BAD]) * self.word_bytes
            raise FormatError(
                f"{self.source}: corrupt {self.version.upper()} data: word at byte {offset} of "
                f"the event stream has an undefined type ({int(self.state[S_N_BAD])} such "
                "word(s) so far); the file is damaged or not this encoding"
            )

    def finish(self) -> None:
        """Check that the stream did not end inside a word."""
        if self._tail:
            raise FormatError(
                f"{self.source}: truncated {self.version.upper()} stream: it ends "
                f"{len(self._tail)} byte(s) into a {self.word_bytes}-byte word"
            )
        if self.state[S_N_DROPPED]:
            logger.info("%s: %d event(s) before the first TIME_HIGH word were dropped",
                        self.source, int(self.state[S_N_DROPPED]))


# ---------------------------------------------------------------------------- RAW header
#: Sensor size by Prophesee HAL plugin / sensor generation, for old headers without
#: ``% geometry`` or ``% format ...;width=;height=``.
_PLUGIN_GEOMETRY = (
    (re.compile(r"genx320"), (320, 320)),
    (re.compile(r"gen3"), (640, 480)),
    (re.compile(r"gen4|imx_?636|imx_?646"), (1280, 720)),
)


def parse_percent_header(fp, path) -> tuple[dict[str, str], int]:
    """Read the ``%`` text header of a RAW or DAT file.

    The header is the run of lines starting with ``%`` at the start of the file, ended by a
    ``% end`` line (newer files) or by the first line that does not start with ``%``.

    Returns
    -------
    fields : dict
        Lower-case first word of each line -> rest of the line (first occurrence wins).
    data_offset : int
        Byte offset where the binary data starts.
    """
    fields: dict[str, str] = {}
    offset = 0
    fp.seek(0)
    while True:
        peek = fp.read(1)
        if peek != b"%":
            break
        line = fp.readline()
        if not line.endswith(b"\n"):
            raise FormatError(f"{path}: truncated header (no end of line after byte {offset})")
        offset += 1 + len(line)
        text = line.decode("latin-1").strip()
        key, _, value = text.partition(" ")
        if key.lower() == "end" and not value:
            break
        if key:
            fields.setdefault(key.lower(), value.strip())
    fp.seek(offset)
    return fields, offset


def geometry_from_header(fields: dict[str, str], path) -> tuple[int | None, int | None]:
    """Return (width, height) in pixels from RAW/DAT header fields, or (None, None)."""
    if "geometry" in fields:
        m = re.match(r"\s*(\d+)\s*x\s*(\d+)", fields["geometry"])
        if m:
            return int(m.group(1)), int(m.group(2))
    if "format" in fields:
        kv = dict(
            part.split("=", 1) for part in fields["format"].split(";") if "=" in part
        )
        if "width" in kv and "height" in kv:
            return int(kv["width"]), int(kv["height"])
    if "width" in fields and "height" in fields:
        try:
            return int(fields["width"]), int(fields["height"])
        except ValueError:
            pass
    for key in ("plugin_name", "sensor_generation", "sensor_name"):
        value = fields.get(key, "").lower().replace(".", "")
        if not value:
            continue
        if key == "sensor_generation":
            value = "gen" + value
        for pattern, size in _PLUGIN_GEOMETRY:
            if pattern.search(value):
                logger.info("%s: no geometry in header; %s %r implies %dx%d",
                            path, key, fields[key], *size)
                return size
    return None, None


class _RawSource(EventSource):
    """Common part of the EVT 2.0 / 3.0 RAW readers."""

    version = "evt3"

    def __init__(self, path, chunk_events, width=None, height=None):
        super().__init__(path, chunk_events, width, height)
        try:
            with open(self.path, "rb") as fp:
                self.header, self._offset = parse_percent_header(fp, self.path)
        except OSError as e:
            raise FormatError(f"{self.path}: cannot read ({e})") from e
        self.width, self.height = geometry_from_header(self.header, self.path)
        word = 4 if self.version == "evt2" else 2
        size = os.path.getsize(self.path)
        if size <= self._offset:
            raise FormatError(f"{self.path}: RAW file has a header but no event data "
                              "(truncated?)")
        if (size - self._offset) % word:
            raise FormatError(
                f"{self.path}: truncated {self.version.upper()} RAW file: the data after the "
                f"{self._offset}-byte header ends {(size - self._offset) % word} byte(s) into "
                f"a {word}-byte word; the end of the file is missing"
            )

    def _blocks(self) -> Iterator[np.ndarray]:
        dec = EvtStreamDecoder(self.version, str(self.path), self.chunk_events)
        word_dtype = "<u4" if self.version == "evt2" else "<u2"
        # EVT 2.0 is about one word per event, EVT 3.0 about one word per 1-3 events.
        block_words = max(self.chunk_events, 1024)
        with open(self.path, "rb") as fp:
            fp.seek(self._offset)
            while True:
                words = np.fromfile(fp, dtype=word_dtype, count=block_words)
                if words.size == 0:
                    break
                yield from dec.decode(words)
        dec.finish()


class Evt2Source(_RawSource):
    """Prophesee RAW EVT 2.0 reader (numba decoder, streamed in blocks)."""

    format = "evt2"
    version = "evt2"


class Evt3Source(_RawSource):
    """Prophesee RAW EVT 3.0 reader (numba decoder, streamed in blocks)."""

    format = "evt3"
    version = "evt3"


def raw_header_bytes(version: str, width: int | None, height: int | None) -> bytes:
    """A minimal RAW header for an EVT stream (used to write bag payloads as RAW files)."""
    lines = [f"% evt {'2.0' if version == 'evt2' else '3.0'}"]
    if width and height:
        lines.append(f"% format {version.upper()};height={height};width={width}")
        lines.append(f"% geometry {width}x{height}")
    lines.append("% end")
    return ("\n".join(lines) + "\n").encode()

