"""NumPy and CSV/TXT readers and the writers: aliases, layouts, round trips, chunking."""

from __future__ import annotations

import numpy as np
import pytest

from aemot_core.errors import FormatError
from aemot_core.events import EVENT_DTYPE
from aemot_core.io import open_events, open_writer, read_events, write_events


@pytest.fixture
def events():
    rng = np.random.default_rng(3)
    n = 5003
    ev = np.empty(n, EVENT_DTYPE)
    ev["x"] = rng.integers(0, 640, n)
    ev["y"] = rng.integers(0, 480, n)
    ev["p"] = rng.choice([-1, 1], n)
    ev["t"] = 1_600_000_000_000_000 + np.sort(rng.integers(0, 10**6, n))
    return ev


@pytest.mark.parametrize("ext", [".npy", ".npz", ".csv", ".txt"])
@pytest.mark.parametrize("chunk", [1, 7, 1_000_000])
def test_round_trip(tmp_path, events, ext, chunk):
    path = tmp_path / f"ev{ext}"
    assert write_events(path, events, width=640, height=480) == events.shape[0]
    src = open_events(path, chunk_events=chunk)
    got = np.concatenate(list(src))
    assert got.dtype == EVENT_DTYPE
    assert np.array_equal(got, events)
    if ext == ".npz":
        assert (src.width, src.height) == (640, 480)


def test_npy_written_in_chunks_is_a_plain_npy(tmp_path, events):
    path = tmp_path / "stream.npy"
    with open_writer(path) as w:
        for i in range(0, events.shape[0], 1000):
            w.write(events[i : i + 1000])
    loaded = np.load(path)
    assert loaded.dtype == EVENT_DTYPE and np.array_equal(loaded, events)


def test_writer_accepts_chunks_and_refuses_unsorted(tmp_path, events):
    write_events(tmp_path / "a.npy", open_events_from(events, tmp_path))
    assert np.array_equal(np.load(tmp_path / "a.npy"), events)
    with pytest.raises(FormatError, match="not sorted"):
        write_events(tmp_path / "b.npy", events[::-1])
    with pytest.raises(FormatError, match="cannot write"):
        write_events(tmp_path / "b.h5", events)


def open_events_from(events, tmp_path):
    np.save(tmp_path / "src.npy", events)
    return open_events(tmp_path / "src.npy", chunk_events=777)


def test_npy_aliases_and_01_polarity(tmp_path, events):
    foreign = np.empty(events.shape[0], [("t", "<u8"), ("x", "<i4"), ("y", "<i4"),
                                          ("polarity", "u1")])
    foreign["t"], foreign["x"], foreign["y"] = events["t"], events["x"], events["y"]
    foreign["polarity"] = events["p"] > 0
    np.save(tmp_path / "f.npy", foreign)
    got, meta = read_events(tmp_path / "f.npy")
    assert meta["format"] == "npy" and np.array_equal(got, events)


def test_npy_plain_array_column_inference(tmp_path, events):
    plain = np.stack([events["t"], events["x"], events["y"], events["p"] > 0], axis=1)
    np.save(tmp_path / "plain.npy", plain.astype(np.int64))
    assert np.array_equal(read_events(tmp_path / "plain.npy")[0], events)
    assert np.array_equal(read_events(tmp_path / "plain.npy", columns="t,x,y,p")[0], events)
    ambiguous = np.zeros((10, 4), np.int64)
    np.save(tmp_path / "amb.npy", ambiguous)
    with pytest.raises(FormatError, match="columns="):
        open_events(tmp_path / "amb.npy")


def test_npy_missing_field(tmp_path):
    np.save(tmp_path / "bad.npy", np.zeros(3, [("x", "<u2"), ("y", "<u2"), ("t", "<i8")]))
    with pytest.raises(FormatError, match=r"none for \['p'\]"):
        open_events(tmp_path / "bad.npy")


def test_npz_separate_members(tmp_path, events):
    np.savez_compressed(tmp_path / "m.npz", x=events["x"], y=events["y"],
                        polarity=(events["p"] > 0).astype(np.uint8), ts=events["t"])
    got = np.concatenate(list(open_events(tmp_path / "m.npz", chunk_events=999)))
    assert np.array_equal(got, events)


def test_npz_truncated(tmp_path, events):
    write_events(tmp_path / "a.npz", events)
    data = (tmp_path / "a.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="cut.npz"):
        read_events(tmp_path / "cut.npz")


def _text(events, order, sep=",", header=True, p01=True, t_seconds=False):
    cols = {"x": events["x"], "y": events["y"],
            "p": (events["p"] > 0).astype(int) if p01 else events["p"], "t": events["t"]}
    lines = [sep.join(order)] if header else []
    for i in range(events.shape[0]):
        vals = [f"{cols[c][i] / 1e6:.6f}" if (c == "t" and t_seconds) else str(cols[c][i])
                for c in order]
        lines.append(sep.join(vals))
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    "order,sep,header",
    [("xypt", ",", True), ("txyp", ",", True), ("xytp", ";", True), ("txyp", " ", True),
     ("xypt", ",", False), ("txyp", "\t", False), ("txyp", "   ", False)],
)
def test_csv_layouts(tmp_path, events, order, sep, header):
    path = tmp_path / "e.txt"
    path.write_text(_text(events, order, sep, header))
    got = np.concatenate(list(open_events(path, chunk_events=500)))
    assert np.array_equal(got, events)


def test_csv_rpg_seconds_and_named_header(tmp_path, events):
    ev = events.copy()
    ev["t"] -= ev["t"][0] - 1000  # seconds with 6 decimals keep µs exactly for small t
    path = tmp_path / "events.txt"
    path.write_text(_text(ev, "txyp", " ", header=False, t_seconds=True))
    assert np.array_equal(read_events(path)[0], ev)
    named = tmp_path / "named.csv"
    named.write_text("# exported\ntimestamp,x,y,polarity,extra\n" + "\n".join(
        f"{t},{x},{y},{int(p > 0)},9" for x, y, p, t in ev[:50].tolist()) + "\n")
    assert np.array_equal(read_events(named)[0], ev[:50])


def test_csv_bad_lines(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("x,y,p,t\n1,2,1,10\n3,4,0\n")
    with pytest.raises(FormatError, match=r"bad.csv.*line"):
        read_events(path)
    path.write_text("x,y,p,t\n1,2,1,10\n3,oops,0,11\n")
    with pytest.raises(FormatError, match="bad.csv"):
        read_events(path)
    path.write_text("a,b,c,d\n1,2,1,10\n")
    with pytest.raises(FormatError, match="header names"):
        read_events(path)


def test_slightly_unsorted_input_is_stably_sorted(tmp_path, events):
    shuffled = events.copy()
    rng = np.random.default_rng(0)
    # swap neighbours here and there: time goes back by at most a few µs
    idx = rng.choice(np.arange(0, events.shape[0] - 1), 300, replace=False)
    for i in idx:
        shuffled[[i, i + 1]] = shuffled[[i + 1, i]]
    np.save(tmp_path / "u.npy", shuffled)
    expected = shuffled[np.argsort(shuffled["t"], kind="stable")]  # ties keep file order
    for chunk in (3, 64, 10_000):
        got = np.concatenate(list(open_events(tmp_path / "u.npy", chunk_events=chunk)))
        assert np.array_equal(got, expected), chunk


def test_disorder_beyond_the_look_ahead_is_refused(tmp_path, events):
    moved = events.copy()
    moved["t"][100] = moved["t"][10]  # 90 events too late, yet < 1 s back
    np.save(tmp_path / "m.npy", moved)
    with pytest.raises(FormatError, match="more than one chunk"):
        list(open_events(tmp_path / "m.npy", chunk_events=8))
    # a chunk big enough to hold the disorder sorts it
    got = np.concatenate(list(open_events(tmp_path / "m.npy", chunk_events=200)))
    assert np.array_equal(got, moved[np.argsort(moved["t"], kind="stable")])


def test_pack_events_numba_and_numpy_paths_agree():
    from aemot_core.io import _source

    rng = np.random.default_rng(9)
    n = _source._PACK_NUMBA_MIN + 5
    cols = (rng.integers(0, 2000, n).astype(np.int32), rng.integers(0, 2000, n).astype(np.uint16),
            rng.random(n) > 0.5, rng.integers(0, 2**40, n).astype(np.uint64))
    big = _source.pack_events(*cols)  # numba kernel
    small = np.concatenate([_source.pack_events(*(c[i : i + 100] for c in cols))
                            for i in range(0, n, 100)])  # numpy path
    assert np.array_equal(big, small)
    assert set(np.unique(big["p"])) == {-1, 1}


def test_sidecar_size_only_when_valid(tmp_path, events):
    np.save(tmp_path / "ev.npy", events)
    assert open_events(tmp_path / "ev.npy").width is None
    (tmp_path / "meta.json").write_text('{"width": "640", "height": 480}')
    assert open_events(tmp_path / "ev.npy").width is None  # not an integer: ignored
    (tmp_path / "ev.json").write_text('{"width": 640, "height": 480}')
    src = open_events(tmp_path / "ev.npy")
    assert (src.width, src.height, src.size_source) == (640, 480, "sidecar ev.json")
    src = open_events(tmp_path / "ev.npy", width=700, height=500)
    assert (src.width, src.height, src.size_source) == (700, 500, "argument")


def test_scan_events_numba_and_numpy_paths_agree(events):
    from aemot_core.io import _source

    shuffled = events.copy()
    shuffled[[10, 11]] = shuffled[[11, 10]]
    for ev in (events, shuffled):
        t = ev["t"]
        expected = (int(ev["x"].max()), int(ev["y"].max()), bool(np.all(t[1:] >= t[:-1])),
                    int(t.min()))
        assert _source.scan_events(ev) == expected  # numba kernel (n >= _PACK_NUMBA_MIN)
        assert _source.scan_events(ev[:100]) == (  # numpy path
            int(ev["x"][:100].max()), int(ev["y"][:100].max()),
            bool(np.all(t[1:100] >= t[:99])), int(t[:100].min()))
