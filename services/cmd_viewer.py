"""Serve a live web view of one camera's tracks (ellipses, ids, velocities, counters).

Subscribes to aemot/v1/<site>/<camera>/tracks and .../lifecycle (and, with --events, to the
events for a decimated preview) and serves a plain HTML/JS page that redraws them live
(Server-Sent Events, at most --max-fps frames per second, latest frame only).

Examples::

    aemot viewer                                   # local pipeline (hub tcp/127.0.0.1:7447)
    aemot viewer --events --port 8080              # with the event preview
    aemot viewer --host 0.0.0.0                    # reachable from other machines (trusted LAN)
    aemot viewer --mode client --connect tcp/edge-box:7447      # on a laptop, remote edge box

The page binds 127.0.0.1 by default: only this machine can open it. To look from another
machine, either bind every interface (--host 0.0.0.0; the page has no authentication, so only
on a trusted network, and open the firewall port) or keep the default and tunnel:
``ssh -L 8765:127.0.0.1:8765 edge-box``, then open http://127.0.0.1:8765/ locally. Without
--events the remote viewer pulls only tracks over the network (one event batch to learn the
sensor size, unless --width/--height are given).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from aemot_core.errors import AemotError
from services.common.logs import setup_logging
from services.common.runtime import cli_exit
from services.common.transport import transport_options


@click.command(name="viewer", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--camera", default="cam0", envvar="AEMOT_CAMERA", show_envvar=True,
              show_default=True, help="Camera id to show.")
@click.option("--host", default="127.0.0.1", envvar="AEMOT_VIEWER_HOST", show_envvar=True,
              show_default=True,
              help="HTTP bind address; 0.0.0.0 = every interface (no authentication!).")
@click.option("--port", default=8765, envvar="AEMOT_VIEWER_PORT", show_envvar=True,
              show_default=True, type=click.IntRange(0, 65535), help="HTTP port (0 = free port).")
@click.option("--port-fallback", is_flag=True, help="Use a free port if --port is taken.")
@click.option("--events/--no-events", default=False, show_default=True,
              help="Subscribe to the event stream for a decimated preview (pulls the full "
                   "stream over the network when remote).")
@click.option("--width", type=click.IntRange(1, 65535), default=None,
              help="Sensor width (default: from the event stream).")
@click.option("--height", type=click.IntRange(1, 65535), default=None,
              help="Sensor height (default: from the event stream).")
@click.option("--max-fps", default=30.0, show_default=True, type=click.FloatRange(1, 120),
              help="Highest frame rate pushed to each browser.")
@click.option("--window-ms", default=20.0, show_default=True, type=click.FloatRange(1, 1000),
              help="Event time shown by the preview.")
@click.option("--max-clients", default=32, show_default=True, type=click.IntRange(1),
              help="Most browsers at once.")
@click.option("--url-file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write the page URL to this file once serving.")
@click.option("--summary-json", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the shutdown summary to this JSON file.")
@transport_options("viewer")
def command(camera: str, host: str, port: int, port_fallback: bool, events: bool,
            width: int | None, height: int | None, max_fps: float, window_ms: float,
            max_clients: int, url_file: Path | None, summary_json: Path | None, transport: Any,
            site: str, instance_id: str, verbose: int, log_format: str) -> None:
    """Serve a live web view of one camera's tracks (ellipses, ids, velocities, counters).

    The page is at http://HOST:PORT/ (default http://127.0.0.1:8765/, this machine only). To
    open it from another machine either bind every interface with --host 0.0.0.0 (no
    authentication: trusted networks only) or keep the default and tunnel:

    \b
        ssh -L 8765:127.0.0.1:8765 <pipeline host>      # then open http://127.0.0.1:8765/

    Also served: /frame.json (the current frame), /healthz, /stream (Server-Sent Events).
    """
    from services.viewer.service import ViewerConfig, run_viewer

    setup_logging(verbose, log_format, "viewer", instance_id)
    if (width is None) != (height is None):
        raise click.UsageError("give both --width and --height, or neither")
    try:
        from schemas.keys import check_id

        check_id(camera, "camera")
        cfg = ViewerConfig(camera=camera, host=host, port=port, port_fallback=port_fallback,
                           events=events, width=width, height=height, max_fps=max_fps,
                           window_ms=window_ms, max_clients=max_clients, url_file=url_file)
    except (AemotError, ValueError) as e:
        raise click.UsageError(str(e)) from e
    cli_exit(run_viewer(cfg, transport, instance_id, site, summary_json))


if __name__ == "__main__":
    command()
