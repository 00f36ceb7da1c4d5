"""The ``aemot`` command: one entry point for every tool and service.

Sub-commands are loaded lazily from ``COMMANDS`` (``name -> "module:attribute"``), so that
``aemot track`` does not import zenoh and ``aemot --help`` stays fast. Each module owns its
command; add one line here to register a new one.
"""

from __future__ import annotations

import importlib
import logging

import click

COMMANDS: dict[str, str] = {
    "track": "aemot_core.cli.track:track",
}

HELP: dict[str, str] = {
    "track": "Track objects in an event file offline and write tracks.csv.",
}


class LazyGroup(click.Group):
    """A click group whose sub-commands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        target = COMMANDS.get(name)
        if target is None:
            return None
        module_name, attr = target.split(":")
        module = importlib.import_module(module_name)
        return getattr(module, attr)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, HELP.get(name, "")) for name in self.list_commands(ctx)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


def configure_logging(verbose: int) -> None:
    """Configure logging once, from the CLI only (``-v`` info, ``-vv`` debug)."""
    level = logging.WARNING if verbose <= 0 else logging.INFO if verbose == 1 else logging.DEBUG
    logging.basicConfig(
        level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s", force=True
    )


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("-v", "--verbose", count=True, help="More log output (-v info, -vv debug).")
@click.version_option(package_name="aemot")
@click.pass_context
def main(ctx: click.Context, verbose: int) -> None:
    """AEMOT: asynchronous multi-object tracking with an event camera."""
    configure_logging(verbose)
    ctx.ensure_object(dict)
    ctx.obj["verbose"] = verbose
