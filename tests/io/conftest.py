"""Fixtures for the reader tests: the shared real recordings, located from the repo root."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
REAL_DIR = REPO_ROOT.parent / "shared" / "data" / "real"


def real_recordings() -> list[tuple[str, Path]]:
    """(id, path) of every original file (and ROS 2 bag folder) in ../shared/data/real."""
    if not REAL_DIR.is_dir():
        return []
    out = []
    for folder in sorted(p for p in REAL_DIR.iterdir() if p.is_dir()):
        meta_path = folder / "meta.json"
        if not meta_path.exists():
            continue
        meta = json.loads(meta_path.read_text())
        for name in meta.get("original_files", []):
            if name.endswith(".yaml"):
                out.append((f"{folder.name}/", folder))  # the ROS 2 bag folder itself
            else:
                out.append((f"{folder.name}/{name}", folder / name))
    return out


RECORDINGS = real_recordings()
NEEDS_REAL = pytest.mark.skipif(
    not RECORDINGS, reason=f"shared real recordings not found at {REAL_DIR}"
)


def reference(path: Path) -> tuple[np.ndarray, dict]:
    """events.npy and meta.json of the recording that ``path`` belongs to."""
    folder = path if path.is_dir() else path.parent
    return np.load(folder / "events.npy"), json.loads((folder / "meta.json").read_text())


def real_file(suffix: str) -> Path:
    """The first real original file with this suffix (skips the test if there is none)."""
    for _, path in RECORDINGS:
        if path.suffix == suffix:
            return path
    pytest.skip(f"no real {suffix} recording in {REAL_DIR}")
