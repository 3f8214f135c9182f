"""Quasi-static shape of the robot for given tendon tensions and tip loads (shooting on the rod kernels)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tdcr.description import RobotDescription
from tdcr.errors import PhysicsError
from tdcr.physics import cosserat
from tdcr.physics.rod import STEPS_PER_PIECE, TENDON_PATHS, RodGrid, build_grid

# Boundary-condition tolerance on |H(L) - M_tip| [N m]: absolute part plus a part relative to the
# load scale (tendon moments, tip force and weight times the length), so a metal rod or a large load
# is held to the same relative accuracy. 1e-10 N m on the TPU robot is < 1e-6 rad/m of curvature.
ATOL = 1e-10
RTOL = 1e-9
MAX_ITER = 30
# Fixed point on the tendon chord directions (they depend on the next disk's pose): stop when no
# chord direction moves by more than CHORD_TOL between passes (1e-7 rad: ~3e-8 m at the tip).
CHORD_TOL = 1e-7
MAX_CHORD_PASSES = 60
ANDERSON_MEMORY = 5

# Load steps tried, from the straight robot, when a warm-started solve fails (continuation).
CONTINUATION_STEPS = (4, 16)

_STATUS = {cosserat.STATUS_MAX_ITER: "did not converge within the Newton iteration limit",
           cosserat.STATUS_INVALID: "left the robot's range (NaN, or a tendon chord turning backwards)",
           cosserat.STATUS_STALLED: "stalled (the line search could not reduce the residual)",
           cosserat.STATUS_CHORDS: f"did not settle the tendon chords within {MAX_CHORD_PASSES} passes"}


@dataclass(frozen=True)
class Shape:
    """One equilibrium: backbone poses at the grid nodes, in tdcr_base."""

    s: np.ndarray              # (K,) m
    positions: np.ndarray      # (K, 3) m
    rotations: np.ndarray      # (K, 3, 3) body frames (columns: x, y, tangent)
    moment_h: np.ndarray       # (K, 3) N m, moment of the distal external loads about p(s)
    h0: np.ndarray             # (3,) N m, the shooting unknown (warm start for the next solve)
    chords: np.ndarray         # (n_sub, m, 3) tendon chord directions, proximal-disk frame
    tau: np.ndarray            # (m, n_sub) N, tension of each tendon in each subsegment
    residual: float            # N m, |H(L) - M_tip| at the solution
    tolerance: float           # N m, the tolerance it met
    iterations: int            # Newton iterations, summed over the chord passes
    chord_passes: int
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
    """Solves the robot's statics for actuator-side tendon tensions, with optional capstan friction.

    Subsegment k spans disk k (k = 0 is the base) to disk k + 1. The buffers of the last solution
    are kept for warm starts; one instance serves one thread.
    """

    def __init__(self, robot: RobotDescription, *, steps_per_piece: int = STEPS_PER_PIECE,
                 max_iter: int = MAX_ITER, max_passes: int = MAX_CHORD_PASSES,
                 tendon_path: str = "chords") -> None:
        if tendon_path not in TENDON_PATHS:
            raise PhysicsError(f"tendon_path must be one of {TENDON_PATHS}, got {tendon_path!r}")
        self.robot = robot
        self.tendon_path = tendon_path
        self._cont = TENDON_PATHS.index(tendon_path)
        self.grid: RodGrid = build_grid(robot, steps_per_piece=steps_per_piece)
        self.max_iter = int(max_iter)
        self.max_passes = int(max_passes)
        g = self.grid
        k = len(g.s)
        self._pos = np.zeros((k, 3))
        self._rot = np.zeros((k, 3, 3))
        self._hm = np.zeros((k, 3))
        self._r = np.hypot(g.rx, g.ry)
        self._mount_rt = robot.base_mount.matrix().T     # tdcr_base -> backbone frame
        self._jac = np.eye(3)            # shooting Jacobian, reused across solves (warm start)
        self._jac_valid = False
        self.last_status = cosserat.STATUS_OK
        self._uv = np.zeros((len(g.hs), 2))      # viscous curvature per step (creep state, twin.py)
        self._uv_set = False                      # _uv holds a creep state (else it is all zero)
        self._mu_s = 0.0

    @property
    def n_sub(self) -> int:
        return self.grid.n_sub

    def to_base(self, points: np.ndarray) -> np.ndarray:
        """Points (..., 3) of a Shape (backbone frame) in tdcr_base, through robot.base_mount."""
        return self.robot.base_mount.apply(points)

    @property
    def n_tendons(self) -> int:
        return len(self.grid.rx)

    def straight_chords(self) -> np.ndarray:
        """Chord directions of the undeformed robot (all along the axis), (n_sub, m, 3)."""
        e = np.zeros((self.n_sub, self.n_tendons, 3))
        e[:, :, 2] = 1.0
        return e

    def _tolerance(self, t_act: np.ndarray, ftip: np.ndarray, mtip: np.ndarray) -> float:
        g = self.grid
        # math.hypot on the 3-vectors: np.linalg.norm's overhead was most of this per-solve call
        scale = (float(t_act @ self._r) + math.hypot(*ftip) * g.length
                 + g.total_mass * math.hypot(*g.gravity) * g.length + math.hypot(*mtip))
        return ATOL + RTOL * scale

    def solve(self, tensions: np.ndarray, *, payload_kg: float = 0.0, tip_force: np.ndarray | None = None,
              tip_moment: np.ndarray | None = None, warm: Shape | None = None, mu: float = 0.0,
              tau_prev: np.ndarray | None = None, mu_static: float | None = None,
              viscous_curvature: np.ndarray | None = None) -> Shape:
        """Equilibrium for actuator-side `tensions` (m,) [N] and tip loads; raises PhysicsError if none.

        With `mu` > 0 the tension drops at each hole by the capstan law, starting from the previous
        distribution `tau_prev` (m, n_sub) (stick/pull/release, see tdcr.physics.friction); without
        history pass None (relaxed: uniform). `warm` (the previous Shape) warm-starts everything; if
        that fails, the load is re-applied from the straight robot in steps (continuation).
        `mu_static` (>= mu; None: mu) adds stick-slip. `viscous_curvature` (n_steps, 2) 1/m is the creep
        state of the Prony-series backbone (None: elastic), see tdcr.physics.creep.
        """
        mu_s = float(mu) if mu_static is None else float(mu_static)
        if not mu_s >= mu:
            raise PhysicsError(f"the static friction coefficient ({mu_s}) must not be below the kinetic one ({mu})")
        self._mu_s = mu_s
        if viscous_curvature is None:
            if self._uv_set:
                self._uv[:] = 0.0
                self._uv_set = False
        else:
            self._uv_set = True
            uv = np.asarray(viscous_curvature, dtype=float)
            if uv.shape != self._uv.shape or not np.isfinite(uv).all():
                raise PhysicsError(f"viscous_curvature must be finite of shape {self._uv.shape}, got {uv.shape}")
            self._uv[:] = uv
        t = np.asarray(tensions, dtype=float)
        if t.shape != (self.n_tendons,):
            raise PhysicsError(f"expected {self.n_tendons} tendon tensions, got shape {t.shape}")
        if not np.isfinite(t).all() or (t < 0).any():
            raise PhysicsError(f"tendon tensions must be finite and >= 0 N (a tendon cannot push), got {t.tolist()}")
        if not np.isfinite(payload_kg) or payload_kg < 0:
            raise PhysicsError(f"payload must be a finite mass >= 0 kg, got {payload_kg}")
        if tip_force is None and tip_moment is None:       # the live case: only the payload's weight
            ftip, mtip = payload_kg * self.grid.gravity, np.zeros(3)
        else:
            ftip = np.zeros(3) if tip_force is None else np.asarray(tip_force, dtype=float).reshape(3)
            mtip = np.zeros(3) if tip_moment is None else np.asarray(tip_moment, dtype=float).reshape(3)
            if not (np.isfinite(ftip).all() and np.isfinite(mtip).all()):
                raise PhysicsError(f"tip force/moment must be finite, got {ftip.tolist()} / {mtip.tolist()}")
            # Loads are given in tdcr_base; the rod is solved in its own (mounted) frame.
            ftip = self._mount_rt @ ftip + payload_kg * self.grid.gravity
            mtip = self._mount_rt @ mtip
        prev = np.repeat(t[:, None], self.n_sub, axis=1) if tau_prev is None else np.asarray(tau_prev, float)
        tol = self._tolerance(t, ftip, mtip)
        if warm is not None:
            shape = self._run(warm.h0, warm.chords, warm.positions, warm.rotations, t, prev, mu, ftip, mtip, tol)
            if shape is not None:
                return shape
        return self._continuation(t, prev, mu, ftip, mtip, tol)

    def _run(self, h0, chords, pos, rot, t, prev, mu, ftip, mtip, tol) -> Shape | None:
        g = self.grid
        chords = np.array(chords, dtype=float)
        self._pos[:] = pos
        self._rot[:] = rot
        tau = np.zeros((self.n_tendons, self.n_sub))
        fd = 1e-6 * max((tol - ATOL) / RTOL, 1e-4)     # finite-difference step ~1e-6 of the load scale
        x, res, it, passes, status, jac_ok = cosserat.equilibrium(
            np.asarray(h0, dtype=float).copy(), chords, t, np.ascontiguousarray(prev), float(mu), self._mu_s, mtip,
            tol, self.max_iter, fd, CHORD_TOL, self.max_passes, ANDERSON_MEMORY, g.hs, g.ei3, g.gj3, g.w3,
            g.gravity, ftip, g.step_sub, g.crossing, g.disk_nodes, g.term_sub, g.rx, g.ry, self._uv, self._cont,
            self._pos, self._rot, self._hm, self._jac, self._jac_valid, tau)
        self._jac_valid = bool(jac_ok) and bool(np.isfinite(self._jac).all())
        self.last_status = int(status)
        if status != cosserat.STATUS_OK:
            return None
        return Shape(s=g.s, positions=self._pos.copy(), rotations=self._rot.copy(), moment_h=self._hm.copy(),
                     h0=x, chords=chords, tau=tau, residual=float(res), tolerance=tol, iterations=int(it),
                     chord_passes=int(passes), segment_end_nodes=g.segment_end_nodes)

    def _straight(self) -> tuple[np.ndarray, np.ndarray]:
        g = self.grid
        pos = np.zeros((len(g.s), 3))
        pos[:, 2] = g.s
        return pos, np.repeat(np.eye(3)[None], len(g.s), axis=0)

    def _continuation(self, t, prev, mu, ftip, mtip, tol) -> Shape:
        pos, rot = self._straight()
        shape = self._run(np.zeros(3), self.straight_chords(), pos, rot, t, prev, mu, ftip, mtip, tol)
        if shape is not None:
            return shape
        for n in CONTINUATION_STEPS:
            shape = None
            h0, chords, (pos, rot) = np.zeros(3), self.straight_chords(), self._straight()
            for k in range(1, n + 1):
                a = k / n
                self._jac_valid = False
                shape = self._run(h0, chords, pos, rot, a * t, a * prev, mu, a * ftip, a * mtip,
                                  tol if k == n else self._tolerance(a * t, a * ftip, a * mtip))
                if shape is None:
                    break
                h0, chords, pos, rot = shape.h0, shape.chords, shape.positions, shape.rotations
            if shape is not None:
                return shape
        reason = _STATUS.get(self.last_status, f"failed (status {self.last_status})")
        raise PhysicsError(
            f"the rod statics {reason}, also with load continuation in up to {CONTINUATION_STEPS[-1]} steps "
            f"(max tension {float(t.max()):.3g} N, tip force {np.round(ftip, 4).tolist()} N). Check that the "
            "tensions and tip load are within the robot's range and the description (modulus, diameters, "
            "pitch radius) is physical.")
