"""The as-built robot of the emulated rig: a printed robot drawn from a seed around the description,
with the twin profile's physics (config/rigs/twin/<profile>.yaml), and the ground truth of that draw.

A real printed TDCR differs from its CAD: each segment's modulus, each hole's angle and radius, the
segment lengths, the disk masses, the base clamp, the load-cell calibration and where Motive puts the
tip rigid bodies' pivots. The emulated rig simulates such a robot (`build_emulated_robot`), so that what
models the robot (PRBM, training, estimation, calibration) sees `config/robot.yaml` only, as on the real
robot. This module is the ONLY reader of the profiles; nothing under tdcr.learning, tdcr.estimation or
the PRBM may import it or read config/rigs/twin (test/physics/test_isolation.py enforces it).

Everything here is plain data (pydantic models, NumPy arrays): an AsBuiltRig pickles, and
`AsBuiltRig.from_dict(nominal, d)` or `build_emulated_robot(nominal, rig, seed)` rebuilds it in another
process (the physics may run outside the CAN nodes' interpreter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from tdcr.description import PronyTerm, RobotDescription, parse_robot
from tdcr.errors import ConfigError
from tdcr.paths import config_dir
from tdcr.physics.rod import TENDON_PATHS
from tdcr.rig import RigSettings, load_rig

if TYPE_CHECKING:    # the physics (numba) is imported only where a twin is made, not by the recorder
    from tdcr.physics.sensors import LoadCellModel
    from tdcr.physics.twin import DigitalTwin, TwinState

ASBUILT_METADATA_KEY = "tdcr.asbuilt"     # bag metadata.yaml custom_data key of the ground truth
NonNegative = Annotated[float, Field(ge=0)]
Positive = Annotated[float, Field(gt=0)]
# Creep and friction-feedback relaxation of the tendon path length per twin step in the live rig: the
# path feedback (tendon shortening -> spring slack) has a loop gain above 1 on this soft robot, so an
# explicit per-frame update would ring; 0.3 per 120 Hz frame is a ~25 ms first-order lag.
PATH_FEEDBACK_GAIN = 0.3


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Spread(_Model):
    """One standard deviation of each manufacturing spread (normal draws); all zero: the nominal robot."""

    youngs_modulus_rel: NonNegative = 0.0
    segment_length_m: NonNegative = 0.0
    disk_mass_rel: NonNegative = 0.0
    pitch_radius_m: NonNegative = 0.0
    hole_angle_deg: NonNegative = 0.0
    mount_tilt_deg: NonNegative = 0.0
    mount_yaw_deg: NonNegative = 0.0
    mount_offset_m: NonNegative = 0.0
    tendon_stiffness_rel: NonNegative = 0.0
    loadcell_gain_rel: NonNegative = 0.0
    loadcell_offset_n: NonNegative = 0.0
    marker_offset_m: NonNegative = 0.0


class MaterialPhysics(_Model):
    prony: list[PronyTerm] = Field(default_factory=list)


class FrictionPhysics(_Model):
    kinetic: NonNegative
    static: NonNegative
    # deg the tendon turns over the actuation module's guides between load cell and base disk
    actuation_wrap_deg: Annotated[float, Field(ge=0.0, le=360.0)] = 0.0


class LoadCellDrift(_Model):
    coefficient_n_per_k: NonNegative
    amplitude_k: NonNegative
    period_s: Positive


class TwinProfile(_Model):
    name: str
    seed: int = 0
    spread: Spread = Spread()
    material: MaterialPhysics | None = None       # None: the description's (elastic unless it has prony)
    friction: FrictionPhysics | None = None       # None: the description's tendons.friction_coefficient
    loadcell_drift: LoadCellDrift | None = None
    tendon_path: Literal[TENDON_PATHS] = "chords"  # type: ignore[valid-type]
    # The live rig feeds the tendons' path shortening back into the drives' springs (tendon elasticity).
    tendon_path_feedback: bool = False
    rest_between_trials_s: NonNegative = 0.0


def profile_dir() -> Path:
    return config_dir() / "rigs" / "twin"


def load_profile(name_or_path: str | Path) -> TwinProfile:
    """A twin profile by name (config/rigs/twin/<name>.yaml) or path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = profile_dir() / f"{name_or_path}.yaml"
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except OSError as err:
        known = sorted(p.stem for p in profile_dir().glob("*.yaml"))
        raise ConfigError(f"cannot read twin profile {path}: {err.strerror} (profiles: {known})") from err
    except yaml.YAMLError as err:
        raise ConfigError(f"twin profile {path} is not valid YAML: {err}") from err
    try:
        return TwinProfile.model_validate(data)
    except ValidationError as err:
        keys = "\n".join(f"  {'.'.join(map(str, e['loc']))}: {e['msg']}" for e in err.errors())
        raise ConfigError(f"invalid twin profile {path}:\n{keys}") from err


@dataclass(frozen=True)
class LoadCellErrors:
    """True errors of the as-built load cells: measured = true (1 + gain) + offset + drift(t)."""

    gain: np.ndarray                 # (m,) relative gain error
    offset: np.ndarray               # (m,) N zero error
    drift_n_per_k: float = 0.0
    drift_amplitude_k: float = 0.0
    drift_period_s: float = 1.0
    drift_phase: float = 0.0         # rad

    def drift(self, t: float) -> float:
        """N of zero drift at time t [s] (a slow temperature swing, the same on every cell)."""
        if self.drift_n_per_k == 0.0 or self.drift_amplitude_k == 0.0:
            return 0.0
        temp = self.drift_amplitude_k * math.sin(2.0 * math.pi * t / self.drift_period_s + self.drift_phase)
        return self.drift_n_per_k * temp


def _quat_xyzw(rot: np.ndarray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(rot).as_quat()         # x, y, z, w
    q = q / np.linalg.norm(q)
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


@dataclass
class AsBuiltRig:
    """The emulated rig's robot: the as-built description plus what lies outside any description."""

    profile: TwinProfile
    seed: int
    nominal: RobotDescription
    robot: RobotDescription                 # as built: what the twin runs
    tendon_stiffness: np.ndarray            # (m,) N/m, series stiffness of each tendon + its drive train
    loadcell_errors: LoadCellErrors
    marker_offsets: np.ndarray              # (2, 3) m, tip rigid-body pivots in the tip disk frames
    _slack: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    # -- what the rig builds from it ----------------------------------------------------------
    def make_twin(self, *, payload_kg: float = 0.0, friction: bool = True) -> DigitalTwin:
        from tdcr.physics.twin import DigitalTwin

        return DigitalTwin(self.robot, payload_kg=payload_kg, friction=friction,
                           tendon_path=self.profile.tendon_path)

    def make_loadcells(self, rng: np.random.Generator | None = None) -> LoadCellModel:
        from tdcr.physics.sensors import LoadCellModel

        e = self.loadcell_errors
        return LoadCellModel(self.nominal, rng, gain_error=e.gain, offset_error=e.offset, drift=e.drift)

    def observed_tips(self, state: TwinState) -> tuple[np.ndarray, np.ndarray]:
        """The tips Motive tracks: each rigid body's pivot, off the disk centre by marker_offsets."""
        rot = state.tip_rotations
        if rot is None:
            return state.proximal_tip.copy(), state.distal_tip.copy()
        return (state.proximal_tip + rot[0] @ self.marker_offsets[0],
                state.distal_tip + rot[-1] @ self.marker_offsets[1])

    def configure_drives(self, drives: list) -> None:
        """Give each emulated drive its tendon's as-built stiffness (tendon elasticity)."""
        for d, k in zip(drives, self.tendon_stiffness):
            d.stiffness = float(k)
        self._slack = np.zeros(len(drives))

    def feed_path(self, drives: list, state: TwinState) -> None:
        """Tendon path feedback: a tendon whose hole-to-hole path shortened is that much slacker at the
        spool (position mode loses tension as the robot bends; torque mode pulls the spool further)."""
        if not self.profile.tendon_path_feedback or state.tendon_shortening is None \
                or len(self._slack) != len(drives):
            return
        self._slack += PATH_FEEDBACK_GAIN * (np.asarray(state.tendon_shortening) - self._slack)
        for d, s in zip(drives, self._slack):
            d.x_slack = float(s)

    # -- ground truth -------------------------------------------------------------------------
    def as_dict(self) -> dict[str, Any]:
        """JSON-ready ground truth of the draw (bag metadata custom_data "tdcr.asbuilt")."""
        e = self.loadcell_errors
        return {
            "profile": self.profile.model_dump(mode="json"), "seed": self.seed,
            "nominal_robot": self.nominal.name,
            "robot": self.robot.model_dump(mode="json", exclude={"source"}),
            "tendon_stiffness": self.tendon_stiffness.tolist(),
            "loadcell": {"gain_error": e.gain.tolist(), "offset_error_n": e.offset.tolist(),
                         "drift_n_per_k": e.drift_n_per_k, "drift_amplitude_k": e.drift_amplitude_k,
                         "drift_period_s": e.drift_period_s, "drift_phase_rad": e.drift_phase},
            "marker_offsets_m": self.marker_offsets.tolist(),
        }

    def fingerprint(self) -> str:
        """sha256 (16 hex) of the ground truth: changes when the profile, the draw or the nominal
        description it was drawn around changes (datasets carry it, so a report can say which twin)."""
        import hashlib
        import json

        return hashlib.sha256(json.dumps(self.as_dict(), sort_keys=True).encode()).hexdigest()[:16]

    @classmethod
    def from_dict(cls, nominal: RobotDescription, d: dict[str, Any]) -> AsBuiltRig:
        """Rebuild from `as_dict()` output (another process, or a bag's metadata)."""
        lc = d["loadcell"]
        robot = parse_robot(d["robot"], source="as-built", path=nominal.source)
        return cls(profile=TwinProfile.model_validate(d["profile"]), seed=int(d["seed"]), nominal=nominal,
                   robot=robot, tendon_stiffness=np.asarray(d["tendon_stiffness"], float),
                   loadcell_errors=LoadCellErrors(
                       gain=np.asarray(lc["gain_error"], float), offset=np.asarray(lc["offset_error_n"], float),
                       drift_n_per_k=lc["drift_n_per_k"], drift_amplitude_k=lc["drift_amplitude_k"],
                       drift_period_s=lc["drift_period_s"], drift_phase=lc["drift_phase_rad"]),
                   marker_offsets=np.asarray(d["marker_offsets_m"], float))


def draw_asbuilt(nominal: RobotDescription, profile: TwinProfile, seed: int | None = None) -> AsBuiltRig:
    """One as-built robot: the nominal description with the profile's spread drawn from `seed`
    (None: the profile's seed) and the profile's physics. Deterministic in (description, profile, seed)."""
    seed = profile.seed if seed is None else int(seed)
    rng = np.random.default_rng([seed, 0x7DC8])     # its own stream: sensor-noise seeds do not move it
    sp = profile.spread
    m = nominal.n_tendons
    data = nominal.model_dump(mode="json", exclude={"source"})
    # Draw every variate in a fixed order, whatever the spreads, so that changing one spread does not
    # change the others' draws.
    z_e = rng.standard_normal(len(nominal.segments))
    z_len = rng.standard_normal(len(nominal.segments))
    z_mass = rng.standard_normal(len(nominal.segments))
    z_radius = rng.standard_normal(m)
    z_angle = rng.standard_normal(m)
    z_tilt = rng.standard_normal(2)
    z_yaw = rng.standard_normal()
    z_off = rng.standard_normal(3)
    z_k = rng.standard_normal(m)
    z_gain = rng.standard_normal(m)
    z_zero = rng.standard_normal(m)
    z_marker = rng.standard_normal((2, 3))
    phase = float(rng.uniform(0.0, 2.0 * math.pi))
    # Clip the draws at 3 sigma: a 4-sigma print would have been rejected at the bench.
    clip = lambda z: np.clip(z, -3.0, 3.0)  # noqa: E731
    for i, seg in enumerate(data["segments"]):
        seg["youngs_modulus"] = nominal.segment_modulus(i) * (1.0 + sp.youngs_modulus_rel * clip(z_e[i]))
        seg["length"] = seg["length"] + sp.segment_length_m * clip(z_len[i])
        seg["disk_mass"] = seg["disk_mass"] * (1.0 + sp.disk_mass_rel * clip(z_mass[i]))
    for i, route in enumerate(data["tendons"]["routing"]):
        base = nominal.tendons.radius_of(nominal.tendons.routing[i])
        route["pitch_radius"] = base + sp.pitch_radius_m * clip(z_radius[i])
        route["angle_deg"] = route["angle_deg"] + sp.hole_angle_deg * clip(z_angle[i])
    from scipy.spatial.transform import Rotation

    tilt = np.radians(sp.mount_tilt_deg * clip(z_tilt))
    yaw = math.radians(sp.mount_yaw_deg * float(clip(np.array(z_yaw))))
    r_mount = Rotation.from_euler("xyz", [tilt[0], tilt[1], yaw]).as_matrix() @ nominal.base_mount.matrix()
    data["base_mount"] = {"translation": (np.asarray(nominal.base_mount.translation)
                                          + sp.mount_offset_m * clip(z_off)).tolist(),
                          "rotation_xyzw": list(_quat_xyzw(r_mount))}
    if profile.material is not None and profile.material.prony:
        data["material"]["prony"] = [t.model_dump() for t in profile.material.prony]
    if profile.friction is not None:
        data["tendons"]["friction_coefficient"] = profile.friction.kinetic
        data["tendons"]["static_friction_coefficient"] = max(profile.friction.static, profile.friction.kinetic)
        data["tendons"]["actuation_wrap_deg"] = profile.friction.actuation_wrap_deg
    nominal_physics = sp == Spread() and profile.material is None and profile.friction is None
    # A profile without spread or physics of its own is the description itself (exact answers).
    robot = nominal if nominal_physics else parse_robot(data, source=f"as-built {profile.name} seed {seed}",
                                                        path=nominal.source)
    stiffness = nominal.actuators.tendon_stiffness * (1.0 + sp.tendon_stiffness_rel * clip(z_k))
    drift = profile.loadcell_drift
    errors = LoadCellErrors(gain=sp.loadcell_gain_rel * clip(z_gain), offset=sp.loadcell_offset_n * clip(z_zero),
                            drift_n_per_k=drift.coefficient_n_per_k if drift else 0.0,
                            drift_amplitude_k=drift.amplitude_k if drift else 0.0,
                            drift_period_s=drift.period_s if drift else 1.0, drift_phase=phase)
    return AsBuiltRig(profile=profile, seed=seed, nominal=nominal, robot=robot, tendon_stiffness=stiffness,
                      loadcell_errors=errors, marker_offsets=sp.marker_offset_m * clip(z_marker))


def build_emulated_robot(robot: RobotDescription, rig: RigSettings | None = None,
                         seed: int | None = None) -> AsBuiltRig:
    """THE constructor of the emulated rig's robot: the rig's twin profile (rig.twin.profile, default
    the sim rig's) drawn with `seed`, else rig.twin.seed, else the profile's seed."""
    rig = rig if rig is not None else load_rig("sim")
    profile = load_profile(rig.twin.profile)
    if seed is None:
        seed = rig.twin.seed
    return draw_asbuilt(robot, profile, seed)
