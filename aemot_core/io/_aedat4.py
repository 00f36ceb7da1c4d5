"""iniVation AEDAT 4.0 files, read with the ``aedat`` package (Rust, MIT licence).

Choice (numbers in ``aemot_core/io/README.md``): ``aedat`` and ``dv-processing`` both decode
both shared AEDAT4 recordings exactly; dv-processing is about 2x faster on the frame-heavy
DAVIS file, but it *hangs* (no error after 60 s) on a garbled copy and cannot read anything
from a truncated one, while ``aedat`` decodes packet by packet and raises a clear error at the
damaged packet. ``aedat`` is also 1 MB against dv-processing's 55 MB.

The file is read one packet at a time (bounded memory). The sensor size comes from the
stream description in the file's header (``width``/``height`` of the first ``events``
stream); APS frames, IMU samples and triggers are skipped.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator

import numpy as np

from aemot_core.errors import FormatError
from aemot_core.io._source import EventSource, pack_events

logger = logging.getLogger(__name__)


def _import_aedat():
    try:
        import aedat
    except ImportError as e:  # pragma: no cover - aedat is a dependency
        raise FormatError("reading AEDAT4 files needs the 'aedat' package: pip install aedat") \
            from e
    return aedat


class Aedat4Source(EventSource):
    """AEDAT 4.0 reader (events stream only), packet by packet through ``aedat``."""

    format = "aedat4"

    def __init__(self, path, chunk_events, width=None, height=None):
        super().__init__(path, chunk_events, width, height)
        self._aedat = _import_aedat()
        decoder = self._decoder()
        streams = decoder.id_to_stream()
        event_ids = sorted(i for i, s in streams.items() if s.get("type") == "events")
        if not event_ids:
            kinds = sorted({s.get("type", "?") for s in streams.values()})
            raise FormatError(f"{self.path}: AEDAT4 file has no events stream (it has {kinds})")
        if len(event_ids) > 1:
            logger.info("%s: %d event streams; reading stream %d", self.path, len(event_ids),
                        event_ids[0])
        self.stream_id = event_ids[0]
        info = streams[self.stream_id]
        if info.get("width") and info.get("height"):
            self.width, self.height = int(info["width"]), int(info["height"])

    def _decoder(self):
        try:
            return self._aedat.Decoder(str(self.path))
        except (RuntimeError, OSError, ValueError) as e:
            raise FormatError(
                f"{self.path}: cannot open as AEDAT 4.0 ({e}); the header is truncated or "
                "corrupt"
            ) from e

    def _blocks(self) -> Iterator[np.ndarray]:
        decoder = self._decoder()
        n_packets = 0
        try:
            for packet in decoder:
                n_packets += 1
                if packet.get("stream_id") != self.stream_id or "events" not in packet:
                    continue
                ev = packet["events"]
                yield pack_events(ev["x"], ev["y"], ev["on"], ev["t"])
        except (RuntimeError, OSError, ValueError) as e:
            raise FormatError(
                f"{self.path}: AEDAT4 packet {n_packets} cannot be decoded ({e}); the file is "
                "truncated or corrupt (events before that packet were delivered)"
            ) from e
