"""Score a tracks.csv against a labelled scene: the paper's precision/recall, MOT metrics, latency.

Examples::

    aemot eval scenes/swarm tracks.csv
    aemot eval scenes/swarm tracks.csv --json result.json
    aemot eval scenes/swarm tracks.csv --json - --quiet        # JSON on stdout

The matching rule and every definition are in :mod:`aemot_core.evaluate`.
"""

from __future__ import annotations

import json
import sys

import click

from aemot_core.errors import AemotError


@click.command(name="eval")
@click.argument("scene_dir", type=click.Path(exists=True, file_okay=False))
@click.argument("tracks_csv", type=click.Path(exists=True, dir_okay=False))
@click.option("--json", "json_out", type=click.Path(dir_okay=False, allow_dash=True),
              help="Also write the full result as JSON to this file ('-' = stdout).")
@click.option("--period-ms", type=float, default=5.0, show_default=True,
              help="Sample period of the precision/recall metric.")
@click.option("--gate-min-px", type=float, default=10.0, show_default=True,
              help="Smallest matching gate.")
@click.option("--gate-axis-factor", type=float, default=2.0, show_default=True,
              help="Gate = max(gate-min-px, factor x semi-major axis).")
@click.option("--min-window-events", type=int, default=1, show_default=True,
              help="Labelled events an object needs in a window to count as labelled.")
@click.option("--max-track-age-ms", type=float, default=None,
              help="Oldest track row used at a sample (default: 1.5 x the row spacing).")
@click.option("--unlabelled-tracks", type=click.Choice(["ignore", "false"]), default="ignore",
              show_default=True,
              help="Tracks on existing objects that are not labelled in the window.")
@click.option("--per-sample", is_flag=True, help="Include the per-sample series in the JSON.")
@click.option("-q", "--quiet", is_flag=True, help="No table on stdout.")
def command(scene_dir: str, tracks_csv: str, json_out: str | None, period_ms: float,
            gate_min_px: float, gate_axis_factor: float, min_window_events: int,
            max_track_age_ms: float | None, unlabelled_tracks: str, per_sample: bool,
            quiet: bool) -> None:
    """Score a tracks.csv against a labelled scene: paper precision/recall, MOT, latency."""
    from aemot_core.evaluate import EvalSettings, evaluate, format_report, load_tracks
    from aemot_core.sim import read_scene

    try:
        settings = EvalSettings(
            period_us=int(round(period_ms * 1000)), gate_min_px=gate_min_px,
            gate_axis_factor=gate_axis_factor, min_window_events=min_window_events,
            max_track_age_us=None if max_track_age_ms is None else int(max_track_age_ms * 1000),
            unlabelled_tracks=unlabelled_tracks)  # type: ignore[arg-type]
        scene = read_scene(scene_dir, mmap=True)
        tracks = load_tracks(tracks_csv)
        res = evaluate(scene, tracks, settings, per_sample=per_sample)
    except AemotError as e:
        raise click.ClickException(str(e)) from e
    res["inputs"] = {"scene": scene_dir, "tracks": tracks_csv}
    if not quiet:
        click.echo(format_report(res, scene_dir, tracks_csv))
    if json_out:
        text = json.dumps(res, indent=2) + "\n"
        if json_out == "-":
            sys.stdout.write(text)
        else:
            with open(json_out, "w", encoding="utf-8") as fh:
                fh.write(text)
