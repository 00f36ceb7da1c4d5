"""The per-event driver :func:`run_events` (see :mod:`aemot_core.kernel` for the order)."""

from __future__ import annotations

from numba import njit

from aemot_core import _jitcache
from aemot_core._jitcache import KERNEL

_jitcache.check()

from aemot_core.kernel.association import (  # noqa: E402
    _associate, _refresh_nearest_clock, _walk_params,
)
from aemot_core.kernel.codes import Count, Stop  # noqa: E402
from aemot_core.kernel.management import _detect  # noqa: E402
from aemot_core.kernel.ticks import LIFE_SLACK, _run_ticks, _tick_params  # noqa: E402
from aemot_core.kernel.update import _update_matched  # noqa: E402
from aemot_core.params import PF, PI  # noqa: E402
from aemot_core.tracks import SC  # noqa: E402


@njit(inline='always', **KERNEL)
def _room_for_event(pi, life, reqs, counts):
    """``Stop.DONE`` when the output buffers can take all that one event may write.

    One event writes at most one lifecycle row and one request per matched track (plus a
    creation). Reads the buffer sizes and ``counts``; modifies nothing.
    """
    mm = pi[PI.MAX_MATCHES]
    if life.shape[0] - counts[Count.LIFE] < mm + LIFE_SLACK:
        return Stop.LIFE_FULL
    if reqs.shape[0] - counts[Count.REQUESTS] < mm + 1:
        return Stop.REQUESTS_FULL
    return Stop.DONE


@njit(nogil=True, **KERNEL)
def run_events(ev_x, ev_y, ev_p, ev_t, start, stop, stop_on_request, ti, tf, ta, grid,
               sae_t, sae_init, flow, flow_set, tile_t, act_t, sc, pi, pf,
               samples, life, reqs, patches, assign, assign_offset, counts, matched, ages, seed):
    """Process events ``start:stop`` of the given columns.

    Parameters
    ----------
    ev_x, ev_y, ev_p, ev_t : (n,) arrays
        Validated event columns (px, px, polarity sign, µs; sorted by t).
    start, stop : int
        The events to process.
    stop_on_request : bool
        Return right after an event that produced a patch request.
    ti, tf, ta, grid : arrays
        The track bank (:class:`aemot_core.tracks.TrackBank`), modified.
    sae_t, sae_init, flow, flow_set, tile_t, act_t : arrays
        The detector maps (:class:`aemot_core.detector.DetectorMaps`), modified.
    sc : int64 (SC_SIZE,)
        Stream scalars (:class:`aemot_core.tracks.SC`), modified.
    pi, pf : int64, float64
        Parameters (:func:`aemot_core.params.pack_params`), read only.
    samples, life, reqs, patches : output buffers
        Rows are appended at ``counts[Count.SAMPLES / LIFE / REQUESTS]``.
    assign : int64
        With ``record_assignments``, event ``k``'s assignment goes to
        ``assign[k - assign_offset]``.
    counts : int64 (4,)
        Rows written (:class:`~aemot_core.kernel.codes.Count`); ``counts[Count.STOP]`` says
        why the call returned (:class:`~aemot_core.kernel.codes.Stop`).
    matched : int64 (>= 2 max_matches,)
        Scratch: valid matches in ``[0, mm)``, candidate matches in ``[mm, 2 mm)``.
    ages, seed : int64 (:func:`aemot_core.detector.seed_scratch`), float64 (>= N_SEED,)
        Scratch of the footprint seed (:func:`aemot_core.detector.seed_footprint`).

    Returns
    -------
    int
        The index one past the last event fully processed.
    """
    record = pi[PI.RECORD_ASSIGNMENTS] != 0
    local = pf[PF.RULE_MIN_LOCAL_CONTRAST] > 0.0   # keep act_t for the rule's local contrast
    tp = _tick_params(pi)
    wp = _walk_params(pi, pf)
    counts[Count.STOP] = Stop.DONE
    k = start
    while k < stop:
        t = ev_t[k]
        # 1. ticks due before this event, then room for what the event may write
        why = _run_ticks(ti, tf, ta, grid, sc, pi, pf, tp, t, samples, life, counts)
        if why == Stop.DONE:
            why = _room_for_event(pi, life, reqs, counts)
        if why != Stop.DONE:
            counts[Count.STOP] = why
            return k
        xi = ev_x[k]
        yi = ev_y[k]
        sig = 1.0 if ev_p[k] > 0 else -1.0
        k_global = sc[SC.EVENT_INDEX]
        if local:
            act_t[yi, xi] = t
        # 2. association: valid tracks first; candidates only while no valid track matched
        nm, base, nearest = _associate(ti, tf, ta, grid, sc, pi, pf, wp, xi, yi, sig, t,
                                       matched)
        if nm >= 1:
            # 3. update the matched tracks, 4. manage each (patch, checks, promotion, requests)
            assigned, produced = _update_matched(ti, tf, ta, grid, sc, pi, pf, matched, base, nm,
                                                 float(xi), float(yi), sig, t, k_global, life,
                                                 reqs, patches, counts, act_t)
        else:
            # 3'. unassociated: the detector may start a candidate
            assigned = 0
            produced = False
            _detect(ti, tf, ta, grid, sc, pi, pf, sae_t, sae_init, flow, flow_set, tile_t, xi, yi, sig,
                    t, life, counts, ages, seed)
        # 5. nearest-track clock refresh (option)
        _refresh_nearest_clock(ti, pi, nearest, t)
        if record:
            assign[k - assign_offset] = assigned
        sc[SC.EVENT_INDEX] = k_global + 1
        sc[SC.LAST_T] = t
        k += 1
        if produced and stop_on_request:
            counts[Count.STOP] = Stop.REQUEST
            return k
    return k
