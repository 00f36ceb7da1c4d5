"""``aemot up``: the whole pipeline on one machine, started and stopped as one command.

Spawns the services as separate programs (``python -m services.cmd_<role>``; never ``fork``
after a zenoh session is open, zenoh-notes §5.2), on an embedded zenoh network: peer mode,
explicit loopback endpoints only, multicast scouting off. The tracker listens on a free
loopback port and is the hub; the sink, the workers and the source connect to it and listen on
their own free loopback ports, so gossip meshes them directly (events and patches go peer to
peer, through shared memory).

Order: tracker (waits for the sink and ``workers`` workers), sink, workers, source (waits for
the tracker). The hub port is picked free and then bound by the tracker, so another process can
take it in between: ``aemot up`` waits until the tracker's session is open (its log says so)
before starting the others, and if the tracker could not bind (``Address already in use``) it
picks another port and starts the tracker again (up to ``HUB_ATTEMPTS`` times). The source replays the file once and ends the stream; the tracker drains
(``sync``: every verdict window closed; ``asap``: every outstanding verdict applied), publishes
its end-of-stream markers and waits for the sink to acknowledge them; the sink closes its files.
Then the workers get SIGINT. Each child logs to ``DIR/logs/<name>.log`` and writes its summary
to ``DIR/logs/<name>.json``; ``DIR/summary.json`` gathers them.

SIGINT/SIGTERM to ``aemot up`` stops the source first (it ends the stream with
``reason=shutdown``, so the tracker still flushes what it processed and the sink closes complete
files), then everything else; stragglers are killed after ``stop_timeout_s``.

Integrity (issue #16): the tracker takes batches only from this run's source
(``--source-id source``) and the sink only from this run's tracker (``--tracker-id tracker``);
a second producer on either key is ignored and reported. ``--out-dir`` holding a finished run is
refused unless ``append``. A sink that crashes is restarted (``sink_restarts`` times, and the
log says so); meanwhile the tracker holds the rows it did not acknowledge (it waits for a sink,
``--wait-subscribers 1``, within its ``--tracks-window``) and re-sends them to the new sink,
which continues its files from its progress journal. At the end every service's summary is
read: anything lost, rejected or ignored is listed (log and ``summary.json`` ``run.problems``).

Exit code: 0 when the run is complete; 3 when it timed out (``timeout_s``) or anything was
lost, rejected or ignored (unless ``allow_loss``); 2 for a bad configuration (e.g. an
``--out-dir`` that holds a finished run); else the first non-zero code of a service. A run
stopped by SIGINT/SIGTERM exits 0 as every service does (its summary still lists problems).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from aemot_core.errors import ConfigError
from services.common.transport import free_port
from services.config import UpConfig

EXIT_CONFIG, EXIT_CHECK = 2, 3

log = logging.getLogger(__name__)

__all__ = ["HUB_ATTEMPTS", "Pipeline", "UpConfig", "run_up"]

#: Ports tried for the tracker's hub endpoint before giving up (port race, see the docstring).
HUB_ATTEMPTS = 5


@dataclass
class _Child:
    name: str
    role: str
    proc: subprocess.Popen[bytes]
    log: IO[bytes]
    summary: Path
    code: int | None = None


#: zenoh settings of the caller's environment kept from leaking into the embedded network
_ZENOH_ENV = ("AEMOT_CONNECT", "AEMOT_LISTEN", "AEMOT_ZENOH_CONFIG", "AEMOT_MODE", "AEMOT_ID",
              "ZENOH_CONFIG")


def child_env() -> dict[str, str]:
    """The environment of a service child: the caller's, without its zenoh settings."""
    return {k: v for k, v in os.environ.items() if k not in _ZENOH_ENV}


def viewer_args(camera: str, host: str, port: int, url_file: Path) -> list[str]:
    """The viewer's own options on a run (``aemot up --viewer``, ``aemot demo``): the event
    preview on, a free port if ``port`` is taken, its URL written to ``url_file``."""
    return ["--camera", camera, "--host", host, "--port", str(port), "--port-fallback",
            "--events", "--url-file", str(url_file)]


def wait_for_url(url_file: Path, proc: subprocess.Popen, timeout_s: float) -> str | None:
    """The viewer's page URL once it serves (None if it exited or took longer)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if url_file.is_file():
            text = url_file.read_text(encoding="utf-8").strip()
            if text:
                return text
        if proc.poll() is not None:
            return None
        time.sleep(0.05)
    return None


class Pipeline:
    """Spawn and supervise the services of one ``aemot up`` run."""

    def __init__(self, cfg: UpConfig) -> None:
        self.cfg = cfg
        self.children: dict[str, _Child] = {}
        self.port_fn = free_port
        self.port = cfg.hub_port or free_port()
        self.hub = f"tcp/127.0.0.1:{self.port}"
        self.logs = cfg.out_dir / "logs"
        self.stop = threading.Event()
        self.stopping = False
        self.sink_args: list[str] = []
        self.sink_restarts = 0
        self.problems: list[str] = []

    def _spawn(self, name: str, role: str, args: list[str]) -> None:
        self.logs.mkdir(parents=True, exist_ok=True)
        summary = self.logs / f"{name}.json"
        if summary.exists():
            summary.unlink()
        cmd = [sys.executable, "-m", f"services.cmd_{role}", *args,
               "--site", self.cfg.site, "--id", name, "--summary-json", str(summary)]
        if self.cfg.verbose:
            cmd.append("-v")
        if self.cfg.zenoh_config is not None:
            cmd += ["--zenoh-config", str(self.cfg.zenoh_config)]
        if role != "tracker":
            cmd += ["--connect", self.hub, "--listen", "tcp/127.0.0.1:0"]
        else:
            cmd += ["--listen", self.hub]
        env = child_env()
        # the allocator settings of deploy/systemd/aemot.env (zenoh-notes §2.3): without them
        # glibc keeps returning and re-mapping ~130 KB batch buffers and RSS creeps up
        env.setdefault("MALLOC_MMAP_THRESHOLD_", "16777216")
        env.setdefault("MALLOC_TRIM_THRESHOLD_", "67108864")
        fh = open(self.logs / f"{name}.log", "wb")  # noqa: SIM115 - open for the child's lifetime
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)
        self.children[name] = _Child(name, role, proc, fh, summary)
        log.debug("started %s (pid %d): %s", name, proc.pid, " ".join(cmd))

    def start(self) -> None:
        """Start tracker, sink, workers and source, in that order."""
        cfg = self.cfg
        classify = not cfg.no_classifier and cfg.workers > 0
        if not cfg.no_classifier and cfg.workers == 0:
            log.warning("--workers 0 without --no-classifier: the tracker requests verdicts "
                        "that never come (candidates are never promoted); use --no-classifier "
                        "for the without-classifier rule")
        # the sink is this run's product: let it hold the tracker back (bounded memory)
        # this run's services only: the tracker owns the source "source", the sink the tracker
        # "tracker"; the children report what they lost and aemot up judges (--allow-loss)
        targs = ["--camera", cfg.camera, "--preset", cfg.preset, "--exit-on-eos",
                 "--wait-subscribers", "1", "--tracks-window", "256",
                 "--source-id", "source", "--allow-loss", "--time-jump", cfg.time_jump,
                 "--max-time-jump-s", str(cfg.max_time_jump_s),
                 "--verdict-mode", cfg.verdict_mode,
                 "--verdict-delay-events", str(cfg.verdict_delay_events),
                 *(["--verdict-max-lag", str(cfg.verdict_max_lag_events)]
                   if cfg.verdict_max_lag_events else []),
                 "--publish-period-ms", str(cfg.publish_period_ms)]
        if cfg.tracker_config is not None:
            targs += ["--config", str(cfg.tracker_config)]
        if cfg.no_classifier:
            targs.append("--no-classifier")
        elif classify:
            targs += ["--wait-workers", str(cfg.workers)]
        if cfg.tracker_impl:
            targs += ["--tracker-plugin", cfg.tracker_impl]
        if cfg.model is not None:
            targs += ["--model", str(cfg.model)]
        if cfg.threshold is not None:
            targs += ["--threshold", str(cfg.threshold)]
        for item in cfg.set_overrides:
            targs += ["--set", item]
        if cfg.sample_us is not None:
            targs += ["--sample-us", str(cfg.sample_us)]
        if cfg.width:
            targs += ["--width", str(cfg.width)]
        if cfg.height:
            targs += ["--height", str(cfg.height)]
        self._start_hub(targs)
        sargs = ["--out-dir", str(cfg.out_dir), "--camera", cfg.camera, "--exit-on-eos", "1",
                 "--tracker-id", "tracker", "--allow-loss"]
        if cfg.append:
            sargs.append("--append")
        for f in cfg.formats:
            sargs += ["--output-format", f]
        self.sink_args = sargs
        self._spawn("sink", "sink", sargs)
        if not cfg.no_classifier:
            for i in range(1, cfg.workers + 1):
                wargs: list[str] = []
                if cfg.model is not None:
                    wargs += ["--model", str(cfg.model)]
                if cfg.constant is not None:
                    wargs += ["--constant", str(cfg.constant)]
                if cfg.classifier_plugin:
                    wargs += ["--classifier-plugin", cfg.classifier_plugin]
                self._spawn(f"worker{i}", "classifier", wargs)
        srcargs = [str(cfg.input), "--camera", cfg.camera, "--speed", cfg.speed,
                   "--wait-timeout", "120"]
        if cfg.width:
            srcargs += ["--width", str(cfg.width)]
        if cfg.height:
            srcargs += ["--height", str(cfg.height)]
        for flag, value in (("--input-format", cfg.input_format), ("--topic", cfg.topic),
                            ("--columns", cfg.columns)):
            if value is not None:
                srcargs += [flag, value]
        if cfg.time_unit != "auto":
            srcargs += ["--time-unit", cfg.time_unit]
        if cfg.viewer:
            self._spawn("viewer", "viewer", viewer_args(cfg.camera, cfg.viewer_host,
                                                        cfg.viewer_port, self.logs / "viewer.url"))
        self._spawn("source", "source", srcargs)
        if cfg.viewer:
            self._announce_viewer()
        log.info("pipeline up on %s: tracker, sink, %d worker(s), source <- %s (speed %s, "
                 "verdicts %s)", self.hub, 0 if cfg.no_classifier else cfg.workers, cfg.input,
                 cfg.speed, "rule" if cfg.no_classifier else cfg.verdict_mode)

    def _announce_viewer(self, timeout_s: float = 20.0) -> None:
        """Log the viewer's URL once it serves (or that it did not start)."""
        url = wait_for_url(self.logs / "viewer.url", self.children["viewer"].proc, timeout_s)
        if url is not None:
            log.info("viewer: %s", url)
            return
        log.warning("the viewer did not start within %.0f s (see %s); the run goes on "
                    "without it", timeout_s, self.logs / "viewer.log")

    def _start_hub(self, targs: list[str], timeout_s: float = 60.0) -> None:
        """Start the tracker on the hub port; on a lost port race retry on another port."""
        for attempt in range(1, HUB_ATTEMPTS + 1):
            self._spawn("tracker", "tracker", targs)
            ch = self.children["tracker"]
            path = self.logs / "tracker.log"
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline and not self.stop.is_set():
                text = path.read_text(encoding="utf-8", errors="replace") if path.exists() \
                    else ""
                if "zenoh session open" in text:
                    return
                if ch.proc.poll() is not None:
                    if "Address already in use" in text and self.cfg.hub_port:
                        log.error("hub port %d (--hub-port) is in use by another process: "
                                  "choose another port, or 0 for a free one", self.port)
                        return
                    if "Address already in use" in text and attempt < HUB_ATTEMPTS:
                        break
                    return  # any other failure: the supervisor reports it
                time.sleep(0.02)
            else:
                return  # slow start or stopping: go on, the supervisor watches it
            ch.log.close()
            old = self.port
            self.port = self.port_fn()
            self.hub = f"tcp/127.0.0.1:{self.port}"
            log.warning("hub port %d was taken before the tracker could bind it (attempt %d): "
                        "retrying on port %d", old, attempt, self.port)
            (self.logs / "tracker.log").replace(self.logs / f"tracker.attempt{attempt}.log")
        return

    def _poll(self) -> None:
        for ch in self.children.values():
            if ch.code is None:
                rc = ch.proc.poll()
                if rc is not None:
                    ch.code = rc
                    (log.info if rc == 0 else log.error)(
                        "%s exited with code %d%s", ch.name, rc,
                        "" if rc == 0 else f" (see {self.logs / (ch.name + '.log')})")

    def _restart_sink(self) -> bool:
        """Restart a crashed sink (killed, or an internal error) while the run goes on."""
        ch = self.children.get("sink")
        trk = self.children.get("tracker")
        if (ch is None or ch.code is None or ch.code in (0, EXIT_CONFIG, EXIT_CHECK)
                or self.sink_restarts >= self.cfg.sink_restarts or self.stopping
                or trk is None or trk.code is not None):
            return False
        self.sink_restarts += 1
        ch.log.close()
        crashed = self.logs / f"sink.crash{self.sink_restarts}.log"
        (self.logs / "sink.log").replace(crashed)
        log.warning("the sink crashed (exit %d, log %s): restarting it (%d of %d); the tracker "
                    "holds the rows it did not acknowledge and re-sends them", ch.code, crashed,
                    self.sink_restarts, self.cfg.sink_restarts)
        self._spawn("sink", "sink", self.sink_args)
        return True

    def _signal(self, names: list[str], sig: int) -> None:
        for n in names:
            ch = self.children.get(n)
            if ch is not None and ch.code is None:
                try:
                    ch.proc.send_signal(sig)
                except ProcessLookupError:
                    pass

    def _wait(self, names: list[str], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self._poll()
            if all(self.children[n].code is not None for n in names if n in self.children):
                return True
            time.sleep(0.05)
        return False

    def kill_all(self) -> None:
        """SIGKILL every child still running (the second Ctrl-C)."""
        for ch in self.children.values():
            if ch.proc.poll() is None:
                ch.proc.kill()

    def shutdown(self, graceful: bool) -> None:
        """Stop everything still running: source first, then the rest; kill stragglers."""
        self.stopping = True
        names = list(self.children)
        workers = [n for n in names if n.startswith("worker") or n == "viewer"]
        if graceful:
            self._signal(["source"], signal.SIGINT)
            self._wait(["source"], self.cfg.stop_timeout_s / 3)
            self._wait(["tracker", "sink"], self.cfg.stop_timeout_s / 3)
        self._signal(["source", "tracker", "sink"], signal.SIGINT)
        self._wait(["source", "tracker", "sink"], self.cfg.stop_timeout_s / 3)
        self._signal(workers, signal.SIGINT)
        if not self._wait(names, self.cfg.stop_timeout_s / 3):
            for n in names:
                ch = self.children[n]
                if ch.code is None:
                    log.error("%s did not stop: killing it", n)
                    ch.proc.kill()
            self._wait(names, 5.0)

    def check_out_dir(self) -> None:
        """Refuse an ``--out-dir`` holding a finished run (or other files) unless ``append``.

        Raises
        ------
        ConfigError
            With the sink's one-line message.
        """
        from services.sink.service import refuse_existing

        if not self.cfg.append:
            refuse_existing(self.cfg.out_dir, ("tracks", "lifecycle"))

    def run(self) -> int:
        """Start, supervise until the run is complete (or stopped), shut down; return the code."""
        t0 = time.monotonic()
        try:
            self.check_out_dir()
        except ConfigError as e:
            log.error("%s", e)
            return EXIT_CONFIG
        self.start()
        main_roles = ["source", "tracker", "sink"]
        failed = timed_out = False
        try:
            while not self.stop.is_set():
                self._poll()
                if self._restart_sink():
                    continue
                codes = {n: self.children[n].code for n in main_roles}
                if any(c not in (None, 0) for c in codes.values()):
                    failed = True
                    break
                if all(c == 0 for c in codes.values()):
                    break
                if self.cfg.timeout_s is not None and time.monotonic() - t0 > self.cfg.timeout_s:
                    log.error("run timed out after %.0f s", self.cfg.timeout_s)
                    failed = timed_out = True
                    break
                self.stop.wait(0.1)
        finally:
            self.shutdown(graceful=self.stop.is_set() or failed)
            for ch in self.children.values():
                ch.log.close()
        elapsed = time.monotonic() - t0
        code = 0
        for ch in self.children.values():
            if ch.code is None or ch.code == 0:
                continue
            if ch.code < 0 and ch.role == "classifier":
                # a worker killed from outside: the tracker retried its requests elsewhere
                log.warning("%s was killed by signal %d during the run", ch.name, -ch.code)
                continue
            if ch.role == "viewer":
                # the viewer only watches: its failure is reported, the run's result stands
                log.warning("the viewer exited with code %d (see %s)", ch.code,
                            self.logs / "viewer.log")
                continue
            if code == 0:
                code = ch.code if ch.code > 0 else 1
        if timed_out:
            self.problems.append(f"the run timed out after {self.cfg.timeout_s:g} s (--timeout)")
            code = EXIT_CHECK
        out = self.write_summary(elapsed, code)
        problems = out["run"]["problems"]
        if problems and code == 0 and not self.cfg.allow_loss and not self.stop.is_set():
            code = EXIT_CHECK
            out = self.write_summary(elapsed, code)
        if problems:
            log.error("aemot up: the run %s: %s", "was not complete (--allow-loss)"
                      if self.cfg.allow_loss and not timed_out else "failed", "; ".join(problems))
        return code

    def write_summary(self, elapsed: float, code: int) -> dict[str, Any]:
        """Gather the children's summaries into ``DIR/summary.json`` and log the headline."""
        services: dict[str, Any] = {}
        for ch in self.children.values():
            try:
                services[ch.name] = json.loads(ch.summary.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                services[ch.name] = {"exit_code": ch.code, "summary": None}
        src = (services.get("source") or {}).get("summary") or {}
        trk = (services.get("tracker") or {}).get("summary") or {}
        snk = (services.get("sink") or {}).get("summary") or {}
        headline = {
            "exit_code": code, "elapsed_s": round(elapsed, 3), "input": str(self.cfg.input),
            "hub": self.hub,
            "events_sent": src.get("events"), "events_tracked": trk.get("events"),
            "events_missing": trk.get("events_missing"),
            "replay_events_per_s": src.get("events_per_s"),
            "samples": snk.get("samples"), "lifecycle": snk.get("lifecycle"),
            "latency_ms_p50": snk.get("latency_ms_p50"), "latency_ms_p99": snk.get("latency_ms_p99"),
            "verdicts_applied": trk.get("verdicts_applied"),
            "verdicts_late": trk.get("verdicts_late"),
            "verdicts_failed": trk.get("verdicts_failed"),
            "verdicts_per_worker": trk.get("verdicts_per_worker"),
            "tracks_csv": str(self.cfg.out_dir / "tracks.csv"),
            "lifecycle_csv": str(self.cfg.out_dir / "lifecycle.csv"),
            "sink_restarts": self.sink_restarts,
            "problems": self.problems + run_problems(src, trk, snk),
        }
        out = {"run": headline, "config": json.loads(self.cfg.model_dump_json()),
               "services": services}
        self.cfg.out_dir.mkdir(parents=True, exist_ok=True)
        (self.cfg.out_dir / "summary.json").write_text(
            json.dumps(out, indent=2, default=str) + "\n", encoding="utf-8")
        log.info("aemot up done in %.1f s (exit %d): %s events sent, %s tracked, %s samples, "
                 "%s lifecycle rows, latency p50 %s ms p99 %s ms, verdicts per worker %s -> %s",
                 elapsed, code, headline["events_sent"], headline["events_tracked"],
                 headline["samples"], headline["lifecycle"], headline["latency_ms_p50"],
                 headline["latency_ms_p99"], headline["verdicts_per_worker"], self.cfg.out_dir)
        return out


def run_problems(source: dict[str, Any], tracker: dict[str, Any],
                 sink: dict[str, Any]) -> list[str]:
    """What the run lost, rejected or ignored, one line each, from the services' summaries."""
    from schemas.codec import ERROR_KINDS
    from services.tracker.health import run_problems as tracker_problems

    out = [f"tracker: {p}" for p in tracker_problems(tracker)] if tracker else []
    for name, errors in (("tracker", tracker.get("rejected") or {}),
                         ("sink", sink.get("rejected_by_kind") or {})):
        bad = {k: v for k, v in errors.items() if k in ERROR_KINDS and v}
        if bad:
            out.append(f"{name}: undecodable messages rejected: "
                       + ", ".join(f"{k} {v}" for k, v in sorted(bad.items())))
    if tracker.get("undeclared_sinks") or tracker.get("credit_rejected"):
        out.append(f"tracker: track acknowledgements ignored: undeclared consumers "
                   f"{tracker.get('undeclared_sinks')}, rejected {tracker.get('credit_rejected')}")
    out += [f"sink: {p}" for p in sink.get("problems") or []]
    if source.get("undeclared_consumers") or source.get("consumers_timed_out") \
            or source.get("credit_rejected"):
        out.append(f"source: event credits: undeclared consumers "
                   f"{source.get('undeclared_consumers')}, timed out "
                   f"{source.get('consumers_timed_out')}, rejected acks "
                   f"{source.get('credit_rejected')}")
    return out


def run_up(cfg: UpConfig) -> int:
    """Run the pipeline with SIGINT/SIGTERM forwarding; return the exit code."""
    from services.common.runtime import StopFlag

    pipe = Pipeline(cfg)

    def kill_all() -> None:
        log.warning("second signal: killing the pipeline")
        pipe.kill_all()

    flag = StopFlag(on_second=kill_all)
    flag.event = pipe.stop
    flag.install()
    try:
        return pipe.run()
    finally:
        flag.restore()
