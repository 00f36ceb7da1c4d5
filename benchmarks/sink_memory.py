"""Memory of the sink over a long stream, in-process and faster than real time.

Drives :meth:`services.sink.service.Sink.handle` with encoded messages shaped like the 10-minute
soak's (``benchmarks/soak.py``): a ``track_update`` every 10 ms of stream time (the tracker's
``--publish-period-ms``) with ~486 sample rows (48.6 k rows/s, a quarter of them valid, track
ids turning over), and ~7 ``lifecycle`` messages of ~6 rows in between (4.1 k rows/s), written
as Parquet like ``aemot up`` in the soak. The writers run on a simulated clock that advances
with the stream, so row groups (``--flush-s`` 1 s) and parts fall per stream second exactly as
in real time while the run takes a fraction of it. Acknowledgements go to a stand-in session.

Every ``--sample-s`` simulated seconds it records the process's RSS, split by mapping
(``/proc/self/smaps``: ``heap`` = glibc's main arena, ``mimalloc`` = pyarrow's pool, ``pymalloc``
and small maps, large anonymous maps), glibc's bytes in use (``mallinfo2``) and pyarrow's
allocated bytes. Verdict: the soak's criterion (no RSS peak in the last quarter above the peak
of the first half by more than 2 % or 2 MB, after ``--warmup-s``).

Runs with the allocator settings ``aemot up`` gives its services (deploy/systemd/aemot.env:
``MALLOC_MMAP_THRESHOLD_``, ``MALLOC_TRIM_THRESHOLD_``; the script re-executes itself with them
when they are not set).

Examples::

    python benchmarks/sink_memory.py --minutes 20                          # flat?
    python benchmarks/sink_memory.py --minutes 10 --part-row-groups 100000  # one open part
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

ALLOCATOR_ENV = {"MALLOC_MMAP_THRESHOLD_": "16777216", "MALLOC_TRIM_THRESHOLD_": "67108864"}
PERIOD_US = 10_000          # tracker publish period
TRACK_ROWS = 486            # sample rows per track update (48.6 k rows/s)
LIFE_ROWS = 41              # lifecycle rows per period (4.1 k rows/s) ...
LIFE_PER_MSG = 6            # ... in messages of this many rows
LIVE = 40                   # tracks alive at once; one is replaced every 10 ms


class _SimClock:
    """``time`` stand-in for the writers: ``monotonic()`` is the stream's simulated time."""

    def __init__(self) -> None:
        self.now = 0.0

    def monotonic(self) -> float:
        return self.now

    def __getattr__(self, name: str) -> Any:
        return getattr(time, name)


class _Session:
    """Just enough of a zenoh session for the sink's ackers (their puts go nowhere)."""

    def declare_publisher(self, *args: Any, **kwargs: Any) -> SimpleNamespace:
        return SimpleNamespace(put=lambda data: None, undeclare=lambda: None)


class _Mallinfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
        "fordblks", "keepcost")]


def _malloc_in_use_mb() -> float | None:
    fn = getattr(ctypes.CDLL(None), "mallinfo2", None)
    if fn is None:
        return None
    fn.restype = _Mallinfo2
    m = fn()
    return (m.uordblks + m.hblkhd) / 2**20


def rss_by_mapping() -> dict[str, float]:
    """Resident MB by kind of mapping, from ``/proc/self/smaps``."""
    out: dict[str, float] = {}
    name = "other"
    with open("/proc/self/smaps") as fh:
        for line in fh:
            parts = line.split()
            if parts[0].endswith(":"):
                if parts[0] == "Rss:":
                    out[name] = out.get(name, 0.0) + int(parts[1]) / 1024
                continue
            lo, hi = (int(x, 16) for x in parts[0].split("-"))
            path = parts[5] if len(parts) > 5 else ""
            size = hi - lo
            if path == "[heap]":
                name = "heap"
            elif path:
                name = "files" if path.startswith("/") else "other"
            elif size == 1 << 30:
                name = "mimalloc"        # pyarrow's pool reserves 1 GiB arenas
            elif size < 1 << 24:
                name = "pymalloc+small"
            else:
                name = "anon large"      # glibc thread arenas, big arrays
    return {k: round(v, 1) for k, v in sorted(out.items())}


def messages(seconds: float, seed: int) -> Iterator[tuple[str, bytes, float]]:
    """``(kind, payload, stream second)`` in publish order, shaped like the soak's."""
    from aemot_core.outputs import LIFECYCLE_DTYPE, SAMPLE_DTYPE, TrackStatus
    from schemas.codec import encode_lifecycle, encode_track_update

    rng = np.random.default_rng(seed)
    live = np.arange(1, LIVE + 1)
    next_id = LIVE + 1
    rows = np.zeros(TRACK_ROWS, SAMPLE_DTYPE)
    life = np.zeros(LIFE_ROWS, LIFECYCLE_DTYPE)
    seq_l = 0
    for k in range(int(seconds * 1e6 / PERIOD_US)):
        t_us = k * PERIOD_US
        live[rng.integers(LIVE)] = next_id      # a track ends, a new one starts
        next_id += 1
        life["t_us"] = t_us
        life["track_id"] = rng.choice(live, LIFE_ROWS)
        life["kind"] = rng.integers(1, 4, LIFE_ROWS)
        life["x"], life["y"] = rng.uniform(0, 1280, LIFE_ROWS), rng.uniform(0, 720, LIFE_ROWS)
        for s in range(0, LIFE_ROWS, LIFE_PER_MSG):
            yield "lifecycle", encode_lifecycle("trk", seq_l, t_us, life[s:s + LIFE_PER_MSG],
                                                time.time_ns(), 1), t_us / 1e6
            seq_l += 1
        rows["t_us"] = t_us + np.sort(rng.integers(0, PERIOD_US, TRACK_ROWS))
        rows["track_id"] = rng.choice(live, TRACK_ROWS)
        rows["status"] = np.where(rows["track_id"] % 4 == 0, TrackStatus.VALID,
                                  TrackStatus.CANDIDATE)
        for name in ("x", "y", "vx", "vy", "lambda1", "lambda2", "theta", "q", "dx", "dy",
                     "var_x", "var_y", "event_rate_hz"):
            rows[name] = rng.normal(size=TRACK_ROWS)
        rows["n_events"] = rng.integers(1, 5000, TRACK_ROWS)
        yield "tracks", encode_track_update("trk", k, t_us, k * 1000, rows, 10, 30,
                                            time.time_ns(), 1), t_us / 1e6


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Stream ``args.minutes`` simulated minutes through a sink; the samples and the verdict."""
    import pyarrow as pa

    from services.sink import writers
    from services.sink.service import Sink, SinkConfig

    clock = _SimClock()
    writers.time = clock  # type: ignore[assignment]  # row groups / parts per stream second
    out_dir = Path(tempfile.mkdtemp(prefix="sink-memory-", dir=args.work_dir))
    cfg = SinkConfig(out_dir=out_dir, camera="cam0", site_filter="bench",
                     formats=("parquet",), part_row_groups=args.part_row_groups)
    sink = Sink(cfg, _Session(),
                SimpleNamespace(site="bench", counters={}, decoders=[], instance_id="sink"))
    keys = {k: f"aemot/v1/bench/cam0/{k}" for k in ("tracks", "lifecycle")}
    samples: list[dict[str, Any]] = []
    next_sample = next_summary = 0.0
    wall0 = time.monotonic()
    try:
        for kind, payload, t_s in messages(args.minutes * 60, args.seed):
            clock.now = t_s
            sink.handle(keys[kind], payload, time.time_ns())
            if kind != "tracks":
                continue
            st = sink.streams[("bench", "cam0")]
            if t_s >= next_summary:   # what the service's main loop does every summary_s
                sink.summary_line(st, 5.0)
                sink.tick()
                next_summary += 5.0
            if t_s >= next_sample:
                rss = int(Path("/proc/self/statm").read_text().split()[1]) * \
                    os.sysconf("SC_PAGE_SIZE") / 2**20
                inuse = _malloc_in_use_mb()
                samples.append({
                    "stream_s": round(t_s, 1), "rows": st.rows["tracks"],
                    "rss_mb": round(rss, 2), "by_mapping_mb": rss_by_mapping(),
                    "malloc_in_use_mb": None if inuse is None else round(inuse, 2),
                    "pyarrow_mb": round(pa.total_allocated_bytes() / 2**20, 2),
                    "parquet_parts": sum(len(w.files) for ws in st.writers.values()
                                         for w in ws)})
                log_line(samples[-1])
                next_sample += args.sample_s
        sink.close()
    finally:
        shutil.rmtree(out_dir, ignore_errors=True)
    t = np.array([s["stream_s"] for s in samples])
    v = np.array([s["rss_mb"] for s in samples])
    keep = t >= args.warmup_s
    half, last = v[keep][: max(1, keep.sum() // 2)], v[keep][-max(1, keep.sum() // 4):]
    verdict = {"peak_first_half_mb": round(float(half.max()), 1),
               "peak_last_quarter_mb": round(float(last.max()), 1),
               "slope_mb_per_min": round(float(np.polyfit(t[keep], v[keep], 1)[0]) * 60, 3)
               if keep.sum() >= 3 else float("nan")}
    verdict["memory_flat"] = bool(verdict["peak_last_quarter_mb"] <= verdict[
        "peak_first_half_mb"] + max(0.02 * verdict["peak_first_half_mb"], 2.0))
    return {"args": {k: str(x) for k, x in vars(args).items()}, "wall_s":
            round(time.monotonic() - wall0, 1), "verdict": verdict, "samples": samples}


def log_line(s: dict[str, Any]) -> None:
    """One progress line per sample."""
    parts = ", ".join(f"{k} {v}" for k, v in s["by_mapping_mb"].items() if k != "files")
    print(f"{s['stream_s']:7.0f} s  {s['rows']:>11,} rows  RSS {s['rss_mb']:7.1f} MB ({parts}) "
          f"malloc in use {s['malloc_in_use_mb']} MB, pyarrow {s['pyarrow_mb']} MB, "
          f"{s['parquet_parts']} parts", flush=True)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=20.0, help="Simulated stream minutes.")
    p.add_argument("--sample-s", type=float, default=60.0, help="Sampling period (stream s).")
    p.add_argument("--warmup-s", type=float, default=30.0, help="Excluded from the verdict.")
    p.add_argument("--part-row-groups", type=int, default=None,
                   help="Sink --part-row-groups (default: the sink's).")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--work-dir", type=Path, default=None,
                   help="Where the Parquet parts go while running (deleted at the end).")
    p.add_argument("--json", type=Path, default=None, help="Also write the samples here.")
    args = p.parse_args()
    missing = {k: v for k, v in ALLOCATOR_ENV.items() if k not in os.environ}
    if missing:   # glibc reads them at start-up: run again with them, as aemot up would
        os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]],
                  {**os.environ, **missing})
    if args.part_row_groups is None:
        from services.sink.writers import PART_ROW_GROUPS
        args.part_row_groups = PART_ROW_GROUPS
    result = run(args)
    v = result["verdict"]
    print(f"wall {result['wall_s']} s; RSS peak first half {v['peak_first_half_mb']} MB, last "
          f"quarter {v['peak_last_quarter_mb']} MB, slope {v['slope_mb_per_min']:+.2f} MB/min: "
          f"memory {'flat' if v['memory_flat'] else 'NOT flat'}")
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0 if v["memory_flat"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
