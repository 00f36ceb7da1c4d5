"""The zenoh key layout (version 1) of every AEMOT stream, queryable and liveliness token.

::

    aemot/v1/<site>/<camera>/events                    EventBatch + EndOfStream   source  -> tracker
    aemot/v1/<site>/<camera>/tracks                    TrackUpdate + EndOfStream  tracker -> sinks, viewers
    aemot/v1/<site>/<camera>/lifecycle                 LifecycleUpdate + EndOfStream (high priority)
    aemot/v1/<site>/<camera>/ack/<stream>/<consumer>   Ack (credit flow control)  consumer -> publisher
    aemot/v1/<site>/classify/<worker>                  queryable: PatchRequest -> Verdicts (one per worker)
    aemot/v1/<site>/alive/<role>/<instance>            liveliness token held while the service runs
    aemot/v1/<site>/status/<role>/<instance>           queryable: -> ServiceStatus

* ``<site>``, ``<camera>``, ``<worker>``/``<instance>`` are single chunks of letters, digits,
  ``_``, ``-`` and ``.`` (no ``/``, no wildcards); ``<role>`` is one of :data:`ROLES`.
* Camera ids must not be one of :data:`RESERVED`, which are the site-level chunks.
* Workers are per site, not per camera: every tracker of a site shares the worker pool.
* Select with wildcards: ``aemot/v1/*/*/tracks`` (every camera's tracks), ``aemot/v1/lab/alive/**``.
  A remote viewer should subscribe to ``.../tracks`` and ``.../lifecycle`` only: zenoh routes on
  interest, and ``aemot/**`` would pull the whole event stream over the network.
"""

from __future__ import annotations

import re

from aemot_core.errors import ConfigError

PREFIX = "aemot/v1"
ROLES = ("source", "tracker", "classifier", "sink", "router", "up", "viewer", "cli")
RESERVED = ("classify", "alive", "status", "ctl")
STREAMS = ("events", "tracks", "lifecycle")

_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


def check_id(value: str, what: str) -> str:
    """Return ``value`` if it is a valid key chunk, else raise :class:`ConfigError`.

    Parameters
    ----------
    value : str
        Candidate id.
    what : str
        What the id names (used in the error message), e.g. ``"camera"``.
    """
    if not isinstance(value, str) or not _CHUNK.match(value):
        raise ConfigError(
            f"invalid {what} id {value!r}: use 1-64 characters from A-Z a-z 0-9 _ - . "
            f"(no '/', no wildcards)"
        )
    if what == "camera" and value in RESERVED:
        raise ConfigError(f"camera id {value!r} is reserved (one of {RESERVED}); pick another")
    return value


def _sel(value: str, what: str) -> str:
    """A chunk that may also be a wildcard (for subscriptions)."""
    if value in ("*", "**"):
        return value
    return check_id(value, what)


def events_key(site: str, camera: str) -> str:
    """Key of a camera's event batches."""
    return f"{PREFIX}/{_sel(site, 'site')}/{_sel(camera, 'camera')}/events"


def tracks_key(site: str, camera: str) -> str:
    """Key of a camera's track updates."""
    return f"{PREFIX}/{_sel(site, 'site')}/{_sel(camera, 'camera')}/tracks"


def lifecycle_key(site: str, camera: str) -> str:
    """Key of a camera's lifecycle updates."""
    return f"{PREFIX}/{_sel(site, 'site')}/{_sel(camera, 'camera')}/lifecycle"


def ack_key(site: str, camera: str, stream: str, consumer: str) -> str:
    """Key on which ``consumer`` acknowledges ``stream`` (``consumer`` may be ``*``)."""
    if stream not in STREAMS:
        raise ConfigError(f"unknown stream {stream!r}; one of {STREAMS}")
    return (f"{PREFIX}/{_sel(site, 'site')}/{_sel(camera, 'camera')}/ack/{stream}/"
            f"{_sel(consumer, 'consumer')}")


def classify_key(site: str, worker: str) -> str:
    """Queryable key of one classifier worker (``worker`` may be ``*``)."""
    return f"{PREFIX}/{_sel(site, 'site')}/classify/{_sel(worker, 'worker')}"


def alive_key(site: str, role: str, instance: str) -> str:
    """Liveliness token key (``role``/``instance`` may be ``*``)."""
    if role not in ROLES and role not in ("*", "**"):
        raise ConfigError(f"unknown role {role!r}; one of {ROLES}")
    return f"{PREFIX}/{_sel(site, 'site')}/alive/{role}/{_sel(instance, 'instance')}"


def status_key(site: str, role: str, instance: str) -> str:
    """Status queryable key (``role``/``instance`` may be ``*``)."""
    if role not in ROLES and role not in ("*", "**"):
        raise ConfigError(f"unknown role {role!r}; one of {ROLES}")
    return f"{PREFIX}/{_sel(site, 'site')}/status/{role}/{_sel(instance, 'instance')}"


def last_chunk(key: str) -> str:
    """The final chunk of a key (the instance id of an ``alive``/``classify`` key)."""
    return str(key).rsplit("/", 1)[-1]


def parse_camera_key(key: str) -> tuple[str, str, str]:
    """Split ``aemot/v1/<site>/<camera>/<stream>`` into ``(site, camera, stream)``.

    Raises
    ------
    ConfigError
        If the key does not follow the layout.
    """
    parts = str(key).split("/")
    if len(parts) != 5 or "/".join(parts[:2]) != PREFIX or parts[4] not in STREAMS:
        raise ConfigError(f"key {key!r} is not {PREFIX}/<site>/<camera>/<stream>")
    return parts[2], parts[3], parts[4]
