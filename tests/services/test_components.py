"""Service building blocks without processes: transport config, batching, windows, writers."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from aemot_core.errors import ConfigError
from aemot_core.outputs import LIFECYCLE_DTYPE, SAMPLE_DTYPE, TrackStatus, read_tracks_csv
from services.common.transport import TransportConfig, make_zenoh_config
from services.sink.writers import CsvStreamWriter, ParquetStreamWriter
from services.source.service import parse_speed, split_batches
from aemot_core.runner import step_windows
from tests.services.fakes import FakeTracker, make_events


class _Cfg:
    """Nested read access to a zenoh.Config (``c["a"]["b"]`` -> ``get_json("a/b")``)."""

    def __init__(self, cfg, path: str = "") -> None:
        self.cfg, self.path = cfg, path

    def __getitem__(self, k: str):
        p = f"{self.path}/{k}" if self.path else k
        v = json.loads(self.cfg.get_json(p))
        return _Cfg(self.cfg, p) if v is None or isinstance(v, dict) else v


def _cfg(tc: TransportConfig) -> _Cfg:
    return _Cfg(make_zenoh_config(tc))


def test_embedded_default_is_loopback_peer_without_multicast() -> None:
    c = _cfg(TransportConfig())
    assert c["mode"] == "peer"
    assert c["scouting"]["multicast"]["enabled"] is False
    assert c["connect"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert c["listen"]["endpoints"] == ["tcp/127.0.0.1:0"]
    assert c["transport"]["link"]["tx"]["lease"] == 1000
    r = _cfg(TransportConfig(mode="router"))
    assert r["mode"] == "router" and r["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    e = _cfg(TransportConfig(connect=("tcp/127.0.0.1:9999",)))
    assert e["connect"]["endpoints"] == ["tcp/127.0.0.1:9999"] and e["listen"]["endpoints"] == []


def test_config_file_is_authoritative_but_flags_override(tmp_path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{mode: "client", connect: {endpoints: ["tcp/127.0.0.1:1234"]}, '
                 'scouting: {multicast: {enabled: false}}}')
    c = _cfg(TransportConfig(config_file=f))
    assert c["mode"] == "client" and c["connect"]["endpoints"] == ["tcp/127.0.0.1:1234"]
    c = _cfg(TransportConfig(config_file=f, connect=("tcp/127.0.0.1:5678",)))
    assert c["connect"]["endpoints"] == ["tcp/127.0.0.1:5678"]
    f.write_text("{not json")
    with pytest.raises(ConfigError, match="cannot load zenoh config"):
        make_zenoh_config(TransportConfig(config_file=f))


def test_deploy_configs_parse() -> None:
    from pathlib import Path

    files = sorted((Path(__file__).resolve().parents[2] / "deploy" / "zenoh").glob("*.json5"))
    assert files
    for f in files:
        make_zenoh_config(TransportConfig(config_file=f))


def test_parse_speed() -> None:
    assert parse_speed("realtime") == 1.0 and parse_speed("max") is None
    assert parse_speed("2") == 2.0 and parse_speed("x10") == 10.0 and parse_speed("0.5") == 0.5
    for bad in ("fast-ish", "0", "-1"):
        with pytest.raises(ConfigError):
            parse_speed(bad)


def test_split_batches_respects_counts_and_time() -> None:
    ev = make_events(25_000, dt_us=1)
    parts = list(split_batches(ev, 10_000, None))
    assert [p.shape[0] for p in parts] == [10_000, 10_000, 5_000]
    parts = list(split_batches(ev, 10_000, 1000))
    assert all(p["t"][-1] - p["t"][0] < 1000 for p in parts)
    assert sum(p.shape[0] for p in parts) == 25_000
    np.testing.assert_array_equal(np.concatenate(parts), ev)


@pytest.mark.parametrize("D", [0, 7, 1000, 4096])
def test_step_windows_is_independent_of_batching(D: int) -> None:
    ev = make_events(4_321 if D else 1_500)
    logs = []
    for chunk in (4_321, 1000, 777, 13):
        tr = FakeTracker()
        closed = []
        for s in range(0, ev.shape[0], chunk):
            for upd, w in step_windows(tr, ev[s:s + chunk], D):
                if w is not None:
                    closed.append((w, tr.events_processed))
        assert tr.events_processed == ev.shape[0]
        logs.append(closed)
    assert all(c == logs[0] for c in logs)
    if D > 0:
        assert all(at == (w + 1) * D for w, at in logs[0])
    else:
        assert all(at == w + 1 for w, at in logs[0])


def _samples(n: int) -> np.ndarray:
    s = np.zeros(n, SAMPLE_DTYPE)
    s["t_us"] = np.arange(n)
    s["track_id"] = np.arange(n) % 3 + 1
    s["status"] = np.where(np.arange(n) % 2, TrackStatus.VALID, TrackStatus.CANDIDATE)
    s["x"] = np.arange(n) * 0.5
    return s


def test_csv_writer_flat_and_rotating(tmp_path) -> None:
    w = CsvStreamWriter(tmp_path / "a", "tracks")
    w.write(_samples(10))
    w.write(_samples(5))
    w.close()
    assert [p.name for p in w.files] == ["tracks.csv"]
    assert read_tracks_csv(tmp_path / "a" / "tracks.csv").shape[0] == 15
    w = CsvStreamWriter(tmp_path / "b", "tracks", valid_only=True, rotate_rows=4)
    for _ in range(5):
        w.write(_samples(4))
    w.close()
    assert w.rows == 10 and len(w.files) == 3
    assert sum(read_tracks_csv(p).shape[0] for p in w.files) == 10


def test_parquet_writer_rotates_and_closes(tmp_path) -> None:
    w = ParquetStreamWriter(tmp_path, "tracks", rotate_rows=100, flush_s=1e9)
    for _ in range(3):
        w.write(_samples(70))
        w.flush()
    w.close()
    assert len(w.files) == 2
    t = pq.read_table(w.files[0])
    assert t.num_rows == 140 and set(t.column("status").to_pylist()) == {"valid", "candidate"}
    assert sum(pq.read_table(p).num_rows for p in w.files) == 210
    life = np.zeros(2, LIFECYCLE_DTYPE)
    life["kind"] = [1, 3]
    life["reason"] = [1, 5]
    lw = ParquetStreamWriter(tmp_path / "l", "lifecycle")
    lw.write(life)
    lw.close()
    lt = pq.read_table(lw.files[0])
    assert lt.column("event").to_pylist() == ["create", "delete"]
    assert lt.column("reason").to_pylist() == ["detected", "timeout"]


def test_live_camera_plug_in() -> None:
    from services.source.streams import load_live

    cam = load_live("tests.services.fakes:FakeCamera,chunks=3,size=10,period_ms=0")
    assert cam.live and (cam.width, cam.height) == (64, 64)
    assert [c.shape[0] for c in cam] == [10, 10, 10]
    for bad in ("nomodule_xyz:factory", "tests.services.fakes:Nope", "not-installed-camera",
                "tests.services.fakes:FakeCamera,novalue"):
        with pytest.raises(ConfigError):
            load_live(bad)
