"""Rebuild the default classifier model shipped in ``aemot_core/classifier/models/``.

Usage::

    SOURCE_DATE_EPOCH=0 python -m aemot_core.classifier.build_default [--work DIR] [--out MODEL]

Steps (all seeded; the result depends only on the code versions):

1. simulate the training scenes of :data:`TRAINING_SCENES` (``aemot simulate`` presets; seeds
   9001-9007, which no evaluation uses) into ``DIR/scenes/``, reusing scenes already there;
2. run the tracker (``bees`` configuration, oracle verdicts) on each and collect the labelled
   patches into ``DIR/default_patches.npz`` (``aemot patches``);
3. train with the default :class:`~aemot_core.classifier.train.TrainSettings` (seed 0, one
   thread, threshold rule ``"f0.5"`` on the validation split) and write ``MODEL`` (default: the packaged ``default.onnx``) and its card
   ``MODEL.json``.

This is equivalent to ``aemot simulate`` for each scene, then ``aemot patches SCENES... -o
default_patches.npz`` and ``aemot train-classifier default_patches.npz -o default.onnx``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from aemot_core.classifier.model import default_model_path

logger = logging.getLogger(__name__)

#: (simulator preset, seed, duration in s) of the training scenes. Evaluation must use other
#: seeds: these are reserved for classifier training.
TRAINING_SCENES: tuple[tuple[str, int, float], ...] = (
    ("swarm", 9001, 1.0),
    ("swarm", 9002, 1.0),
    ("swarm", 9003, 1.0),
    ("swarm", 9004, 1.0),
    ("clutter", 9005, 1.0),
    ("dense", 9006, 1.0),
    ("sparse", 9007, 1.0),
)


def build_default(work: Path, out: Path) -> dict:
    """Simulate, collect and train; return the training metrics (see module docstring)."""
    from aemot_core.classifier.collect import collect_patches, load_labelled_scene
    from aemot_core.classifier.dataset import PatchDataset, save_dataset
    from aemot_core.classifier.model import PatchClassifier, save_model
    from aemot_core.classifier.train import TrainSettings, train_classifier, write_model_card
    from aemot_core.config import load_config
    from aemot_core.sim import preset_spec, simulate, write_scene

    cfg = load_config(None, preset="bees")
    parts = []
    for preset, seed, duration_s in TRAINING_SCENES:
        d = work / "scenes" / f"{preset}_s{seed}"
        if not (d / "labels.npy").exists():
            logger.info("simulating %s seed %d (%.1f s)", preset, seed, duration_s)
            write_scene(simulate(preset_spec(preset, {"duration_s": duration_s}), seed=seed), d)
        ds, stats = collect_patches(load_labelled_scene(d), cfg)
        logger.info("%s: %s", d.name, {k: v for k, v in stats.items() if k != "tracker"})
        parts.append(ds)
    ds = PatchDataset.concat(parts)
    save_dataset(ds, work / "default_patches.npz")
    res = train_classifier(ds, TrainSettings(), extra_metadata={
        "command": "python -m aemot_core.classifier.build_default",
        "training_scenes": str([f"{p}:{s}:{d}" for p, s, d in TRAINING_SCENES]),
    })
    save_model(res.model, out)
    write_model_card(out, res, ds, PatchClassifier(out).metadata)
    return res.metrics


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point (``python -m aemot_core.classifier.build_default``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("build/default_classifier"),
                    help="Folder for the scenes and the patch dataset.")
    ap.add_argument("--out", type=Path, default=default_model_path(), help="Model to write.")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        m = build_default(a.work, a.out)
    t = m["test"]
    logger.info("wrote %s: test accuracy %.4f, ROC-AUC %.4f, threshold %.3f (%s)", a.out,
                t["accuracy"], t["roc_auc"], m["threshold"], m.get("threshold_rule"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
