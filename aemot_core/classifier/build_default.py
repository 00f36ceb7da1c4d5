"""Rebuild the default classifier model shipped in ``aemot_core/classifier/models/``.

Usage::

    SOURCE_DATE_EPOCH=1765584000 python -m aemot_core.classifier.build_default \\
        [--work DIR] [--out MODEL] [--real-data DIR]

Steps (all seeded; the result depends only on the code versions and the shared recordings):

1. simulate the training scenes of :data:`TRAINING_SCENES` (``aemot simulate`` presets and
   ``random`` scenes; seeds 9001-9099 are reserved for classifier training) into
   ``DIR/scenes/``, reusing scenes already there;
2. run the tracker (default configuration, track-frame patches = patch version 2, oracle
   verdicts) on each, and on the *tune* split of the real recordings with ground truth
   (:data:`REAL_TRAINING`, events labelled by ``benchmarks/real/<recording>``; the report split
   is never used), and collect the labelled patches into ``DIR/default_patches.npz``
   (``aemot patches``; requests of a track thinned after its 16th);
3. train with the default :class:`~aemot_core.classifier.train.TrainSettings` (seed 0, one
   thread, class-balanced Platt calibration on the validation split, threshold 0.5 =
   neutral);
4. measure the false-promotion rate of whole clutter tracks of the evidence test on the
   threshold scenes of :data:`THRESHOLD_SCENES` (seeds 9101-9199, reserved for this; plus the
   second half of the real noise recording, whose first half is training data) and store the
   smallest ``evidence_promote`` whose rate is at most :data:`TARGET_ALPHA` (Wald's
   ``log(1/alpha)`` for independent verdicts is recorded beside it) and ``evidence_reject`` in
   the model's metadata (:mod:`aemot_core.classifier.evidence`);
5. write ``MODEL`` (default: the packaged ``default.onnx``) and its card ``MODEL.json``.

Steps 1-3 are the same as ``aemot simulate`` for each scene, then ``aemot patches SCENES...
--thin-after 16 -o default_patches.npz`` (and ``aemot patches EVENTS --gt GT_DIR`` per real
recording) and ``aemot train-classifier default_patches.npz -o default.onnx``.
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

from aemot_core.classifier.model import default_model_path

logger = logging.getLogger(__name__)

#: (simulator preset, seed, duration in s) of the training scenes; ``random`` draws its scene
#: from the seed, ``random:CLASS`` draws it with that object class
#: (:func:`aemot_core.sim.random_scene.random_spec`). Evaluation must use other seeds:
#: 9001-9099 are reserved for classifier training.
TRAINING_SCENES: tuple[tuple[str, int, float], ...] = (
    ("swarm", 9001, 1.0),
    ("swarm", 9002, 1.0),
    ("sparse", 9003, 3.0),
    ("dense", 9004, 1.0),
    ("clutter", 9005, 2.0),
    ("stars", 9006, 3.0),
    ("fast_blob", 9007, 0.3),
    ("traffic", 9008, 3.0),
    ("traffic", 9009, 3.0),
    ("sparks", 9010, 0.3),
    ("people", 9011, 3.0),
    ("people", 9012, 3.0),
    ("garden", 9013, 1.5),
    ("traffic", 9014, 3.0),
    ("traffic", 9015, 3.0),
    ("people", 9016, 3.0),
    ("people", 9017, 3.0),
    ("clutter", 9018, 1.0),
    ("garden", 9019, 1.0),
) + tuple(("random", s, 1.0) for s in range(9020, 9060)) \
  + tuple(("random:car", s, 2.0) for s in range(9060, 9072)) \
  + tuple(("random:person", s, 2.0) for s in range(9072, 9084)) \
  + tuple(("random:hollow", s, 1.0) for s in range(9084, 9090))

#: Seeds reserved for choosing the evidence thresholds (never trained on).
THRESHOLD_SCENES: tuple[tuple[str, int, float], ...] = (
    ("clutter", 9101, 3.0),
    ("garden", 9102, 2.0),
    ("people", 9103, 3.0),
    ("swarm", 9104, 1.5),
    ("traffic", 9105, 3.0),
    ("stars", 9106, 3.0),
) + tuple(("random", s, 1.0) for s in range(9110, 9130))

#: Events of one scene used at most (a random scene can make millions per second).
MAX_EVENTS = 1_500_000

#: Real recordings of the tune split used for training (benchmarks/real/README.md: the report
#: split - dvxplorer-person-1, pedestrians-gen41-evt3-tiny, ncars-sample - is never used):
#: recording -> share of its duration used for training, from the start (the rest of the noise
#: recording measures false promotions).
REAL_TRAINING: dict[str, float] = {
    "traffic-davis346-aedat4": 1.0,
    "walking-evt3-rosbag": 1.0,
    "sparklers-gen3-evt2": 1.0,
    "noise-dvxplorer-static": 0.5,
}

#: Thinning of the collected requests: every request up to a track's 16th, then every 8th.
THIN_AFTER = 16
#: Weight of a real recording's patch relative to a simulated one (within its class): the
#: real patches are few (about 1 % of the dataset) and what the model must get right.
REAL_WEIGHT = 4.0

#: Collection rounds: (dataset tag, verdict source of collect_patches).
ROUNDS = (("oracle", "oracle"), ("none", "none"))


def _settings():
    from aemot_core.classifier.train import TrainSettings

    # l2 1e-3 and sensor-like perturbations of half the patches: measured on the threshold
    # scenes against the defaults (l2 1e-4, none): fewer false promotions, lower validation loss
    return TrainSettings(l2=1e-3, sensor_noise=0.5)


#: Training settings of the shipped model (seed 0, one thread, calibrated, threshold 0.5).
TRAIN_SETTINGS = _settings()

#: Target false-promotion rate of a clutter track (per track that gets a verdict). 1e-3 is not
#: reached by A <= 20 (0.0031 at A = 20 on the threshold scenes): one clutter track's verdicts
#: are correlated, so its evidence does not grow like Wald's independent sum and the rate falls
#: slowly with A. 0.0065 (A = 10 for the shipped model) was chosen between 0.005 (A = 13) and
#: 0.0076 (A = 7.5) on benchmarks/quality.py (swarm, sparse, dense, clutter at seeds 11-14)
#: and the real tune split: 0.005 delays promotion past the swarm's 50 ms latency floor and
#: costs recall (sparse, dense, walking), 0.0076 costs swarm precision (0.949).
TARGET_ALPHA = 6.5e-3
#: Grid of evidence_promote values measured.
PROMOTE_GRID = tuple(np.round(np.arange(2.5, 20.01, 0.5), 2))

REPO = Path(__file__).resolve().parents[2]


def real_data_dir() -> Path:
    """The shared real recordings (``AEMOT_REAL_DATA``, else ``<repo>/../shared/data/real``)."""
    return Path(os.environ.get("AEMOT_REAL_DATA", REPO.parent / "shared" / "data" / "real"))


def _spec(preset: str, seed: int, duration_s: float):
    from aemot_core.sim import preset_spec
    from aemot_core.sim.random_scene import random_spec

    if preset.startswith("random:"):
        return random_spec(seed, {"duration_s": duration_s}, object_class=preset.split(":")[1])
    if preset == "random":
        return preset_spec("random", {"duration_s": duration_s}, seed=seed)
    return preset_spec(preset, {"duration_s": duration_s})


def scene_dir(work: Path, preset: str, seed: int, duration_s: float) -> Path:
    """Simulate (or reuse) one scene under ``work/scenes``; return its folder."""
    from aemot_core.sim import GENERATOR_VERSION, simulate, write_scene

    d = work / "scenes" / f"{preset.replace(':', '-')}_s{seed}_{duration_s:g}s"
    meta_p = d / "meta.json"
    if meta_p.is_file():
        meta = json.loads(meta_p.read_text())
        if meta.get("generator") == GENERATOR_VERSION and meta.get("seed") == seed:
            return d
    logger.info("simulating %s seed %d (%.1f s)", preset, seed, duration_s)
    write_scene(simulate(_spec(preset, seed, duration_s), seed=seed), d)
    return d


def real_scene(name: str, share: float, part: str = "head"):
    """A tune-split real recording as a labelled scene, cut to its first ``share`` (``head``)
    or the rest (``tail``) of its duration."""
    from dataclasses import replace

    from aemot_core.classifier.collect import load_real_scene

    sc = load_real_scene(REPO / "benchmarks" / "real" / name, real_data_dir() / name / "events.npy")
    if share >= 1.0 and part == "head":
        return sc
    t = sc.events["t"]
    cut = int(np.searchsorted(t, t[0] + share * (t[-1] - t[0])))
    sl = slice(0, cut) if part == "head" else slice(cut, None)
    info = dict(sc.info, part=f"{part} {share:g}", n_events=int(t[sl].shape[0]))
    return replace(sc, events=sc.events[sl], labels=sc.labels[sl], info=info,
                   name=f"{sc.name}:{part}")


def tracker_config():
    """The configuration patches are collected and thresholds measured with: the defaults,
    with track-frame patches (patch version 2)."""
    from aemot_core.config import load_config

    return load_config(None, preset="default",
                       overrides={"validation": {"patch_frame": "track"}})


def collect(work: Path, tag: str, verdicts: str = "oracle", classifier=None) -> tuple:
    """Steps 1-2 (one round): the dataset of all training sources, saved to
    ``work/patches_{tag}.npz``, with the verdict source ``verdicts`` of
    :func:`~aemot_core.classifier.collect.collect_patches` (``"model"`` with ``classifier``).
    """
    from aemot_core.classifier.collect import collect_patches, load_labelled_scene
    from aemot_core.classifier.dataset import PatchDataset, save_dataset

    cfg = tracker_config()
    parts, summary = [], []
    sources = [(f"{p}:{s}:{d:g}", lambda p=p, s=s, d=d: load_labelled_scene(
        scene_dir(work, p, s, d))) for p, s, d in TRAINING_SCENES]
    sources += [(f"real:{name}:{share:g}", lambda name=name, share=share: real_scene(name, share))
                for name, share in REAL_TRAINING.items()]
    for label, load in sources:
        t0 = time.process_time()
        sc = load()
        ds, st = collect_patches(sc, cfg, verdicts=verdicts, classifier=classifier,
                                 max_events=MAX_EVENTS, thin_after=THIN_AFTER)
        ds.provenance["scenes"][0]["round"] = tag
        summary.append({"scene": label, "round": tag,
                        **{k: v for k, v in st.items() if k != "tracker"},
                        "cpu_s": round(time.process_time() - t0, 1)})
        logger.info("%s (%s): %s", label, tag, summary[-1])
        parts.append(ds)
    ds = PatchDataset.concat(parts)
    save_dataset(ds, work / f"patches_{tag}.npz")
    return ds, summary


def sample_weights(ds) -> np.ndarray:
    """:data:`REAL_WEIGHT` for the patches of real recordings, 1 for simulated ones."""
    real = np.array([sc.get("kind") == "real" for sc in ds.provenance.get("scenes", [])]
                    + [False])
    return np.where(real[ds.meta["scene"]], REAL_WEIGHT, 1.0)


def measure_thresholds(work: Path, model: Path, alpha: float = TARGET_ALPHA) -> dict:
    """Step 4: the evidence thresholds for ``model``, measured on the threshold scenes."""
    from aemot_core.classifier.collect import load_labelled_scene
    from aemot_core.classifier.evidence import (
        TrackSequences,
        choose_promote,
        false_promotion_curve,
        record_verdicts,
    )
    from aemot_core.classifier.model import PatchClassifier

    cfg = tracker_config()
    clf = PatchClassifier(model, patch_frame=cfg.validation.patch_frame)
    thr, clip = float(clf.threshold), float(cfg.validation.evidence_clip)
    reject = float(cfg.validation.evidence_reject)
    scenes = [(f"{p}:{s}:{d:g}", lambda p=p, s=s, d=d: load_labelled_scene(
        scene_dir(work, p, s, d))) for p, s, d in THRESHOLD_SCENES]
    scenes.append(("real:noise-dvxplorer-static:tail",
                   lambda: real_scene("noise-dvxplorer-static",
                                      REAL_TRAINING["noise-dvxplorer-static"], "tail")))
    all_v, per_scene = [], []
    for i, (label, load) in enumerate(scenes):
        sc = load()
        v, st = record_verdicts(sc, clf.predict, cfg.with_overrides(
            {"validation": {"threshold": thr}}), scene_index=i, max_events=MAX_EVENTS)
        all_v.append(v)
        one = false_promotion_curve(TrackSequences.from_verdicts(v), [PROMOTE_GRID[0]], reject,
                                    thr, clip)[0]
        per_scene.append({"scene": label, **st, "clutter_tracks": one["clutter_tracks"],
                          "object_tracks": one["object_tracks"]})
        logger.info("thresholds: %s %s", label, per_scene[-1])
    verdicts = np.concatenate(all_v)
    np.save(work / "threshold_verdicts.npy", verdicts)
    seq = TrackSequences.from_verdicts(verdicts)
    curve = false_promotion_curve(seq, PROMOTE_GRID, reject, thr, clip)
    (work / "threshold_curve.json").write_text(json.dumps(
        {"scenes": per_scene, "curve": curve}, indent=1) + "\n")
    chosen = choose_promote(curve, alpha)
    return {
        "target_alpha": alpha,
        "wald_promote": round(float(np.log(1 / alpha)), 3),
        "evidence_promote": chosen["evidence_promote"],
        "evidence_reject": reject,
        "evidence_clip": clip,
        "threshold": thr,
        "chosen": chosen,
        "curve": [{k: v for k, v in r.items() if k != "examples"} for r in curve],
        "scenes": per_scene,
        "method": "aemot_core.classifier.evidence: verdict sequences recorded with the test "
                  "off, replayed per A; alpha = clutter tracks promoted while clutter / clutter "
                  "tracks with a verdict",
    }


def _train(ds, out: Path, note: str):
    from aemot_core.classifier.model import save_model
    from aemot_core.classifier.train import train_classifier

    res = train_classifier(ds, TRAIN_SETTINGS, sample_weight=sample_weights(ds), extra_metadata={
        "command": "python -m aemot_core.classifier.build_default",
        "training_scenes": json.dumps([f"{p}:{s}:{d:g}" for p, s, d in TRAINING_SCENES]),
        "training_real": json.dumps(REAL_TRAINING, sort_keys=True),
        "training_rounds": note,
        "real_weight": f"{REAL_WEIGHT:g}",
    })
    save_model(res.model, out)
    return res


def build_default(work: Path, out: Path, reuse: bool = False) -> dict:
    """Collect (two rounds), train, measure the thresholds; write the model and its card.

    The rounds (:data:`ROUNDS`) run every training source with another verdict source:
    ``oracle`` (the labels: the patches of tracks as a good classifier lets them live) and
    ``none`` (no verdicts: every candidate lives until it times out, so clutter is seen long
    after its first requests, where the false promotions of the first models were). The
    shipped model is trained on both. ``reuse``: take the round datasets already in ``work``.
    """
    from aemot_core.classifier.dataset import PatchDataset, load_dataset
    from aemot_core.classifier.model import PatchClassifier, add_model_metadata
    from aemot_core.classifier.train import write_model_card

    t0 = time.perf_counter()
    times, summary, parts = {}, [], []
    work.mkdir(parents=True, exist_ok=True)
    for tag, verdicts in ROUNDS:
        path = work / f"patches_{tag}.npz"
        t1 = time.perf_counter()
        summary_path = work / f"patches_{tag}.json"
        if reuse and path.is_file():
            parts.append(load_dataset(path))
            if summary_path.is_file():
                summary += json.loads(summary_path.read_text())
        else:
            ds_r, s_r = collect(work, tag, verdicts)
            parts.append(ds_r)
            summary += s_r
            summary_path.write_text(json.dumps(s_r, indent=1) + "\n")
        times[f"collect_{tag}"] = round(time.perf_counter() - t1, 1)
    ds = PatchDataset.concat(parts)
    t1 = time.perf_counter()
    res = _train(ds, out, " + ".join(f"{t} ({v} verdicts)" for t, v in ROUNDS))
    times["train"] = round(time.perf_counter() - t1, 1)
    t1 = time.perf_counter()
    ev = measure_thresholds(work, out)
    add_model_metadata(out, {
        "evidence_promote": f"{ev['evidence_promote']:g}",
        "evidence_reject": f"{ev['evidence_reject']:g}",
        "evidence_alpha": f"{ev['target_alpha']:g}",
        "evidence_measured": json.dumps({k: ev["chosen"][k] for k in (
            "alpha", "clutter_tracks", "false_promotions", "object_promoted",
            "object_rejected", "verdicts_to_promote_median", "ms_to_promote_median")}),
        "evidence_wald_promote": f"{ev['wald_promote']:g}",
    })
    times["thresholds"] = round(time.perf_counter() - t1, 1)
    times["total"] = round(time.perf_counter() - t0, 1)
    res.metrics["evidence"] = ev
    res.metrics["build_seconds"] = times
    if summary:
        res.metrics["collection"] = summary
    write_model_card(out, res, ds, PatchClassifier(out).metadata)
    return res.metrics


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point (``python -m aemot_core.classifier.build_default``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("build/default_classifier"),
                    help="Folder for the scenes and the patch dataset.")
    ap.add_argument("--out", type=Path, default=default_model_path(), help="Model to write.")
    ap.add_argument("--reuse", action="store_true",
                    help="Reuse the round datasets (and their collection summaries) already in "
                         "--work (retrain and re-measure only).")
    ap.add_argument("--real-data", type=Path, default=None,
                    help="Folder of the shared real recordings [default: $AEMOT_REAL_DATA or "
                         "../shared/data/real].")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    if a.real_data is not None:
        os.environ["AEMOT_REAL_DATA"] = str(a.real_data)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        m = build_default(a.work, a.out, a.reuse)
    t = m["test"]
    logger.info("wrote %s: test accuracy %.4f, ROC-AUC %.4f, threshold %.3f (%s), "
                "evidence_promote %g", a.out, t["accuracy"], t["roc_auc"], m["threshold"],
                m.get("threshold_rule"), m["evidence"]["evidence_promote"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
