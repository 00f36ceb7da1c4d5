"""Parameter sweep on one simulated scene: precision / recall / speed per configuration.

Usage::

    python benchmarks/sweep.py SCENE_DIR [--duration-s 1.5] [--mode rule|classifier] \
        '{"association": {"nearest_clock_refresh": "off"}}' '{...}' ...

Each JSON argument is a nested override of the ``bees`` configuration. Prints one line per
configuration: precision, recall (paper metric, ``aemot eval``), MOTA, IDF1, false tracks,
and the tracker's CPU throughput. Used to choose the defaults documented in
``aemot_core/config.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from aemot_core.config import VERDICT_DELAY_EVENTS, load_config  # noqa: E402
from aemot_core.evaluate import evaluate  # noqa: E402
from aemot_core.runner import run_offline  # noqa: E402
from aemot_core.sim import read_scene  # noqa: E402
from aemot_core.tracker import Tracker  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene")
    ap.add_argument("overrides", nargs="*", default=["{}"])
    ap.add_argument("--duration-s", type=float, default=None)
    ap.add_argument("--mode", choices=["rule", "classifier"], default="rule")
    ap.add_argument("--verdict-delay-events", type=int, default=VERDICT_DELAY_EVENTS,
                    help="verdicts applied at the end of each window of N events (as aemot track)")
    args = ap.parse_intermixed_args()
    scene = read_scene(args.scene)
    ev = scene.events
    if args.duration_s:
        t_end = ev["t"][0] + int(args.duration_s * 1e6)
        n = int(np.searchsorted(ev["t"], t_end))
        scene = type(scene)(**{**scene.__dict__, "events": ev[:n], "labels": scene.labels[:n]}) \
            if hasattr(scene, "__dict__") else scene
        ev = ev[:n]
    for ov in args.overrides:
        o = json.loads(ov)
        o.setdefault("validation", {})["mode"] = args.mode
        classify = None
        if args.mode == "classifier":
            from aemot_core.classifier.model import classifier_and_config

            # as `aemot track`: the shipped model of the patch frame, its threshold and
            # recommended evidence thresholds under the override's own settings
            clf, cfg = classifier_and_config(None, lambda thr, mv, o=o: load_config(
                defaults={"validation": mv} if mv else None,
                overrides={**o, "validation": {**({"threshold": thr} if thr is not None
                                                   else {}), **o["validation"]}}))
            classify = clf.predict
        else:
            cfg = load_config(overrides=o)
        tr = Tracker(cfg, scene.meta["width"], scene.meta["height"])
        rows = []
        t0 = time.process_time()
        run_offline(tr, [ev[i:i + 500_000] for i in range(0, len(ev), 500_000)],
                    classify=classify, verdict_delay_events=args.verdict_delay_events,
                    on_updates=lambda u: rows.append(u.samples[u.samples["status"] == 2]))
        cpu = time.process_time() - t0
        tracks = np.concatenate(rows) if rows else np.zeros(0)
        res = evaluate(scene, tracks)
        p = res["paper"] if "paper" in res else res

        def mean(key, nd):
            # None where it is undefined (e.g. recall on a scene with no object)
            m = p[key]["mean"]
            return None if m is None else round(m, nd)

        idf1 = res.get("mot", {}).get("idf1")
        print(json.dumps({"cfg": o, "precision": mean("precision", 3),
                          "recall": mean("recall", 3),
                          "false": mean("false_tracks", 2),
                          "true": mean("true_tracks", 1),
                          "idf1": None if idf1 is None else round(idf1, 3),
                          "id_switches": res["mot"].get("num_switches") if "mot" in res else None,
                          "Mev_s_cpu": round(len(ev) / cpu / 1e6, 2),
                          "created": tr.stats["created"]}), flush=True)


if __name__ == "__main__":
    main()
