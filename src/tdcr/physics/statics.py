"""Quasi-static shape of the robot for given tendon tensions and tip loads (shooting on the rod kernels)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdcr.description import RobotDescription
from tdcr.errors import PhysicsError
from tdcr.physics import cosserat
from tdcr.physics.rod import STEPS_PER_PIECE, RodGrid, build_grid

# Boundary-condition tolerance on |H(L) - M_tip| [N m]: absolute part plus a part relative to the
# load scale (tendon moments, tip force and weight times the length), so a metal rod or a large load
# is held to the same relative accuracy. 1e-10 N m on the TPU robot is < 1e-8 rad/m of curvature.
ATOL = 1e-10
RTOL = 1e-9
MAX_ITER = 30
# Load steps tried when a direct Newton solve fails (continuation from the last good solution).
CONTINUATION_STEPS = (2, 4, 8, 16)

_STATUS = {cosserat.STATUS_MAX_ITER: "did not converge within the iteration limit",
           cosserat.STATUS_INVALID: "left the physical region (a tendon would cross the backbone axis, "
                                    "or the integration produced NaN)",
           cosserat.STATUS_STALLED: "stalled (the line search could not reduce the residual)"}


@dataclass(frozen=True)
class Shape:
    """One equilibrium: backbone poses at the grid nodes, in tdcr_base."""

    s: np.ndarray              # (K,) m
    positions: np.ndarray      # (K, 3) m
    rotations: np.ndarray      # (K, 3, 3) body frames (columns: x, y, tangent)
    moment_h: np.ndarray       # (K, 3) N m, moment of the distal external loads about p(s)
    h0: np.ndarray             # (3,) N m, the shooting unknown (warm start for the next solve)
    residual: float            # N m, |H(L) - M_tip| at the solution
    tolerance: float           # N m, the tolerance it met
    iterations: int
    segment_end_nodes: np.ndarray

    @property
    def tips(self) -> np.ndarray:
        """(n_segments, 3) m, backbone point at each segment's end disk."""
        return self.positions[self.segment_end_nodes]

    @property
    def length(self) -> float:
        """Polyline length of the backbone [m] (chords of the nodes)."""
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())


class StaticModel:
    """Solves the robot's statics. `tau_sub` (m, n_sub) [N] is each tendon's tension in each subsegment.

    Subsegment k spans disk k (k = 0 is the base) to disk k + 1; entries past a tendon's termination
    are ignored. Friction lives outside (tdcr.physics.friction) and only shapes `tau_sub`.
    """

    def __init__(self, robot: RobotDescription, *, steps_per_piece: int = STEPS_PER_PIECE,
                 max_iter: int = MAX_ITER) -> None:
        self.robot = robot
        self.grid: RodGrid = build_grid(robot, steps_per_piece=steps_per_piece)
        self.max_iter = int(max_iter)
        g = self.grid
        k = len(g.s)
        self._pos = np.zeros((k, 3))
        self._rot = np.zeros((k, 3, 3))
        self._hm = np.zeros((k, 3))
        self._r = np.hypot(g.rx, g.ry)
        self._jac = np.eye(3)            # shooting Jacobian, reused across solves (warm start)
        self._jac_valid = False
        self.last_status = cosserat.STATUS_OK

    @property
    def n_sub(self) -> int:
        return self.grid.n_sub

    def uniform_tensions(self, tensions: np.ndarray) -> np.ndarray:
        """(m,) tensions -> (m, n_sub) tau_sub without friction (same tension everywhere)."""
        t = np.asarray(tensions, dtype=float)
        return np.repeat(t[:, None], self.n_sub, axis=1)

    def _tau_steps(self, tau_sub: np.ndarray) -> np.ndarray:
        g = self.grid
        return np.ascontiguousarray(tau_sub[:, g.step_sub].T * g.crossing)

    def _tolerance(self, tau_sub: np.ndarray, ftip: np.ndarray, mtip: np.ndarray) -> float:
        g = self.grid
        scale = (float(np.max(tau_sub, axis=1) @ self._r) + float(np.linalg.norm(ftip)) * g.length
                 + g.total_mass * float(np.linalg.norm(g.gravity)) * g.length + float(np.linalg.norm(mtip)))
        return ATOL + RTOL * scale

    def solve(self, tau_sub: np.ndarray, *, payload_kg: float = 0.0, tip_force: np.ndarray | None = None,
              tip_moment: np.ndarray | None = None, guess: np.ndarray | None = None) -> Shape:
        """Equilibrium for the tensions and tip loads; raises PhysicsError if it cannot be found.

        `guess` is the previous Shape.h0 (warm start). If a direct Newton solve fails, the load is
        applied again in 2, 4, 8, 16 steps from zero (continuation) before giving up.
        """
        tau_sub = np.asarray(tau_sub, dtype=float)
        if tau_sub.shape != (len(self.grid.rx), self.n_sub):
            raise PhysicsError(f"tau_sub must have shape {(len(self.grid.rx), self.n_sub)}, got {tau_sub.shape}")
        if not np.isfinite(tau_sub).all() or (tau_sub < 0).any():
            raise PhysicsError("tendon tensions must be finite and non-negative (a tendon cannot push)")
        if payload_kg < 0 or not np.isfinite(payload_kg):
            raise PhysicsError(f"payload must be a finite mass >= 0 kg, got {payload_kg}")
        ftip = np.zeros(3) if tip_force is None else np.asarray(tip_force, dtype=float).reshape(3)
        ftip = ftip + payload_kg * self.grid.gravity
        mtip = np.zeros(3) if tip_moment is None else np.asarray(tip_moment, dtype=float).reshape(3)
        tol = self._tolerance(tau_sub, ftip, mtip)
        h0 = np.zeros(3) if guess is None else np.asarray(guess, dtype=float).copy()
        out = self._shoot(h0, tau_sub, ftip, mtip, tol)
        if out is None:
            out = self._continuation(tau_sub, ftip, mtip, tol)
        return out

    def _shoot(self, h0, tau_sub, ftip, mtip, tol) -> Shape | None:
        g = self.grid
        fd = 1e-6 * max((tol - ATOL) / RTOL, 1e-4)     # finite-difference step ~1e-6 of the load scale
        x, res, it, status, jac_ok = cosserat.shoot(
            h0, mtip, tol, self.max_iter, fd, g.hs, g.ei3, g.gj3, g.w3, g.gravity, ftip,
            self._tau_steps(tau_sub), g.rx, g.ry, self._pos, self._rot, self._hm, self._jac, self._jac_valid)
        self._jac_valid = bool(jac_ok) and np.isfinite(self._jac).all()
        self.last_status = int(status)
        if status != cosserat.STATUS_OK:
            return None
        return Shape(s=g.s, positions=self._pos.copy(), rotations=self._rot.copy(), moment_h=self._hm.copy(),
                     h0=x, residual=float(res), tolerance=tol, iterations=int(it),
                     segment_end_nodes=g.segment_end_nodes)

    def _continuation(self, tau_sub, ftip, mtip, tol) -> Shape:
        for n in CONTINUATION_STEPS:
            h0 = np.zeros(3)
            shape = None
            for k in range(1, n + 1):
                a = k / n
                shape = self._shoot(h0, a * tau_sub, a * ftip, a * mtip,
                                    tol if k == n else self._tolerance(a * tau_sub, a * ftip, a * mtip))
                if shape is None:
                    break
                h0 = shape.h0
            if shape is not None:
                return shape
        reason = _STATUS.get(self.last_status, f"failed (status {self.last_status})")
        raise PhysicsError(
            f"the rod statics {reason}, also with load continuation in up to {CONTINUATION_STEPS[-1]} "
            f"steps (max tension {float(tau_sub.max()):.3g} N, tip force {np.round(ftip, 4).tolist()} N). "
            "Check the tensions and tip load are within the robot's range, or that the description "
            "(modulus, diameters, pitch radius) is physical.")
