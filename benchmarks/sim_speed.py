"""Benchmark: simulator speed and event-rate split (default: the swarm preset, 3 s).

Usage::

    python benchmarks/sim_speed.py [--preset swarm] [--duration-s 3] [--seed 1] [--repeats 1]

A 50 ms warm-up scene first loads (or, on the very first run, compiles: ~20 s) the numba
kernels, so the timed runs measure rendering only. Reports wall time, process CPU time (more
stable than wall time on a shared machine), the split of the setup / pixel kernel / rest, and
the event-rate split by source. Not a test: nothing is asserted (the budget, "well under a
minute" for swarm 3 s, is checked by the slow test in ``tests/sim/test_speed.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from aemot_core.sim import preset_spec, simulate


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="swarm")
    ap.add_argument("--duration-s", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=1)
    a = ap.parse_args(argv)
    simulate(preset_spec(a.preset, {"duration_s": 0.05}), seed=a.seed)  # warm-up
    runs = []
    for _ in range(a.repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        sc = simulate(preset_spec(a.preset, {"duration_s": a.duration_s}), seed=a.seed)
        runs.append({"wall_s": round(time.perf_counter() - t0, 2),
                     "cpu_s": round(time.process_time() - c0, 2), **sc.meta["timing_s"]})
    out = {
        "preset": a.preset, "duration_s": a.duration_s, "seed": a.seed,
        "events": sc.meta["counts"]["events"], "objects": sc.meta["counts"]["objects"],
        "visible_objects": sc.meta["visible_objects"],
        "event_rate_split": sc.meta["event_rate_split"], "runs": runs,
        "load_average_1min": round(os.getloadavg()[0], 2), "cpus": os.cpu_count(),
    }
    sys.stdout.write(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
