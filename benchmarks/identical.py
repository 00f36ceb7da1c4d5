"""Prove that a change leaves the tracker's output bit for bit identical.

Runs ``aemot track`` of a checkout on a fixed set of scenes and configurations and compares
every output file (``tracks.csv``, the lifecycle file, and the run summary without its timing
fields) byte for byte with ``cmp`` against a reference directory made the same way from another
checkout (e.g. ``main``)::

    # 1. reference outputs of a clean main (a scratch export, not your worktree)
    git archive main | (mkdir -p /tmp/ref-src && tar -x -C /tmp/ref-src)
    python benchmarks/identical.py /tmp/ref-out --make --repo /tmp/ref-src
    # 2. your checkout against them (exit code 1 and the differing files on any difference)
    python benchmarks/identical.py /tmp/ref-out

Each case runs in a fresh ``python -m aemot_core.cli track`` process started in the
checkout's directory, so the checkout's own ``aemot_core`` (and numba cache) is used.

Scenes (inputs are made once into ``--inputs`` and shared by both checkouts; their SHA-256 is
recorded with the outputs and checked):

* ``swarm``: the rendered simulator scene ``aemot simulate swarm --seed 11 --duration-s 3``
  (``--quick``: its first 1.5 s), in the default configuration;
* ``steady``: :func:`aemot_core.synthetic.steady_swarm` as in ``benchmarks/core_speed.py``
  (80 blobs in view, 1280 x 720, 2 s, 100 k events/s noise, seed 3; ``--quick``: 1 s);
* ``garden``: the rendered foliage-heavy scene ``aemot simulate garden --seed 11 --duration-s 3``
  (``--quick``: its first 1.5 s): many short-lived candidates, footprint seeds, evidence,
  re-acquisition;
* ``swarm-v1`` / ``garden-v1``: the same scenes with ``--preset v1`` (the version-1 code
  paths: point seeds, fixed timeouts, the FIFO rule);
* ``traffic``: the real DAVIS346 recording ``../shared/data/real/traffic-davis346-aedat4``
  (preset ``slow_large``);
* ``variants``: the first 0.5 s of ``swarm`` under non-default options, so that code paths the
  defaults leave idle (immediate rule promotion, coasting, global clock refresh, Euclidean gate,
  per-event patch decay, ...) are compared too.

Every scene runs in classifier mode (the shipped default model) and in rule mode
(``--no-classifier``), with ``--lifecycle``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
REAL = REPO / ".." / "shared" / "data" / "real" / "traffic-davis346-aedat4" / \
    "traffic_davis346.aedat4"

#: option sets of the ``variants`` scene (each run in both validation modes)
VARIANTS: dict[str, list[str]] = {
    "immediate-coast-global": [
        "--set", "validation.rule_promotion=immediate",
        "--set", "association.coast_crowded=converging",
        "--set", "association.nearest_clock_refresh=global",
        "--set", "filter.velocity_noise=aligned_projector",
        "--set", "filter.aligned_after_events=200",
    ],
    "euclid-perevent": [
        "--set", "association.gate=euclidean",
        "--set", "validation.patch_decay=per_event",
        "--set", "validation.candidate_reject=all_negative",
        "--set", "validation.classifier_and_rule=true",
        "--set", "detector.initial_velocity=flow_direction",
        "--set", "detector.initial_speed_px_per_s=300",
        "--set", "detector.polarity=positive",
    ],
    "squared-joseph-local": [
        "--set", "association.mahalanobis_form=inverse_squared",
        "--set", "association.nearest_clock_refresh=local",
        "--set", "association.coast_crowded=overlap",
        "--set", "filter.covariance_update=joseph",
        "--set", "filter.g_count=consistent",
        "--set", "filter.velocity_noise=isotropic",
        "--set", "management.evaluation_interval_us=37",
        "--set", "output.sample_us=700",
    ],
}

#: summary fields that are not outputs of the tracker: paths, and what depends on the machine's
#: timing (every ``*_s`` duration, the rate, the writer thread's queue peak)
_VOLATILE = ("input", "output", "events_per_s", "writer_peak_queued_bytes")


def _volatile(key: str) -> bool:
    return key in _VOLATILE or key.endswith("_s")


def sha256(path: Path) -> str:
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def _save_slice(src: Path, dst: Path, t_span_us: int) -> None:
    ev = np.load(src, mmap_mode="r")
    stop = int(np.searchsorted(ev["t"], ev["t"][0] + t_span_us))
    np.save(dst, np.ascontiguousarray(ev[:stop]))


def make_inputs(inputs: Path, quick: bool) -> dict[str, tuple[Path, list[str]]]:
    """Create (once) the input files; return ``{scene: (file, extra track options)}``."""
    sys.path.insert(0, str(REPO))
    inputs.mkdir(parents=True, exist_ok=True)
    scenes = {}
    for preset in ("swarm", "garden"):
        scene = inputs / f"{preset}-seed11-3s"
        if not (scene / "events.npy").is_file():
            print(f"rendering the {preset} scene into {scene} (~1-2 min) ...", flush=True)
            subprocess.run([sys.executable, "-m", "aemot_core.cli", "simulate", preset, "--seed",
                            "11", "--duration-s", "3", "-o", str(scene), "--no-progress"],
                           cwd=REPO, check=True)
        scenes[preset] = scene / "events.npy"
        if quick:
            scenes[preset] = inputs / f"{preset}-1.5s.npy"
            if not scenes[preset].is_file():
                _save_slice(scene / "events.npy", scenes[preset], 1_500_000)
    scene = inputs / "swarm-seed11-3s"
    swarm = scenes["swarm"]
    head = inputs / "swarm-0.5s.npy"
    if not head.is_file():
        _save_slice(scene / "events.npy", head, 500_000)
    steady_s = 1 if quick else 2
    steady = inputs / f"steady-{steady_s}s.npy"
    if not steady.is_file():
        from aemot_core.synthetic import steady_swarm

        ev, _, _ = steady_swarm(80, 1280, 720, steady_s * 1_000_000, noise_hz=100_000.0,
                                rate_hz=10_000.0, seed=3)
        np.save(steady, ev)
    size = ["--width", "1280", "--height", "720"]
    cases = {"swarm": (swarm, size), "steady": (steady, size), "garden": (scenes["garden"], size),
             "swarm-v1": (swarm, size + ["--preset", "v1"]),
             "garden-v1": (scenes["garden"], size + ["--preset", "v1"])}
    if REAL.is_file():
        cases["traffic"] = (REAL.resolve(), ["--preset", "slow_large"])
    else:
        print(f"note: {REAL} not found, the real recording is skipped", flush=True)
    for name, opts in VARIANTS.items():
        cases[f"variants-{name}"] = (head, size + opts)
    return cases


def run_cases(repo: Path, out: Path, cases: dict[str, tuple[Path, list[str]]]) -> None:
    """Run every case with the checkout ``repo``; write its outputs under ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    manifest = {name: {"input": str(f), "sha256": sha256(f), "options": opts}
                for name, (f, opts) in cases.items()}
    (out / "inputs.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    env = dict(os.environ, PYTHONPATH=str(repo))
    for name, (f, opts) in cases.items():
        for mode, flag in (("classifier", []), ("rule", ["--no-classifier"])):
            stem = out / f"{name}.{mode}"
            summary = stem.with_suffix(".summary.raw.json")
            cmd = [sys.executable, "-m", "aemot_core.cli", "track", str(f), "-o",
                   str(stem) + ".tracks.csv", "--lifecycle", str(stem) + ".lifecycle.csv",
                   "--summary-json", str(summary), "--no-progress", *flag, *opts]
            t0 = time.perf_counter()
            r = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True)
            if r.returncode != 0:
                sys.exit(f"{name} ({mode}) failed in {repo}:\n{' '.join(cmd)}\n{r.stderr}")
            data = json.loads(summary.read_text())
            summary.unlink()
            data = {k: v for k, v in data.items() if not _volatile(k)}
            text = json.dumps(data, indent=1, sort_keys=True) + "\n"
            Path(str(stem) + ".summary.json").write_text(text)
            print(f"  {name:32s} {mode:10s} {time.perf_counter() - t0:6.1f} s  "
                  f"{data['rows']:>9,} rows, created {data['created']}", flush=True)


def compare(ref: Path, new: Path) -> list[str]:
    """Names of the files that differ (or are missing) between ``ref`` and ``new`` (by ``cmp``)."""
    names = sorted({p.name for p in ref.iterdir()} | {p.name for p in new.iterdir()})
    bad = []
    for name in names:
        a, b = ref / name, new / name
        if not (a.is_file() and b.is_file()):
            bad.append(f"{name}: only in {'the reference' if a.is_file() else 'the new run'}")
            continue
        r = subprocess.run(["cmp", str(a), str(b)], capture_output=True, text=True)
        if r.returncode != 0:
            bad.append(f"{name}: {r.stdout.strip() or r.stderr.strip()}")
    return bad


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("ref_dir", type=Path, help="reference outputs (written with --make)")
    ap.add_argument("--make", action="store_true", help="write the outputs of --repo into REF_DIR")
    ap.add_argument("--repo", type=Path, default=REPO, help="checkout to run [default: this one]")
    ap.add_argument("--out", type=Path, help="where the compared run writes [default: a temp dir]")
    ap.add_argument("--inputs", type=Path, default=Path(tempfile.gettempdir()) / "aemot-identical",
                    help="input cache shared by both runs [default: %(default)s]")
    ap.add_argument("--quick", action="store_true",
                    help="shorter scenes (swarm 1.5 s, steady 1 s); use it for both runs")
    args = ap.parse_args()
    repo = args.repo.resolve()
    if not (repo / "aemot_core" / "__init__.py").is_file():
        sys.exit(f"--repo {repo}: not an aemot checkout (no aemot_core/__init__.py)")
    cases = make_inputs(args.inputs, args.quick)
    if args.make:
        print(f"reference outputs of {repo} -> {args.ref_dir}", flush=True)
        run_cases(repo, args.ref_dir, cases)
        return
    if not (args.ref_dir / "inputs.json").is_file():
        sys.exit(f"{args.ref_dir}: no reference outputs (inputs.json missing); make them with "
                 f"--make --repo <reference checkout>")
    new = args.out or Path(tempfile.mkdtemp(prefix="aemot-identical-"))
    print(f"outputs of {repo} -> {new}", flush=True)
    run_cases(repo, new, cases)
    bad = compare(args.ref_dir, new)
    n = len(list(new.iterdir()))
    if bad:
        print(f"DIFFERENT: {len(bad)} of {n} files differ from {args.ref_dir}:")
        for line in bad:
            print("  " + line)
        sys.exit(1)
    print(f"IDENTICAL: all {n} files match {args.ref_dir} byte for byte (cmp)")


if __name__ == "__main__":
    main()
