"""Crash recovery of the sink's files: torn CSV tails, footer-less Parquet parts + journal."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq

from aemot_core.outputs import SAMPLE_DTYPE, TrackStatus, read_tracks_csv
from services.sink.writers import CsvStreamWriter, ParquetStreamWriter, read_journal, recover


def _samples(n: int, t0: int = 0) -> np.ndarray:
    s = np.zeros(n, SAMPLE_DTYPE)
    s["t_us"] = t0 + np.arange(n)
    s["track_id"] = np.arange(n) % 3 + 1
    s["status"] = TrackStatus.VALID
    return s


def test_torn_csv_tail_is_cut_and_a_restarted_writer_appends(tmp_path) -> None:
    w = CsvStreamWriter(tmp_path, "tracks")
    w.write(_samples(10))
    # a crash in the middle of a write: a partial last line
    with open(tmp_path / "tracks.csv", "a") as fh:
        fh.write("123,4,valid,1.0")
    assert recover(tmp_path)["csv_trimmed"] == 1
    assert read_tracks_csv(tmp_path / "tracks.csv").shape[0] == 10
    w2 = CsvStreamWriter(tmp_path, "tracks")  # restarted sink: appends, no second header
    w2.write(_samples(5, 100))
    w2.close()
    text = (tmp_path / "tracks.csv").read_text()
    assert text.count("t_us,track_id") == 1
    assert read_tracks_csv(tmp_path / "tracks.csv")["t_us"].tolist() == \
        list(range(10)) + list(range(100, 105))
    assert recover(tmp_path)["csv_trimmed"] == 0  # idempotent


def test_parquet_part_is_rebuilt_from_its_journal(tmp_path) -> None:
    w = ParquetStreamWriter(tmp_path, "tracks", flush_s=1e9)
    for k in range(4):
        w.write(_samples(50, 1000 * k))
    w.flush()  # one row group in the (footer-less) file
    w.write(_samples(7, 9000))  # journaled, not yet in a row group
    wal = tmp_path / "tracks-00000.parquet.wal"
    records, torn = read_journal(wal)
    assert len(records) == 5 and torn == 0
    with open(wal, "ab") as fh:  # a torn frame at the tail
        fh.write(b"AWL1\x10\x00")
    # the writer "crashes" here (never closed)
    rec = recover(tmp_path)
    assert rec["parquet_rebuilt"] == 1 and rec["rows_recovered"] == 207 and rec["torn_bytes"] == 6
    assert not wal.exists()
    t = pq.read_table(tmp_path / "tracks-00000.parquet")
    assert t.num_rows == 207 and t.column("t_us").to_pylist()[-1] == 9006
    w2 = ParquetStreamWriter(tmp_path, "tracks")  # a restarted sink starts the next part
    w2.write(_samples(3))
    w2.close()
    assert [p.name for p in w2.files] == ["tracks-00001.parquet"]
    assert not list(tmp_path.glob("*.wal"))  # a closed part drops its journal
