"""The kernel's scalar parameters: one declarative table, packed into two arrays.

numba passes a NamedTuple of ~70 scalars to every helper as ~70 separate arguments; two arrays
cost two. So every scalar the kernels read is an entry of :data:`PARAMS`, packed by
:func:`pack_params` into ``pi`` (int64: counts, sizes, flags, choice codes) and ``pf``
(float64), and read in the kernels by name: ``pf[PF.GATE_THRESHOLD]``, ``pi[PI.MAX_MATCHES]``.
:class:`PI` and :class:`PF` are IntEnums generated from the table (numba folds a member into a
constant index, as it did with plain module-level ints).

Names follow the config: an entry read straight from ``section.key`` is called ``KEY`` (or
``SECTION_KEY`` where the key alone says too little, e.g. ``DETECTOR_ENABLED``); a flag
``key == "value"`` is ``KEY_VALUE`` (``COVARIANCE_UPDATE_JOSEPH``); a multi-valued choice is
``KEY`` with the codes of its IntEnum (:class:`ClockRefresh`, ...). The names are made from
the key, so two entries cannot be wired to each other's keys. Derived values (timeouts in µs,
grid geometry, the initial-variance and noise vectors) carry an explicit name and function.

Adding a kernel parameter: a config field, an entry here, and its use in the kernel.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING, Any, Callable, NamedTuple

import numpy as np

from aemot_core.ekf import VelocityNoise
from aemot_core.tracks import COARSE, grid_shape, n_grid_cells

if TYPE_CHECKING:  # not imported at run time: config.py is no kernel source (see _jitcache)
    from aemot_core.config import AemotConfig


class DetectorPolarity(IntEnum):
    """``detector.polarity``: which events write the SAE (the sign is the polarity's)."""

    ALL = 0
    POSITIVE = 1
    NEGATIVE = -1


class ClockRefresh(IntEnum):
    """``association.nearest_clock_refresh``."""

    OFF = 0
    LOCAL = 1
    GLOBAL = 2


class CoastCrowded(IntEnum):
    """``association.coast_crowded``."""

    OFF = 0
    OVERLAP = 1
    CONVERGING = 2


class InitialVelocity(IntEnum):
    """``detector.initial_velocity``."""

    ZERO = 0
    FLOW_DIRECTION = 1
    TIME_SURFACE = 2


class Geometry(NamedTuple):
    """Sensor and track-bank layout that kernel parameters are derived from."""

    width: int      # px
    height: int     # px
    ncx: int        # fine grid cells along x
    ncy: int
    mcx: int        # coarse grid cells along x
    mcy: int
    g_free: int     # offset of the free stack in the grid vector
    g_live: int     # offset of the live list in the grid vector


def geometry(cfg: AemotConfig, width: int, height: int) -> Geometry:
    """The :class:`Geometry` of a tracker (the layout of :func:`tracks.make_track_bank`)."""
    cell = cfg.association.grid_cell_px
    ncx, ncy = grid_shape(width, height, cell)
    mcx, mcy = grid_shape(width, height, cell * COARSE)
    n_cells = n_grid_cells(width, height, cell)
    return Geometry(int(width), int(height), int(ncx), int(ncy), int(mcx), int(mcy),
                    n_cells + 1, n_cells + 1 + cfg.detector.max_tracks)


@dataclass(frozen=True)
class Param:
    """One table entry.

    Attributes
    ----------
    name : str
        Member name in :class:`PI` / :class:`PF`.
    kind : type
        ``int`` (packed into ``pi``) or ``float`` (``pf``).
    get : callable
        ``get(cfg, geo)`` -> the value (a sequence of ``size`` values when ``size > 1``).
    key : str or None
        The config path the value is read from, when it is read directly.
    size : int
        Number of consecutive slots (the member is the offset of the first).
    doc : str
        What the value is, for derived entries (direct ones are documented on the config).
    """

    name: str
    kind: type
    get: Callable[[Any, Geometry], Any]
    key: str | None = None
    size: int = 1
    doc: str = ""


def _read(cfg: Any, key: str) -> Any:
    section, field = key.split(".")
    return getattr(getattr(cfg, section), field)


def _name(key: str, prefix: bool, value: str = "") -> str:
    section, field = key.split(".")
    parts = ([section] if prefix else []) + [field] + ([value] if value else [])
    return "_".join(parts).upper()


def _int(key: str, prefix: bool = False) -> Param:
    return Param(_name(key, prefix), int, lambda c, g: _read(c, key), key)


def _float(key: str, prefix: bool = False) -> Param:
    return Param(_name(key, prefix), float, lambda c, g: _read(c, key), key)


def _flag(key: str, value: str, prefix: bool = False) -> Param:
    """1 when the config choice ``key`` is ``value``, else 0."""
    return Param(_name(key, prefix, value), int, lambda c, g: _read(c, key) == value, key)


def _choice(key: str, codes: type[IntEnum], prefix: bool = False) -> Param:
    """The code of the config choice ``key``: the member of ``codes`` named like the value."""
    return Param(_name(key, prefix), int, lambda c, g: codes[_read(c, key).upper()], key)


def _derived(name: str, kind: type, get: Callable[[Any, Geometry], Any], doc: str,
             size: int = 1) -> Param:
    return Param(name, kind, get, None, size, doc)


def _emit_patches(c: Any, g: Geometry) -> bool:
    v = c.validation
    return v.emit_patches == "always" or (v.emit_patches == "auto" and v.mode != "rule")


def _candidate_timeout_us(c: Any, g: Geometry) -> float:
    m = c.management
    rule = c.validation.mode == "rule"
    return (m.candidate_timeout_rule_ms if rule else m.candidate_timeout_ms) * 1000.0


def _p0(c: Any, g: Geometry) -> list[float]:
    f = c.filter
    return [f.var_pos_px2, f.var_pos_px2, f.var_vel_px2_per_s2, f.var_vel_px2_per_s2,
            f.var_lambda_px2, f.var_lambda_px2, f.var_theta_rad2, f.var_q_rad2_per_s2,
            f.var_delta_px2, f.var_delta_px2]


def _q(c: Any, g: Geometry) -> list[float]:
    f = c.filter
    return [f.q_pos_px2_per_s, f.q_pos_px2_per_s, f.q_vel_init, f.q_vel_init, f.q_lambda,
            f.q_lambda, f.q_theta, f.q_q, f.q_delta, f.q_delta]


#: every scalar parameter of the kernels, once (order = packing order within pi / pf)
PARAMS: tuple[Param, ...] = (
    # sensor and grid
    _derived("WIDTH", int, lambda c, g: g.width, "sensor width (px)"),
    _derived("HEIGHT", int, lambda c, g: g.height, "sensor height (px)"),
    _derived("NCX", int, lambda c, g: g.ncx, "fine grid cells along x"),
    _derived("NCY", int, lambda c, g: g.ncy, "fine grid cells along y"),
    _derived("MCX", int, lambda c, g: g.mcx, "coarse grid cells along x"),
    _derived("MCY", int, lambda c, g: g.mcy, "coarse grid cells along y"),
    _derived("G_FREE", int, lambda c, g: g.g_free, "offset of the free stack in grid"),
    _derived("G_LIVE", int, lambda c, g: g.g_live, "offset of the live list in grid"),
    # detector
    _int("detector.enabled", prefix=True),
    _derived("HALF_WINDOW_PX", int, lambda c, g: c.detector.window_px // 2,
             "half the SAE window side (px), window_px // 2"),
    _float("detector.recency_rate_per_s"),
    _int("detector.cadence_events"),
    _derived("TILE_MIN_GAP_US", int, lambda c, g: int(c.detector.tile_min_gap_ms * 1000.0),
             "tile_min_gap_ms in µs (0: off)"),
    _float("detector.detection_threshold"),
    _int("detector.min_active_pixels"),
    _int("detector.min_contributions"),
    _float("detector.min_anisotropy"),
    _choice("detector.polarity", DetectorPolarity, prefix=True),
    _int("detector.max_tracks"),
    _choice("detector.initial_velocity", InitialVelocity),
    _float("detector.initial_speed_px_per_s"),
    _flag("detector.seed", "footprint"),
    _int("detector.seed_pixels"),
    _int("detector.seed_max_radius_px"),
    _derived("SEED_MAX_AGE_US", int, lambda c, g: int(c.detector.seed_max_age_ms * 1000.0),
             "seed_max_age_ms in µs"),
    _float("detector.seed_min_contrast"),
    # filter
    _int("filter.ring_buffer_len"),
    _float("filter.lambda_init_px"),
    _float("filter.lambda_min_px"),
    _float("filter.lambda_max_px"),
    _choice("filter.velocity_noise", VelocityNoise),
    _float("filter.q_vel_aligned"),
    _float("filter.aligned_ratio"),
    _float("filter.q_vel_per_speed2"),
    _float("filter.seed_sd_fraction"),
    _float("filter.seed_lambda_sd_fraction"),
    _int("filter.aligned_after_events"),
    _flag("filter.g_count", "consistent"),
    _flag("filter.covariance_update", "joseph"),
    _derived("P0", float, _p0, "initial variances of the 10 states", size=10),
    _derived("Q", float, _q, "process-noise densities of the 10 states (unit²/s)", size=10),
    # association
    _flag("association.gate", "euclidean"),
    _flag("association.mahalanobis_form", "inverse_squared"),
    _float("association.gate_threshold"),
    _float("association.candidate_gate_threshold"),
    _float("association.gate_min_threshold"),
    _int("association.young_candidate_events"),
    _float("association.young_candidate_radius_px"),
    _float("association.young_candidate_min_radius_px"),
    _float("association.euclidean_min_radius_px"),
    _float("association.euclidean_alpha_per_s"),
    _float("association.pregate_px"),
    _choice("association.nearest_clock_refresh", ClockRefresh),
    _int("association.grid_cell_px"),
    _int("association.max_matches"),
    _choice("association.coast_crowded", CoastCrowded),
    _int("association.crowding_check_us"),
    _derived("COAST_MAX_S", float, lambda c, g: c.association.coast_max_ms * 1e-3,
             "coast_max_ms in s"),
    # management
    _int("management.evaluation_interval_us"),
    _float("management.border_margin_px"),
    _derived("VALID_TIMEOUT_US", float, lambda c, g: c.management.valid_timeout_ms * 1000.0,
             "valid_timeout_ms in µs"),
    _derived("CANDIDATE_TIMEOUT_US", float, _candidate_timeout_us,
             "candidate_timeout_rule_ms (rule mode) or candidate_timeout_ms, in µs"),
    _float("management.valid_rate_timeout_factor"),
    _float("management.candidate_rate_timeout_factor"),
    _int("management.min_events_for_timeout"),
    _float("management.max_lambda_ratio"),
    _float("management.dt_ema_weight"),
    _flag("management.timeouts", "rate"),
    _float("management.rate_drop_factor"),
    _int("management.reacquire_rejected"),
    _derived("REACQUIRE_US", float, lambda c, g: c.management.reacquire_ms * 1000.0,
             "reacquire_ms in µs (0: off)"),
    _derived("TIMEOUT_MIN_US", float, lambda c, g: c.management.timeout_min_ms * 1000.0,
             "timeout_min_ms in µs"),
    _derived("TIMEOUT_MAX_US", float, lambda c, g: c.management.timeout_max_ms * 1000.0,
             "timeout_max_ms in µs"),
    # validation
    _flag("validation.mode", "rule", prefix=True),
    _int("validation.patch_events"),
    _int("validation.buffer_size"),
    _float("validation.threshold", prefix=True),
    _flag("validation.candidate_reject", "majority"),
    _float("validation.patch_decay_per_s"),
    _flag("validation.patch_decay", "per_event"),
    _flag("validation.patch_frame", "track"),
    _float("validation.rule_max_pos_var_px2"),
    _float("validation.rule_max_pos_sd_fraction"),
    _float("validation.rule_max_lambda_px"),
    _float("validation.rule_min_speed_px_per_s"),
    _int("validation.rule_min_events"),
    _float("validation.rule_min_contrast"),
    _float("validation.rule_keep_contrast_fraction"),
    _float("validation.rule_min_local_contrast"),
    _float("validation.max_pixel_share"),
    _flag("validation.promotion", "evidence"),
    _float("validation.evidence_promote"),
    _float("validation.evidence_reject"),
    _float("validation.evidence_clip"),
    _int("validation.early_requests"),
    _derived("RULE_VERDICT_MAX_GAP_US", int,
             lambda c, g: int(c.validation.rule_verdict_max_gap_ms * 1000.0),
             "rule_verdict_max_gap_ms in µs (0: off)"),
    _flag("validation.rule_promotion", "buffered"),
    _int("validation.rule_verdict_events"),
    _int("validation.classifier_and_rule"),
    _derived("EMIT_PATCHES", int, _emit_patches,
             "emit patch requests: emit_patches 'always', or 'auto' in classifier mode"),
    # output
    _int("output.sample_us"),
    _int("output.record_assignments"),
)


def _offsets(kind: type) -> list[tuple[str, int]]:
    out = []
    k = 0
    for p in PARAMS:
        if p.kind is kind:
            out.append((p.name, k))
            k += p.size
    return out


#: indices into ``pi`` (int64), one member per int entry of :data:`PARAMS`
PI = IntEnum("PI", _offsets(int), module=__name__, qualname="PI")
#: indices into ``pf`` (float64); a vector entry's member is the offset of its first value
PF = IntEnum("PF", _offsets(float), module=__name__, qualname="PF")
N_PI = sum(p.size for p in PARAMS if p.kind is int)
N_PF = sum(p.size for p in PARAMS if p.kind is float)


def pack_params(cfg: AemotConfig, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(pi, pf)``: the kernel parameters of ``cfg`` for a ``width`` x ``height`` sensor.

    Parameters
    ----------
    cfg : AemotConfig
        A validated configuration (ranges are checked there, not here).
    width, height : int
        Sensor size (px).

    Returns
    -------
    pi : int64 (N_PI,)
        Indexed by :class:`PI`.
    pf : float64 (N_PF,)
        Indexed by :class:`PF`.
    """
    geo = geometry(cfg, width, height)
    pi = np.zeros(N_PI, np.int64)
    pf = np.zeros(N_PF, np.float64)
    for p in PARAMS:
        value = p.get(cfg, geo)
        if p.kind is int:
            arr, k = pi, PI[p.name]
        else:
            arr, k = pf, PF[p.name]
        values = value if p.size > 1 else [value]
        if len(values) != p.size:
            raise ValueError(f"kernel parameter {p.name}: {len(values)} values, the table "
                             f"says {p.size}")
        for j, v in enumerate(values):
            arr[k + j] = p.kind(v)
    return pi, pf
