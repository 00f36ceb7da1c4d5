"""Run the demo: simulate a scene, track it live with the viewer, print the metrics.

With no arguments (the README's first command)::

    aemot demo

1. renders a small labelled scene with the simulator (``aemot simulate``; kept in DIR/scene and
   reused while the parameters are unchanged);
2. starts the live viewer (with the event preview) and prints its URL;
3. runs the whole pipeline (``aemot up``: source, tracker, classifier worker, sink) over the
   scene in real time, writing DIR/tracks.csv and DIR/lifecycle.csv;
4. scores DIR/tracks.csv against the ground truth (``aemot eval``) and prints the table.

DIR defaults to ``aemot-demo`` in the system temporary directory. A missing piece is reported
and skipped: no simulator -> a synthetic blob scene (no metrics); no viewer -> the run goes on
without it; no zenoh services -> the tracker runs offline (``aemot track``). ``--keep-viewer``
keeps the page up after the run (Ctrl-C to quit); ``--speed 0.5`` replays at half speed.
Exit code 0 when tracks were written, 1 when the live pipeline failed, 2 on bad arguments.
"""

from __future__ import annotations

import json
import logging
import signal
import subprocess
import sys
import tempfile
import threading
import time
import webbrowser
from pathlib import Path
from typing import Any

import click

from aemot_core.cli.options import alias_option
from aemot_core.errors import AemotError

log = logging.getLogger("aemot.demo")

#: The demo scene: the simulator's ``sparse`` preset with a few more objects (~0.1 Me/s).
DEMO_OVERRIDES: dict[str, Any] = {"objects": {"n_visible": 10}}
DEMO_CAMERA = "cam0"
DEMO_SITE = "demo"


def _say(text: str = "", err: bool = False) -> None:
    click.echo(text, err=err)


def _step(n: int, text: str) -> None:
    click.secho(f"[{n}/4] {text}", bold=True)


# ----------------------------------------------------------------------------- 1. scene

def _scene_key(preset: str, duration_s: float, seed: int) -> dict[str, Any]:
    try:
        from aemot_core.sim import GENERATOR_VERSION
    except ImportError:
        GENERATOR_VERSION = "?"
    return {"preset": preset, "duration_s": duration_s, "seed": seed,
            "overrides": DEMO_OVERRIDES if preset == "sparse" else {},
            "generator": str(GENERATOR_VERSION)}


def make_scene(out: Path, preset: str, duration_s: float, seed: int) -> tuple[Path, bool]:
    """Render (or reuse) the demo scene in ``out``.

    Returns
    -------
    (path, labelled) : (pathlib.Path, bool)
        The scene directory, and whether it has ground truth (``aemot eval`` can score it).
    """
    key = _scene_key(preset, duration_s, seed)
    stamp = out / "demo-scene.json"
    if (out / "events.npy").is_file() and stamp.is_file():
        try:
            if json.loads(stamp.read_text(encoding="utf-8")) == key:
                labelled = (out / "gt.csv").is_file()
                _say(f"      reusing {out} (same parameters)")
                return out, labelled
        except (OSError, ValueError):
            pass
    t0 = time.monotonic()
    try:
        from aemot_core.sim import preset_spec, simulate, write_scene
    except ImportError as e:
        _say(f"      the simulator is not available ({e}; pip install 'aemot[sim]'); using "
             f"synthetic blobs instead (no ground truth, so no metrics)")
        return _synthetic_scene(out, duration_s, seed, key), False
    spec = preset_spec(preset, {**key["overrides"], "duration_s": duration_s})
    scene = simulate(spec, seed=seed)
    write_scene(scene, out)
    stamp.write_text(json.dumps(key) + "\n", encoding="utf-8")
    m = scene.meta
    _say(f"      {out}: {preset} {m['width']}x{m['height']}, {m['duration_s']:g} s, "
         f"{m['counts']['events']:,} events, {m['counts']['objects']} objects "
         f"({m['visible_objects']['mean']:.1f} visible on average); rendered in "
         f"{time.monotonic() - t0:.1f} s")
    return out, True


def _synthetic_scene(out: Path, duration_s: float, seed: int, key: dict[str, Any]) -> Path:
    """Fallback scene from :mod:`aemot_core.synthetic` (the tracker's own blob model)."""
    import numpy as np

    from aemot_core.synthetic import Blob, scene

    rng = np.random.default_rng(seed)
    w, h, dur = 640, 480, int(duration_s * 1e6)
    blobs = []
    for _ in range(8):
        speed, ang = rng.uniform(80, 250), rng.uniform(0, 2 * np.pi)
        blobs.append(Blob(x0=rng.uniform(150, w - 150), y0=rng.uniform(120, h - 120),
                          vx=speed * np.cos(ang), vy=speed * np.sin(ang),
                          a=rng.uniform(1.8, 2.5), b=rng.uniform(1.2, 1.6), theta=ang,
                          rate_hz=15_000.0, t_start_us=0, t_end_us=dur))
    ev, _ = scene(blobs, 20_000.0, dur, w, h, seed=seed)
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("labels.npy", "gt.csv"):
        (out / stale).unlink(missing_ok=True)
    np.save(out / "events.npy", ev)
    (out / "meta.json").write_text(json.dumps({"width": w, "height": h, "duration_us": dur,
                                               "generator": "aemot_core.synthetic"}) + "\n")
    (out / "demo-scene.json").write_text(json.dumps(key) + "\n", encoding="utf-8")
    _say(f"      {out}: synthetic {w}x{h}, {duration_s:g} s, {ev.shape[0]:,} events, "
         f"{len(blobs)} blobs")
    return out


def warm_up_core() -> None:
    """Compile (and cache) the tracker's numba kernels: run a few events through the core.

    The demo runs this in a child process while the simulator renders the scene, so that on a
    fresh machine the two compilations share the cores instead of running one after the other
    (the tracker service then loads its kernels from the cache).
    """
    import numpy as np

    from aemot_core.config import load_config
    from aemot_core.events import EVENT_DTYPE
    from aemot_core.tracker import Tracker

    ev = np.zeros(64, EVENT_DTYPE)
    ev["x"] = np.arange(64) % 32 + 16
    ev["y"] = np.arange(64) // 2 % 32 + 16
    ev["p"] = 1
    ev["t"] = np.arange(64) * 10
    tr = Tracker(load_config(None), width=64, height=64)
    upd = tr.process(ev)
    if upd.requests.shape[0]:
        tr.apply_verdicts(upd.requests["track_id"], np.ones(upd.requests.shape[0]))


def _start_warm_up(logs: Path) -> subprocess.Popen[bytes] | None:
    logs.mkdir(parents=True, exist_ok=True)
    try:
        with open(logs / "warm-up.log", "wb") as fh:
            code = "from services.cmd_demo import warm_up_core; warm_up_core()"
            return subprocess.Popen([sys.executable, "-c", code], stdout=fh,
                                    stderr=subprocess.STDOUT, start_new_session=True)
    except OSError as e:
        log.warning("cannot start the kernel warm-up: %s", e)
        return None


def _wait_warm_up(proc: subprocess.Popen[bytes] | None, timeout: float = 150.0) -> None:
    if proc is None:
        return
    try:
        rc = proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)
        return
    if rc != 0:  # the tracker service will compile (or report) by itself
        log.warning("the kernel warm-up exited with code %d", rc)


# ----------------------------------------------------------------------------- 2. viewer

class ViewerProcess:
    """The viewer service as a child process joined to the pipeline's hub."""

    def __init__(self, hub: str, logs: Path, host: str, port: int, verbose: int) -> None:
        from services.up import child_env, viewer_args

        logs.mkdir(parents=True, exist_ok=True)
        self.url_file = logs / "viewer.url"
        self.url_file.unlink(missing_ok=True)
        self.log_path = logs / "viewer.log"
        self.summary = logs / "viewer.json"
        cmd = [sys.executable, "-m", "services.cmd_viewer",
               *viewer_args(DEMO_CAMERA, host, port, self.url_file),
               "--site", DEMO_SITE, "--id", "viewer", "--connect", hub, "--listen",
               "tcp/127.0.0.1:0", "--summary-json", str(self.summary)]
        if verbose:
            cmd.append("-v")
        self._fh = open(self.log_path, "wb")  # noqa: SIM115 - the child's log, closed in stop()
        self.proc = subprocess.Popen(cmd, stdout=self._fh, stderr=subprocess.STDOUT,
                                     env=child_env(), start_new_session=True)

    def wait_url(self, timeout: float = 20.0) -> str | None:
        """The page URL once the viewer serves it (None if it died or took too long)."""
        from services.up import wait_for_url

        return wait_for_url(self.url_file, self.proc, timeout)

    def tail(self, n: int = 5) -> str:
        try:
            lines = self.log_path.read_text(encoding="utf-8", errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n:])

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, wait, kill if needed; return the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._fh.close()
        return self.proc.returncode


def _display_url(url: str, host: str) -> str:
    if host in ("0.0.0.0", "::"):
        import socket

        name = socket.gethostname()
        return url.replace("0.0.0.0", name).replace("[::]", name)
    return url


# ----------------------------------------------------------------------------- 3. pipeline

def run_pipeline(pipe: Any) -> int:
    """Run an :class:`services.up.Pipeline` with SIGINT/SIGTERM forwarding (as ``aemot up``)."""
    old: dict[int, Any] = {}

    def on_signal(signum: int, frame: Any) -> None:
        if pipe.stop.is_set():
            for ch in pipe.children.values():
                if ch.proc.poll() is None:
                    ch.proc.kill()
            return
        _say(f"\n{signal.Signals(signum).name}: stopping the demo pipeline...", err=True)
        pipe.stop.set()

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, on_signal)
    try:
        return int(pipe.run())
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def run_offline_fallback(events: Path, out_dir: Path) -> int:
    """Track ``events`` in this process (rule validation) and write ``out_dir/tracks.csv``."""
    from aemot_core.config import load_config
    from aemot_core.io import open_events
    from aemot_core.outputs import TrackCsvWriter
    from aemot_core.runner import run_offline
    from aemot_core.tracker import Tracker

    src = open_events(events)
    cfg = load_config(None, overrides={"validation": {"mode": "rule"}})
    tracker = Tracker(cfg, width=src.width, height=src.height)
    out_dir.mkdir(parents=True, exist_ok=True)
    with TrackCsvWriter(out_dir / "tracks.csv") as w:
        run_offline(tracker, src, on_updates=lambda u: w.write(u.samples))
        rows = w.rows
    return rows


# ----------------------------------------------------------------------------- 4. metrics

def print_metrics(scene_dir: Path, tracks: Path) -> dict[str, Any] | None:
    """Score ``tracks`` against the scene and print the ``aemot eval`` table."""
    from aemot_core.evaluate import evaluate, format_report, load_tracks
    from aemot_core.sim import read_scene

    res = evaluate(read_scene(scene_dir, mmap=True), load_tracks(tracks))
    _say(format_report(res, str(scene_dir), str(tracks)))
    (tracks.parent / "metrics.json").write_text(json.dumps(res, indent=2) + "\n",
                                                encoding="utf-8")
    return res


# ----------------------------------------------------------------------------- command

@click.command(name="demo", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--out-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Working directory (default: <tmp>/aemot-demo).")
@alias_option("--scene", "preset", default="sparse", show_default=True, metavar="NAME",
              deprecated={"--preset": "--scene"},
              help="Simulator scene preset (aemot simulate --list).")
@click.option("--duration-s", default=6.0, show_default=True, type=click.FloatRange(0.5, 60),
              help="Scene length.")
@click.option("--seed", default=7, show_default=True, type=int, help="Scene seed.")
@click.option("--speed", default="1", show_default=True,
              help="Replay speed: a factor (0.5 = slow motion), realtime or max.")
@click.option("--workers", default=1, show_default=True, type=click.IntRange(0, 8),
              help="Classifier workers (0 = the without-classifier rule).")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Viewer bind address (0.0.0.0 = reachable from other machines).")
@click.option("--port", default=8765, show_default=True, type=click.IntRange(0, 65535),
              help="Viewer port (a free one is used if it is taken).")
@click.option("--no-viewer", is_flag=True, help="Do not start the viewer.")
@click.option("--keep-viewer", is_flag=True,
              help="Keep the viewer serving after the run, until Ctrl-C.")
@click.option("--open", "open_browser", is_flag=True, help="Open the viewer in a browser.")
@click.option("--timeout", "timeout_s", default=110.0, show_default=True,
              type=click.FloatRange(min=1), help="Abort the pipeline run after this long.")
@click.option("-v", "--verbose", count=True, help="Show the services' log lines.")
@click.pass_context
def command(ctx: click.Context, out_dir: Path | None, preset: str, duration_s: float, seed: int,
            speed: str, workers: int, host: str, port: int, no_viewer: bool, keep_viewer: bool,
            open_browser: bool, timeout_s: float, verbose: int) -> None:
    """Run the demo: simulate a scene, track it live with the viewer, print the metrics.

    Renders a labelled scene (aemot simulate), starts the viewer and prints its URL, runs the
    pipeline (aemot up) over the scene in real time, writes DIR/tracks.csv, and prints the
    scores (aemot eval). Missing pieces are reported and skipped. Takes about half a minute
    (a minute on the first run, which compiles the kernels).
    """
    from services.common.logs import setup_logging

    parent = int((ctx.obj or {}).get("verbose", 0)) if isinstance(ctx.obj, dict) else 0
    verbose = max(verbose, parent)
    setup_logging(verbose, "text", "demo", "aemot")
    if not verbose:  # the demo's own lines tell the story; log lines only for problems
        logging.getLogger().setLevel(logging.WARNING)
    t_start = time.monotonic()
    out = (out_dir or Path(tempfile.gettempdir()) / "aemot-demo").resolve()
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("tracks.csv", "lifecycle.csv", "summary.json", "metrics.json"):
        (out / stale).unlink(missing_ok=True)
    try:
        from services.source.service import parse_speed

        parse_speed(speed)
    except ImportError:
        pass
    except Exception as e:
        raise click.BadParameter(str(e), param_hint="--speed") from e

    _say(f"AEMOT demo in {out}")
    warm = _start_warm_up(out / "logs")  # compiles the tracker while the scene renders
    # 1. scene ---------------------------------------------------------------------------
    _step(1, f"scene: simulator preset {preset!r}, {duration_s:g} s, seed {seed}")
    try:
        scene_dir, labelled = make_scene(out / "scene", preset, duration_s, seed)
        _wait_warm_up(warm)
    except BaseException as e:  # a bad preset, a simulator bug, or Ctrl-C: stop here
        if warm is not None and warm.poll() is None:
            warm.kill()
            warm.wait(5)
        if isinstance(e, KeyboardInterrupt):
            _say("\ninterrupted", err=True)
            ctx.exit(130)
        if not isinstance(e, Exception):
            raise
        raise click.ClickException(f"cannot make the demo scene: {e}") from e
    events = scene_dir / "events.npy"

    # 2./3. live pipeline with the viewer -----------------------------------------------
    code = 0
    tracks = out / "tracks.csv"
    pipe = None
    try:
        from services.up import Pipeline, UpConfig

        cfg = UpConfig(input=events, out_dir=out, workers=workers, speed=speed,
                       no_classifier=workers == 0, verdict_mode="asap", camera=DEMO_CAMERA,
                       site=DEMO_SITE, timeout_s=timeout_s, verbose=max(0, verbose - 1))
        pipe = Pipeline(cfg)
    except ImportError as e:
        _step(2, "viewer: skipped (the zenoh services are not installed)")
        _say(f"      ({e})")
    viewer: ViewerProcess | None = None
    url = None
    if pipe is not None:
        if no_viewer:
            _step(2, "viewer: off (--no-viewer)")
        else:
            _step(2, "viewer")
            viewer = ViewerProcess(pipe.hub, out / "logs", host, port, max(0, verbose - 1))
            url = viewer.wait_url()
            if url is None:
                _say("      the viewer did not start; going on without it. Its log "
                     f"({viewer.log_path}):\n{viewer.tail()}")
                viewer.stop()
                viewer = None
            else:
                shown = _display_url(url, host)
                click.secho(f"      open {shown} in a browser to watch the tracks live",
                            fg="green")
                if host in ("127.0.0.1", "localhost"):
                    _say("      (this machine only; from another one: --host 0.0.0.0, or "
                         f"ssh -L {url.rsplit(':', 1)[1].strip('/')}:127.0.0.1:"
                         f"{url.rsplit(':', 1)[1].strip('/')} <this host>)")
                if open_browser:
                    webbrowser.open(shown)
        _step(3, f"pipeline: source -> tracker -> {workers} classifier worker(s) -> sink, "
                 f"speed {speed}")
        t0 = time.monotonic()
        code = run_pipeline(pipe)
        summary = _read_json(out / "summary.json").get("run", {})
        if code == 0:
            lat = summary.get("latency_ms_p50")
            _say(f"      {summary.get('events_tracked') or 0:,} events tracked, "
                 f"{summary.get('samples') or 0:,} track samples, "
                 f"{summary.get('lifecycle') or 0} lifecycle rows in "
                 f"{time.monotonic() - t0:.1f} s"
                 + (f"; event-to-track latency p50 {lat:.0f} ms" if lat is not None else ""))
            _say(f"      tracks: {tracks}")
        else:
            _say(f"      the live pipeline failed (exit {code}); logs in {out / 'logs'}",
                 err=True)
            if pipe.stop.is_set():  # interrupted: no fallback, no metrics
                _stop_viewer(viewer)
                ctx.exit(code)
    offline = pipe is None or code != 0
    if offline:
        _step(3, "tracking offline instead (as `aemot track`, rule validation)")
        try:
            rows = run_offline_fallback(events, out)
            _say(f"      {rows:,} track samples -> {tracks}")
        except Exception as e:
            _stop_viewer(viewer)
            raise click.ClickException(f"offline tracking failed too: {e}") from e

    # 4. metrics --------------------------------------------------------------------------
    _step(4, "metrics (aemot eval)" + (" of the offline run" if offline else ""))
    if not labelled:
        _say("      skipped: the scene has no ground truth")
    else:
        try:
            print_metrics(scene_dir, tracks)
        except ImportError as e:
            _say(f"      skipped: the evaluation is not available ({e}; pip install "
                 f"'aemot[eval]')")
        except (AemotError, OSError, ValueError) as e:
            _say(f"      evaluation failed: {e}", err=True)
            code = code or 1

    if viewer is not None and keep_viewer and code == 0:
        _say(f"\nThe viewer is still at {_display_url(url or '', host)} (the last frame); "
             "Ctrl-C to quit.")
        try:
            while viewer.proc.poll() is None:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
    _stop_viewer(viewer)
    _say(f"\nDone in {time.monotonic() - t_start:.0f} s. Next: `aemot up --input FILE "
         f"--out-dir DIR` for your own recording, `aemot viewer` to watch a running pipeline, "
         f"`aemot eval {scene_dir} {tracks}` to score again.")
    ctx.exit(code)


def _stop_viewer(viewer: ViewerProcess | None) -> None:
    if viewer is not None:
        rc = viewer.stop()
        if rc not in (0, None):
            log.warning("the viewer exited with code %s (log %s)", rc, viewer.log_path)


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


if __name__ == "__main__":
    command()
