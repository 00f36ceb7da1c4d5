"""Logging set-up for the services: configured once, from the CLI, with one verbosity flag.

Services are daemons whose log is their user interface, so the default level is INFO (start-up,
peers joining and leaving, periodic summaries, the one-line shutdown summary); ``-v`` turns on
DEBUG. ``--log-format json`` writes one JSON object per line with the ``extra`` fields of the
record (``role``, ``instance``, counters...), for log shippers.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from typing import Any

_STD = set(logging.LogRecord("", 0, "", 0, "", None, None).__dict__) | {"message", "asctime"}


class JsonFormatter(logging.Formatter):
    """One JSON object per record: ts, level, logger, msg plus any ``extra`` fields."""

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {
            "ts": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
            + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        for k, v in record.__dict__.items():
            if k not in _STD and not k.startswith("_"):
                out[k] = v if isinstance(v, (int, float, str, bool, type(None))) else str(v)
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out, separators=(",", ":"))


def setup_logging(verbose: int = 0, fmt: str = "text", role: str = "", instance: str = "") -> None:
    """Configure the root logger for a service process.

    Parameters
    ----------
    verbose : int
        0 = INFO, >= 1 = DEBUG.
    fmt : {"text", "json"}
        Line format.
    role, instance : str
        Shown in every text line (``role/instance``) and added to JSON lines.
    """
    level = logging.DEBUG if verbose >= 1 else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    if fmt == "json":
        handler.setFormatter(JsonFormatter())
    else:
        tag = f"{role}/{instance} " if role else ""
        handler.setFormatter(logging.Formatter(
            f"%(asctime)s %(levelname)s {tag}%(name)s: %(message)s"))

    class _Tag(logging.Filter):
        def filter(self, record: logging.LogRecord) -> bool:
            if role and not hasattr(record, "role"):
                record.role = role
                record.instance = instance
            return True

    handler.addFilter(_Tag())
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(handler)
    root.setLevel(level)
    # zenoh's Rust logger is bridged to Python logging under "zenoh"; keep it quiet unless -v.
    logging.getLogger("zenoh").setLevel(logging.INFO if verbose >= 2 else logging.WARNING)


def format_counts(counts: dict[str, Any]) -> str:
    """``k=v`` pairs for one-line summaries (floats with 3 significant decimals)."""
    parts = []
    for k, v in counts.items():
        if isinstance(v, float):
            parts.append(f"{k}={v:.3g}")
        elif isinstance(v, dict):
            parts.append(f"{k}={{{format_counts(v)}}}" if v else f"{k}={{}}")
        else:
            parts.append(f"{k}={v}")
    return " ".join(parts)
