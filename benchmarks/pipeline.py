"""End-to-end benchmark of the streaming pipeline (``aemot up``) on this machine.

Generates a seeded synthetic swarm at a target event rate (``aemot_core.synthetic.swarm``),
replays it through ``aemot up`` (source -> tracker -> workers -> sink, separate processes,
zenoh on loopback) and reports, from the services' own summaries:

* **throughput**: events / (first publish -> last publish) at the source; with credit flow
  control the source cannot run more than 64 batches ahead of the tracker, so in ``--speed max``
  this is the rate the whole pipeline sustains;
* **keeping up with real time** (``--speed realtime``): batches published more than 100 ms
  behind schedule and the largest lag;
* **event-to-track-update latency** p50/p99: the sink's receive time minus the source's publish
  time of the oldest event batch reflected in each track update (so it includes batching at
  the source, transport, queueing, tracking, the tracker's publish period and transport again);
* verdict round trips and the spread over workers.

Examples::

    python benchmarks/pipeline.py --rate 1e6 --duration-s 5 --speed realtime --verdicts asap
    python benchmarks/pipeline.py --rate 1e6 --duration-s 5 --speed max --verdicts sync
    python benchmarks/pipeline.py --core fake --rate 5e6 --duration-s 4 --speed max

``--core fake`` uses the vectorised test double of ``tests/services/fakes.py`` to measure the
service and transport overhead without the tracker's own cost. Results go to stdout as a
table and to ``OUT/benchmark.json``.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
log = logging.getLogger("benchmark")


def make_scene(path: Path, rate: float, duration_s: float, seed: int) -> tuple[int, float]:
    """Write a swarm scene of about ``rate`` events/s; return (events, measured rate)."""
    from aemot_core.synthetic import swarm

    # blobs leave the sensor, so the rate is calibrated with one trial scene; noise is 10 %
    n_blobs = 100
    per_blob = 0.9 * rate / n_blobs
    for _ in range(2):
        ev, _, _ = swarm(n_blobs=n_blobs, width=1280, height=720,
                         duration_us=int(duration_s * 1e6), noise_hz=0.1 * rate,
                         rate_hz=per_blob, seed=seed)
        got = ev.shape[0] / duration_s
        blob_rate = max(got - 0.1 * rate, 1.0)
        per_blob *= 0.9 * rate / blob_rate
    np.save(path, ev)
    path.with_suffix(".json").write_text(json.dumps({"width": 1280, "height": 720}))
    span = (int(ev["t"][-1]) - int(ev["t"][0])) / 1e6
    return int(ev.shape[0]), ev.shape[0] / span


def run(args: argparse.Namespace, scene: Path, out: Path) -> dict:
    """Run ``aemot up`` once and return the headline numbers."""
    cmd = [sys.executable, "-m", "services.cmd_up", "--input", str(scene), "--out-dir", str(out),
           "--speed", args.speed, "--workers", str(args.workers),
           "--publish-period-ms", str(args.publish_period_ms), "--timeout", "600",
           "--format", args.format]
    if args.verdicts == "rule":
        cmd.append("--no-classifier")
    else:
        cmd += ["--verdict-mode", args.verdicts, "--verdict-delay", str(args.verdict_delay)]
    if args.core == "fake":
        cmd += ["--tracker-impl", "tests.services.fakes:FakeTracker"]
        if args.verdicts != "rule":
            cmd += ["--classifier", "tests.services.fakes:FakeClassifier"]
    t0 = time.monotonic()
    r = subprocess.run(cmd, check=False, cwd=REPO, capture_output=True, text=True, timeout=900)
    wall = time.monotonic() - t0
    if r.returncode != 0:
        raise SystemExit(f"aemot up failed ({r.returncode}):\n{r.stderr[-3000:]}")
    s = json.loads((out / "summary.json").read_text())
    src = s["services"]["source"]["summary"]
    trk = s["services"]["tracker"]["summary"]
    snk = s["services"]["sink"]["summary"]
    return {
        "core": args.core, "speed": args.speed, "verdicts": args.verdicts,
        "workers": 0 if args.verdicts == "rule" else args.workers,
        "events": src["events"], "events_tracked": trk["events"],
        "events_missing": trk["events_missing"], "gaps": trk["gaps"],
        "replay_s": src["elapsed_s"], "events_per_s": src["events_per_s"],
        "late_batches": src["late_batches"], "lag_max_ms": round(src["lag_max_ms"], 1),
        "latency_ms_p50": snk["latency_ms_p50"], "latency_ms_p99": snk["latency_ms_p99"],
        "tracker_ingest_to_publish_ms_p50": trk.get("ingest_to_publish_ms_p50"),
        "tracker_ingest_to_publish_ms_p99": trk.get("ingest_to_publish_ms_p99"),
        "verdict_rtt_ms_p50": trk.get("clf_rtt_ms_p50"),
        "verdict_rtt_ms_p99": trk.get("clf_rtt_ms_p99"),
        "boundary_wait_s": trk.get("boundary_wait_s"),
        "verdicts_per_worker": trk.get("verdicts_per_worker"),
        "samples": snk["samples"], "wall_s": round(wall, 1),
    }


def main() -> int:
    """Parse arguments, build the scene, run, print and save the result."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rate", type=float, default=1e6, help="Target scene event rate (events/s).")
    p.add_argument("--duration-s", type=float, default=5.0)
    p.add_argument("--speed", default="realtime", help="realtime, max or a factor.")
    p.add_argument("--verdicts", choices=["rule", "asap", "sync"], default="asap")
    p.add_argument("--verdict-delay", type=int, default=1000)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--core", choices=["real", "fake"], default="real")
    p.add_argument("--publish-period-ms", type=float, default=10.0)
    p.add_argument("--format", choices=["parquet", "csv"], default="parquet",
                   help="Sink format (CSV formatting runs at ~30 k rows/s here and competes "
                        "with the tracker for the 2 cores).")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", type=Path, default=None, help="Output directory (default: temp).")
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    out = args.out or Path(tempfile.mkdtemp(prefix="aemot-bench-"))
    out.mkdir(parents=True, exist_ok=True)
    scene = out / "scene.npy"
    n, rate = make_scene(scene, args.rate, args.duration_s, args.seed)
    log.info("scene: %d events, %.2f M events/s over %.1f s", n, rate / 1e6, args.duration_s)
    res = run(args, scene, out / "run")
    res["scene_events_per_s"] = round(rate)
    (out / "benchmark.json").write_text(json.dumps(res, indent=2) + "\n")
    width = max(len(k) for k in res)
    for k, v in res.items():
        log.info("%s  %s", k.ljust(width), v)
    log.info("-> %s", out / "benchmark.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
