"""Keep numba's on-disk cache consistent across source changes.

numba invalidates a cached function only when *its own* file changes, not when a function it
calls (and has compiled in) changes in another file. Every numba module of the core calls
:func:`check` at import: if the combined hash of all kernel sources differs from the one
recorded next to the cache, the stale cache files are deleted before anything is loaded.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

log = logging.getLogger(__name__)

_HERE = Path(__file__).parent

#: numba options of every per-event kernel. ``_nrt=False`` compiles without numba's reference
#: counting: otherwise every call of a helper that is not inlined increments and decrements
#: the reference count of each array argument with an atomic call (``NRT_incref`` /
#: ``NRT_decref``), which measured 40 % of the tracker's time (perf on the issue-2 scene).
#: The kernels therefore never allocate: scratch arrays are passed in by the caller.
KERNEL = dict(cache=True, _nrt=False)
_SOURCES = ("ekf.py", "detector.py", "kernel.py", "tracks.py", "outputs.py", "_jitcache.py")
_done = False


def check() -> None:
    global _done
    if _done:
        return
    _done = True
    h = hashlib.sha256()
    for name in _SOURCES:
        p = _HERE / name
        if p.exists():
            h.update(p.read_bytes())
    digest = h.hexdigest()
    cache_dir = _HERE / "__pycache__"
    marker = cache_dir / "aemot_kernels.sha256"
    try:
        if marker.exists() and marker.read_text().strip() == digest:
            return
        removed = 0
        if cache_dir.is_dir():
            for f in list(cache_dir.glob("*.nbi")) + list(cache_dir.glob("*.nbc")):
                f.unlink(missing_ok=True)
                removed += 1
        cache_dir.mkdir(exist_ok=True)
        marker.write_text(digest)
        if removed:
            log.info("kernel sources changed: removed %d stale numba cache files", removed)
    except OSError as e:  # read-only install: numba then falls back to its own cache rules
        log.debug("cannot maintain the numba cache marker: %s", e)
