"""The physics-informed kind: tips = Cosserat statics of the description + the network's residual."""

from __future__ import annotations

import numpy as np
import torch

from tdcr.description import load_robot, parse_robot
from tdcr.estimation.predictor import load_predictor
from tdcr.learning.artifact import load_model, save_artifact
from tdcr.learning.data import Normaliser
from tdcr.learning.gaanet import GAANet, GAANetConfig
from tdcr.physics.statics import StaticModel


def _frictionless(robot):
    data = robot.model_dump(exclude={"source"})
    data["tendons"] = {**data["tendons"], "friction_coefficient": 0.0}
    return parse_robot(data)


def _residual_artefact(tmp_path, robot, physics):
    """An untrained residual GAANet over `physics`, saved: (path, module, normaliser)."""
    torch.manual_seed(0)
    cfg = GAANetConfig(dropout=0.0)
    rng = np.random.default_rng(0)
    norm = Normaliser.fit(rng.uniform(0, 4.9, (50, 6)), rng.normal(0, 1e-3, (50, 2, 3)))
    module = GAANet(cfg).eval()
    path = save_artifact(tmp_path / "r.pt", kind="gaanet-residual", config=cfg.to_dict(), module=module,
                         normaliser=norm, tendon_names=robot.tendon_names, robot=robot, physics=physics)
    return path, module, norm


def test_residual_model_adds_the_physics_offline_and_live(tmp_path):
    """Without friction the physics is the statics of each sample alone: compare with cold solves."""
    robot = load_robot()
    flat = _frictionless(robot)
    path, module, norm = _residual_artefact(tmp_path, robot, flat)
    t = 0.3 + np.outer(np.linspace(0, 1, 8), [3.0, 0.1, 0.1, 2.0, 0.1, 2.0])
    statics = StaticModel(flat)
    physics = np.stack([statics.to_base(statics.solve(row).tips[:2]) for row in t])   # independent cold solves
    with torch.no_grad():
        net = norm.denormalise_output(module(torch.as_tensor(norm.normalise_input(t))).double().numpy())
    model = load_model(path, robot=robot)
    np.testing.assert_allclose(model.predict(t), physics + net, atol=1e-6)
    live, _ = load_predictor(path, robot=robot, history_period=1 / 120)
    assert live.backend == "physics+fused-numba"
    np.testing.assert_allclose(np.stack([live(row, k / 120) for k, row in enumerate(t)]), physics + net, atol=1e-6)


def test_residual_model_carries_its_calibrated_physics(tmp_path):
    """A residual artefact trained over a calibrated description loads for the nominal robot and runs
    the calibrated statics it stores (not the nominal ones)."""
    from tdcr.learning.calibrate import apply, start_vector

    robot = load_robot()
    x = start_vector(robot)
    x[0] += np.log(1.5)                                       # proximal segment 1.5x stiffer
    calibrated = apply(robot, x)
    cfg = GAANetConfig(dropout=0.0)
    rng = np.random.default_rng(1)
    norm = Normaliser.fit(rng.uniform(0, 4.9, (50, 6)), rng.normal(0, 1e-6, (50, 2, 3)))
    path = save_artifact(tmp_path / "r.pt", kind="gaanet-residual", config=cfg.to_dict(), module=GAANet(cfg).eval(),
                         normaliser=norm, tendon_names=robot.tendon_names, robot=robot, physics=calibrated)
    t = np.array([[3.5, 0.3, 0.3, 0.3, 0.3, 0.3]])
    got = load_model(path, robot=robot).predict(t)
    stiff = StaticModel(calibrated).solve(t[0]).tips[:2]          # one sample from rest: friction-free
    nominal = StaticModel(robot).solve(t[0]).tips[:2]
    assert np.abs(stiff - nominal).max() > 1e-3               # the calibration matters here
    np.testing.assert_allclose(got[0], stiff, atol=2e-4)      # network output ~ 0 (residual std 1e-6 m)


def test_physics_base_carries_the_friction_history():
    """The description's capstan friction makes the physics remember: the same tensions on the way
    down leave the robot more bent than on the way up (the knots keep tension on release)."""
    from tdcr.learning.physics_base import PhysicsBase

    robot = load_robot()
    assert robot.tendons.friction_coefficient > 0
    up = 0.3 + np.outer(np.linspace(0, 1, 20), [3.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    path = np.concatenate([up, up[::-1]])
    tips = PhysicsBase(robot).predict(path)
    i, j = 10, len(path) - 1 - 10                             # the same tensions, up and down
    np.testing.assert_allclose(path[i], path[j])
    bend = lambda k: np.linalg.norm(tips[k, 1, :2])  # noqa: E731
    assert bend(j) > bend(i) + 1e-4
    flat = PhysicsBase(_frictionless(robot)).predict(path)
    np.testing.assert_allclose(flat[i], flat[j], atol=1e-7)    # no friction: no memory


def test_residual_physics_hangs_the_trial_payload_offline_and_live(tmp_path):
    """The residual kind's physics takes the trial's payload (the estimator follows /tdcr/trial/event):
    offline through predict(payload_kg=), live through set_payload; both equal cold statics with it."""
    robot = load_robot()
    flat = _frictionless(robot)
    path, _, _ = _residual_artefact(tmp_path, robot, flat)
    t = 0.3 + np.outer(np.linspace(0, 1, 4), [3.0, 0.1, 0.1, 2.0, 0.1, 2.0])
    statics = StaticModel(flat)
    loaded = np.stack([statics.to_base(statics.solve(row, payload_kg=0.02).tips[:2]) for row in t])
    bare = np.stack([statics.to_base(statics.solve(row).tips[:2]) for row in t])
    assert np.abs(loaded - bare).max() > 5e-3                  # 20 g at the tip straightens the robot
    model = load_model(path, robot=robot)
    net = model.predict(t) - bare
    np.testing.assert_allclose(model.predict(t, payload_kg=0.02), loaded + net, atol=1e-6)
    live, _ = load_predictor(path, robot=robot, history_period=1 / 120)
    live.set_payload(0.02)
    np.testing.assert_allclose(np.stack([live(row, k / 120) for k, row in enumerate(t)]), loaded + net, atol=1e-6)


def test_live_predictor_warms_the_physics_up_and_forgets_it(tmp_path):
    """load_predictor runs one physics solve (numba loads its kernels on the first call, 0.4-1.2 s
    measured, which must not land on the first live sample) and resets the history afterwards: the
    live estimates equal those of a physics that never saw the warm-up solve."""
    from tdcr.learning.physics_base import PhysicsBase
    from tdcr.physics import cosserat

    robot = load_robot()
    path, module, norm = _residual_artefact(tmp_path, robot, robot)
    live, _ = load_predictor(path, robot=robot, history_period=1 / 120)
    assert cosserat.equilibrium.signatures                  # compiled / loaded at load, not on the first sample
    assert live._physics.twin.state is None                 # the warm-up solve is forgotten
    t = 0.3 + np.outer(np.sin(np.linspace(0, np.pi, 12)) ** 2, [3.0, 0.1, 0.1, 2.0, 0.1, 2.0])
    fresh = PhysicsBase(robot)
    with torch.no_grad():
        net = norm.denormalise_output(module(torch.as_tensor(norm.normalise_input(t))).double().numpy())
    np.testing.assert_allclose(np.stack([live(row, k / 120) for k, row in enumerate(t)]), fresh.predict(t) + net,
                               atol=1e-6)


def test_creeping_physics_relaxes_by_the_sample_time_offline_and_live(tmp_path):
    """A description with creep (material.prony, `tdcr calibrate --creep`) relaxes by the samples'
    times: a held pull bends further after 3 s than after 0.1 s, the same whether 240 or 120 samples
    per second fell in between (without the times, one call was one 1/120 s frame: at 240 Hz the
    twin crept twice as fast), and the live predictor passes each stamp."""
    from tdcr.learning.calibrate import with_creep
    from tdcr.learning.physics_base import PhysicsBase

    robot = load_robot()
    creeping = with_creep(_frictionless(robot), 0.3, 1.0)
    held = np.array([3.3, 0.3, 0.3, 0.3, 0.3, 0.3])

    def distal_after(times):
        base = PhysicsBase(creeping)
        return base.predict(np.repeat(held[None], len(times), 0), times=np.asarray(times))[-1, 1]

    elastic = PhysicsBase(_frictionless(robot)).one(held)[1]
    early = distal_after([0.0, 0.1])
    late_fine = distal_after(np.arange(0.0, 3.0 + 1e-9, 1 / 240))          # 721 samples (the DAQ's rate)
    late_coarse = distal_after(np.arange(0.0, 3.0 + 1e-9, 1 / 120))        # 361 samples (the mocap's)
    assert np.linalg.norm(early - elastic) < 2e-3                      # little creep within 0.1 s
    assert np.linalg.norm(late_fine - elastic) > 5e-3                  # 30 % relaxing over ~1 s: mm
    assert np.linalg.norm(late_fine - late_coarse) < 5e-4              # the time decides, not the count
    path, _module, _norm = _residual_artefact(tmp_path, robot, creeping)
    model = load_model(path, robot=robot)
    live, _ = load_predictor(path, robot=robot, history_period=1 / 120)
    stamps = np.arange(0.0, 3.0 + 1e-9, 1 / 240)
    net = model.predict(held[None], physics_tips=np.zeros((1, 2, 3)))[0]
    for s in stamps:
        out = live(held, float(s))
    assert np.linalg.norm(out[1] - net[1] - late_fine) < 5e-4
