"""Score a tracks.csv against a labelled scene or a real recording's ground truth.

Examples::

    aemot eval scenes/swarm tracks.csv
    aemot eval scenes/swarm tracks.csv --json-output result.json
    aemot eval scenes/swarm tracks.csv --json-output - --quiet          # JSON on stdout
    aemot eval benchmarks/real/traffic-davis346-aedat4 tracks.csv       # real recording GT
    aemot eval --gt my/gt.csv tracks.csv --dontcare my/dontcare.csv --gate-px 15

The first argument is a scene directory (``events.npy``, ``labels.npy``, ``gt.csv``,
``meta.json``; :mod:`aemot_core.sim.writer`) or a real recording's ground-truth directory
(``gt.csv`` without ``labels.npy``, optional ``dontcare.csv`` and ``meta.json``); ``--gt FILE``
names a real ground-truth file directly (then only TRACKS_CSV is positional). The matching rule
and every definition are in :mod:`aemot_core.evaluate`.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import click

from aemot_core.cli.options import progress_bar, progress_option
from aemot_core.errors import AemotError

log = logging.getLogger("aemot.cli")



@click.command(name="eval")
@click.argument("paths", nargs=-1, metavar="[SCENE_OR_GT_DIR] TRACKS_CSV",
                type=click.Path(exists=True))
@click.option("--gt", "gt_path", type=click.Path(exists=True),
              help="Ground truth of a real recording (gt.csv or its directory) instead of a "
                   "positional SCENE_OR_GT_DIR; dontcare.csv and meta.json beside it are used.")
@click.option("--dontcare", "dontcare_path", type=click.Path(exists=True, dir_okay=False),
              help="Don't-care areas (t_us,id,x,y,r_px) instead of the dontcare.csv beside "
                   "the real ground truth.")
@click.option("--json-output", "json_out", type=click.Path(dir_okay=False, allow_dash=True),
              help="Also write the full result as JSON to this file ('-' = stdout).")
@click.option("--json", "json_legacy", type=click.Path(dir_okay=False, allow_dash=True),
              hidden=True, help="Deprecated spelling of --json-output.")
@click.option("--period-ms", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Sample period of the precision/recall metric [default: 5 ms; a real "
                   "ground truth's meta.json may say eval_period_ms for short recordings].")
@click.option("--gate-px", type=click.FloatRange(min=0, min_open=True), default=None,
              help="One fixed matching gate (px) for every object (overrides --gate-min-px "
                   "and --gate-axis-factor).")
@click.option("--gate-min-px", type=float, default=10.0, show_default=True,
              help="Smallest matching gate.")
@click.option("--gate-axis-factor", type=float, default=None,
              help="Gate = max(gate-min-px, factor x object size): the semi-major axis of a "
                   "simulated object [default 2], the r_px of a real one [default 1].")
@click.option("--min-window-events", type=int, default=1, show_default=True,
              help="Labelled events an object needs in a window to count as labelled "
                   "(scenes only).")
@click.option("--max-track-age-ms", type=float, default=None,
              help="Oldest track row used at a sample (default: 1.5 x the row spacing).")
@click.option("--unlabelled-tracks", type=click.Choice(["ignore", "false"]), default="ignore",
              show_default=True,
              help="Tracks on existing objects that are not labelled (not visible) now.")
@click.option("--per-sample", is_flag=True, help="Include the per-sample series in the JSON.")
@click.option("-q", "--quiet", is_flag=True, help="No table on stdout.")
@progress_option
def command(paths: tuple[str, ...], gt_path: str | None, dontcare_path: str | None,
            json_out: str | None, json_legacy: str | None, period_ms: float,
            gate_px: float | None, gate_min_px: float, gate_axis_factor: float | None,
            min_window_events: int, max_track_age_ms: float | None, unlabelled_tracks: str,
            per_sample: bool, quiet: bool, progress: bool | None) -> None:
    """Score a tracks.csv against a labelled scene or a real recording's ground truth."""
    from aemot_core.evaluate import (evaluate, format_report, is_real_gt_dir, load_tracks,
                                     read_real_gt, settings_for)
    from aemot_core.sim import read_scene

    if json_legacy is not None:
        log.warning("--json is deprecated, use --json-output")
        if json_out is None:
            json_out = json_legacy
    if gt_path is not None:
        if len(paths) != 1:
            raise click.UsageError("with --gt give only TRACKS_CSV (e.g. aemot eval --gt "
                                   "gt.csv tracks.csv)")
        ref_path, tracks_csv = gt_path, paths[0]
    else:
        if len(paths) != 2:
            raise click.UsageError("expected SCENE_OR_GT_DIR TRACKS_CSV (or --gt GT_CSV "
                                   "TRACKS_CSV)")
        ref_path, tracks_csv = paths
    if gt_path is None and not Path(ref_path).is_dir():
        raise click.UsageError(f"{ref_path}: SCENE_OR_GT_DIR must be a directory; for a "
                               f"ground-truth file use --gt FILE TRACKS_CSV")
    if dontcare_path is not None and gt_path is None and not is_real_gt_dir(ref_path):
        raise click.UsageError("--dontcare applies to a real recording's ground truth only")
    try:
        real = gt_path is not None or is_real_gt_dir(ref_path)
        ref = (read_real_gt(ref_path, dontcare_path) if real
               else read_scene(ref_path, mmap=True))
        settings = settings_for(
            ref, period_ms=period_ms, gate_px=gate_px, gate_min_px=gate_min_px,
            gate_axis_factor=gate_axis_factor, min_window_events=min_window_events,
            max_track_age_us=None if max_track_age_ms is None else int(max_track_age_ms * 1000),
            unlabelled_tracks=unlabelled_tracks)
        tracks = load_tracks(tracks_csv)
        with progress_bar(progress, None, "scoring", unit="samples") as bar:
            done = [0]

            def on_samples(k: int, n: int) -> None:
                bar.total = n
                bar.update(k - done[0])
                done[0] = k

            res = evaluate(ref, tracks, settings, per_sample=per_sample, on_samples=on_samples)
    except AemotError as e:
        raise click.ClickException(str(e)) from e
    res["inputs"] = {"scene": ref_path, "tracks": tracks_csv}
    if not quiet:
        click.echo(format_report(res, ref_path, tracks_csv))
    if json_out:
        text = json.dumps(res, indent=2) + "\n"
        if json_out == "-":
            sys.stdout.write(text)
        else:
            with open(json_out, "w", encoding="utf-8") as fh:
                fh.write(text)
