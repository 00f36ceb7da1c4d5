"""Scene specifications (frozen pydantic models) and the named presets.

A :class:`SceneSpec` fully describes a scene; together with an integer seed it determines every
event bit for bit. Units are in the field names (``_px``, ``_us``, ``_hz``, ``_px_per_s``);
intensities are linear and relative to the mean sky level ``background.level`` (= 1).

Presets (:data:`PRESETS`, :func:`preset_spec`):

===========  ===========  =====================================================================
name         sensor       what it is
===========  ===========  =====================================================================
``swarm``    1280 x 720   paper-like bee swarm: ~80 small objects visible, mostly dark, fast
                          (median 700 px/s, up to 3000), wing flicker, crossings and close
                          passes, wind-blown foliage in the lower right, ~1 Me/s in total
``sparse``   640 x 480    a few larger, slower, high-contrast objects, no foliage, little noise
``dense``    640 x 480    ~40 small fast objects (median 1500 px/s), many crossings, no foliage
``clutter``  1280 x 720   the swarm's foliage and sensor noise with no objects at all
===========  ===========  =====================================================================
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from aemot_core.config import deep_merge as deep_update  # noqa: F401 - re-exported
from aemot_core.errors import ConfigError


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SensorSpec(_Model):
    """The pixel model: log-intensity change detector with mismatch and a refractory period."""

    contrast_on: float = Field(0.25, gt=0, le=2, description="Nominal ON threshold, log-intensity units.")
    contrast_off: float = Field(0.25, gt=0, le=2, description="Nominal OFF threshold, log-intensity units.")
    contrast_sigma: float = Field(0.03, ge=0, le=0.5, description="Per-pixel threshold mismatch, 1-sigma, log units.")
    contrast_min: float = Field(0.05, gt=0, description="Floor on a pixel's thresholds after mismatch.")
    refractory_us: float = Field(100.0, ge=0, description="Dead time after an event; the pixel reference follows the input meanwhile.")
    step_us: int = Field(100, ge=10, le=1000, description="Finest render step (timestamps are interpolated inside it).")
    max_object_step_px: float = Field(0.5, gt=0, lt=1, description="An object is re-rendered whenever it may have moved this far (objects slower than max_object_step_px per step_us are rendered less often, down to 1 kHz).")
    max_events_per_eval: int = Field(64, ge=1, description="Cap on events one pixel emits in one evaluation (only bites without refractory).")
    min_intensity: float = Field(1e-4, gt=0, description="Intensity floor before the log.")


class BackgroundSpec(_Model):
    """Static textured background (the sky): level * exp(sum_i sigma_i * smooth_noise_i)."""

    level: float = Field(1.0, gt=0, description="Mean linear intensity (reference for all contrasts).")
    texture_log_std: tuple[float, ...] = Field((0.12, 0.05, 0.03), description="Log-std of each texture octave.")
    texture_scale_px: tuple[float, ...] = Field((200.0, 30.0, 2.0), description="Correlation length of each octave, px.")

    @model_validator(mode="after")
    def _same_len(self) -> BackgroundSpec:
        if len(self.texture_log_std) != len(self.texture_scale_px):
            raise ValueError("texture_log_std and texture_scale_px need the same length")
        return self


class ExplicitObject(_Model):
    """One object on a straight line at constant velocity (for tests and hand-made scenes)."""

    x_px: float = Field(..., description="Centre column at t_start_s.")
    y_px: float = Field(..., description="Centre row at t_start_s.")
    vx_px_per_s: float = 0.0
    vy_px_per_s: float = 0.0
    a_px: float = Field(3.0, gt=0, description="Semi-major axis.")
    b_px: float = Field(2.0, gt=0, description="Semi-minor axis.")
    theta_rad: float | None = Field(None, description="Major-axis angle from +x towards +y; None = along the velocity.")
    luminance: float = Field(0.4, gt=0, description="Object intensity relative to background.level (<1 dark, >1 bright).")
    t_start_s: float = Field(0.0, ge=0)
    t_end_s: float | None = Field(None, description="None = until the end of the scene.")
    wing_opacity: float = Field(0.0, ge=0, le=1, description="Peak opacity of the flickering wings; 0 = no wings.")
    wing_freq_hz: float = Field(200.0, gt=0)

    @model_validator(mode="after")
    def _axes(self) -> ExplicitObject:
        if self.b_px > self.a_px:
            raise ValueError(f"b_px ({self.b_px}) must be <= a_px ({self.a_px})")
        return self


class ObjectsSpec(_Model):
    """Random population of flying objects on smooth curved paths, plus explicit ones."""

    n_visible: float = Field(0.0, ge=0, description="Target mean number of objects whose centre is in the frame.")
    speed_median_px_per_s: float = Field(700.0, gt=0)
    speed_log_sigma: float = Field(0.6, ge=0, description="Log-normal spread of the initial speed.")
    speed_min_px_per_s: float = Field(100.0, gt=0)
    speed_max_px_per_s: float = Field(3000.0, gt=0)
    speed_modulation: float = Field(0.25, ge=0, lt=1, description="Peak relative speed oscillation along the path.")
    turn_rate_std_rad_per_s: float = Field(0.8, ge=0, description="Std of the constant turn rate (curvature).")
    wobble_amp_rad: float = Field(0.35, ge=0, description="Max amplitude of the heading oscillation.")
    wobble_freq_hz: tuple[float, float] = (0.5, 3.0)
    semi_major_px: tuple[float, float] = Field((2.0, 4.5), description="Uniform range of a.")
    aspect: tuple[float, float] = Field((0.4, 0.7), description="Uniform range of b / a.")
    semi_minor_min_px: float = Field(1.5, gt=0, description="Floor on b.")
    dark_fraction: float = Field(0.8, ge=0, le=1, description="Fraction of objects darker than the background.")
    dark_luminance: tuple[float, float] = (0.45, 0.75)
    bright_luminance: tuple[float, float] = (1.4, 2.0)
    wing_fraction: float = Field(0.5, ge=0, le=1, description="Fraction of objects with flickering wings.")
    wing_opacity: tuple[float, float] = (0.2, 0.45)
    wing_freq_hz: tuple[float, float] = (180.0, 250.0)
    crossings_per_s: float = Field(3.0, ge=0, description="Forced true crossings (centres coincide) per second.")
    close_passes_per_s: float = Field(3.0, ge=0, description="Forced close passes per second.")
    close_pass_px: tuple[float, float] = Field((3.0, 10.0), description="Centre distance range at a close pass.")
    edge_width_px: float = Field(1.0, gt=0, le=5, description="Width of the soft (optically blurred) outline.")
    time_pad_s: float = Field(3.0, ge=0, description="Random paths are anchored in [-pad, T + pad] so the population is stationary.")
    explicit: tuple[ExplicitObject, ...] = ()


class FoliageSpec(_Model):
    """A wind-blown textured region (trees): leaves over sky, displaced by a multi-scale sway field."""

    enabled: bool = True
    region: tuple[float, float, float, float] = Field(
        (0.45, 0.58, 1.0, 1.0), description="x0, y0, x1, y1 as fractions of width/height.")
    edge_roughness_px: float = Field(40.0, ge=0, description="Irregularity of the canopy's top/left outline.")
    leaf_scale_px: float = Field(2.5, gt=0, description="Correlation length of the leaf pattern.")
    leaf_density: float = Field(0.6, gt=0, lt=1, description="Fraction of the canopy covered by leaves.")
    leaf_luminance: float = Field(0.35, gt=0, description="Mean leaf intensity relative to background.level.")
    leaf_log_std: float = Field(0.3, ge=0, description="Log-std of leaf shading.")
    sway_amp_px: tuple[float, ...] = Field((2.0, 1.2, 0.6), description="Amplitude per sway mode.")
    sway_freq_hz: tuple[float, ...] = Field((0.6, 1.7, 5.5), description="Frequency per sway mode.")
    sway_scale_px: tuple[float, ...] = Field((300.0, 60.0, 8.0), description="Phase correlation length per mode.")
    activity: float = Field(1.0, ge=0, description="Multiplies all sway amplitudes (the event rate scales with it).")
    gust_min: float = Field(0.3, ge=0, le=1, description="Lowest wind-gust factor.")
    gust_tau_s: float = Field(0.4, gt=0, description="Correlation time of the gusts.")
    dt_us: int = Field(4000, ge=100, description="Foliage render step (a multiple of sensor.step_us).")

    @model_validator(mode="after")
    def _modes(self) -> FoliageSpec:
        n = {len(self.sway_amp_px), len(self.sway_freq_hz), len(self.sway_scale_px)}
        if len(n) != 1:
            raise ValueError("sway_amp_px, sway_freq_hz and sway_scale_px need the same length")
        x0, y0, x1, y1 = self.region
        if not (0 <= x0 < x1 <= 1 and 0 <= y0 < y1 <= 1):
            raise ValueError(f"region {self.region} must satisfy 0 <= x0 < x1 <= 1, 0 <= y0 < y1 <= 1")
        return self


class NoiseSpec(_Model):
    """Statistical sensor noise: Poisson shot noise on every pixel and a few hot pixels."""

    shot_rate_hz: float = Field(0.08, ge=0, description="Shot/leak noise rate per pixel, both polarities.")
    on_fraction: float = Field(0.5, ge=0, le=1, description="Fraction of shot-noise events that are ON.")
    n_hot_pixels: int = Field(40, ge=0)
    hot_rate_hz: tuple[float, float] = Field((20.0, 300.0), description="Log-uniform range of hot-pixel rates.")


class SceneSpec(_Model):
    """Everything that defines a scene (with the seed)."""

    preset: str = "custom"
    width: int = Field(1280, ge=8, le=8192)
    height: int = Field(720, ge=8, le=8192)
    duration_s: float = Field(3.0, gt=0, le=600)
    sensor: SensorSpec = SensorSpec()
    background: BackgroundSpec = BackgroundSpec()
    objects: ObjectsSpec = ObjectsSpec()
    foliage: FoliageSpec = FoliageSpec(enabled=False)
    noise: NoiseSpec = NoiseSpec()

    @model_validator(mode="after")
    def _steps(self) -> SceneSpec:
        if 1000 % self.sensor.step_us:
            raise ValueError(f"sensor.step_us ({self.sensor.step_us}) must divide 1000 "
                             "(ground truth is sampled every 1 ms)")
        if self.foliage.enabled and self.foliage.dt_us % self.sensor.step_us:
            raise ValueError(f"foliage.dt_us ({self.foliage.dt_us}) must be a multiple of "
                             f"sensor.step_us ({self.sensor.step_us})")
        if self.objects.speed_min_px_per_s > self.objects.speed_max_px_per_s:
            raise ValueError("objects.speed_min_px_per_s > objects.speed_max_px_per_s")
        return self


PRESETS: dict[str, dict[str, Any]] = {
    "swarm": {
        "width": 1280, "height": 720, "duration_s": 3.0,
        "objects": {"n_visible": 80},
        "foliage": {"enabled": True, "activity": 1.15},
        "noise": {"shot_rate_hz": 0.1, "n_hot_pixels": 40},
    },
    "sparse": {
        "width": 640, "height": 480, "duration_s": 3.0,
        "objects": {
            "n_visible": 5, "speed_median_px_per_s": 300.0, "speed_log_sigma": 0.4,
            "speed_max_px_per_s": 800.0, "semi_major_px": (3.0, 6.0), "aspect": (0.45, 0.75),
            "dark_fraction": 0.5, "dark_luminance": (0.3, 0.5), "bright_luminance": (2.0, 3.0),
            "wing_fraction": 0.0, "crossings_per_s": 0.5, "close_passes_per_s": 0.5,
            "turn_rate_std_rad_per_s": 0.5,
        },
        "noise": {"shot_rate_hz": 0.02, "n_hot_pixels": 5},
    },
    "dense": {
        "width": 640, "height": 480, "duration_s": 3.0,
        "objects": {
            "n_visible": 40, "speed_median_px_per_s": 1500.0, "speed_log_sigma": 0.4,
            "speed_min_px_per_s": 500.0, "semi_major_px": (1.5, 4.0), "semi_minor_min_px": 1.2,
            "crossings_per_s": 10.0, "close_passes_per_s": 10.0,
        },
        "noise": {"shot_rate_hz": 0.1, "n_hot_pixels": 20},
    },
    "clutter": {
        "width": 1280, "height": 720, "duration_s": 3.0,
        "objects": {"n_visible": 0, "crossings_per_s": 0.0, "close_passes_per_s": 0.0},
        "foliage": {"enabled": True, "activity": 1.15},
        "noise": {"shot_rate_hz": 0.1, "n_hot_pixels": 40},
    },
}


def preset_spec(name: str, overrides: dict[str, Any] | None = None) -> SceneSpec:
    """Build the :class:`SceneSpec` of a named preset, optionally with nested overrides.

    Parameters
    ----------
    name : str
        One of :data:`PRESETS`.
    overrides : dict, optional
        Nested dict merged over the preset, e.g. ``{"duration_s": 1, "objects": {"n_visible": 10}}``.

    Raises
    ------
    ConfigError
        Unknown preset name or invalid override (the message lists valid names / the problem).
    """
    if name not in PRESETS:
        raise ConfigError(f"unknown scene preset {name!r}; choose one of {sorted(PRESETS)}")
    data = deep_update(SceneSpec().model_dump(), PRESETS[name])
    data["preset"] = name
    if overrides:
        data = deep_update(data, overrides)
    return make_spec(data)


def make_spec(data: dict[str, Any]) -> SceneSpec:
    """Validate a nested dict into a :class:`SceneSpec`, raising :class:`ConfigError`."""
    try:
        return SceneSpec.model_validate(data)
    except ValidationError as e:
        raise ConfigError(f"invalid scene specification: {e}") from e


def parse_override(text: str) -> dict[str, Any]:
    """Parse ``dotted.key=value`` (value as YAML) into a nested dict.

    >>> parse_override("objects.n_visible=10")
    {'objects': {'n_visible': 10}}
    """
    import yaml

    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like key.sub=value")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError as e:
        raise ConfigError(f"override {text!r}: cannot parse value: {e}") from e
    if isinstance(value, list):
        value = tuple(value)
    out: dict[str, Any] = {}
    cur = out
    parts = [p for p in key.strip().split(".") if p]
    if not parts:
        raise ConfigError(f"override {text!r} has an empty key")
    for p in parts[:-1]:
        cur = cur.setdefault(p, {})
    cur[parts[-1]] = value
    return out

