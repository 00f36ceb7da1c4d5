"""tracks.csv and lifecycle file contracts (outputs.py) on real tracker output."""

from __future__ import annotations

import numpy as np
import pytest

from aemot_core.errors import InputError
from aemot_core.outputs import (
    CONTRACT_COLUMNS,
    LIFECYCLE_COLUMNS,
    TRACK_COLUMNS,
    LifecycleCsvWriter,
    TrackCsvWriter,
    TrackStatus,
    read_tracks_csv,
)
from aemot_core.tracker import Tracker
from tests.core.helpers import H, W, make_config, one_blob

DECIMALS = {"x": 3, "y": 3, "vx": 2, "vy": 2, "lambda1": 3, "lambda2": 3, "theta": 4, "q": 4,
            "dx": 3, "dy": 3, "var_x": 4, "var_y": 4, "event_rate_hz": 1}


@pytest.fixture(scope="module")
def updates():
    ev, _ = one_blob(duration_us=80_000, seed=1)
    return Tracker(make_config(validation={"mode": "rule"}), W, H).process(ev)


@pytest.mark.parametrize("valid_only", [False, True])
def test_tracks_csv_round_trip(updates, tmp_path, valid_only):
    """Written rows read back equal to the printed precision; valid_only drops candidates;
    the header is the contract; canonical shape (λ1 >= λ2, θ in [0, π))."""
    path = tmp_path / "tracks.csv"
    with TrackCsvWriter(path, valid_only=valid_only) as w:
        half = updates.samples.shape[0] // 2
        w.write(updates.samples[:half])
        w.write(updates.samples[half:])
    assert path.read_text().splitlines()[0].split(",") == TRACK_COLUMNS
    assert TRACK_COLUMNS[:11] == CONTRACT_COLUMNS
    want = updates.samples
    if valid_only:
        want = want[want["status"] == TrackStatus.VALID]
    got = read_tracks_csv(path)
    assert w.rows == want.shape[0] == got.shape[0] > 20
    for f in ("t_us", "track_id", "status", "n_events"):
        np.testing.assert_array_equal(got[f], want[f])
    for f, d in DECIMALS.items():
        np.testing.assert_allclose(got[f], want[f], rtol=0, atol=0.5 * 10.0 ** -d + 1e-12)
    assert np.all(got["lambda1"] >= got["lambda2"])
    assert np.all((got["theta"] >= 0) & (got["theta"] < np.pi + 1e-4))


def test_lifecycle_file_format(updates, tmp_path):
    path = tmp_path / "life.csv"
    with LifecycleCsvWriter(path) as w:
        w.write(updates.lifecycle)
    lines = path.read_text().splitlines()
    assert lines[0].split(",") == LIFECYCLE_COLUMNS
    assert len(lines) == 1 + updates.lifecycle.shape[0]
    first = lines[1].split(",")
    assert first[2:4] == ["create", "detected"] and first[6] == "0"
    assert any(",promote,rule_accept," in ln for ln in lines)


@pytest.mark.parametrize("body,pattern", [
    ("", r"empty file"),
    ("t_us,track_id,status,x,y\n", r"header lacks column\(s\) \['vx'"),
    (",".join(CONTRACT_COLUMNS) + "\n1,1,lost,0,0,0,0,1,1,0,3\n", r"line 2: status 'lost'"),
    (",".join(CONTRACT_COLUMNS) + "\n1,1,valid,0,0,0,0,1,1,0,3\n1,1,valid,zero,0,0,0,1,1,0,3\n",
     r"line 3: could not convert"),
])
def test_read_tracks_csv_errors_name_the_line(body, pattern, tmp_path):
    p = tmp_path / "t.csv"
    p.write_text(body)
    with pytest.raises(InputError, match=pattern):
        read_tracks_csv(p)


def test_read_tracks_csv_contract_columns_only(tmp_path):
    """Only the 11 contract columns: extra float fields read as NaN."""
    p = tmp_path / "t.csv"
    p.write_text(",".join(CONTRACT_COLUMNS) + "\n1000,3,valid,1.5,2.5,10,20,2,1,0.5,40\n")
    (row,) = read_tracks_csv(p)
    assert (row["t_us"], row["track_id"], row["status"], row["n_events"]) == (1000, 3, 2, 40)
    assert row["x"] == 1.5 and np.isnan(row["var_x"])
