"""The compiled PRBM solve against an independent one, on the default and on other valid descriptions.

The reference writes the PRBM's potential energy the plain way (forward kinematics of the whole chain,
tendon holes in the base frame: the model of prbm.py's docstring and the paper's ref. [15]),
differentiates it with torch autograd and minimises it with scipy's trust-region Newton. It shares no
code with tdcr.learning.prbm_kernels (local-frame tendon pieces, analytic derivatives).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
import yaml
from scipy.optimize import minimize

from tdcr.description import load_robot, parse_robot
from tdcr.errors import ModelError, TdcrError
from tdcr.learning.prbm import PRBM, PRBMError, PRBMParams
from tdcr.paths import config_dir

TIP_TOL_M = 1e-6      # stated tolerance: compiled vs independent equilibrium, per tip coordinate


def _variant(edit) -> object:
    """A valid description: config/robot.yaml edited by `edit` (dbc resolved next to the original)."""
    path = config_dir() / "robot.yaml"
    data = copy.deepcopy(yaml.safe_load(path.read_text()))
    edit(data)
    return parse_robot(data, source="test variant", path=path.resolve())


def _short_and_fine(d: dict) -> None:
    # 3 + 8 subsegments, 80 / 200 mm segments, a smaller common pitch radius and one tendon of its own
    d["segments"][0].update(subsegments=3, length=0.08)
    d["segments"][1].update(subsegments=8, length=0.2)
    d["tendons"]["pitch_radius"] = 0.005
    d["tendons"]["routing"][2]["pitch_radius"] = 0.007


def _three_segments(d: dict) -> None:
    # a third segment carrying the d3 tendon, sideways gravity, a softer distal print
    d["segments"].append(dict(d["segments"][1], name="third", length=0.1, subsegments=4))
    d["segments"][1]["youngs_modulus"] = 4.0e7
    d["tendons"]["routing"][5]["segment"] = 2
    d["gravity"] = [0.0, 9.81 * math.sin(0.5), 9.81 * math.cos(0.5)]


ROBOTS = {"default": lambda d: None, "3+8 subsegments, 80/200 mm, pitch 5/7 mm": _short_and_fine,
          "three segments, sideways gravity, segment modulus": _three_segments}


def _reference_tips(robot, params: PRBMParams, tension: np.ndarray, payload: float) -> np.ndarray:
    """Independent equilibrium: plain energy, torch autograd derivatives, scipy trust-exact."""
    t = torch.float64
    subs = [(s, seg.subsegment_length) for s, seg in enumerate(robot.segments) for _ in range(seg.subsegments)]
    ends = np.cumsum([seg.subsegments for seg in robot.segments]) - 1
    e_mat = robot.material.youngs_modulus
    holes = torch.tensor([[robot.tendons.radius_of(r) * math.cos(r.angle), robot.tendons.radius_of(r) * math.sin(r.angle),
                           0.0] for r in robot.tendons.routing], dtype=t)
    g = torch.tensor(robot.gravity_vector, dtype=t)
    T = torch.tensor(tension, dtype=t)

    one, zero = torch.ones((), dtype=t), torch.zeros((), dtype=t)

    def rot(axis: int, a: torch.Tensor) -> torch.Tensor:     # the elementary rotation matrices
        c, s = torch.cos(a), torch.sin(a)
        rows = {0: [one, zero, zero, zero, c, -s, zero, s, c],
                1: [c, zero, s, zero, one, zero, -s, zero, c],
                2: [c, -s, zero, s, c, zero, zero, zero, one]}[axis]
        return torch.stack(rows).reshape(3, 3)

    def chain(q: torch.Tensor):
        p, R, disks = torch.zeros(3, dtype=t), torch.eye(3, dtype=t), []
        for j, (_, length) in enumerate(subs):
            half = torch.tensor([0.0, 0.0, length / 2], dtype=t)
            p = p + R @ half
            R = R @ rot(0, q[3 * j]) @ rot(1, q[3 * j + 1]) @ rot(2, q[3 * j + 2])
            p = p + R @ half
            disks.append((p, R))
        return disks

    def energy(q: torch.Tensor) -> torch.Tensor:
        v = torch.zeros((), dtype=t)
        area4 = math.pi * params.r ** 4
        prev = [holes[i] for i in range(len(holes))]                 # base disk holes
        for j, (p, R) in enumerate(chain(q)):
            s, length = subs[j]
            scale = robot.segment_modulus(s) / e_mat
            kb, kt = params.E * scale * area4 / 4 / length, params.G * scale * area4 / 2 / length
            v = v + 0.5 * (kb * (q[3 * j] ** 2 + q[3 * j + 1] ** 2) + kt * q[3 * j + 2] ** 2)
            for i, route in enumerate(robot.tendons.routing):
                hole = p + R @ holes[i]
                if j <= ends[route.segment]:
                    v = v + T[i] * torch.linalg.vector_norm(hole - prev[i])
                prev[i] = hole
            mass = params.m + robot.material.density * math.pi * params.r ** 2 * length
            v = v - (mass + (payload if j == len(subs) - 1 else 0.0)) * (g @ p)
        return v

    def fun(x):
        q = torch.tensor(x, dtype=t, requires_grad=True)
        e = energy(q)
        (gr,) = torch.autograd.grad(e, q)
        return float(e.detach()), gr.numpy()

    def hess(x):
        return torch.autograd.functional.hessian(energy, torch.tensor(x, dtype=t), vectorize=True).numpy()

    res = minimize(fun, np.zeros(3 * len(subs)), jac=True, hess=hess, method="trust-exact",
                   options={"gtol": 1e-10, "maxiter": 200})
    # (at the rounding floor trust-exact may stop with "bad approximation": the gradient decides)
    assert np.abs(res.jac).max() < 1e-8, res.message
    disks = chain(torch.tensor(res.x, dtype=t))
    return np.stack([disks[e][0].detach().numpy() for e in ends])


@pytest.mark.parametrize("name", list(ROBOTS))
def test_equilibria_match_an_independent_solve(name):
    robot = _variant(ROBOTS[name])
    rng = np.random.default_rng(7)
    tensions = rng.uniform(0.2, 3.0, (3, robot.n_tendons))
    tensions[0, 0] = 4.4        # the campaign's peak tension on one tendon
    payload = np.array([0.0, 0.05, 0.02])
    model = PRBM(robot, PRBMParams.from_robot(robot))
    got = model.predict(tensions, payload_kg=payload)
    assert got.shape == (3, len(robot.segments), 3)
    for k in range(len(tensions)):
        want = _reference_tips(robot, model.params, tensions[k], float(payload[k]))
        assert np.abs(got[k] - want).max() < TIP_TOL_M, (name, k, got[k], want)
    bent = np.linalg.norm(got[:, -1, :2], axis=-1)
    assert (bent > 1e-3).all()      # these tensions bend the robot: the comparison is not of straight robots


def test_other_descriptions_hang_straight_and_bend_towards_the_pulled_tendon():
    for name in list(ROBOTS)[1:]:
        robot = _variant(ROBOTS[name])
        along = robot.gravity_vector / np.linalg.norm(robot.gravity_vector)
        model = PRBM(robot)
        n = robot.n_tendons
        if np.allclose(along, [0, 0, 1]):
            tips = model.predict(np.zeros((1, n)), payload_kg=0.05)[0]
            assert np.allclose(tips, np.c_[np.zeros((len(tips), 2)), np.cumsum(robot.segment_lengths)], atol=1e-9)
        for i, route in enumerate(robot.tendons.routing):
            t = np.full((1, n), 0.3)
            t[0, i] = 2.5
            rest = model.predict(np.full((1, n), 0.3))[0, route.segment]
            tip = model.predict(t)[0, route.segment]
            move = tip[:2] - rest[:2]     # gravity may tilt the rest pose: compare with it
            assert np.linalg.norm(move) > 1e-3, name
            assert abs(np.angle(np.exp(1j * (np.arctan2(move[1], move[0]) - route.angle)))) < np.radians(20), (name, i)


def test_base_mount_moves_the_tips_rigidly():
    # Mounting the robot rotated by R and moved by t, with gravity rotated along, is the same robot:
    # its tips in tdcr_base are R tips + t.
    robot = load_robot()
    angle = 0.3
    quat = [math.sin(angle / 2), 0.0, 0.0, math.cos(angle / 2)]

    def mounted(d: dict) -> None:
        d["base_mount"] = {"translation": [0.01, -0.02, 0.005], "rotation_xyzw": quat}
        d["gravity"] = [0.0, -9.81 * math.sin(angle), 9.81 * math.cos(angle)]   # R @ (0, 0, 9.81)

    moved = _variant(mounted)
    t = np.array([[2.0, 0.4, 0.4, 0.4, 1.2, 0.4], [0.3, 0.3, 2.5, 0.3, 0.3, 0.3]])
    plain = PRBM(robot).predict(t, payload_kg=0.02)
    tips = PRBM(moved).predict(t, payload_kg=0.02)
    R = moved.base_mount.matrix()
    assert np.abs(tips - (plain @ R.T + np.array([0.01, -0.02, 0.005]))).max() < 1e-9


def test_a_warm_start_reaches_the_same_equilibrium():
    robot = load_robot()
    model = PRBM(robot)
    t = np.array([[2.0, 0.5, 0.5, 0.5, 0.5, 0.5], [2.1, 0.5, 0.5, 0.6, 0.5, 0.5]])
    cold, q = model.solve(t)
    warm, _ = model.solve(t[1:], q0=q[:1])
    assert np.abs(warm[0] - cold[1]).max() < TIP_TOL_M


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_inputs_are_a_prbm_error(bad):
    model = PRBM(load_robot())
    t = np.full((3, 6), 0.5)
    t[1, 4] = bad
    with pytest.raises(PRBMError, match="not finite .* index 1"):
        model.predict(t)
    with pytest.raises(PRBMError, match="payload_kg are not finite"):
        model.predict(np.full((1, 6), 0.5), payload_kg=bad)
    with pytest.raises(PRBMError, match="one per sample"):
        model.predict(t, payload_kg=np.zeros(2))
    with pytest.raises(PRBMError, match="must be numbers"):
        model.predict([["a"] * 6])
    with pytest.raises(PRBMError, match=r"must be \(N, 6\)"):
        model.predict(np.float64(1.0))
    assert issubclass(PRBMError, ModelError) and issubclass(PRBMError, TdcrError)


def test_no_equilibrium_is_a_prbm_error_that_says_why():
    t = np.full((1, 6), 0.5)
    t[0, 0] = 2.0
    with pytest.raises(PRBMError, match="did not converge in 1 Newton iterations"):
        PRBM(load_robot(), iterations=1).predict(t)
    # One subsegment per segment: pulled hard, the chain folds until holes meet (a kink of the energy).
    coarse = _variant(lambda d: [seg.update(subsegments=1) for seg in d["segments"]])
    with pytest.raises(PRBMError, match="holes nearly meet"):
        PRBM(coarse).predict(np.array([[1.3, 2.7, 1.8, 2.5, 1.5, 2.1]]))
    assert np.isfinite(PRBM(coarse).predict(np.array([[1.0, 0.5, 0.5, 0.5, 0.5, 0.5]]))).all()


def test_newton_converges_quadratically():
    # Exact Hessians: Newton from the straight robot needs a handful of steps to 1e-9 rad (a wrong
    # Hessian still converges, but linearly, in tens of steps or not within the budget).
    robot = _variant(_short_and_fine)
    rng = np.random.default_rng(3)
    model = PRBM(robot)
    model.predict(rng.uniform(0.2, 4.4, (50, 6)), payload_kg=rng.choice([0.0, 0.05], 50))
    assert (model.last_iterations <= 6).all(), np.bincount(model.last_iterations)


def test_non_strict_prediction_counts_samples_without_equilibrium():
    # The dataset-wide evaluations (tdcr evaluate, tdcr report) score every sample and count failures.
    coarse = _variant(lambda d: [seg.update(subsegments=1) for seg in d["segments"]])
    model = PRBM(coarse)
    t = np.array([[1.0, 0.5, 0.5, 0.5, 0.5, 0.5], [1.3, 2.7, 1.8, 2.5, 1.5, 2.1]])
    tips = model.predict(t, strict=False)
    assert model.not_converged == 1 and tips.shape == (2, 2, 3) and np.isfinite(tips).all()
    model.predict(t[:1])
    assert model.not_converged == 0
