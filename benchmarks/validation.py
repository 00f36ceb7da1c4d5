"""Whole-track false-promotion rate of the evidence test with a classifier model.

Usage::

    python benchmarks/validation.py                    # the shipped model, every scene group
    python benchmarks/validation.py --groups heldout --model build/m.onnx
    python benchmarks/validation.py --groups threshold --promote 5,7.5,10,15

For each scene (groups below) the tracker (default configuration, the model's threshold and
recommended ``evidence_reject``) runs twice with the model's verdicts:

* with promotion switched off (:func:`aemot_core.classifier.evidence.record_verdicts`), and
  the evidence test is replayed on every track's verdict sequence for each A of ``--promote``
  (default: the model's ``evidence_promote``);
* a *direct* run at the model's own A: promoted tracks become valid, so the neighbours feel it;
  its verdict sequences replayed at that A are exactly what the tracker decided.

A track is clutter when at least half of the events it absorbed up to a verdict are
background; the false-promotion rate ``alpha`` = clutter tracks promoted while clutter /
tracks that were clutter at their first verdict (verdicts of one track are correlated: this is
the rate per whole track, not per patch). Object tracks: the share promoted, the share deleted
by the test before promotion, and the median time from creation to promotion.

Groups: ``threshold`` = the scenes the shipped ``evidence_promote`` was chosen on
(``build_default.THRESHOLD_SCENES``, seeds 9101-9199, and the second half of the real noise
recording); ``heldout`` = scenes never used for training or thresholds: the presets at the
seeds of ``benchmarks/quality.py`` (11-20), swarm and clutter at seeds 21 and 22, random scenes
201-210 and the report split's real negative ``ncars-sample`` (scored only).

Writes ``validation.md`` and ``validation.json`` to ``--out`` (default
``benchmarks/results``).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from aemot_core.classifier import build_default as bd  # noqa: E402
from aemot_core.classifier.evidence import (  # noqa: E402
    TrackSequences,
    false_promotion_curve,
    record_verdicts,
)

log = logging.getLogger("validation")

QUALITY_SEEDS = {"swarm": 11, "sparse": 12, "dense": 13, "clutter": 14, "stars": 15,
                 "traffic": 17, "people": 19, "garden": 20}
HELDOUT: tuple[tuple[str, int, float], ...] = (
    tuple((p, s, 1.5 if p in ("swarm", "clutter", "garden") else 3.0)
          for p, s in QUALITY_SEEDS.items())
    + (("swarm", 21, 1.5), ("clutter", 22, 1.5))
    + tuple(("random", s, 1.0) for s in range(201, 211))
)


def sources(group: str, work: Path) -> list[tuple[str, object]]:
    """(label, loader) of a group's scenes."""
    from aemot_core.classifier.collect import load_labelled_scene, load_real_scene

    if group == "threshold":
        out = [(f"{p}:{s}:{d:g}", lambda p=p, s=s, d=d: load_labelled_scene(
            bd.scene_dir(work, p, s, d))) for p, s, d in bd.THRESHOLD_SCENES]
        out.append(("real:noise-dvxplorer-static:tail", lambda: bd.real_scene(
            "noise-dvxplorer-static", bd.REAL_TRAINING["noise-dvxplorer-static"], "tail")))
        return out
    out = [(f"{p}:{s}:{d:g}", lambda p=p, s=s, d=d: load_labelled_scene(
        bd.scene_dir(work, p, s, d))) for p, s, d in HELDOUT]
    name = "ncars-sample"
    out.append((f"real:{name}", lambda: load_real_scene(REPO / "benchmarks" / "real" / name,
                                                        bd.real_data_dir() / name / "events.npy")))
    return out


def measure(group: str, work: Path, model: Path | None, promotes: list[float] | None) -> dict:
    from aemot_core.classifier.model import PatchClassifier

    cfg0 = bd.tracker_config()
    clf = PatchClassifier(model, patch_frame=cfg0.validation.patch_frame)
    rec = clf.validation_defaults()
    cfg = cfg0.with_overrides({"validation": {**rec, "threshold": float(clf.threshold)}})
    a_model = float(cfg.validation.evidence_promote)
    grid = sorted(set((promotes or []) + [a_model]))
    thr, clip = float(clf.threshold), float(cfg.validation.evidence_clip)
    reject = float(cfg.validation.evidence_reject)
    rows, never_all, direct_all = [], [], []
    for i, (label, load) in enumerate(sources(group, work)):
        sc = load()
        t0 = time.process_time()
        v0, st0 = record_verdicts(sc, clf.predict, cfg, scene_index=i, max_events=bd.MAX_EVENTS)
        v1, st1 = record_verdicts(sc, clf.predict, cfg, scene_index=i, max_events=bd.MAX_EVENTS,
                                  promote=None)
        never_all.append(v0)
        direct_all.append(v1)
        r0 = false_promotion_curve(TrackSequences.from_verdicts(v0), [a_model], reject, thr,
                                   clip)[0]
        r1 = false_promotion_curve(TrackSequences.from_verdicts(v1), [a_model], reject, thr,
                                   clip)[0]
        rows.append({"scene": label, "events": st0["events"], "created_never": st0["created"],
                     "created_direct": st1["created"], "promoted_direct": st1["promoted"],
                     "replay": _short(r0), "direct": _short(r1),
                     "cpu_s": round(time.process_time() - t0, 1)})
        log.info("%s: replay alpha %s, direct alpha %s", label, r0["alpha"], r1["alpha"])
    never = TrackSequences.from_verdicts(np.concatenate(never_all))
    direct = TrackSequences.from_verdicts(np.concatenate(direct_all))
    return {
        "group": group, "model": str(clf.path), "threshold": thr, "evidence_clip": clip,
        "evidence_reject": reject, "evidence_promote": a_model,
        "curve": false_promotion_curve(never, grid, reject, thr, clip),
        "direct": false_promotion_curve(direct, [a_model], reject, thr, clip)[0],
        "scenes": rows,
    }


def _short(r: dict) -> dict:
    return {k: r[k] for k in ("clutter_tracks", "false_promotions", "alpha", "object_tracks",
                              "object_promoted", "object_rejected", "ms_to_promote_median")}


def _f(v, fmt):
    return "-" if v is None or (isinstance(v, float) and np.isnan(v)) else format(v, fmt)


def markdown(results: list[dict], cmd: str) -> str:
    load = os.getloadavg()
    out = [f"Whole-track false promotions of the evidence test (`{cmd}`; load "
           f"{load[0]:.1f} {load[1]:.1f} {load[2]:.1f}). alpha = clutter tracks promoted while "
           f"clutter / clutter tracks; replay = verdict sequences of a run with promotion off, "
           f"tested at each A; direct = a run at the model's A.", ""]
    for res in results:
        out += [f"**{res['group']}** (model {Path(res['model']).name}, threshold "
                f"{res['threshold']:g}, clip {res['evidence_clip']:g}, B = "
                f"{res['evidence_reject']:g}, model's A = {res['evidence_promote']:g})", "",
                "| A | run | clutter tracks | false promotions | alpha | object tracks | "
                "promoted | deleted before promotion | median ms to promotion |",
                "|---|---|---|---|---|---|---|---|---|"]
        for r in res["curve"] + [dict(res["direct"], run="direct")]:
            out.append(f"| {r['evidence_promote']:g} | {r.get('run', 'replay')} | "
                       f"{r['clutter_tracks']} | {r['false_promotions']} | "
                       f"{_f(r['alpha'], '.4f')} | {r['object_tracks']} | "
                       f"{_f(r['object_promoted'], '.3f')} | {_f(r['object_rejected'], '.3f')} | "
                       f"{_f(r['ms_to_promote_median'], '.1f')} |")
        out += ["", "| scene | clutter tracks | alpha replay | alpha direct | object tracks | "
                    "promoted (direct) | ms (direct) |", "|---|---|---|---|---|---|---|"]
        for s in res["scenes"]:
            out.append(f"| {s['scene']} | {s['replay']['clutter_tracks']} | "
                       f"{_f(s['replay']['alpha'], '.4f')} | {_f(s['direct']['alpha'], '.4f')} | "
                       f"{s['direct']['object_tracks']} | "
                       f"{_f(s['direct']['object_promoted'], '.3f')} | "
                       f"{_f(s['direct']['ms_to_promote_median'], '.1f')} |")
        out.append("")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=None, help="ONNX model [default: shipped]")
    ap.add_argument("--groups", default="threshold,heldout",
                    help="comma-separated: threshold, heldout")
    ap.add_argument("--promote", default="", help="extra A values for the replay, e.g. 5,10")
    ap.add_argument("--work", type=Path, default=REPO / "build" / "default_classifier",
                    help="scene cache (shared with build_default)")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    groups = [g for g in a.groups.split(",") if g]
    bad = [g for g in groups if g not in ("threshold", "heldout")]
    if bad:
        ap.error(f"unknown group(s) {bad}")
    promotes = [float(x) for x in a.promote.split(",") if x]
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        results = [measure(g, a.work, a.model, promotes) for g in groups]
    cmd = " ".join(["python benchmarks/validation.py", *sys.argv[1:]] if argv is None
                   else ["python benchmarks/validation.py", *argv])
    md = markdown(results, cmd)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "validation.md").write_text(md, encoding="utf-8")
    (a.out / "validation.json").write_text(json.dumps({"command": cmd, "results": results},
                                                      indent=1) + "\n", encoding="utf-8")
    sys.stdout.write(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
