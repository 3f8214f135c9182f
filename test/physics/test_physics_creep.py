"""Viscoelastic creep of the backbone (Prony series): the held-load drift follows the configured time
constant, the robot recovers after release, and the time stepping is exact for a frozen load."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tdcr.description import PronyTerm, load_robot, parse_robot
from tdcr.errors import PhysicsError
from tdcr.physics.creep import Creep
from tdcr.physics.twin import DigitalTwin

F, TAU = 0.25, 4.0                     # one Prony term: 25 % of E0 relaxes with tau = 4 s
TAU_R = TAU / (1.0 - F)                # SLS creep (retardation) time under a held moment: 5.33 s


def _robot(prony=((F, TAU),), youngs=None, gravity=False, mu=0.0):
    data = load_robot().model_dump(exclude={"source"})
    data["material"]["prony"] = [{"fraction": f, "tau": t} for f, t in prony]
    if youngs is not None:
        data["material"]["youngs_modulus"] = youngs
        data["material"]["prony"] = []
    if not gravity:
        data["gravity"] = [0.0, 0.0, 0.0]
    data["tendons"]["friction_coefficient"] = mu
    return parse_robot(data)


def _bend(state) -> float:
    return float(np.linalg.norm(state.distal_tip[:2]))


TENSIONS = np.array([0.6, 0.0, 0.0, 0.0, 0.0, 0.0])    # a small proximal bend: the moment barely changes


def test_retardation_time_of_one_term_is_the_sls_value():
    creep = Creep([PronyTerm(fraction=F, tau=TAU)], 10)
    assert creep.retardation_times == pytest.approx([TAU_R])


def test_held_tension_creeps_with_the_configured_time_constant_and_recovers():
    robot = _robot()
    # The elastic references: the instantaneous (E0) and the long-term (E0 (1 - f)) robot.
    e0 = robot.material.youngs_modulus
    start = _bend(DigitalTwin(_robot(youngs=e0), friction=False).update(TENSIONS))
    end = _bend(DigitalTwin(_robot(youngs=e0 * (1 - F)), friction=False).update(TENSIONS))
    assert end > start * 1.2                                   # 25 % softer: a clearly larger bend
    twin = DigitalTwin(robot, friction=False)
    assert twin.time_dependent
    rate = 20.0
    t = 0.0
    first = _bend(twin.update(TENSIONS, t=t))
    assert first == pytest.approx(start, rel=1e-6)             # no time yet: the instantaneous shape
    bends = []
    while t < 6 * TAU_R:
        t += 1.0 / rate
        bends.append((t, _bend(twin.update(TENSIONS, t=t))))
    times, b = np.array(bends).T
    assert b[-1] == pytest.approx(end, rel=0.01)               # after 6 time constants: long-term
    progress = (b - start) / (end - start)
    # Exponential with the retardation time: 1 - exp(-t / tau_r) within 2 % of the full drift.
    np.testing.assert_allclose(progress, 1 - np.exp(-times / TAU_R), atol=0.02)
    at_tau = progress[np.searchsorted(times, TAU_R)]
    assert at_tau == pytest.approx(1 - math.exp(-1), abs=0.02)
    # Release: the elastic part springs back at once, the viscous rest recovers with the same time.
    t_rel = t
    zero = np.zeros(6)
    released = _bend(twin.update(zero, t=t_rel))
    # m = 0 right after release: u = f u_v, and u_v had crept to the long-term curvature
    assert released == pytest.approx(F * end, rel=0.03)
    later = []
    while t < t_rel + 3 * TAU_R:
        t += 1.0 / rate
        later.append((t - t_rel, _bend(twin.update(zero, t=t))))
    dt, rb = np.array(later).T
    np.testing.assert_allclose(rb / released, np.exp(-dt / TAU_R), atol=0.02)
    assert rb[-1] < 0.06 * released                            # recovered


def test_one_long_step_equals_many_short_ones():
    robot = _robot(prony=((0.12, 2.0), (0.10, 30.0), (0.08, 300.0)))
    a, b = DigitalTwin(robot, friction=False), DigitalTwin(robot, friction=False)
    a.update(TENSIONS, t=0.0)
    b.update(TENSIONS, t=0.0)
    for k in range(1, 601):
        a.update(TENSIONS, t=k * 0.05)
    fine = _bend(a.update(TENSIONS, t=30.0))
    coarse = _bend(b.update(TENSIONS, t=30.0))
    start = _bend(DigitalTwin(robot, friction=False).update(TENSIONS))
    # The moment changes a little with the shape between solves; within 3 % of the drift.
    assert abs(fine - coarse) < 0.03 * (fine - start)


def test_default_time_step_is_one_mocap_frame():
    robot = _robot()
    a, b = DigitalTwin(robot, friction=False), DigitalTwin(robot, friction=False)
    for k in range(50):
        sa = a.update(TENSIONS)
        sb = b.update(TENSIONS, t=k / robot.mocap.rate)
    assert sa.time == pytest.approx(49 / robot.mocap.rate)
    np.testing.assert_allclose(sa.distal_tip, sb.distal_tip, atol=1e-12)


def test_elastic_twin_ignores_time_and_rest_recovers_creep():
    elastic = DigitalTwin(load_robot())
    assert not elastic.time_dependent
    x = elastic.update(TENSIONS, t=0.0).distal_tip
    np.testing.assert_allclose(elastic.update(TENSIONS, t=1000.0).distal_tip, x, atol=1e-12)
    robot = _robot()
    twin = DigitalTwin(robot, friction=False)
    twin.update(TENSIONS, t=0.0)
    crept = _bend(twin.update(TENSIONS, t=30.0))
    twin.reset(creep=False)
    held = _bend(twin.update(TENSIONS, t=0.0))
    assert held == pytest.approx(crept, rel=0.02)              # reset(creep=False) keeps the creep
    twin.reset(creep=False)
    twin.rest(10 * TAU_R)
    rested = _bend(twin.update(TENSIONS, t=0.0))
    fresh = _bend(DigitalTwin(robot, friction=False).update(TENSIONS))
    assert rested == pytest.approx(fresh, rel=1e-3)
    with pytest.raises(PhysicsError):
        twin.rest(-1.0)
    with pytest.raises(PhysicsError):
        twin.update(TENSIONS, t=float("nan"))


def test_a_failed_solve_does_not_advance_the_creep():
    robot = _robot()
    twin = DigitalTwin(robot, friction=False)
    twin.update(TENSIONS, t=0.0)
    before = twin.creep.v.copy()
    with pytest.raises(PhysicsError):
        twin.update(np.full(6, 1e4), t=5.0)                    # far beyond the robot's range
    np.testing.assert_array_equal(twin.creep.v, before)


def test_step_curvatures_are_the_log_map_of_the_relative_rotation():
    """The creep state's input per step: axis * angle of R_k^T R_{k+1} over h, checked against scipy's
    rotation vector (an independent log map), up to bends of ~170 degrees per step."""
    from scipy.spatial.transform import Rotation

    from tdcr.physics.creep import step_curvatures

    rng = np.random.default_rng(3)
    for spread in (1e-7, 0.05, 1.0):
        rv = np.cumsum(rng.normal(0.0, spread, (31, 3)), axis=0)
        rot = Rotation.from_rotvec(rv).as_matrix()
        hs = rng.uniform(0.002, 0.01, 30)
        want = np.stack([Rotation.from_matrix(rot[k].T @ rot[k + 1]).as_rotvec()[:2] / hs[k] for k in range(30)])
        np.testing.assert_allclose(step_curvatures(rot, hs), want, rtol=1e-9, atol=1e-9)
    straight = np.repeat(np.eye(3)[None], 5, axis=0)
    assert np.array_equal(step_curvatures(straight, np.full(4, 0.01)), np.zeros((4, 2)))
