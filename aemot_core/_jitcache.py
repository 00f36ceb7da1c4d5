"""Keep numba's on-disk cache consistent across source changes.

numba invalidates a cached function only when *its own* file changes, not when a function it
calls (and has compiled in) or a constant it reads (an index IntEnum, a parameter table)
changes in another file. Every numba module of the core calls :func:`check` at import: if the
combined hash of all kernel sources differs from the one recorded next to the cache, the stale
cache files are deleted before anything is loaded.

The kernel sources are derived, not listed (:func:`kernel_sources`): every module of
``aemot_core`` that imports this one (i.e. compiles with :data:`KERNEL`), plus every
``aemot_core`` module those import at module level, transitively. A new numba module or a new
table it reads is therefore covered without editing anything here. The caches are looked for
where numba puts them (:func:`cache_dirs`: ``__pycache__``, ``NUMBA_CACHE_DIR``, or numba's
user-wide fallback).
"""

from __future__ import annotations

import hashlib
import logging
import re
from pathlib import Path

log = logging.getLogger(__name__)

_PKG = Path(__file__).parent
_ROOT = _PKG.parent

#: numba options of every per-event kernel. ``_nrt=False`` compiles without numba's reference
#: counting: otherwise every call of a helper that is not inlined increments and decrements
#: the reference count of each array argument with an atomic call (``NRT_incref`` /
#: ``NRT_decref``), which measured 40 % of the tracker's time (perf on the issue-2 scene).
#: The kernels therefore never allocate: scratch arrays are passed in by the caller.
KERNEL = dict(cache=True, _nrt=False)
_MARKERS = ("from aemot_core._jitcache import", "from aemot_core import _jitcache")
_done = False


def _module_file(name: str) -> Path | None:
    """The source file of module ``name`` (``aemot_core.x.y``), or None if it is not one."""
    if name != "aemot_core" and not name.startswith("aemot_core."):
        return None
    base = _ROOT.joinpath(*name.split("."))
    for p in (base.with_suffix(".py"), base / "__init__.py"):
        if p.is_file():
            return p
    return None


#: a module-level (unindented) import statement: ``from X import names`` or ``import X``
_IMPORT = re.compile(r"^(?:from[ \t]+(\.*[\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n]*)"
                     r"|import[ \t]+([^\n]*))", re.M)


def _imports(path: Path) -> set[Path]:
    """``aemot_core`` source files imported at module level by ``path``.

    Only unindented statements count: imports inside functions or ``if TYPE_CHECKING:``
    blocks cannot put names into a kernel. (A regular expression, not :mod:`ast`: this runs
    at every process start, and parsing cost ~35 ms.)
    """
    out: set[Path] = set()
    package = path.relative_to(_ROOT).parts[:-1]
    for m in _IMPORT.finditer(path.read_text(encoding="utf-8")):
        mod, names, plain = m.groups()
        if plain is not None:
            candidates = [n.split(" as ")[0].strip() for n in plain.split("#")[0].split(",")]
        else:
            level = len(mod) - len(mod.lstrip("."))
            mod = mod.lstrip(".")
            if level:
                base = ".".join(package[: len(package) - level + 1])
                mod = f"{base}.{mod}" if mod else base
            # ``from pkg import sub`` imports the submodule ``pkg.sub``
            listed = re.sub(r"#[^\n]*", "", names).strip("()")
            candidates = [mod] + [f"{mod}.{n.split(' as ')[0].strip()}"
                                  for n in listed.split(",") if n.strip()]
        for name in candidates:
            f = _module_file(name)
            if f is not None and f != path:
                out.add(f)
    return out


def kernel_sources() -> list[Path]:
    """Every source file whose content can be compiled into a cached kernel, sorted."""
    todo = [p for p in _PKG.rglob("*.py")
            if any(m in p.read_text(encoding="utf-8") for m in _MARKERS)]
    seen: set[Path] = set()
    while todo:
        p = todo.pop().resolve()
        if p in seen:
            continue
        seen.add(p)
        todo.extend(_imports(p))
    return sorted(seen)


def cache_dirs(sources: list[Path]) -> tuple[Path, list[Path]]:
    """Where numba may keep the caches of ``sources``: ``(marker directory, cache directories)``.

    numba writes next to the source (``__pycache__``) unless ``NUMBA_CACHE_DIR`` is set (then
    into a per-directory subfolder of it, as the deploy image does), and falls back to a
    user-wide directory when ``__pycache__`` is not writable; all are covered. The subfolder
    names are numba's own (``_CacheLocator.get_suitable_cache_subpath``).
    """
    dirs = {p.parent / "__pycache__" for p in sources}
    marker_dir = _PKG / "__pycache__"
    try:
        from numba.core import config as nb_config
        from numba.core.caching import _CacheLocator
        from numba.misc.appdirs import AppDirs

        roots = [Path(AppDirs(appname="numba", appauthor=False).user_cache_dir)]
        if nb_config.CACHE_DIR:
            roots.append(Path(nb_config.CACHE_DIR))
            marker_dir = Path(nb_config.CACHE_DIR)
        for p in sources:
            sub = _CacheLocator.get_suitable_cache_subpath(str(p))
            dirs.update(root / sub for root in roots)
    except (ImportError, AttributeError) as e:  # another numba layout: in-tree caches only
        log.debug("numba cache locations unknown (%s): only __pycache__ is checked", e)
    return marker_dir, sorted(dirs)


def check() -> None:
    """Delete stale numba cache files if any kernel source changed since they were written."""
    global _done
    if _done:
        return
    _done = True
    sources = kernel_sources()
    h = hashlib.sha256()
    for p in sources:
        h.update(str(p.relative_to(_ROOT)).encode())
        h.update(b"\0")
        h.update(p.read_bytes())
    digest = h.hexdigest()
    marker_dir, dirs = cache_dirs(sources)
    # one marker per checkout: several may share one NUMBA_CACHE_DIR
    checkout = hashlib.sha1(str(_PKG).encode()).hexdigest()[:12]
    marker = marker_dir / f"aemot_kernels-{checkout}.sha256"
    try:
        if marker.exists() and marker.read_text().strip() == digest:
            return
        removed = 0
        for cache_dir in dirs:
            if cache_dir.is_dir():
                for f in list(cache_dir.glob("*.nbi")) + list(cache_dir.glob("*.nbc")):
                    f.unlink(missing_ok=True)
                    removed += 1
        marker_dir.mkdir(parents=True, exist_ok=True)
        marker.write_text(digest)
        if removed:
            log.info("kernel sources changed: removed %d stale numba cache files", removed)
    except OSError as e:  # read-only install: numba then falls back to its own cache rules
        log.debug("cannot maintain the numba cache marker: %s", e)
