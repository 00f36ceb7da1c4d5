"""Batch-split invariance and determinism.

* ``Tracker.process`` over one call vs the same stream split at random points (incl. a stretch
  of 1-event chunks, and splits forced inside the driver by full output buffers) gives
  bit-identical samples / lifecycle / requests / patches / assignments and counters;
* ``run_offline`` with a classifier gives identical results for any chunking, D > 0 and D = 0,
  and applies verdicts at the documented event indices;
* the CLI writes byte-identical tracks.csv twice, and for different ``--chunk-events``.
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest
from click.testing import CliRunner

from aemot_core.cli import main as aemot_main
from aemot_core.outputs import CONTRACT_COLUMNS, LifecycleKind, Reason, read_tracks_csv
from aemot_core.runner import run_offline
from aemot_core.synthetic import Blob, scene
from aemot_core.tracker import Tracker, TrackUpdates
from tests.core.helpers import H, W, assert_updates_equal, make_config, run_chunks


def busy_scene(duration_us=150_000, n_blobs=3, noise_hz=50_000.0, seed=11):
    """A few blobs crossing the small sensor plus uniform noise (deterministic)."""
    rng = np.random.default_rng(seed)
    blobs = []
    for _ in range(n_blobs):
        ang = rng.uniform(0, 2 * np.pi)
        sp = rng.uniform(150, 600)
        blobs.append(Blob(x0=rng.uniform(40, 160), y0=rng.uniform(30, 120), vx=sp * np.cos(ang),
                          vy=sp * np.sin(ang), a=rng.uniform(1.5, 2.5), b=rng.uniform(1.2, 1.5),
                          theta=ang, rate_hz=20_000.0, t_end_us=duration_us))
    ev, _ = scene(blobs, noise_hz, duration_us, W, H, seed=seed + 1)
    return ev


def random_cuts(n, rng, n_random=25, single_start=None, single_len=300):
    """Random split points plus 1-event chunks over ``single_len`` events."""
    cuts = set(rng.integers(1, n, n_random).tolist())
    s = int(single_start if single_start is not None else rng.integers(0, n - single_len))
    cuts.update(range(s, s + single_len))
    return sorted(cuts)


CONFIGS = {
    "default": {},
    "rule": {"validation": {"mode": "rule"}},
    "paper_options": {"association": {"mahalanobis_form": "inverse_squared",
                                      "nearest_clock_refresh": "off"},
                      "detector": {"cadence_events": 1, "initial_velocity": "flow_direction",
                                   "initial_speed_px_per_s": 300.0},
                      "validation": {"candidate_reject": "all_negative",
                                     "patch_decay": "per_event"},
                      "filter": {"g_count": "consistent", "covariance_update": "joseph",
                                 "velocity_noise": "aligned_projector",
                                 "aligned_after_events": 200}},
    "euclidean_local": {"association": {"gate": "euclidean", "nearest_clock_refresh": "local"}},
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_split_invariance(name):
    """One call == random splits (incl. 300 single-event calls): every output array and every
    counter is identical."""
    cfg = make_config(output={"record_assignments": True}, **CONFIGS[name])
    ev = busy_scene()
    whole_tr = Tracker(cfg, W, H)
    whole = whole_tr.process(ev)
    assert whole.samples.shape[0] > 100 and whole.lifecycle.shape[0] > 5
    if name != "rule":
        assert whole.requests.shape[0] > 20
    rng = np.random.default_rng(1)
    for rep in range(2):
        cuts = random_cuts(ev.shape[0], rng)
        split_tr = Tracker(cfg, W, H)
        split = run_chunks(split_tr, ev, cuts)
        assert_updates_equal(whole, split)
        assert split_tr.stats == whole_tr.stats
        np.testing.assert_array_equal(split_tr.snapshot(), whole_tr.snapshot())


def test_split_invariance_through_full_output_buffers():
    """Streams that overflow the sample (65536 rows) and request (256) buffers inside one call:
    the driver stops, drains and resumes; results equal those of small batches."""
    cfg = make_config(output={"sample_us": 10, "record_assignments": True})
    ev = busy_scene(duration_us=400_000, n_blobs=5, noise_hz=20_000.0, seed=3)
    tr1 = Tracker(cfg, W, H)
    whole = tr1.process(ev)
    assert whole.samples.shape[0] > 2 * tr1._samples.shape[0]
    assert whole.requests.shape[0] > 2 * tr1._reqs.shape[0]
    tr2 = Tracker(cfg, W, H)
    split = run_chunks(tr2, ev, range(2000, ev.shape[0], 2000))
    assert_updates_equal(whole, split)
    # samples stay sorted by (t, track_id), one row per live track per tick
    s = whole.samples
    key = s["t_us"] * 10_000 + s["track_id"]
    assert np.all(np.diff(key) > 0)
    assert np.all(s["t_us"] % 10 == 0)


def _grid_runs(assoc, cells=(16, 4, 256)):
    rng = np.random.default_rng(0)
    blobs = [Blob(x0=rng.uniform(30, 170), y0=rng.uniform(30, 120), vx=rng.uniform(-300, 300),
                  vy=rng.uniform(-300, 300), a=rng.uniform(1.5, 8), b=rng.uniform(1.2, 4),
                  theta=rng.uniform(0, 3), rate_hz=20_000, t_end_us=150_000) for _ in range(6)]
    ev, _ = scene(blobs, 50_000.0, 150_000, W, H, seed=3)
    return [Tracker(make_config(association=dict(assoc, grid_cell_px=cell),
                                output={"record_assignments": True}), W, H).process(ev)
            for cell in cells]


def _sorted_requests(upd):
    order = np.lexsort((upd.requests["track_id"], upd.requests["event_index"]))
    return upd.requests[order], upd.patches[order]


@pytest.mark.parametrize("assoc", [
    {"nearest_clock_refresh": "global"},
    {"mahalanobis_form": "inverse_squared", "nearest_clock_refresh": "off"},
    {"gate": "euclidean", "nearest_clock_refresh": "global"},
])
def test_grid_cell_size_does_not_change_results(assoc):
    """The spatial grid is only an index: cells of 4, 16 or 256 px give identical samples,
    lifecycle, assignments and (as a set per event) requests and patches, also with blobs
    whose gates overflow a cell (λ up to ~8 px). (Not claimed for the 'local' clock refresh,
    whose neighbourhood is defined by the grid.)"""
    outs = _grid_runs(assoc)
    assert outs[0].lifecycle.shape[0] > 10
    for other in outs[1:]:
        np.testing.assert_array_equal(outs[0].samples, other.samples)
        np.testing.assert_array_equal(outs[0].lifecycle, other.lifecycle)
        np.testing.assert_array_equal(outs[0].assignments, other.assignments)
        for a, b in zip(_sorted_requests(outs[0]), _sorted_requests(other)):
            np.testing.assert_array_equal(a, b)


def test_grid_cell_size_does_not_change_request_order():
    """As above, but the request order itself must not depend on the grid. patch_events = 1
    makes every touched track request on every event, so each ambiguous event emits several
    requests and exposes the order in which the matched tracks are handled."""
    rng = np.random.default_rng(0)
    blobs = [Blob(x0=rng.uniform(30, 170), y0=rng.uniform(30, 120), vx=rng.uniform(-300, 300),
                  vy=rng.uniform(-300, 300), a=rng.uniform(1.5, 8), b=rng.uniform(1.2, 4),
                  theta=rng.uniform(0, 3), rate_hz=20_000, t_end_us=150_000) for _ in range(6)]
    ev, _ = scene(blobs, 50_000.0, 150_000, W, H, seed=3)
    outs = [Tracker(make_config(association={"grid_cell_px": cell},
                                validation={"patch_events": 1}), W, H).process(ev)
            for cell in (16, 64)]
    a, b = outs[0].requests, outs[1].requests
    np.testing.assert_array_equal(np.sort(a, order=["event_index", "track_id"]),
                                  np.sort(b, order=["event_index", "track_id"]))
    np.testing.assert_array_equal(a, b)


def patch_classifier(patches: np.ndarray) -> np.ndarray:
    """Deterministic stand-in classifier: bipolar, concentrated patches score high."""
    p = patches.reshape(patches.shape[0], -1).astype(np.float64)
    mass = np.abs(p).sum(axis=1)
    centre = np.abs(patches[:, 10:18, 10:18]).reshape(patches.shape[0], -1).sum(axis=1)
    return np.where(mass > 0, centre / np.maximum(mass, 1e-9), 0.0) ** 0.5


def _offline(ev, chunks_cuts, D, cfg=None):
    tr = Tracker(cfg or make_config(output={"record_assignments": True}), W, H)
    bounds = [0, *chunks_cuts, ev.shape[0]]
    chunks = [ev[a:b] for a, b in pairwise(bounds)]
    parts: list[TrackUpdates] = []
    stats = run_offline(tr, chunks, classify=patch_classifier, verdict_delay_events=D,
                        on_updates=parts.append)
    return tr, TrackUpdates.concat(parts), stats


@pytest.mark.parametrize("D", [0, 137, 1000])
def test_run_offline_independent_of_chunking(D):
    """run_offline with a classifier: identical outputs and counters for three chunkings."""
    ev = busy_scene(duration_us=250_000, n_blobs=3, noise_hz=30_000.0, seed=21)
    rng = np.random.default_rng(D)
    ref_tr, ref, ref_stats = _offline(ev, [], D)
    st = ref_tr.stats
    assert st["promoted"] >= 1 and st["verdicts_applied"] > 30
    assert st["deleted_by_reason"].get("classifier_reject", 0) >= 1 or st["promoted"] >= 2
    for cuts in (sorted(set(rng.integers(1, ev.shape[0], 40).tolist())),
                 random_cuts(ev.shape[0], rng, n_random=5, single_len=400)):
        tr, upd, stats = _offline(ev, cuts, D)
        assert_updates_equal(ref, upd)
        assert tr.stats == ref_tr.stats
        assert stats.requests == ref_stats.requests
        assert stats.verdict_batches == ref_stats.verdict_batches


@pytest.mark.parametrize("D", [0, 500])
def test_run_offline_verdict_timing(D):
    """Verdict rows are stamped with the time of the event after which they were applied:
    D > 0: the last event of a window [kD, (k+1)D) (or of the stream); D = 0: the requesting
    event itself."""
    ev = busy_scene(duration_us=250_000, n_blobs=3, noise_hz=30_000.0, seed=21)
    _, upd, _ = _offline(ev, [], D)
    life = upd.lifecycle
    verdict_rows = life[np.isin(life["reason"], [Reason.CLASSIFIER_ACCEPT,
                                                 Reason.CLASSIFIER_REJECT])]
    assert verdict_rows.shape[0] >= 2
    if D > 0:
        allowed = set(ev["t"][D - 1::D].tolist()) | {int(ev["t"][-1])}
    else:
        allowed = set(upd.requests["t_us"].tolist())
    assert set(verdict_rows["t_us"].tolist()) <= allowed
    # the promotion comes after (never before) the 15th request of that track
    for row in verdict_rows[verdict_rows["kind"] == LifecycleKind.PROMOTE]:
        reqs = upd.requests[upd.requests["track_id"] == row["track_id"]]
        assert reqs.shape[0] >= 15 and row["t_us"] >= reqs["t_us"][14]


def test_run_offline_requires_matching_classifier_output():
    """A classifier returning the wrong number of probabilities is an error, not a crash."""
    ev = busy_scene(duration_us=60_000)
    tr = Tracker(make_config(), W, H)
    with pytest.raises(ValueError, match="probabilities"):
        run_offline(tr, [ev], classify=lambda p: np.zeros(p.shape[0] + 1), verdict_delay_events=0)
    with pytest.raises(ValueError, match="verdict_delay_events"):
        run_offline(Tracker(make_config(), W, H), [ev], verdict_delay_events=-1)


def test_same_input_same_tracker_outputs():
    """Two fresh trackers on the same input: identical bytes of every output."""
    ev = busy_scene()
    a = Tracker(make_config(), W, H).process(ev)
    b = Tracker(make_config(), W, H).process(ev.copy())
    assert_updates_equal(a, b)
    assert a.samples.tobytes() == b.samples.tobytes()


@pytest.fixture(scope="module")
def event_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "scene.npy"
    np.save(path, busy_scene(duration_us=200_000, seed=5))
    return path


def _cli_track(event_file, out_dir, name, *extra):
    out = out_dir / f"{name}.csv"
    life = out_dir / f"{name}_life.csv"
    res = CliRunner().invoke(aemot_main, ["track", str(event_file), "-o", str(out), "--width",
                                          str(W), "--height", str(H), "--lifecycle", str(life),
                                          "--no-progress", "--set",
                                          "validation.rule_promotion=immediate", *extra],
                       catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return out.read_bytes(), life.read_bytes()


def test_cli_track_is_byte_deterministic(event_file, tmp_path):
    """`aemot track` twice on the same file: byte-identical tracks.csv and lifecycle file; a
    different --chunk-events gives the same bytes too."""
    a = _cli_track(event_file, tmp_path, "a", "--no-classifier")
    b = _cli_track(event_file, tmp_path, "b", "--no-classifier")
    c = _cli_track(event_file, tmp_path, "c", "--no-classifier", "--chunk-events", "777")
    assert a == b == c
    tracks = read_tracks_csv(tmp_path / "a.csv")
    assert tracks.shape[0] > 100
    assert a[0].decode().splitlines()[0].split(",")[:11] == CONTRACT_COLUMNS
    assert b"promote" in a[1] and b"rule_accept" in a[1]


def test_cli_track_with_classifier_model_is_deterministic(event_file, tmp_path):
    """Classifier mode with an ONNX model: same bytes across runs and chunk sizes."""
    from aemot_core.classifier.model import build_mlp_onnx, save_model

    rng = np.random.default_rng(0)
    w1 = rng.normal(0, 0.05, (784, 16)).astype(np.float32)
    w2 = rng.normal(0, 0.5, (16, 1)).astype(np.float32)
    model = save_model(build_mlp_onnx([(w1, np.zeros(16)), (w2, np.full(1, 2.0))],
                                      metadata={"threshold": 0.5, "patch_version": 2}),
                       tmp_path / "m.onnx")
    args = ("--classifier", str(model), "--verdict-delay-events", "300")
    a = _cli_track(event_file, tmp_path, "a", *args)
    b = _cli_track(event_file, tmp_path, "b", *args, "--chunk-events", "1001")
    assert a == b
    assert b"classifier_" in a[1], "verdicts must have promoted or rejected something"


def test_run_offline_assignments_per_input_event_with_drops():
    """run_offline + on_invalid='drop' + record_assignments: one assignment per input event,
    -2 on dropped rows, the same as Tracker.process."""
    from tests.core.helpers import one_blob
    from tests.core.test_input import _dirty

    clean, _ = one_blob(duration_us=100_000, seed=8)
    dirty, _, _ = _dirty(clean, np.random.default_rng(3))
    cfg = make_config(output={"record_assignments": True})
    ref = Tracker(cfg, W, H, on_invalid="drop").process(dirty)
    parts: list[TrackUpdates] = []
    run_offline(Tracker(cfg, W, H, on_invalid="drop"), [dirty], on_updates=parts.append)
    got = TrackUpdates.concat(parts)
    assert got.n_events == dirty.shape[0]
    np.testing.assert_array_equal(got.assignments, ref.assignments)
