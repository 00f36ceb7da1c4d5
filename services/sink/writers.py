"""File writers of the sink: the ``tracks.csv`` / lifecycle CSV contracts and Parquet, rotated.

* CSV goes through :class:`aemot_core.outputs.TrackCsvWriter` / :class:`LifecycleCsvWriter`, so
  the bytes are exactly those of offline ``aemot track``. Without rotation the files are
  ``tracks.csv`` and ``lifecycle.csv``; with rotation (by rows and/or seconds) they are
  ``tracks-00000.csv``, ``tracks-00001.csv``, ... each with its header.
* Parquet (for long runs) writes ``tracks-00000.parquet``, ... (always numbered): one row group per
  flush (``flush_s``, or 65536 buffered rows), a new file per rotation. ``status`` is stored as a
  string (``valid``/``candidate``) like in the CSV; lifecycle files carry ``event`` and ``reason``
  as strings plus the numeric ``kind``/``reason_code``. Each file is closed (footer written) on
  rotation and at exit. A crash (SIGKILL) loses the rows buffered since the last flush and
  leaves the current part without its footer (unreadable); closed parts are complete, so use
  rotation for long runs.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from aemot_core.outputs import (
    LIFECYCLE_DTYPE,
    SAMPLE_DTYPE,
    LifecycleCsvWriter,
    LifecycleKind,
    Reason,
    TrackCsvWriter,
    TrackStatus,
)

log = logging.getLogger(__name__)

_STATUS = {int(TrackStatus.CANDIDATE): "candidate", int(TrackStatus.VALID): "valid"}
_KIND = {int(k): k.name.lower() for k in LifecycleKind}
_REASON = {int(r): r.name.lower() for r in Reason}


class _Rotating:
    """Rotation policy shared by the writers: by row count and/or by age of the current part."""

    def __init__(self, rotate_rows: int | None, rotate_s: float | None) -> None:
        self.rotate_rows = rotate_rows
        self.rotate_s = rotate_s
        self.part = 0
        self.part_rows = 0
        self.part_started = time.monotonic()
        self.rows = 0
        self.files: list[Path] = []

    @property
    def rotating(self) -> bool:
        return self.rotate_rows is not None or self.rotate_s is not None

    def due(self) -> bool:
        if self.part_rows == 0:
            return False
        if self.rotate_rows is not None and self.part_rows >= self.rotate_rows:
            return True
        return self.rotate_s is not None and time.monotonic() - self.part_started >= self.rotate_s

    def next_part(self) -> None:
        self.part += 1
        self.part_rows = 0
        self.part_started = time.monotonic()


class CsvStreamWriter(_Rotating):
    """``tracks.csv`` or lifecycle CSV writer with optional rotation.

    Parameters
    ----------
    directory : pathlib.Path
        Output directory (created).
    kind : {"tracks", "lifecycle"}
        Which contract.
    valid_only : bool
        tracks only: write only ``valid`` rows (as ``aemot track --valid-only`` would).
    rotate_rows, rotate_s : optional
        Start a new part after this many rows / seconds.
    """

    def __init__(self, directory: Path, kind: str, valid_only: bool = False,
                 rotate_rows: int | None = None, rotate_s: float | None = None) -> None:
        super().__init__(rotate_rows, rotate_s)
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.kind = kind
        self.valid_only = valid_only
        self._w: Any = None
        self._open()

    def _path(self) -> Path:
        if self.rotating:
            return self.directory / f"{self.kind}-{self.part:05d}.csv"
        return self.directory / f"{self.kind}.csv"

    def _open(self) -> None:
        path = self._path()
        self._w = (TrackCsvWriter(path, valid_only=self.valid_only) if self.kind == "tracks"
                   else LifecycleCsvWriter(path))
        self.files.append(path)

    def write(self, rows: np.ndarray) -> None:
        """Append rows (SAMPLE_DTYPE or LIFECYCLE_DTYPE), rotating first when due."""
        if self.due():
            self._w.close()
            self.next_part()
            self._open()
        before = self._w.rows
        self._w.write(rows)
        written = self._w.rows - before
        self.part_rows += written
        self.rows += written

    def flush(self) -> None:
        """CSV writers flush on every write; nothing buffered here."""

    def close(self) -> None:
        """Flush and close the current part."""
        if self._w is not None:
            self._w.close()
            self._w = None


class ParquetStreamWriter(_Rotating):
    """Parquet writer (row group per flush, file per rotation) for tracks or lifecycle rows.

    Parameters
    ----------
    directory : pathlib.Path
        Output directory (created).
    kind : {"tracks", "lifecycle"}
        Which rows.
    valid_only : bool
        tracks only: keep only ``valid`` rows.
    rotate_rows, rotate_s : optional
        Start a new file after this many rows / seconds.
    flush_s : float
        Write buffered rows as a row group at least this often.
    """

    def __init__(self, directory: Path, kind: str, valid_only: bool = False,
                 rotate_rows: int | None = None, rotate_s: float | None = None,
                 flush_s: float = 1.0) -> None:
        super().__init__(rotate_rows, rotate_s)
        import pyarrow as pa

        self._pa = pa
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.kind = kind
        self.valid_only = valid_only
        self.flush_s = flush_s
        self._buf: list[np.ndarray] = []
        self._buffered = 0
        self._last_flush = time.monotonic()
        self._writer: Any = None
        dtype = SAMPLE_DTYPE if kind == "tracks" else LIFECYCLE_DTYPE
        fields = []
        for name in dtype.names or ():
            if kind == "tracks" and name == "status":
                fields.append(pa.field("status", pa.string()))
            elif kind == "lifecycle" and name == "kind":
                fields += [pa.field("event", pa.string()), pa.field("kind", pa.int8())]
            elif kind == "lifecycle" and name == "reason":
                fields += [pa.field("reason", pa.string()), pa.field("reason_code", pa.int8())]
            else:
                fields.append(pa.field(name, pa.from_numpy_dtype(dtype.fields[name][0])))
        self.schema = pa.schema(fields)

    def _names(self, codes: np.ndarray, names: dict[int, str], unknown: str) -> Any:
        """Vectorised code -> name column (a lookup table indexed by the int8 code)."""
        table = np.array([names.get(i - 128, unknown) for i in range(256)], dtype=object)
        return self._pa.array(table[codes.astype(np.int16) + 128], type=self._pa.string())

    def _table(self, rows: np.ndarray) -> Any:
        pa = self._pa
        cols: dict[str, Any] = {}
        for name in rows.dtype.names or ():
            if self.kind == "tracks" and name == "status":
                cols["status"] = self._names(rows[name], _STATUS, "unknown")
            elif self.kind == "lifecycle" and name == "kind":
                cols["event"] = self._names(rows[name], _KIND, "?")
                cols["kind"] = pa.array(rows[name])
            elif self.kind == "lifecycle" and name == "reason":
                cols["reason"] = self._names(rows[name], _REASON, "?")
                cols["reason_code"] = pa.array(rows[name])
            else:
                cols[name] = pa.array(np.ascontiguousarray(rows[name]))
        return pa.table(cols, schema=self.schema)

    def write(self, rows: np.ndarray) -> None:
        """Buffer rows; write a row group when ``flush_s`` passed or 65536 rows wait."""
        if self.kind == "tracks" and self.valid_only:
            rows = rows[rows["status"] == TrackStatus.VALID]
        if rows.shape[0]:
            self._buf.append(np.array(rows))
            self._buffered += rows.shape[0]
        self.maybe_flush()

    def maybe_flush(self) -> None:
        """Flush when ``flush_s`` passed since the last flush or 65536 rows wait."""
        if self._buffered >= 65536 or time.monotonic() - self._last_flush >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        """Write the buffered rows as one row group (rotating first when due)."""
        self._last_flush = time.monotonic()
        if not self._buffered:
            return
        import pyarrow.parquet as pq

        if self._writer is not None and self.due():
            self._writer.close()
            self._writer = None
            self.next_part()
        if self._writer is None:
            path = self.directory / f"{self.kind}-{self.part:05d}.parquet"
            self._writer = pq.ParquetWriter(path, self.schema)
            self.files.append(path)
        rows = np.concatenate(self._buf)
        self._writer.write_table(self._table(rows))
        self.part_rows += rows.shape[0]
        self.rows += rows.shape[0]
        self._buf.clear()
        self._buffered = 0

    def close(self) -> None:
        """Flush and close the current file (writes the Parquet footer)."""
        self.flush()
        if self._writer is not None:
            self._writer.close()
            self._writer = None
