"""`tdcr calibrate`: fit the description's Cosserat twin physics to a recorded dataset (issue 12).

Starting from a description (config/robot.yaml), the parameters an as-built robot departs from its
CAD by are fitted in three stages, so that the twin physics (tdcr.physics, what `--model physics` and
the residual kinds run) reproduces the measured tips:

1. Statics (`calibrate_statics`): the bending modulus of each segment (log-parametrised), each
   tendon's pitch radius and hole angle, and the base mount (translation, tilt about x and y), on K
   samples drawn across the trials, each solved alone (no friction) with its payload; tips in
   tdcr_base through the mount being fitted.
2. Friction (`calibrate_friction`): the capstan coefficient of the holes, the static/kinetic ratio
   (stick-slip) and the actuation-path wrap between load cell and base disk
   (`tendons.actuation_wrap_deg`), on whole trials run in time order through the twin physics
   (tdcr.learning.physics_base): friction lives in the loading history, which single samples do
   not have.
3. Both together (`calibrate_friction(..., statics=True)`) over the same trials, with one Prony term
   of the backbone's creep (`creep=True`, CREEP_*): the samples' times drive it.

Stages 2 and 3 fit EVERY trial of the dataset by default (each thinned in time): each paper trial
pulls along one direction, so a tendon's hole angle and pitch radius are seen only by the few trials
that pull near it. Fitted on 8 trials (the default until 2026-12-15) the distal tendon d1 of the
realistic twin's as-built robot came out 9.8 deg and 1.3 mm off, and the calibrated physics was 16 mm
off on the demo's C-shape towards it (docs/models.md, "The demo's 3 mm").

Both use scipy.optimize.least_squares (trust-region reflective, bounded, finite-difference
Jacobian). The result is a full description (YAML) that `load_robot(path)` reads, with the figures.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from tdcr.dataset import TipDataset
from tdcr.description import RobotDescription
from tdcr.errors import ModelError, PhysicsError

# Bounds (ours): wide around a printed TPU robot's spread, tight enough to keep the statics solvable.
MODULUS_FACTOR = (0.3, 3.0)          # x the starting modulus
PITCH_FACTOR = (0.7, 1.3)            # x the starting pitch radius
ANGLE_DEG = 15.0                     # +- around the starting hole angle
MOUNT_M = 0.01                       # +- translation of the base mount
TILT_DEG = 5.0                       # +- tilt of the base mount about x and y


@dataclass
class CalibrationResult:
    robot: RobotDescription
    info: dict


def _names(robot: RobotDescription) -> list[str]:
    return ([f"log_E_segment{s}" for s in range(len(robot.segments))]
            + [f"pitch_{r.name}" for r in robot.tendons.routing]
            + [f"angle_{r.name}_deg" for r in robot.tendons.routing]
            + ["mount_x", "mount_y", "mount_z", "mount_tilt_x_deg", "mount_tilt_y_deg"])


def _quat_xy(ax: float, ay: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of Rx(ax) Ry(ay)."""
    cx, sx, cy, sy = math.cos(ax / 2), math.sin(ax / 2), math.cos(ay / 2), math.sin(ay / 2)
    return (sx * cy, cx * sy, sx * sy, cx * cy)


def apply(robot: RobotDescription, x: np.ndarray) -> RobotDescription:
    """The description with parameter vector x (see _names) written into its calibration keys."""
    n_seg, m = len(robot.segments), robot.n_tendons
    e = np.exp(x[:n_seg])
    pitch = x[n_seg:n_seg + m]
    angle = x[n_seg + m:n_seg + 2 * m]
    mx, my, mz, tx, ty = x[n_seg + 2 * m:]
    segments = [s.model_copy(update={"youngs_modulus": float(e[i])}) for i, s in enumerate(robot.segments)]
    routing = [r.model_copy(update={"pitch_radius": float(pitch[i]), "angle_deg": float(angle[i])})
               for i, r in enumerate(robot.tendons.routing)]
    tendons = robot.tendons.model_copy(update={"routing": routing})
    mount = robot.base_mount.model_copy(update={"translation": (float(mx), float(my), float(mz)),
                                                "rotation_xyzw": _quat_xy(math.radians(tx), math.radians(ty))})
    data = robot.model_dump(mode="json")
    data.update({"segments": [s.model_dump(mode="json") for s in segments],
                 "tendons": tendons.model_dump(mode="json"), "base_mount": mount.model_dump(mode="json")})
    return type(robot).model_validate(data)


def start_vector(robot: RobotDescription) -> np.ndarray:
    """The parameter vector (see _names) of a description: its own values, the mount's tilt recovered
    from its rotation (Rx(ax) Ry(ay), as `apply` writes it; the nominal mount gives 0, 0)."""
    from scipy.spatial.transform import Rotation

    t = robot.base_mount.translation
    ax, ay, _ = Rotation.from_quat(robot.base_mount.rotation_xyzw).as_euler("XYZ", degrees=True)
    return np.array([math.log(robot.segment_modulus(s)) for s in range(len(robot.segments))]
                    + list(robot.pitch_radii) + [r.angle_deg for r in robot.tendons.routing]
                    + [t[0], t[1], t[2], float(ax), float(ay)])


def pick_samples(ds: TipDataset, k: int, seed: int) -> np.ndarray:
    """k samples spread over the trials (round robin over a shuffled trial order, random within)."""
    rng = np.random.default_rng(seed)
    trials = list(rng.permutation(ds.trials))
    pools = {t: list(rng.permutation(np.flatnonzero(ds.trial_id == t))) for t in trials}
    out: list[int] = []
    while len(out) < min(k, len(ds)):
        for t in trials:
            if pools[t] and len(out) < k:
                out.append(int(pools[t].pop()))
    return np.array(sorted(out))


def calibrate_statics(robot: RobotDescription, ds: TipDataset, *, samples: int = 40, seed: int = 0,
                      max_evaluations: int = 400, progress: bool = False) -> CalibrationResult:
    """Fit the statics parameters of `robot` to `ds` (see the module docstring)."""
    from scipy.optimize import least_squares

    from tdcr.physics.statics import StaticModel

    if ds.tendon_names != robot.tendon_names:
        raise ModelError(f"dataset tendons {ds.tendon_names} differ from the robot's {robot.tendon_names}")
    idx = pick_samples(ds, samples, seed)
    tens = np.clip(ds.tensions[idx], 0.0, None)
    tips = ds.tips[idx]
    pay = ds.payload_g[idx] / 1000.0
    x0 = start_vector(robot)
    n_seg, m = len(robot.segments), robot.n_tendons
    lo = np.concatenate([x0[:n_seg] + math.log(MODULUS_FACTOR[0]), x0[n_seg:n_seg + m] * PITCH_FACTOR[0],
                         x0[n_seg + m:n_seg + 2 * m] - ANGLE_DEG, x0[-5:-2] - MOUNT_M, x0[-2:] - TILT_DEG])
    hi = np.concatenate([x0[:n_seg] + math.log(MODULUS_FACTOR[1]), x0[n_seg:n_seg + m] * PITCH_FACTOR[1],
                         x0[n_seg + m:n_seg + 2 * m] + ANGLE_DEG, x0[-5:-2] + MOUNT_M, x0[-2:] + TILT_DEG])
    warm: list = [None] * len(idx)
    evals = [0]
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=max_evaluations, desc="calibrate statics", unit="eval", leave=False)

    def residuals(x: np.ndarray) -> np.ndarray:
        evals[0] += 1
        if bar is not None:
            bar.update(1)
        model = StaticModel(apply(robot, x))
        out = np.empty((len(idx), 2, 3))
        for j in range(len(idx)):
            try:
                shape = model.solve(tens[j], payload_kg=float(pay[j]), warm=warm[j])
            except PhysicsError:
                out[j] = 1.0            # 1 m: a parameter set without an equilibrium is far from the data
                continue
            warm[j] = shape
            out[j] = model.to_base(shape.tips[:2])
        return (out - tips).ravel()

    t0 = time.perf_counter()
    r0 = residuals(x0)
    scale = np.concatenate([np.full(n_seg, 0.1), np.full(m, 1e-4), np.full(m, 1.0), np.full(3, 1e-3), [0.5, 0.5]])
    res = least_squares(residuals, x0, bounds=(lo, hi), x_scale=scale, max_nfev=max_evaluations,
                        diff_step=1e-4, method="trf")
    if bar is not None:
        bar.close()
    fitted = apply(robot, res.x)

    def mean_tip_mm(r: np.ndarray) -> float:
        return float(np.linalg.norm(r.reshape(-1, 3), axis=1).mean() * 1e3)

    info = {"method": "scipy.optimize.least_squares (trf, finite-difference Jacobian)", "samples": int(len(idx)),
            "seed": seed, "evaluations": int(evals[0]), "seconds": time.perf_counter() - t0,
            "start_mean_tip_error_mm": mean_tip_mm(r0), "fitted_mean_tip_error_mm": mean_tip_mm(res.fun),
            "parameters": dict(zip(_names(robot), map(float, res.x))),
            "start": dict(zip(_names(robot), map(float, x0))), "status": res.message,
            "friction": "not fitted in this stage (calibrate_friction fits it over whole trials)"}
    return CalibrationResult(fitted, info)


# Bounds of the friction stage (ours): the 0-0.5 capstan coefficients cover what is measured on real
# TDCRs (0.1-0.25) with margin; a guide wrap of at most half a turn.
FRICTION_MU = (0.0, 0.5)
STATIC_RATIO = (1.0, 2.0)
ACTUATION_WRAP_DEG = (0.0, 180.0)


def with_friction(robot: RobotDescription, mu: float, ratio: float, wrap_deg: float) -> RobotDescription:
    tendons = robot.tendons.model_copy(update={"friction_coefficient": float(mu),
                                               "static_friction_coefficient": float(mu * ratio),
                                               "actuation_wrap_deg": float(wrap_deg)})
    data = robot.model_dump(mode="json")
    data["tendons"] = tendons.model_dump(mode="json")
    return type(robot).model_validate(data)


# Creep (ours; `creep=False` leaves the description's): one Prony term E(t) = E0 (1 - f (1 - exp(-t / tau))) of the
# backbone (material.prony), fitted with the statics and friction over whole trials. A trial lasts
# 1-2 s and each starts from rest, so only a retardation within about 0.3-30 s shows in it; slower
# relaxation stays in the moduli.
CREEP_FRACTION = (1e-3, 0.5)
CREEP_TAU_S = (0.3, 30.0)
CREEP_START = (0.1, 3.0)             # fraction, tau [s]: a printed TPU's order of magnitude


def with_creep(robot: RobotDescription, fraction: float, tau: float) -> RobotDescription:
    """The description with one Prony term (fraction, tau [s]) as its backbone's creep."""
    data = robot.model_dump(mode="json")
    data["material"]["prony"] = [{"fraction": float(fraction), "tau": float(tau)}]
    return type(robot).model_validate(data)


def pick_trials(ds: TipDataset, k: int | None, seed: int) -> list[str]:
    """k trials spread over the dataset's shapes and payloads (round robin over those groups); None: all."""
    k = len(ds.trials) if k is None else k
    rng = np.random.default_rng(seed)
    groups: dict[tuple, list[str]] = {}
    for t in rng.permutation(ds.trials):
        row = int(np.flatnonzero(ds.trial_id == t)[0])
        groups.setdefault((str(ds.shape[row]), float(ds.payload_g[row]) > 0), []).append(str(t))
    out: list[str] = []
    while len(out) < min(k, len(ds.trials)):
        for g in sorted(groups):
            if groups[g] and len(out) < k:
                out.append(groups[g].pop())
    return out


def calibrate_friction(robot: RobotDescription, ds: TipDataset, *, trials: int | None = None, rows_per_trial: int = 120,
                       seed: int = 0, max_evaluations: int = 60, progress: bool = False,
                       statics: bool = False, creep: bool = False) -> CalibrationResult:
    """Fit the friction of `robot` (see the module docstring, stage 2) to whole trials of `ds` (`trials`
    of them, spread over shapes and payloads; None: every trial), each thinned to `rows_per_trial`;
    `statics=True` refines the statics parameters together with it (stage 3: single samples bias the
    statics, since each was pulled or released under friction); `creep=True` fits one Prony term of the
    backbone with them (CREEP_*; the samples' times drive it)."""
    from scipy.optimize import least_squares

    from tdcr.learning.physics_base import physics_by_trial

    if ds.tendon_names != robot.tendon_names:
        raise ModelError(f"dataset tendons {ds.tendon_names} differ from the robot's {robot.tendon_names}")
    chosen = pick_trials(ds, trials, seed)
    rows = []
    for t in chosen:
        idx = np.flatnonzero(ds.trial_id == t)
        idx = idx[np.argsort(ds.time[idx], kind="stable")]
        # Every k-th sample: the capstan law is rate independent, so a thinned path keeps its history.
        rows.append(idx[:: max(1, int(np.ceil(len(idx) / rows_per_trial)))])
    rows = np.concatenate(rows)
    tens, tips = np.clip(ds.tensions[rows], 0.0, None), ds.tips[rows]
    trial, time_s, pay = ds.trial_id[rows], ds.time[rows], ds.payload_g[rows] / 1000.0
    evals = [0]
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=max_evaluations, desc="calibrate friction" + (" + statics" if statics else ""),
                   unit="eval", leave=False)

    def residuals(x: np.ndarray) -> np.ndarray:
        evals[0] += 1
        if bar is not None:
            bar.update(1)
        try:
            pred = physics_by_trial(robot_of(x * unit), tens, trial, time_s, pay)
        except ModelError:
            return np.full(tips.size, 1.0)      # no equilibrium along the path: far from the data
        return (pred - tips).ravel()

    # Fitted in units of about one step of interest (0.1 of mu, 1 of ratio, 30 deg of wrap; 0.1 of log E,
    # 1 mm of pitch and mount, 3 deg of hole angle, 1 deg of tilt), so that the finite-difference steps
    # (1e-2 of them) are above the stick-slip's small discontinuities.
    f_unit = np.array([0.1, 1.0, 30.0])
    mu0 = robot.tendons.friction_coefficient
    f0 = np.array([mu0, robot.tendons.static_friction / mu0 if mu0 > 0 else 1.0, robot.tendons.actuation_wrap_deg])
    f_lo = np.array([FRICTION_MU[0], STATIC_RATIO[0], ACTUATION_WRAP_DEG[0]])
    f_hi = np.array([FRICTION_MU[1], STATIC_RATIO[1], ACTUATION_WRAP_DEG[1]])
    f0 = np.clip(f0, f_lo, f_hi)
    if statics:
        n_seg, m = len(robot.segments), robot.n_tendons
        s0 = start_vector(robot)
        s_unit = np.concatenate([np.full(n_seg, 0.1), np.full(m, 1e-3), np.full(m, 3.0), np.full(3, 1e-3), [1.0, 1.0]])
        s_span = np.concatenate([np.full(n_seg, math.log(MODULUS_FACTOR[1])), s0[n_seg:n_seg + m] * (PITCH_FACTOR[1] - 1),
                                 np.full(m, ANGLE_DEG), np.full(3, MOUNT_M), [TILT_DEG, TILT_DEG]])
        x0, unit = np.concatenate([s0, f0]), np.concatenate([s_unit, f_unit])
        lo, hi = np.concatenate([s0 - s_span, f_lo]) / unit, np.concatenate([s0 + s_span, f_hi]) / unit
        names = _names(robot) + ["friction_coefficient", "static_ratio", "actuation_wrap_deg"]

        def robot_of(x: np.ndarray) -> RobotDescription:
            out = with_friction(apply(robot, x[:len(s0)]), *x[len(s0):len(s0) + 3])
            return with_creep(out, x[-2], 10.0 ** x[-1]) if creep else out

        if creep:
            prony = robot.material.prony
            c0 = (np.array([prony[0].fraction, math.log10(prony[0].tau)]) if prony
                  else np.array([CREEP_START[0], math.log10(CREEP_START[1])]))
            c_lo = np.array([CREEP_FRACTION[0], math.log10(CREEP_TAU_S[0])])
            c_hi = np.array([CREEP_FRACTION[1], math.log10(CREEP_TAU_S[1])])
            c0 = np.clip(c0, c_lo, c_hi)
            c_unit = np.array([0.05, 0.2])
            x0, unit = np.concatenate([x0, c0]), np.concatenate([unit, c_unit])
            lo, hi = np.concatenate([lo, c_lo / c_unit]), np.concatenate([hi, c_hi / c_unit])
            names = names + ["creep_fraction", "creep_log10_tau_s"]
    else:
        x0, unit, lo, hi = f0, f_unit, f_lo / f_unit, f_hi / f_unit
        names = ["friction_coefficient", "static_ratio", "actuation_wrap_deg"]

        def robot_of(x: np.ndarray) -> RobotDescription:
            return with_friction(robot, *x)

    t0 = time.perf_counter()
    r0 = residuals(x0 / unit)
    # max_nfev counts the iterations' own evaluations, not the Jacobian's (one per parameter): bound
    # the total, which is what costs.
    res = least_squares(residuals, np.clip(x0 / unit, lo, hi), bounds=(lo, hi), diff_step=1e-2,
                        max_nfev=max(1, max_evaluations // (len(x0) + 1)), method="trf")
    if bar is not None:
        bar.close()

    def mean_tip_mm(r: np.ndarray) -> float:
        return float(np.linalg.norm(r.reshape(-1, 3), axis=1).mean() * 1e3)

    info = {"method": "scipy.optimize.least_squares (trf) over whole trials through the twin physics"
                      + (", statics and friction together" if statics else ", friction"),
            "trials": chosen, "samples": int(len(rows)), "seed": seed, "evaluations": int(evals[0]),
            "seconds": time.perf_counter() - t0, "start_mean_tip_error_mm": mean_tip_mm(r0),
            "fitted_mean_tip_error_mm": mean_tip_mm(res.fun),
            "parameters": dict(zip(names, map(float, res.x * unit))),
            "start": dict(zip(names, map(float, x0))), "status": res.message}
    return CalibrationResult(robot_of(res.x * unit), info)


# Rows per trial of the friction and joint stages over every trial (36 training trials of the paper
# campaign: 4320 and 1080 rows per evaluation, about 1.3 and 0.35 s)
FRICTION_ROWS_PER_TRIAL = 120
JOINT_ROWS_PER_TRIAL = 30


def calibrate_twin(robot: RobotDescription, ds: TipDataset, *, seed: int = 0, samples: int = 40,
                   statics_evaluations: int = 400, friction_trials: int | None = None, friction_evaluations: int = 60,
                   joint_evaluations: int = 600, creep: bool = True, progress: bool = False,
                   log=None) -> CalibrationResult:
    """The three stages (module docstring) in order; `log(str)` gets one line per stage.
    `friction_trials`: how many whole trials stages 2 and 3 fit (None: all; 0: skip both);
    `creep`: stage 3 also fits one Prony term of the backbone (with_creep; default on: the demo's
    tips follow the backbone's creep within and across trials, docs/models.md "The demo's 3 mm")."""
    res = calibrate_statics(robot, ds, samples=samples, seed=seed, max_evaluations=statics_evaluations,
                            progress=progress)
    i = res.info
    if log:
        log(f"statics: mean tip error {i['start_mean_tip_error_mm']:.2f} -> {i['fitted_mean_tip_error_mm']:.2f} mm "
            f"on {i['samples']} samples, {i['evaluations']} evaluations, {i['seconds']:.0f} s")
    if friction_trials is not None and friction_trials <= 0:
        return res
    fr = calibrate_friction(res.robot, ds, trials=friction_trials, rows_per_trial=FRICTION_ROWS_PER_TRIAL,
                            seed=seed, max_evaluations=friction_evaluations, progress=progress)
    friction = fr.info
    if log:
        p = fr.info["parameters"]
        log(f"friction: mean tip error over {len(fr.info['trials'])} whole trials "
            f"{fr.info['start_mean_tip_error_mm']:.2f} -> {fr.info['fitted_mean_tip_error_mm']:.2f} mm "
            f"(mu {p['friction_coefficient']:.3f}, static x{p['static_ratio']:.2f}, actuation wrap "
            f"{p['actuation_wrap_deg']:.1f} deg), {fr.info['evaluations']} evaluations, {fr.info['seconds']:.0f} s")
    out = fr.robot
    if joint_evaluations > 0:
        jt = calibrate_friction(fr.robot, ds, trials=friction_trials, rows_per_trial=JOINT_ROWS_PER_TRIAL, seed=seed,
                                max_evaluations=joint_evaluations, progress=progress, statics=True, creep=creep)
        if log:
            log(f"statics + friction over the same trials: {jt.info['start_mean_tip_error_mm']:.2f} -> "
                f"{jt.info['fitted_mean_tip_error_mm']:.2f} mm, {jt.info['evaluations']} evaluations, "
                f"{jt.info['seconds']:.0f} s")
        friction = {**friction, "joint": jt.info}
        out = jt.robot
    return CalibrationResult(out, {**res.info, "friction": friction,
                                   "seconds_total": res.info["seconds"] + friction["seconds"]
                                   + friction.get("joint", {}).get("seconds", 0.0)})
