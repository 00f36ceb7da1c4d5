"""Track one camera's event stream from zenoh; publish track updates and lifecycle events.

Subscribes to aemot/v1/<site>/<camera>/events, runs the tracker core, publishes
.../tracks (batched samples) and .../lifecycle (at once, high priority), and sends patch
requests to the live classifier workers, applying the verdicts deterministically (sync, as
offline `aemot track`) or as soon as they arrive (asap).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from aemot_core.errors import AemotError
from services.common.logs import setup_logging
from services.common.options import verdict_options
from services.common.runtime import cli_exit, run_service
from services.common.transport import transport_options


@click.command(name="tracker", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--camera", default="cam0", envvar="AEMOT_CAMERA", show_envvar=True,
              show_default=True, help="Camera id.")
@click.option("--tracker-config", "core_config", type=click.Path(exists=True, dir_okay=False,
              path_type=Path), default=None, help="Tracker configuration (YAML/TOML).")
@click.option("--preset", default="bees", show_default=True, help="Configuration preset.")
@click.option("--no-classifier", is_flag=True,
              help="Validate candidates with the without-classifier rule (no patch requests).")
@click.option("--threshold", type=click.FloatRange(0, 1), default=None,
              help="Verdict threshold (default: the model's metadata threshold).")
@click.option("--model", "model_path", type=click.Path(exists=True, dir_okay=False,
              path_type=Path), default=None,
              help="The workers' ONNX model, read for its threshold (default: packaged model).")
@click.option("--set", "set_overrides", multiple=True, metavar="SECTION.KEY=VALUE",
              help="Override one tracker config value (repeatable).")
@click.option("--sample-us", type=click.IntRange(1), default=None,
              help="Track sample period in event time (µs).")
@verdict_options
@click.option("--verdict-timeout", default=10.0, show_default=True,
              type=click.FloatRange(min=0, min_open=True),
              help="Longest wait for a window's verdicts (sync mode).")
@click.option("--request-timeout", default=2.0, show_default=True,
              type=click.FloatRange(min=0, min_open=True),
              help="Per-request timeout before retrying on another worker.")
@click.option("--max-in-flight", default=4, show_default=True, type=click.IntRange(1),
              help="Requests in flight per worker.")
@click.option("--publish-period-ms", default=10.0, show_default=True, type=click.FloatRange(0),
              help="Track-update publish period (0 = after every event batch).")
@click.option("--tracks-window", type=click.IntRange(1), default=None,
              help="Wait when a track sink is this many messages behind (default: sinks never "
                   "slow the tracker).")
@click.option("--wait-workers", default=0, show_default=True, type=click.IntRange(0),
              help="Wait for this many classifier workers before tracking.")
@click.option("--wait-subscribers", default=0, show_default=True, type=click.IntRange(0),
              help="Wait for this many track sinks before tracking.")
@click.option("--wait-timeout", default=30.0, show_default=True,
              type=click.FloatRange(min=0, min_open=True), help="Longest of those waits.")
@click.option("--drain-timeout", default=30.0, show_default=True, type=click.FloatRange(0),
              help="At end of stream: longest wait for verdicts and sink acknowledgements.")
@click.option("--exit-on-eos", is_flag=True, help="Exit when the input stream ends.")
@click.option("--source-grace-s", default=10.0, show_default=True, type=click.FloatRange(0),
              help="A source that vanished mid-stream may come back (same --id) and continue "
                   "within this long; then its stream ends (reason=error).")
@click.option("--width", type=click.IntRange(1, 65535), default=None,
              help="Sensor width if the stream does not say.")
@click.option("--height", type=click.IntRange(1, 65535), default=None,
              help="Sensor height if the stream does not say.")
@click.option("--tracker-impl", default="aemot_core.tracker:Tracker", show_default=True,
              help="module:factory of the tracker core (plug-in point).")
@click.option("--summary-json", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the shutdown summary to this JSON file.")
@transport_options("tracker")
def command(camera: str, core_config: Path | None, preset: str, no_classifier: bool,
            threshold: float | None, model_path: Path | None, set_overrides: tuple[str, ...],
            sample_us: int | None,
            verdict_mode: str, verdict_delay_events: int, verdict_max_lag_events: int | None,
            verdict_timeout: float,
            request_timeout: float, max_in_flight: int, publish_period_ms: float,
            tracks_window: int | None,
            wait_workers: int, wait_subscribers: int, wait_timeout: float,
            drain_timeout: float, exit_on_eos: bool, source_grace_s: float,
            width: int | None, height: int | None,
            tracker_impl: str, summary_json: Path | None, transport: Any, site: str,
            instance_id: str, verbose: int, log_format: str) -> None:
    """Track one camera's event stream from zenoh; publish track updates and lifecycle events."""
    from services.tracker.service import TrackerServiceConfig, main

    setup_logging(verbose, log_format, "tracker", instance_id)
    try:
        cfg = TrackerServiceConfig(
            camera=camera, core_config=core_config, preset=preset,
            validation="rule" if no_classifier else "classifier", threshold=threshold,
            model_path=model_path, set_overrides=set_overrides, sample_us=sample_us,
            tracker_impl=tracker_impl,
            width=width, height=height, verdict_mode=verdict_mode,
            verdict_delay_events=verdict_delay_events, verdict_timeout_s=verdict_timeout,
            verdict_max_lag_events=verdict_max_lag_events,
            request_timeout_s=request_timeout, max_in_flight=max_in_flight,
            publish_period_ms=publish_period_ms, tracks_window=tracks_window,
            wait_workers=wait_workers,
            wait_subscribers=wait_subscribers, wait_timeout_s=wait_timeout,
            drain_timeout_s=drain_timeout, exit_on_eos=exit_on_eos,
            source_grace_s=source_grace_s)
    except (AemotError, ValueError) as e:
        raise click.UsageError(str(e)) from e
    cli_exit(run_service(main, cfg, transport, "tracker", instance_id, site, camera,
                         summary_json))


if __name__ == "__main__":
    command()
