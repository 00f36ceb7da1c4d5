"""The evidence promotion against a naive sequential probability ratio test, and its replay.

The kernel (``validation.promotion = evidence``, run through the offline runner) must take
the same promote / delete decisions, at the same verdicts and times, as a plain-Python SPRT
over each track's verdict sequence; :func:`aemot_core.classifier.evidence.replay` (used to
choose the shipped thresholds) must agree with it too.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from aemot_core.classifier.evidence import (
    NEVER,
    VERDICT_DTYPE,
    TrackSequences,
    choose_promote,
    false_promotion_curve,
    record_verdicts,
    replay,
    verdict_llr,
)
from aemot_core.config import load_config
from aemot_core.errors import InputError
from aemot_core.outputs import Reason
from aemot_core.runner import run_offline
from aemot_core.synthetic import Blob, scene
from aemot_core.tracker import Tracker

W, H = 320, 240


def naive_sprt(probs, threshold, clip, promote, reject):
    """Plain SPRT over one track's verdicts: a candidate adds clip(logit p - logit thr) and is
    promoted at +promote / deleted at -reject; a valid track's sum is capped at +promote and it
    is deleted at -reject. Returns [(verdict index, "promote" | "delete"), ...]."""
    lt = math.log(threshold / (1 - threshold))
    s, valid, out = 0.0, False, []
    for k, p in enumerate(probs):
        if p >= 1:
            v = clip
        elif p <= 0:
            v = -clip
        else:
            v = max(-clip, min(clip, math.log(p / (1 - p)) - lt))
        s += v
        if valid:
            s = min(s, promote)
            if s <= -reject:
                out.append((k, "delete"))
                break
        elif s >= promote:
            s, valid = promote, True
            out.append((k, "promote"))
        elif s <= -reject:
            out.append((k, "delete"))
            break
    return out


def _pattern(track_id: int, seq: int) -> float:
    """A deterministic verdict probability per (track, request): five kinds of tracks."""
    rng = np.random.default_rng([track_id, seq, 7])
    kind = track_id % 5
    if kind == 0:      # a clear object
        return float(rng.uniform(0.9, 0.999))
    if kind == 1:      # clear clutter
        return float(rng.uniform(0.001, 0.15))
    if kind == 2:      # ambiguous: around the threshold
        return float(rng.uniform(0.2, 0.85))
    if kind == 3:      # an object, then it turns into clutter (a valid track gets deleted)
        return float(rng.uniform(0.9, 0.99) if seq < 6 else rng.uniform(0.01, 0.1))
    return 1.0 if seq % 3 else 0.0   # exact 0 / 1 (rule-like verdicts)


@pytest.fixture(scope="module")
def events():
    rng = np.random.default_rng(3)
    blobs = [Blob(x0=float(rng.uniform(40, W - 40)), y0=float(rng.uniform(40, H - 40)),
                  vx=float(rng.uniform(-150, 150)), vy=float(rng.uniform(-150, 150)),
                  rate_hz=15000, t_start_us=int(rng.uniform(0, 150_000)),
                  t_end_us=int(rng.uniform(200_000, 300_000))) for _ in range(8)]
    ev, _ = scene(blobs, noise_hz=30000, duration_us=300_000, width=W, height=H, seed=5)
    return ev


@pytest.mark.parametrize("thr,clip,promote,reject", [
    (0.5, 2.5, 7.5, 5.0),
    (0.6, 1.5, 4.0, 3.0),
    (0.3, 4.0, 11.0, 2.0),
])
def test_kernel_evidence_rule_matches_a_naive_sprt(events, thr, clip, promote, reject):
    cfg = load_config(None, preset="default", overrides={"validation": {
        "mode": "classifier", "promotion": "evidence", "threshold": thr, "evidence_clip": clip,
        "evidence_promote": promote, "evidence_reject": reject, "max_pixel_share": 1.0},
        # a valid track rejected by the test is deleted at once (not kept LOST for
        # re-acquisition), so every decision of the test is one lifecycle row
        "management": {"reacquire_rejected": False}})
    tracker = Tracker(cfg, W, H)
    pending: list[tuple[int, int]] = []
    applied: dict[int, list[tuple[float, int]]] = {}   # track -> [(prob, t applied)]
    life = []

    def on_updates(upd):
        pending.extend(zip(upd.requests["track_id"].tolist(), upd.requests["seq"].tolist()))
        if upd.lifecycle.shape[0]:
            life.append(upd.lifecycle.copy())

    def classify(patches):
        batch, pending[:] = pending[:patches.shape[0]], pending[patches.shape[0]:]
        probs = np.array([_pattern(t, q) for t, q in batch])
        for (t, _), p in zip(batch, probs):
            applied.setdefault(t, []).append((float(p), int(tracker.t_us)))
        return probs

    run_offline(tracker, [events[i:i + 7000] for i in range(0, events.shape[0], 7000)],
                classify=classify, verdict_delay_events=500, on_updates=on_updates)
    assert not pending
    rows = np.concatenate(life)
    by_reason = {int(Reason.CLASSIFIER_ACCEPT): "promote", int(Reason.CLASSIFIER_REJECT): "delete"}
    checked = {"promote": 0, "delete": 0}
    kinds_seen = set()
    for tid, seqv in applied.items():
        mine = rows[rows["track_id"] == tid]
        kernel = [(by_reason[int(r["reason"])], int(r["t_us"])) for r in mine
                  if int(r["reason"]) in by_reason]
        # verdicts applied after the track ended otherwise (a timeout...) are stale
        end = mine[mine["kind"] == 3]
        if end.shape[0] and int(end["reason"][0]) != int(Reason.CLASSIFIER_REJECT):
            t_end = int(end["t_us"][0])
            seqv = [(p, t) for p, t in seqv if t < t_end]
        ref = naive_sprt([p for p, _ in seqv], thr, clip, promote, reject)
        expect = [(what, seqv[k][1]) for k, what in ref]
        assert kernel == expect, (tid, kernel, expect, seqv)
        for what, _ in kernel:
            checked[what] += 1
        kinds_seen.add(tid % 5)
    # the scene exercises every branch: promotions, deletions of candidates and of valid tracks
    assert checked["promote"] >= 3 and checked["delete"] >= 3, checked
    assert kinds_seen == {0, 1, 2, 3, 4}


def test_replay_matches_the_naive_sprt_on_random_sequences():
    rng = np.random.default_rng(0)
    for _ in range(300):
        thr = float(rng.uniform(0.2, 0.8))
        clip = float(rng.uniform(0.5, 4))
        a, b = float(rng.uniform(1, 10)), float(rng.uniform(1, 10))
        probs = rng.beta(0.6, 0.6, int(rng.integers(1, 40)))
        probs[rng.random(probs.shape[0]) < 0.1] = 1.0
        ref = naive_sprt(probs.tolist(), thr, clip, a, b)
        dec, k = replay(verdict_llr(probs, thr, clip), a, b)
        if not ref:
            assert (dec, k) == (0, -1)
        else:
            assert (dec, k) == ({"promote": 1, "delete": -1}[ref[0][1]], ref[0][0])


def test_verdict_llr_is_the_kernel_formula():
    p = np.array([0.0, 1e-9, 0.2, 0.5, 0.9, 1.0])
    got = verdict_llr(p, 0.5, 2.5)
    assert got[0] == -2.5 and got[-1] == 2.5 and got[3] == 0.0
    assert got[2] == pytest.approx(math.log(0.25)) and got[4] == pytest.approx(math.log(9))
    assert got[1] == -2.5
    shifted = verdict_llr(p, 0.8, 1.0)
    assert shifted[3] == pytest.approx(max(-1.0, -math.log(4)))


def _rows(seqs, bg):
    out = []
    for tid, (probs, is_bg) in enumerate(zip(seqs, bg)):
        for k, p in enumerate(probs):
            out.append((0, tid, k, 0, 1000 * (k + 1), 0, 10 * k, 1, p, 10 * (k + 1),
                        1.0 if is_bg else 0.0, 0.0 if is_bg else 1.0, 0 if is_bg else tid))
    return np.array(out, VERDICT_DTYPE)


def test_false_promotion_curve_and_choice():
    # 4 clutter tracks: one reaches evidence 3 x 2.5 = 7.5, one 2 x 2.5; 2 object tracks
    hi = [0.99, 0.99, 0.99, 0.01]
    mid = [0.99, 0.99, 0.01, 0.01]
    low = [0.01, 0.01, 0.01]
    obj = [0.99] * 6
    seq = TrackSequences.from_verdicts(_rows([hi, mid, low, low, obj, obj],
                                             [1, 1, 1, 1, 0, 0]))
    assert len(seq) == 6
    curve = false_promotion_curve(seq, [4.0, 6.0, 8.0], 5.0, 0.5, 2.5)
    assert [r["false_promotions"] for r in curve] == [2, 1, 0]
    assert [r["alpha"] for r in curve] == [0.5, 0.25, 0.0]
    assert all(r["clutter_tracks"] == 4 and r["object_tracks"] == 2 for r in curve)
    assert curve[0]["verdicts_to_promote_median"] == 2 and curve[2]["object_promoted"] == 1.0
    assert curve[1]["ms_to_promote_median"] == 3.0      # 3 verdicts, 1 ms apart, created at 0
    assert curve[0]["examples"][0]["probs"] == [0.99, 0.99]
    assert choose_promote(curve, 0.3)["evidence_promote"] == 6.0
    assert choose_promote(curve, 0.0)["evidence_promote"] == 8.0
    with pytest.raises(InputError, match="no evidence_promote"):
        choose_promote(curve[:2], 0.1)


def test_record_verdicts_switches_the_test_off_and_labels_tracks(events):
    from aemot_core.classifier.collect import LabelledScene

    labels = np.zeros(events.shape[0], np.int64)
    sc = LabelledScene(events, labels, W, H, "all-background", {})
    cfg = load_config(None, preset="default")
    v, st = record_verdicts(sc, lambda p: np.full(p.shape[0], 0.999), cfg, scene_index=3)
    assert v.shape[0] == st["verdicts"] > 50
    assert (v["scene"] == 3).all() and (v["bg_share"] == 1.0).all()
    assert (v["t_applied_us"] >= v["t_request_us"]).all()
    assert (v["t_created_us"] >= 0).all() and (v["t_created_us"] <= v["t_request_us"]).all()
    # never promoted although every verdict is confident: the status stays candidate
    assert (v["status"] == 1).all() and NEVER > 1e6
    assert st["evidence_reject"] == cfg.validation.evidence_reject
    seq = TrackSequences.from_verdicts(v)
    curve = false_promotion_curve(seq, [7.5], 5.0, 0.5, 2.5)[0]
    assert curve["clutter_tracks"] == len(seq) and curve["alpha"] > 0.5
