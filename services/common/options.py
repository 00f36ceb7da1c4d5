"""Click options shared by several service commands."""

from __future__ import annotations

from typing import Any, Callable

import click


def verdict_options(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``--verdict-mode``, ``--verdict-max-lag``, ``--verdict-delay`` (tracker and ``aemot up``).

    The command receives ``verdict_mode``, ``verdict_max_lag_events`` and
    ``verdict_delay_events``.
    """
    opts = [
        click.option("--verdict-mode", type=click.Choice(["sync", "asap"]), default="sync",
                     show_default=True,
                     help="sync: apply verdicts exactly where offline `aemot track` does (same "
                          "tracks; waits at window boundaries); asap: apply them when they "
                          "arrive (live cameras)."),
        click.option("--verdict-max-lag", "verdict_max_lag_events", default=None,
                     type=click.IntRange(1),
                     help="asap: apply every verdict at most this many events after its "
                          "request (waits for stragglers at multiples of it); default: never "
                          "wait."),
        click.option("--verdict-delay", "verdict_delay_events", default=1000, show_default=True,
                     type=click.IntRange(0), help="D: verdict window in events (sync mode)."),
    ]
    for opt in reversed(opts):
        fn = opt(fn)
    return fn
