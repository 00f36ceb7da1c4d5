"""Write track streams from zenoh to files (tracks.csv contract, Parquet) with a live summary.

Subscribes to aemot/v1/<site>/<camera>/tracks and .../lifecycle (site and camera may be *),
from the local box or a remote one, rotates and flushes files, and logs tracks, rates and
event-to-track latency every few seconds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from aemot_core.errors import AemotError
from services.common.logs import setup_logging
from services.common.runtime import cli_exit, run_service
from services.common.transport import transport_options
from services.sink.writers import PART_ROW_GROUPS


@click.command(name="sink", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--out-dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Output directory.")
@click.option("--camera", default="cam0", envvar="AEMOT_CAMERA", show_envvar=True,
              show_default=True, help="Camera id, or '*' for every camera.")
@click.option("--from-site", "site_filter", default=None,
              help="Site to subscribe to (default --site; '*' = every site).")
@click.option("--format", "formats", multiple=True, type=click.Choice(["csv", "parquet"]),
              help="Output format (repeatable; default csv).")
@click.option("--valid-only", is_flag=True, help="Write only valid rows to the tracks files.")
@click.option("--no-lifecycle", is_flag=True, help="Do not subscribe to / write lifecycle rows.")
@click.option("--rotate-rows", type=click.IntRange(1), default=None,
              help="Start a new file part after this many rows.")
@click.option("--rotate-s", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Start a new file part after this many seconds.")
@click.option("--flush-s", default=1.0, show_default=True,
              type=click.FloatRange(min=0, min_open=True), help="Parquet row-group period.")
@click.option("--part-row-groups", default=PART_ROW_GROUPS, show_default=True,
              type=click.IntRange(1),
              help="Start a new Parquet part after this many row groups (the open part's "
                   "footer metadata, ~15 KB a row group, is held in memory until it closes).")
@click.option("--summary-s", default=5.0, show_default=True,
              type=click.FloatRange(min=0, min_open=True), help="Live summary period.")
@click.option("--stall-s", default=5.0, show_default=True,
              type=click.FloatRange(min=0, min_open=True),
              help="Report a started stream as stalled (status unhealthy) after this long "
                   "without a message.")
@click.option("--exit-on-eos", default=0, show_default=True, type=click.IntRange(0),
              help="Exit after this many streams ended (0 = run until stopped).")
@click.option("--summary-json", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the shutdown summary to this JSON file.")
@transport_options("sink")
def command(out_dir: Path, camera: str, site_filter: str | None, formats: tuple[str, ...],
            valid_only: bool, no_lifecycle: bool, rotate_rows: int | None,
            rotate_s: float | None, flush_s: float, part_row_groups: int, summary_s: float,
            stall_s: float, exit_on_eos: int,
            summary_json: Path | None, transport: Any, site: str, instance_id: str,
            verbose: int, log_format: str) -> None:
    """Write track streams from zenoh to files (tracks.csv contract, Parquet)."""
    from services.sink.service import SinkConfig, main

    setup_logging(verbose, log_format, "sink", instance_id)
    try:
        cfg = SinkConfig(camera=camera, site_filter=site_filter, out_dir=out_dir,
                         formats=tuple(formats) or ("csv",), valid_only=valid_only,
                         lifecycle=not no_lifecycle, rotate_rows=rotate_rows, rotate_s=rotate_s,
                         flush_s=flush_s, part_row_groups=part_row_groups,
                         summary_s=summary_s, stall_s=stall_s,
                         exit_on_eos=exit_on_eos)
    except (AemotError, ValueError) as e:
        raise click.UsageError(str(e)) from e
    cli_exit(run_service(main, cfg, transport, "sink", instance_id, site, "", summary_json))


if __name__ == "__main__":
    command()
