"""Input validation: the public layer that checks events before they reach numba.

Bad input never reaches a kernel. With ``policy="raise"`` the first problem raises an
:class:`~aemot_core.errors.InputError` naming the row, the value and the remedy; with
``policy="drop"`` offending events are removed and counted per category.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit

from aemot_core.errors import InputError
from aemot_core.events import FIELD_ALIASES


class EventColumns(NamedTuple):
    """Validated, contiguous event columns as the kernels take them."""

    x: np.ndarray   # int32
    y: np.ndarray   # int32
    p: np.ndarray   # int8, +1 / -1
    t: np.ndarray   # int64, µs, non-decreasing
    keep: np.ndarray | None  # bool mask over the input (None = all kept)


@dataclass
class DropCounts:
    """Events dropped by validation, per category."""

    out_of_range: int = 0
    non_finite: int = 0
    time_backwards: int = 0
    by_category: dict[str, int] = field(default_factory=dict)

    def total(self) -> int:
        return self.out_of_range + self.non_finite + self.time_backwards

    def as_dict(self) -> dict[str, int]:
        return {"out_of_range": self.out_of_range, "non_finite": self.non_finite,
                "time_backwards": self.time_backwards}


def _field(events: np.ndarray, name: str) -> np.ndarray:
    names = events.dtype.names or ()
    for alias in FIELD_ALIASES[name]:
        if alias in names:
            return events[alias]
    raise InputError(
        f"events lack field {name!r} (accepted names: {FIELD_ALIASES[name]}); got fields "
        f"{list(names)}. Pass a structured array with fields x, y, p, t (t in µs), e.g. "
        f"aemot_core.events.make_events(x, y, p, t)")


@njit(cache=True, nogil=True)
def _columns_if_clean(xs, ys, ps, ts, width, height, last_t, x32, y32, p8, t64):
    """One pass over integer columns: fill the kernel columns and return True when every
    event is on the sensor and no timestamp goes back; False at the first problem (the
    caller then runs the full checks, which name it)."""
    prev = last_t
    for k in range(xs.shape[0]):
        x = xs[k]
        y = ys[k]
        t = ts[k]
        if x < 0 or x >= width or y < 0 or y >= height or t < prev:
            return False
        prev = t
        x32[k] = x
        y32[k] = y
        p8[k] = 1 if ps[k] > 0 else -1
        t64[k] = t
    return True


# native-endian dtypes of the one-pass path (each combination is one compiled specialisation)
_FAST_XY = {np.dtype(c) for c in ("=u2", "=i2", "=u4", "=i4", "=i8")}
_FAST_P = {np.dtype(c) for c in ("=i1", "=u1", "=i2", "?")}
_FAST_T = {np.dtype(c) for c in ("=i8", "=u4", "=i4")}


def _fast_columns(xs, ys, ps, ts, width, height, last_t) -> EventColumns | None:
    """Kernel columns of a batch of integer fields that needs no dropping, else None."""
    if not (xs.dtype in _FAST_XY and ys.dtype in _FAST_XY and ps.dtype in _FAST_P
            and ts.dtype in _FAST_T):
        return None
    n = xs.shape[0]
    x32 = np.empty(n, np.int32)
    y32 = np.empty(n, np.int32)
    p8 = np.empty(n, np.int8)
    t64 = np.empty(n, np.int64)
    lo = np.iinfo(np.int64).min if last_t is None else int(last_t)
    if not _columns_if_clean(xs, ys, ps.view(np.uint8) if ps.dtype.kind == "b" else ps, ts,
                             int(width), int(height), lo, x32, y32, p8, t64):
        return None
    return EventColumns(x32, y32, p8, t64, None)


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def check_events(events: np.ndarray, width: int, height: int, last_t: int | None,
                 policy: str = "raise", drops: DropCounts | None = None,
                 index_offset: int = 0) -> EventColumns:
    """Validate a batch of events and return kernel-ready columns.

    Parameters
    ----------
    events : structured ndarray
        Fields ``x, y, p, t`` (aliases accepted, any numeric dtypes).
    width, height : int
        Sensor size (px); valid coordinates are ``0 <= x < width``, ``0 <= y < height``.
    last_t : int or None
        Time (µs) of the last event accepted before this batch; the batch must not go back.
    policy : {"raise", "drop"}
    drops : DropCounts, optional
        Incremented in ``drop`` mode.
    index_offset : int
        Global index of ``events[0]``, used in error messages.
    """
    if not isinstance(events, np.ndarray) or events.dtype.names is None:
        raise InputError(
            f"events must be a numpy structured array with fields x, y, p, t; got "
            f"{type(events).__name__}{'' if not isinstance(events, np.ndarray) else ' of dtype ' + str(events.dtype)}")
    if events.ndim != 1:
        raise InputError(f"events must be one-dimensional, got shape {events.shape}")
    xs = _field(events, "x")
    ys = _field(events, "y")
    ps = _field(events, "p")
    ts = _field(events, "t")
    for name, col in (("x", xs), ("y", ys), ("p", ps), ("t", ts)):
        if col.dtype.kind not in "iuf b":
            raise InputError(f"event field {name!r} has non-numeric dtype {col.dtype}; "
                             f"expected integers (t in µs)")
        if col.ndim != 1:
            raise InputError(f"event field {name!r} holds {col.shape[1:]} values per event; "
                             f"expected one scalar per event")
    if policy not in ("raise", "drop"):
        raise InputError(f"unknown on_invalid policy {policy!r}; use 'raise' or 'drop'")
    fast = _fast_columns(xs, ys, ps, ts, width, height, last_t)
    if fast is not None:
        return fast
    n = events.shape[0]
    bad_finite = np.zeros(n, bool)
    for col in (xs, ys, ps, ts):
        if col.dtype.kind == "f":
            bad_finite |= ~np.isfinite(col)
    if policy == "raise" and bad_finite.any():
        i = _first(bad_finite)
        raise InputError(f"event {index_offset + i} (row {i} of this batch) has a non-finite "
                         f"value: {events[i]!r}; remove NaN/inf rows or use on_invalid='drop'")
    with np.errstate(invalid="ignore"):
        xf = np.where(bad_finite, -1, xs).astype(np.float64)
        yf = np.where(bad_finite, -1, ys).astype(np.float64)
        tf = np.where(bad_finite, 0, ts)
    bad_range = ~bad_finite & ((xf < 0) | (xf >= width) | (yf < 0) | (yf >= height)
                               | (xf != np.floor(xf)) | (yf != np.floor(yf)))
    if policy == "raise" and bad_range.any():
        i = _first(bad_range)
        raise InputError(
            f"event {index_offset + i} (row {i} of this batch) is outside the "
            f"{width}x{height} sensor or not on a pixel: x={xs[i]!r}, y={ys[i]!r}; check "
            f"--width/--height (the sensor size) or use on_invalid='drop'")

    if ts.dtype.kind == "f":
        frac = ~bad_finite & (ts != np.floor(np.where(bad_finite, 0, ts)))
        if frac.any():
            if policy == "raise":
                i = _first(frac)
                raise InputError(f"event {index_offset + i}: timestamp {ts[i]!r} is not a "
                                 f"whole number of microseconds; convert t to integer µs")
            bad_range = bad_range | frac
    # timestamps must fit int64 µs (e.g. a float 1e30 or a uint64 >= 2**63 would wrap);
    # compared in float64 (a float16 column would overflow casting 2**62 to its own type)
    if ts.dtype.kind == "f" or (ts.dtype.kind == "u" and ts.dtype.itemsize >= 8):
        t_f64 = np.where(bad_finite, 0, ts).astype(np.float64)
        big = ~bad_finite & ((t_f64 > 2.0 ** 62) | (t_f64 < -(2.0 ** 62)))
        if big.any():
            if policy == "raise":
                i = _first(big)
                raise InputError(
                    f"event {index_offset + i} (row {i} of this batch): timestamp {ts[i]!r} is "
                    f"outside the int64 microsecond range; t must be integer µs (check the time "
                    f"unit) or use on_invalid='drop'")
            bad_range = bad_range | big
            tf = np.where(big, 0, tf)
    ok = ~(bad_finite | bad_range)
    t64 = tf.astype(np.int64) if tf.dtype != np.int64 else tf
    # time order: compare each event with the running maximum of accepted earlier events
    start = np.iinfo(np.int64).min if last_t is None else int(last_t)
    t_ok = np.where(ok, t64, np.iinfo(np.int64).min)
    runmax = np.maximum.accumulate(np.concatenate(([start], t_ok)))[:-1]
    bad_time = ok & (t64 < runmax)
    if policy == "raise" and bad_time.any():
        i = _first(bad_time)
        prev = int(runmax[i])
        raise InputError(
            f"event {index_offset + i} (row {i} of this batch) goes back in time: t={int(t64[i])} µs "
            f"after t={prev} µs; sort the events by t (aemot convert sorts) or use on_invalid='drop'")
    keep = ok & ~bad_time
    if drops is not None:
        drops.non_finite += int(bad_finite.sum())
        drops.out_of_range += int(bad_range.sum())
        drops.time_backwards += int(bad_time.sum())
    all_kept = bool(keep.all())
    sel = slice(None) if all_kept else keep
    x32 = np.ascontiguousarray(xf[sel], dtype=np.int32)
    y32 = np.ascontiguousarray(yf[sel], dtype=np.int32)
    p8 = np.ascontiguousarray(np.where(np.asarray(ps)[sel] > 0, 1, -1), dtype=np.int8)
    t_out = np.ascontiguousarray(t64[sel], dtype=np.int64)
    return EventColumns(x32, y32, p8, t_out, None if all_kept else keep)
