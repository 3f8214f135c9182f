"""The as-built robot of the emulated rig: drawn reproducibly from a seed with the profile's spread,
rebuilt from plain data, written into bag metadata; realistic and ideal datasets differ as documented."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from tdcr.description import load_robot
from tdcr.emulation.asbuilt import AsBuiltRig, build_emulated_robot, draw_asbuilt, load_profile
from tdcr.errors import ConfigError
from tdcr.physics.generator import generate
from tdcr.rig import load_rig
from tdcr.trials import Campaign, TrialSpec


@pytest.fixture(scope="module")
def robot():
    return load_robot()


@pytest.fixture(scope="module")
def realistic():
    return load_profile("realistic")


def test_the_sim_rig_defaults_to_the_realistic_profile_and_ideal_is_selectable(robot):
    assert load_rig("sim").twin.profile == "realistic"
    assert build_emulated_robot(robot).profile.name == "realistic"
    ideal = build_emulated_robot(robot, load_rig("sim-ideal"))
    assert ideal.robot is robot                       # the description itself: exact answers
    assert not ideal.loadcell_errors.gain.any() and not ideal.marker_offsets.any()
    with pytest.raises(ConfigError, match="profiles"):
        load_profile("no-such-profile")


def test_same_seed_same_robot_other_seed_other_robot(robot, realistic):
    a, b, c = draw_asbuilt(robot, realistic, 5), draw_asbuilt(robot, realistic, 5), draw_asbuilt(robot, realistic, 6)
    assert a.as_dict() == b.as_dict()
    assert a.robot != c.robot and a.as_dict() != c.as_dict()


def test_spread_has_the_profile_magnitudes(robot, realistic):
    sp = realistic.spread
    draws = [draw_asbuilt(robot, realistic, s) for s in range(200)]
    e = np.array([[d.robot.segment_modulus(i) for i in range(2)] for d in draws]) / robot.material.youngs_modulus
    assert np.std(e) == pytest.approx(sp.youngs_modulus_rel, rel=0.15)
    r = np.array([d.robot.pitch_radii for d in draws]) - robot.tendons.pitch_radius
    assert np.std(r) == pytest.approx(sp.pitch_radius_m, rel=0.15)
    ang = np.array([[t.angle_deg for t in d.robot.tendons.routing] for d in draws])
    nominal = np.array([t.angle_deg for t in robot.tendons.routing])
    assert np.std(ang - nominal) == pytest.approx(sp.hole_angle_deg, rel=0.15)
    lengths = np.array([d.robot.segment_lengths for d in draws]) - np.array(robot.segment_lengths)
    assert np.std(lengths) == pytest.approx(sp.segment_length_m, rel=0.15)
    gains = np.array([d.loadcell_errors.gain for d in draws])
    assert np.std(gains) == pytest.approx(sp.loadcell_gain_rel, rel=0.15)
    markers = np.array([d.marker_offsets for d in draws])
    assert np.std(markers) == pytest.approx(sp.marker_offset_m, rel=0.15)
    tilt = np.degrees([np.arccos(np.clip(d.robot.base_mount.matrix()[2, 2], -1, 1)) for d in draws])
    assert 0.3 < np.median(tilt) < 3 * sp.mount_tilt_deg
    # the profile's physics reach the as-built description
    d = draws[0].robot
    assert d.tendons.friction_coefficient == realistic.friction.kinetic
    assert d.tendons.static_friction == realistic.friction.static
    assert [t.tau for t in d.material.prony] == [t.tau for t in realistic.material.prony]


def test_rebuilt_from_plain_data_in_another_process_behaves_the_same(robot):
    asbuilt = build_emulated_robot(robot)
    text = json.dumps(asbuilt.as_dict())                   # what a bag's metadata carries
    again = AsBuiltRig.from_dict(robot, json.loads(text))
    pickled = pickle.loads(pickle.dumps(asbuilt))
    t = np.array([2.0, 0.3, 0.3, 0.8, 0.3, 0.3])
    ref = asbuilt.make_twin().update(t, t=0.0)
    for other in (again, pickled):
        st = other.make_twin().update(t, t=0.0)
        np.testing.assert_allclose(st.distal_tip, ref.distal_tip, atol=1e-12)
        np.testing.assert_allclose(other.observed_tips(st)[1], asbuilt.observed_tips(ref)[1], atol=1e-12)


def test_marker_offsets_and_load_cell_errors_act_on_what_the_rig_reports(robot):
    asbuilt = build_emulated_robot(robot)
    state = asbuilt.make_twin().update(np.array([2.0, 0.3, 0.3, 0.8, 0.3, 0.3]))
    prox, dist = asbuilt.observed_tips(state)
    assert np.linalg.norm(dist - state.distal_tip) == pytest.approx(np.linalg.norm(asbuilt.marker_offsets[1]))
    assert np.linalg.norm(prox - state.proximal_tip) == pytest.approx(np.linalg.norm(asbuilt.marker_offsets[0]))
    cells = asbuilt.make_loadcells(np.random.default_rng(0))
    cells.noise_std = 0.0
    true = np.full(6, 3.0)
    measured = cells.measure(true, t=0.0)
    e = asbuilt.loadcell_errors
    np.testing.assert_allclose(measured, np.round((true * (1 + e.gain) + e.offset + e.drift(0.0)) / 1e-3) * 1e-3,
                               atol=1e-12)
    # zero drift with temperature: a slow swing of the configured amplitude
    swing = [cells.measure(true, t=t)[0] for t in np.linspace(0, e.drift_period_s, 40)]
    assert np.ptp(swing) == pytest.approx(2 * e.drift_n_per_k * e.drift_amplitude_k, abs=3e-3)


def _campaign(robot) -> Campaign:
    return Campaign(name="t", trials=[
        TrialSpec(id="c0", shape="C", direction_deg=20, peak_tension=3.0, distal_ratio=0.8, samples=96, steps=2),
        TrialSpec(id="s0", shape="S", direction_deg=200, peak_tension=3.0, distal_ratio=0.6, samples=96, steps=2),
        TrialSpec(id="c1", shape="C", direction_deg=20, peak_tension=3.0, distal_ratio=0.8, samples=96, steps=2),
    ])


def test_realistic_and_ideal_datasets_differ_as_documented_and_seeds_reproduce(robot):
    camp = _campaign(robot)
    real = build_emulated_robot(robot)
    ideal = build_emulated_robot(robot, load_rig("sim-ideal"))
    a, _ = generate(robot, camp, seed=1, asbuilt=real)
    b, _ = generate(robot, camp, seed=1, asbuilt=real)
    np.testing.assert_array_equal(a.tips, b.tips)              # same seeds: the same dataset
    np.testing.assert_array_equal(a.tensions, b.tensions)
    i, _ = generate(robot, camp, seed=1, asbuilt=ideal)
    n, _ = generate(robot, camp, seed=1)                       # no as-built: the ideal profile
    np.testing.assert_allclose(i.tips, n.tips, atol=1e-12)
    np.testing.assert_allclose(i.tensions, n.tensions, atol=1e-12)
    assert a.meta["twin_profile"] == "realistic" and i.meta["twin_profile"] == "ideal"
    assert "robot" in a.meta and "prony" not in json.dumps(a.meta)       # no ground truth in datasets
    # The same schedule on both: the realistic tips are off by mm (as-built geometry, creep, friction)
    gap = np.linalg.norm(a.tips[:, 1] - i.tips[:, 1], axis=1) * 1e3
    assert np.median(gap) > 2.0, np.median(gap)
    # the measured tensions carry the as-built cells' gain/offset errors (beyond the 0.01 N noise)
    bias = np.mean(a.tensions - i.tensions, axis=0)
    assert np.max(np.abs(bias)) > 0.01
    # trial c1 repeats c0: on the ideal twin the same tips (up to noise), on the realistic one the
    # creep history of the trials in between moves them
    c0, c1 = (i.trial_id == "c0"), (i.trial_id == "c1")
    assert np.mean(np.linalg.norm(i.tips[c0, 1] - i.tips[c1, 1], axis=1)) < 1e-3
    other, _ = generate(robot, camp, seed=1, asbuilt=draw_asbuilt(robot, real.profile, real.seed + 1))
    assert np.median(np.linalg.norm(other.tips[:, 1] - a.tips[:, 1], axis=1)) > 1e-3   # another robot


def test_sim_dataset_runs_the_rig_profile_and_ideal_on_request(tmp_path, capsys):
    import yaml

    from tdcr.cli.main import main
    from tdcr.dataset import load_dataset

    camp = tmp_path / "tiny.yaml"
    camp.write_text(yaml.safe_dump({"name": "tiny", "trials": [
        {"id": "C-000", "shape": "C", "direction_deg": 30, "peak_tension": 3.0, "samples": 40, "steps": 2}]}))
    out = {}
    for name, extra in (("default", []), ("ideal", ["--profile", "ideal"]), ("rig", ["--rig", "sim-ideal"])):
        path = tmp_path / f"{name}.npz"
        assert main(["sim", "dataset", "--out", str(path), "--campaign", str(camp), *extra]) == 0
        summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        out[name] = (summary, load_dataset(path))
    assert out["default"][0]["twin_profile"] == "realistic" == out["default"][1].meta["twin_profile"]
    assert out["ideal"][0]["twin_profile"] == "ideal" == out["rig"][0]["twin_profile"]
    np.testing.assert_allclose(out["ideal"][1].tips, out["rig"][1].tips)
    assert np.abs(out["default"][1].tips - out["ideal"][1].tips).max() > 1e-3
    assert main(["sim", "dataset", "--out", str(tmp_path / "x.npz"), "--campaign", str(camp),
                 "--profile", "nonexistent"]) == 1
    assert "profiles" in capsys.readouterr().err


def test_tendon_elasticity_and_path_feedback_reach_the_drives(robot):
    from types import SimpleNamespace

    real = build_emulated_robot(robot)
    assert real.profile.tendon_path_feedback              # on in the shipped profile (docs/twin.md)
    drives = [SimpleNamespace(stiffness=robot.actuators.tendon_stiffness, x_slack=0.0) for _ in range(6)]
    real.configure_drives(drives)
    assert [d.stiffness for d in drives] == pytest.approx(real.tendon_stiffness.tolist())
    assert np.std(real.tendon_stiffness) > 0
    state = real.make_twin().update(np.array([3.0, 0.3, 0.3, 0.3, 0.3, 0.3]))
    short = state.tendon_shortening
    # bending towards p1: its hole-to-hole path shortens by about r * angle; the opposite ones lengthen
    assert short[0] > 2e-3 and short[1] < 0 and short[2] < 0
    for _ in range(40):
        real.feed_path(drives, state)
    assert [d.x_slack for d in drives] == pytest.approx(short.tolist(), abs=1e-6)
    ideal = build_emulated_robot(robot, load_rig("sim-ideal"))
    plain = [SimpleNamespace(stiffness=robot.actuators.tendon_stiffness, x_slack=0.0) for _ in range(6)]
    ideal.configure_drives(plain)
    ideal.feed_path(plain, ideal.make_twin().update(np.array([3.0, 0.3, 0.3, 0.3, 0.3, 0.3])))
    assert all(d.x_slack == 0.0 and d.stiffness == robot.actuators.tendon_stiffness for d in plain)


def test_travel_range_pays_out_what_the_antagonists_need(robot):
    """With path feedback on, a torque-mode spool pays out the line its tendon's path gains when the
    robot bends away from it; at the campaign's strongest C peak (4.4 N on p1 and d1) that must stay
    inside actuators.travel_min, or the emulated drive faults on its software limit (CiA 402 0x607D)."""
    rig = build_emulated_robot(robot)
    twin = rig.make_twin()
    state = None
    for level in np.linspace(0.3, 4.4, 12):
        state = twin.update(np.array([level, 0.3, 0.3, level, 0.3, 0.3]))
    lengthening = -state.tendon_shortening.min()
    assert lengthening > 2e-3                                  # the effect is real ...
    assert lengthening < -robot.actuators.travel_min           # ... and the range covers it
