"""Track objects in an event file offline and write tracks.csv.

Output contract (``-o``): ``t_us,track_id,status,x,y,vx,vy,lambda1,lambda2,theta,n_events``
(+ extra columns), one row per live track per sample tick; see :mod:`aemot_core.outputs`.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

import click

from aemot_core.cli.common import config_options, fail, tracking_config
from aemot_core.errors import AemotError
from aemot_core.outputs import LifecycleCsvWriter, TrackCsvWriter

log = logging.getLogger(__name__)


def make_classify(classifier_path: str | None, no_classifier: bool):
    """Return (classify callable or None, model threshold or None, description)."""
    if no_classifier:
        return None, None, "rule (no classifier)"
    from aemot_core.classifier import PatchClassifier

    clf = PatchClassifier(classifier_path)
    return clf.predict, float(clf.threshold), f"classifier {clf.path.name}"


@click.command("track")
@click.argument("input_path", metavar="INPUT", type=click.Path(exists=True))
@click.option("-o", "--output", "output", required=True, type=click.Path(dir_okay=False),
              help="tracks.csv to write.")
@click.option("--width", type=int, help="Sensor width (px), when the file has no header.")
@click.option("--height", type=int, help="Sensor height (px), when the file has no header.")
@click.option("--sample-us", type=click.IntRange(min=1), default=None,
              help="Sample tick in event time (µs) [default: 1000].")
@click.option("--valid-only", is_flag=True, help="Omit candidate tracks from tracks.csv.")
@click.option("--lifecycle", type=click.Path(dir_okay=False),
              help="Also write one row per create/promote/delete with its reason.")
@click.option("--no-classifier", is_flag=True,
              help="Validate candidates with the paper's without-classifier rule.")
@click.option("--classifier", "classifier_path", type=click.Path(exists=True, dir_okay=False),
              help="ONNX validation model [default: the model shipped with aemot].")
@click.option("--threshold", type=click.FloatRange(0, 1), default=None,
              help="Verdict threshold [default: the model's own].")
@click.option("--verdict-delay-events", type=click.IntRange(min=0), default=1000,
              show_default=True,
              help="Verdicts for requests of each window of N events are applied at its end "
                   "(0 = right after the requesting event).")
@click.option("--on-invalid", type=click.Choice(["raise", "drop"]), default="raise",
              show_default=True, help="Bad events: stop with an error, or drop and count.")
@click.option("--chunk-events", type=click.IntRange(min=1), default=1_000_000,
              show_default=True, help="Events read per chunk (memory bound).")
@click.option("--summary-json", type=click.Path(dir_okay=False),
              help="Write the run summary as JSON.")
@click.option("--progress/--no-progress", default=None,
              help="Progress bar [default: on a terminal].")
@config_options
def command(input_path, output, width, height, sample_us, valid_only, lifecycle, no_classifier,
            classifier_path, threshold, verdict_delay_events, on_invalid, chunk_events,
            summary_json, progress, config_path, preset, set_):
    """Track objects in an event file offline and write tracks.csv."""
    from aemot_core.io import open_events
    from aemot_core.runner import run_offline
    from aemot_core.tracker import Tracker

    try:
        if no_classifier and classifier_path:
            raise click.UsageError("--no-classifier and --classifier exclude each other")
        src = open_events(input_path, width=width, height=height, chunk_events=chunk_events)
        if src.width is None or src.height is None:
            raise click.UsageError(
                f"{input_path}: the file does not say its sensor size; pass --width and --height")
        classify, model_thr, vdesc = make_classify(classifier_path, no_classifier)
        cfg = tracking_config(config_path, preset, set_,
                              "rule" if no_classifier else "classifier",
                              threshold if threshold is not None else model_thr, sample_us)
        tracker = Tracker(cfg, src.width, src.height, on_invalid=on_invalid)
        n_total = getattr(src, "n_events", None)
        show = sys.stderr.isatty() if progress is None else progress
        bar = None
        if show:
            from tqdm import tqdm

            bar = tqdm(total=n_total, unit="ev", unit_scale=True, desc="tracking", file=sys.stderr)
        life_w = LifecycleCsvWriter(lifecycle) if lifecycle else None
        t0 = time.perf_counter()
        with TrackCsvWriter(output, valid_only=valid_only) as tw:
            def on_updates(upd):
                if upd.samples.shape[0]:
                    tw.write(upd.samples)
                if life_w is not None and upd.lifecycle.shape[0]:
                    life_w.write(upd.lifecycle)

            run_offline(tracker, src, classify=classify,
                        verdict_delay_events=verdict_delay_events, on_updates=on_updates,
                        on_chunk=(bar.update if bar is not None else None))
            rows = tw.rows
        if life_w is not None:
            life_w.close()
        if bar is not None:
            bar.close()
        wall = time.perf_counter() - t0
    except AemotError as e:
        fail(e)
        return
    st = tracker.stats
    summary = {
        "input": str(input_path), "format": src.format, "width": src.width,
        "height": src.height, "events": st["events_input"], "accepted": st["events"],
        "dropped": st["dropped"], "wall_s": round(wall, 3),
        "events_per_s": round(st["events_input"] / wall, 1) if wall > 0 else None,
        "validation": vdesc, "created": st["created"], "promoted": st["promoted"],
        "deleted": st["deleted"], "deleted_by_reason": st["deleted_by_reason"],
        "requests": st["requests"], "verdicts": st["verdicts_applied"], "rows": rows,
        "output": str(output),
    }
    if summary_json:
        Path(summary_json).write_text(json.dumps(summary, indent=2) + "\n")
    rate = summary["events_per_s"] or 0.0
    click.echo(
        f"{st['events_input']:,} events in {wall:.2f} s ({rate / 1e6:.2f} M events/s); tracks "
        f"created {st['created']}, promoted {st['promoted']}, deleted {st['deleted']}; "
        f"{rows:,} rows -> {output}"
        + (f"; dropped {st['dropped']} bad events" if st["dropped"] else ""),
        err=True)
