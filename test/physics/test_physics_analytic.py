"""The rod statics against analytic references: Euler-Bernoulli, elastica, constant curvature, symmetry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_bvp

from tdcr.description import load_robot, parse_robot
from tdcr.errors import PhysicsError
from tdcr.physics.statics import StaticModel
from tdcr.trials import TrialSpec, tension_schedule

E_STEEL = 200e9


def variant(*, diameter: float | None = None, gravity: bool = True, youngs: float | None = None,
            subsegments: int | None = None, disk_mass: float | None = None, lengths=None):
    """The lab robot with some physics changed (a uniform rod, a metal backbone, gravity off...)."""
    data = load_robot().model_dump(exclude={"source"})
    if diameter is not None:
        data["backbone_profile"] = [[0.0, diameter], [1.0, diameter]]
    if not gravity:
        data["gravity"] = [0.0, 0.0, 0.0]
    if youngs is not None:
        data["material"] = {**data["material"], "youngs_modulus": youngs}
    for i, seg in enumerate(data["segments"]):
        if subsegments is not None:
            seg["subsegments"] = subsegments
        if disk_mass is not None:
            seg["disk_mass"] = disk_mass
        if lengths is not None:
            seg["length"] = lengths[i]
    return parse_robot(data)


def bending_stiffness(robot, d):
    return robot.material.youngs_modulus * math.pi * d**4 / 64


@pytest.fixture(scope="module")
def lab():
    robot = load_robot()
    return robot, StaticModel(robot)


def test_straight_without_load():
    robot = variant(gravity=False)
    shape = StaticModel(robot).solve(np.zeros(6))
    L = robot.segment_lengths
    np.testing.assert_allclose(shape.tips, [[0, 0, L[0]], [0, 0, L[0] + L[1]]], atol=1e-12)


def test_hanging_straight_under_gravity_and_payload(lab):
    # Gravity along +z (the robot hangs), no tendon pulling: straight, whatever the payload.
    robot, model = lab
    for payload in (0.0, 0.05):
        shape = model.solve(np.zeros(6), payload_kg=payload)
        np.testing.assert_allclose(shape.tips[:, :2], 0.0, atol=1e-12)
        assert abs(shape.tips[-1, 2] - robot.total_length) < 1e-12


def test_euler_bernoulli_small_tip_force():
    # A steel wire of other segment lengths and disk counts: the family, not only the lab robot.
    d = 0.002
    robot = variant(diameter=d, gravity=False, youngs=E_STEEL, disk_mass=0.0, lengths=(0.1, 0.2), subsegments=7)
    L = robot.total_length
    EI = bending_stiffness(robot, d)
    F = 0.005 * 3 * EI / L**2          # deflection 0.5 % of L: the linear regime
    shape = StaticModel(robot).solve(np.zeros(6), tip_force=np.array([F, 0.0, 0.0]))
    ref = F * L**3 / (3 * EI)
    assert shape.tips[-1, 0] == pytest.approx(ref, rel=0.01)
    assert abs(shape.tips[-1, 1]) < 1e-12


def _elastica_reference(load: float) -> tuple[float, float]:
    """Tip (x, z)/L of a clamped-free elastica under a dead transverse tip load, alpha = F L^2 / EI.

    theta'' = -alpha cos(theta) on s in [0, 1], theta(0) = 0, theta'(1) = 0, x' = sin, z' = cos.
    """
    def f(s, y):
        return np.vstack([y[1], -load * np.cos(y[0]), np.sin(y[0]), np.cos(y[0])])

    def bc(ya, yb):
        return np.array([ya[0], yb[1], ya[2], ya[3]])

    s = np.linspace(0.0, 1.0, 201)
    guess = np.vstack([load * (s - s**2 / 2) * 0.5, load * (1 - s) * 0.5, 0.1 * s**2, s])
    sol = solve_bvp(f, bc, s, guess, tol=1e-10, max_nodes=100000)
    assert sol.success, sol.message
    return float(sol.y[2, -1]), float(sol.y[3, -1])


@pytest.mark.parametrize("load", [3.0, 10.0])
def test_elastica_large_tip_load(load):
    d = 0.002
    robot = variant(diameter=d, gravity=False, youngs=E_STEEL, disk_mass=0.0)
    L = robot.total_length
    EI = bending_stiffness(robot, d)
    shape = StaticModel(robot).solve(np.zeros(6), tip_force=np.array([load * EI / L**2, 0.0, 0.0]))
    x_ref, z_ref = _elastica_reference(load)
    tip = shape.tips[-1] / L
    # 0.5 % of the reference tip displacement from the undeformed tip
    scale = math.hypot(x_ref, 1.0 - z_ref)
    assert math.hypot(tip[0] - x_ref, tip[2] - z_ref) < 0.005 * scale
    assert x_ref > 0.5          # a genuinely large deflection


def test_one_tendon_constant_curvature():
    # Uniform rod, no gravity, many disks (the disk-wise chords approach the continuous tendon path).
    d = 0.004
    robot = variant(diameter=d, gravity=False, disk_mass=0.0, subsegments=40)
    model = StaticModel(robot)
    tau = 0.6
    t = np.zeros(6)
    t[0] = tau                                          # p1, at 0 deg, knotted at the proximal end
    shape = model.solve(t)
    kappa = tau * robot.tendons.pitch_radius / bending_stiffness(robot, d)
    Lp = robot.segment_lengths[0]
    end = shape.segment_end_nodes[0]
    angle = math.atan2(shape.rotations[end][0, 2], shape.rotations[end][2, 2])
    assert angle == pytest.approx(kappa * Lp, rel=0.01)
    assert 0.5 < kappa * Lp < 2.0                      # a large, non-trivial bend
    # Every node of the proximal segment on the arc of curvature kappa (bending towards +x).
    p = shape.positions[: end + 1]
    s = shape.s[: end + 1]
    arc = np.stack([(1 - np.cos(kappa * s)) / kappa, np.zeros_like(s), np.sin(kappa * s) / kappa], axis=1)
    assert np.abs(p - arc).max() < 0.01 * np.abs(arc[-1, 0])
    # The distal segment (no tendon pulling) stays straight: its tangent does not turn.
    np.testing.assert_allclose(shape.rotations[-1], shape.rotations[end], atol=1e-9)


def test_variable_stiffness_pure_tip_moment():
    # A pure tip moment (no gravity): kappa(s) = M / EI(s) exactly, through the 12 -> 4 -> 12 mm
    # necks, so the tip angle is M * int ds / EI(s) (closed form for a linear diameter piece).
    robot = variant(gravity=False, disk_mass=0.0)
    E = robot.material.youngs_modulus
    compliance = 0.0
    prof = robot.backbone_profile
    for seg in robot.segments:
        h = seg.subsegment_length
        for (fa, da), (fb, db) in zip(prof[:-1], prof[1:]):
            ln = (fb - fa) * h
            piece = ln / (3 * (db - da)) * (da**-3 - db**-3) if db != da else ln / da**4
            compliance += seg.subsegments * piece * 64 / (math.pi * E)
    M = 0.4 / compliance                               # 0.4 rad of total bending
    shape = StaticModel(robot).solve(np.zeros(6), tip_moment=np.array([0.0, M, 0.0]))
    angle = math.atan2(shape.rotations[-1][0, 2], shape.rotations[-1][2, 2])
    assert angle == pytest.approx(0.4, rel=1e-4)
    # and locally: the tangent turns at M / EI(s), 81x faster in the 4 mm necks than at the disks
    ang = np.unwrap(np.arctan2(shape.rotations[:, 0, 2], shape.rotations[:, 2, 2]))
    rate = np.diff(ang) / np.diff(shape.s)
    mid = 0.5 * (shape.s[1:] + shape.s[:-1])
    ei = E * math.pi * robot.diameter_at(mid) ** 4 / 64
    np.testing.assert_allclose(rate, M / ei, rtol=0.04)      # step average vs midpoint value of 1/d^4
    assert rate.max() > 30 * rate.min()


def test_distal_tendon_also_bends_the_proximal_segment(lab):
    # d1 (60 deg) runs through the proximal disks: pulling it alone bends both segments towards 60 deg.
    robot, _ = lab
    model = StaticModel(variant(gravity=False))
    t = np.zeros(6)
    t[3] = 2.0
    shape = model.solve(t)
    for tip in shape.tips:
        assert math.degrees(math.atan2(tip[1], tip[0])) == pytest.approx(60.0, abs=1e-6)
    assert np.linalg.norm(shape.tips[0, :2]) > 0.005


def _pattern(robot, shape, peak, direction):
    spec = TrialSpec(id="t", shape=shape, direction_deg=direction, peak_tension=peak, distal_ratio=0.8,
                     samples=16, steps=1)
    sched = tension_schedule(robot, spec)
    return sched[np.argmax(sched.sum(axis=1))]


def test_rotating_tensions_by_120_deg_rotates_tips(lab):
    robot, model = lab
    t = _pattern(robot, "C", 3.5, 20.0)
    # Each tendon's tension moves to the tendon 120 deg further on (p1->p2->p3, d1->d2->d3).
    perm = np.array([2, 0, 1, 5, 3, 4])
    base = model.solve(t, payload_kg=0.02)
    rot = model.solve(t[perm], payload_kg=0.02)
    c, s = math.cos(2 * math.pi / 3), math.sin(2 * math.pi / 3)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    np.testing.assert_allclose(rot.tips, base.tips @ rz.T, atol=1e-7)
    assert np.linalg.norm(base.tips[-1, :2]) > 0.02    # the pattern does bend the robot


def test_length_conserved_and_residual_below_tolerance(lab):
    robot, model = lab
    for shape_name, peak in (("C", 4.4), ("S", 4.4), ("C", 2.0)):
        for payload in (0.0, 0.05):
            shape = model.solve(_pattern(robot, shape_name, peak, 75.0), payload_kg=payload)
            assert abs(shape.length - robot.total_length) < 0.005 * robot.total_length
            assert shape.residual <= shape.tolerance <= 1e-9
            # the arc length between the two tips is the distal segment's length
            assert np.linalg.norm(shape.tips[-1] - shape.tips[0]) <= robot.segment_lengths[1] + 1e-9


def test_grid_convergence(lab):
    robot, _ = lab
    t = _pattern(robot, "C", 4.0, 0.0)
    fine = StaticModel(robot, steps_per_piece=24).solve(t)
    default = StaticModel(robot).solve(t)
    assert np.abs(fine.tips - default.tips).max() < 5e-5        # 0.05 mm: 1/4 of the mocap noise


def test_non_converging_solve_raises():
    robot = load_robot()
    t = np.array([4.0, 0.3, 0.3, 4.0, 0.3, 0.3])
    with pytest.raises(PhysicsError, match="did not converge"):
        StaticModel(robot, max_iter=0).solve(t)


def test_load_far_outside_range_raises_not_a_wrong_shape():
    # 500 N on a printed TPU robot: no equilibrium within the model's range is found -> PhysicsError.
    robot = load_robot()
    model = StaticModel(robot, max_passes=30)
    with pytest.raises(PhysicsError):
        model.solve(np.array([500.0, 0.0, 0.0, 500.0, 0.0, 0.0]))


def test_bad_inputs_raise():
    robot = load_robot()
    model = StaticModel(robot)
    for bad in (np.zeros(5), np.array([1, 2, 3, 4, 5, np.nan]), np.array([-1.0, 0, 0, 0, 0, 0])):
        with pytest.raises(PhysicsError):
            model.solve(bad)
    with pytest.raises(PhysicsError):
        model.solve(np.zeros(6), payload_kg=-0.01)
