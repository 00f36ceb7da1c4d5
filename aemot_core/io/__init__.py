"""Event-file readers and writers: one entry point for every format people have.

>>> src = open_events("recording.raw")            # doctest: +SKIP
>>> src.format, src.width, src.height             # doctest: +SKIP
('evt3', 1280, 720)
>>> for chunk in src:                             # EVENT_DTYPE, sorted by t   # doctest: +SKIP
...     tracker.process(chunk)

Formats (``format`` name: what it is; how the format is recognised):

===========  =====================================================  ==========================
``npy``      NumPy structured array x, y, p, t (aliases accepted)   ``\\x93NUMPY`` magic
``npz``      NumPy zip: member ``events`` or members x, y, p, t     zip magic + ``.npz``
``csv``      text, comma/semicolon/tab/space separated              printable text
``evt2``     Prophesee RAW EVT 2.0                                  ``%`` header, ``evt 2.0``
``evt3``     Prophesee RAW EVT 3.0                                  ``%`` header, ``evt 3.0``
``dat``      Prophesee DAT (TD events, "Event2D")                   ``%`` header + type/size
``aedat4``   iniVation AEDAT 4.0                                    ``#!AER-DAT4.0``
``hdf5``     Prophesee HDF5 (``CD/events``), also plain x/y/p/t     HDF5 signature
``rosbag1``  ROS 1 bag of event_camera_msgs/EventPacket             ``#ROSBAG V2.0``
``rosbag2``  ROS 2 bag (folder or .db3/.mcap) of EventPacket        SQLite/MCAP magic
===========  =====================================================  ==========================

The format is taken from the file's content (magic bytes, header) and the extension only
breaks ties, so a misnamed file still reads. All readers deliver chunks of
``chunk_events`` events in :data:`~aemot_core.events.EVENT_DTYPE` (t in µs as stored in the
file, not rebased; p in {-1, +1}), sorted by ``t``, and keep memory bounded by a few chunks,
whatever the file size. A truncated or corrupt file raises
:class:`~aemot_core.errors.FormatError` naming the file and the problem.

Writers: ``.npy`` (what ``aemot track`` reads, streamable), ``.npz`` (also stores the sensor
size) and ``.csv``/``.txt`` (header ``x,y,p,t``). See ``aemot_core/io/README.md`` for the
library comparison behind each binary reader.
"""

from __future__ import annotations

import importlib
import logging
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from aemot_core.errors import FormatError
from aemot_core.events import EVENT_DTYPE
from aemot_core.io._source import EventSource, ordered_chunks, rechunk

logger = logging.getLogger(__name__)

__all__ = [
    "EventSource",
    "FORMATS",
    "WRITE_FORMATS",
    "detect_format",
    "open_events",
    "open_writer",
    "read_events",
    "write_events",
    "ordered_chunks",
    "rechunk",
]

#: format name -> "module:class" of its reader (imported on first use, so that h5py, rosbags
#: and the numba decoders load only when such a file is opened).
FORMATS: dict[str, str] = {
    "npy": "aemot_core.io._numpy:NpySource",
    "npz": "aemot_core.io._numpy:NpzSource",
    "csv": "aemot_core.io._text:TextSource",
    "evt2": "aemot_core.io._raw:Evt2Source",
    "evt3": "aemot_core.io._raw:Evt3Source",
    "dat": "aemot_core.io._dat:DatSource",
    "aedat4": "aemot_core.io._aedat4:Aedat4Source",
    "hdf5": "aemot_core.io._hdf5:Hdf5Source",
    "rosbag1": "aemot_core.io._rosbag:Rosbag1Source",
    "rosbag2": "aemot_core.io._rosbag:Rosbag2Source",
}

#: file extension -> writer format
WRITE_FORMATS: dict[str, str] = {
    ".npy": "aemot_core.io._numpy:NpyWriter",
    ".npz": "aemot_core.io._numpy:NpzWriter",
    ".csv": "aemot_core.io._text:CsvWriter",
    ".txt": "aemot_core.io._text:CsvWriter",
}

_EXTENSIONS: dict[str, str] = {
    ".npy": "npy", ".npz": "npz", ".csv": "csv", ".txt": "csv", ".tsv": "csv",
    ".dat": "dat", ".aedat4": "aedat4", ".aedat": "aedat4", ".hdf5": "hdf5", ".h5": "hdf5",
    ".bag": "rosbag1", ".db3": "rosbag2", ".mcap": "rosbag2",
}


def _load(spec: str):
    module, _, name = spec.partition(":")
    try:
        return getattr(importlib.import_module(module), name)
    except ModuleNotFoundError as e:
        if e.name == module:
            raise FormatError(f"no reader/writer module {module} in this version") from e
        raise


def _raw_header_format(head: bytes) -> str | None:
    """Tell EVT2 / EVT3 / DAT apart from the ``%`` text header at the start of a file.

    Returns ``"evt2"``, ``"evt3"``, ``"evt21"`` (recognised, unsupported), ``"dat"`` or None.
    """
    fields: dict[bytes, bytes] = {}
    for line in head.split(b"\n"):
        if not line.startswith(b"%"):
            break
        key, _, value = line[1:].strip().lower().partition(b" ")
        fields.setdefault(key, value.strip())
    if not fields:
        return None
    evt = fields.get(b"evt", b"")
    fmt = fields.get(b"format", b"").split(b";")[0]
    if evt.startswith(b"2.1") or fmt == b"evt21":
        return "evt21"
    if evt.startswith(b"3") or fmt == b"evt3":
        return "evt3"
    if evt.startswith(b"2") or fmt == b"evt2":
        return "evt2"
    if b"data" in fields and b"event2d" in fields[b"data"] or b"version" in fields:
        return "dat"
    # Old RAW files without an `evt` line: Gen3 plugins wrote EVT 2.0, Gen4 ones EVT 3.0.
    plugin = fields.get(b"plugin_name", b"")
    if plugin:
        return "evt3" if (b"gen4" in plugin or b"imx6" in plugin) else "evt2"
    if b"height" in fields or b"width" in fields:
        return "dat"
    return None


def detect_format(path: str | os.PathLike) -> str:
    """Return the format name of an event file, judged by content first, extension second.

    Parameters
    ----------
    path : path-like
        An event file, or a ROS 2 bag folder (with ``metadata.yaml``).

    Returns
    -------
    str
        One of the keys of :data:`FORMATS`.

    Raises
    ------
    FormatError
        If the file does not exist or its format is not recognised.
    """
    p = Path(path)
    if p.is_dir():
        if (p / "metadata.yaml").exists() or any(p.glob("*.db3")) or any(p.glob("*.mcap")):
            return "rosbag2"
        raise FormatError(f"{p}: is a folder but not a ROS 2 bag (no metadata.yaml / .db3)")
    try:
        with open(p, "rb") as fp:
            head = fp.read(1 << 14)
    except FileNotFoundError as e:
        raise FormatError(f"{p}: no such file; check the path") from e
    except OSError as e:
        raise FormatError(f"{p}: cannot read ({e})") from e
    ext = p.suffix.lower()
    if not head:
        raise FormatError(f"{p}: file is empty")
    if head.startswith(b"\x93NUMPY"):
        return "npy"
    if head.startswith(b"PK\x03\x04") or head.startswith(b"PK\x05\x06"):
        return "npz"
    if head.startswith(b"\x89HDF\r\n\x1a\n"):
        return "hdf5"
    if head.startswith(b"#!AER-DAT4"):
        return "aedat4"
    if head.startswith(b"#!AER-DAT"):
        version = head[9:12].decode("ascii", "replace")
        raise FormatError(
            f"{p}: AEDAT {version} file; only AEDAT 4.0 is supported - convert it with "
            "dv-processing or jAER to AEDAT4"
        )
    if head.startswith(b"#ROSBAG V2"):
        return "rosbag1"
    if head.startswith(b"SQLite format 3\x00") or head.startswith(b"\x89MCAP"):
        return "rosbag2"
    if head.startswith(b"%"):
        fmt = _raw_header_format(head)
        if fmt == "evt21":
            raise FormatError(f"{p}: Prophesee EVT 2.1 RAW is not supported; convert it to "
                              "EVT 3.0 or DAT with metavision_file_to_dat / OpenEB")
        if fmt is not None:
            return fmt
        if ext == ".raw":
            raise FormatError(f"{p}: RAW header names no EVT version (% evt 2.0 / 3.0); "
                              "add the line `% evt 3.0` (or 2.0) to the header")
        if ext == ".dat":
            return "dat"
    if _looks_like_text(head):
        return "csv"
    if ext in _EXTENSIONS:
        return _EXTENSIONS[ext]
    raise FormatError(
        f"{p}: unknown event-file format (starts with {head[:16]!r}); supported: "
        + ", ".join(FORMATS)
    )


#: Formats that cannot store a sensor size; for them a JSON sidecar is consulted.
_SIDECAR_FORMATS = ("npy", "npz", "csv")


def _size_from_sidecar(src: EventSource) -> None:
    """Take width/height from ``<stem>.json`` or ``meta.json`` beside a NumPy/CSV file.

    ``events.npy`` + ``meta.json`` (with integer ``width`` and ``height``) is the common form
    of the shared recordings and of ``aemot simulate`` scenes, so ``aemot track events.npy``
    works without ``--width/--height``. Used only when the file itself has no size.
    """
    import json

    for candidate in (src.path.with_suffix(".json"), src.path.parent / "meta.json"):
        if candidate == src.path or not candidate.is_file():
            continue
        try:
            meta = json.loads(candidate.read_text(encoding="utf-8"))
        except (OSError, ValueError, UnicodeDecodeError):
            logger.debug("%s: unreadable sidecar %s ignored", src.path, candidate)
            continue
        w = meta.get("width") if isinstance(meta, dict) else None
        h = meta.get("height") if isinstance(meta, dict) else None
        if isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0:
            src.width, src.height, src.size_source = w, h, f"sidecar {candidate.name}"
            logger.info("%s: sensor size %dx%d from %s", src.path, w, h, candidate)
            return


def _looks_like_text(head: bytes) -> bool:
    if b"\x00" in head:
        return False
    sample = head[: head.rfind(b"\n") + 1] or head
    try:
        text = sample.decode("utf-8")
    except UnicodeDecodeError:
        return False
    digits = sum(ch.isdigit() for ch in text)
    return digits > 0 and all(ch.isprintable() or ch in "\r\n\t" for ch in text)


def open_events(
    path: str | os.PathLike,
    width: int | None = None,
    height: int | None = None,
    chunk_events: int = 1_000_000,
    *,
    format: str | None = None,  # noqa: A002 - the natural name for the caller
    columns: str | None = None,
    time_unit: str = "auto",
    topic: str | None = None,
) -> EventSource:
    """Open an event file for chunked reading.

    Parameters
    ----------
    path : path-like
        Event file (any format of :data:`FORMATS`) or ROS 2 bag folder.
    width, height : int, optional
        Sensor size in pixels. Used when the file has none; when given, they override the
        header (a warning is logged if they disagree). A ``.npy``/``.npz``/CSV file without
        a size takes it from ``<stem>.json`` or ``meta.json`` beside it, if that has integer
        ``width`` and ``height`` (the layout of the shared recordings and simulated scenes).
    chunk_events : int
        Events per chunk yielded by iterating the source (the last one may be shorter);
        memory use is a small multiple of ``chunk_events * 13`` bytes.
    format : str, optional
        Force a format instead of detecting it.
    columns : str, optional
        CSV / plain-array column order, e.g. ``"t,x,y,p"`` (only for files without a header
        or field names).
    time_unit : {"auto", "us", "ms", "s", "ns"}
        Unit of the time column of CSV/NumPy files; ``"auto"`` = integers are µs, floats with
        fractional values are seconds.
    topic : str, optional
        ROS bag topic to read (default: the event-packet topic with most messages).

    Returns
    -------
    EventSource
        Re-iterable source with ``format``, ``width``, ``height``, ``n_events``.

    Raises
    ------
    FormatError
        Unknown format, missing file, or a header that cannot be decoded.
    """
    if int(chunk_events) < 1:
        raise FormatError(f"chunk_events must be >= 1, got {chunk_events}")
    fmt = format or detect_format(path)
    if fmt not in FORMATS:
        raise FormatError(f"{path}: unknown format {fmt!r}; use one of {', '.join(FORMATS)}")
    cls = _load(FORMATS[fmt])
    kwargs = {}
    if fmt in ("npy", "npz", "csv"):
        kwargs = {"columns": columns, "time_unit": time_unit}
    elif fmt.startswith("rosbag"):
        kwargs = {"topic": topic}
    src = cls(Path(path), int(chunk_events), **kwargs)
    src.size_source = "header" if src.width is not None and src.height is not None else None
    if src.size_source is None and fmt in _SIDECAR_FORMATS and (width is None or height is None):
        _size_from_sidecar(src)
    for key, value in (("width", width), ("height", height)):
        if value is None:
            continue
        header = getattr(src, key)
        if header is not None and int(header) != int(value):
            logger.warning("%s: %s=%s given, header says %s; using %s",
                           path, key, value, header, value)
        setattr(src, key, int(value))
        src.size_source = "argument"
    logger.debug("opened %r", src)
    return src


def read_events(path: str | os.PathLike, **kwargs) -> tuple[np.ndarray, dict]:
    """Read a whole event file.

    Parameters
    ----------
    path : path-like
        Event file or ROS 2 bag folder.
    **kwargs
        Passed to :func:`open_events` (``width``, ``height``, ``format``, ``columns``,
        ``time_unit``, ``topic``, ``chunk_events``).

    Returns
    -------
    events : numpy.ndarray
        :data:`EVENT_DTYPE`, sorted by ``t``.
    meta : dict
        ``path``, ``format``, ``width``, ``height`` (int or None), ``size_source``,
        ``n_events``.
    """
    src = open_events(path, **kwargs)
    events = src.read_all()
    meta = src.meta
    meta["n_events"] = int(events.shape[0])
    return events, meta


def open_writer(path: str | os.PathLike, width: int | None = None, height: int | None = None):
    """Open a streaming writer chosen by the extension of ``path``.

    Parameters
    ----------
    path : path-like
        ``.npy``, ``.npz``, ``.csv`` or ``.txt``.
    width, height : int, optional
        Sensor size; stored by ``.npz`` only.

    Returns
    -------
    writer
        Object with ``write(events)``, ``close()``, ``n_events``; a context manager.
    """
    ext = Path(path).suffix.lower()
    if ext not in WRITE_FORMATS:
        raise FormatError(
            f"{path}: cannot write {ext or 'files without extension'}; use one of "
            + ", ".join(WRITE_FORMATS)
        )
    return _load(WRITE_FORMATS[ext])(path, width=width, height=height)


def write_events(
    path: str | os.PathLike,
    events: np.ndarray | Iterable[np.ndarray],
    width: int | None = None,
    height: int | None = None,
) -> int:
    """Write events to ``.npy``, ``.npz`` or ``.csv``/``.txt`` (by extension).

    Parameters
    ----------
    path : path-like
        Output file (overwritten).
    events : numpy.ndarray or iterable of numpy.ndarray
        One array, or chunks (e.g. an :class:`EventSource`), with fields x, y, p, t (any
        alias accepted, p in {0,1} or {-1,+1}). They must be sorted by ``t``.
    width, height : int, optional
        Sensor size, stored where the format allows (``.npz``).

    Returns
    -------
    int
        Number of events written.

    Raises
    ------
    FormatError
        Unknown extension, or events not sorted by time.
    """
    from aemot_core.io._source import coerce_structured

    chunks = [events] if isinstance(events, np.ndarray) else events
    last_t = None
    with open_writer(path, width, height) as writer:
        for chunk in chunks:
            chunk = coerce_structured(np.asarray(chunk), path)
            if chunk.size == 0:
                continue
            t = chunk["t"]
            if (last_t is not None and t[0] < last_t) or np.any(t[1:] < t[:-1]):
                raise FormatError(
                    f"{path}: events to write are not sorted by t; sort them first "
                    "(np.sort(events, order='t', kind='stable'))"
                )
            last_t = int(t[-1])
            writer.write(chunk.astype(EVENT_DTYPE, copy=False))
        return writer.n_events
