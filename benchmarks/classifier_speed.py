"""Benchmark: batched patch-classifier throughput on one core (normalisation + onnxruntime).

Usage::

    python benchmarks/classifier_speed.py [--model MODEL.onnx] [--n 100000] [--batch 4096]
        [--threads 1] [--repeats 5]

Without ``--model`` it uses the default shipped model (or, if that is missing, a freshly
trained model on synthetic patches). Reports patches/s for the whole ``predict`` call (the
normalisation included) and for onnxruntime alone; the target is >= 20 000 patches/s with
one thread. Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np


def _model_path(arg: str | None) -> str:
    from aemot_core.classifier.model import default_model_path

    if arg:
        return arg
    if default_model_path().exists():
        return str(default_model_path())
    from aemot_core.classifier.dataset import PatchDataset, empty_meta
    from aemot_core.classifier.model import save_model
    from aemot_core.classifier.synthetic import labelled_patches
    from aemot_core.classifier.train import TrainSettings, train_classifier

    p, y = labelled_patches(500, 500, seed=0)
    res = train_classifier(PatchDataset(p, y, empty_meta(len(y))), TrainSettings(max_epochs=5))
    path = os.path.join(tempfile.mkdtemp(), "bench.onnx")
    save_model(res.model, path)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None)
    ap.add_argument("--n", type=int, default=100_000, help="patches per timed call")
    ap.add_argument("--batch", type=int, default=4096, help="onnxruntime batch size")
    ap.add_argument("--threads", type=int, default=1, help="onnxruntime intra-op threads")
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)

    from threadpoolctl import threadpool_limits

    from aemot_core.classifier.model import PatchClassifier
    from aemot_core.classifier.normalize import normalize_patches
    from aemot_core.classifier.synthetic import labelled_patches

    path = _model_path(a.model)
    clf = PatchClassifier(path, intra_op_num_threads=a.threads, batch_size=a.batch)
    base, _ = labelled_patches(1000, 1000, seed=1)
    patches = np.resize(base, (a.n, 28, 28)).astype(np.float32)
    with threadpool_limits(limits=1):
        clf.predict(patches[: a.batch])  # warm-up
        best_total = best_ort = best_norm = np.inf
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            clf.predict(patches)
            t1 = time.perf_counter()
            z = normalize_patches(patches)
            t2 = time.perf_counter()
            clf.predict_normalised(z)
            t3 = time.perf_counter()
            best_total = min(best_total, t1 - t0)
            best_norm = min(best_norm, t2 - t1)
            best_ort = min(best_ort, t3 - t2)
    sys.stdout.write(
        f"model {path}\n"
        f"{a.n} patches, batch {a.batch}, {a.threads} onnxruntime thread(s), best of {a.repeats}\n"
        f"predict (normalise + infer): {a.n / best_total:12,.0f} patches/s\n"
        f"normalise only:              {a.n / best_norm:12,.0f} patches/s\n"
        f"onnxruntime only:            {a.n / best_ort:12,.0f} patches/s\n"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
