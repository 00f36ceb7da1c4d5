"""NumPy ``.npy`` / ``.npz`` event files: readers and streaming writers.

Reading
-------
* ``.npy`` holding a structured array with fields x, y, p, t (or any alias in
  :data:`~aemot_core.io._source.IO_FIELD_ALIASES`, in any order, any integer/float dtypes,
  p in {0, 1}, {-1, +1} or bool) is memory-mapped and converted one chunk at a time, so a file
  larger than RAM streams.
* ``.npy`` holding a plain 2-D array of shape (n, 4) needs the column order: ``columns=`` or,
  failing that, it is inferred (the polarity column is the one with values in {-1, 0, 1}; the
  time column the non-decreasing one) and the choice logged; ambiguous arrays raise
  :class:`~aemot_core.errors.FormatError`.
* ``.npz``: a structured member (``events`` preferred), or separate 1-D members named x, y,
  p, t (or aliases), as several datasets ship them. Members are streamed from the zip
  (stored or deflated) with bounded memory; ``width``/``height`` scalar members are read as
  the sensor size.

Writing
-------
:class:`NpyWriter` appends :data:`~aemot_core.events.EVENT_DTYPE` chunks to a ``.npy`` whose
header is rewritten with the final length on close (the header is padded to a fixed size so
the rewrite never moves the data). :class:`NpzWriter` writes such an ``.npy`` next to the target,
then stores it as member ``events`` together with ``width`` and ``height``.
"""

from __future__ import annotations

import logging
import os
import zipfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from aemot_core.errors import FormatError
from aemot_core.events import EVENT_DTYPE
from aemot_core.io._source import (
    EventSource,
    canonical_field,
    coerce_structured,
    copy_events,
    polarity_to_pm1,
    to_microseconds,
)

logger = logging.getLogger(__name__)

NPY_MAGIC = b"\x93NUMPY"
ZIP_MAGIC = b"PK\x03\x04"

#: Total length of the header (magic + length + dict) of the .npy files we write; fixed
#: so that the final event count can be patched in place. A multiple of 64 as numpy advises.
_NPY_HEADER_BYTES = 128


def _read_npy_header(fp, path: Path | str) -> tuple[np.dtype, tuple[int, ...], bool]:
    """Parse a .npy header from an open binary stream positioned at its start.

    Returns
    -------
    dtype, shape, fortran_order
    """
    try:
        version = np.lib.format.read_magic(fp)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(fp)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(fp)
        else:
            raise ValueError(f"unsupported .npy version {version}")
    except (ValueError, SyntaxError, OSError, EOFError) as e:
        raise FormatError(
            f"{path}: not a valid .npy file ({e}); re-save it with numpy.save"
        ) from e
    return dtype, shape, fortran


def _infer_columns(sample: np.ndarray, path: Path | str) -> tuple[str, ...]:
    """Guess the column order of an unstructured (n, 4) array from a sample of rows.

    The polarity column is the one whose values are all in {-1, 0, 1}; the time column is the
    non-decreasing one with the largest range. Raises FormatError when that is ambiguous.
    """
    if sample.shape[0] == 0:
        return ("x", "y", "p", "t")
    pol = [j for j in range(4) if np.all(np.isin(sample[:, j], (-1, 0, 1)))]
    mono = [j for j in range(4) if np.all(np.diff(sample[:, j]) >= 0)]
    if len(pol) == 1 and len(mono) >= 1:
        j_t = max(mono, key=lambda j: float(np.ptp(sample[:, j])))
        j_p = pol[0]
        if j_t != j_p:
            rest = [j for j in range(4) if j not in (j_t, j_p)]
            names = [""] * 4
            names[j_t], names[j_p], names[rest[0]], names[rest[1]] = "t", "p", "x", "y"
            logger.info("%s: inferred column order %s for a plain array", path, ",".join(names))
            return tuple(names)
    raise FormatError(
        f"{path}: plain (n, 4) array whose column order cannot be inferred; pass "
        "columns='x,y,p,t' (or the order it has) or save a structured array with named fields"
    )


def _parse_columns(columns: str | Sequence[str] | None, path) -> tuple[str, ...] | None:
    """Normalise a ``columns`` argument ("t,x,y,p" or a sequence) to canonical names."""
    if columns is None:
        return None
    names = columns.replace(" ", ",").split(",") if isinstance(columns, str) else list(columns)
    names = [n for n in names if n]
    canon = tuple(canonical_field(n) or "_" for n in names)
    if sorted(c for c in canon if c != "_") != ["p", "t", "x", "y"]:
        raise FormatError(
            f"{path}: columns={columns!r} must name x, y, p and t exactly once "
            "(other columns as '_' to skip them)"
        )
    return canon


def _plain_to_events(block: np.ndarray, cols: tuple[str, ...], time_unit: str, path) -> np.ndarray:
    out = np.empty(block.shape[0], dtype=EVENT_DTYPE)
    for j, name in enumerate(cols):
        if name == "x" or name == "y":
            out[name] = block[:, j]
        elif name == "p":
            out["p"] = polarity_to_pm1(block[:, j])
        elif name == "t":
            out["t"] = to_microseconds(np.ascontiguousarray(block[:, j]), time_unit, path)
    return out


class NpySource(EventSource):
    """Memory-mapped ``.npy`` reader (structured or plain (n, k) arrays)."""

    format = "npy"

    def __init__(self, path, chunk_events, width=None, height=None, columns=None,
                 time_unit="auto"):
        super().__init__(path, chunk_events, width, height)
        self.time_unit = time_unit
        arr = self._open()
        if arr.dtype.names is None:
            if arr.ndim != 2 or arr.shape[1] < 4:
                raise FormatError(
                    f"{self.path}: .npy holds a plain array of shape {arr.shape}; expected a "
                    "structured array with fields x, y, p, t or a 2-D array with 4 columns"
                )
            self._columns = _parse_columns(columns, self.path) or _infer_columns(
                np.asarray(arr[:1000, :4]), self.path
            )
        else:
            if arr.ndim != 1:
                raise FormatError(
                    f"{self.path}: structured .npy of shape {arr.shape}; expected 1-D"
                )
            coerce_structured(np.asarray(arr[:1]), self.path, time_unit)  # field check now
            self._columns = None
        self.n_events = int(arr.shape[0])
        del arr

    def _open(self) -> np.ndarray:
        try:
            return np.load(self.path, mmap_mode="r", allow_pickle=False)
        except ValueError as e:
            # numpy raises ValueError for truncated data ("mmap length is greater than file
            # size") and for object arrays; both are format problems of this file.
            raise FormatError(
                f"{self.path}: cannot read .npy ({e}); the file is truncated or not an event "
                "array - re-export it"
            ) from e
        except OSError as e:
            raise FormatError(f"{self.path}: cannot read .npy ({e})") from e

    def _blocks(self) -> Iterator[np.ndarray]:
        arr = self._open()
        n, step = arr.shape[0], self.chunk_events
        for start in range(0, n, step):
            block = np.asarray(arr[start : start + step])
            if self._columns is None:
                # A copy, so that chunks never alias the read-only map of the file.
                yield copy_events(block) if block.dtype == EVENT_DTYPE else coerce_structured(
                    block, self.path, self.time_unit
                )
            else:
                yield _plain_to_events(block, self._columns, self.time_unit, self.path)


class _ZipNpyStream:
    """Sequential reader of one .npy member inside a zip, ``read(n)`` rows at a time."""

    def __init__(self, zf: zipfile.ZipFile, name: str, path) -> None:
        self._fp = zf.open(name)
        self.dtype, self.shape, fortran = _read_npy_header(self._fp, f"{path}[{name}]")
        if fortran and len(self.shape) > 1:
            raise FormatError(f"{path}[{name}]: Fortran-ordered arrays are not supported")
        self.row_items = int(np.prod(self.shape[1:])) if len(self.shape) > 1 else 1
        self._name, self._path = name, path

    def read(self, n_rows: int) -> np.ndarray:
        nbytes = n_rows * self.row_items * self.dtype.itemsize
        data = self._fp.read(nbytes)
        if len(data) != nbytes:
            raise FormatError(
                f"{self._path}[{self._name}]: member is truncated ({len(data)} of {nbytes} "
                "bytes in the last block); re-create the .npz"
            )
        arr = np.frombuffer(data, dtype=self.dtype)
        return arr.reshape((n_rows,) + tuple(self.shape[1:])) if len(self.shape) > 1 else arr

    def close(self) -> None:
        self._fp.close()


class NpzSource(EventSource):
    """``.npz`` reader: a structured member or separate x/y/p/t members, streamed."""

    format = "npz"

    def __init__(self, path, chunk_events, width=None, height=None, columns=None,
                 time_unit="auto"):
        super().__init__(path, chunk_events, width, height)
        self.time_unit = time_unit
        self._columns_arg = columns
        with self._zip() as zf:
            members = {n[:-4] if n.endswith(".npy") else n: n for n in zf.namelist()}
            self._plan = self._make_plan(zf, members)
            for key in ("width", "height"):
                if key in members and getattr(self, key) is None:
                    with zf.open(members[key]) as fp:
                        value = np.lib.format.read_array(fp, allow_pickle=False)
                    if value.size == 1:
                        setattr(self, key, int(value.reshape(())))

    def _zip(self) -> zipfile.ZipFile:
        try:
            return zipfile.ZipFile(self.path)
        except (zipfile.BadZipFile, OSError, EOFError) as e:
            raise FormatError(
                f"{self.path}: not a readable .npz ({e}); the file is truncated or corrupt"
            ) from e

    def _make_plan(self, zf: zipfile.ZipFile, members: dict[str, str]):
        # 1) a structured member, "events" first.
        order = sorted(members, key=lambda k: (k != "events", k))
        for key in order:
            try:
                with zf.open(members[key]) as fp:
                    dtype, shape, _ = _read_npy_header(fp, f"{self.path}[{key}]")
            except (FormatError, KeyError, zipfile.BadZipFile):
                continue
            if dtype.names:
                coerce_structured(np.zeros(0, dtype), self.path)  # raises if fields missing
                self.n_events = int(shape[0])
                return ("structured", members[key])
            if key == "events" and len(shape) == 2 and shape[1] >= 4:
                self.n_events = int(shape[0])
                cols = _parse_columns(self._columns_arg, self.path)
                if cols is None:
                    head = _ZipNpyStream(zf, members[key], self.path)
                    try:
                        sample = head.read(min(1000, int(shape[0])))[:, :4]
                    finally:
                        head.close()
                    cols = _infer_columns(sample, self.path)
                return ("plain", members[key], cols)
        # 2) separate 1-D members.
        per_field: dict[str, str] = {}
        for key in members:
            canon = canonical_field(key)
            if canon and canon not in per_field:
                per_field[canon] = members[key]
        if sorted(per_field) == ["p", "t", "x", "y"]:
            lengths = set()
            for name in per_field.values():
                with zf.open(name) as fp:
                    _, shape, _ = _read_npy_header(fp, f"{self.path}[{name}]")
                lengths.add(shape[0] if shape else 0)
            if len(lengths) != 1:
                raise FormatError(
                    f"{self.path}: members {sorted(per_field.values())} have different "
                    f"lengths {sorted(lengths)}; they must be equal"
                )
            self.n_events = int(lengths.pop())
            return ("fields", per_field)
        raise FormatError(
            f"{self.path}: .npz members {sorted(members)} hold no event array; expected a "
            "structured member 'events' with fields x, y, p, t, or members x, y, p, t"
        )

    def _blocks(self) -> Iterator[np.ndarray]:
        n, step = self.n_events or 0, self.chunk_events
        with self._zip() as zf:
            kind = self._plan[0]
            try:
                if kind == "fields":
                    streams = {f: _ZipNpyStream(zf, name, self.path)
                               for f, name in self._plan[1].items()}
                else:
                    stream = _ZipNpyStream(zf, self._plan[1], self.path)
                for start in range(0, n, step):
                    rows = min(step, n - start)
                    if kind == "structured":
                        yield coerce_structured(stream.read(rows), self.path, self.time_unit)
                    elif kind == "plain":
                        yield _plain_to_events(stream.read(rows), self._plan[2],
                                               self.time_unit, self.path)
                    else:
                        cols = {f: s.read(rows) for f, s in streams.items()}
                        out = np.empty(rows, dtype=EVENT_DTYPE)
                        out["x"], out["y"] = cols["x"], cols["y"]
                        out["p"] = polarity_to_pm1(cols["p"])
                        out["t"] = to_microseconds(cols["t"], self.time_unit, self.path)
                        yield out
            except (zipfile.BadZipFile, EOFError, OSError) as e:
                raise FormatError(f"{self.path}: corrupt .npz member ({e})") from e


# --------------------------------------------------------------------------------- writers
def _npy_header(n_events: int) -> bytes:
    """A version-1.0 .npy header for ``n_events`` EVENT_DTYPE rows, exactly 128 bytes."""
    d = {"descr": np.lib.format.dtype_to_descr(EVENT_DTYPE), "fortran_order": False,
         "shape": (int(n_events),)}
    text = repr(d).encode("latin1")
    pad = _NPY_HEADER_BYTES - len(NPY_MAGIC) - 2 - 2 - len(text) - 1
    if pad < 0:  # cannot happen for EVENT_DTYPE and counts < 10**20
        raise FormatError(f"npy header too long for {n_events} events")
    text = text + b" " * pad + b"\n"
    return NPY_MAGIC + bytes([1, 0]) + len(text).to_bytes(2, "little") + text


class NpyWriter:
    """Stream :data:`EVENT_DTYPE` chunks into a ``.npy`` file.

    Parameters
    ----------
    path : path-like
        Output file (overwritten).
    width, height : int or None
        Ignored (a ``.npy`` has no place for metadata); accepted for a uniform writer API.

    Notes
    -----
    The result is what ``np.save(path, events)`` would write for the concatenated chunks,
    readable by any numpy; the header is padded to 128 bytes so its count can be patched.
    """

    def __init__(self, path, width: int | None = None, height: int | None = None) -> None:
        self.path = Path(path)
        self.n_events = 0
        self._fp = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._fp.write(_npy_header(0))

    def write(self, events: np.ndarray) -> None:
        """Append events (already :data:`EVENT_DTYPE`, sorted by t)."""
        events = np.ascontiguousarray(events, dtype=EVENT_DTYPE)
        self._fp.write(events.tobytes())
        self.n_events += events.shape[0]

    def close(self) -> None:
        """Write the final count into the header and close the file."""
        if self._fp.closed:
            return
        self._fp.seek(0)
        self._fp.write(_npy_header(self.n_events))
        self._fp.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class NpzWriter:
    """Write an ``.npz`` with member ``events`` (EVENT_DTYPE) and ``width``/``height``.

    Chunks go to a temporary ``.npy`` beside the target, which is stored into the zip on
    close (uncompressed, so the result reads back fast and streams).
    """

    def __init__(self, path, width: int | None = None, height: int | None = None) -> None:
        self.path = Path(path)
        self.width, self.height = width, height
        self._tmp = self.path.with_name(self.path.name + ".part.npy")
        self._npy = NpyWriter(self._tmp)

    @property
    def n_events(self) -> int:
        """Events written so far."""
        return self._npy.n_events

    def write(self, events: np.ndarray) -> None:
        """Append events (already :data:`EVENT_DTYPE`, sorted by t)."""
        self._npy.write(events)

    def close(self) -> None:
        """Assemble the zip and remove the temporary file."""
        if not self._tmp.exists():
            return
        self._npy.close()
        try:
            with zipfile.ZipFile(self.path, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
                zf.write(self._tmp, "events.npy")
                for key, value in (("width", self.width), ("height", self.height)):
                    if value is not None:
                        with zf.open(f"{key}.npy", "w") as fp:
                            np.lib.format.write_array(fp, np.asarray(value, np.int64))
        finally:
            os.unlink(self._tmp)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
