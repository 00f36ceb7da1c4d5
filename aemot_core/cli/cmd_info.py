"""Print an event file's format, sensor size, duration, event count and rate.

FILE is any event file that ``aemot`` reads (Prophesee RAW EVT 2.0/3.0, DAT, HDF5, AEDAT4,
ROS 1/2 bags, .npy, .npz, CSV/TXT). The file is streamed once (bounded memory), so this also
checks that it decodes to the end.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import click


def summarize(path: Path, **open_kwargs) -> dict:
    """Stream an event file once and return its summary.

    Parameters
    ----------
    path : pathlib.Path
        Event file or ROS 2 bag folder.
    **open_kwargs
        Passed to :func:`aemot_core.io.open_events`.

    Returns
    -------
    dict
        ``path``, ``format``, ``width``, ``height`` (px or None), ``n_events``,
        ``n_positive``, ``n_negative``, ``t_first_us``, ``t_last_us``, ``duration_s``,
        ``rate_ev_per_s`` (events / duration, None for fewer than 2 distinct times) and
        ``read_s`` (wall time of the pass).
    """
    from aemot_core.io import open_events

    t0 = time.perf_counter()
    src = open_events(path, **open_kwargs)
    n = n_pos = 0
    t_first = t_last = None
    for chunk in src:
        if chunk.size == 0:
            continue
        if t_first is None:
            t_first = int(chunk["t"][0])
        t_last = int(chunk["t"][-1])
        n += chunk.size
        n_pos += int((chunk["p"] > 0).sum())
    duration = (t_last - t_first) / 1e6 if t_first is not None else 0.0
    return {
        "path": str(path),
        "format": src.format,
        "width": src.width,
        "height": src.height,
        "n_events": n,
        "n_positive": n_pos,
        "n_negative": n - n_pos,
        "t_first_us": t_first,
        "t_last_us": t_last,
        "duration_s": duration,
        "rate_ev_per_s": n / duration if duration > 0 else None,
        "read_s": time.perf_counter() - t0,
    }


def format_summary(s: dict) -> str:
    """Human-readable lines for a :func:`summarize` result."""
    size = f"{s['width']} x {s['height']} px" if s["width"] and s["height"] else "unknown"
    rate = f"{s['rate_ev_per_s'] / 1e6:.3f} M events/s" if s["rate_ev_per_s"] else "n/a"
    span = (f"{s['t_first_us']} .. {s['t_last_us']} us" if s["t_first_us"] is not None
            else "no events")
    return "\n".join([
        f"file:        {s['path']}",
        f"format:      {s['format']}",
        f"sensor size: {size}",
        f"events:      {s['n_events']:,} ({s['n_positive']:,} ON / {s['n_negative']:,} OFF)",
        f"time:        {span}",
        f"duration:    {s['duration_s']:.6f} s",
        f"rate:        {rate}",
    ])


@click.command(name="info")
@click.argument("file", type=click.Path(exists=True, path_type=Path))
@click.option("--format", "fmt", default=None,
              help="Force the input format (npy, npz, csv, evt2, evt3, dat, aedat4, hdf5, "
                   "rosbag1, rosbag2) instead of detecting it.")
@click.option("--width", type=int, default=None, help="Sensor width in px if the file has none.")
@click.option("--height", type=int, default=None, help="Sensor height in px if the file has none.")
@click.option("--columns", default=None, help="CSV/array column order, e.g. t,x,y,p.")
@click.option("--time-unit", default="auto", show_default=True,
              type=click.Choice(["auto", "us", "ms", "s", "ns"]),
              help="Time unit of CSV/NumPy time columns.")
@click.option("--topic", default=None, help="ROS bag topic (default: the busiest event topic).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def command(file: Path, fmt: str | None, width: int | None, height: int | None,
            columns: str | None, time_unit: str, topic: str | None, as_json: bool) -> None:
    """Print an event file's format, sensor size, duration, event count and rate."""
    from aemot_core.errors import AemotError

    try:
        s = summarize(file, format=fmt, width=width, height=height, columns=columns,
                      time_unit=time_unit, topic=topic)
    except AemotError as e:
        raise click.ClickException(str(e)) from e
    click.echo(json.dumps(s, indent=2) if as_json else format_summary(s))
