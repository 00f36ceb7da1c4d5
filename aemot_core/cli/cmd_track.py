"""Track objects in an event file offline and write tracks.csv (or .csv.gz / .parquet).

Output contract (``-o``): ``t_us,track_id,status,x,y,vx,vy,lambda1,lambda2,theta,n_events``
(+ extra columns), one row per live track per sample tick; see :mod:`aemot_core.outputs`. The
file type follows the name (:mod:`aemot_core.output_files`): ``.csv``, ``.csv.gz``, ``.parquet``.

Rows are formatted and written on a worker thread while the kernel tracks (both release the
GIL). The summary line separates the start-up (imports, numba cache load) from tracking.
"""

from __future__ import annotations

import atexit
import gc
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

import click

from aemot_core.cli.common import config_options, tracking_config
from aemot_core.cli.options import (
    alias_option,
    output_option,
    pop_reader_kwargs,
    progress_bar,
    progress_option,
    reader_options,
    verbose_option,
)
from aemot_core.config import VERDICT_DELAY_EVENTS
from aemot_core.errors import AemotError
from aemot_core.output_files import OUTPUT_SUFFIXES

log = logging.getLogger(__name__)


class TrackFailure(click.ClickException):
    """A one-line error for bad input, configuration or output path (exit code 2, as the
    services use for bad configuration or input)."""

    exit_code = 2


def make_classify(model_path: str | None, no_classifier: bool, make_config):
    """Return ``(classify callable or None, tracker configuration, description)``.

    ``make_config(model_threshold, model_validation)`` builds the configuration
    (:func:`aemot_core.classifier.model.classifier_and_config`: the model fits its patch frame
    and lends it its threshold and recommended validation settings).
    """
    if no_classifier:
        return None, make_config(None, None), "rule (no classifier)"
    from aemot_core.classifier.model import classifier_and_config

    clf, cfg = classifier_and_config(model_path, make_config)
    return clf.predict, cfg, f"classifier {clf.path.name}"


def process_age_s() -> float | None:
    """Wall seconds since this process started (Linux ``/proc``), or None elsewhere."""
    try:
        with open("/proc/self/stat", encoding="ascii") as fh:
            start_ticks = int(fh.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime", encoding="ascii") as fh:
            uptime_s = float(fh.read().split()[0])
        return max(0.0, uptime_s - start_ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return None


def _start(tracker, chunks):
    """Load every cached numba function the run uses (the tracker's kernels with an empty
    batch, the CSV writer, the reader's with its first chunk), so that start-up and tracking
    are timed apart; return the chunk iterator, first chunk included."""
    import itertools

    import numpy as np

    from aemot_core.events import EVENT_DTYPE
    from aemot_core.output_files import load_csv_writers

    # numba's first dispatch imports numba.np.arraymath, whose _check_blas() imports
    # scipy.linalg (0.3 s on a quiet machine, 0.6 s under load) only to know whether np.dot may
    # call BLAS; no aemot kernel uses BLAS. Blocking that one import while the registries load
    # makes numba take its no-BLAS path for np.dot; anything imported later (scipy.linalg by
    # the evaluation code) is unaffected, since the block is lifted right after.
    blocked = ("scipy.linalg.cython_blas" not in sys.modules
               and "numba.np.arraymath" not in sys.modules)
    if blocked:
        sys.modules["scipy.linalg.cython_blas"] = None  # type: ignore[assignment]
    try:
        tracker.process(np.zeros(0, EVENT_DTYPE))
    finally:
        if blocked and sys.modules.get("scipy.linalg.cython_blas", 0) is None:
            del sys.modules["scipy.linalg.cython_blas"]
    load_csv_writers()
    it = iter(chunks)
    first = next(it, None)
    return it if first is None else itertools.chain([first], it)


_EXIT_HOOK: list[bool] = []


def _skip_exit_collection() -> None:
    """At interpreter exit, freeze the objects the garbage collector tracks, so that the final
    collection does not walk numba's type registries (~10^5 long-lived objects): it measured
    0.3-0.45 s of CPU time per run. Harmless in a longer-lived process (nothing runs after)."""
    if not _EXIT_HOOK:
        atexit.register(gc.freeze)
        _EXIT_HOOK.append(True)


class _Outputs:
    """Everything written per update (tracks, lifecycle, summary); runs on the worker thread.

    Parameters
    ----------
    output, lifecycle, summary : str or None
        Files to write (``output`` required).
    valid_only : bool
        Candidate rows left out of the tracks file and never-promoted tracks out of the summary.
    """

    def __init__(self, output: str, lifecycle: str | None, summary: str | None,
                 valid_only: bool) -> None:
        from aemot_core.output_files import open_rows_writer

        self._opened: list[Any] = []
        try:
            self.tracks = self._open(lambda: open_rows_writer(output, "tracks", valid_only))
            self.life = (self._open(lambda: open_rows_writer(lifecycle, "lifecycle"))
                         if lifecycle else None)
            self.summary = None
            if summary:
                from aemot_core.track_summary import TrackSummary

                fh = self._open(lambda: open(summary, "w", newline="", encoding="utf-8"))
                self.summary = TrackSummary(fh.write, valid_only)
        except BaseException:
            self.close()
            raise

    def _open(self, make):
        obj = make()
        self._opened.append(obj)
        return obj

    def consume(self, item: tuple[Any, Any]) -> None:
        samples, lifecycle = item
        if samples.shape[0]:
            self.tracks.write(samples)
        if self.life is not None and lifecycle.shape[0]:
            self.life.write(lifecycle)
        if self.summary is not None:
            self.summary.add(samples, lifecycle)

    def finish(self) -> None:
        if self.summary is not None:
            self.summary.finish()

    def close(self) -> None:
        for obj in reversed(self._opened):
            obj.close()
        self._opened.clear()


def _check_output(path: str | None, flag: str, text_only: bool = False) -> None:
    """A one-line error now (before tracking) for an unknown type or a missing directory."""
    if path is None:
        return
    from aemot_core.output_files import output_format

    try:
        fmt = output_format(path)
    except AemotError as e:
        raise TrackFailure(f"{flag}: {e}") from None
    if text_only and fmt != "csv":
        raise TrackFailure(f"{flag}: {path}: the summary is a CSV file (name it *.csv)")
    parent = Path(path).absolute().parent
    if not parent.is_dir():
        raise TrackFailure(f"{flag}: {path}: directory {parent} does not exist; create it "
                           f"first")


@click.command("track")
@click.argument("input_path", metavar="INPUT", type=click.Path(exists=True))
@output_option(f"Tracks file to write; the type follows the name "
               f"({', '.join(sorted(OUTPUT_SUFFIXES, key=len))}).")
@reader_options
@click.option("--t-start", default=None, metavar="TIME",
              help="Track from this time on: µs, or with a unit (us, ms, s), counted from the "
                   "first event [default: the start].")
@click.option("--t-end", default=None, metavar="TIME",
              help="Stop at this time (exclusive), same units [default: the end].")
@click.option("--absolute-time", is_flag=True,
              help="--t-start/--t-end are event timestamps, not times from the first event.")
@click.option("--roi", default=None, metavar="X0,Y0,X1,Y1",
              help="Track only events with X0 <= x < X1 and Y0 <= y < Y1 (px); outputs keep "
                   "sensor coordinates, the region's border acts as the sensor edge.")
@click.option("--sample-us", type=click.IntRange(min=1), default=None,
              help="Sample tick in event time (µs) [default: 1000].")
@click.option("--valid-only", is_flag=True,
              help="Omit candidate tracks from the tracks file (and the summary).")
@click.option("--lifecycle", type=click.Path(dir_okay=False), metavar="PATH",
              help="Also write one row per create/promote/delete with its reason "
                   "(.csv, .csv.gz or .parquet).")
@click.option("--summary", type=click.Path(dir_okay=False), metavar="PATH",
              help="Also write one row per track (times, duration, path length, mean speed "
                   "and size, end reason) to this CSV file.")
@click.option("--no-classifier", is_flag=True,
              help="Validate candidates with the paper's without-classifier rule.")
@alias_option("--model", "model_path", type=click.Path(exists=True, dir_okay=False),
              deprecated={"--classifier": "--model"},
              help="ONNX validation model [default: the model shipped with aemot].")
@click.option("--threshold", type=click.FloatRange(0, 1), default=None,
              help="Verdict threshold [default: the model's own].")
@click.option("--verdict-delay-events", type=click.IntRange(min=0), default=VERDICT_DELAY_EVENTS,
              show_default=True,
              help="Verdicts for requests of each window of N events are applied at its end "
                   "(0 = right after the requesting event).")
@click.option("--on-invalid", type=click.Choice(["raise", "drop"]), default="raise",
              show_default=True, help="Bad events: stop with an error, or drop and count.")
@click.option("--chunk-events", type=click.IntRange(min=1), default=1_000_000,
              show_default=True, help="Events read per chunk (memory bound).")
@click.option("--summary-json", type=click.Path(dir_okay=False),
              help="Write the run summary as JSON.")
@progress_option
@verbose_option
@config_options
def command(input_path, output, t_start, t_end, absolute_time, roi, sample_us, valid_only,
            lifecycle, summary, no_classifier, model_path, threshold, verdict_delay_events,
            on_invalid, chunk_events, summary_json, progress, config_path, preset, set_,
            **reader):
    """Track objects in an event file offline and write tracks.csv (or .csv.gz / .parquet)."""
    if no_classifier and model_path:
        raise click.UsageError("--no-classifier and --model exclude each other")
    for path, flag, text_only in ((output, "-o/--output", False),
                                  (lifecycle, "--lifecycle", False),
                                  (summary, "--summary", True)):
        _check_output(path, flag, text_only)
    try:
        result = _run(input_path, output, {**pop_reader_kwargs(reader),
                                           "chunk_events": chunk_events},
                      t_start, t_end, absolute_time, roi, sample_us, valid_only, lifecycle,
                      summary, no_classifier, model_path, threshold, verdict_delay_events,
                      on_invalid, progress, config_path, preset, set_)
    except (AemotError, OSError) as e:
        raise TrackFailure(str(e)) from e
    if summary_json:
        try:
            Path(summary_json).write_text(json.dumps(result, indent=2) + "\n")
        except OSError as e:
            raise TrackFailure(f"--summary-json: {e}") from e
    _echo_summary(result)


def _run(input_path, output, open_kwargs, t_start, t_end, absolute_time, roi, sample_us,
         valid_only, lifecycle, summary, no_classifier, model_path, threshold,
         verdict_delay_events, on_invalid, progress, config_path, preset, set_) -> dict:
    """Open, track, write; return the run summary (raises AemotError / OSError)."""
    from aemot_core.io import open_events
    from aemot_core.output_files import WorkerThread
    from aemot_core.runner import run_offline
    from aemot_core.slicing import SliceStats, parse_roi, parse_time_us, select_events, shift_rows
    from aemot_core.tracker import Tracker

    src = open_events(input_path, **open_kwargs)
    if src.width is None or src.height is None:
        raise click.UsageError(
            f"{input_path}: the file does not say its sensor size; pass --width and --height")
    t0_us = parse_time_us(t_start, "--t-start") if t_start is not None else None
    t1_us = parse_time_us(t_end, "--t-end") if t_end is not None else None
    if t0_us is not None and t1_us is not None and t1_us <= t0_us:
        raise TrackFailure(f"--t-end {t_end} is not after --t-start {t_start}")
    region = parse_roi(roi, src.width, src.height) if roi else None

    def make_config(model_thr, model_validation):
        return tracking_config(config_path, preset, set_,
                               "rule" if no_classifier else "classifier",
                               threshold if threshold is not None else model_thr, sample_us,
                               model_validation)

    classify, cfg, vdesc = make_classify(model_path, no_classifier, make_config)
    tw, th = (region.width, region.height) if region else (src.width, src.height)
    tracker = Tracker(cfg, tw, th, on_invalid=on_invalid)
    sliced = SliceStats()
    chunks = _start(tracker, select_events(src, t0_us, t1_us, absolute_time, region, sliced))
    _skip_exit_collection()
    startup_wall = process_age_s()
    startup_cpu = time.process_time()

    bar = progress_bar(progress, getattr(src, "n_events", None), "tracking")
    outputs = _Outputs(output, lifecycle, summary, valid_only)
    worker = WorkerThread(outputs.consume, size=lambda it: it[0].nbytes + it[1].nbytes)
    w0, c0 = time.perf_counter(), time.process_time()
    try:
        def on_updates(upd) -> None:
            worker.put((shift_rows(upd.samples, region), shift_rows(upd.lifecycle, region)))

        run_offline(tracker, chunks, classify=classify, verdict_delay_events=verdict_delay_events,
                    on_updates=on_updates, on_chunk=bar.update)
    except BaseException:
        try:
            worker.close()
        except Exception:  # noqa: BLE001 - the tracking error is the one to report
            log.debug("writer error after a tracking error", exc_info=True)
        outputs.close()
        raise
    else:
        worker.close()  # raises the writer's error, if any
        outputs.finish()
    finally:
        outputs.close()
        bar.close()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    st = tracker.stats
    return {
        "input": str(input_path), "format": src.format, "width": src.width,
        "height": src.height, "events_read": sliced.read, "events": st["events_input"],
        "accepted": st["events"], "dropped": st["dropped"], "filtered": st["filtered"],
        "t_first_us": sliced.t_first_us, "t_start_us": sliced.t_start_us,
        "t_end_us": sliced.t_end_us,
        "roi": [region.x0, region.y0, region.x1, region.y1] if region else None,
        "startup_s": round(startup_wall, 3) if startup_wall is not None else None,
        "startup_cpu_s": round(startup_cpu, 3),
        "tracking_s": round(wall, 3), "tracking_cpu_s": round(cpu, 3),
        "events_per_s": round(st["events_input"] / wall, 1) if wall > 0 else None,
        "writer_peak_queued_bytes": worker.peak_pending_bytes,
        "validation": vdesc, "created": st["created"], "promoted": st["promoted"],
        "deleted": st["deleted"], "deleted_by_reason": st["deleted_by_reason"],
        "requests": st["requests"], "verdicts": st["verdicts_applied"],
        "rows": outputs.tracks.rows, "output": str(output),
        "summary_rows": outputs.summary.rows if outputs.summary is not None else None,
    }


def _echo_summary(s: dict) -> None:
    rate = (s["events_per_s"] or 0.0) / 1e6
    start = (f"; start-up {s['startup_s']:.2f} s (imports, kernel load)"
             if s["startup_s"] is not None else "")
    kept = (f" ({s['events']:,} of {s['events_read']:,} read in the slice/ROI)"
            if s["events"] != s["events_read"] else "")
    click.echo(
        f"{s['events']:,} events{kept} tracked in {s['tracking_s']:.2f} s "
        f"({rate:.2f} M events/s){start}; tracks created {s['created']}, promoted "
        f"{s['promoted']}, deleted {s['deleted']}; {s['rows']:,} rows -> {s['output']}"
        + (f"; dropped {s['dropped']} bad events" if s["dropped"] else "")
        + _filtered_text(s.get("filtered") or {}),
        err=True)


def _filtered_text(f: dict) -> str:
    """The input filters' counts for the one-line summary ("" when they are off)."""
    if not f:
        return ""
    return (f"; input filters dropped {f['refractory']:,} (refractory) + {f['hot_pixel']:,} "
            f"(hot pixels, {f['hot_pixels_now']} flagged at the end)")
