"""Convert any event file to .npy, .npz or .csv (what `aemot track` reads).

IN is any event file that ``aemot`` reads; OUT's extension picks the output: ``.npy``
(structured x, y, p, t - the layout ``aemot track`` reads), ``.npz`` (same, plus the sensor
size) or ``.csv``/``.txt`` (header x,y,p,t). Events are streamed in chunks, so files larger
than memory convert; ``--sort`` instead sorts the whole file in memory, for inputs whose
timestamps go back by more than a chunk.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import click

logger = logging.getLogger(__name__)


@click.command(name="convert")
@click.argument("input_path", metavar="IN", type=click.Path(exists=True, path_type=Path))
@click.argument("output_path", metavar="OUT", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--format", "fmt", default=None,
              help="Force the input format (npy, npz, csv, evt2, evt3, dat, aedat4, hdf5, "
                   "rosbag1, rosbag2) instead of detecting it.")
@click.option("--width", type=int, default=None, help="Sensor width in px if IN has none.")
@click.option("--height", type=int, default=None, help="Sensor height in px if IN has none.")
@click.option("--columns", default=None, help="CSV/array column order of IN, e.g. t,x,y,p.")
@click.option("--time-unit", default="auto", show_default=True,
              type=click.Choice(["auto", "us", "ms", "s", "ns"]),
              help="Time unit of CSV/NumPy time columns of IN.")
@click.option("--topic", default=None, help="ROS bag topic (default: the busiest event topic).")
@click.option("--chunk-events", default=1_000_000, show_default=True,
              help="Events per chunk while streaming (memory ~ 13 bytes x 4 x this).")
@click.option("--sort", "sort_all", is_flag=True,
              help="Load all events and sort them by time (stable) before writing.")
@click.option("-f", "--force", is_flag=True, help="Overwrite OUT if it exists.")
def command(input_path: Path, output_path: Path, fmt: str | None, width: int | None,
            height: int | None, columns: str | None, time_unit: str, topic: str | None,
            chunk_events: int, sort_all: bool, force: bool) -> None:
    """Convert any event file to .npy, .npz or .csv (what `aemot track` reads)."""
    import numpy as np

    from aemot_core.errors import AemotError
    from aemot_core.io import open_events, write_events
    from aemot_core.io._source import concat_events, take_events

    if output_path.exists() and not force:
        raise click.ClickException(f"{output_path} exists; pass --force to overwrite it")
    if output_path.resolve() == input_path.resolve():
        raise click.ClickException("IN and OUT are the same file")
    t0 = time.perf_counter()
    try:
        src = open_events(input_path, width=width, height=height, chunk_events=chunk_events,
                          format=fmt, columns=columns, time_unit=time_unit, topic=topic)
        if sort_all:
            parts = list(src.iter_file_order())
            chunks = []
            if parts:
                events = concat_events(parts)
                chunks = [take_events(events, np.argsort(events["t"], kind="stable"))]
            n = write_events(output_path, chunks, src.width, src.height)
        else:
            n = write_events(output_path, src, src.width, src.height)
    except AemotError as e:
        if output_path.exists():
            output_path.unlink()
        raise click.ClickException(str(e)) from e
    dt = time.perf_counter() - t0
    size = f"{src.width}x{src.height}" if src.width and src.height else "unknown size"
    click.echo(f"wrote {output_path}: {n:,} events ({src.format}, {size}) in {dt:.2f} s")
