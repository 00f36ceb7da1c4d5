"""The one canonical event layout.

``EVENT_DTYPE`` is a packed structured dtype (13 bytes/event):

=====  ======  =====================================================
field  dtype   meaning
=====  ======  =====================================================
x      <u2     column, pixels, 0 <= x < width (rightwards)
y      <u2     row, pixels, 0 <= y < height (downwards)
p      i1      polarity, +1 (brighter) or -1 (darker)
t      <i8     timestamp, microseconds, non-decreasing
=====  ======  =====================================================

It is the layout of the ``events.npy`` files in the shared real recordings, of every ``.npy``
that ``aemot`` writes, and of the binary payload of the wire ``EventBatch`` message.
"""

from __future__ import annotations

import numpy as np

EVENT_DTYPE = np.dtype([("x", "<u2"), ("y", "<u2"), ("p", "i1"), ("t", "<i8")])

#: Field names accepted as aliases when coercing foreign structured arrays.
FIELD_ALIASES = {
    "x": ("x",),
    "y": ("y",),
    "p": ("p", "polarity", "pol"),
    "t": ("t", "t_us", "ts", "timestamp"),
}


def empty_events(n: int = 0) -> np.ndarray:
    """Return a zero-filled event array of length ``n`` with :data:`EVENT_DTYPE`."""
    return np.zeros(n, dtype=EVENT_DTYPE)


def make_events(x, y, p, t) -> np.ndarray:
    """Build an :data:`EVENT_DTYPE` array from four equal-length sequences.

    Polarity is mapped ``p > 0 -> +1`` and everything else to ``-1`` (so both {0,1} and
    {-1,+1} encodings work). No range checks happen here; :func:`aemot_core.validate.check_events`
    does them.
    """
    x = np.asarray(x)
    n = x.shape[0]
    ev = np.empty(n, dtype=EVENT_DTYPE)
    ev["x"] = x
    ev["y"] = np.asarray(y)
    ev["p"] = np.where(np.asarray(p) > 0, 1, -1)
    ev["t"] = np.asarray(t)
    return ev
