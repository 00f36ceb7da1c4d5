"""The flag naming scheme of every `aemot` sub-command, as a declared table (tests only).

One spelling, one meaning (``/work/briefs/flags.md``, README "Everyday commands"):

* :data:`MEANINGS`: what each shared spelling means, as a check on the click option (a flag or
  a value, the value's type and range, the help's subject). Wherever a command shows the
  spelling, the check must hold.
* :data:`REQUIRED`: which commands must show which spellings.
* :data:`RETIRED`: old spellings, never shown by ``--help`` (they stay as hidden aliases);
  ``--config`` is also retired from the service commands that take no tracker configuration.
* :data:`ALIASES`: old spelling -> new spelling per command: parsing the old one gives the
  same parameters as the new one, with one deprecation warning naming the new spelling.

The service commands, ``track`` and ``eval`` get the scheme from their own owners' code (the
transport options of every service live in ``services/common/transport.py``). While such a
command still shows an old spelling (:func:`relics`), its rows are expected to fail
(``xfail``, naming the relics); once it shows none, every row is checked strictly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import click

from aemot_core.config import PRESETS


def _help(o: click.Option) -> str:
    return (o.help or "").lower()


def _is_file_path(o: click.Option) -> bool:
    return isinstance(o.type, click.Path) and o.type.file_okay and not o.is_flag


def _int_range(o: click.Option, lo: int, hi: int | None) -> bool:
    t = o.type
    if not isinstance(t, click.IntRange):
        return False
    return t.min == lo and (hi is None or t.max == hi)


def _min_at_least(o: click.Option, lo: int) -> bool:
    t = o.type
    if isinstance(t, click.IntRange):
        return t.min is not None and t.min >= lo
    return False


@dataclass(frozen=True)
class Meaning:
    """What a shared spelling means: a description and a check of the click option."""

    what: str
    check: Callable[[click.Option], bool]


def _input_formats() -> set[str]:
    from aemot_core.io import FORMATS

    return set(FORMATS)


MEANINGS: dict[str, Meaning] = {
    "--config": Meaning(
        "the tracker configuration file (YAML/TOML/JSON)",
        lambda o: _is_file_path(o) and "tracker" in _help(o) and "zenoh" not in _help(o)),
    "--zenoh-config": Meaning(
        "the zenoh JSON5 configuration file",
        lambda o: _is_file_path(o) and "zenoh" in _help(o)),
    "--preset": Meaning(
        "a tracker preset, choices validated against aemot_core.config.PRESETS",
        lambda o: isinstance(o.type, click.Choice) and set(o.type.choices) == set(PRESETS)),
    "--scene": Meaning(
        "a simulator scene preset (demo)",
        lambda o: not o.is_flag and not isinstance(o.type, click.Path)),
    "--set": Meaning(
        "one SECTION.KEY=VALUE override, repeatable",
        lambda o: o.multiple and not o.is_flag),
    "--model": Meaning(
        "an ONNX classifier file",
        lambda o: _is_file_path(o) and "onnx" in _help(o)),
    "--classifier-plugin": Meaning(
        "a plug-in verdict source MODULE:FACTORY",
        lambda o: not o.is_flag and not isinstance(o.type, click.Path)
        and "MODULE:FACTORY" in f"{o.metavar or ''} {o.help or ''}"),
    "--tracker-plugin": Meaning(
        "a plug-in tracker core MODULE:FACTORY",
        lambda o: not o.is_flag and not isinstance(o.type, click.Path)
        and "MODULE:FACTORY" in f"{o.metavar or ''} {o.help or ''}"),
    "--verdict-delay-events": Meaning(
        "the verdict window in events (an integer >= 0)",
        lambda o: not o.is_flag and _min_at_least(o, 0)),
    "--input-format": Meaning(
        "the input event-file format (a reader name of aemot_core.io.FORMATS)",
        lambda o: not o.is_flag and isinstance(o.type, click.Choice)
        and set(o.type.choices) == _input_formats()),
    "--topic": Meaning("the ROS bag topic", lambda o: not o.is_flag and "topic" in _help(o)),
    "--columns": Meaning("the CSV/array column order",
                         lambda o: not o.is_flag and "column" in _help(o)),
    "--time-unit": Meaning(
        "the time unit of CSV/NumPy time columns",
        lambda o: isinstance(o.type, click.Choice)
        and set(o.type.choices) == {"auto", "us", "ms", "s", "ns"}),
    "--width": Meaning("the sensor width in px, 1..65535",
                       lambda o: _int_range(o, 1, 65535)),
    "--height": Meaning("the sensor height in px, 1..65535",
                        lambda o: _int_range(o, 1, 65535)),
    "--output-format": Meaning(
        "the output file format, csv and/or parquet",
        lambda o: isinstance(o.type, click.Choice)
        and set(o.type.choices) <= {"csv", "parquet"}),
    "--output": Meaning(
        "the one output file or scene directory (-o/--output PATH)",
        lambda o: isinstance(o.type, click.Path) and not o.is_flag and "-o" in o.opts),
    "--out-dir": Meaning(
        "an output directory of many files",
        lambda o: isinstance(o.type, click.Path) and not o.type.file_okay),
    "--json": Meaning("a flag: print JSON on stdout", lambda o: o.is_flag),
    "--json-output": Meaning("a JSON file to write",
                             lambda o: isinstance(o.type, click.Path) and not o.is_flag),
    "--summary-json": Meaning("the run summary JSON file to write",
                              lambda o: isinstance(o.type, click.Path) and not o.is_flag),
    "--verbose": Meaning("-v/--verbose, counted: more log output",
                         lambda o: o.count and "-v" in o.opts),
    "--progress": Meaning("--progress/--no-progress: a progress bar",
                          lambda o: o.is_flag and o.secondary_opts == ["--no-progress"]),
}

#: Commands that read an event file: the reader options.
READERS = ("info", "convert", "track", "render", "patches", "up", "source")
READER_FLAGS = ("--input-format", "--topic", "--columns", "--time-unit", "--width", "--height")
#: Commands with a tracker configuration.
TRACKER_CONFIG = ("track", "config", "patches", "up", "tracker")
#: Service commands that talk zenoh.
ZENOH = ("source", "tracker", "classifier", "sink", "viewer", "router", "status")
#: Zenoh service commands without a tracker configuration (--config is retired there).
ZENOH_ONLY = ("source", "classifier", "sink", "viewer", "router", "status")

REQUIRED: dict[str, tuple[str, ...]] = {}
for _cmd in READERS:
    REQUIRED[_cmd] = REQUIRED.get(_cmd, ()) + READER_FLAGS
for _cmd in TRACKER_CONFIG:
    REQUIRED[_cmd] = REQUIRED.get(_cmd, ()) + ("--config", "--preset", "--set")
for _cmd in ZENOH:
    REQUIRED[_cmd] = REQUIRED.get(_cmd, ()) + ("--zenoh-config",)
for _cmd in ("track", "simulate", "render", "patches", "train-classifier", "convert"):
    REQUIRED[_cmd] = REQUIRED.get(_cmd, ()) + ("--output",)
for _cmd in ("up", "sink", "demo"):
    REQUIRED[_cmd] = REQUIRED.get(_cmd, ()) + ("--out-dir",)
for _cmd in ("track", "convert", "patches", "render", "info", "simulate", "eval"):
    REQUIRED[_cmd] = REQUIRED.get(_cmd, ()) + ("--progress",)
REQUIRED["demo"] += ("--scene",)

#: Old spellings: never shown by --help anywhere.
RETIRED = ("--tracker-config", "--classifier", "--tracker-impl", "--verdict-delay", "--format",
           "--out")

#: Commands whose flags come (partly) from another engineer's code: expected to fail while
#: they show relics of the old spellings (see the module docstring).
OTHERS = ("track", "eval", "up", "source", "tracker", "classifier", "sink", "viewer", "router",
          "status")


def relics(name: str, cmd: click.Command) -> list[str]:
    """Old-scheme spellings ``cmd`` still shows (empty once the scheme is applied)."""
    shown = {s: p for p in cmd.params if isinstance(p, click.Option) and not p.hidden
             for s in p.opts + p.secondary_opts}
    out = [s for s in RETIRED if s in shown]
    if name in ZENOH_ONLY and "--config" in shown:
        out.append("--config (zenoh)")
    if "--json" in shown and not shown["--json"].is_flag:
        out.append("--json FILE")
    return out


@dataclass(frozen=True)
class Alias:
    """``old`` argv parses like ``new`` argv in ``command`` (values: placeholders filled by
    the test: ``{yaml}``, ``{json5}``, ``{onnx}``, ``{json}``, ``{out}``)."""

    command: str
    old: tuple[str, ...]
    new: tuple[str, ...]


ALIASES: tuple[Alias, ...] = (
    Alias("info", ("--format", "csv"), ("--input-format", "csv")),
    Alias("convert", ("--format", "csv"), ("--input-format", "csv")),
    Alias("render", ("--out", "{out}.png"), ("--output", "{out}.png")),
    Alias("simulate", ("--out", "{out}"), ("--output", "{out}")),
    Alias("demo", ("--preset", "swarm"), ("--scene", "swarm")),
    Alias("config", ("--tracker-config", "{yaml}"), ("--config", "{yaml}")),
    Alias("patches", ("--tracker-config", "{yaml}"), ("--config", "{yaml}")),
    Alias("track", ("--tracker-config", "{yaml}"), ("--config", "{yaml}")),
    Alias("track", ("--classifier", "{onnx}"), ("--model", "{onnx}")),
    Alias("up", ("--tracker-config", "{yaml}"), ("--config", "{yaml}")),
    Alias("up", ("--classifier", "pkg.mod:make"), ("--classifier-plugin", "pkg.mod:make")),
    Alias("up", ("--tracker-impl", "pkg.mod:make"), ("--tracker-plugin", "pkg.mod:make")),
    Alias("up", ("--verdict-delay", "7"), ("--verdict-delay-events", "7")),
    Alias("up", ("--format", "parquet"), ("--output-format", "parquet")),
    Alias("tracker", ("--tracker-config", "{yaml}"), ("--config", "{yaml}")),
    Alias("tracker", ("--config", "{json5}"), ("--zenoh-config", "{json5}")),
    Alias("tracker", ("--verdict-delay", "7"), ("--verdict-delay-events", "7")),
    Alias("tracker", ("--tracker-impl", "pkg.mod:make"), ("--tracker-plugin", "pkg.mod:make")),
    Alias("classifier", ("--classifier", "pkg.mod:make"),
          ("--classifier-plugin", "pkg.mod:make")),
    Alias("sink", ("--format", "parquet"), ("--output-format", "parquet")),
    Alias("eval", ("--json", "{json}"), ("--json-output", "{json}")),
    *(Alias(c, ("--config", "{json5}"), ("--zenoh-config", "{json5}")) for c in ZENOH_ONLY),
)
