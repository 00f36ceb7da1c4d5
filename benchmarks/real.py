"""Real-recording benchmark: ``aemot track`` on the shared recordings, scored against the
hand-checked ground truth in ``benchmarks/real/<recording>/``.

Usage::

    python benchmarks/real.py                                   # every recording, both modes
    python benchmarks/real.py --recordings traffic-davis346-aedat4,walking-evt3-rosbag
    python benchmarks/real.py --split tune --modes rule --set management.valid_timeout_ms=30
    python benchmarks/real.py --preset fast_small --config my.yaml --out /tmp/sweep-1

For every recording (folders of ``benchmarks/real`` with a ``gt.csv``; their split in the table
of ``benchmarks/real/README.md``) and mode:

``classifier``
    ``aemot track ORIGINAL -o tracks.csv`` (the default configuration, the shipped classifier);
``rule``
    the same with ``--no-classifier``;

plus ``--preset`` / ``--config`` / ``--set`` passed through unchanged (the sweep hook) and
``--model MODEL`` for the classifier mode (a model other than the shipped one). The
input is the recording's original file in ``../shared/data/real`` (not ``events.npy``); the
sensor size is passed only where the file does not state it. ``aemot track`` runs in this
process (numba compiles once), then each tracks.csv is scored with the settings ``aemot eval``
uses for that ground truth (:func:`aemot_core.evaluate.settings_for`).

Writes ``real.md`` (the table) and ``real.json`` (every number, the command lines, the settings)
to ``--out`` (default ``benchmarks/results``) and prints the table. The CPU column is this
process's CPU time for the track command (reading, tracking, classifier, writing); it depends
on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import shlex
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from aemot_core.evaluate import evaluate, load_tracks, read_real_gt, settings_for  # noqa: E402

log = logging.getLogger("real")

GT_ROOT = REPO / "benchmarks" / "real"
REAL_DATA = Path(os.environ.get("AEMOT_REAL_DATA", REPO.parent / "shared" / "data" / "real"))
#: Modes: name -> extra ``aemot track`` flags.
MODES: dict[str, list[str]] = {"classifier": [], "rule": ["--no-classifier"]}
SPLITS = ("tune", "report", "all")


def recordings() -> list[str]:
    """The recordings with a ground truth (folders of ``benchmarks/real`` with gt.csv)."""
    return sorted(p.name for p in GT_ROOT.iterdir() if (p / "gt.csv").is_file())


def split_table(readme: Path = GT_ROOT / "README.md") -> dict[str, str]:
    """``recording -> split`` from the table in ``benchmarks/real/README.md``.

    The table is the one whose header row is ``| recording | split | ...``; every following
    ``| name | tune/report | ...`` row until the first line that is not a table row.
    """
    out: dict[str, str] = {}
    in_table = False
    for line in readme.read_text(encoding="utf-8").splitlines():
        cells = [c.strip().strip("`") for c in line.strip().strip("|").split("|")]
        if not line.strip().startswith("|"):
            if in_table:
                break
            continue
        if len(cells) >= 2 and cells[0] == "recording" and cells[1] == "split":
            in_table = True
            continue
        if in_table and len(cells) >= 2 and not set(cells[0]) <= set("-: "):
            if cells[1] not in ("tune", "report"):
                raise SystemExit(f"{readme}: split of {cells[0]!r} is {cells[1]!r}; expected "
                                 f"tune or report")
            out[cells[0]] = cells[1]
    return out


def original_file(rec: str, gt_meta: dict) -> Path:
    """The recording's original file in REAL_DATA (the first of ``original_files``)."""
    names = gt_meta.get("original_files") or []
    if not names:
        raise SystemExit(f"{GT_ROOT / rec / 'meta.json'}: no original_files")
    path = REAL_DATA / rec / names[0]
    if not path.exists():
        raise SystemExit(f"{path}: recording not found (set AEMOT_REAL_DATA to the folder "
                         f"holding the shared recordings)")
    return path


def track_args(path: Path, out_csv: Path, summary: Path, mode: str, gt_meta: dict,
               passthrough: list[str], model: Path | None = None) -> list[str]:
    """The ``aemot track`` arguments of one run (``model``: ``--model`` in classifier mode)."""
    from aemot_core.io import open_events

    args = ["track", str(path), "-o", str(out_csv), "--summary-json", str(summary),
            "--no-progress", *MODES[mode], *passthrough]
    if model is not None and mode == "classifier":
        args += ["--model", str(model)]
    src = open_events(str(path))
    if getattr(src, "width", None) is None or getattr(src, "height", None) is None:
        args += ["--width", str(gt_meta["width"]), "--height", str(gt_meta["height"])]
    close = getattr(src, "close", None)
    if close is not None:
        close()
    return args


def run_track(args: list[str]) -> float:
    """Run ``aemot track`` in this process; return its CPU time (s)."""
    from aemot_core.cli import main

    c0 = time.process_time()
    try:
        main.main(args, prog_name="aemot", standalone_mode=False)
    except SystemExit as e:       # click may still exit on usage errors
        if e.code:
            raise
    return time.process_time() - c0


def score(rec: str, tracks_csv: Path) -> dict:
    gt = read_real_gt(GT_ROOT / rec)
    res = evaluate(gt, load_tracks(tracks_csv), settings_for(gt))
    p, ident, lat, c = res["paper"], res["identities"], res["latency"], res["counts"]
    return {
        "precision": p["precision"]["mean"], "recall": p["recall"]["mean"],
        "false_tracks": p["false_tracks"]["mean"], "true_tracks": p["true_tracks"]["mean"],
        "dontcare_tracks": p["dontcare_tracks"]["mean"],
        "identities_per_object": ident["per_object_mean"],
        "objects": ident["objects_labelled"], "objects_matched": ident["objects_matched"],
        "latency_median_ms": lat.get("median_ms"), "acquired": lat.get("acquired", 0),
        "tracks_ever_valid": c["tracks_ever_valid"], "samples": c["samples"],
        "period_ms": res["settings"]["period_us"] / 1000,
        "mot": {k: res["mot"].get(k) for k in ("mota", "idf1", "num_switches")},
        "hota": res["hota"].get("hota"),
    }


def _f(v, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def table(rows: list[dict]) -> str:
    head = ("| recording | mode | precision | recall | ids/object | false tracks | "
            "latency ms | objects matched | valid tracks | created | promoted | CPU s |")
    out = [head, "|" + "---|" * 12]
    for r in rows:
        out.append(
            f"| {r['recording']} | {r['mode']} | {_f(r['precision'], '.2f')} | "
            f"{_f(r['recall'], '.2f')} | {_f(r['identities_per_object'], '.2f')} | "
            f"{_f(r['false_tracks'], '.2f')} | {_f(r['latency_median_ms'], '.0f')} | "
            f"{r['objects_matched']}/{r['objects']} | {r['tracks_ever_valid']} | "
            f"{r['created']} | {r['promoted']} | {_f(r['cpu_s'], '.1f')} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recordings", default=None,
                    help="comma-separated subset (default: the --split's recordings)")
    ap.add_argument("--split", choices=SPLITS, default="all",
                    help="tune or report recordings (table in benchmarks/real/README.md)")
    ap.add_argument("--modes", default=",".join(MODES),
                    help=f"comma-separated subset of {','.join(MODES)}")
    ap.add_argument("--set", dest="set_", action="append", default=[],
                    metavar="SECTION.KEY=VALUE", help="tracker override (repeatable)")
    ap.add_argument("--preset", default=None, help="tracker preset")
    ap.add_argument("--verdict-delay-events", type=int, default=None,
                    help="aemot track's --verdict-delay-events (default: its own)")
    ap.add_argument("--config", default=None, help="tracker configuration file")
    ap.add_argument("--model", "--classifier", dest="model", type=Path, default=None,
                    help="ONNX model for the classifier mode (default: the shipped one)")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results",
                    help="where real.md / real.json go (default: %(default)s)")
    ap.add_argument("--keep", type=Path, default=None,
                    help="keep tracks.csv and the track summaries in this folder")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    known = recordings()
    if a.recordings:
        recs = [r.strip() for r in a.recordings.split(",") if r.strip()]
        bad = [r for r in recs if r not in known]
        if bad:
            raise SystemExit(f"unknown recording(s) {bad}; known: {', '.join(known)}")
    else:
        split = split_table() if a.split != "all" else {}
        recs = [r for r in known if a.split == "all" or split.get(r) == a.split]
        if not recs:
            raise SystemExit(f"no recording in split {a.split!r} (table in "
                             f"{GT_ROOT / 'README.md'})")
    modes = [m.strip() for m in a.modes.split(",") if m.strip()]
    bad = [m for m in modes if m not in MODES]
    if bad:
        raise SystemExit(f"unknown mode(s) {bad}; known: {', '.join(MODES)}")
    passthrough: list[str] = []
    if a.preset:
        passthrough += ["--preset", a.preset]
    if a.verdict_delay_events is not None:
        passthrough += ["--verdict-delay-events", str(a.verdict_delay_events)]
    if a.config:
        passthrough += ["--config", a.config]
    for s in a.set_:
        passthrough += ["--set", s]
    work = a.keep or Path(tempfile.mkdtemp(prefix="aemot-real-"))
    work.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    t_start = time.perf_counter()
    for rec in recs:
        gt_meta = json.loads((GT_ROOT / rec / "meta.json").read_text(encoding="utf-8"))
        path = original_file(rec, gt_meta)
        for mode in modes:
            csv = work / f"{rec}.{mode}.tracks.csv"
            summ = work / f"{rec}.{mode}.summary.json"
            args = track_args(path, csv, summ, mode, gt_meta, passthrough, a.model)
            cpu = run_track(args)
            st = json.loads(summ.read_text(encoding="utf-8"))
            row = {"recording": rec, "mode": mode, **score(rec, csv),
                   "created": st["created"], "promoted": st["promoted"],
                   "events": st["events"], "cpu_s": round(cpu, 2),
                   "command": "aemot " + shlex.join(
                       [re.sub(r"^/.*/(shared/data/real/)", r"../\1", x) for x in args])}
            rows.append(row)
            print(f"{rec:32s} {mode:10s} precision {_f(row['precision'], '.2f')} recall "
                  f"{_f(row['recall'], '.2f')} ids {_f(row['identities_per_object'], '.2f')} "
                  f"false {_f(row['false_tracks'], '.2f')} ({cpu:.1f} s CPU)", flush=True)
    md = table(rows)
    a.out.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()
    cmd = " ".join(["python benchmarks/real.py", shlex.join(sys.argv[1:])]).strip()
    (a.out / "real.md").write_text(
        f"Real-recording benchmark (`{cmd}`; load {load[0]:.1f} {load[1]:.1f} {load[2]:.1f})"
        f"\n\n{md}\n", encoding="utf-8")
    (a.out / "real.json").write_text(json.dumps({
        "command": cmd, "passthrough": passthrough, "recordings": recs, "modes": modes,
        "loadavg": load, "wall_s": round(time.perf_counter() - t_start, 1), "runs": rows},
        indent=2) + "\n", encoding="utf-8")
    print()
    print(md)
    print(f"\nwrote {a.out / 'real.md'} and {a.out / 'real.json'}"
          + (f"; tracks in {work}" if a.keep else ""))


if __name__ == "__main__":
    main()
