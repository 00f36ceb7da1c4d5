"""Run a classifier worker: answer patch requests with onnxruntime verdicts over zenoh.

Declares the queryable aemot/v1/<site>/classify/<id> plus a liveliness token; start as many
workers as you like, on any machine: trackers spread their requests over the live ones.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from aemot_core.errors import AemotError
from services.common.logs import setup_logging
from services.common.runtime import cli_exit, run_service
from services.common.transport import transport_options


@click.command(name="classifier", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--model", "model_path", type=click.Path(exists=True, dir_okay=False,
              path_type=Path), default=None, help="ONNX model (default: the packaged model).")
@click.option("--constant", type=click.FloatRange(0, 1), default=None,
              help="Answer this probability for every patch (control / A-B runs).")
@click.option("--classifier", "plugin", default=None, metavar="MODULE:FACTORY",
              help="Plug-in verdict source: a factory returning an object with predict().")
@click.option("--threads", default=1, show_default=True, type=click.IntRange(1, 64),
              help="onnxruntime intra-op threads.")
@click.option("--max-batch", default=256, show_default=True, type=click.IntRange(1),
              help="Most queries per inference call.")
@click.option("--batch-wait-ms", default=0.0, show_default=True, type=click.FloatRange(0),
              help="Linger for more queries before an inference call.")
@click.option("--summary-json", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the shutdown summary to this JSON file.")
@transport_options("classifier")
def command(model_path: Path | None, constant: float | None, plugin: str | None, threads: int,
            max_batch: int, batch_wait_ms: float, summary_json: Path | None, transport: Any,
            site: str, instance_id: str, verbose: int, log_format: str) -> None:
    """Run a classifier worker: answer patch requests with onnxruntime verdicts over zenoh."""
    from services.classifier.worker import WorkerConfig, main

    setup_logging(verbose, log_format, "classifier", instance_id)
    try:
        cfg = WorkerConfig(model_path=model_path, constant=constant, classifier=plugin,
                           threads=threads, max_batch=max_batch, batch_wait_ms=batch_wait_ms)
    except (AemotError, ValueError) as e:
        raise click.UsageError(str(e)) from e
    cli_exit(run_service(main, cfg, transport, "classifier", instance_id, site, "",
                         summary_json))


if __name__ == "__main__":
    command()
