"""The live viewer in a real headless Chromium, fed by a real pipeline (real processes, zenoh).

A tracker (the hub), the viewer (with the event preview) and a source replaying a synthetic
blob scene in real time run as separate programs on loopback. Chromium opens the page, the test
waits until the page has *drawn* valid tracks, takes screenshots and checks them: the track
layer alone must contain coloured pixels inside the canvas, and the counters must be live.

Set ``AEMOT_TEST_ARTIFACTS=DIR`` to keep the screenshots (``viewer.png``, ``viewer-tracks.png``).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from tests.services.procs import Cluster
from tests.viewer.browser import Chromium, find_chromium

pytestmark = pytest.mark.browser

SITE = "vtest"


def _scene(path: Path, duration_s: float = 8.0) -> None:
    """Slow, well separated blobs (the tracker's own event model) plus a little noise."""
    from aemot_core.synthetic import Blob, scene

    w, h, dur = 640, 480, int(duration_s * 1e6)
    rng = np.random.default_rng(3)
    blobs = []
    for k in range(6):
        ang = rng.uniform(0, 2 * np.pi)
        speed = rng.uniform(60, 120)
        blobs.append(Blob(x0=110 + 100 * k, y0=140 + 200 * (k % 2), vx=speed * np.cos(ang),
                          vy=speed * np.sin(ang), a=2.0, b=1.5, theta=ang, rate_hz=15_000.0,
                          t_start_us=0, t_end_us=dur))
    ev, _ = scene(blobs, 5_000.0, dur, w, h, seed=4)
    np.save(path, ev)
    path.with_suffix(".json").write_text(json.dumps({"width": w, "height": h}))


def _colourful(png: Path, rect: dict[str, float], dpr: float) -> int:
    """Pixels inside ``rect`` (CSS px) that are saturated and bright: drawn tracks/events."""
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB")).astype(np.int16)
    x0, y0 = int(rect["x"] * dpr) + 2, int(rect["y"] * dpr) + 2
    x1, y1 = int((rect["x"] + rect["width"]) * dpr) - 2, int((rect["y"] + rect["height"]) * dpr) - 2
    crop = img[y0:y1, x0:x1]
    sat = crop.max(axis=2) - crop.min(axis=2)
    return int(((sat > 60) & (crop.max(axis=2) > 120)).sum())


@pytest.mark.timeout(120)
def test_viewer_in_chromium_shows_live_tracks(tmp_path: Path) -> None:
    exe = find_chromium()
    if exe is None:
        pytest.skip("no Chromium found (install Debian's `chromium`, see .ci/system-deps, or "
                    "set AEMOT_CHROMIUM)")
    _scene(tmp_path / "ev.npy")
    c = Cluster(tmp_path / "run", site=SITE)
    browser = None
    try:
        c.start("trk", "tracker", "--no-classifier", "--exit-on-eos", hub=True)
        c.start("viewer", "viewer", "--port", "0", "--events", "--url-file",
                str(tmp_path / "url"))
        browser = Chromium(exe, tmp_path / "chromium", 1280, 820)
        c.wait_log("trk", "ready on", 60)
        c.start("src", "source", str(tmp_path / "ev.npy"), "--speed", "realtime")
        deadline = time.monotonic() + 20
        while not (tmp_path / "url").is_file() and time.monotonic() < deadline:
            time.sleep(0.05)
        url = (tmp_path / "url").read_text().strip()
        assert url.startswith("http://127.0.0.1:"), url

        page = browser.open(url)
        # the page draws valid tracks coming over the live stream
        browser.wait_for(page, "Number(document.body.dataset.drawnValid) > 0 && "
                               "Number(document.body.dataset.drawnEvents) > 0", timeout=45)
        time.sleep(0.6)  # a few more frames, and the counters' 200 ms refresh
        shot = browser.screenshot(page, tmp_path / "viewer.png")
        dom = browser.evaluate(page, """(() => {
            const r = document.getElementById('view').getBoundingClientRect();
            return {valid: document.getElementById('n-valid').textContent,
                    rate: document.getElementById('ev-rate').textContent,
                    state: document.body.dataset.state, frames: Number(document.body.dataset.frames),
                    source: document.getElementById('source').textContent,
                    rect: {x: r.x, y: r.y, width: r.width, height: r.height},
                    dpr: window.devicePixelRatio}; })()""")
        assert int(dom["valid"]) >= 1, dom
        assert dom["rate"] not in ("0", "\u2013"), dom
        assert dom["state"] == "live", dom
        assert dom["frames"] >= 2, dom
        assert f"{SITE} / cam0" in dom["source"], dom
        assert dom["rect"]["width"] > 600 and dom["rect"]["height"] > 400, dom

        # tracks alone (events and candidates hidden): coloured ellipses must be on the canvas
        browser.evaluate(page, "document.getElementById('opt-events').click(), "
                               "document.getElementById('opt-cand').click(), true")
        browser.wait_for(page, "document.body.dataset.drawnEvents === '0'", timeout=5)
        tracks_only = browser.screenshot(page, tmp_path / "viewer-tracks.png")
        n_track_px = _colourful(tracks_only, dom["rect"], dom["dpr"])
        assert n_track_px > 40, f"only {n_track_px} track pixels in {tracks_only}"
        assert _colourful(shot, dom["rect"], dom["dpr"]) > n_track_px  # plus the events
        assert browser.page_errors() == []

        frame = json.loads(urllib.request.urlopen(url + "frame.json", timeout=5).read())
        assert frame["width"] == 640 and frame["height"] == 480
        assert frame["size_source"] == "events"
        health = json.loads(urllib.request.urlopen(url + "healthz", timeout=5).read())
        assert health["ok"] and health["clients"] >= 1
    finally:
        if browser is not None:
            browser.close()
        artifacts = os.environ.get("AEMOT_TEST_ARTIFACTS")
        if artifacts:
            Path(artifacts).mkdir(parents=True, exist_ok=True)
            for name in ("viewer.png", "viewer-tracks.png"):
                if (tmp_path / name).is_file():
                    shutil.copy(tmp_path / name, Path(artifacts) / name)
        if "viewer" in c.procs:
            c.signal("viewer", signal.SIGINT)
        try:
            viewer_rc = c.wait_exit("viewer", 15) if "viewer" in c.procs else None
        finally:
            c.close()
    assert viewer_rc == 0, c.log("viewer")
    summary = c.summary("viewer")["summary"]
    assert summary["frames_sent"] >= 2 and summary["messages"] > 0, summary
