"""Fault injection with real processes: ``kill -9`` of the sink, the source and the tracker
mid-stream, then a restart under the same id (what systemd's ``Restart=`` does).

Killing classifier workers (SIGKILL mid-stream, a busy worker, a hung one, SIGINT) is covered in
``test_pipeline.py``. The documented behaviour is in ``services/README.md``, *Faults and
restarts*. Every test here runs a few seconds of events at real time (budget < 30 s each).
"""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

import numpy as np
import pytest

from aemot_core.config import VERDICT_DELAY_EVENTS
from aemot_core.outputs import TrackCsvWriter, read_tracks_csv
from services.sink.writers import recover
from tests.services import fakes
from tests.services.procs import Cluster
from tests.system.test_pipeline import (  # noqa: F401 - sim_scene is a fixture
    FAKE_CLF,
    FAKE_CORE,
    _expected_csv,
    _write_events,
    sim_scene,
)


def _rule_csv(ev: np.ndarray) -> str:
    """tracks.csv of the fake core without verdicts (``--no-classifier``)."""
    buf = io.StringIO()
    TrackCsvWriter(buf).write(fakes.FakeTracker().process(ev).samples)
    return buf.getvalue()


def _wait(pred, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"{what} not within {timeout} s")


def _one(replies: list[dict], instance: str) -> dict:
    found = [r for r in replies if r["id"] == instance]
    assert found, replies
    return found[0]


@pytest.mark.timeout(60)
def test_sink_kill9_keeps_every_row_it_reported_written(tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    ev = _write_events(tmp_path / "ev.npy", 300_000, dt_us=20)  # 6 s at real time
    expected = _rule_csv(ev).splitlines(keepends=True)
    out = tmp_path / "run" / "out"
    c = Cluster(tmp_path / "run")
    sink_args = ("sink", "--out-dir", str(out), "--format", "csv", "--format", "parquet",
                 "--flush-s", "3600", "--exit-on-eos", "1")  # Parquet: no footer before exit
    try:
        c.start("trk", "tracker", "--tracker-impl", FAKE_CORE, "--no-classifier",
                "--exit-on-eos", "--wait-subscribers", "1", hub=True)
        c.start("snk", *sink_args)
        c.start("src", "source", str(tmp_path / "ev.npy"), "--speed", "realtime")
        c.wait_log("trk", "new stream", 20)
        time.sleep(0.5)
        written = _one(c.status("sink", "snk"), "snk")["counters"]["written_tracks"]
        assert written > 0
        c.kill("snk")  # kill -9 mid-stream
        # what the crash left: CSV flushed on every write, Parquet footer-less + its journal
        assert list(out.glob("tracks-00000.parquet.wal"))
        rec = recover(out)
        assert rec["parquet_rebuilt"] == 1, rec  # tracks (no lifecycle rows without verdicts)
        rows = read_tracks_csv(out / "tracks.csv")
        assert written <= rows.shape[0] < len(expected) - 1  # killed mid-stream
        print(f"\nsink killed: reported {written} rows written, {rows.shape[0]} on disk")
        lines = (out / "tracks.csv").read_text().splitlines(keepends=True)
        assert lines == expected[:len(lines)]  # a prefix of the full output, nothing torn
        pq_rows = pq.read_table(out / "tracks-00000.parquet")
        assert pq_rows.num_rows == rows.shape[0]
        assert pq_rows.column("t_us").to_pylist() == rows["t_us"].tolist()
        # the tracker does not wait for a dead sink; a restarted sink appends after that
        assert c.procs["trk"].poll() is None and c.procs["src"].poll() is None
        c.start("snk2", *sink_args, instance="snk")
        assert c.wait_exit("src", 30) == 0, c.log("src")
        assert c.wait_exit("trk", 30) == 0, c.log("trk")
        assert c.wait_exit("snk2", 20) == 0, c.log("snk2")
        final = (out / "tracks.csv").read_text().splitlines(keepends=True)
        assert final[0] == expected[0] and final.count(expected[0]) == 1  # one header
        assert final[:len(lines)] == lines
        rest = final[len(lines):]
        assert rest and rest == expected[len(expected) - len(rest):]  # up to the end
        total = sum(pq.read_table(p).num_rows for p in sorted(out.glob("tracks-*.parquet")))
        assert total == len(final) - 1
        assert c.summary("trk")["summary"]["samples"] == len(expected) - 1
    finally:
        c.close()


@pytest.mark.timeout(60)
def test_source_kill9_stalls_and_a_restarted_source_resumes_exactly(tmp_path: Path) -> None:
    ev = _write_events(tmp_path / "ev.npy", 100_000, dt_us=25)  # 2.5 s at real time
    out = tmp_path / "run" / "out"
    c = Cluster(tmp_path / "run")
    try:
        c.start("trk", "tracker", "--tracker-impl", FAKE_CORE, "--exit-on-eos",
                "--wait-subscribers", "1", "--wait-workers", "1", "--source-grace-s", "30",
                hub=True)
        c.start("snk", "sink", "--out-dir", str(out), "--exit-on-eos", "1", "--stall-s", "1")
        c.start("w1", "classifier", "--classifier", FAKE_CLF)
        c.wait_log("w1", "ready on", 20)
        c.start("src", "source", str(tmp_path / "ev.npy"), "--speed", "realtime")
        c.wait_log("trk", "new stream", 20)
        time.sleep(0.8)
        c.kill("src")
        c.wait_log("trk", "stream stalled", 10)
        time.sleep(1.2)  # > the sink's --stall-s
        st = c.status()
        trk, snk = _one(st, "trk"), _one(st, "snk")
        assert not trk["healthy"] and "stalled" in trk["detail"], trk
        assert not snk["healthy"] and "stalled" in snk["detail"], snk
        assert c.procs["trk"].poll() is None and c.procs["snk"].poll() is None
        c.start("src2", "source", str(tmp_path / "ev.npy"), "--speed", "realtime",
                instance="src")
        assert c.wait_exit("src2", 30) == 0, c.log("src2")
        assert c.wait_exit("trk", 30) == 0, c.log("trk")
        assert c.wait_exit("snk", 20) == 0, c.log("snk")
        s2, t = c.summary("src2")["summary"], c.summary("trk")["summary"]
        assert s2["resumed_at_seq"] > 0 and 0 < s2["resumed_at_event"] < 100_000, s2
        assert "is back" in c.log("trk")
        assert t["events"] == 100_000 and t["gaps"] == 0 and t["events_missing"] == 0, t
        assert t["sources_lost"] == 1 and t["sources_back"] == 1
        assert t["verdicts_late"] == 0 and t["verdicts_failed"] == 0
        # the stream went on in the same tracker state: output as if nothing happened
        tracks, life = _expected_csv(ev, VERDICT_DELAY_EVENTS)
        assert (out / "tracks.csv").read_text() == tracks
        assert (out / "lifecycle.csv").read_text() == life
        assert c.summary("snk")["summary"]["streams"]["test/cam0"]["complete"]
    finally:
        c.close()


@pytest.mark.timeout(60)
def test_tracker_kill9_and_restart_continues_with_new_ids_and_consistent_counts(
        tmp_path: Path) -> None:
    n = 150_000
    _write_events(tmp_path / "ev.npy", n, dt_us=20)  # 3 s at real time
    out = tmp_path / "run" / "out"
    c = Cluster(tmp_path / "run")
    trk_args = ("tracker", "--tracker-impl", FAKE_CORE, "--no-classifier", "--exit-on-eos",
                "--wait-subscribers", "1")
    try:
        c.start("router", "router", hub=True)  # the hub must not be the process we kill
        c.wait_log("router", "router router up", 20)
        c.start("trk", *trk_args)
        c.start("snk", "sink", "--out-dir", str(out), "--exit-on-eos", "1", "--stall-s", "1")
        c.start("src", "source", str(tmp_path / "ev.npy"), "--speed", "realtime")
        c.wait_log("trk", "new stream", 20)
        time.sleep(1.0)
        c.kill("trk")
        c.wait_log("src", "consumer trk is gone", 10)
        time.sleep(1.2)
        snk = _one(c.status("sink", "snk"), "snk")
        assert not snk["healthy"] and "stalled" in snk["detail"], snk
        assert c.procs["src"].poll() is None and c.procs["snk"].poll() is None
        c.start("trk2", *trk_args, instance="trk")
        assert c.wait_exit("src", 30) == 0, c.log("src")
        assert c.wait_exit("trk2", 30) == 0, c.log("trk2")
        assert c.wait_exit("snk", 20) == 0, c.log("snk")
        s, t = c.summary("src")["summary"], c.summary("trk2")["summary"]
        joined = t["joined_at_event"]
        assert t["joined_at_seq"] > 0 and 0 < joined < n, t
        # every event was processed by one of the two runs: the source re-sent what the
        # killed tracker had not acknowledged, the new one reports where it joined, no gap
        assert s["events"] == n and joined + t["events"] == n, (s, t)
        assert t["gaps"] == 0 and t["events_missing"] == 0
        assert t["id_offset"] == joined
        k = c.summary("snk")["summary"]
        stream = k["streams"]["test/cam0"]
        assert stream["publisher_restarts"] == 1 and stream["complete"], stream
        rows = read_tracks_csv(out / "tracks.csv")
        ids = set(rows["track_id"].tolist())
        old = {i for i in ids if i <= fakes.N_TRACKS}
        new = ids - old
        assert old and new and min(new) > joined, sorted(ids)  # no id reused
        after = rows[np.isin(rows["track_id"], list(new))]
        assert after.shape[0] == t["samples"] == (n - joined) // fakes.SAMPLE_EVERY
    finally:
        c.close()


@pytest.mark.timeout(60)
def test_up_retries_when_the_hub_port_is_taken_before_the_tracker_binds(tmp_path: Path) -> None:
    import socket

    from services.up import Pipeline, UpConfig

    _write_events(tmp_path / "ev.npy", 20_000)
    out = tmp_path / "out"
    cfg = UpConfig(input=tmp_path / "ev.npy", out_dir=out, no_classifier=True, speed="max",
                   tracker_impl=FAKE_CORE, timeout_s=40)
    with socket.socket() as thief:  # another process grabs the port between pick and bind
        thief.bind(("127.0.0.1", 0))
        thief.listen()
        pipe = Pipeline(cfg)
        pipe.port = thief.getsockname()[1]
        pipe.hub = f"tcp/127.0.0.1:{pipe.port}"
        taken = pipe.port
        assert pipe.run() == 0
    assert pipe.port != taken
    first = (out / "logs" / "tracker.attempt1.log").read_text()
    assert "Address already in use" in first
    assert (out / "tracks.csv").read_text().count("\n") == 1 + 20_000 // fakes.SAMPLE_EVERY


def valid_row_difference(a: Path, b: Path) -> float:
    """Fraction of valid-track rows in one tracks.csv and not the other (1 - |A∩B| / |A∪B|).

    Rows are compared by ``(t_us, x, y)`` rounded to 0.01 px, not by id (ids shift once one
    lifecycle change moved).
    """
    from aemot_core.outputs import TrackStatus

    def rows(p: Path) -> set:
        r = read_tracks_csv(p)
        r = r[r["status"] == TrackStatus.VALID]
        return set(zip(r["t_us"].tolist(), np.round(r["x"], 2).tolist(),
                       np.round(r["y"], 2).tolist()))

    ra, rb = rows(a), rows(b)
    return 1.0 - len(ra & rb) / max(1, len(ra | rb))


#: Documented bound (services/README.md, *Verdict modes*): asap with --verdict-max-lag D at
#: --speed max on the rendered sparse scene, vs offline `aemot track --verdict-delay-events D`.
ASAP_BOUNDED_MAX_DIFFERENCE = 0.15


@pytest.mark.timeout(150)
def test_asap_with_a_lag_bound_stays_within_the_documented_difference(
        tmp_path: Path, sim_scene: Path) -> None:
    from tests.system.test_pipeline import _aemot

    D = 1000
    off = tmp_path / "offline"
    off.mkdir()
    r = _aemot("track", str(sim_scene), "-o", str(off / "tracks.csv"), "--verdict-delay-events",
               str(D), "--no-progress", timeout=120)
    assert r.returncode == 0, r.stderr
    up = tmp_path / "up"
    r = _aemot("up", "--input", str(sim_scene), "--out-dir", str(up), "--workers", "2",
               "--speed", "max", "--verdict-mode", "asap", "--verdict-max-lag", str(D),
               "--timeout", "120", timeout=130)
    assert r.returncode == 0, r.stderr + (up / "logs" / "tracker.log").read_text()[-3000:]
    t = json.loads((up / "summary.json").read_text())["services"]["tracker"]["summary"]
    assert t["verdict_lag_events_max"] <= D and t["verdicts_late"] == 0, t
    assert t["verdicts_failed"] == 0
    diff = valid_row_difference(off / "tracks.csv", up / "tracks.csv")
    print(f"\nasap --verdict-max-lag {D}: {diff:.3f} of valid rows differ from offline; verdict "
          f"lag p50/p99/max {t['verdict_lag_events_p50']}/{t['verdict_lag_events_p99']}/"
          f"{t['verdict_lag_events_max']} events")
    assert diff <= ASAP_BOUNDED_MAX_DIFFERENCE
