"""End-to-end tests with real processes and real zenoh sessions on loopback.

The plumbing tests use the deterministic fake core and classifier of ``tests/services/fakes.py``
(plugged in through ``--tracker-impl`` / ``--classifier``), whose outputs depend on exactly when
verdicts are applied; ``test_real_core_matches_offline`` runs the real core and model.
"""

from __future__ import annotations

import io
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from aemot_core.config import VERDICT_DELAY_EVENTS
from aemot_core.outputs import LifecycleCsvWriter, TrackCsvWriter
from tests.services import fakes
from tests.services.procs import REPO, Cluster

FAKE_CORE = "tests.services.fakes:FakeTracker"
FAKE_CLF = "tests.services.fakes:FakeClassifier"


def _write_events(path: Path, n: int, dt_us: int = 1) -> np.ndarray:
    ev = fakes.make_events(n, dt_us=dt_us)
    np.save(path, ev)
    path.with_suffix(".json").write_text(json.dumps({"width": 64, "height": 64}))
    return ev


def _expected_csv(ev: np.ndarray, D: int) -> tuple[str, str]:
    tr, samples = fakes.offline_reference(ev, D)
    buf = io.StringIO()
    w = TrackCsvWriter(buf)
    for s in samples:
        w.write(s)
    lbuf = io.StringIO()
    lw = LifecycleCsvWriter(lbuf)
    # the fake emits lifecycle rows only from apply_verdicts: rebuild them from its log
    from aemot_core.outputs import LIFECYCLE_DTYPE, LifecycleKind, Reason

    rows, seen = [], set()
    for at, tid, p in tr.applied:
        if p >= 0.5 and tid not in seen:
            seen.add(tid)
            rows.append((int(ev["t"][at - 1]), tid, int(LifecycleKind.PROMOTE),
                         int(Reason.CLASSIFIER_ACCEPT), 0.0, 0.0, at))
    lw.write(np.array(rows, LIFECYCLE_DTYPE))
    return buf.getvalue(), lbuf.getvalue()


def _aemot(*args: str, timeout: float = 60.0, env: dict | None = None
           ) -> subprocess.CompletedProcess[str]:
    code = "import sys; from aemot_core.cli import main; sys.argv[0] = 'aemot'; main()"
    return subprocess.run([sys.executable, "-c", code, *args], check=False, cwd=REPO,
                          capture_output=True, text=True, timeout=timeout, env=env)


@pytest.mark.timeout(90)
def test_up_with_three_workers_matches_offline_and_spreads(tmp_path: Path) -> None:
    ev = _write_events(tmp_path / "ev.npy", 60_000)
    out = tmp_path / "out"
    r = _aemot("up", "--input", str(tmp_path / "ev.npy"), "--out-dir", str(out), "--workers",
               "3", "--speed", "max", "--tracker-impl", FAKE_CORE, "--classifier", FAKE_CLF,
               "--verdict-delay", "0", "--timeout", "60")
    assert r.returncode == 0, r.stderr + (out / "logs" / "tracker.log").read_text()
    tracks, life = _expected_csv(ev, 0)
    assert (out / "tracks.csv").read_text() == tracks
    assert (out / "lifecycle.csv").read_text() == life
    summary = json.loads((out / "summary.json").read_text())["run"]
    assert summary["events_sent"] == summary["events_tracked"] == 60_000
    assert summary["events_missing"] == 0
    per_worker = summary["verdicts_per_worker"]
    assert sorted(per_worker) == ["worker1", "worker2", "worker3"]
    assert all(n > 0 for n in per_worker.values()), per_worker
    assert summary["verdicts_failed"] == 0 and summary["verdicts_late"] == 0
    assert "aemot up done" in r.stderr


@pytest.mark.timeout(60)
def test_up_no_classifier_and_asap(tmp_path: Path) -> None:
    _write_events(tmp_path / "ev.npy", 20_000)
    r = _aemot("up", "--input", str(tmp_path / "ev.npy"), "--out-dir", str(tmp_path / "a"),
               "--no-classifier", "--speed", "max", "--tracker-impl", FAKE_CORE,
               "--timeout", "40")
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert s["services"].keys() == {"tracker", "sink", "source"}
    assert (tmp_path / "a" / "tracks.csv").read_text().count("\n") == 1 + 20_000 // 100
    r = _aemot("up", "--input", str(tmp_path / "ev.npy"), "--out-dir", str(tmp_path / "b"),
               "--workers", "1", "--verdict-mode", "asap", "--speed", "max",
               "--tracker-impl", FAKE_CORE, "--classifier", FAKE_CLF, "--timeout", "40")
    assert r.returncode == 0, r.stderr
    run = json.loads((tmp_path / "b" / "summary.json").read_text())["run"]
    assert run["verdicts_applied"] == 20_000 // fakes.REQUEST_EVERY  # asap: all applied


def _start_pipeline(c: Cluster, workers: list[str], tracker_args: tuple[str, ...] = (),
                    env: dict | None = None) -> None:
    c.start("trk", "tracker", "--tracker-impl", FAKE_CORE, "--exit-on-eos",
            "--wait-subscribers", "1", "--wait-workers", str(len(workers)), *tracker_args,
            hub=True)
    c.start("snk", "sink", "--out-dir", str(c.dir / "out"), "--exit-on-eos", "1")
    for w in workers:
        c.start(w, "classifier", "--classifier", FAKE_CLF, env=env)
    for w in workers:
        c.wait_log(w, "ready on", 20)


@pytest.mark.timeout(90)
def test_killing_a_worker_mid_stream_loses_no_verdict(tmp_path: Path) -> None:
    ev = _write_events(tmp_path / "ev.npy", 120_000)
    c = Cluster(tmp_path / "run")
    try:
        _start_pipeline(c, ["w1", "w2", "w3"], env={"AEMOT_TEST_CLF_DELAY_MS": "15"})
        c.start("src", "source", str(tmp_path / "ev.npy"), "--speed", "max")
        c.wait_log("trk", "new stream", 20)
        time.sleep(1.0)
        assert c.procs["src"].poll() is None or c.procs["trk"].poll() is None
        c.procs["w2"].kill()  # SIGKILL mid-stream, requests in flight
        assert c.wait_exit("src", 60) == 0
        assert c.wait_exit("trk", 60) == 0, c.log("trk")
        assert c.wait_exit("snk", 20) == 0
        t = c.summary("trk")["summary"]
        assert t["verdicts_failed"] == 0 and t["verdicts_late"] == 0, t
        assert t["clf_answered"] == t["clf_requests"], t
        assert t["clf_workers_left"] >= 1
        assert t["verdicts_applied"] == 120_000 // fakes.REQUEST_EVERY
        tracks, life = _expected_csv(ev, VERDICT_DELAY_EVENTS)
        assert (c.dir / "out" / "tracks.csv").read_text() == tracks  # still deterministic
        assert (c.dir / "out" / "lifecycle.csv").read_text() == life
    finally:
        c.close()


@pytest.mark.timeout(90)
def test_worker_started_later_receives_work_quickly(tmp_path: Path) -> None:
    _write_events(tmp_path / "ev.npy", 150_000)
    c = Cluster(tmp_path / "run")
    env = {"AEMOT_TEST_CLF_DELAY_MS": "10"}
    try:
        _start_pipeline(c, ["w1"], env=env)
        c.start("src", "source", str(tmp_path / "ev.npy"), "--speed", "max")
        c.wait_log("trk", "new stream", 20)
        c.start("w2", "classifier", "--classifier", FAKE_CLF, env=env)
        c.wait_log("w2", "first request", 20)
        assert c.wait_exit("trk", 60) == 0, c.log("trk")
        c.signal("w1")
        c.signal("w2")
        assert c.wait_exit("w2", 10) == 0
        w2 = c.summary("w2")["summary"]
        assert w2["requests"] > 0
        assert w2["first_request_after_ready_s"] < 0.5, w2
        per = c.summary("trk")["summary"]["verdicts_per_worker"]
        assert per.get("w2", 0) > 0, per
    finally:
        c.close()


@pytest.mark.timeout(60)
def test_sigint_stops_every_service_with_a_summary(tmp_path: Path) -> None:
    _write_events(tmp_path / "ev.npy", 50_000, dt_us=20)  # 1 s of events at 50 k/s
    c = Cluster(tmp_path / "run")
    try:
        _start_pipeline(c, ["w1", "w2"])
        c.start("src", "source", str(tmp_path / "ev.npy"), "--speed", "realtime", "--loop", "0")
        c.wait_log("trk", "new stream", 20)
        time.sleep(1.0)
        names = ["src", "trk", "snk", "w1", "w2"]
        assert all(c.procs[n].poll() is None for n in names)
        t0 = time.monotonic()
        for n in names:
            c.signal(n, signal.SIGINT)
        for n in names:
            assert c.wait_exit(n, 8) == 0, c.log(n)
            assert "stopped on SIGINT" in c.log(n), c.log(n)
        assert time.monotonic() - t0 < 8
        snk = c.summary("snk")["summary"]
        assert snk["samples"] > 0
        assert (c.dir / "out" / "tracks.csv").read_text().startswith("t_us,track_id,status")
    finally:
        c.close()


@pytest.mark.timeout(120)
def test_no_event_lost_under_load_and_bad_messages_are_counted(tmp_path: Path) -> None:
    n, loops = 1_000_000, 4
    _write_events(tmp_path / "ev.npy", n)
    c = Cluster(tmp_path / "run")
    try:
        c.start("trk", "tracker", "--tracker-impl", FAKE_CORE, "--no-classifier",
                "--exit-on-eos", "--wait-subscribers", "1", hub=True)
        c.start("snk", "sink", "--out-dir", str(c.dir / "out"), "--exit-on-eos", "1")
        c.wait_log("trk", "ready on", 20)
        c.wait_log("snk", "stream test/cam0", 20)
        # a malformed message and one of an unknown version on the tracker's input key
        _put_garbage(c)
        c.start("src", "source", str(tmp_path / "ev.npy"), "--speed", "max", "--loop",
                str(loops))
        assert c.wait_exit("src", 90) == 0, c.log("src")
        assert c.wait_exit("trk", 30) == 0, c.log("trk")
        assert c.wait_exit("snk", 20) == 0
        s, t = c.summary("src")["summary"], c.summary("trk")["summary"]
        assert s["events"] == t["events"] == n * loops
        assert t["gaps"] == 0 and t["events_missing"] == 0
        errors = _status_errors(c, t)
        assert errors.get("events.not_msgpack", 0) == 1 and errors.get(
            "events.unknown_version", 0) == 1, errors
        k = c.summary("snk")["summary"]
        assert k["samples"] == n * loops // fakes.SAMPLE_EVERY and k["gaps"] == 0
        print(f"\nload: {n * loops} events in {s['elapsed_s']} s "
              f"= {s['events_per_s'] / 1e6:.2f} M events/s end to end")
    finally:
        c.close()


def _put_garbage(c: Cluster) -> None:
    import msgpack

    code = (
        "import sys, time, msgpack, zenoh\n"
        "from services.common.transport import TransportConfig, open_session\n"
        f"s = open_session(TransportConfig(connect=('{c.hub}',), listen=('tcp/127.0.0.1:0',)))\n"
        f"p = s.declare_publisher('aemot/v1/{c.site}/cam0/events')\n"
        "t = time.monotonic()\n"
        "while not p.matching_status.matching and time.monotonic() - t < 5: time.sleep(0.01)\n"
        "p.put(b'\\x93garbage')\n"
        "p.put(msgpack.packb({'v': 99, 'type': 'event_batch'}))\n"
        "time.sleep(0.3); p.undeclare(); s.close()\n"
    )
    assert msgpack  # the child imports it too
    subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True, timeout=30)


def _status_errors(c: Cluster, tracker_summary: dict) -> dict:
    return {f"events.{k}": v for k, v in tracker_summary["rejected"].items()}


@pytest.mark.timeout(60)
def test_status_query_reports_health(tmp_path: Path) -> None:
    c = Cluster(tmp_path / "run")
    try:
        c.start("w1", "classifier", "--classifier", FAKE_CLF, hub=True)
        c.wait_log("w1", "ready on", 20)
        r = subprocess.run([sys.executable, "-m", "services.cmd_status", "--site", c.site,
                            "--connect", c.hub, "--listen", "tcp/127.0.0.1:0", "--json"],
                           check=False, cwd=REPO, capture_output=True, text=True,
                           timeout=30)
        assert r.returncode == 0, r.stderr
        st = json.loads(r.stdout.splitlines()[0])
        assert st["role"] == "classifier" and st["id"] == "w1" and st["healthy"]
        assert st["state"] == "running" and "requests" in st["counters"]
    finally:
        c.close()


@pytest.mark.timeout(60)
def test_live_camera_and_remote_style_worker_through_a_router(tmp_path: Path) -> None:
    """Edge layout: a router hub, peers on the box, a worker connected as a zenoh client,
    and a live camera plugged into the source."""
    c = Cluster(tmp_path / "run")
    try:
        c.start("router", "router", hub=True)
        c.wait_log("router", "router router up", 20)
        c.start("trk", "tracker", "--tracker-impl", FAKE_CORE, "--exit-on-eos",
                "--wait-subscribers", "1", "--wait-workers", "1")
        c.start("snk", "sink", "--out-dir", str(c.dir / "out"), "--exit-on-eos", "1")
        c.start("w1", "classifier", "--classifier", FAKE_CLF, "--mode", "client")
        c.start("src", "source", "--live", "tests.services.fakes:FakeCamera,chunks=40,size=1000")
        assert c.wait_exit("src", 30) == 0, c.log("src")
        assert c.wait_exit("trk", 40) == 0, c.log("trk")
        assert c.wait_exit("snk", 20) == 0
        t = c.summary("trk")["summary"]
        assert t["verdicts_per_worker"] == {"w1": t["clf_answered"]} and t["clf_failed"] == 0
        assert t["events"] == 40_000 and t["verdicts_applied"] == 40_000 // fakes.REQUEST_EVERY
        assert c.summary("snk")["summary"]["samples"] == 400
    finally:
        c.close()


@pytest.fixture(scope="module")
def sim_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A rendered 0.4 s 'sparse' scene (objects get promoted by the default model)."""
    d = tmp_path_factory.mktemp("scene")
    r = _aemot("simulate", "sparse", "-o", str(d / "scene"), "--duration-s", "0.4", "--seed", "3",
               timeout=120)
    assert r.returncode == 0, r.stderr
    return d / "scene" / "events.npy"


@pytest.mark.timeout(150)
def test_real_core_matches_offline_aemot_track(tmp_path: Path, sim_scene: Path) -> None:
    """The acceptance check: same tracks.csv and lifecycle file as offline `aemot track`.

    (``D = 0``, the other window rule, is checked with the fake core in
    ``test_up_with_three_workers_matches_offline_and_spreads``.)
    """
    D = 1000
    off = tmp_path / "offline"
    off.mkdir()
    r = _aemot("track", str(sim_scene), "-o", str(off / "tracks.csv"), "--lifecycle",
               str(off / "lifecycle.csv"), "--verdict-delay-events", str(D), "--no-progress",
               timeout=120)
    assert r.returncode == 0, r.stderr
    up = tmp_path / "up"
    r = _aemot("up", "--input", str(sim_scene), "--out-dir", str(up), "--workers", "2",
               "--speed", "max", "--verdict-delay", str(D), "--timeout", "120", timeout=130)
    assert r.returncode == 0, r.stderr + (up / "logs" / "tracker.log").read_text()[-3000:]
    assert (up / "tracks.csv").read_bytes() == (off / "tracks.csv").read_bytes()
    assert (up / "lifecycle.csv").read_bytes() == (off / "lifecycle.csv").read_bytes()
    life = (up / "lifecycle.csv").read_text()
    assert ",promote," in life  # verdict timing matters in this scene
    run = json.loads((up / "summary.json").read_text())["run"]
    assert run["verdicts_late"] == 0 and run["verdicts_failed"] == 0


@pytest.mark.timeout(60)
def test_tracking_continues_without_workers_and_late_verdicts_apply(tmp_path: Path) -> None:
    _write_events(tmp_path / "ev.npy", 60_000, dt_us=50)  # 3 s of events at 20 k/s
    c = Cluster(tmp_path / "run")
    try:
        c.start("trk", "tracker", "--tracker-impl", FAKE_CORE, "--exit-on-eos",
                "--wait-subscribers", "1", "--verdict-timeout", "0.5", hub=True)
        c.start("snk", "sink", "--out-dir", str(c.dir / "out"), "--exit-on-eos", "1")
        c.start("src", "source", str(tmp_path / "ev.npy"), "--speed", "realtime")
        c.wait_log("trk", "no classifier worker for", 20)  # degraded: keeps tracking
        c.start("w1", "classifier", "--classifier", FAKE_CLF)
        assert c.wait_exit("trk", 40) == 0, c.log("trk")
        t = c.summary("trk")["summary"]
        assert t["events"] == 60_000 and t["samples"] == 600
        assert t["verdicts_late"] > 0  # queued while no worker was alive, applied on arrival
        assert t["verdicts_applied"] == 60_000 // fakes.REQUEST_EVERY
        assert t["verdicts_failed"] == 0
    finally:
        c.close()


@pytest.mark.timeout(60)
def test_hung_worker_is_detected_and_its_requests_retried(tmp_path: Path) -> None:
    _write_events(tmp_path / "ev.npy", 100_000, dt_us=20)  # 2 s at 50 k/s
    c = Cluster(tmp_path / "run")
    try:
        _start_pipeline(c, ["w1", "w2"], ("--verdict-mode", "asap", "--request-timeout", "1"),
                        env={"AEMOT_TEST_CLF_DELAY_MS": "5"})
        c.start("src", "source", str(tmp_path / "ev.npy"), "--speed", "realtime")
        c.wait_log("trk", "new stream", 20)
        time.sleep(0.5)
        c.signal("w2", signal.SIGSTOP)
        try:
            c.wait_log("trk", "classifier worker w2 left", 5)  # lease 1 s
            assert c.wait_exit("trk", 40) == 0, c.log("trk")
        finally:
            c.signal("w2", signal.SIGCONT)
        t = c.summary("trk")["summary"]
        assert t["verdicts_failed"] == 0
        assert t["verdicts_applied"] == 100_000 // fakes.REQUEST_EVERY
    finally:
        c.close()


@pytest.mark.timeout(60)
def test_sigint_to_aemot_up_stops_the_pipeline_cleanly(tmp_path: Path) -> None:
    _write_events(tmp_path / "ev.npy", 200_000, dt_us=50)  # 10 s of events
    out = tmp_path / "out"
    code = "import sys; from aemot_core.cli import main; sys.argv[0] = 'aemot'; main()"
    p = subprocess.Popen([sys.executable, "-c", code, "up", "--input", str(tmp_path / "ev.npy"),
                          "--out-dir", str(out), "--workers", "2", "--tracker-impl", FAKE_CORE,
                          "--classifier", FAKE_CLF], cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and "new stream" not in _read(out / "logs" /
                                                                      "tracker.log"):
            time.sleep(0.1)
        time.sleep(1.0)
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=20)
        assert p.returncode == 0, err
        assert time.monotonic() - t0 < 10
    finally:
        if p.poll() is None:
            p.kill()
    for name in ("source", "tracker", "sink", "worker1", "worker2"):
        assert "stopped" in _read(out / "logs" / f"{name}.log"), name
    rows = (out / "tracks.csv").read_text().splitlines()
    assert rows[0].startswith("t_us,track_id") and len(rows) > 10
    run = json.loads((out / "summary.json").read_text())["run"]
    assert run["exit_code"] == 0 and run["events_sent"] == run["events_tracked"]


def _read(p: Path) -> str:
    try:
        return p.read_text(errors="replace")
    except OSError:
        return ""


@pytest.mark.timeout(60)
def test_a_crashed_source_ends_the_stream(tmp_path: Path) -> None:
    _write_events(tmp_path / "ev.npy", 200_000, dt_us=50)  # 10 s of events
    c = Cluster(tmp_path / "run")
    try:
        c.start("trk", "tracker", "--tracker-impl", FAKE_CORE, "--no-classifier",
                "--exit-on-eos", "--wait-subscribers", "1", "--source-grace-s", "0.5",
                hub=True)
        c.start("snk", "sink", "--out-dir", str(c.dir / "out"), "--exit-on-eos", "1")
        c.start("src", "source", str(tmp_path / "ev.npy"), "--speed", "realtime")
        c.wait_log("trk", "new stream", 20)
        time.sleep(1.0)
        c.procs["src"].kill()
        assert c.wait_exit("trk", 10) == 0, c.log("trk")
        assert c.wait_exit("snk", 10) == 0, c.log("snk")
        assert "disappeared without an end of stream" in c.log("trk")
        assert "did not come back" in c.log("trk")
        t = c.summary("trk")["summary"]
        assert t["sources_lost"] == 1 and 0 < t["events"] < 200_000
        assert c.summary("snk")["summary"]["samples"] == t["samples"]
    finally:
        c.close()


@pytest.mark.timeout(60)
def test_one_sink_for_every_camera_writes_csv_and_parquet(tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    _write_events(tmp_path / "ev.npy", 20_000)
    c = Cluster(tmp_path / "run")
    try:
        c.start("snk", "sink", "--out-dir", str(c.dir / "out"), "--camera", "*", "--format",
                "csv", "--format", "parquet", "--exit-on-eos", "2", hub=True)
        for cam in ("cam0", "cam1"):
            c.start(f"trk-{cam}", "tracker", "--camera", cam, "--tracker-impl", FAKE_CORE,
                    "--no-classifier", "--exit-on-eos")
            c.wait_log(f"trk-{cam}", "ready on", 20)
        time.sleep(0.5)  # let the sink's wildcard subscription reach both trackers
        for cam in ("cam0", "cam1"):
            c.start(f"src-{cam}", "source", str(tmp_path / "ev.npy"), "--camera", cam,
                    "--speed", "max")
        assert c.wait_exit("snk", 40) == 0, c.log("snk")
        for cam in ("cam0", "cam1"):
            d = c.dir / "out" / c.site / cam
            assert (d / "tracks.csv").read_text().count("\n") == 1 + 20_000 // 100
            assert pq.read_table(d / "tracks-00000.parquet").num_rows == 20_000 // 100
        streams = c.summary("snk")["summary"]["streams"]
        assert all(s["complete"] for s in streams.values()) and len(streams) == 2
    finally:
        c.close()


@pytest.mark.timeout(60)
def test_killing_a_busy_worker_retries_its_requests(tmp_path: Path) -> None:
    """asap, slow workers, ~12 requests in flight: the killed worker surely held some."""
    _write_events(tmp_path / "ev.npy", 80_000, dt_us=16)  # ~1.3 s at real time
    c = Cluster(tmp_path / "run")
    try:
        _start_pipeline(c, ["w1", "w2", "w3"], ("--verdict-mode", "asap"),
                        env={"AEMOT_TEST_CLF_DELAY_MS": "50"})
        c.start("src", "source", str(tmp_path / "ev.npy"), "--speed", "realtime")
        c.wait_log("trk", "new stream", 20)
        c.wait_log("w2", "first request", 10)
        time.sleep(0.5)
        c.procs["w2"].kill()
        assert c.wait_exit("trk", 40) == 0, c.log("trk")
        t = c.summary("trk")["summary"]
        assert t["clf_retries"] >= 1, t
        assert t["verdicts_failed"] == 0 and t["clf_failed"] == 0
        assert t["verdicts_applied"] == 80_000 // fakes.REQUEST_EVERY
    finally:
        c.close()
