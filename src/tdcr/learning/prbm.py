"""The PRBM baseline (paper Sec. V, after its ref. [15]): a pseudo-rigid-body model built from the description.

Each subsegment is two rigid half-links joined at its middle (the thin neck, where it bends) by a
3-DoF joint with torsional springs: bending K_b = E I / l about x and y, torsion K_t = G J / l about
z, with I = pi r^4 / 4 and J = pi r^4 / 2 of one equivalent backbone radius r. Disks sit at the
subsegment ends and carry the tendon holes (pitch radius, routing angles of the description); a
tendon runs straight from hole to hole and ends at its segment's last disk. Gravity acts on the disk
masses m (plus the backbone's own mass, density * pi r^2 l, lumped at the disks) and on the payload.

The static equilibrium minimises the potential energy
    V(q) = sum_j 1/2 q_j^T K q_j + sum_i T_i len_i(q) - sum_k m_k g . p_k(q)
(constant tendon tension T_i: the work of tendon i is T_i times its path length in the robot), solved
per sample by damped Newton with the analytic gradient and Hessian, compiled with numba
(tdcr.learning.prbm_kernels; the derivation is in that file's docstring). Friction is not modelled:
the measured (actuator-side) tensions act at the disks, as in the paper's PRBM. E, G, r and m are
calibrated by differential evolution on 24 no-payload samples (calibrate()).

Built from any valid description: any number of segments, subsegments and tendons, per-tendon pitch
radii, a per-segment modulus (scales that segment's springs relative to the material's: E and G stay
the calibrated parameters), gravity in any direction and the base mount (gravity is taken into the
backbone frame, the tips out of it). The solve used to be a torch autograd Hessian under vmap
(150-340 ms per warm single prediction); the compiled one converges to the same equilibria
(test/learning/test_learning_prbm_solver.py checks it against an independent autograd + scipy solve).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from tdcr.description import RobotDescription
from tdcr.errors import ModelError
from tdcr.learning import prbm_kernels as kernels

PARAM_NAMES = ("E", "G", "r", "m")
# Calibration bounds: E, G in Pa (searched in log10), r in m, m in kg per disk. Wide around TPU 95A.
DEFAULT_BOUNDS = {"E": (5e6, 3e8), "G": (2e6, 1e8), "r": (2.0e-3, 6.0e-3), "m": (0.0, 0.005)}


class PRBMError(ModelError):
    """The PRBM got unusable inputs (NaN / inf tensions or payloads) or found no equilibrium."""


@dataclass
class PRBMParams:
    E: float   # Pa, Young's modulus
    G: float   # Pa, shear modulus
    r: float   # m, equivalent backbone radius
    m: float   # kg, mass of one disk

    @classmethod
    def from_robot(cls, robot: RobotDescription) -> PRBMParams:
        """Uncalibrated: the description's material and the mean backbone radius of the profile."""
        d = np.mean([d for _, d in robot.backbone_profile])
        return cls(robot.material.youngs_modulus, robot.material.shear_modulus, d / 2, robot.segments[0].disk_mass)


class PRBM:
    """Tensions (N, m) [N] (+ payload [kg]) -> tips (N, S, 3) [m] in tdcr_base for one parameter set."""

    kind = "prbm"

    def __init__(self, robot: RobotDescription, params: PRBMParams | None = None, *, iterations: int = 30,
                 tol: float = 1e-9):
        self.robot = robot
        self.params = params or PRBMParams.from_robot(robot)
        if not all(math.isfinite(v) for v in asdict(self.params).values()) or self.params.r <= 0:
            raise PRBMError(f"PRBM parameters must be finite with r > 0, got {asdict(self.params)}")
        self.iterations, self.tol = int(iterations), float(tol)
        self.tendon_names = robot.tendon_names
        seg_of_sub, lengths = [], []
        for s, seg in enumerate(robot.segments):
            seg_of_sub += [s] * seg.subsegments
            lengths += [seg.subsegment_length] * seg.subsegments
        self.n_sub = len(lengths)
        self.lengths = np.array(lengths, dtype=np.float64)                                 # (J,)
        # A segment's own modulus (a calibrated description) scales its springs against the material's.
        ratio = [robot.segment_modulus(s) / robot.material.youngs_modulus for s in range(len(robot.segments))]
        self.kscale = np.array([ratio[s] for s in seg_of_sub], dtype=np.float64)          # (J,)
        ends = np.cumsum([seg.subsegments for seg in robot.segments]) - 1               # last disk per segment
        self.tip_disks = np.array([int(e) for e in ends], dtype=np.int64)
        # Per-tendon pitch radii (a calibrated description may give each tendon its own).
        rho = np.asarray(robot.pitch_radii, dtype=float)
        ang = np.array([t.angle for t in robot.tendons.routing])
        self.holes = np.ascontiguousarray(np.stack([rho * np.cos(ang), rho * np.sin(ang), np.zeros_like(ang)], 1))
        # mask[i, j] = 1 if tendon i spans subsegment j (it ends at its segment's last disk)
        mask = np.zeros((robot.n_tendons, self.n_sub))
        for i, t in enumerate(robot.tendons.routing):
            mask[i, : ends[t.segment] + 1] = 1.0
        self.mask = mask
        # The chain is solved in the backbone frame (z along the clamped tangent): gravity goes in, tips out.
        self._mount = robot.base_mount
        self.g = np.ascontiguousarray(robot.base_mount.matrix().T @ robot.gravity_vector, dtype=np.float64)
        self.density = float(robot.material.density)
        self.last_status = np.zeros(0, dtype=np.int64)       # per sample of the last call: kernels.STATUS_*
        self.last_iterations = np.zeros(0, dtype=np.int64)   # Newton iterations per sample of the last call

    def solve(self, tensions: np.ndarray, payload_kg: np.ndarray | float = 0.0, *,
              params: np.ndarray | None = None, q0: np.ndarray | None = None,
              strict: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Equilibria for N samples: (tips (N, S, 3) m in tdcr_base, joint angles (N, J*3)).

        `params` (N, 4) gives each sample its own (E, G, r, m) (used by the vectorised calibration);
        `q0` (N, J*3) starts Newton elsewhere than straight (a warm start). With `strict`, a sample
        that does not converge raises PRBMError; otherwise its last iterate is returned (the
        calibration scores such parameter sets by their tips, as before). `self.last_status` and
        `self.last_iterations` hold the per-sample outcome of the last call.
        """
        try:
            # fresh writable C arrays: numba compiles one specialisation per layout / read-only flag
            T = np.array(tensions, dtype=np.float64, order="C", copy=True)
        except (TypeError, ValueError) as err:
            raise PRBMError(f"tensions must be numbers, (N, {self.robot.n_tendons}) [N]: {err}") from err
        if T.ndim != 2 or T.shape[1] != self.robot.n_tendons:
            raise PRBMError(f"tensions must be (N, {self.robot.n_tendons}), got {T.shape}")
        n = len(T)
        try:
            pay = np.array(np.broadcast_to(np.asarray(payload_kg, dtype=np.float64), (n,)), order="C", copy=True)
        except (TypeError, ValueError) as err:
            raise PRBMError(f"payload_kg must be a number or one per sample ({n}), got shape "
                            f"{np.shape(payload_kg)}") from err
        for name, arr in (("tensions", T), ("payload_kg", pay)):
            bad = ~np.isfinite(arr.reshape(n, -1)).all(1) if n else np.zeros(0, bool)
            if bad.any():
                raise PRBMError(f"{name} are not finite (NaN / inf) in {int(bad.sum())} of {n} samples, first at "
                                f"index {int(np.argmax(bad))}")
        if params is None:
            p = self.params
            theta = np.broadcast_to(np.array([p.E, p.G, p.r, p.m], dtype=np.float64), (n, 4)).copy()
        else:
            theta = np.array(params, dtype=np.float64, order="C", copy=True).reshape(n, 4)
        dof = self.n_sub * 3
        q = np.zeros((n, dof)) if q0 is None else np.array(q0, dtype=np.float64, order="C", copy=True).reshape(n, dof)
        tips = np.empty((n, len(self.tip_disks), 3))
        status = np.empty(n, dtype=np.int64)
        used = np.empty(n, dtype=np.int64)
        kernels.solve_batch(q, T, pay, theta, self.lengths, self.kscale, self.holes, self.mask, self.g, self.density,
                            self.tip_disks, self.iterations, self.tol, tips, status, used)
        self.last_status, self.last_iterations = status, used
        if strict and (status != kernels.STATUS_OK).any():
            bad = np.flatnonzero(status != kernels.STATUS_OK)
            i = int(bad[0])
            if status[i] == kernels.STATUS_INVALID:
                why = "the solve diverged (NaN / inf)"
            else:
                why = f"did not converge in {self.iterations} Newton iterations (tol {self.tol:g} rad)"
                piece = kernels.shortest_piece(q[i], self.lengths, self.holes, self.mask)
                if piece < 0.05:
                    why += (f": the chain folded until a tendon's holes nearly meet (piece {piece * 100:.2g} % of its "
                            "subsegment), a kink of the PRBM's energy; too few subsegments for these tensions")
            raise PRBMError(f"PRBM: no equilibrium for {len(bad)} of {n} samples; first, index {i} (tensions "
                            f"{np.round(T[i], 4).tolist()} N, payload {pay[i]:g} kg): {why}")
        return self._mount.apply(tips), q

    def predict(self, tensions: np.ndarray, *, payload_kg: np.ndarray | float = 0.0, strict: bool = True) -> np.ndarray:
        """Tips (N, S, 3) [m]; PRBMError on bad inputs or (strict) a sample without an equilibrium.

        strict=False (the evaluations over a whole dataset) returns the last iterate of such samples
        instead; `not_converged` then counts them.
        """
        return self.solve(tensions, payload_kg, strict=strict)[0]

    @property
    def not_converged(self) -> int:
        """Samples of the last call without an equilibrium (0 before any call)."""
        return int((self.last_status != kernels.STATUS_OK).sum())

    def to_dict(self) -> dict:
        return asdict(self.params)


def calibrate(robot: RobotDescription, tensions: np.ndarray, tips: np.ndarray, *, seed: int = 0,
              maxiter: int = 60, popsize: int = 12, bounds: dict | None = None,
              progress: bool = True) -> tuple[PRBM, dict]:
    """Fit E, G, r, m by differential evolution (scipy; the paper used MATLAB's GA) on no-payload samples.

    Objective: mean Euclidean tip error of both segments. The whole population is solved in one
    batch (vectorized=True); E and G are searched in log10.
    """
    from scipy.optimize import differential_evolution

    b = {**DEFAULT_BOUNDS, **(bounds or {})}
    lo = np.array([math.log10(b["E"][0]), math.log10(b["G"][0]), b["r"][0], b["m"][0]])
    hi = np.array([math.log10(b["E"][1]), math.log10(b["G"][1]), b["r"][1], b["m"][1]])
    model = PRBM(robot, iterations=15, tol=1e-7)
    k = len(tensions)
    evals = [0]
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=maxiter + 1, desc="calibrate PRBM (DE)", unit="gen", leave=False)

    def to_params(x: np.ndarray) -> np.ndarray:   # (4, S) search space -> (S, 4) physical
        return np.stack([10 ** x[0], 10 ** x[1], x[2], x[3]], 1)

    def objective(x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(x.T).T if x.ndim == 1 else x
        s = x.shape[1]
        params = np.repeat(to_params(x), k, axis=0)                                   # (S*k, 4)
        pred, _ = model.solve(np.tile(tensions, (s, 1)), 0.0, params=params)
        err = np.linalg.norm(pred - np.tile(tips, (s, 1, 1)), axis=-1).reshape(s, k, 2).mean((1, 2))
        evals[0] += s
        return err

    def callback(*_args, **_kw) -> None:
        if bar is not None:
            bar.update(1)

    t0 = time.perf_counter()
    res = differential_evolution(objective, list(zip(lo, hi)), seed=seed, maxiter=maxiter, popsize=popsize,
                                 tol=1e-6, polish=False, vectorized=True, updating="deferred", callback=callback)
    if bar is not None:
        bar.close()
    best = to_params(res.x[:, None])[0]
    params = PRBMParams(*map(float, best))
    info = {"params": asdict(params), "objective_m": float(res.fun), "generations": int(res.nit),
            "evaluations": int(evals[0]), "seconds": time.perf_counter() - t0, "samples": int(k),
            "method": "scipy.optimize.differential_evolution", "seed": seed}
    return PRBM(robot, params), info
