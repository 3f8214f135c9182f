"""The geometric loss, eq. (4)-(7), and the adaptive weights of Algorithm 1."""

from __future__ import annotations

import math

import numpy as np
import torch

from tdcr.description import load_robot
from tdcr.learning.data import Normaliser
from tdcr.learning.loss import GeometricLoss, PenaltySchedule


def _loss(schedule=None):
    # Identity normalisation: network outputs are metres, the penalty divisor is 1.
    norm = Normaliser(np.zeros(6), np.ones(6), np.zeros(6), np.ones(6))
    return GeometricLoss(load_robot(), norm, schedule)


def _pred(u1, u2):
    return torch.tensor([list(u1) + list(u2)], dtype=torch.float32)


def test_lengths_from_description():
    robot = load_robot()
    loss = _loss()
    assert (loss.L_p, loss.L_d) == (robot.segments[0].length, robot.segments[1].length)


def test_feasible_shapes_cost_nothing():
    loss = _loss()
    p = _pred((0.01, 0.0, 0.13), (0.03, 0.0, 0.26))
    assert all(float(x) == 0.0 for x in loss.penalties(p))
    total, mse = loss(p, p.clone())
    assert float(total) == 0.0 and float(mse) == 0.0


def test_each_penalty_measures_its_violation():
    loss = _loss()
    Lp, Ld = loss.L_p, loss.L_d
    # Proximal tip 10 mm beyond L_p (eq. 7); distal tip straight above it at L_d + 5 mm (eq. 5) and
    # thereby (Lp + 10) + (Ld + 5) from the base, 15 mm beyond L_p + L_d (eq. 6).
    p = _pred((0, 0, Lp + 0.010), (0, 0, Lp + Ld + 0.015))
    p1, p2, p3 = (float(x) for x in loss.penalties(p))
    assert math.isclose(p1, 0.005 ** 2, rel_tol=1e-4)
    assert math.isclose(p2, 0.015 ** 2, rel_tol=1e-4)
    assert math.isclose(p3, 0.010 ** 2, rel_tol=1e-4)
    total, mse = loss(p, p.clone())
    assert math.isclose(float(total), p1 + p2 + p3, rel_tol=1e-4)


def test_penalty_gradient_pulls_back_inside():
    loss = _loss()
    p = _pred((0, 0, loss.L_p + 0.01), (0, 0, 0.2)).requires_grad_(True)
    total, _ = loss(p, p.detach().clone())
    total.backward()
    assert p.grad[0, 2] > 0   # descending the gradient shortens the proximal tip distance


def test_algorithm1_decay_and_increase():
    s = PenaltySchedule(w=(1.0, 2.0, 3.0), decay=0.1, increase=1.5, threshold=0.5, w_max=1e9)
    loss = _loss(s)
    w = loss.update_weights(1, mse=0.1)          # below tau: decay only
    assert np.allclose(w, np.array([1, 2, 3]) * math.exp(-0.1))
    w = loss.update_weights(2, mse=0.9)          # above tau: decay (compounding) and alpha
    assert np.allclose(w, np.array([1, 2, 3]) * math.exp(-0.1) * math.exp(-0.2) * 1.5)


def test_weights_capped():
    loss = _loss(PenaltySchedule(decay=0.0, increase=10.0, threshold=0.0, w_max=50.0))
    for e in range(5):
        w = loss.update_weights(e, mse=1.0)
    assert max(w) == 50.0


def test_disabled_is_plain_mse():
    loss = _loss(PenaltySchedule(enabled=False))
    p = _pred((0, 0, 1.0), (0, 0, 2.0))
    t = torch.zeros_like(p)
    total, mse = loss(p, t)
    assert float(total) == float(mse) == float((p ** 2).mean())
