"""Evidence thresholds of ``validation.promotion = evidence``, measured on whole tracks.

The tracker adds, per classifier verdict, the log-likelihood ratio
``clip(logit(p) - logit(threshold), -clip, +clip)`` to a candidate's evidence; it promotes the
candidate at ``evidence_promote`` (A) and deletes it at ``-evidence_reject`` (B)
(``_weigh_verdict`` / ``_llr`` in ``aemot_core/kernel/management.py``). With a calibrated model
(:func:`aemot_core.classifier.train.fit_platt`) and threshold 0.5 the increment is the per-patch
log-likelihood ratio, and for *independent* verdicts Wald's bounds give a false-promotion rate
of at most ``exp(-A)`` (A ≈ log(1/alpha)). A track's verdicts are not independent (its patches
overlap in time and show the same thing), so the rate is measured instead, per whole track:

1. :func:`record_verdicts` runs the tracker with the model on a labelled scene with promotion
   switched off (A = :data:`NEVER`; deletion at the configured B stays, so clutter candidates
   die and are re-born as they would) and records, per verdict, the track, the probability,
   when it was applied and what the track had absorbed by then (its events' labels);
2. :func:`replay` runs the sequential test on those sequences for any A (and the recorded B):
   the decision and the verdict that takes it are exactly the tracker's (the sequence up to
   the first crossing does not depend on A; the tests check the replay against the kernel),
   except for the small effect promotions have on neighbouring tracks;
3. :func:`false_promotion_curve` gives, per A, the share of clutter tracks that would be
   promoted, and :func:`choose_promote` the smallest A whose measured rate is at most the target
   ``alpha``.

A track is *clutter* at a verdict when at least :data:`CLUTTER_SHARE` of the events it absorbed
up to that verdict are background (label 0), an *object* track when at least that share come
from one object; a promotion is false when the track is clutter at the promoting verdict.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from aemot_core.errors import InputError

#: Evidence bound that is never reached (the test switched off while recording).
NEVER = 1e9
#: A track is clutter (object) at a verdict when this share of its absorbed events so far is
#: background (from one object).
CLUTTER_SHARE = 0.5

#: Per-verdict record of :func:`record_verdicts`.
VERDICT_DTYPE = np.dtype([
    ("scene", "<i4"),
    ("track_id", "<i8"),
    ("seq", "<i8"),             # request number of the track
    ("t_request_us", "<i8"),    # time of the requesting event
    ("t_applied_us", "<i8"),    # time of the last event before the verdict was applied
    ("t_created_us", "<i8"),    # the track's creation time
    ("n_events", "<i8"),        # events given to the track at the request
    ("status", "i1"),           # TrackStatus at the request
    ("prob", "<f8"),            # the classifier's probability
    ("n_absorbed", "<i8"),      # events uniquely assigned to the track up to the request
    ("bg_share", "<f4"),        # share of them that are background
    ("obj_share", "<f4"),       # share from the track's most frequent object
    ("object_id", "<i8"),       # that object (0 = none)
])


def verdict_llr(prob: np.ndarray, threshold: float, clip: float) -> np.ndarray:
    """Per-verdict log-likelihood ratios, as the kernel's ``_llr`` computes them.

    Parameters
    ----------
    prob : numpy.ndarray
        Probabilities in [0, 1].
    threshold : float
        ``validation.threshold`` (clamped to [1e-6, 1 - 1e-6] like the kernel).
    clip : float
        ``validation.evidence_clip``.

    Returns
    -------
    numpy.ndarray
        float64, ``clip(logit(p) - logit(threshold), -clip, clip)``; ``p >= 1`` gives ``clip``
        and ``p <= 0`` gives ``-clip``.
    """
    p = np.asarray(prob, dtype=np.float64)
    thr = min(max(float(threshold), 1e-6), 1 - 1e-6)
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.log(p / (1 - p)) - math.log(thr / (1 - thr))
    v = np.where(p >= 1.0, clip, np.where(p <= 0.0, -clip, v))
    return np.clip(v, -clip, clip)


def replay(llr: np.ndarray, promote: float, reject: float) -> tuple[int, int]:
    """The sequential test on one candidate's verdict sequence.

    Parameters
    ----------
    llr : numpy.ndarray
        The verdicts' log-likelihood ratios in the order they are applied.
    promote, reject : float
        A and B (> 0): promoted when the running sum reaches A, deleted at -B.

    Returns
    -------
    (int, int)
        ``(decision, k)``: decision +1 promoted, -1 deleted, 0 undecided at the end; ``k`` the
        index of the deciding verdict (-1 if undecided).
    """
    s = np.cumsum(np.asarray(llr, dtype=np.float64))
    up = np.flatnonzero(s >= promote)
    down = np.flatnonzero(s <= -reject)
    ku = int(up[0]) if up.size else -1
    kd = int(down[0]) if down.size else -1
    if ku >= 0 and (kd < 0 or ku < kd):
        return 1, ku
    if kd >= 0:
        return -1, kd
    return 0, -1


@dataclass
class TrackSequences:
    """Verdicts grouped per track (the input of :func:`false_promotion_curve`).

    Attributes
    ----------
    verdicts : numpy.ndarray
        :data:`VERDICT_DTYPE` rows sorted by (scene, track, application order).
    starts, ends : numpy.ndarray
        Row range of each track.
    """

    verdicts: np.ndarray
    starts: np.ndarray
    ends: np.ndarray

    @classmethod
    def from_verdicts(cls, verdicts: np.ndarray) -> TrackSequences:
        """Group :data:`VERDICT_DTYPE` rows (any order within a track is kept stable)."""
        order = np.lexsort((np.arange(verdicts.shape[0]), verdicts["track_id"],
                            verdicts["scene"]))
        v = verdicts[order]
        key = v["scene"].astype(np.int64) * (1 << 40) + v["track_id"]
        if v.shape[0] == 0:
            return cls(v, np.zeros(0, np.int64), np.zeros(0, np.int64))
        cut = np.flatnonzero(np.diff(key)) + 1
        starts = np.r_[0, cut].astype(np.int64)
        ends = np.r_[cut, v.shape[0]].astype(np.int64)
        return cls(v, starts, ends)

    def __len__(self) -> int:
        return int(self.starts.shape[0])


def false_promotion_curve(seq: TrackSequences, promotes: Iterable[float], reject: float,
                          threshold: float, clip: float) -> list[dict]:
    """Whole-track outcomes of the evidence test for each promotion threshold A.

    Parameters
    ----------
    seq : TrackSequences
        Verdicts recorded with the test off (:func:`record_verdicts`).
    promotes : iterable of float
        The A values to evaluate.
    reject : float
        B; the one the verdicts were recorded with (a larger one is not exact: the recorded
        tracks were deleted at that B).
    threshold, clip : float
        ``validation.threshold`` and ``validation.evidence_clip`` (:func:`verdict_llr`).

    Returns
    -------
    list of dict
        Per A: ``clutter_tracks`` (tracks that are clutter at their first verdict),
        ``false_promotions`` (those promoted while clutter), ``alpha`` (their ratio),
        ``object_tracks``, ``object_promoted`` (share promoted while an object track),
        ``object_rejected`` (share deleted by the test before promotion), the median and 90th
        percentile number of verdicts and time (ms, creation to the applied verdict) to
        promotion of object tracks, and ``examples``: up to 5 falsely promoted tracks (scene,
        track id, seq of the promoting verdict, probabilities up to it).
    """
    v = seq.verdicts
    llr = verdict_llr(v["prob"], threshold, clip)
    first_clutter = v["bg_share"][seq.starts] >= CLUTTER_SHARE
    first_object = v["obj_share"][seq.starts] >= CLUTTER_SHARE
    out = []
    for a in promotes:
        fp, n_cl, n_ob, ob_prom, ob_rej = 0, 0, 0, 0, 0
        lat_v, lat_ms, examples = [], [], []
        for j, (s, e) in enumerate(zip(seq.starts, seq.ends)):
            dec, k = replay(llr[s:e], a, reject)
            if first_clutter[j]:
                n_cl += 1
                if dec == 1 and v["bg_share"][s + k] >= CLUTTER_SHARE:
                    fp += 1
                    if len(examples) < 5:
                        examples.append({
                            "scene": int(v["scene"][s]), "track_id": int(v["track_id"][s]),
                            "promoting_verdict": k,
                            "probs": [round(float(p), 3) for p in v["prob"][s:s + k + 1]]})
            elif first_object[j]:
                n_ob += 1
                if dec == 1 and v["obj_share"][s + k] >= CLUTTER_SHARE:
                    ob_prom += 1
                    lat_v.append(k + 1)
                    lat_ms.append((v["t_applied_us"][s + k] - v["t_created_us"][s]) / 1000)
                elif dec == -1:
                    ob_rej += 1
        out.append({
            "evidence_promote": float(a), "evidence_reject": float(reject),
            "clutter_tracks": n_cl, "false_promotions": fp,
            "alpha": fp / n_cl if n_cl else float("nan"),
            "object_tracks": n_ob,
            "object_promoted": ob_prom / n_ob if n_ob else float("nan"),
            "object_rejected": ob_rej / n_ob if n_ob else float("nan"),
            "verdicts_to_promote_median": float(np.median(lat_v)) if lat_v else None,
            "ms_to_promote_median": float(np.median(lat_ms)) if lat_ms else None,
            "ms_to_promote_p90": float(np.percentile(lat_ms, 90)) if lat_ms else None,
            "examples": examples,
        })
    return out


def choose_promote(curve: list[dict], alpha: float) -> dict:
    """The smallest A of ``curve`` whose measured false-promotion rate is at most ``alpha``.

    The rate is not monotone in A for small samples only through ties; the chosen A also
    satisfies the target at every larger A of the grid (the first A from which on the target
    holds).

    Raises
    ------
    InputError
        No A of the grid reaches the target, or the curve has no clutter tracks.
    """
    if not curve or not curve[0]["clutter_tracks"]:
        raise InputError("no clutter tracks to measure the false-promotion rate on")
    ok = [r["alpha"] <= alpha for r in curve]
    for i in range(len(curve)):
        if all(ok[i:]):
            return curve[i]
    raise InputError(f"no evidence_promote of the grid (up to {curve[-1]['evidence_promote']}) "
                     f"gives a false-promotion rate <= {alpha}")


def record_verdicts(scene, classify: Callable[[np.ndarray], np.ndarray], config,
                    *, scene_index: int = 0, verdict_delay_events: int = 1000,
                    max_events: int | None = None,
                    promote: float | None = NEVER) -> tuple[np.ndarray, dict]:
    """Run the tracker with a classifier on a labelled scene, promotion switched off.

    Parameters
    ----------
    scene : aemot_core.classifier.collect.LabelledScene
        Events with per-event labels (0 background, > 0 object, < 0 don't care).
    classify : callable
        ``patches (n, 28, 28) -> probabilities (n,)``.
    config : AemotConfig
        Tracker configuration; ``validation.mode = classifier`` and ``promotion = evidence``
        are forced, ``evidence_promote`` set to ``promote`` (``evidence_reject`` is kept:
        replays must use the same B) and assignments recorded.
    scene_index : int
        Written to the ``scene`` field.
    verdict_delay_events : int
        Requests are answered at the end of each block of this many events (as
        :func:`aemot_core.runner.run_offline` with the same value).
    max_events : int, optional
        Stop after this many events.
    promote : float or None
        ``evidence_promote`` of the run: :data:`NEVER` (default) records sequences for replays
        at any A; ``None`` keeps the configuration's (a direct run: promoted tracks become
        valid and affect their neighbours as in real use).

    Returns
    -------
    verdicts : numpy.ndarray
        :data:`VERDICT_DTYPE`, one row per verdict, in application order.
    stats : dict
        Event, track and verdict counts, and ``evidence_reject``, the B of the recording.
    """
    from aemot_core.tracker import Tracker

    if verdict_delay_events < 1:
        raise InputError("verdict_delay_events must be >= 1")
    val = {"mode": "classifier", "promotion": "evidence"}
    if promote is not None:
        val["evidence_promote"] = float(promote)
    cfg = config.with_overrides({"validation": val, "output": {"record_assignments": True}})
    tr = Tracker(cfg, width=scene.width, height=scene.height)
    n = scene.events.shape[0] if max_events is None else min(max_events, scene.events.shape[0])
    counts: dict[int, dict[int, int]] = {}   # track -> label -> absorbed events
    created: dict[int, int] = {}
    rows = []
    for start in range(0, n, verdict_delay_events):
        stop = min(start + verdict_delay_events, n)
        ev = scene.events[start:stop]
        upd = tr.process(ev)
        life = upd.lifecycle
        for tid, t in zip(life["track_id"][life["kind"] == 1], life["t_us"][life["kind"] == 1]):
            created[int(tid)] = int(t)
        a = upd.assignments
        hit = np.flatnonzero(a > 0)
        h_track = a[hit].astype(np.int64)
        h_label = np.where(scene.labels[start + hit] < 0, -1, scene.labels[start + hit])
        h_index = start + hit
        r = upd.requests
        if r.shape[0]:
            prob = np.asarray(classify(upd.patches), dtype=np.float64).reshape(-1)
            t_applied = int(ev["t"][-1])
            block = np.zeros(r.shape[0], VERDICT_DTYPE)
            for j in range(r.shape[0]):
                tid, idx = int(r["track_id"][j]), int(r["event_index"][j])
                c = dict(counts.get(tid, {}))
                sel = (h_track == tid) & (h_index <= idx)
                if sel.any():
                    lab, cnt = np.unique(h_label[sel], return_counts=True)
                    for lb, k in zip(lab.tolist(), cnt.tolist()):
                        c[lb] = c.get(lb, 0) + k
                tot = sum(c.values())
                objs = {lb: k for lb, k in c.items() if lb > 0}
                top = max(objs, key=lambda lb: (objs[lb], -lb)) if objs else 0
                block[j] = (scene_index, tid, r["seq"][j], r["t_us"][j], t_applied,
                            created.get(tid, -1), r["n_events"][j], r["status"][j], prob[j],
                            tot, c.get(0, 0) / tot if tot else 1.0,
                            objs.get(top, 0) / tot if tot else 0.0, top)
            rows.append(block)
            tr.apply_verdicts(r["track_id"], prob)
        # fold this block's absorbed events into the per-track counts
        if hit.size:
            key, cnt = np.unique(np.stack([h_track, h_label], axis=1), axis=0,
                                 return_counts=True)
            for (tid, lb), k in zip(key.tolist(), cnt.tolist()):
                d = counts.setdefault(tid, {})
                d[lb] = d.get(lb, 0) + k
        dead = life["track_id"][life["kind"] == 3]
        for tid in dead.tolist():
            counts.pop(int(tid), None)
    verdicts = np.concatenate(rows) if rows else np.zeros(0, VERDICT_DTYPE)
    st = tr.stats
    return verdicts, {"events": int(n), "created": int(st.get("created", 0)),
                      "promoted": int(st.get("promoted", 0)),
                      "evidence_promote": float(cfg.validation.evidence_promote),
                      "evidence_reject": float(cfg.validation.evidence_reject),
                      "verdicts": int(verdicts.shape[0]),
                      "tracks_with_verdicts": int(np.unique(verdicts["track_id"]).shape[0])}
