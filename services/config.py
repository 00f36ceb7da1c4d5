"""Configuration models of the services: every service option and its default, declared once.

Each service's ``main(cfg, session, stop, rt)`` takes one of these frozen pydantic models. The
click options of the service commands (``services/cmd_<role>.py``) are generated from the
fields below (:func:`services.common.options.field_option`: default, range, choices and help
come from the field), and ``aemot up`` (:class:`UpConfig`) re-uses the tracker's, source's and
sink's fields for the options it passes on, so a default such as ``publish_period_ms = 10.0``
lives here and nowhere else (``tests/services/test_options.py`` checks every command against
these models).

This module imports only pydantic and the key layout, so building a command's ``--help`` does
not import numpy, zenoh or the core.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pydantic.fields import FieldInfo

from aemot_core.config import VERDICT_DELAY_EVENTS
from schemas import keys

#: default cap of row groups per Parquet part (~2 MB of footer metadata held for samples)
PART_ROW_GROUPS = 128


def same_field(model: type[BaseModel], name: str, **update: Any) -> Any:
    """A copy of ``model``'s field ``name`` (default, constraints, description) for another model.

    Used where a model exposes another service's option (``aemot up`` passes it on), so the
    default and the range stay declared in one place. ``update`` overrides attributes of the
    copy (e.g. ``description``).
    """
    info: FieldInfo = copy.deepcopy(model.model_fields[name])
    for k, v in update.items():
        setattr(info, k, v)
    return info


class TrackerServiceConfig(BaseModel):
    """Configuration of the tracker service (see :mod:`services.tracker.service`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    camera: str = Field("cam0", description="Camera id.")
    core_config: Path | None = Field(None, description="Tracker configuration (YAML/TOML/JSON).")
    preset: str = Field("bees", description="Tracker configuration preset.")
    validation: Literal["classifier", "rule"] = Field("classifier", description="config.validation.mode (as `aemot track`: classifier unless --no-classifier).")
    threshold: float | None = Field(None, ge=0, le=1, description="Verdict threshold (default: the model's metadata threshold).")
    model_path: Path | None = Field(None, description="The workers' ONNX model, read for its threshold (default: the packaged model).")
    set_overrides: tuple[str, ...] = Field((), description="Override one tracker config value, SECTION.KEY=VALUE (repeatable; as `aemot track --set`).")
    sample_us: int | None = Field(None, ge=1, description="Track sample period in event time (µs; default: the config's output.sample_us).")
    tracker_impl: str = Field("aemot_core.tracker:Tracker", description="module:factory of the tracker core (plug-in point).")
    width: int | None = Field(None, ge=1, le=65535, description="Sensor width if the stream does not say.")
    height: int | None = Field(None, ge=1, le=65535, description="Sensor height if the stream does not say.")
    verdict_mode: Literal["sync", "asap"] = Field("sync", description="sync: apply verdicts exactly where offline `aemot track` does (same tracks; waits at window boundaries); asap: apply them when they arrive (live cameras).")
    verdict_delay_events: int = Field(VERDICT_DELAY_EVENTS, ge=0, description="D: verdict window in events (sync mode, as `aemot track --verdict-delay-events`).")
    verdict_timeout_s: float = Field(10.0, gt=0, description="Longest wait for a window's verdicts (sync mode).")
    verdict_max_lag_events: int | None = Field(None, ge=1, description="asap: apply every verdict at most this many events after its request (waits for stragglers at multiples of it); default: never wait.")
    request_timeout_s: float = Field(2.0, gt=0, description="Per-request timeout before retrying on another worker (a hung worker).")
    max_attempts: int = Field(5, ge=1, description="Sends per request before it fails.")
    max_in_flight: int = Field(4, ge=1, description="Requests in flight per worker.")
    max_pending_rows: int = Field(200_000, ge=1, description="Queued patch rows beyond which the oldest requests are dropped.")
    request_rows: int = Field(64, ge=1, description="Most patches per request.")
    publish_period_ms: float = Field(10.0, ge=0, description="Track-update publish period (0 = after every event batch).")
    tracks_window: int | None = Field(None, ge=1, description="Wait when a track sink is this many messages behind (default: sinks never slow the tracker).")
    wait_workers: int = Field(0, ge=0, description="Wait for this many classifier workers before tracking.")
    wait_subscribers: int = Field(0, ge=0, description="Wait for this many track sinks to announce themselves before tracking.")
    wait_timeout_s: float = Field(30.0, gt=0, description="Longest of those waits.")
    drain_timeout_s: float = Field(30.0, ge=0, description="At end of stream: longest wait for verdicts and sink acknowledgements.")
    exit_on_eos: bool = Field(False, description="Exit when the input stream ends.")
    source_grace_s: float = Field(10.0, ge=0, description="A source that vanished mid-stream may come back (same --id) and continue within this long; then its stream ends (reason=error).")
    inbox: int = Field(1024, ge=8, description="Event messages buffered between zenoh and the core (> the source's credit window).")
    coalesce_messages: int = Field(32, ge=0, description="Waiting event batches merged into one core call.")
    source_id: str | None = Field(None, pattern=r"^[A-Za-z0-9_.\-]{1,64}$", description="The camera's declared source (its --id): batches of any other producer are ignored and reported. Default: the first source to send a batch (and hold its liveliness token) owns the stream until its end of stream, or until it is gone for --source-grace-s.")
    max_seq_jump: int = Field(256, ge=1, description="A batch more than this many messages ahead of the next expected one is rejected (an honest source never runs further ahead than its credit window, 64).")
    time_jump: Literal["reject", "follow"] = Field("reject", description="A batch whose events jump more than --max-time-jump-s ahead of the stream: reject it (the stream goes on with the next good batch), or follow the jump (a camera whose clock really jumps).")
    max_time_jump_s: float = Field(1.0, gt=0, description="Largest plausible jump of event time between two events of the stream (s).")
    allow_loss: bool = Field(False, description="With --exit-on-eos: exit 0 even when batches were lost, rejected or ignored (the summary still says how many and why).")
    sink_timeout_s: float = Field(30.0, gt=0, description="A track sink that holds messages without acknowledging any further for this long is timed out and reported.")
    sink_grace_s: float = Field(30.0, ge=0, description="With --wait-subscribers and --tracks-window: when every sink is gone, hold the track rows (and so the stream) this long for a sink to come back (a restarted sink gets the rows it did not acknowledge), then go on without.")
    tracks_replay: int = Field(1024, ge=0, description="Newest track/lifecycle messages kept to re-send to a sink that comes back under its old id (also bounded to 64 MB).")


class SinkConfig(BaseModel):
    """Configuration of the sink service (see :mod:`services.sink.service`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    camera: str = Field("cam0", description="Camera id, or '*' for every camera.")
    site_filter: str | None = Field(None, description="Site to subscribe to (default: the service's --site; '*' = every site).")
    out_dir: Path = Field(..., description="Output directory.")
    formats: tuple[Literal["csv", "parquet"], ...] = Field(("csv",), min_length=1, description="Output format (repeatable; default csv).")
    valid_only: bool = Field(False, description="Write only valid rows to the tracks files.")
    lifecycle: bool = Field(True, description="Also write the lifecycle stream.")
    rotate_rows: int | None = Field(None, ge=1, description="Start a new file part after this many rows.")
    rotate_s: float | None = Field(None, gt=0, description="Start a new file part after this many seconds.")
    flush_s: float = Field(1.0, gt=0, description="Parquet row-group period (s).")
    part_row_groups: int = Field(PART_ROW_GROUPS, ge=1, description="Start a new Parquet part after this many row groups (the open part's footer metadata, ~15 KB a row group, is held in memory until it closes).")
    summary_s: float = Field(5.0, gt=0, description="Live summary period (log line).")
    exit_on_eos: int = Field(0, ge=0, description="Exit after this many streams ended (0 = run until stopped).")
    stall_s: float = Field(5.0, gt=0, description="Report a started stream as stalled (status unhealthy) after this long without a message.")
    tracker_id: str | None = Field(None, pattern=r"^[A-Za-z0-9_.\-]{1,64}$", description="The declared tracker of the stream(s) (its --id): messages of any other publisher are ignored and reported. Default: the first tracker to publish (and hold its liveliness token) owns a camera's streams until their end, or until it is gone for --tracker-grace-s.")
    resume_wait_s: float = Field(5.0, ge=0, description="A restarted sink continuing its run (progress journal) waits this long for the tracker to re-send the messages it missed before it takes later ones as a gap.")
    tracker_grace_s: float = Field(10.0, ge=0, description="A tracker that vanished without an end of stream may come back (same --id) within this long; then its run ends (incomplete) and another tracker may take the camera over.")
    append: bool = Field(False, description="Append to the files of a finished run (or of another program) in --out-dir; without it the sink refuses to start there (a crashed sink's unfinished run is always continued).")
    allow_loss: bool = Field(False, description="With --exit-on-eos: exit 0 even when a stream ended incomplete, rows were rejected or another publisher was ignored (the summary still says so).")
    max_seq_jump: int = same_field(TrackerServiceConfig, "max_seq_jump", description="A message more than this many ahead of the next expected one is rejected.")


class SourceConfig(BaseModel):
    """Configuration of the source service (see :mod:`services.source.service`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    input: Path | None = Field(None, description="Event file to replay.")
    live: str | None = Field(None, description="Live camera driver: module:factory[,key=value...] or an entry point of group aemot.cameras (instead of FILE).")
    camera: str = Field("cam0", description="Camera id.")
    speed: float | None = Field(1.0, gt=0, description="Replay speed factor; None = as fast as consumers take them.")
    loop: int = Field(1, ge=0, description="Passes over the file (0 = forever).")
    batch_events: int = Field(10_000, ge=1, le=1_000_000, description="Most events per message.")
    batch_us: int = Field(1000, ge=1, description="Most event time per message when paced (µs).")
    window: int | None = Field(64, ge=1, description="Credit window in messages ahead of the slowest consumer (None = no flow control, pure blocking).")
    wait_consumers: int = Field(1, ge=0, description="Wait for this many consumers (trackers) before publishing.")
    wait_timeout_s: float | None = Field(None, gt=0, description="Give up (exit 3) if no consumer appears within this many seconds (default: wait until stopped).")
    drain_timeout_s: float = Field(30.0, ge=0, description="Seconds to wait for the end of stream to be acknowledged.")
    width: int | None = Field(None, ge=1, le=65535, description="Sensor width if the file does not say.")
    height: int | None = Field(None, ge=1, le=65535, description="Sensor height if the file does not say.")
    input_format: str | None = Field(None, description="Force the input file format (npy, npz, csv, evt2, evt3, dat, aedat4, hdf5, rosbag...; default: detected).")
    topic: str | None = Field(None, description="ROS bag topic (default: the busiest event topic).")
    columns: str | None = Field(None, description="CSV/array column order, e.g. t,x,y,p.")
    time_unit: Literal["auto", "us", "ms", "s", "ns"] = Field("auto", description="Time unit of CSV/NumPy time columns.")
    chunk_events: int = Field(1_000_000, ge=1, description="Read chunk size (events).")
    consumer_timeout_s: float = Field(30.0, gt=0, description="A consumer (tracker) that holds batches without acknowledging any further for this long is timed out and reported.")
    owner_wait_s: float = Field(5.0, ge=0, description="When the camera's consumers acknowledge another source's unfinished stream (a second source of one camera), wait this long for it to end, then exit 3.")
    gap_notice_s: float = Field(5.0, gt=0, description="Paced replay: log a notice before sleeping through a gap in the recording longer than this.")
    lag_warn_ms: float = Field(100.0, gt=0, description="Log when the replay falls this far behind schedule.")
    resume: bool = Field(True, description="After a restart under the same --id, continue the stream where the consumers are.")
    replay_batches: int = Field(128, ge=0, description="Recent batches kept to re-send to a restarted consumer (> the credit window).")

    @model_validator(mode="after")
    def _one_input(self) -> SourceConfig:
        if (self.input is None) == (self.live is None):
            raise ValueError("give exactly one of input (a file) or live (a camera driver)")
        keys.check_id(self.camera, "camera")
        return self


class WorkerConfig(BaseModel):
    """Configuration of a classifier worker (see :mod:`services.classifier.worker`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    model_path: Path | None = Field(None, description="ONNX model (default: the packaged model).")
    constant: float | None = Field(None, ge=0, le=1, description="Answer this probability for every patch (control / A-B runs).")
    classifier: str | None = Field(None, description="Plug-in verdict source: module:factory returning an object with predict(patches) -> probabilities.")
    threads: int = Field(1, ge=1, le=64, description="onnxruntime intra-op threads.")
    max_batch: int = Field(256, ge=1, description="Most queries (requests) per inference call.")
    batch_wait_ms: float = Field(0.0, ge=0, description="Linger this long for more queries before an inference call.")
    max_queue: int = Field(10_000, ge=1, description="Waiting queries beyond this are refused (overloaded).")


class RouterConfig(BaseModel):
    """Nothing to configure beyond the transport flags."""

    model_config = ConfigDict(extra="forbid", frozen=True)


_T, _S, _K = TrackerServiceConfig, SourceConfig, SinkConfig


class UpConfig(BaseModel):
    """Configuration of ``aemot up`` (see :mod:`services.up`).

    The options ``aemot up`` passes on to its services are the services' own fields
    (:func:`same_field`): one default for each.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    input: Path | str = Field(..., description="Event file to replay, or a live input URI (services/source/live).")
    out_dir: Path = Field(..., description="Output directory.")
    workers: int = Field(2, ge=0, le=64, description="Classifier workers.")
    speed: str = Field("realtime", description="realtime, max or a factor (e.g. 2).")
    no_classifier: bool = Field(False, description="No workers; validate candidates with the without-classifier rule.")
    verdict_mode: Literal["sync", "asap"] = same_field(_T, "verdict_mode")
    verdict_delay_events: int = same_field(_T, "verdict_delay_events")
    verdict_max_lag_events: int | None = same_field(_T, "verdict_max_lag_events")
    tracker_config: Path | None = same_field(_T, "core_config")
    zenoh_config: Path | None = Field(None, description="Zenoh JSON5 configuration for every service (its endpoints are replaced by the embedded loopback network's).")
    preset: str = same_field(_T, "preset")
    width: int | None = same_field(_S, "width")
    height: int | None = same_field(_S, "height")
    input_format: str | None = same_field(_S, "input_format")
    topic: str | None = same_field(_S, "topic")
    columns: str | None = same_field(_S, "columns")
    time_unit: Literal["auto", "us", "ms", "s", "ns"] = same_field(_S, "time_unit")
    camera: str = same_field(_T, "camera")
    site: str = Field("local", description="Site id.")
    model: Path | None = Field(None, description="ONNX classifier model for the workers (the tracker reads its threshold).")
    constant: float | None = same_field(WorkerConfig, "constant")
    classifier_plugin: str | None = same_field(WorkerConfig, "classifier")
    tracker_impl: str | None = Field(None, description="Plug-in tracker core, module:factory (default: the tracker's).")
    threshold: float | None = same_field(_T, "threshold")
    set_overrides: tuple[str, ...] = same_field(_T, "set_overrides")
    sample_us: int | None = same_field(_T, "sample_us")
    formats: tuple[Literal["csv", "parquet"], ...] = same_field(_K, "formats")
    publish_period_ms: float = same_field(_T, "publish_period_ms")
    timeout_s: float | None = Field(None, gt=0, description="Abort (exit 3) if the run takes longer (s).")
    append: bool = same_field(SinkConfig, "append", description="Append to the files of a finished run in --out-dir (default: refuse to start there).")
    allow_loss: bool = Field(False, description="Exit 0 even when the run lost, rejected or ignored something (the summary still says how much and why).")
    time_jump: Literal["reject", "follow"] = same_field(_T, "time_jump")
    max_time_jump_s: float = same_field(_T, "max_time_jump_s")
    sink_restarts: int = Field(3, ge=0, description="Restart a crashed sink this many times (the tracker holds the rows it did not acknowledge).")
    hub_port: int = Field(0, ge=0, le=65535, description="Loopback port of the hub (the tracker's endpoint) that other processes on this machine connect to (tcp/127.0.0.1:PORT); 0 = a free one, printed in the log and summary.json.")
    viewer: bool = Field(False, description="Also start the live viewer on the pipeline (its URL is printed).")
    viewer_host: str = Field("127.0.0.1", description="Viewer bind address (0.0.0.0 = reachable from other machines).")
    viewer_port: int = Field(8765, ge=0, le=65535, description="Viewer port (a free one is used if it is taken).")
    stop_timeout_s: float = Field(15.0, gt=0, description="On stop: longest wait for the services before killing them.")
    verbose: int = Field(0, ge=0, description="Log verbosity passed to the services.")
