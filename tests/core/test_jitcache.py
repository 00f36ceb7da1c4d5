"""The numba cache guard covers every kernel source and drops stale caches when one changes."""

from __future__ import annotations

from pathlib import Path

import pytest

from aemot_core import _jitcache

PKG = Path(_jitcache.__file__).resolve().parent


def test_every_numba_module_and_what_it_reads_is_covered():
    sources = set(_jitcache.kernel_sources())
    kernel_modules = {p.resolve() for p in PKG.rglob("*.py") if "**KERNEL" in p.read_text()}
    assert kernel_modules and kernel_modules <= sources
    for name in ("params.py", "tracks.py", "outputs.py", "ekf.py", "detector.py",
                 "kernel/codes.py", "kernel/driver.py", "kernel/association.py"):
        assert PKG / name in sources, name
    # config.py is imported by params.py only for type checking: no kernel reads it
    assert PKG / "config.py" not in sources


def _fake_tree(root: Path) -> Path:
    pkg = root / "aemot_core"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "kern.py").write_text(
        "from typing import TYPE_CHECKING\n"
        "from aemot_core import _jitcache\n"
        "from aemot_core.table import ROWS\n"
        "from . import helper\n"
        "if TYPE_CHECKING:\n    from aemot_core.heavy import X\n"
        "def f():\n    from aemot_core.lazy import Y\n")
    (pkg / "sub" / "helper.py").write_text("K = 1\n")
    (pkg / "table.py").write_text("ROWS = 3\n")
    (pkg / "heavy.py").write_text("X = 1\n")
    (pkg / "lazy.py").write_text("Y = 1\n")
    (pkg / "unrelated.py").write_text("Z = 1\n")
    return pkg


def test_sources_are_derived_from_module_level_imports(tmp_path, monkeypatch):
    pkg = _fake_tree(tmp_path)
    monkeypatch.setattr(_jitcache, "_PKG", pkg)
    monkeypatch.setattr(_jitcache, "_ROOT", tmp_path)
    got = {p.relative_to(tmp_path).as_posix() for p in _jitcache.kernel_sources()
           if tmp_path in p.parents}
    # (``from . import helper`` imports the package ``sub`` and its module ``helper``)
    assert got == {"aemot_core/sub/kern.py", "aemot_core/sub/helper.py", "aemot_core/table.py",
                   "aemot_core/__init__.py", "aemot_core/sub/__init__.py"}


@pytest.mark.parametrize("numba_cache_dir", [False, True])
def test_a_changed_table_drops_the_caches_of_every_covered_directory(tmp_path, monkeypatch,
                                                                     numba_cache_dir):
    from numba.core import config as nb_config

    pkg = _fake_tree(tmp_path / "src")
    monkeypatch.setattr(_jitcache, "_PKG", pkg)
    monkeypatch.setattr(_jitcache, "_ROOT", tmp_path / "src")
    monkeypatch.setattr(nb_config, "CACHE_DIR",
                        str(tmp_path / "nbcache") if numba_cache_dir else "")
    _, dirs = _jitcache.cache_dirs(_jitcache.kernel_sources())
    if numba_cache_dir:  # numba's per-directory subfolders of NUMBA_CACHE_DIR
        caches = [d for d in dirs if (tmp_path / "nbcache") in d.parents]
        assert len(caches) == 2
    else:
        caches = [pkg / "__pycache__", pkg / "sub" / "__pycache__"]
        assert set(caches) <= set(dirs)

    def stale_files():
        for d in caches:
            d.mkdir(parents=True, exist_ok=True)
            (d / "kern.f-1.py311.nbi").write_text("x")
            (d / "kern.f-1.py311.1.nbc").write_text("x")

    def run_check():
        monkeypatch.setattr(_jitcache, "_done", False)
        _jitcache.check()
        return sorted(p.name for d in caches for p in d.glob("*.nb?"))

    stale_files()
    assert run_check() == []                 # first run: no marker, caches dropped
    stale_files()
    assert len(run_check()) == 4             # nothing changed: caches kept
    (pkg / "table.py").write_text("ROWS = 4\n")
    assert run_check() == []                 # a table a kernel reads changed: dropped
    stale_files()
    (pkg / "unrelated.py").write_text("Z = 2\n")
    assert len(run_check()) == 4             # not a kernel source: kept
