"""Tracker configuration: composed, frozen pydantic models.

Every model rejects unknown keys (``extra="forbid"``: the reference's ``bees.yaml`` silently
ignored misspelled keys) and checks ranges; units are in the names (``_px``, ``_us``,
``_per_s``...). Defaults are the paper's bee configuration (reference ``configs/bees.yaml``,
see ``../shared/docs/reference-algorithm.md`` §11) except where a measured improvement is
documented on the field.

Where the paper (PAPER) and the public C++ reference (REF) differ, the choice is a named option:

============================================  ==========================  =====================
choice                                        option                      values
============================================  ==========================  =====================
gate quadratic form                           ``association.mahalanobis_form``  ``inverse`` (REF, e'Λ⁻¹e) / ``inverse_squared`` (PAPER, e'Λ⁻²e)
velocity process noise after N events         ``filter.velocity_noise``   ``aligned_reference`` (REF, vv'/|v|) / ``aligned_projector`` / ``isotropic``
nearest-track clock refresh                   ``association.nearest_clock_refresh``  ``global`` (REF) / ``local`` / ``off`` (PAPER)
initial velocity                              ``detector.initial_velocity``  ``zero`` (REF) / ``flow_direction`` (PAPER)
candidate rejection by the verdict buffer     ``validation.candidate_reject``  ``majority`` (REF) / ``all_negative`` (PAPER)
G pseudo-measurement count                    ``filter.g_count``          ``reference`` (2n/4n, n incl. current) / ``consistent``
detection cadence                             ``detector.cadence_events`` 11 (REF) / 1 (PAPER)
============================================  ==========================  =====================
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from aemot_core.errors import ConfigError


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


#: Offline classifier latency: the verdicts for the patch requests of each window of this many
#: events are applied at the window's end (``aemot track --verdict-delay-events``,
#: :func:`aemot_core.runner.run_offline`, the tracker service's sync mode). 250 (was 1000):
#: 1000 events are 33 ms on a 30 k events/s DAVIS346, far longer than the pipeline's classifier
#: round trip; 250 raised every real recording and simulated scene measured with the classifier
#: (README, "Defaults for any scene") at ~20 % of ``aemot track``'s time on the swarm.
VERDICT_DELAY_EVENTS = 250


class DetectorConfig(_Model):
    """Surface of Active Events, Field of Active Flow Directions and the detection criterion."""

    enabled: bool = Field(True, description="Run the detector on unassociated events.")
    window_px: int = Field(11, ge=3, le=31, description="Odd side of the square SAE window (REF SAE_ksize).")
    recency_rate_per_s: float = Field(5.0, gt=0, description="alpha_S in the regression weights exp(-2 alpha_S age).")
    cadence_events: int = Field(11, ge=1, le=1000, description="Attempt a detection on every N-th unassociated event (REF: 11, i.e. SAE_operation_rate 10; PAPER: 1).")
    tile_min_gap_ms: float = Field(
        20.0, ge=0,
        description="Also attempt a detection at an unassociated event whose 16 px tile had no "
        "attempt for this long (ms), whatever the stream-wide cadence: with cadence_events 11 "
        "a 30 events/s point source in a noisy sensor got an attempt every ~0.4 s; dense tiles "
        "keep the cadence. 0 disables.")
    detection_threshold: float = Field(0.97, gt=0, le=1, description="|<v, V_bar>| >= this fires a detection (PAPER gamma = sqrt(1 - thr^2)).")
    min_active_pixels: int = Field(3, ge=1, description="Minimum neighbours with a stored flow direction.")
    min_contributions: int = Field(3, ge=1, description="Minimum initialised SAE pixels in the window, centre included.")
    min_anisotropy: float = Field(0.0, ge=0, description="Optional guard: reject a flow direction whose eigenvalue ratio (small/large) exceeds 1 - this; 0 disables.")
    polarity: Literal["all", "positive", "negative"] = Field("all", description="Which events write the SAE.")
    max_tracks: int = Field(1000, ge=1, le=100_000, description="Track-count limit (valid + candidates); the track bank capacity.")
    initial_velocity: Literal["zero", "flow_direction", "time_surface"] = Field(
        "time_surface",
        description="Candidate initial velocity: zero (REF), the flow direction times "
        "initial_speed_px_per_s (PAPER; the direction has no sign or magnitude), or "
        "'time_surface': the normal velocity of a plane fitted to the SAE times of the seed "
        "footprint (needs seed='footprint'; zero where the plane explains too little).")
    initial_speed_px_per_s: float = Field(0.0, ge=0, description="Speed used with initial_velocity='flow_direction'.")
    seed: Literal["point", "footprint"] = Field(
        "footprint",
        description="What a detection starts a candidate with. 'point' (REF/PAPER): the event "
        "pixel, lambda_init_px, no polarity offset. 'footprint' (ours): the SAE pixels around the "
        "event that fired within the last tau (the age of the seed_pixels-th youngest pixel, at most "
        "seed_max_age_ms), in a window grown from window_px up to 2 seed_max_radius_px + 1 while "
        "they reach its border: their centroid, covariance (lambda1, lambda2, theta, so a 40 px car "
        "starts 40 px wide and a bee 3 px), ON-minus-OFF centroid (polarity offset) and rate (the "
        "prior of the mean inter-event time); the initial variances scale with the seeded size.")
    seed_pixels: int = Field(30, ge=3, le=1000, description="seed='footprint': the footprint is the pixels no older than the seed_pixels-th youngest of the window.")
    seed_max_radius_px: int = Field(32, ge=5, le=64, description="seed='footprint': largest half-width of the footprint window (px).")
    seed_max_age_ms: float = Field(500.0, gt=0, description="seed='footprint': oldest SAE pixel used (ms).")
    seed_min_contrast: float = Field(
        10.0, ge=0,
        description="seed='footprint': no candidate when the footprint's pixel rate per area is below "
        "this many times the background rate per area (the unassociated event rate over the "
        "sensor); 0 disables.")

    @model_validator(mode="after")
    def _odd_window(self) -> "DetectorConfig":
        if self.window_px % 2 == 0:
            raise ValueError(f"window_px must be odd (got {self.window_px}); use {self.window_px + 1}")
        return self


class FilterConfig(_Model):
    """The asynchronous event-blob EKF (10 states: x, y, vx, vy, l1, l2, theta, q, dx, dy)."""

    ring_buffer_len: int = Field(20, ge=2, le=200, description="G pseudo-measurement buffer capacity (events).")
    lambda_init_px: float = Field(10.0, gt=0, description="Initial blob semi-axes (1-sigma, px).")
    lambda_min_px: float = Field(1.0, gt=0, description="Floor on lambda after each update (REF: 1).")
    lambda_max_px: float = Field(200.0, gt=0, description="Ceiling on lambda after each update.")
    var_pos_px2: float = Field(50.0, gt=0)
    var_vel_px2_per_s2: float = Field(1e5, gt=0)
    var_lambda_px2: float = Field(5.0, gt=0)
    var_theta_rad2: float = Field(0.5, gt=0)
    var_q_rad2_per_s2: float = Field(2.0, gt=0)
    var_delta_px2: float = Field(50.0, gt=0)
    q_pos_px2_per_s: float = Field(50.0, ge=0)
    q_vel_init: float = Field(1e3, ge=0, description="Isotropic velocity noise density ((px/s)^2/s) before the aligned switch.")
    q_lambda: float = Field(0.1, ge=0)
    q_theta: float = Field(0.01, ge=0)
    q_q: float = Field(0.1, ge=0)
    q_delta: float = Field(5.0, ge=0)
    velocity_noise: Literal["aligned_reference", "aligned_projector", "isotropic", "speed_scaled"] = Field(
        "speed_scaled",
        description="After aligned_after_events: REF q_v[r N + (1-r)(I-N)] with N = vv'/|v| (speed-scaled), "
        "the projector reading N = vv'/|v|^2, or keep q_vel_init isotropic.")
    q_vel_aligned: float = Field(2000.0, ge=0, description="q_v of the aligned velocity noise (REF q_vx).")
    aligned_after_events: int = Field(1000, ge=0, description="Events before switching to aligned velocity noise.")
    aligned_ratio: float = Field(0.7, ge=0, le=1, description="Along-track share r of the aligned noise.")
    q_vel_per_speed2: float = Field(
        0.8, ge=0,
        description="velocity_noise='speed_scaled': isotropic velocity noise density "
        "q_vel_init + this x |v|^2 ((px/s)^2/s), from the first event (manoeuvres scale with "
        "speed; a 5 px/s star gets q_vel_init, a 500 px/s bee ~2e5 as the REF's initial value).")
    seed_sd_fraction: float = Field(0.5, gt=0, description="seed='footprint': initial 1-sigma of position and polarity offset as a fraction of the seeded lambda1 (plus 1 px), of the velocity as a fraction of the seeded speed (plus sqrt(var_vel_px2_per_s2)).")
    seed_lambda_sd_fraction: float = Field(0.3, gt=0, description="seed='footprint': initial 1-sigma of lambda as a fraction of the seeded lambda1 (plus 0.7 px).")
    g_count: Literal["reference", "consistent"] = Field("reference", description="G target/variance 2n/4n with n counting the current event (REF) or the summed terms only.")
    covariance_update: Literal["standard", "joseph"] = Field("standard", description="P <- P - K S K' (symmetrised) or the Joseph form.")


class AssociationConfig(_Model):
    """Gating of events against tracks (valid tracks first, then candidates)."""

    gate: Literal["mahalanobis", "euclidean"] = "mahalanobis"
    mahalanobis_form: Literal["inverse", "inverse_squared"] = Field("inverse_squared", description="e'Λ⁻¹e (REF) or e'Λ⁻²e (PAPER).")
    gate_threshold: float = Field(13.82, gt=0, description="Valid-track gate (chi2_2 0.999 = 13.82).")
    candidate_gate_threshold: float = Field(13.82, gt=0, description="Gate of candidates past young_candidate_events.")
    gate_min_threshold: float = Field(
        0.0, ge=0,
        description="mahalanobis_form=inverse_squared: a track's gate shrinks to where its expected "
        "event density (rate x Gaussian of its shape) falls to the background's, but not below "
        "this threshold (chi2_2: 5.99 = 95 %); dim sources in noise then stop collecting noise "
        "that inflates their shape. 0 = the fixed gates.")
    young_candidate_events: int = Field(50, ge=0, description="Candidates with at most this many events use the Euclidean young gate.")
    young_candidate_radius_px: float = Field(10.0, gt=0, description="Young-candidate gate radius (px) of a candidate started at a point (seed='point').")
    young_candidate_min_radius_px: float = Field(3.0, gt=0, description="seed='footprint': a young candidate's gate radius is sqrt(candidate_gate_threshold) x its seeded lambda1 + |offset|, at least this (px).")
    euclidean_min_radius_px: float = Field(10.0, gt=0, description="gate='euclidean': floor of the dynamic radius (REF dist_threshold).")
    euclidean_alpha_per_s: float = Field(1.4, ge=0, description="gate='euclidean': radius forgetting rate (REF alpha_dist).")
    pregate_px: float = Field(100.0, gt=0, description="Events farther than this from a track are never associated to it.")
    nearest_clock_refresh: Literal["off", "local", "global"] = Field(
        "off",
        description="REF refreshes the nearest track's clock on every event (global, no distance limit); "
        "'local' only among tracks within the grid neighbourhood; 'off' = PAPER. Default 'off': "
        "on the simulated swarm (rule mode) precision 0.62 vs 0.49 (global), 4x faster, and "
        "unbiased velocities (the refresh shortens the EKF dt).")
    grid_cell_px: int = Field(16, ge=4, le=256, description="Spatial-grid cell for association (does not change results).")
    max_matches: int = Field(32, ge=2, le=1024, description="Most tracks one event can be associated to.")
    coast_crowded: Literal["off", "overlap", "converging"] = Field(
        "off",
        description="Coasting through crossings (not in PAPER/REF): a valid track whose gate overlaps another "
        "valid track's gate (bounding circles, checked every crowding_check_us) gets predict-only for the "
        "events it alone matches, so neither track is pulled off its object while two objects cross. "
        "'overlap': while the gates overlap; 'converging': only while the two approach each other. "
        "Keeps identities at slow X crossings (400 px/s: 6/6 seeds vs 0/6), but on the simulated "
        "swarm it raises identity switches (109 -> 119 converging, 134 overlap), so the default is off "
        "(benchmarks/sweep.py, README).")
    crowding_check_us: int = Field(1000, ge=1, description="Interval (event time) of the valid-gate overlap check used by coast_crowded.")
    coast_max_ms: float = Field(150.0, gt=0, description="Coast only pairs that separate within this time at their relative speed (2 (R1 + R2) / |v1 - v2|), so objects moving side by side keep updating.")


class ManagementConfig(_Model):
    """Termination rules (reference-algorithm §7)."""

    evaluation_interval_us: int = Field(100, ge=1, description="Timeout checks run at every multiple of this (event time). REF: every event.")
    border_margin_px: float = Field(1.0, ge=0)
    valid_timeout_ms: float = Field(10.0, gt=0)
    candidate_timeout_ms: float = Field(5.0, gt=0, description="Candidate fixed timeout in classifier mode (REF 0.5 x 10 ms).")
    candidate_timeout_rule_ms: float = Field(10.0, gt=0, description="Candidate fixed timeout in rule (no-classifier) mode.")
    valid_rate_timeout_factor: float = Field(50.0, gt=0)
    candidate_rate_timeout_factor: float = Field(25.0, gt=0)
    min_events_for_timeout: int = Field(10, ge=0)
    max_lambda_ratio: float = Field(10.0, gt=1)
    dt_ema_weight: float = Field(0.001, gt=0, le=1, description="Weight of the newest interval in the per-track mean inter-event time.")
    reacquire_ms: float = Field(
        300.0, ge=0,
        description="Re-acquisition (ours): a valid track that times out is kept LOST for this "
        "long (ms; never in tracks.csv); a candidate promoted inside a lost track's predicted gate "
        "(its gate with the position uncertainty its velocity uncertainty adds over the gap) "
        "continues that track's id (lifecycle: the candidate is deleted and the lost id promoted, "
        "both with reason reacquired), so an occlusion, a gap or a crossing does not start a new "
        "identity. 0 disables. 300 ms (was 50): on the simulated swarm (rule mode, 3 s) ID "
        "switches 161 -> 110 with reacquire_rejected, dense 70 -> 39, walking (real) 4 -> 2 "
        "identities; precision and recall unchanged.")
    reacquire_rejected: bool = Field(
        True,
        description="With re-acquisition on, a valid track that a verdict rejects (the rule "
        "or the classifier) is kept LOST too, instead of deleted at once: an object that stops "
        "and starts again (a foot in its stance phase, a car at a light) keeps its id if it "
        "reappears within reacquire_ms.")
    timeouts: Literal["fixed", "rate"] = Field(
        "rate",
        description="'fixed' (REF): valid_timeout_ms / candidate_timeout(_rule)_ms, and the rate "
        "timeouts as factor x mean interval. 'rate' (ours): one threshold per track, "
        "valid/candidate_rate_timeout_factor x its mean inter-event time, within "
        "[timeout_min_ms, timeout_max_ms]; the mean is the running mean of the first "
        "1/dt_ema_weight intervals (seeded by the detection's rate prior), then the EMA - so a "
        "25 events/s star survives its 40 ms gaps and a 10 k events/s bee still ends ~5 ms after "
        "its last event.")
    rate_drop_factor: float = Field(
        0.0, ge=0,
        description="Delete a track (reason rate_timeout) with more than 50 events whose recent "
        "mean interval (an EMA over ~10 events) exceeds this many times its long-term one: its "
        "object is gone and only stray events in its gate keep it alive (a spark that burnt out "
        "under a wide gate); 0 disables.")
    timeout_min_ms: float = Field(1.0, gt=0, description="timeouts='rate': shortest inactivity timeout (ms).")
    timeout_max_ms: float = Field(2000.0, gt=0, description="timeouts='rate': longest inactivity timeout (ms).")


class ValidationConfig(_Model):
    """Candidate validation: asynchronous classifier verdicts, or the paper's rule."""

    mode: Literal["classifier", "rule"] = Field("classifier", description="'classifier': emit patch requests and apply external verdicts; 'rule': the paper's without-classifier rule.")
    patch_events: int = Field(50, ge=1, description="A patch request every this many events given to a track.")
    buffer_size: int = Field(15, ge=1, le=64, description="Verdict FIFO length.")
    threshold: float = Field(0.9, ge=0, le=1, description="A verdict is positive when probability >= threshold.")
    candidate_reject: Literal["majority", "all_negative"] = Field("majority", description="Delete a candidate with a full buffer when at most half (REF) or none (PAPER) are positive.")
    patch_decay_per_s: float = Field(50.0, ge=0, description="Intensity-patch forgetting rate alpha.")
    patch_frame: Literal["sensor", "track"] = Field(
        "track",
        description="The intensity patch's frame. 'sensor' (REF, patch version 1): sensor axes, "
        "1 px per patch pixel. 'track' (ours, patch version 2): the track's own frame (major axis "
        "along the columns, the ON side of the polarity offset to the right), scaled by "
        "clamp(14 / (3 lambda_max), 1/8, 1) so objects of any size fill comparable patches. A "
        "classifier must have been trained on the same version (its metadata says which).")
    patch_decay: Literal["lazy", "per_event"] = Field("lazy", description="REF lazy decay at classification, or exact per-event exponential forgetting (PAPER).")
    rule_max_pos_var_px2: float = Field(15.0, gt=0, description="The rule needs both position variances below this (px²), or below (rule_max_pos_sd_fraction x lambda_max)² when that is larger.")
    rule_max_pos_sd_fraction: float = Field(0.5, ge=0, description="Scale-free form of the rule's position test: a position 1-sigma up to this fraction of the track's major semi-axis also passes (a 60 px object is as well localised at a few px as a bee at 0.5 px); 0 disables.")
    rule_max_lambda_px: float = Field(60.0, gt=0, description="The rule needs both semi-axes below this (px). v1: 3 px (bees); now only a bound on objects (a 60 px semi-axis is ~200 px across), clutter is left to rule_min_contrast.")
    rule_min_speed_px_per_s: float = Field(0.0, ge=0)
    rule_min_events: int = Field(0, ge=0)
    rule_min_contrast: float = Field(
        40.0, ge=0,
        description="The rule also needs the track's event rate to be at least this many times "
        "the background rate (unassociated events per second per pixel, over the sensor) times "
        "its 2-sigma area 4 pi lambda1 lambda2: scale-free evidence that it is a compact source "
        "and not diffuse clutter or noise; 0 disables.")
    rule_min_local_contrast: float = Field(
        8.0, ge=0,
        description="The rule also needs the track to stand out of its own surroundings: its "
        "event rate per area (2-sigma ellipse 4 pi lambda1 lambda2) at least this many times the "
        "rate per area of all events in a ring around it (between 2 lambda_max + 1 and "
        "twice that, over the time the track emits 16 events). Scale- and rate-free: rejects blobs inside foliage or noise that only "
        "look compact; 0 disables. Candidates only (a valid track on part of a large object has "
        "the rest of the object around it); rule verdicts only (not classifier_and_rule). "
        "Default 8 chosen on the tune recordings and the simulated swarm, garden, clutter, "
        "people and traffic scenes (16 was better on clutter, worse on people and traffic).")
    rule_keep_contrast_fraction: float = Field(
        0.5, ge=0, le=1,
        description="A valid track keeps passing the rule's contrast test at this fraction of "
        "rule_min_contrast (hysteresis).")
    max_pixel_share: float = Field(
        0.5, ge=0, le=1,
        description="No promotion (rule or classifier) while more than this share of a track's "
        "events hit one pixel (the majority pixel by a Boyer-Moore vote): a hot pixel is no "
        "object, a 2 px star spreads over several pixels; 1 disables.")
    promotion: Literal["fifo", "evidence"] = Field(
        "evidence",
        description="How verdicts decide. 'fifo' (REF/PAPER): buffer_size verdicts, promote when "
        "all are positive, delete per candidate_reject. 'evidence' (ours): a sequential test - each "
        "verdict adds its log-likelihood ratio, logit(p) - logit(threshold) clipped to "
        "+-evidence_clip (a rule verdict: +-evidence_clip); a candidate is promoted at "
        "evidence_promote and deleted at -evidence_reject, a valid track's evidence is capped at "
        "evidence_promote and it is deleted at -evidence_reject.")
    evidence_promote: float = Field(7.5, gt=0, description="promotion='evidence': promotion threshold (Wald's A = log(1/alpha): 7.5 ~ 3 confident positive verdicts).")
    evidence_reject: float = Field(5.0, gt=0, description="promotion='evidence': rejection threshold (magnitude).")
    evidence_clip: float = Field(2.5, gt=0, description="promotion='evidence': largest log-likelihood ratio of one verdict.")
    early_requests: bool = Field(True, description="Also request verdicts for candidates at 10, 20 and 40 events (before the first patch_events).")
    rule_verdict_max_gap_ms: float = Field(20.0, ge=0, description="rule_promotion='buffered': after its first rule_verdict_events events, a candidate also gets a rule verdict at an event this long after its previous verdict (slow emitters are promoted in time, not only every rule_verdict_events); 0 disables.")
    rule_promotion: Literal["immediate", "buffered"] = Field(
        "buffered",
        description="rule mode: promote as soon as the rule holds (REF), or use the rule as a "
        "verdict source (one verdict every rule_verdict_events events into the same FIFO as the "
        "classifier's: promote on buffer_size positives, delete per candidate_reject). "
        "Default 'buffered': on the simulated swarm (seed 11, 3 s, benchmarks/quality.py) precision "
        "0.475 -> 0.895 at recall 0.889 -> 0.766; worse on the dense preset (0.998/0.84 -> "
        "0.977/0.71) and ~3x the promotion latency.")
    rule_verdict_events: int = Field(8, ge=1, description="Events between two rule verdicts ('buffered').")
    classifier_and_rule: bool = Field(False, description="classifier mode: a verdict is positive only when the classifier says so and the rule holds (prior knowledge of the object's size and position certainty).")
    emit_patches: Literal["auto", "always", "never"] = Field("auto", description="auto: only in classifier mode.")


class OutputConfig(_Model):
    sample_us: int = Field(1000, ge=1, description="Track sample tick (event time).")
    record_assignments: bool = Field(False, description="Return, per event, the id of the track it updated.")


class InputFilterConfig(_Model):
    """Filters in front of the tracker for real sensors (:mod:`aemot_core.prefilter`); off by default."""

    refractory_us: int = Field(
        0, ge=0,
        description="Drop an event when the same pixel (either polarity) had a kept event less "
        "than this many µs ago; 0 = off.")
    hot_pixel_rate_hz: float = Field(
        0.0, ge=0,
        description="Drop the events of pixels that fire at least this fast over a whole 200 ms "
        "block (hot until their rate falls below half); 0 = off.")


class AemotConfig(_Model):
    """The whole tracker configuration."""

    detector: DetectorConfig = DetectorConfig()
    filter: FilterConfig = FilterConfig()
    association: AssociationConfig = AssociationConfig()
    management: ManagementConfig = ManagementConfig()
    validation: ValidationConfig = ValidationConfig()
    output: OutputConfig = OutputConfig()
    input_filter: InputFilterConfig = InputFilterConfig()

    def with_overrides(self, overrides: dict[str, Any]) -> "AemotConfig":
        """Return a copy with nested overrides applied (``{"filter": {"lambda_init_px": 20}}``)."""
        return make_config(deep_merge(self.model_dump(), overrides))


#: Scene presets (nested overrides on the bee defaults).
def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Return ``base`` with the nested dict ``over`` merged over it (neither is modified)."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


#: The defaults of version 1 (bee-tuned constants: the reference's gate form, point seeds,
#: fixed 5-10 ms timeouts, a 3 px rule, 15-verdict FIFO); reproduces its outputs.
_V1: dict[str, Any] = {
    "detector": {"seed": "point", "initial_velocity": "zero", "tile_min_gap_ms": 0.0,
                 "seed_min_contrast": 0.0},
    "filter": {"velocity_noise": "aligned_reference", "q_vel_init": 2e5},
    "association": {"mahalanobis_form": "inverse"},
    "management": {"timeouts": "fixed", "reacquire_ms": 0.0, "reacquire_rejected": False},
    "validation": {"rule_max_lambda_px": 3.0, "rule_max_pos_sd_fraction": 0.0,
                   "rule_min_contrast": 0.0, "rule_min_local_contrast": 0.0,
                   "max_pixel_share": 1.0, "promotion": "fifo",
                   "rule_verdict_events": 20, "early_requests": False,
                   "rule_verdict_max_gap_ms": 0.0, "rule_keep_contrast_fraction": 1.0,
                   "patch_frame": "sensor"},
}

PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "bees": {},   # the old name of the default configuration
    "v1": _V1,
    # the paper's choices where it and the reference differ (reference-algorithm §13), on v1
    "paper": deep_merge(_V1, {
        "detector": {"cadence_events": 1, "initial_velocity": "flow_direction"},
        "association": {"mahalanobis_form": "inverse_squared", "nearest_clock_refresh": "off"},
        "validation": {"candidate_reject": "all_negative", "rule_promotion": "immediate",
                       "patch_decay": "per_event"},
    }),
    # the public C++ reference's behaviour (minus its bugs, reference-algorithm §15)
    "reference": deep_merge(_V1, {
        "association": {"nearest_clock_refresh": "global"},
        "validation": {"rule_promotion": "immediate"},
    }),
    "slow_large": {
        # cars, people, large slow objects (AEB-Tracker "car" config values)
        "filter": {"lambda_init_px": 30.0, "var_pos_px2": 10.0, "var_vel_px2_per_s2": 500.0,
                   "q_pos_px2_per_s": 200.0, "q_vel_init": 1e3, "q_vel_aligned": 1e3,
                   "q_lambda": 1.0, "q_theta": 0.005, "q_q": 0.01, "lambda_max_px": 300.0},
        "association": {"young_candidate_radius_px": 30.0, "pregate_px": 300.0, "grid_cell_px": 64},
        "management": {"valid_timeout_ms": 100.0, "candidate_timeout_ms": 50.0,
                       "candidate_timeout_rule_ms": 100.0},
        "validation": {"rule_max_lambda_px": 40.0, "rule_max_pos_var_px2": 15.0},
        "detector": {"window_px": 15},
    },
    "fast_small": {
        # very fast small dots (AEB-Tracker "spin-dot" values for the velocity noise)
        "filter": {"q_vel_init": 2e6, "q_vel_aligned": 2e4, "q_pos_px2_per_s": 500.0,
                   "var_vel_px2_per_s2": 1e6},
        "management": {"candidate_timeout_ms": 3.0},
    },
}


def _format_validation_error(err: ValidationError, source: str) -> str:
    lines = [f"invalid configuration ({source}):"]
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "<root>"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key (check the spelling; `aemot config --explain` lists every key)"
        lines.append(f"  {loc}: {msg} (got {e.get('input')!r})")
    return "\n".join(lines)


def make_config(data: dict[str, Any], source: str = "dict") -> AemotConfig:
    """Validate a nested dict into an :class:`AemotConfig`, raising :class:`ConfigError`."""
    try:
        return AemotConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(_format_validation_error(e, source)) from e


def read_config_file(path: str | Path) -> dict[str, Any]:
    """Read a YAML (``.yaml``/``.yml``), TOML (``.toml``) or JSON config file into a dict."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"cannot read config file {path}: {e}") from e
    try:
        if path.suffix in (".yaml", ".yml"):
            data = yaml.safe_load(text) or {}
        elif path.suffix == ".toml":
            data = tomllib.loads(text)
        elif path.suffix == ".json":
            data = json.loads(text)
        else:
            raise ConfigError(f"{path}: unknown config extension {path.suffix!r}; use .yaml, .toml or .json")
    except (yaml.YAMLError, tomllib.TOMLDecodeError, json.JSONDecodeError) as e:
        raise ConfigError(f"{path}: not valid {path.suffix[1:].upper()}: {e}") from e
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping of sections, got {type(data).__name__}")
    return data


def load_config(path: str | Path | None = None, preset: str = "bees",
                overrides: dict[str, Any] | None = None,
                defaults: dict[str, Any] | None = None) -> AemotConfig:
    """Build a configuration: preset, then ``defaults``, then a file (if any), then overrides.

    A file may name its own base with a top-level ``preset: NAME`` key. ``defaults`` are nested
    values that replace the preset's but yield to the file and the overrides (e.g. the
    validation settings a classifier model recommends, which a user's own choice beats).
    """
    file_data: dict[str, Any] = {}
    if path is not None:
        file_data = read_config_file(path)
        preset = file_data.pop("preset", preset)
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    data = deep_merge(AemotConfig().model_dump(), PRESETS[preset])
    if defaults:
        data = deep_merge(data, defaults)
    data = deep_merge(data, file_data)
    if overrides:
        data = deep_merge(data, overrides)
    return make_config(data, source=str(path) if path else f"preset {preset}")


def parse_set(values: tuple[str, ...]) -> dict[str, Any]:
    """Turn ``--set section.key=value`` pairs into nested overrides (values parsed as JSON)."""
    out: dict[str, Any] = {}
    for item in values:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE, e.g. "
                              f"--set filter.lambda_init_px=20")
        key, raw = item.split("=", 1)
        parts = key.strip().split(".")
        if len(parts) != 2:
            raise ConfigError(f"--set {item!r}: key must be SECTION.KEY (sections: "
                              f"{', '.join(AemotConfig.model_fields)})")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out.setdefault(parts[0], {})[parts[1]] = value
    return out


def build_config(config_path: str | None, preset: str, set_: tuple[str, ...],
                 extra: dict[str, Any] | None = None,
                 defaults: dict[str, Any] | None = None) -> AemotConfig:
    """A configuration from a preset, ``defaults``, a file, ``--set`` pairs and then ``extra``.

    Raises :class:`ConfigError` (bad ``--set`` syntax, unknown preset, invalid values).
    """
    overrides = parse_set(set_)
    if extra:
        for sec, vals in extra.items():
            overrides.setdefault(sec, {}).update(vals)
    return load_config(config_path, preset=preset, overrides=overrides, defaults=defaults)


def tracking_config(config_path: str | None, preset: str, set_, mode: str,
                    threshold: float | None = None, sample_us: int | None = None,
                    model_validation: dict[str, Any] | None = None) -> AemotConfig:
    """The tracker configuration of ``aemot track`` and of the tracker service.

    Precedence: preset < the classifier model's recommended ``validation`` settings
    (``model_validation``, e.g. its evidence thresholds) < config file < ``--set`` < validation
    mode, verdict threshold and sample tick given as options.
    """
    extra: dict[str, Any] = {"validation": {"mode": mode}}
    if threshold is not None:
        extra["validation"]["threshold"] = threshold
    if sample_us is not None:
        extra["output"] = {"sample_us": sample_us}
    defaults = {"validation": dict(model_validation)} if model_validation else None
    return build_config(config_path, preset, tuple(set_), extra, defaults)
