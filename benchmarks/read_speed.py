"""Benchmark: event-file reading throughput (M events/s) per format, on the shared recordings.

Usage::

    python benchmarks/read_speed.py [--repeats 7] [--chunk-events 1000000] [--compare]

Times a full pass ``for chunk in open_events(path)`` (decode + sort check + re-chunking into
EVENT_DTYPE chunks) over every original file in ``../shared/data/real``, best of
``--repeats`` after one warm-up pass (so numba's one-off start-up, ~0.8 s per process, is not
counted). Two extra inputs make the EVT numbers meaningful: the EVT 3.0 payload of the
walking ROS bag written out as a RAW file (343 k events; the EVT 3.0 sample itself has only
5 k), and that RAW file checked against the bag's events.npy.

``--compare`` also times the candidate libraries that are installed (faery, expelliarmus,
evlib for RAW/DAT; aedat, dv-processing for AEDAT4) on the same files and says whether their
events equal events.npy (after a stable sort by t). The target is >= 20 M events/s on EVT 2.0
and EVT 3.0. Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "data" / "real"


def _best(fn, repeats: int) -> tuple[float, int]:
    n = fn()  # warm-up: imports, numba cache load, page cache
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        n = fn()
        times.append(time.perf_counter() - t0)
    return min(times), n


def _inputs() -> list[tuple[str, Path, Path]]:
    """(label, file, events.npy) for every original file, plus the bag's EVT3 as RAW."""
    out = []
    for folder in sorted(p for p in REAL.iterdir() if p.is_dir()):
        meta = json.loads((folder / "meta.json").read_text())
        for name in meta["original_files"]:
            if not name.endswith(".yaml"):
                out.append((folder.name, folder / name, folder / "events.npy"))
    return out


def _bag_evt3_as_raw(bag: Path, dest: Path) -> Path:
    from aemot_core.io._raw import raw_header_bytes
    from aemot_core.io._rosbag import Rosbag1Source

    src = Rosbag1Source(bag, 1_000_000)
    payload = b"".join(np.asarray(m.events, np.uint8).tobytes() for m in src._messages())
    dest.write_bytes(raw_header_bytes("evt3", src.width, src.height) + payload)
    return dest


def _equal(x, y, p, t, ref) -> bool:
    t = np.asarray(t).astype(np.int64)
    if t.shape[0] != ref.shape[0]:
        return False
    o = np.argsort(t, kind="stable")
    cols = (np.asarray(x).astype(np.int64), np.asarray(y).astype(np.int64),
            np.where(np.asarray(p).astype(np.int64) > 0, 1, -1), t)
    return all(np.array_equal(c[o], ref[f]) for c, f in zip(cols, "xypt", strict=True))


def _candidates(path: Path):
    """Yield (library, callable returning (x, y, p, t)) for the installed candidates."""
    suffix = path.suffix
    if suffix in (".raw", ".dat"):
        try:
            import faery

            def faery_read(p=path):
                a = faery.events_stream_from_file(p).to_array()
                return a["x"], a["y"], a["on"], a["t"]
            yield "faery", faery_read
        except ImportError:
            pass
        try:
            from expelliarmus import Wizard

            enc = "dat" if suffix == ".dat" else ("evt2" if "evt2" in path.name else "evt3")

            def expelliarmus_read(p=path, enc=enc):
                a = Wizard(encoding=enc).read(p)
                return a["x"], a["y"], a["p"], a["t"]
            yield "expelliarmus", expelliarmus_read
        except ImportError:
            pass
        try:
            import evlib

            def evlib_read(p=path):
                df = evlib.load_events(str(p)).collect()
                t = df["t"]
                t = t.dt.total_microseconds() if str(t.dtype).startswith("Duration") else t
                return (df["x"].to_numpy(), df["y"].to_numpy(), df["polarity"].to_numpy(),
                        t.to_numpy())
            yield "evlib", evlib_read
        except ImportError:
            pass
    if suffix == ".aedat4":
        try:
            import aedat

            def aedat_read(p=path):
                a = np.concatenate([k["events"] for k in aedat.Decoder(str(p)) if "events" in k])
                return a["x"], a["y"], a["on"], a["t"]
            yield "aedat", aedat_read
        except ImportError:
            pass
        try:
            import dv_processing as dv

            def dv_read(p=path):
                rec, parts = dv.io.MonoCameraRecording(str(p)), []
                while (b := rec.getNextEventBatch()) is not None:
                    parts.append(b.numpy())
                a = np.concatenate(parts)
                return a["x"], a["y"], a["polarity"], a["timestamp"]
            yield "dv-processing", dv_read
        except ImportError:
            pass


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--chunk-events", type=int, default=1_000_000)
    ap.add_argument("--compare", action="store_true", help="also time candidate libraries")
    a = ap.parse_args(argv)
    if not REAL.is_dir():
        print(f"shared recordings not found at {REAL}", file=sys.stderr)
        return 1

    from aemot_core.io import open_events

    tmp = Path(tempfile.mkdtemp(prefix="aemot-bench-"))
    inputs = _inputs()
    bag = next((f for _, f, _ in inputs if f.suffix == ".bag"), None)
    if bag is not None:
        raw = _bag_evt3_as_raw(bag, tmp / "walking_evt3.raw")
        inputs.append(("walking-evt3-rosbag payload as RAW", raw, bag.parent / "events.npy"))

    print(f"{'reader':14s} {'format':8s} {'events':>9s} {'best ms':>9s} {'M ev/s':>8s}  "
          f"{'equal':5s}  input")
    for label, path, ref_path in inputs:
        ref = np.load(ref_path)

        def ours(p=path):
            return sum(c.shape[0] for c in open_events(p, chunk_events=a.chunk_events))

        src = open_events(path)
        got = src.read_all()
        best, n = _best(ours, a.repeats)
        print(f"{'aemot':14s} {src.format:8s} {n:9d} {best * 1e3:9.2f} {n / best / 1e6:8.1f}  "
              f"{str(np.array_equal(got, ref)):5s}  {label}")
        if not a.compare:
            continue
        for lib, fn in _candidates(path):
            try:
                res = fn()
                eq = _equal(*res, ref)
                best, _ = _best(lambda fn=fn: len(fn()[3]), a.repeats)
                k = len(res[3])
                print(f"{lib:14s} {src.format:8s} {k:9d} {best * 1e3:9.2f} "
                      f"{k / best / 1e6:8.1f}  {str(eq):5s}  {label}")
            except Exception as e:  # noqa: BLE001 - report any library failure and go on
                print(f"{lib:14s} {src.format:8s} {'FAILED':>9s}  {type(e).__name__}: "
                      f"{str(e)[:70]}  {label}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
