"""Run a zenoh router (the hub of an edge box) for the AEMOT services.

Default: listen on tcp/127.0.0.1:7447, where every service connects by default; add
--listen tcp/<lan-ip>:7447 (or a TLS endpoint via --config) to let remote machines in.
"""

from __future__ import annotations

from pathlib import Path

import click

from services.common.logs import setup_logging
from services.common.runtime import cli_exit, run_service
from services.common.transport import TransportConfig, transport_options


@click.command(name="router", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--summary-json", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the shutdown summary to this JSON file.")
@transport_options("router")
def command(summary_json: Path | None, transport: TransportConfig, site: str,
            instance_id: str, verbose: int, log_format: str) -> None:
    """Run a zenoh router (the hub of an edge box) for the AEMOT services."""
    from services.router import RouterConfig, main

    setup_logging(verbose, log_format, "router", instance_id)
    if transport.mode is None and transport.config_file is None:
        transport = transport.model_copy(update={"mode": "router"})
    cli_exit(run_service(main, RouterConfig(), transport, "router", instance_id, site, "",
                         summary_json))


if __name__ == "__main__":
    command()
