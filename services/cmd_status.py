"""Query the health/status of running AEMOT services over zenoh (all, or one role / id).

Sends a get on aemot/v1/<site>/status/<role>/<id> (wildcards by default) and prints one line
per service (or the raw JSON with --json); exit code 1 when no service answered or one
reports unhealthy.
"""

from __future__ import annotations

import json
from typing import Any

import click

from services.common.logs import format_counts, setup_logging
from services.common.transport import TransportConfig, transport_options


def query_status(session: Any, site: str, role: str = "*", instance: str = "*",
                 timeout_s: float = 1.0) -> list[Any]:
    """Return the :class:`~schemas.messages.ServiceStatus` replies (bad replies skipped).

    Parameters
    ----------
    session : zenoh.Session
        Open session.
    site, role, instance : str
        Selection (``*`` = any).
    timeout_s : float
        How long to collect replies.
    """
    import zenoh

    from schemas import keys
    from schemas.codec import Decoder

    dec = Decoder("status")
    out = []
    replies = session.get(keys.status_key(site, role, instance), timeout=timeout_s,
                          target=zenoh.QueryTarget.ALL,
                          consolidation=zenoh.ConsolidationMode.NONE)
    for reply in replies:
        if reply.ok is not None:
            msg = dec(reply.ok.payload, "status", str(reply.ok.key_expr))
            if msg is not None:
                out.append(msg)
    return sorted(out, key=lambda m: (m.role, m.id))


@click.command(name="status", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--role", default="*", show_default=True, help="Role to query.")
@click.option("--target", "target_id", default="*", show_default=True,
              help="Instance id to query.")
@click.option("--timeout", default=1.0, show_default=True,
              type=click.FloatRange(min=0, min_open=True), help="Seconds to wait for replies.")
@click.option("--json", "as_json", is_flag=True, help="Print the replies as JSON lines.")
@transport_options("cli")
def command(role: str, target_id: str, timeout: float, as_json: bool,
            transport: TransportConfig, site: str, instance_id: str, verbose: int,
            log_format: str) -> None:
    """Query the health/status of running AEMOT services over zenoh."""
    from services.common.transport import open_session

    setup_logging(verbose, log_format, "cli", instance_id)
    session = open_session(transport)
    try:
        found = query_status(session, site, role, target_id, timeout)
    finally:
        session.close()
    for m in found:
        if as_json:
            click.echo(m.model_dump_json())
        else:
            click.echo(f"{m.role}/{m.id} {m.state} {'healthy' if m.healthy else 'UNHEALTHY'} "
                       f"up {m.uptime_s:.1f}s pid {m.pid}@{m.host} {format_counts(m.counters)}"
                       + (f" errors {json.dumps(m.errors)}" if m.errors else ""))
    if not found:
        click.echo(f"no service answered on site {site!r} within {timeout} s", err=True)
    raise SystemExit(0 if found and all(m.healthy for m in found) else 1)


if __name__ == "__main__":
    command()
