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
"""

from __future__ import annotations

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

    def propose(self, tensions: np.ndarray, wraps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tension distribution (m, n_sub) for actuator tensions (m,) given wrap angles; not committed."""
        t = np.asarray(tensions, dtype=float)
        m = len(t)
        if self.mu == 0.0 or self.tau is None:
            # No history (first sample): the relaxed state, tension equal along the tendon.
            return np.repeat(t[:, None], self.n_sub, axis=1) * self._mask, np.zeros(m, dtype=int)
        lo = np.exp(-self.mu * wraps)
        hi = np.exp(self.mu * wraps)
        out = np.zeros_like(self.tau)
        state = np.zeros(m, dtype=int)
        prev = t.copy()
        for k in range(self.n_sub):
            cur = np.clip(self.tau[:, k], prev * lo[:, k], prev * hi[:, k])
            if k == 0:
                state = np.where(cur < self.tau[:, 0] - 1e-12, RELEASE,
                                 np.where(cur > self.tau[:, 0] + 1e-12, PULL, STICK))
            out[:, k] = cur
            prev = cur
        return out * self._mask, state

    def classify(self, tau: np.ndarray) -> np.ndarray:
        """PULL / STICK / RELEASE per tendon, from how the first piece's tension moved."""
        if self.tau is None:
            return np.zeros(len(tau), dtype=int)
        d = np.asarray(tau)[:, 0] - self.tau[:, 0]
        return np.where(d > 1e-9, PULL, np.where(d < -1e-9, RELEASE, STICK)).astype(int)

    def commit(self, tau: np.ndarray, state: np.ndarray) -> None:
        self.tau = np.array(tau, dtype=float)
        self.state = np.array(state, dtype=int)
