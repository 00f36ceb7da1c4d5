"""Start the whole pipeline locally (source, tracker, N workers, sink) and stop it cleanly.

Replays FILE once over an embedded zenoh network (peer mode, loopback endpoints only, multicast
off), waits until every event is processed and every pending verdict applied, and leaves
DIR/tracks.csv (the tracks.csv contract), DIR/lifecycle.csv, DIR/summary.json and DIR/logs/.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from aemot_core.errors import AemotError
from services.common.logs import setup_logging
from services.common.options import (
    field_option,
    preset_choice,
    reader_options,
    tracker_config_option,
    verdict_options,
)
from services.config import UpConfig as U
from services.source.live.cli import INPUT, INPUT_HELP

_EXISTING = click.Path(exists=True, dir_okay=False, path_type=Path)

#: every model field the command sets from an option of the same name
_FIELDS = ("input", "out_dir", "workers", "speed", "no_classifier", "verdict_mode",
           "verdict_delay_events", "verdict_max_lag_events", "preset", "width", "height",
           "input_format", "topic", "columns", "time_unit", "camera", "site", "model",
           "constant", "classifier_plugin", "tracker_impl", "threshold", "set_overrides",
           "sample_us", "publish_period_ms", "timeout_s", "append", "allow_loss",
           "time_jump", "max_time_jump_s", "sink_restarts", "hub_port", "viewer",
           "viewer_host", "viewer_port")


@click.command(name="up", context_settings={"help_option_names": ["-h", "--help"]})
@field_option(U, "input", type=INPUT, help=INPUT_HELP)
@reader_options
@field_option(U, "out_dir", type=click.Path(file_okay=False, path_type=Path))
@field_option(U, "workers")
@field_option(U, "speed")
@field_option(U, "no_classifier")
@verdict_options
@tracker_config_option(U, "tracker_config")
@field_option(U, "zenoh_config", type=_EXISTING)
@field_option(U, "preset", type=preset_choice())
@field_option(U, "model", type=_EXISTING)
@field_option(U, "constant")
@field_option(U, "classifier_plugin", metavar="MODULE:FACTORY",
              deprecated={"--classifier": "--classifier-plugin"})
@field_option(U, "tracker_impl", "--tracker-plugin", metavar="MODULE:FACTORY",
              deprecated={"--tracker-impl": "--tracker-plugin"})
@field_option(U, "threshold")
@field_option(U, "set_overrides", "--set", metavar="SECTION.KEY=VALUE")
@field_option(U, "sample_us")
@field_option(U, "camera")
@field_option(U, "site")
@field_option(U, "formats", "--output-format", help="Sink output format (repeatable; default "
                                                    "csv).",
              deprecated={"--format": "--output-format"})
@field_option(U, "publish_period_ms")
@field_option(U, "timeout_s", "--timeout")
@field_option(U, "append")
@field_option(U, "allow_loss")
@field_option(U, "time_jump")
@field_option(U, "max_time_jump_s")
@field_option(U, "sink_restarts")
@field_option(U, "hub_port")
@field_option(U, "viewer")
@field_option(U, "viewer_host")
@field_option(U, "viewer_port")
@click.option("-v", "--verbose", count=True, help="More log output (-v debug).")
@click.pass_context
def command(ctx: click.Context, tracker_config: Path | None, zenoh_config: Path | None,
            formats: tuple[str, ...], verbose: int, **options: Any) -> None:
    """Start the whole pipeline locally (source, tracker, N workers, sink) and stop it cleanly."""
    from services.source.service import parse_speed
    from services.up import run_up

    parent = int((ctx.obj or {}).get("verbose", 0)) if isinstance(ctx.obj, dict) else 0
    verbose = max(verbose, parent)
    setup_logging(verbose, "text", "up", "aemot")
    try:
        parse_speed(options["speed"])
        cfg = U(tracker_config=tracker_config, zenoh_config=zenoh_config,
                formats=tuple(formats) or ("csv",), verbose=verbose,
                **{k: options[k] for k in _FIELDS})
    except (AemotError, ValueError) as e:
        raise click.UsageError(str(e)) from e
    ctx.exit(run_up(cfg))


if __name__ == "__main__":
    command()
