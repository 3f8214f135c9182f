"""The robot description: config/robot.yaml loaded and validated once into typed, frozen objects."""

from __future__ import annotations

import math
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any, ClassVar

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_serializer, model_validator

from tdcr.errors import ConfigError
from tdcr.paths import config_dir

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Vec3 = tuple[float, float, float]

# Physically plausible ranges [low, high] (SI units) of every number in a description, by field name, so
# that a field added to any model later is covered by its name (e.g. a per-segment `youngs_modulus`, a
# per-tendon `pitch_radius`). inf/NaN are refused by pydantic itself (allow_inf_nan=False); 1e308 by these.
# A bench-top TDCR: metres to decimetres, grams, kPa-GPa materials, newtons (issue 15).
PLAUSIBLE: dict[str, tuple[float, float]] = {
    "length": (1e-3, 5.0),                   # m, one segment
    "disk_mass": (0.0, 1.0),                 # kg
    "disk_thickness": (0.0, 0.1),            # m
    "youngs_modulus": (1e3, 1e12),           # Pa: soft silicone (~1e5) to steel (2e11)
    "shear_modulus": (1e3, 1e12),            # Pa
    "density": (0.0, 25_000.0),              # kg/m^3 (osmium 22,600)
    "angle_deg": (-720.0, 720.0),            # deg
    "pitch_radius": (0.0, 0.5),              # m
    "friction_coefficient": (0.0, 2.0),
    "spool_radius": (0.0, 0.5),              # m
    "gear_ratio": (0.0, 10_000.0),
    "torque_constant": (0.0, 10.0),          # N m / A
    "max_current": (0.0, 100.0),             # A
    "travel_min": (-10.0, 10.0),             # m of tendon
    "travel_max": (-10.0, 10.0),
    "tendon_stiffness": (0.0, 1e8),          # N/m
    "heartbeat_period": (0.0, 60.0),         # s
    "gain": (0.0, 1e3),                      # N per count
    "offset": (-1e3, 1e3),                   # N
    "rate": (0.0, 100_000.0),                # Hz (DAQ, cameras)
    "range": (0.0, 10_000.0),                # N
    "noise_std": (0.0, 100.0),               # N or m
    "resolution": (0.0, 100.0),              # N per count
    "stale_timeout": (0.0, 60.0),            # s
    "tension_max": (0.0, 10_000.0),          # N
    "tension_min": (0.0, 10_000.0),          # N
    "gravity": (-100.0, 100.0),              # m/s^2 per component (Earth 9.81)
    "translation": (-100.0, 100.0),          # m
    "position": (-100.0, 100.0),             # m
    "backbone_profile": (0.0, 1.0),          # fractions of a subsegment and diameters [m]
}
DEFAULT_FLOAT_RANGE = (-1e6, 1e6)            # any other float field: SI values of a bench-top robot
DEFAULT_INT_RANGE = (-(2**31), 2**31 - 1)    # any int field: ids and counts fit the 32-bit wire fields


def _numbers(value: Any):
    """The numbers in a field value: a number, or tuples / lists of them (nested models check themselves)."""
    if isinstance(value, bool):
        return
    if isinstance(value, (int, float)):
        yield value
    elif isinstance(value, (tuple, list)):
        for v in value:
            yield from _numbers(v)


class _Model(BaseModel):
    # Unknown keys are errors: a typo in a key must not silently fall back to a default. NaN and inf are
    # errors in every float field (allow_inf_nan=False), and every number must lie in its PLAUSIBLE range.
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @model_validator(mode="after")
    def _plausible_numbers(self):
        for name in type(self).model_fields:
            for v in _numbers(getattr(self, name)):
                low, high = PLAUSIBLE.get(name, DEFAULT_INT_RANGE if isinstance(v, int) else DEFAULT_FLOAT_RANGE)
                if not low <= v <= high:
                    raise ValueError(f"{name} = {v:g} is outside the physically plausible range [{low:g}, {high:g}] "
                                     f"(SI units: m, kg, N, Pa, s, Hz)")
        return self


class _Calibratable(_Model):
    """A model with optional calibration keys, left out of dumps while at their defaults.

    So a description without them serialises exactly as before they existed (model fingerprints of
    tdcr.learning.artifact stay valid); a calibrated description dumps them.
    """

    OMIT_WHEN_DEFAULT: ClassVar[dict[str, Any]] = {}

    @model_serializer(mode="wrap")
    def _omit_defaults(self, handler):
        data = handler(self)
        if isinstance(data, dict):
            for key, default in self.OMIT_WHEN_DEFAULT.items():
                if key in data and data[key] == default:
                    del data[key]
        return data


class Frames(_Model):
    base: str = "tdcr_base"
    mocap_world: str = "mocap_world"


class Segment(_Calibratable):
    OMIT_WHEN_DEFAULT: ClassVar[dict[str, Any]] = {"youngs_modulus": None}
    name: str
    length: Positive
    subsegments: Annotated[int, Field(ge=1, le=200)]
    disk_mass: NonNegative
    disk_thickness: NonNegative = 0.0
    # Bending modulus of this segment's print [Pa], overriding material.youngs_modulus (None: the
    # material's). Printed segments differ (infill, layer adhesion, print direction); `tdcr calibrate`
    # fits one per segment.
    youngs_modulus: Positive | None = None

    @property
    def subsegment_length(self) -> float:
        return self.length / self.subsegments


class PronyTerm(_Model):
    """One term of the relaxation modulus E(t) = E0 (1 - sum_j fraction_j (1 - exp(-t / tau_j)))."""

    fraction: Annotated[float, Field(gt=0.0, lt=1.0)]    # share of the instantaneous modulus that relaxes
    tau: Positive                                        # s, relaxation time


class Material(_Calibratable):
    OMIT_WHEN_DEFAULT: ClassVar[dict[str, Any]] = {"prony": []}
    name: str = "TPU 95A"
    youngs_modulus: Positive       # Pa, instantaneous (short-time) modulus
    poisson_ratio: Annotated[float, Field(gt=-1.0, lt=0.5)]
    density: NonNegative
    # Viscoelastic relaxation of the bending stiffness (Prony series; empty: elastic). The fractions
    # must sum below 1 (a solid keeps a long-term modulus E0 (1 - sum fraction)).
    prony: list[PronyTerm] = Field(default_factory=list)

    @model_validator(mode="after")
    def _relaxes_to_a_solid(self) -> Material:
        total = sum(t.fraction for t in self.prony)
        if total >= 1.0:
            raise ValueError(f"prony: the fractions sum to {total:.3f}; they must sum below 1 "
                             "(the long-term modulus E0 (1 - sum) must stay positive)")
        return self

    @property
    def long_term_modulus(self) -> float:
        return self.youngs_modulus * (1.0 - sum(t.fraction for t in self.prony))

    @property
    def shear_modulus(self) -> float:
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))


class TendonRoute(_Calibratable):
    OMIT_WHEN_DEFAULT: ClassVar[dict[str, Any]] = {"pitch_radius": None}
    name: str
    segment: Annotated[int, Field(ge=0)]
    angle_deg: float
    # Distance of this tendon's holes from the backbone axis [m], overriding tendons.pitch_radius
    # (None: the common one). A printed disk's holes sit off their nominal circle.
    pitch_radius: Positive | None = None

    @property
    def angle(self) -> float:
        return math.radians(self.angle_deg)


class Tendons(_Calibratable):
    OMIT_WHEN_DEFAULT: ClassVar[dict[str, Any]] = {"static_friction_coefficient": None,
                                                   "actuation_wrap_deg": 0.0}
    pitch_radius: Positive
    friction_coefficient: NonNegative = 0.0      # kinetic capstan coefficient per disk hole
    # Static coefficient (stick-slip: a sticking tendon piece breaks loose at exp(mu_s theta) and
    # slips to the kinetic bound exp(mu theta)); None: equal to friction_coefficient (no stick-slip).
    static_friction_coefficient: NonNegative | None = None
    # Total angle [deg] each tendon turns over the guides of its actuation module between the load cell
    # and the base disk (pulleys, guide tubes, the base-plate hole). The same capstan law (and
    # coefficients) acts there, on a wrap that does not change with the robot's shape; the load cell
    # does not see it. 0: the tendon runs straight from the load cell into the base disk.
    actuation_wrap_deg: Annotated[float, Field(ge=0.0, le=360.0)] = 0.0
    routing: list[TendonRoute] = Field(min_length=1)

    @model_validator(mode="after")
    def _static_not_below_kinetic(self) -> Tendons:
        mu_s = self.static_friction_coefficient
        if mu_s is not None and mu_s < self.friction_coefficient:
            raise ValueError(f"static_friction_coefficient ({mu_s}) must not be below friction_coefficient "
                             f"({self.friction_coefficient})")
        return self

    @property
    def static_friction(self) -> float:
        mu_s = self.static_friction_coefficient
        return self.friction_coefficient if mu_s is None else mu_s

    @property
    def actuation_wrap(self) -> float:
        """rad, the fixed wrap between the load cell and the base disk."""
        return math.radians(self.actuation_wrap_deg)

    def radius_of(self, route: TendonRoute) -> float:
        """Pitch radius [m] of one tendon's holes (its own, else the common one)."""
        return self.pitch_radius if route.pitch_radius is None else route.pitch_radius


class Drive(_Model):
    tendon: str
    node_id: Annotated[int, Field(ge=1, le=127)]


class Actuators(_Model):
    spool_radius: Positive
    gear_ratio: Positive
    encoder_increments: Annotated[int, Field(ge=1)]
    torque_constant: Positive
    max_current: Positive
    travel_min: float
    travel_max: float
    tendon_stiffness: Positive
    heartbeat_period: Positive = 0.1
    drives: list[Drive] = Field(min_length=1)

    @model_validator(mode="after")
    def _travel_ordered(self) -> Actuators:
        if self.travel_min >= self.travel_max:
            raise ValueError(f"travel_min ({self.travel_min}) must be below travel_max ({self.travel_max})")
        return self


class LoadCellChannel(_Model):
    tendon: str
    gain: Positive          # N per raw count
    offset: float = 0.0     # N subtracted after scaling (factory zero)


class LoadCells(_Model):
    dbc: str
    rate: Positive
    range: Positive
    noise_std: NonNegative
    resolution: Positive
    stale_timeout: Positive = 0.05
    channels: list[LoadCellChannel] = Field(min_length=1)


class Limits(_Model):
    tension_max: Positive
    tension_min: NonNegative = 0.0


# Three markers 8 mm from the pivot, 120 deg apart (a tip rigid body of the robot's last disk).
TIP_MARKER_LAYOUT: tuple[Vec3, ...] = ((0.008, 0.0, 0.0), (-0.004, 0.0069282, 0.0), (-0.004, -0.0069282, 0.0))


class RigidBody(_Model):
    name: str
    id: Annotated[int, Field(ge=0)]
    # Marker positions [m] relative to the rigid body's pivot (Motive's asset definition), >= 3 markers.
    markers: list[Vec3] = Field(default_factory=lambda: list(TIP_MARKER_LAYOUT), min_length=3)
    marker_diameter: Positive = 0.012   # m, the reflective markers' size
    # Track this tip as one labeled marker instead (NatNet id: model id << 16 | marker id); None = rigid body.
    labeled_marker: Annotated[int, Field(ge=0)] | None = None


class RigidTransform(_Model):
    """p_base = R(rotation_xyzw) @ p_world + translation."""

    translation: Vec3
    rotation_xyzw: tuple[float, float, float, float]

    @model_validator(mode="after")
    def _unit_quaternion(self) -> RigidTransform:
        norm = math.sqrt(sum(q * q for q in self.rotation_xyzw))
        if abs(norm - 1.0) > 1e-6:
            raise ValueError(f"rotation_xyzw must be a unit quaternion (norm is {norm:.6f})")
        return self

    def matrix(self) -> np.ndarray:
        """Rotation matrix (3, 3) of rotation_xyzw."""
        x, y, z, w = self.rotation_xyzw
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])

    def apply(self, points_world: np.ndarray) -> np.ndarray:
        """Map points (..., 3) from mocap_world to tdcr_base."""
        return np.asarray(points_world) @ self.matrix().T + np.asarray(self.translation)


IDENTITY_TRANSFORM = RigidTransform(translation=(0.0, 0.0, 0.0), rotation_xyzw=(0.0, 0.0, 0.0, 1.0))


class MocapBodies(_Model):
    proximal: RigidBody
    distal: RigidBody


class BaseMarker(_Model):
    name: str
    position: Vec3          # m, in tdcr_base


class BaseMarkers(_Model):
    """Calibration markers fixed to the base, streamed by Motive as one marker set (`tdcr mocap calibrate`)."""

    marker_set: str
    markers: list[BaseMarker] = Field(min_length=3)


class Mocap(_Model):
    rate: Positive
    noise_std: NonNegative
    occlusion_probability: Annotated[float, Field(ge=0.0, le=1.0)]
    occlusion_frames: Annotated[int, Field(ge=1)] = 1
    rigid_bodies: MocapBodies
    world_to_base: RigidTransform
    base_markers: BaseMarkers | None = None


class Topics(_Model):
    tension: str
    motor_state: str
    motor_command: str
    mocap_tips: str
    sync_tension: str
    estimate_tips: str
    estimate_markers: str
    estimate_error: str
    estimate_backbone: str = "/tdcr/estimate/backbone"   # live-view node: physics backbone (docs/liveview.md)
    trial_event: str
    diagnostics: str = "/diagnostics"


class Services(_Model):
    """The stack's std_srvs/Trigger services (docs/can.md): the motor driver's operator calls, the tare."""

    motor_enable: str
    motor_disable: str
    motor_halt: str
    motor_recover: str
    motor_set_zero: str
    tendon_tare: str

    @property
    def motor(self) -> dict[str, str]:
        """Operator action (enable, disable, halt, recover, set_zero) -> the motor driver's service."""
        return {"enable": self.motor_enable, "disable": self.motor_disable, "halt": self.motor_halt,
                "recover": self.motor_recover, "set_zero": self.motor_set_zero}


class RobotDescription(_Model):
    """Everything about the robot that code may depend on. Build it with `load_robot`."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, ignored_types=(cached_property,))

    name: str
    frames: Frames = Frames()
    gravity: Vec3
    segments: list[Segment] = Field(min_length=1)
    # Pose of the backbone's clamped end in tdcr_base, as p_base = R p_backbone + translation (the
    # RigidTransform convention with "backbone" for "world"): a printed base is not mounted exactly
    # where the CAD says. The backbone frame has z along the clamped tangent. Default: identity.
    base_mount: RigidTransform = IDENTITY_TRANSFORM
    backbone_profile: list[tuple[float, Positive]] = Field(min_length=1)
    material: Material
    tendons: Tendons
    actuators: Actuators
    loadcells: LoadCells
    limits: Limits
    mocap: Mocap
    topics: Topics
    services: Services
    source: Path | None = Field(default=None, exclude=True)

    @model_validator(mode="after")
    def _consistent(self) -> RobotDescription:
        names = self.tendon_names
        if len(set(names)) != len(names):
            raise ValueError(f"tendons.routing: tendon names must be unique, got {names}")
        for i, route in enumerate(self.tendons.routing):
            if route.segment >= len(self.segments):
                raise ValueError(
                    f"tendons.routing.{i}.segment: {route.segment} but there are only "
                    f"{len(self.segments)} segments (indices start at 0)")
        for key, items in (("actuators.drives", self.actuators.drives),
                           ("loadcells.channels", self.loadcells.channels)):
            got = [item.tendon for item in items]
            if got != names:
                raise ValueError(f"{key}: must list the tendons in routing order {names}, got {got}")
        ids = [d.node_id for d in self.actuators.drives]
        if len(set(ids)) != len(ids):
            raise ValueError(f"actuators.drives: node ids must be unique, got {ids}")
        fractions = [f for f, _ in self.backbone_profile]
        if fractions[0] != 0.0 or fractions[-1] != 1.0 or any(b <= a for a, b in zip(fractions, fractions[1:])):
            raise ValueError("backbone_profile: fractions must rise strictly from 0.0 to 1.0")
        if self.limits.tension_max > self.loadcells.range:
            raise ValueError(f"limits.tension_max ({self.limits.tension_max} N) exceeds the load-cell range "
                             f"({self.loadcells.range} N): over-tension could not be measured")
        return self

    # Derived values, so nobody recomputes them with literals.
    @property
    def tendon_names(self) -> list[str]:
        return [t.name for t in self.tendons.routing]

    @property
    def n_tendons(self) -> int:
        return len(self.tendons.routing)

    @property
    def segment_lengths(self) -> list[float]:
        return [s.length for s in self.segments]

    @property
    def total_length(self) -> float:
        return float(sum(self.segment_lengths))

    def segment_modulus(self, index: int) -> float:
        """Young's modulus [Pa] of segment `index` (its override, else material.youngs_modulus)."""
        e = self.segments[index].youngs_modulus
        return self.material.youngs_modulus if e is None else e

    @property
    def pitch_radii(self) -> list[float]:
        """Pitch radius [m] of every tendon, in routing order."""
        return [self.tendons.radius_of(r) for r in self.tendons.routing]

    @property
    def gravity_vector(self) -> np.ndarray:
        return np.asarray(self.gravity, dtype=float)

    def diameter_at(self, s: np.ndarray | float) -> np.ndarray:
        """Backbone diameter [m] at arc length s [m] from the base (piecewise-linear profile)."""
        s = np.asarray(s, dtype=float)
        out = np.empty_like(s)
        fx = np.array([f for f, _ in self.backbone_profile])
        dy = np.array([d for _, d in self.backbone_profile])
        start = 0.0
        for seg in self.segments:
            inside = (s >= start - 1e-12) & (s <= start + seg.length + 1e-12)
            local = np.clip((s[inside] - start) / seg.subsegment_length, 0.0, seg.subsegments)
            frac = local - np.minimum(np.floor(local), seg.subsegments - 1)
            out[inside] = np.interp(frac, fx, dy)
            start += seg.length
        out[s > start] = dy[-1]
        return out

    def resolve(self, relative: str) -> Path:
        """A path named in the description, relative to the description file's folder."""
        base = self.source.parent if self.source is not None else config_dir()
        return (base / relative).resolve()


def _format_validation(err: ValidationError, source: str) -> str:
    lines = [f"invalid robot description {source}:"]
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"]) or "(top level)"
        lines.append(f"  {key}: {e['msg']}")
    return "\n".join(lines)


def parse_robot(data: Any, *, source: str = "<dict>", path: Path | None = None) -> RobotDescription:
    """Validate an already-parsed mapping into a RobotDescription, or raise ConfigError naming the key."""
    if not isinstance(data, dict):
        raise ConfigError(f"invalid robot description {source}: the top level must be a mapping of keys")
    try:
        robot = RobotDescription.model_validate({**data, "source": path})
    except ValidationError as err:
        raise ConfigError(_format_validation(err, source)) from err
    try:
        dbc = robot.resolve(robot.loadcells.dbc)
        found = dbc.is_file()
    except (ValueError, OSError) as err:     # a NUL byte, a name too long for the filesystem ...
        raise ConfigError(f"invalid robot description {source}:\n  loadcells.dbc: not a usable file name "
                          f"({err}): {robot.loadcells.dbc!r}") from err
    if not found:
        raise ConfigError(f"invalid robot description {source}:\n  loadcells.dbc: file not found: {dbc}")
    return robot


def read_yaml_file(path: Path, what: str) -> Any:
    """The parsed YAML of a config file, or ConfigError naming the file: unreadable, not UTF-8, not YAML."""
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise ConfigError(f"cannot read {what} {path}: {err.strerror or err}") from err
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(f"{what} {path} is not UTF-8 text (byte {err.start}: {raw[err.start:err.start + 1]!r}); "
                          f"save it as UTF-8") from err
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"{what} {path} is not valid YAML: {str(err)[:500]}") from err
    except RecursionError as err:     # e.g. thousands of nested brackets
        raise ConfigError(f"{what} {path} is not valid YAML: nested too deeply") from err


def load_robot(path: str | Path | None = None) -> RobotDescription:
    """Load config/robot.yaml (or `path`). Every module takes robot parameters from the result."""
    path = Path(path) if path is not None else config_dir() / "robot.yaml"
    data = read_yaml_file(path, "robot description")
    return parse_robot(data, source=str(path), path=path.resolve())
