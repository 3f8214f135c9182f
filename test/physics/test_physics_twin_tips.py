"""DigitalTwin.tips, the live estimator's per-sample call: the same solve and history as update()."""

from __future__ import annotations

import numpy as np
import pytest

from tdcr.description import load_robot
from tdcr.errors import PhysicsError
from tdcr.physics.twin import DigitalTwin
from tdcr.trials import TrialSpec, tension_schedule


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def _pull_release(robot):
    spec = TrialSpec(id="t", shape="C", direction_deg=30.0, peak_tension=3.5, distal_ratio=0.8, samples=24, steps=2)
    return tension_schedule(robot, spec)


def test_tips_follow_the_same_history_as_update(robot):
    """Through a pull and a release (friction history, warm starts) tips() gives update()'s tips and
    leaves the twin in the same state, so the two calls can be mixed."""
    schedule = _pull_release(robot)
    full, fast = DigitalTwin(robot), DigitalTwin(robot)
    for k, row in enumerate(schedule):
        ref = full.update(row)
        got = fast.tips(row) if k % 3 else fast.update(row)     # mostly tips(), now and then update()
        got = got if isinstance(got, np.ndarray) else np.stack([got.proximal_tip, got.distal_tip])
        np.testing.assert_allclose(got, np.stack([ref.proximal_tip, ref.distal_tip]), atol=1e-9)
        np.testing.assert_array_equal(fast.friction.state, full.friction.state)


def test_state_after_tips_is_built_on_demand(robot):
    twin, ref = DigitalTwin(robot), DigitalTwin(robot)
    row = np.array([3.0, 0.2, 0.2, 2.0, 0.2, 0.2])
    assert twin.state is None
    tips = twin.tips(row)
    expect = ref.update(row)
    state = twin.state
    assert state is not None and state is twin.state                 # built once, then kept
    np.testing.assert_allclose(state.distal_tip, expect.distal_tip, atol=1e-12)
    np.testing.assert_allclose(state.backbone, expect.backbone, atol=1e-12)
    np.testing.assert_allclose(state.tendon_shortening, expect.tendon_shortening, atol=1e-12)
    np.testing.assert_allclose(tips[-1], expect.distal_tip, atol=1e-12)
    twin.reset()
    assert twin.state is None


def test_tips_rejects_bad_input_like_update(robot):
    twin = DigitalTwin(robot)
    with pytest.raises(PhysicsError, match="tensions"):
        twin.tips(np.full(5, 1.0))
    with pytest.raises(PhysicsError, match="finite"):
        twin.tips(np.array([np.nan, 0, 0, 0, 0, 0]))
    with pytest.raises(PhysicsError, match="sample time"):
        twin.tips(np.zeros(6), t=np.inf)
