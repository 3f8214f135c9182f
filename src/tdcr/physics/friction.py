"""Capstan friction of the tendons in the disk holes, with the stick/pull/release state that makes hysteresis.

A tendon runs straight between holes, so at hole k it turns by the wrap angle theta_k between the
chords before and after the disk. Coulomb friction over that wrap bounds the tension ratio across
the hole by the capstan law, tau_after / tau_before in [exp(-mu theta_k), exp(+mu theta_k)]
(Euler-Eytelwein; for TDCRs e.g. Kato et al. 2016, Rucker & Webster 2011 Sec. VII). Each tendon
piece keeps its tension while the ratio stays inside the bounds (it sticks) and is dragged to the
bound otherwise: walking from the actuator towards the knot,

    tau_k <- clip(tau_k(previous), tau_{k-1} exp(-mu theta_k), tau_{k-1} exp(+mu theta_k)),

with tau_{-1} the actuator-side tension (what the load cell measures). When the tendon is pulled the
lower bound binds (less tension reaches the knot); when it is released the upper bound binds (the knot
keeps more): a pull-and-release cycle traces a hysteresis loop. mu = 0 gives tau_k = tau_{-1}.

The twin evaluates this law inside the compiled equilibrium loop (cosserat.equilibrium), because
the wrap angles depend on the shape; `TendonFriction.propose` is the same law in NumPy, the reference
the tests hold the kernel to.

Stick-slip (tendons.static_friction_coefficient mu_s > mu): a sticking piece holds its tension while
the ratio stays inside exp(+-mu_s theta) (static friction) and, once beyond, slips to the KINETIC
bound exp(+-mu theta): the knot tension then lags and jumps, as measured on tendon-sheath and TDCR
drives (breakaway friction above sliding friction). Which pieces slip is decided with the wraps of the
shape before the step (the kernel decides on its first chord pass, so the fixed point stays smooth).
"""

from __future__ import annotations

import math

import numpy as np

PULL = 1
STICK = 0
RELEASE = -1


def wrap_angles(positions: np.ndarray, rotations: np.ndarray, disk_nodes: np.ndarray,
                rx: np.ndarray, ry: np.ndarray) -> np.ndarray:
    """(m, n_sub) rad: wrap angle of each tendon at each hole it passes, from the disk poses.

    Entry k is the hole of disk k (k = 0: the base disk, where the tendon arrives along the base
    axis from the actuator) through which the tendon enters subsegment k.
    """
    p = positions[disk_nodes]                                   # (n_sub + 1, 3)
    rot = rotations[disk_nodes]                                 # (n_sub + 1, 3, 3)
    offs = np.stack([rx, ry, np.zeros_like(rx)], axis=1)        # (m, 3) body-frame hole offsets
    holes = p[None, :, :] + np.einsum("kij,mj->mki", rot, offs)  # (m, n_sub + 1, 3)
    chords = np.diff(holes, axis=1)                             # (m, n_sub, 3)
    chords /= np.linalg.norm(chords, axis=2, keepdims=True)
    before = np.empty_like(chords)
    before[:, 0] = rot[0][:, 2]                                 # below the base: along the base axis
    before[:, 1:] = chords[:, :-1]
    cos = np.clip(np.sum(before * chords, axis=2), -1.0, 1.0)
    return np.arccos(cos)


class TendonFriction:
    """Per-tendon, per-subsegment tension state under capstan friction (`mu` from the description)."""

    def __init__(self, n_tendons: int, n_sub: int, mu: float, term_sub: np.ndarray) -> None:
        self.mu = float(mu)
        self.n_sub = int(n_sub)
        self.term_sub = np.asarray(term_sub, dtype=int)
        self.tau: np.ndarray | None = None          # (m, n_sub) N, committed state
        self.state = np.zeros(n_tendons, dtype=int)  # PULL / STICK / RELEASE at the first binding hole
        self._mask = np.arange(n_sub)[None, :] < self.term_sub[:, None]

    def reset(self) -> None:
        """Forget the history: the next update starts from a relaxed (friction-free) distribution."""
        self.tau = None
        self.state[:] = STICK

    def propose(self, tensions: np.ndarray, wraps: np.ndarray, *, mu_static: float | None = None,
                decide_wraps: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Tension distribution (m, n_sub) for actuator tensions (m,) given wrap angles; not committed.

        With `mu_static` > mu, stick-slip: the slip decision uses `decide_wraps` (default `wraps`)."""
        t = np.asarray(tensions, dtype=float)
        m = len(t)
        if self.mu == 0.0 or self.tau is None:
            # No history (first sample): the relaxed state, tension equal along the tendon.
            return np.repeat(t[:, None], self.n_sub, axis=1) * self._mask, np.zeros(m, dtype=int)
        mu_s = self.mu if mu_static is None else float(mu_static)
        slip = None
        if mu_s > self.mu:
            # The decisions come from a first walk with the wraps before the step (as the kernel's first pass).
            slip = self._slip_decisions(t, wraps if decide_wraps is None else decide_wraps, mu_s)
        lo = np.exp(-self.mu * wraps)
        hi = np.exp(self.mu * wraps)
        out = np.zeros_like(self.tau)
        state = np.zeros(m, dtype=int)
        prev = t.copy()
        for k in range(self.n_sub):
            if slip is not None:
                cur = np.where(slip[:, k] > 0, prev * hi[:, k], np.where(slip[:, k] < 0, prev * lo[:, k], self.tau[:, k]))
            else:
                cur = np.clip(self.tau[:, k], prev * lo[:, k], prev * hi[:, k])
            if k == 0:
                state = np.where(cur < self.tau[:, 0] - 1e-12, RELEASE,
                                 np.where(cur > self.tau[:, 0] + 1e-12, PULL, STICK))
            out[:, k] = cur
            prev = cur
        return out * self._mask, state

    def _slip_decisions(self, t: np.ndarray, wraps: np.ndarray, mu_s: float) -> np.ndarray:
        """(m, n_sub) +1 slip to the upper kinetic bound, -1 to the lower, 0 stick (static friction)."""
        slip = np.zeros(self.tau.shape, dtype=int)
        prev = t.copy()
        for k in range(self.n_sub):
            up = self.tau[:, k] > prev * np.exp(mu_s * wraps[:, k])
            down = self.tau[:, k] < prev * np.exp(-mu_s * wraps[:, k])
            slip[:, k] = np.where(up, 1, np.where(down, -1, 0))
            cur = np.where(up, prev * np.exp(self.mu * wraps[:, k]),
                           np.where(down, prev * np.exp(-self.mu * wraps[:, k]), self.tau[:, k]))
            prev = cur
        return slip

    def classify(self, tau: np.ndarray) -> np.ndarray:
        """PULL / STICK / RELEASE per tendon, from how the first piece's tension moved."""
        if self.tau is None:
            return np.zeros(len(tau), dtype=int)
        d = np.asarray(tau)[:, 0] - self.tau[:, 0]
        # PULL = 1, RELEASE = -1, STICK = 0: one subtraction of two masks instead of nested where
        return (d > 1e-9).astype(int) - (d < -1e-9)

    def commit(self, tau: np.ndarray, state: np.ndarray) -> None:
        self.tau = np.array(tau, dtype=float)
        self.state = np.array(state, dtype=int)


class ActuationFriction:
    """Capstan friction over the actuation module's guides, between the load cell and the base disk.

    The same law as in the holes, on a fixed wrap `theta` (tendons.actuation_wrap_deg: the routing
    over pulleys and the base-plate hole does not move with the robot): the tension entering the base
    disk sticks while its ratio to the load cell's stays inside exp(+-mu_s theta), and once it breaks
    loose it slips to exp(+-mu theta). The load cell measures the tension before this stage, so the
    robot feels less than is measured while the tendon is pulled and more while it is released.
    """

    def __init__(self, n_tendons: int, mu: float, mu_static: float, wrap: float) -> None:
        self.mu = float(mu)
        self.mu_static = max(float(mu_static), self.mu)
        self.wrap = float(wrap)
        self.n_tendons = int(n_tendons)
        self.tau: np.ndarray | None = None        # (m,) N committed tension entering the base disk

    @property
    def active(self) -> bool:
        return self.mu > 0.0 and self.wrap > 0.0

    def reset(self) -> None:
        self.tau = None

    def propose(self, tensions: np.ndarray) -> np.ndarray:
        """(m,) N entering the base disk for load-cell tensions (m,); not committed."""
        t = np.asarray(tensions, dtype=float)
        if not self.active or self.tau is None:
            return t.copy()             # no history: relaxed, the routing carries the measured tension
        # math.exp on the scalar coefficients: four numpy exps a sample were a third of this call's time
        hi_s = t * math.exp(self.mu_static * self.wrap)
        lo_s = t * math.exp(-self.mu_static * self.wrap)
        return np.where(self.tau > hi_s, t * math.exp(self.mu * self.wrap),
                        np.where(self.tau < lo_s, t * math.exp(-self.mu * self.wrap), self.tau))

    def commit(self, tau: np.ndarray) -> None:
        self.tau = np.array(tau, dtype=float)
