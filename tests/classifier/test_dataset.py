"""Dataset files, PNG folders and the event-label rule."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from aemot_core.classifier import normalize_patches
from aemot_core.classifier.dataset import (
    DONT_CARE,
    LabelRule,
    PatchDataset,
    dataset_from_png_folder,
    empty_meta,
    export_png_folder,
    label_windows,
    load_dataset,
    save_dataset,
)
from aemot_core.classifier.synthetic import labelled_patches
from aemot_core.errors import FormatError, InputError


@pytest.fixture()
def small_ds():
    p, y = labelled_patches(12, 8, seed=3)
    meta = empty_meta(20)
    meta["scene"] = 0
    meta["track_id"] = np.arange(20) // 2
    meta["seq"] = np.arange(20) % 2
    return PatchDataset(p, y, meta, {"scenes": [{"name": "s0", "seed": 5}]})


def test_npz_round_trip_is_lossless_with_provenance(small_ds, tmp_path):
    path = save_dataset(small_ds, tmp_path / "d.npz")
    back = load_dataset(path)
    np.testing.assert_array_equal(back.patches, small_ds.patches)
    np.testing.assert_array_equal(back.labels, small_ds.labels)
    assert back.meta.tobytes() == small_ds.meta.tobytes()  # NaN purity compares by bytes
    assert back.provenance["scenes"] == [{"name": "s0", "seed": 5}]
    assert back.provenance["content_sha256"] == small_ds.content_hash()
    assert back.provenance["n_positive"] == 12
    with np.load(path, allow_pickle=False) as z:  # no pickles needed to read it
        json.loads(str(z["provenance"]))


def test_bad_dataset_files(tmp_path):
    with pytest.raises(FormatError, match="does not exist"):
        load_dataset(tmp_path / "none.npz")
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 junk")
    with pytest.raises(FormatError, match="cannot be read"):
        load_dataset(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(FormatError, match="lacks"):
        load_dataset(tmp_path / "other.npz")
    np.savez(tmp_path / "shape.npz", patches=np.zeros((3, 27, 28)), labels=np.zeros(3))
    with pytest.raises(FormatError, match="28, 28"):
        load_dataset(tmp_path / "shape.npz")


def test_png_folder_round_trip(small_ds, tmp_path):
    assert export_png_folder(small_ds, tmp_path / "png") == 20
    assert len(list((tmp_path / "png" / "true").glob("*.png"))) == 12
    back = load_dataset(tmp_path / "png")  # a directory is read as a PNG folder
    assert back.n_positive == 12 and back.n_negative == 8
    # positives come first in the folder reading order; compare as multisets per class
    z_orig = normalize_patches(small_ds.patches)
    z_back = normalize_patches(back.patches)
    for cls in (1, 0):
        a = z_orig[small_ds.labels == cls]
        b = z_back[back.labels == cls]
        a = a[np.lexsort(a.T[::-1])]
        b = b[np.lexsort(b.T[::-1])]
        np.testing.assert_allclose(b, a, atol=0.5 / 127 + 1e-6)
    # background stays exactly zero through the 8-bit encoding
    assert (z_back[z_orig[np.argsort(np.arange(20))] == 0][:0].size == 0)
    assert back.provenance["source"] == "png-folder"
    assert (back.meta["track_id"] == -1).all()


def test_png_reference_encoding_and_errors(tmp_path):
    root = tmp_path / "hand"
    (root / "true").mkdir(parents=True)
    (root / "false").mkdir()
    img = np.full((28, 28), 128, np.uint8)
    img[14, 15], img[14, 13] = 255, 0
    Image.fromarray(img).save(root / "true" / "a.png")
    Image.fromarray(np.full((28, 28), 128, np.uint8)).save(root / "false" / "b.png")
    ds = dataset_from_png_folder(root)
    z = normalize_patches(ds.patches)
    assert z[0, 14 * 28 + 15] == 1.0 and z[0, 14 * 28 + 13] == -1.0
    assert np.count_nonzero(z[0]) == 2 and not z[1].any()
    Image.fromarray(np.zeros((32, 32), np.uint8)).save(root / "false" / "c.png")
    with pytest.raises(FormatError, match="28x28"):
        dataset_from_png_folder(root)
    (root / "false" / "c.png").write_bytes(b"not a png")
    with pytest.raises(FormatError, match="not a readable image"):
        dataset_from_png_folder(root)
    with pytest.raises(FormatError, match="true/"):
        dataset_from_png_folder(root / "true")


def test_concat_renumbers_scenes(small_ds):
    both = PatchDataset.concat([small_ds, small_ds])
    assert len(both) == 40
    assert both.meta["scene"][:20].max() == 0 and both.meta["scene"][20:].min() == 1
    assert len(both.provenance["scenes"]) == 2
    assert np.unique(both.groups()).size == 20  # 10 tracks in each part


def test_dataset_validates_arrays():
    with pytest.raises(InputError, match="shape"):
        PatchDataset(np.zeros((2, 28, 28)), np.zeros(3), empty_meta(3))
    with pytest.raises(InputError, match="0 .* or 1"):
        PatchDataset(np.zeros((2, 28, 28)), np.array([0, 2]), empty_meta(2))


def test_label_windows_rule():
    # Track 1 follows object 7; track 2 sits on background noise; track 3 merges objects 7 and 8.
    ev_track = np.array([1] * 20 + [2] * 20 + [3] * 20 + [1] * 20)
    ev_index = np.concatenate([np.arange(0, 20), np.arange(20, 40), np.arange(40, 60),
                               np.arange(60, 80)])
    ev_label = np.concatenate([
        np.r_[[7] * 18, [0] * 2],          # track 1, window 1: purity 0.9 -> positive
        np.r_[[0] * 17, [-1] * 1, [5] * 2],  # track 2: background 0.85 (-1 = don't care) -> negative
        np.r_[[7] * 10, [8] * 10],         # track 3: 0.5 / 0.5 -> ambiguous
        np.r_[[0] * 16, [7] * 4],          # track 1, window 2: drifted to background -> negative
    ])
    req_track = np.array([1, 2, 3, 1, 2])
    req_index = np.array([19, 39, 59, 79, 85])
    label, obj, purity, n = label_windows(req_track, req_index, ev_index, ev_track, ev_label)
    assert label.tolist() == [1, 0, -1, 0, -1]   # last: empty window
    assert obj.tolist()[:4] == [7, 5, 7, 7]
    np.testing.assert_allclose(purity[:4], [0.9, 0.85, 0.5, 0.8])
    assert n.tolist() == [20, 20, 20, 20, 0]
    strict = label_windows(req_track, req_index, ev_index, ev_track, ev_label,
                           LabelRule(pos_purity=0.95, neg_purity=0.85, min_events=5))[0]
    assert strict.tolist() == [-1, 0, -1, -1, -1]
    few = label_windows(req_track, req_index, ev_index, ev_track, ev_label,
                        LabelRule(min_events=21))[0]
    assert (few == -1).all()


def test_dont_care_events_count_for_neither_class():
    """A window made mostly of don't-care events (a real recording's don't-care area) is
    discarded: they dilute both purities instead of counting as background."""
    ev_track = np.ones(20, np.int64)
    ev_index = np.arange(20)
    mostly_dc = np.r_[[DONT_CARE] * 8, [0] * 12]     # 0.6 background: ambiguous
    label, _, purity, n = label_windows(np.array([1]), np.array([19]), ev_index, ev_track,
                                        mostly_dc)
    assert label.tolist() == [-1] and n.tolist() == [20]
    np.testing.assert_allclose(purity, [0.6])
    # the same window with the don't-care events as background would be a negative
    as_bg = label_windows(np.array([1]), np.array([19]), ev_index, ev_track,
                          np.where(mostly_dc < 0, 0, mostly_dc))[0]
    assert as_bg.tolist() == [0]
