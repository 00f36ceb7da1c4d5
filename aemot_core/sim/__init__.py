"""Event-camera scene simulator with ground truth (``aemot simulate``).

Scenes are *rendered* the way a sensor sees them, not sampled from the tracker's own event
model: a static textured sky, wind-blown foliage and small bright or dark elongated blobs on
smooth curved paths are composited into a linear intensity image; every pixel runs a
log-intensity change detector (per-pixel threshold mismatch, interpolated timestamps,
refractory period); shot noise and hot pixels are added statistically.

>>> from aemot_core.sim import preset_spec, simulate, write_scene   # doctest: +SKIP
>>> scene = simulate(preset_spec("swarm", {"duration_s": 3}), seed=1)  # doctest: +SKIP
>>> write_scene(scene, "scenes/swarm")                                 # doctest: +SKIP

Modules: :mod:`~aemot_core.sim.spec` (parameters, presets), :mod:`~aemot_core.sim.world`
(background, foliage, paths), :mod:`~aemot_core.sim._kernels` (pixel model, numba),
:mod:`~aemot_core.sim.renderer` (driver), :mod:`~aemot_core.sim.writer` (scene directory
layout, also the target format for converting real labelled recordings).
"""

from aemot_core.sim.renderer import GENERATOR_VERSION, GT_DTYPE, Scene, simulate
from aemot_core.sim.spec import (
    PRESETS,
    ExplicitObject,
    SceneSpec,
    make_spec,
    parse_override,
    preset_spec,
)
from aemot_core.sim.writer import read_gt_csv, read_scene, write_gt_csv, write_scene

__all__ = [
    "GENERATOR_VERSION", "GT_DTYPE", "PRESETS", "ExplicitObject", "Scene", "SceneSpec",
    "make_spec", "parse_override", "preset_spec", "read_gt_csv", "read_scene", "simulate",
    "write_gt_csv", "write_scene",
]
