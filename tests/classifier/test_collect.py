"""Patch datasets from a tiny labelled scene run through the tracker."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from aemot_core.classifier.collect import LabelledScene, collect_patches, load_labelled_scene
from aemot_core.classifier.dataset import load_dataset
from aemot_core.errors import InputError
from aemot_core.synthetic import Blob, scene

W, H = 240, 180


@pytest.fixture(scope="module")
def tiny_scene(tmp_path_factory):
    """Blob 1 is an object; blob 2 moves the same way but is labelled background (clutter)."""
    blobs = [
        Blob(x0=40, y0=40, vx=300, vy=100, rate_hz=20000, t_start_us=0, t_end_us=300_000),
        Blob(x0=150, y0=100, vx=-200, vy=50, rate_hz=20000, t_start_us=0, t_end_us=300_000),
    ]
    ev, lab = scene(blobs, noise_hz=20000, duration_us=300_000, width=W, height=H, seed=1)
    lab = np.where(lab == 2, 0, lab).astype(np.int64)
    d = tmp_path_factory.mktemp("scene")
    np.save(d / "events.npy", ev)
    np.save(d / "labels.npy", lab.astype(np.int32))
    (d / "meta.json").write_text(json.dumps({"width": W, "height": H, "seed": 1}))
    return d, ev, lab


def test_tiny_scene_gives_expected_positives_and_negatives(tiny_scene):
    d = tiny_scene[0]
    sc = load_labelled_scene(d)
    assert (sc.width, sc.height) == (W, H) and sc.info["seed"] == 1
    ds, stats = collect_patches(sc)
    pos, neg = ds.labels == 1, ds.labels == 0
    assert pos.sum() >= 30 and neg.sum() >= 30
    # Positives all follow object 1, with pure windows; negatives are background windows.
    assert set(ds.meta["object_id"][pos]) == {1}
    assert (ds.meta["purity"][pos] >= 0.7).all() and (ds.meta["purity"][neg] >= 0.7).all()
    assert (ds.meta["n_window"] >= 10).all()
    # The patches are the tracker's raw patches: non-empty, centred content.
    assert (np.abs(ds.patches).reshape(len(ds), -1).max(axis=1) > 0).all()
    # Positive and negative tracks are disjoint (no track is both).
    assert not set(ds.meta["track_id"][pos]) & set(ds.meta["track_id"][neg])
    assert stats["requests"] == stats["positive"] + stats["negative"] + stats["discarded"]
    assert ds.provenance["scenes"][0]["events_sha256"]
    # The oracle rejected the clutter tracks: the tracker deleted some by classifier verdict.
    assert stats["tracker"]["deleted_by_reason"].get("classifier_reject", 0) >= 1


def test_patches_cli_writes_a_dataset(tiny_scene, tmp_path):
    from aemot_core.cli.cmd_patches import command

    d, _, _ = tiny_scene
    out = tmp_path / "ds.npz"
    res = CliRunner().invoke(command, [str(d), "-o", str(out), "--max-events", "8000",
                                       "--png-out", str(tmp_path / "png")])
    assert res.exit_code == 0, res.output
    ds = load_dataset(out)
    assert len(ds) > 0 and ds.provenance["scenes"][0]["name"] == d.name
    assert ds.provenance["labelling"]["pos_purity"] == 0.7
    assert len(list((tmp_path / "png").rglob("*.png"))) == len(ds)


def test_labels_must_match_events(tiny_scene, tmp_path):
    ev = tiny_scene[1]
    np.save(tmp_path / "labels.npy", np.zeros(ev.shape[0] - 1, np.int32))
    np.save(tmp_path / "events.npy", ev)
    with pytest.raises(InputError, match="one integer label per event"):
        load_labelled_scene(tmp_path)
    with pytest.raises(InputError, match="labels"):
        load_labelled_scene(tmp_path / "events.npy")
    sc = LabelledScene(ev[:10], np.zeros(10, np.int64), W, H, "x", {})
    with pytest.raises(InputError, match="verdicts"):
        collect_patches(sc, verdicts="maybe")
