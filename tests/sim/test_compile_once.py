"""Issue #17 item 9 (``aemot demo`` spent most of its time rendering): the simulator's kernels
are compiled once per function, not once per literal type of their arguments.

Before the fix ``_pixel_events`` / ``_pixel_slow`` had 3 compiled signatures each and
``_sensor_pass``, ``_foliage_pass``, ``_add_box`` 2 (np.int64 and np.int32 initial values mixed
with Python ints), which tripled the first-run compile of the demo scene.
"""

from __future__ import annotations

import importlib
import pkgutil

import numba

import aemot_core.sim as sim
from aemot_core.sim import preset_spec, simulate


def test_every_simulator_kernel_has_one_signature():
    simulate(preset_spec("sparse", {"duration_s": 0.3}, seed=1), seed=1)
    simulate(preset_spec("swarm", {"duration_s": 0.2, "width": 320, "height": 240}, seed=2),
             seed=2)
    compiled = {}
    for info in pkgutil.iter_modules(sim.__path__):
        mod = importlib.import_module(f"aemot_core.sim.{info.name}")
        for name, obj in vars(mod).items():
            if isinstance(obj, numba.core.registry.CPUDispatcher) and obj.signatures:
                compiled[f"{mod.__name__}.{name}"] = len(obj.signatures)
    assert compiled, "no simulator kernel ran"
    assert all(n == 1 for n in compiled.values()), compiled
