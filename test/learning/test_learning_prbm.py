"""The PRBM baseline: mechanics sanity checks and a calibration that recovers known parameters."""

from __future__ import annotations

import numpy as np
import pytest

from tdcr.description import load_robot
from tdcr.errors import ModelError
from tdcr.learning.prbm import PRBM, PRBMParams, calibrate


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def test_relaxed_robot_hangs_straight(robot):
    model = PRBM(robot)
    tips = model.predict(np.array([[0.0] * 6, [1.0] * 6]), payload_kg=np.array([0.0, 0.05]))
    Lp, L = robot.segments[0].length, robot.total_length
    for t in tips:   # equal tensions and gravity along the backbone: no bending
        assert np.allclose(t[0], [0, 0, Lp], atol=1e-6) and np.allclose(t[1], [0, 0, L], atol=1e-6)


def test_pulling_a_tendon_bends_towards_it(robot):
    model = PRBM(robot)
    names = robot.tendon_names
    for i, route in enumerate(robot.tendons.routing):
        t = np.full((1, 6), 0.3)
        t[0, i] = 3.0
        tip = model.predict(t)[0, route.segment]
        direction = np.arctan2(tip[1], tip[0])
        assert abs(np.angle(np.exp(1j * (direction - route.angle)))) < np.radians(5), names[i]
        # inextensible: the tip stays within its arc length of the base
        assert np.linalg.norm(tip) <= sum(robot.segment_lengths[: route.segment + 1]) + 1e-9


def test_stiffer_backbone_bends_less(robot):
    # Small bends (1 N on p1): deflection ~ 1 / stiffness, so 4x the modulus gives ~1/4 the deflection.
    t = np.array([[1.0, 0.3, 0.3, 0.3, 0.3, 0.3]])
    soft = PRBM(robot, PRBMParams(4e7, 1.3e7, 3e-3, 1e-3)).predict(t)[0, 1]
    stiff = PRBM(robot, PRBMParams(1.6e8, 5.3e7, 3e-3, 1e-3)).predict(t)[0, 1]
    assert 2.0 < np.hypot(*soft[:2]) / np.hypot(*stiff[:2]) < 4.5


def test_rejects_bad_shape(robot):
    with pytest.raises(ModelError):
        PRBM(robot).predict(np.ones((2, 4)))


def test_calibration_recovers_a_known_robot(robot):
    # Tips of a PRBM with known parameters; differential evolution inside bounds around them must fit
    # them far better than a corner of those bounds does (E, G, r are degenerate: check the fit).
    truth = PRBMParams(3e7, 1e7, 3.2e-3, 2e-3)
    rng = np.random.default_rng(0)
    tensions = rng.uniform(0.2, 2.0, (4, 6))
    tips = PRBM(robot, truth).predict(tensions)
    bounds = {"E": (1.5e7, 6e7), "G": (5e6, 2e7), "r": (3.0e-3, 3.4e-3), "m": (0.0, 0.004)}
    model, info = calibrate(robot, tensions, tips, seed=0, maxiter=8, popsize=4, bounds=bounds, progress=False)
    start = np.linalg.norm(PRBM(robot, PRBMParams(6e7, 2e7, 3.4e-3, 0.0)).predict(tensions) - tips, axis=-1).mean()
    fit = np.linalg.norm(model.predict(tensions) - tips, axis=-1).mean()
    assert info["samples"] == 4 and info["evaluations"] > 0
    assert fit < 0.3 * start and fit < 2e-3
