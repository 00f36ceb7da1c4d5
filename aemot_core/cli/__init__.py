"""The ``aemot`` command: one entry point for every tool and service.

Sub-commands are discovered by file name and imported only when used, so that
``aemot track`` does not import zenoh and ``aemot --help`` stays fast:

* ``aemot_core/cli/cmd_<name>.py`` (offline tools) and ``services/cmd_<name>.py`` (services)
  each define a click command called ``command``; ``<name>`` with ``_`` -> ``-`` is the
  sub-command name;
* the first line of the module docstring is the one-line help shown by ``aemot --help``.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import logging
from pathlib import Path

import click

_PACKAGES = ("aemot_core.cli", "services")


def _command_modules() -> dict[str, str]:
    """Map sub-command name -> module name, from the ``cmd_*.py`` files on disk."""
    found: dict[str, str] = {}
    for package in _PACKAGES:
        try:
            spec = importlib.util.find_spec(package)
        except ModuleNotFoundError:
            continue
        if spec is None or not spec.submodule_search_locations:
            continue
        for location in spec.submodule_search_locations:
            for path in sorted(Path(location).glob("cmd_*.py")):
                name = path.stem[len("cmd_"):].replace("_", "-")
                found.setdefault(name, f"{package}.{path.stem}")
    return found


def _first_doc_line(module_name: str) -> str:
    spec = importlib.util.find_spec(module_name)
    if spec is None or spec.origin is None:
        return ""
    try:
        doc = ast.get_docstring(ast.parse(Path(spec.origin).read_text(encoding="utf-8")))
    except (OSError, SyntaxError):
        return ""
    return (doc or "").strip().splitlines()[0] if doc else ""


class LazyGroup(click.Group):
    """A click group whose sub-commands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(_command_modules())

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        module_name = _command_modules().get(name)
        if module_name is None:
            return None
        module = importlib.import_module(module_name)
        return getattr(module, "command")

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, _first_doc_line(mod)) for name, mod in sorted(_command_modules().items())]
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
