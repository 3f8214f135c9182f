"""Viscoelastic bending of the printed TPU backbone: a Prony-series (generalised standard linear solid)
moment-curvature law with its internal state, advanced in time between quasi-static solves.

Relaxation modulus E(t) = E0 (1 - sum_j f_j (1 - exp(-t / tau_j))) (material.prony: f_j, tau_j). In
internal-variable form (Simo & Hughes 1998, Ch. 10; the standard linear solid for one term) each term
has a viscous curvature u_vj relaxing towards the curvature u,

    m = EI0 (u - sum_j f_j u_vj),        du_vj/dt = (u - u_vj) / tau_j,

so the rod kernels take u = m / EI0 + uv with uv = sum_j f_j u_vj per integration step (body-frame
bending components). Under a held moment the curvature creeps from m / EI0 to m / (EI0 (1 - sum f))
(the long-term modulus); for one term with the retardation time tau / (1 - f); after release it
recovers with the same time. Between two solves the moment is taken as frozen, and the linear ODE of
the u_vj is then integrated exactly (matrix exponential), so a long step (a pause between trials, a
slow host) is as accurate as many short ones.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tdcr.description import PronyTerm
from tdcr.errors import PhysicsError
from tdcr.physics import cosserat


def step_curvatures(rotations: np.ndarray, hs: np.ndarray) -> np.ndarray:
    """(n, 2) 1/m: mean bending curvature (body x, y) of each step, from the node frames (K, 3, 3):
    the log map of R_k^T R_{k+1} over the step length (a compiled kernel, tdcr.physics.cosserat)."""
    return cosserat.step_curvatures(np.ascontiguousarray(rotations, dtype=float), np.asarray(hs, dtype=float))


class Creep:
    """Internal state of the Prony series over the rod's integration steps (n steps)."""

    def __init__(self, prony: Sequence[PronyTerm], n_steps: int) -> None:
        self.fractions = np.array([t.fraction for t in prony], dtype=float)
        self.taus = np.array([t.tau for t in prony], dtype=float)
        if self.fractions.sum() >= 1.0:
            raise PhysicsError("Prony fractions must sum below 1")
        self.n_steps = int(n_steps)
        self.v = np.zeros((len(self.fractions), self.n_steps, 2))      # u_vj per term, step, axis
        j = len(self.fractions)
        if j:
            # dv/dt = A v + b e with A = D (1 f^T - I), D = diag(1 / tau): constant, diagonalised once.
            d = np.diag(1.0 / self.taus)
            self._a = d @ (np.outer(np.ones(j), self.fractions) - np.eye(j))
            lam, vec = np.linalg.eig(self._a)
            if np.iscomplexobj(lam) and np.abs(lam.imag).max() > 1e-12:
                raise PhysicsError("Prony series: the creep matrix has complex modes")
            self._lam, self._vec = lam.real, vec.real
            self._vinv = np.linalg.inv(self._vec)

    @property
    def active(self) -> bool:
        return len(self.fractions) > 0

    @property
    def retardation_times(self) -> np.ndarray:
        """s: time constants of creep under a held moment (eigen-times of the internal ODE)."""
        return -1.0 / self._lam if self.active else np.zeros(0)

    def reset(self) -> None:
        self.v[:] = 0.0

    def viscous(self) -> np.ndarray:
        """(n, 2) 1/m, sum_j f_j u_vj: what the rod kernels add to m / EI0."""
        if not self.active:
            return np.zeros((self.n_steps, 2))
        return (self.fractions @ self.v.reshape(len(self.fractions), -1)).reshape(self.n_steps, 2)

    def transition(self, dt: float) -> np.ndarray:
        """(J, J) state transition exp(A dt)."""
        return (self._vec * np.exp(self._lam * dt)) @ self._vinv

    def advance(self, curvature: np.ndarray, dt: float) -> None:
        """Advance the state by dt [s] with the moment frozen at the one that gives `curvature` (n, 2) now."""
        if not self.active or dt <= 0.0:
            return
        if not np.isfinite(dt):
            raise PhysicsError(f"creep time step must be finite, got {dt}")
        elastic = curvature - self.viscous()                            # m / EI0
        u_inf = elastic / (1.0 - self.fractions.sum())                  # fixed point of every u_vj
        phi = self.transition(dt)
        j = len(self.fractions)
        self.v = u_inf[None] + (phi @ (self.v - u_inf[None]).reshape(j, -1)).reshape(self.v.shape)

    def relax(self, dt: float) -> None:
        """Advance by dt [s] with no load on the robot (m = 0): the curvature recovers towards straight."""
        if self.active and dt > 0.0:
            self.v = np.einsum("ij,jnc->inc", self.transition(dt), self.v)
