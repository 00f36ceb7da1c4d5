"""Tracking-quality baseline on the simulator presets, per candidate-validation variant.

Usage::

    python benchmarks/quality.py                       # swarm, sparse, dense, clutter; 3 s each
    python benchmarks/quality.py --presets diverse     # stars, fast_blob, traffic, sparks, people, garden
    python benchmarks/quality.py --presets all --out build/quality-all
    python benchmarks/quality.py --presets random-1,random-2   # scenes of `aemot simulate random`
    python benchmarks/quality.py --presets sparse,dense --duration-s 1 --variants rule-ref,rule
    python benchmarks/quality.py --cache build/quality --out benchmarks/results

``--presets`` takes preset names, the groups of :data:`GROUPS`, ``random-N`` (the random
scene of seed N) and ``NAME@N`` (preset NAME at seed N, e.g. ``swarm@21``, a seed no training or
threshold choice used). Each scene lasts its preset's duration unless ``--duration-s`` is given (the
original four are 3 s; ``fast_blob`` and ``sparks`` 1 s: they make 5-10 M events per second).

For every preset: simulate it with the fixed seed of :data:`SEEDS` (seeds 9001-9007 are
reserved for classifier training, see ``aemot_core/classifier/build_default.py``) into the cache
(reused when the generator version and the parameters match); run the tracker offline
(``bees`` configuration, :func:`aemot_core.runner.run_offline`, verdicts answered every
``VERDICT_DELAY_EVENTS`` events, as ``aemot track``) in each validation variant of
:data:`VARIANTS` (everything else at the defaults):

``rule-ref``
    ``validation.mode=rule``, ``rule_promotion=immediate``: the paper's / reference's
    without-classifier rule (promote as soon as the size/certainty rule holds);
``rule``
    ``validation.mode=rule`` with the defaults (``rule_promotion=buffered``: one rule verdict
    every ``rule_verdict_events`` events into the verdict FIFO);
``classifier``
    ``validation.mode=classifier``, the default model shipped in ``aemot_core/classifier``
    with its own threshold;
``classifier+rule``
    as ``classifier`` with ``validation.classifier_and_rule=true`` (a verdict is positive only
    when the classifier says so and the rule holds).

Each run is scored with :func:`aemot_core.evaluate.evaluate` (5 ms samples, Hungarian, gate
max(10 px, 2 a)).

Writes ``quality.md`` (the table for the README) and ``quality.json`` (everything) to
``--out`` (rewritten after every run, so an interrupted run keeps what it measured), and prints
the table. The tracker runs single-threaded; the throughput column is the tracker's own, with
the classifier calls in the classifier variants (simulation, writing tracks.csv and evaluation
excluded; ``wall_s`` / ``csv_write_s`` in the JSON) and depends on the machine's load.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from aemot_core.config import VERDICT_DELAY_EVENTS
from aemot_core.evaluate import EvalSettings, evaluate, load_tracks
from aemot_core.outputs import TrackCsvWriter
from aemot_core.sim import GENERATOR_VERSION, preset_spec, read_scene, simulate, write_scene

log = logging.getLogger("quality")

SEEDS = {"swarm": 11, "sparse": 12, "dense": 13, "clutter": 14, "stars": 15, "fast_blob": 16,
         "traffic": 17, "sparks": 18, "people": 19, "garden": 20}
#: Preset groups for ``--presets``; the default run stays the short original four.
GROUPS = {"default": ("swarm", "sparse", "dense", "clutter"),
          "diverse": ("stars", "fast_blob", "traffic", "sparks", "people", "garden")}
GROUPS["all"] = GROUPS["default"] + GROUPS["diverse"]
_RANDOM_PREFIX = "random-"
#: ``NAME@N``: preset NAME simulated with seed N instead of its :data:`SEEDS` one.
_SEED_SEP = "@"
CHUNK_EVENTS = 1_000_000
#: ``--model``: the classifier of the classifier variants (None = the shipped default).
MODEL: Path | None = None

#: Validation variants: name -> (validation overrides, uses the classifier).
VARIANTS: dict[str, tuple[dict, bool]] = {
    "rule-ref": ({"mode": "rule", "rule_promotion": "immediate"}, False),
    "rule": ({"mode": "rule"}, False),
    "classifier": ({"mode": "classifier"}, True),
    "classifier+rule": ({"mode": "classifier", "classifier_and_rule": True}, True),
}


def seed_of(preset: str) -> int:
    """The scene seed of a preset (``random-N``: N; ``NAME@N``: N)."""
    if preset.startswith(_RANDOM_PREFIX):
        return int(preset[len(_RANDOM_PREFIX):])
    if _SEED_SEP in preset:
        return int(preset.split(_SEED_SEP, 1)[1])
    return SEEDS[preset]


def spec_of(preset: str, duration_s: float | None):
    """The scene specification of a table entry (``--duration-s`` None = the preset's own)."""
    overrides = {} if duration_s is None else {"duration_s": duration_s}
    if preset.startswith(_RANDOM_PREFIX):
        return preset_spec("random", overrides, seed=seed_of(preset))
    return preset_spec(preset.split(_SEED_SEP, 1)[0], overrides)


def expand_presets(text: str) -> list[str]:
    """Comma-separated names, groups and random-N entries -> preset list (errors listed)."""
    out: list[str] = []
    bad = []
    for item in (p.strip() for p in text.split(",") if p.strip()):
        if item in GROUPS:
            out.extend(GROUPS[item])
        elif item in SEEDS:
            out.append(item)
        elif item.startswith(_RANDOM_PREFIX) and item[len(_RANDOM_PREFIX):].isdigit():
            out.append(item)
        elif (_SEED_SEP in item and item.split(_SEED_SEP, 1)[0] in SEEDS
              and item.split(_SEED_SEP, 1)[1].isdigit()):
            out.append(item)
        else:
            bad.append(item)
    if bad:
        raise SystemExit(f"unknown preset(s) {bad}: choose from {sorted(SEEDS)}, the groups "
                         f"{sorted(GROUPS)}, random-N or NAME@SEED")
    return list(dict.fromkeys(out))


def scene_for(preset: str, duration_s: float | None, cache: Path) -> Path:
    """Simulate (or reuse) the scene of ``preset``; return its directory."""
    spec = spec_of(preset, duration_s)
    seed = seed_of(preset)
    d = cache / "scenes" / f"{preset}_s{seed}_{spec.duration_s:g}s"
    meta_p = d / "meta.json"
    if meta_p.is_file():
        meta = json.loads(meta_p.read_text())
        if (meta.get("generator") == GENERATOR_VERSION
                and meta.get("parameters") == spec.model_dump(mode="json")
                and meta.get("seed") == seed):
            return d
    t0 = time.perf_counter()
    scene = simulate(spec, seed=seed)
    write_scene(scene, d)
    log.info("simulated %s in %.1f s", d.name, time.perf_counter() - t0)
    return d


def run_tracker(scene_dir: Path, variant: str, out_csv: Path, sets: tuple[str, ...] = ()
                ) -> dict:
    """Track a scene in validation variant ``variant`` (after the ``--set`` pairs ``sets``);
    write tracks.csv; return run facts."""
    from aemot_core.config import build_config, deep_merge, load_config, parse_set
    from aemot_core.runner import run_offline
    from aemot_core.tracker import Tracker

    scene = read_scene(scene_dir, mmap=True)
    vov, uses_classifier = VARIANTS[variant]
    classify = None
    overrides: dict = {"validation": dict(vov)}
    model = None
    if uses_classifier:
        from aemot_core.classifier.model import classifier_and_config

        # as `aemot track`: the model fits the patch frame, lends its threshold and its
        # recommended evidence thresholds
        clf, cfg = classifier_and_config(MODEL, lambda thr, mv: load_config(
            None, preset="bees", defaults={"validation": mv} if mv else None,
            overrides=deep_merge(parse_set(sets), {"validation": {
                **overrides["validation"], **({"threshold": thr} if thr is not None else {})}})))
        classify = clf.predict
        overrides["validation"] = {**(clf.validation_defaults()), **overrides["validation"],
                                   "threshold": float(clf.threshold)}
        model = str(MODEL) if MODEL is not None else clf.path.name
    else:
        cfg = build_config(None, "bees", sets, overrides)
    tracker = Tracker(cfg, scene.width, scene.height)
    ev = scene.events
    chunks = (np.asarray(ev[i:i + CHUNK_EVENTS]) for i in range(0, ev.shape[0], CHUNK_EVENTS))
    sink_s = 0.0
    t0 = time.perf_counter()
    with TrackCsvWriter(out_csv) as w:
        def on_updates(upd):
            nonlocal sink_s
            if upd.samples.shape[0]:
                ts = time.perf_counter()
                w.write(upd.samples)
                sink_s += time.perf_counter() - ts
        run_offline(tracker, chunks, classify=classify, verdict_delay_events=VERDICT_DELAY_EVENTS,
                    on_updates=on_updates)
    wall = time.perf_counter() - t0
    own = wall - sink_s   # tracker + classifier, without writing tracks.csv
    st = tracker.stats
    return {"mode": variant, "variant": variant, "validation": overrides["validation"],
            "model": model, "wall_s": round(wall, 2), "csv_write_s": round(sink_s, 2),
            "tracker_me_per_s": round(ev.shape[0] / own / 1e6, 4) if own > 0 else None,
            "created": st.get("created"), "promoted": st.get("promoted"),
            "deleted": st.get("deleted")}


def warm_up(scene_dir: Path) -> None:
    """Load the compiled kernels once (numba cache) so the first timed run does not pay it."""
    from aemot_core.config import load_config
    from aemot_core.runner import run_offline
    from aemot_core.tracker import Tracker

    scene = read_scene(scene_dir, mmap=True)
    tracker = Tracker(load_config(None, preset="bees"), scene.width, scene.height)
    run_offline(tracker, [np.asarray(scene.events[:20_000])],
                classify=lambda p: np.ones(p.shape[0], np.float32), verdict_delay_events=1000)


def _cell(v: dict, fmt: str) -> str:
    if v.get("mean") is None:
        return "–"
    return f"{format(v['mean'], fmt)} (±{format(v['std'], fmt)})"


def _num(v, fmt: str) -> str:
    return "–" if v is None else format(v, fmt)


def markdown(rows: list[dict], header: str) -> str:
    lines = [header, "",
             ("| scene | validation | labelled | true tracks | false tracks | precision | recall "
              "| MOTA | IDF1 | ID sw | HOTA | latency median (ms) | tracker (+ classifier) Me/s |"),
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        p, m, h, lat = r["eval"]["paper"], r["eval"]["mot"], r["eval"]["hota"], r["eval"]["latency"]
        labelled = p["labelled"]["mean"] or 0.0
        lines.append(
            f"| {r['preset']} | {r['run']['mode']} | {labelled:.1f} | "
            f"{_cell(p['true_tracks'], '.2f')} | {_cell(p['false_tracks'], '.2f')} | "
            f"{_cell(p['precision'], '.2f')} | {_cell(p['recall'], '.2f')} | "
            f"{_num(m.get('mota') if labelled else None, '.3f')} | "
            f"{_num(m.get('idf1') if labelled else None, '.3f')} | "
            f"{m.get('num_switches', '–') if labelled else '–'} | "
            f"{_num(h.get('hota') if labelled else None, '.3f')} | "
            f"{_num(lat.get('median_ms'), '.1f')} | {_num(r['run']['tracker_me_per_s'], '.3f')} |")
    return "\n".join(lines) + "\n"


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO,
                              capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        return "?"


def write_results(out: Path, rows: list[dict], scenes: dict, presets: list[str],
                  variants: list[str], duration_s: float | None) -> str:
    """Write quality.md / quality.json for the rows measured so far; return the markdown."""
    splits = "; ".join(
        f"{p}: {m['event_rate_split']['total_me_per_s']:.2f} Me/s (objects "
        f"{m['event_rate_split']['object_fraction']:.0%}, foliage "
        f"{m['event_rate_split']['foliage_fraction']:.0%}), "
        f"{m['visible_objects']['mean']:.0f} objects visible"
        + (f", sensor {m['parameters']['sensor']['profile']}"
           if m["parameters"]["sensor"].get("profile", "generic") != "generic" else "")
        for p, m in scenes.items())
    durations = sorted({m["duration_s"] for m in scenes.values()})
    dur_text = (f"{durations[0]:g} s each" if len(durations) == 1 else
                "durations " + ", ".join(f"{p} {m['duration_s']:g} s" for p, m in scenes.items()))
    regen = "" if tuple(presets) == GROUPS["default"] else f" --presets {','.join(presets)}"
    if duration_s is not None:
        regen += f" --duration-s {duration_s:g}"
    header = (
        f"Tracking quality on simulated scenes ({dur_text}, seeds "
        f"{', '.join(f'{p} {seed_of(p)}' for p in presets)}; {GENERATOR_VERSION}; commit "
        f"{_commit()}). Tracker: `bees` configuration (defaults), `run_offline`, verdicts "
        f"every {VERDICT_DELAY_EVENTS} events. Validation variants: `rule-ref` = `validation.mode=rule`, "
        f"`rule_promotion=immediate` (the paper's without-classifier rule); `rule` = "
        f"`mode=rule`, defaults (`rule_promotion=buffered`); `classifier` = the default model, "
        f"its threshold; `classifier+rule` = `classifier_and_rule=true`. "
        f"Metric: `aemot eval` — every 5 ms, valid tracks vs labelled objects (visible, ≥ 1 "
        f"labelled event in the last 5 ms), Hungarian on centre distance with gate "
        f"max(10 px, 2a); mean (±std) over samples as in the paper's Table I. Scenes: "
        f"{splits}. Regenerate with `python benchmarks/quality.py{regen}`.")
    md = markdown(rows, header)
    (out / "quality.md").write_text(md, encoding="utf-8")
    (out / "quality.json").write_text(json.dumps(
        {"header": header, "variants": {v: VARIANTS[v][0] for v in variants},
         "rows": rows, "scenes": scenes}, indent=2) + "\n", encoding="utf-8")
    return md


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="default",
                    help=f"Comma-separated presets, groups ({', '.join(GROUPS)}) or random-N.")
    ap.add_argument("--variants", "--modes", dest="variants", default=",".join(VARIANTS),
                    help=f"Comma-separated validation variants, of {', '.join(VARIANTS)}.")
    ap.add_argument("--duration-s", type=float, default=None,
                    help="Scene length (default: each preset's own, 3 s for the original four).")
    ap.add_argument("--model", type=Path, default=None,
                    help="ONNX model of the classifier variants (default: the shipped one).")
    ap.add_argument("--cache", type=Path, default=REPO / "build" / "quality")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="Tracker override before the variant's (repeatable), e.g. --set "
                    "detector.tile_min_gap_ms=0.")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    global MODEL
    MODEL = a.model
    presets = expand_presets(a.presets)
    variants = [v for v in a.variants.split(",") if v]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variant(s) {unknown}; choose from {list(VARIANTS)}")
    if any(VARIANTS[v][1] for v in variants):
        try:
            import aemot_core.classifier  # noqa: F401
        except ImportError:
            log.warning("aemot_core.classifier not importable: skipping the classifier variants")
            variants = [v for v in variants if not VARIANTS[v][1]]
    a.out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    scenes: dict = {}
    md = ""
    for preset in presets:
        d = scene_for(preset, a.duration_s, a.cache)
        scenes[preset] = json.loads((d / "meta.json").read_text())
        if not rows:
            warm_up(d)
        for variant in variants:
            csv = a.cache / "tracks" / f"{d.name}_{variant}.csv"
            csv.parent.mkdir(parents=True, exist_ok=True)
            log.info("tracking %s (%s)", d.name, variant)
            run = run_tracker(d, variant, csv, tuple(a.sets))
            res = evaluate(read_scene(d, mmap=True), load_tracks(csv), EvalSettings())
            log.info("%s %s: precision %s recall %s (%.1f s tracking)", preset, variant,
                     res["paper"]["precision"]["mean"], res["paper"]["recall"]["mean"],
                     run["wall_s"])
            rows.append({"preset": preset, "scene": d.name, "run": run, "eval": res})
            md = write_results(a.out, rows, scenes, presets, variants, a.duration_s)
    sys.stdout.write(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
