"""The digital twin: warm starts, friction hysteresis against the NumPy reference law, payloads, bad input."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from tdcr.description import load_robot, parse_robot
from tdcr.errors import PhysicsError
from tdcr.physics.friction import PULL, RELEASE, TendonFriction, wrap_angles
from tdcr.physics.statics import StaticModel
from tdcr.physics.twin import DigitalTwin
from tdcr.trials import TrialSpec, tension_schedule


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def _trial(robot, shape="C", peak=3.5, samples=96, steps=3, direction=40.0):
    spec = TrialSpec(id="t", shape=shape, direction_deg=direction, peak_tension=peak, distal_ratio=0.8,
                     samples=samples, steps=steps)
    return tension_schedule(robot, spec)


def _run(twin, schedule):
    return np.array([np.r_[(s := twin.update(row)).proximal_tip, s.distal_tip] for row in schedule])


def test_twin_without_friction_equals_cold_solve(robot):
    twin = DigitalTwin(robot, friction=False)
    sched = _trial(robot)
    tips = _run(twin, sched)
    model = StaticModel(robot)
    for k in (10, 50, len(sched) - 1):
        cold = model.solve(sched[k]).tips
        np.testing.assert_allclose(tips[k].reshape(2, 3), cold, atol=1e-7)
    assert twin.state.residual <= 1e-9


def _up_down_pairs(sched):
    """Index pairs (rising, falling) of samples with the same tensions on both sides of the peak."""
    top = int(np.argmax(sched.sum(axis=1)))
    pairs = []
    for i in range(top):
        j = top + np.flatnonzero(np.all(np.abs(sched[top:] - sched[i]) < 1e-9, axis=1))
        if len(j) and sched[i].sum() > sched[0].sum() + 0.5:
            pairs.append((i, int(j[0])))
    return pairs


def test_friction_makes_pull_release_hysteresis(robot):
    sched = _trial(robot)
    pairs = _up_down_pairs(sched)
    assert pairs, "the staircase revisits its levels on the way down"
    with_f = _run(DigitalTwin(robot, friction=True), sched)
    without = _run(DigitalTwin(robot, friction=False), sched)
    gap_f = max(np.linalg.norm(with_f[i, 3:] - with_f[j, 3:]) for i, j in pairs)
    gap_0 = max(np.linalg.norm(without[i, 3:] - without[j, 3:]) for i, j in pairs)
    assert gap_0 < 1e-7                    # no friction: the path is reversible
    assert gap_f > 1e-3                    # friction: > 1 mm between loading and unloading
    # On release the robot stays more bent (the knots keep more tension than the cells measure).
    i, j = pairs[-1]
    assert np.linalg.norm(with_f[j, 3:5]) > np.linalg.norm(with_f[i, 3:5])


def test_friction_state_and_knot_tensions(robot):
    twin = DigitalTwin(robot, friction=True)
    sched = _trial(robot)
    top = int(np.argmax(sched.sum(axis=1)))
    pulled = int(np.argmax(sched[top]))
    for row in sched[: top + 1]:
        state = twin.update(row)
    assert state.knot_tensions[pulled] < state.tensions[pulled]       # pulled: less reaches the knot
    rising = twin.state
    for row in sched[top + 1: top + 20]:
        state = twin.update(row)
        if state.friction_state[pulled] == RELEASE:
            break
    assert state.friction_state[pulled] == RELEASE
    assert state.knot_tensions[pulled] > state.tensions[pulled]       # released: the knot keeps more
    assert rising.friction_state[pulled] in (PULL, 0)


def test_kernel_friction_matches_numpy_reference(robot):
    twin = DigitalTwin(robot, friction=True)
    sched = _trial(robot)
    g = twin.model.grid
    for k, row in enumerate(sched[:60]):
        prev = None if twin.friction.tau is None else twin.friction.tau.copy()
        twin.update(row)
        if prev is None:
            continue
        ref = TendonFriction(robot.n_tendons, g.n_sub, robot.tendons.friction_coefficient, g.term_sub)
        ref.tau = prev
        shape = twin._shape
        wraps = wrap_angles(shape.positions, shape.rotations, g.disk_nodes, g.rx, g.ry)
        expect, _ = ref.propose(row, wraps)
        np.testing.assert_allclose(shape.tau, expect, atol=1e-6)


def test_zero_friction_coefficient_turns_friction_off(robot):
    data = robot.model_dump(exclude={"source"})
    data["tendons"] = {**data["tendons"], "friction_coefficient": 0.0}
    no_mu = parse_robot(data)
    sched = _trial(robot, samples=48)
    a = _run(DigitalTwin(no_mu, friction=True), sched)
    b = _run(DigitalTwin(robot, friction=False), sched)
    np.testing.assert_allclose(a, b, atol=1e-8)


def test_payload_changes_tips_noticeably(robot):
    t = _trial(robot, peak=3.0, samples=16, steps=1)
    t = t[np.argmax(t.sum(axis=1))]
    twin = DigitalTwin(robot, friction=False)
    tips = {}
    for g in (0, 5, 50):
        twin.set_payload(g * 1e-3)
        tips[g] = twin.update(t).distal_tip
    assert np.linalg.norm(tips[5] - tips[0]) > 2e-3           # 5 g: > 2 mm (mocap resolves 0.2 mm)
    assert np.linalg.norm(tips[50] - tips[0]) > 20e-3         # 50 g: > 20 mm
    # hanging robot: the weight pulls the tip down and straightens it
    assert np.linalg.norm(tips[50][:2]) < np.linalg.norm(tips[0][:2])
    with pytest.raises(PhysicsError):
        twin.set_payload(-1.0)


def test_twin_bad_tensions_raise_and_keep_state(robot):
    twin = DigitalTwin(robot)
    good = twin.update(np.full(6, 0.5))
    for bad in (np.zeros(5), np.array([0, 0, 0, 0, 0, np.inf])):
        with pytest.raises(PhysicsError):
            twin.update(bad)
    assert twin.state is good
    # negative tension (a slack tendon read below zero by a noisy cell) is clipped, not an error
    state = twin.update(np.array([-0.01, 0.5, 0.5, 0.5, 0.5, 0.5]))
    assert state.tensions[0] == 0.0


def test_twin_contract_shapes_and_threads(robot):
    twin = DigitalTwin(robot, payload_kg=0.01)
    results = []

    def worker():
        for k in range(10):
            results.append(twin.update(np.array([1.0 + 0.1 * k, 0.3, 0.3, 0.3, 0.3, 0.3])))

    threads = [threading.Thread(target=worker) for _ in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert len(results) == 20
    s = results[-1]
    assert s.proximal_tip.shape == (3,) and s.distal_tip.shape == (3,)
    assert s.backbone.ndim == 2 and s.backbone.shape[1] == 3
    np.testing.assert_allclose(s.backbone[-1], s.distal_tip)
    assert s.residual <= 1e-9


def _with_actuation_wrap(robot, wrap_deg, mu=0.15, mu_s=None):
    data = robot.model_dump(exclude={"source"})
    data["tendons"] = {**data["tendons"], "friction_coefficient": mu, "static_friction_coefficient": mu_s,
                       "actuation_wrap_deg": wrap_deg}
    return parse_robot(data)


def test_actuation_path_friction_follows_the_capstan_law(robot):
    """Between the load cell and the base disk: Euler-Eytelwein over the fixed guide wrap, with the load
    cell before the friction (pull: T_in = T_cell e^-mu theta; release: T_in = T_cell e^+mu theta)."""
    mu, wrap_deg = 0.15, 45.0
    rob = _with_actuation_wrap(robot, wrap_deg, mu=mu)
    theta = np.radians(wrap_deg)
    twin = DigitalTwin(rob, friction=True)
    pulled = 0
    rest = np.full(rob.n_tendons, 0.3)
    twin.update(rest)
    for level in np.linspace(0.3, 3.0, 30):                # a slow pull of p1
        row = rest.copy()
        row[pulled] = level
        twin.update(row)
    entering = twin.actuation.tau[pulled]
    assert entering == pytest.approx(3.0 * np.exp(-mu * theta), rel=1e-9)
    for level in np.linspace(3.0, 1.0, 30):                # and a release
        row = rest.copy()
        row[pulled] = level
        twin.update(row)
    assert twin.actuation.tau[pulled] == pytest.approx(1.0 * np.exp(mu * theta), rel=1e-9)
    # The knot sees the actuation friction on top of the holes': on release it keeps more than it would
    # with a straight entry.
    straight = DigitalTwin(_with_actuation_wrap(robot, 0.0, mu=mu), friction=True)
    straight.update(rest)
    for level in np.r_[np.linspace(0.3, 3.0, 30), np.linspace(3.0, 1.0, 30)]:
        row = rest.copy()
        row[pulled] = level
        straight.update(row)
    assert twin.state.knot_tensions[pulled] > straight.state.knot_tensions[pulled] * np.exp(mu * theta) * 0.999


def test_actuation_path_sticks_inside_the_static_band(robot):
    """With mu_s > mu, a small reversal inside exp(+-mu_s theta) leaves the entering tension where it was."""
    rob = _with_actuation_wrap(robot, 45.0, mu=0.15, mu_s=0.20)
    twin = DigitalTwin(rob, friction=True)
    row = np.full(rob.n_tendons, 0.3)
    twin.update(row)
    row[0] = 2.0
    twin.update(row)
    held = twin.actuation.tau[0]
    row[0] = 1.9                         # 5 % down: inside the band exp(-0.2 * pi/4) = 0.855
    twin.update(row)
    assert twin.actuation.tau[0] == held


def test_actuation_path_friction_widens_the_hysteresis(robot):
    sched = _trial(robot)
    pairs = _up_down_pairs(sched)
    gaps = []
    for wrap in (0.0, 45.0):
        tips = _run(DigitalTwin(_with_actuation_wrap(robot, wrap), friction=True), sched)
        gaps.append(max(np.linalg.norm(tips[i, 3:] - tips[j, 3:]) for i, j in pairs))
    assert gaps[1] > 1.5 * gaps[0]
