"""Throughput of ``Tracker.process`` (no classifier), compile time, and memory bound.

Scenes (issue 2: 1280 x 720, ~80 moving blobs, 100 k events/s of uniform noise, 2 s):

* ``steady``: :func:`aemot_core.synthetic.steady_swarm` — 80 blobs in view at every moment
  (10 k events/s each, 100-1500 px/s, 0.3 s lives, staggered), 1.8 M events;
* ``swarm``: :func:`aemot_core.synthetic.swarm` — 80 blobs that all start at t = 0 and
  leave the frame (fewer in view later), 0.7 M events.

Also runs rendered simulator scenes (``aemot simulate swarm --seed 11 --duration-s 3 -o DIR``,
``aemot simulate garden ...``) given with ``--scene DIR`` (repeatable).

Every scene runs in each configuration of ``--presets`` (default: ``default,v1``, i.e. today's
defaults beside version 1's), validation by rule, interleaved repeat by repeat so that both
see the same machine load.

Usage::

    python benchmarks/core_speed.py [--duration-s 2] [--repeats 3] [--scene DIR ...]
                                    [--presets default,v1]

Prints events/s by wall clock and by process CPU time (CPU time is what one core can do;
on a shared machine the wall clock also counts time spent waiting for the CPU) with the load
average, the numba compile/cache-load time of the first call, and the peak RSS before/after
doubling the stream.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from aemot_core.config import load_config  # noqa: E402
from aemot_core.synthetic import steady_swarm, swarm  # noqa: E402
from aemot_core.tracker import Tracker  # noqa: E402


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _config(preset: str = "default"):
    return load_config(preset=preset, overrides={"validation": {"mode": "rule"}})


def _run_once(ev: np.ndarray, width: int, height: int, cfg) -> tuple[float, float, dict]:
    """One ``Tracker.process`` pass over ``ev`` in 1 M-event batches: (CPU s, wall s, stats)."""
    tr = Tracker(cfg, width, height)
    w0, c0 = time.perf_counter(), time.process_time()
    for i in range(0, ev.shape[0], 1_000_000):
        tr.process(ev[i:i + 1_000_000])
    return time.process_time() - c0, time.perf_counter() - w0, tr.stats


def throughput(ev: np.ndarray, width: int, height: int, repeats: int, preset: str = "default"
               ) -> tuple[float, float, dict]:
    """Best events/s of ``Tracker.process`` over 1 M-event batches (CPU, wall) and the stats
    of the last run (validation by rule, configuration ``preset``)."""
    best = {preset: (0.0, 0.0, {})}
    _interleaved(ev, width, height, repeats, [preset], best)
    return best[preset]


def _interleaved(ev, width, height, repeats, presets, best) -> None:
    """Run every preset once per repeat (so all see the same load); keep the best in ``best``."""
    cfgs = {p: _config(p) for p in presets}
    for _ in range(repeats):
        for p in presets:
            cpu, wall, st = _run_once(ev, width, height, cfgs[p])
            b_cpu, b_wall, _ = best.get(p, (0.0, 0.0, {}))
            best[p] = (max(b_cpu, ev.shape[0] / cpu), max(b_wall, ev.shape[0] / wall), st)


def bench(ev: np.ndarray, width: int, height: int, repeats: int, label: str,
          presets: list[str]) -> None:
    best: dict = {}
    _interleaved(ev, width, height, repeats, presets, best)
    print(f"{label}: {ev.shape[0]:,} events; best of {repeats} (load {os.getloadavg()[0]:.1f})")
    for p in presets:
        best_cpu, best_wall, st = best[p]
        print(f"  {p:10s} {best_cpu / 1e6:5.2f} M events/s CPU, {best_wall / 1e6:5.2f} wall; "
              f"tracks created {st['created']}, promoted {st['promoted']}; updates "
              f"{st['updates']:,}, unassociated {st['unassociated']:,}, detection attempts "
              f"{st['detection_attempts']:,}")
    if len(presets) > 1:
        ref = best[presets[-1]][0]
        print("  CPU relative to " + presets[-1] + ": " +
              ", ".join(f"{p} {best[p][0] / ref:.2f}" for p in presets[:-1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration-s", type=float, default=2.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scene", action="append", default=[],
                    help="a scene directory from `aemot simulate` to run as well (repeatable)")
    ap.add_argument("--presets", default="default,v1",
                    help="configurations to compare, comma-separated [default: %(default)s]")
    args = ap.parse_args()
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]

    t0 = time.perf_counter()
    tiny, _, _ = swarm(2, duration_us=20_000, seed=0)
    for p in presets:
        Tracker(_config(p), 1280, 720).process(tiny)
    print(f"first call (numba compile or cache load): {time.perf_counter() - t0:.2f} s")

    steady, _, _ = steady_swarm(80, 1280, 720, int(args.duration_s * 1e6), noise_hz=100_000.0,
                                rate_hz=10_000.0, seed=3)
    bench(steady, 1280, 720, args.repeats, "steady swarm: 80 blobs in view + 100 k/s noise",
          presets)
    ev, _, _ = swarm(80, 1280, 720, int(args.duration_s * 1e6), noise_hz=100_000.0,
                     rate_hz=10_000.0, seed=3)
    bench(ev, 1280, 720, args.repeats, "swarm: 80 blobs leaving the frame + 100 k/s noise",
          presets)

    # memory: process the same stream twice over (time-shifted); peak RSS must not grow
    tr = Tracker(_config(presets[0]), 1280, 720)
    span = int(ev["t"][-1] - ev["t"][0]) + 1000
    before = None
    for rep in range(4):
        shifted = ev.copy()
        shifted["t"] += rep * span
        for i in range(0, shifted.shape[0], 1_000_000):
            tr.process(shifted[i:i + 1_000_000])
        if rep == 0:
            before = rss_mb()
    print(f"peak RSS after 1 pass: {before:.0f} MB; after 4 passes: {rss_mb():.0f} MB "
          f"({4 * ev.shape[0]:,} events, {presets[0]})")

    if args.scene:
        from aemot_core.sim import read_scene

    for d in args.scene:
        sc = read_scene(d)
        bench(np.ascontiguousarray(sc.events), sc.meta["width"], sc.meta["height"],
              args.repeats, f"simulated scene {d}", presets)


if __name__ == "__main__":
    main()
