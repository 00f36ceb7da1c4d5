"""numba kernel that packs separate x, y, p, t columns into an EVENT_DTYPE array.

numpy assigns fields of the packed 13-byte :data:`~aemot_core.events.EVENT_DTYPE` through a
slow strided path (measured: 11.7 ms per million events); one numba loop does it in ~2 ms.
"""

from __future__ import annotations

import numba


@numba.njit(cache=True, nogil=True)
def _pack_kernel(x, y, p, t, out):
    """Write ``out[i] = (x[i], y[i], +1 if p[i] > 0 else -1, t[i])`` for every ``i``.

    Parameters
    ----------
    x, y : integer arrays, shape (n,)
        Pixel column and row (values must fit uint16; not checked here).
    p : bool or numeric array, shape (n,)
        Polarity in any encoding; ``p > 0`` is ON.
    t : integer array, shape (n,)
        Timestamps in µs.
    out : EVENT_DTYPE array, shape (n,)
        Written in place.
    """
    for i in range(out.size):
        out[i].x = x[i]
        out[i].y = y[i]
        out[i].p = 1 if p[i] > 0 else -1
        out[i].t = t[i]


@numba.njit(cache=True, nogil=True)
def _scan_kernel(ev):
    """One pass over an EVENT_DTYPE array: (max x, max y, sorted by t?, min t).

    Replaces four numpy passes over the strided fields of the packed dtype (bounds check,
    sort check, look-ahead minimum) with one; ``ev`` must be non-empty.

    Returns
    -------
    max_x, max_y : int
    is_sorted : bool
        True when ``t`` is non-decreasing.
    t_min : int
        Smallest timestamp (µs).
    """
    mx = 0
    my = 0
    t_prev = ev[0].t
    t_min = t_prev
    ok = True
    for i in range(ev.size):
        e = ev[i]
        if e.x > mx:
            mx = e.x
        if e.y > my:
            my = e.y
        t = e.t
        if t < t_prev:
            ok = False
        if t < t_min:
            t_min = t
        t_prev = t
    return mx, my, ok, t_min
