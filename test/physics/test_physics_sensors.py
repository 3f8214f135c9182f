"""Sensor models: load-cell noise, quantisation and range; mocap noise and occlusion bursts."""

from __future__ import annotations

import numpy as np
import pytest

from tdcr.description import load_robot
from tdcr.errors import PhysicsError
from tdcr.physics.sensors import LoadCellModel, MocapModel


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def test_loadcell_noise_quantisation_and_range(robot):
    cells = robot.loadcells
    model = LoadCellModel(robot, np.random.default_rng(1))
    true = np.array([0.0, 0.5, 1.234567, 2.0, 4.9, 20.0])
    samples = np.array([model.measure(true) for _ in range(4000)])
    counts = samples / cells.resolution
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)           # quantised
    assert samples[:, 5].max() == pytest.approx(cells.range)                   # saturates at full scale
    err = samples[:, :5] - true[:5]
    assert np.abs(err.mean(axis=0)).max() < 3 * cells.noise_std / np.sqrt(4000) + cells.resolution / 2
    assert err.std(axis=0) == pytest.approx(np.full(5, cells.noise_std), rel=0.1)
    with pytest.raises(PhysicsError):
        model.measure(np.zeros(3))


def test_mocap_noise_and_occlusion_bursts(robot):
    mc = robot.mocap
    model = MocapModel(robot, np.random.default_rng(2))
    prox, dist = np.array([0.01, 0.0, 0.13]), np.array([0.05, 0.02, 0.25])
    n = 20000
    obs = [model.observe(prox, dist) for _ in range(n)]
    valid = np.array([[o[2], o[3]] for o in obs])
    p = np.array([o[0] for o in obs])
    tracked = valid[:, 0]
    assert (p[tracked] - prox).std(axis=0) == pytest.approx(np.full(3, mc.noise_std), rel=0.1)
    # occluded fraction ~ p * frames / (1 + p * frames) per body, in bursts of occlusion_frames
    expect = mc.occlusion_probability * mc.occlusion_frames
    frac = 1.0 - valid.mean(axis=0)
    assert np.all(np.abs(frac - expect) < 0.5 * expect + 0.002)
    runs, k = [], 0
    for v in ~tracked:
        if v:
            k += 1
        elif k:
            runs.append(k)
            k = 0
    assert runs and all(r % mc.occlusion_frames == 0 for r in runs)
    # an occluded body repeats its last tracked position, flagged invalid
    i = int(np.argmax(~tracked & np.r_[False, tracked[:-1]]))
    np.testing.assert_array_equal(p[i], p[i - 1])
    with pytest.raises(PhysicsError):
        model.observe(np.zeros(2), dist)


def test_sensor_models_are_reproducible_by_seed(robot):
    a = LoadCellModel(robot, np.random.default_rng(7)).measure(np.ones(6))
    b = LoadCellModel(robot, np.random.default_rng(7)).measure(np.ones(6))
    np.testing.assert_array_equal(a, b)
