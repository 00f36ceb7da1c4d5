"""Shared helpers of the fuzz suite: locating the real recordings, the checked property."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from aemot_core.errors import FormatError, InputError
from aemot_core.events import EVENT_DTYPE

REPO_ROOT = Path(__file__).resolve().parents[2]
REAL_DIR = REPO_ROOT.parent / "shared" / "data" / "real"

#: every extension the readers recognise, as the brief lists them (+ .db3 for ROS 2 bags)
EXTENSIONS = (".raw", ".dat", ".aedat4", ".npy", ".npz", ".csv", ".h5", ".bag", ".db3")


def real_files() -> list[Path]:
    """Original binary recordings (not events.npy) of ../shared/data/real, sorted."""
    if not REAL_DIR.is_dir():
        return []
    out = []
    for folder in sorted(p for p in REAL_DIR.iterdir() if p.is_dir()):
        meta_path = folder / "meta.json"
        names = []
        if meta_path.exists():
            names = json.loads(meta_path.read_text()).get("original_files", [])
        for name in names:
            p = folder / name
            if p.is_file() and p.suffix.lower() in EXTENSIONS:
                out.append(p)
    return out


REAL_FILES = real_files()
NEEDS_REAL = pytest.mark.skipif(not REAL_FILES, reason=f"no real recordings at {REAL_DIR}")

_counter = itertools.count()


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory) -> Path:
    """One directory per module (hypothesis cannot use function-scoped tmp_path)."""
    return tmp_path_factory.mktemp("fuzz")


def fresh_path(folder: Path, ext: str) -> Path:
    """A new file name in its own sub-folder (so no meta.json/sidecar is ever beside it)."""
    d = folder / f"case{next(_counter):06d}"
    d.mkdir()
    return d / f"input{ext}"


def _read_in_fork(path: Path, timeout_s: float = 25.0) -> None:
    """check_read in a forked child.

    The ``aedat`` package used to panic (pyo3 ``PanicException``) or abort the interpreter on
    a damaged AEDAT4 header; ``aemot_core.io._aedat4.check_header`` prevents that now, and the
    fork keeps a regression from killing the test session: it fails the test instead.
    """
    import os
    import time

    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child
        os.close(r)
        code, text = 0, b""
        try:
            check_read(path, _isolated=True)
        except AssertionError as e:
            code, text = 3, repr(e).encode()
        except BaseException as e:  # noqa: BLE001 - reported to the parent
            code = 2 if type(e).__name__ == "PanicException" else 4
            text = f"{type(e).__name__}: {e}".encode()
        os.write(w, text[:4000])
        os._exit(code)
    os.close(w)
    deadline = time.monotonic() + timeout_s
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        if time.monotonic() > deadline:
            os.kill(pid, 9)
            os.waitpid(pid, 0)
            os.close(r)
            raise AssertionError(f"{path}: reader hung for > {timeout_s} s")
        time.sleep(0.005)
    with os.fdopen(r, "rb") as fp:
        text = fp.read().decode(errors="replace")
    assert not os.WIFSIGNALED(status), \
        f"{path}: the AEDAT4 reader killed the process (signal {os.WTERMSIG(status)})"
    code = os.WEXITSTATUS(status)
    assert code == 0, f"{path}: {'Rust panic escaped: ' if code == 2 else ''}{text}"


def check_read(path: Path, _isolated: bool = False, **kwargs) -> np.ndarray | None:
    """The reader property: valid events, or FormatError/InputError naming the file.

    Any other exception type propagates and fails the test. Files detected as AEDAT4 are
    read in a forked child (see ``_read_in_fork``).
    """
    from aemot_core.io import detect_format, open_events

    import warnings

    try:
        fmt = detect_format(path)
        if fmt == "aedat4" and not _isolated and kwargs.get("format") is None:
            _read_in_fork(path)
            return None
        with warnings.catch_warnings():
            # known minor bug, pinned by test_fuzz_io.py::test_csv_comment_only_block_warns
            warnings.filterwarnings("ignore", message="loadtxt: input contained no data")
            src = open_events(path, chunk_events=kwargs.pop("chunk_events", 4096), **kwargs)
            chunks = list(src)
    except (FormatError, InputError) as e:
        assert path.name in str(e) or str(path) in str(e), f"error does not name the file: {e}"
        return None
    ev = np.concatenate(chunks) if chunks else np.empty(0, EVENT_DTYPE)
    for c in chunks:
        assert c.dtype == EVENT_DTYPE, c.dtype
    assert ev.dtype == EVENT_DTYPE
    if ev.size:
        t = ev["t"]
        assert np.all(t[1:] >= t[:-1]), "events not sorted by t"
        assert set(np.unique(ev["p"]).tolist()) <= {-1, 1}, np.unique(ev["p"])
        if src.width is not None:
            assert int(ev["x"].max()) < int(src.width), (int(ev["x"].max()), src.width)
        if src.height is not None:
            assert int(ev["y"].max()) < int(src.height), (int(ev["y"].max()), src.height)
    return ev
