# Rebuild: python tests/classifier/data/make_heldout.py (from the repository root)
"""Held-out track-frame (patch version 2) patches for tests/classifier: scenes no training or
threshold choice uses (seeds below 9001)."""
import numpy as np
from pathlib import Path
from aemot_core.sim import preset_spec, simulate, write_scene
from aemot_core.classifier.collect import collect_patches, load_labelled_scene
from aemot_core.classifier.dataset import PatchDataset, save_dataset
from aemot_core.config import load_config
cfg = load_config(None, preset="default")
assert cfg.validation.patch_frame == "track"
parts = []
for preset, seed, dur, npos, nneg in [("swarm", 1, 0.5, 60, 60), ("clutter", 3, 0.5, 0, 60),
                                      ("traffic", 2, 3.0, 40, 0), ("people", 4, 3.0, 25, 30),
                                      ("sparks", 5, 0.1, 25, 0)]:
    d = Path(f"build/heldout/{preset}_s{seed}")
    if not (d / "labels.npy").exists():
        write_scene(simulate(preset_spec(preset, {"duration_s": dur}), seed=seed), d)
    ds, st = collect_patches(load_labelled_scene(d), cfg)
    rng = np.random.default_rng(seed)
    pos = np.flatnonzero(ds.labels == 1); neg = np.flatnonzero(ds.labels == 0)
    pick = np.sort(np.r_[rng.choice(pos, min(npos, pos.size), replace=False),
                         rng.choice(neg, min(nneg, neg.size), replace=False)]).astype(int)
    print(preset, seed, st["positive"], st["negative"], pick.size)
    parts.append(PatchDataset(ds.patches[pick], ds.labels[pick], ds.meta[pick], ds.provenance))
out = PatchDataset.concat(parts)
out.provenance.pop("parts", None)
save_dataset(out, "tests/classifier/data/heldout_track_frame.npz")
print(out.summary(), out.patch_version)
