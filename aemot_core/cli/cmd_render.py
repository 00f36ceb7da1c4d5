"""Draw event frames with ground truth and tracks to a PNG, or an animated GIF.

Examples::

    aemot render scenes/swarm --tracks tracks.csv -o frame.png --t-ms 1500
    aemot render scenes/swarm --tracks tracks.csv -o swarm.gif --start-ms 1000 --end-ms 1500
    aemot render scenes/sparse -o labels.png --t-ms 500 --color label --scale 2
    aemot render recording.raw -o frame.png --t-ms 200 --window-ms 10

INPUT is a scene directory (events, labels, ground truth) or any event file ``aemot`` reads.
Valid tracks are red, candidates orange, ground truth green; track ellipses have semi-axes
``--sigma-scale`` x (lambda1, lambda2). See :mod:`aemot_core.render`.
"""

from __future__ import annotations

from pathlib import Path

import click

from aemot_core.errors import AemotError, InputError


def _load(input_path: str):
    """(events, labels or None, gt or None, width, height) from a scene dir or an event file."""

    p = Path(input_path)
    if p.is_dir() and (p / "events.npy").is_file() and (p / "gt.csv").is_file():
        from aemot_core.sim import read_scene

        sc = read_scene(p, mmap=True)
        return sc.events, sc.labels, sc.gt, sc.width, sc.height
    from aemot_core.io import read_events

    ev, meta = read_events(p)
    width = getattr(meta, "width", None) if not isinstance(meta, dict) else meta.get("width")
    height = getattr(meta, "height", None) if not isinstance(meta, dict) else meta.get("height")
    if width is None or height is None:
        width = int(ev["x"].max()) + 1 if ev.size else 1
        height = int(ev["y"].max()) + 1 if ev.size else 1
    return ev, None, None, int(width), int(height)


@click.command(name="render")
@click.argument("input_path", metavar="INPUT", type=click.Path(exists=True))
@click.option("-o", "--out", "out_path", required=True, type=click.Path(dir_okay=False),
              help="Output .png (one frame) or .gif (animation).")
@click.option("--tracks", "tracks_csv", type=click.Path(exists=True, dir_okay=False),
              help="tracks.csv to overlay.")
@click.option("--t-ms", type=float, default=None, help="Frame time for a PNG (default: middle).")
@click.option("--window-ms", type=float, default=5.0, show_default=True,
              help="Events shown: (t - window, t].")
@click.option("--start-ms", type=float, default=None, help="GIF start (default: 0).")
@click.option("--end-ms", type=float, default=None, help="GIF end (default: start + 500 ms).")
@click.option("--frame-ms", type=float, default=10.0, show_default=True,
              help="GIF: event time between frames.")
@click.option("--playback", type=float, default=0.1, show_default=True,
              help="GIF: playback speed relative to real time.")
@click.option("--scale", type=click.IntRange(1, 16), default=1, show_default=True)
@click.option("--crop", type=str, default=None, metavar="X0,Y0,X1,Y1", help="Region, px.")
@click.option("--color", type=click.Choice(["polarity", "label"]), default="polarity",
              show_default=True, help="Event colours (label: per object id; scenes only).")
@click.option("--no-gt", is_flag=True, help="Do not draw ground truth.")
@click.option("--no-candidates", is_flag=True, help="Do not draw candidate tracks.")
@click.option("--no-ids", is_flag=True, help="Do not write track ids.")
@click.option("--sigma-scale", type=float, default=2.0, show_default=True,
              help="Track ellipse semi-axes = this x lambda.")
def command(input_path: str, out_path: str, tracks_csv: str | None, t_ms: float | None,
            window_ms: float, start_ms: float | None, end_ms: float | None, frame_ms: float,
            playback: float, scale: int, crop: str | None, color: str, no_gt: bool,
            no_candidates: bool, no_ids: bool, sigma_scale: float) -> None:
    """Draw event frames with ground truth and tracks to a PNG, or an animated GIF."""
    from aemot_core.render import render_frame, save_gif

    try:
        events, labels, gt, width, height = _load(input_path)
        tracks = None
        if tracks_csv:
            from aemot_core.evaluate import load_tracks

            tracks = load_tracks(tracks_csv)
        box = None
        if crop:
            try:
                box = tuple(int(v) for v in crop.split(","))
            except ValueError as e:
                raise InputError(f"--crop {crop!r}: expected X0,Y0,X1,Y1 integers") from e
            if len(box) != 4:
                raise InputError(f"--crop {crop!r}: expected 4 numbers")
        t_last = int(events["t"][-1]) if len(events) else 0
        kw = {"labels": labels, "gt": None if no_gt else gt, "tracks": tracks, "scale": scale,
                  "crop": box, "color": color, "sigma_scale": sigma_scale, "show_ids": not no_ids,
                  "show_candidates": not no_candidates}
        window_us = int(round(window_ms * 1000))
        if out_path.lower().endswith(".gif"):
            t0 = 0.0 if start_ms is None else start_ms
            t1 = t0 + 500.0 if end_ms is None else end_ms
            if t1 <= t0:
                raise InputError(f"--end-ms ({t1}) must be after --start-ms ({t0})")
            frames = []
            t = t0 + frame_ms
            while t <= t1 + 1e-9:
                frames.append(render_frame(events, width, height, int(round(t * 1000)),
                                           window_us, **kw))
                t += frame_ms
            save_gif(frames, out_path, frame_duration_ms=int(round(frame_ms / playback)))
            click.echo(f"{out_path}: {len(frames)} frames, {t0:g}-{t1:g} ms")
        else:
            t_us = int(round(t_ms * 1000)) if t_ms is not None else t_last // 2
            img = render_frame(events, width, height, t_us, window_us, **kw)
            img.save(out_path)
            click.echo(f"{out_path}: frame at {t_us / 1000:g} ms, {img.width}x{img.height}")
    except AemotError as e:
        raise click.ClickException(str(e)) from e
