"""`tdcr sim solve|dataset|plot` and the dataset generator, end to end through the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from tdcr.cli.main import main
from tdcr.dataset import load_dataset
from tdcr.description import load_robot
from tdcr.physics.generator import generate
from tdcr.physics.statics import StaticModel
from tdcr.trials import Campaign, TrialSpec


def _json_line(capsys):
    out = capsys.readouterr().out.strip().splitlines()
    return json.loads(out[-1])


def test_sim_solve_prints_tips(capsys):
    assert main(["sim", "solve", "--tensions", "0,0,0,0,0,0"]) == 0
    res = _json_line(capsys)
    robot = load_robot()
    np.testing.assert_allclose(res["distal_tip"], [0, 0, robot.total_length], atol=1e-12)
    assert res["residual"] <= 1e-9
    assert main(["sim", "solve", "--tensions", "3,0.3,0.3,1,0.3,0.3", "--payload-g", "10",
                 "--tip-force", "0.01,0,0"]) == 0
    res = _json_line(capsys)
    ref = StaticModel(robot).solve(np.array([3, 0.3, 0.3, 1, 0.3, 0.3]), payload_kg=0.01,
                                   tip_force=np.array([0.01, 0, 0]))
    np.testing.assert_allclose(res["proximal_tip"], ref.tips[0], atol=1e-9)
    np.testing.assert_allclose(res["distal_tip"], ref.tips[1], atol=1e-9)


@pytest.mark.parametrize("args, message", [
    (["--tensions", "1,2,3"], "expected 6"),
    (["--tensions", "1,2,x,4,5,6"], "comma-separated numbers"),
    (["--tensions", "1,-2,3,4,5,6"], "cannot push"),
    (["--tensions", "0,0,0,0,0,0", "--tip-force", "1,2"], "expected 3"),
])
def test_sim_solve_bad_input(capsys, args, message):
    assert main(["sim", "solve", *args]) == 1
    assert message in capsys.readouterr().err


def _campaign(path):
    trials = [
        {"id": "C-000", "shape": "C", "direction_deg": 30, "peak_tension": 3.0, "samples": 40, "steps": 2},
        {"id": "S-001", "shape": "S", "direction_deg": 200, "peak_tension": 2.5, "samples": 30, "steps": 2,
         "payload_g": 20},
    ]
    path.write_text(yaml.safe_dump({"name": "tiny", "trials": trials}))
    return path


def test_sim_dataset_writes_the_tip_dataset_format(tmp_path, capsys):
    out = tmp_path / "twin.npz"
    assert main(["sim", "dataset", "--out", str(out), "--seed", "3",
                 "--campaign", str(_campaign(tmp_path / "tiny.yaml"))]) == 0
    summary = _json_line(capsys)
    ds = load_dataset(out)
    assert len(ds) == 70 == summary["samples"]
    assert ds.trials == ["C-000", "S-001"]
    assert set(ds.shape) == {"C", "S"}
    np.testing.assert_array_equal(np.unique(ds.payload_g[ds.trial_id == "S-001"]), [20.0])
    assert ds.tendon_names == load_robot().tendon_names
    assert ds.meta["source"] == "twin" and ds.meta["seed"] == 3
    # time restarts per trial at the mocap rate; quantised tensions, tips within the robot's reach
    t0 = ds.time[ds.trial_id == "C-000"]
    assert t0[0] == 0.0 and np.all(np.diff(t0) > 0)
    assert np.all(np.linalg.norm(ds.tips[:, 1], axis=1) <= load_robot().total_length + 1e-3)
    res = load_robot().loadcells.resolution
    np.testing.assert_allclose(ds.tensions / res, np.round(ds.tensions / res), atol=1e-6)


def test_generator_noise_free_matches_twin_and_seed_reproducible():
    robot = load_robot()
    camp = Campaign(name="one", trials=[TrialSpec(id="C-0", shape="C", peak_tension=2.0, samples=24, steps=2)])
    clean, _ = generate(robot, camp, noise=False, occlusion=False)
    from tdcr.physics.twin import DigitalTwin
    from tdcr.trials import tension_schedule
    twin = DigitalTwin(robot)
    sched = tension_schedule(robot, camp.trials[0])
    expect = np.array([[(s := twin.update(r)).proximal_tip, s.distal_tip] for r in sched])
    np.testing.assert_allclose(clean.tips, expect, atol=1e-9)
    np.testing.assert_allclose(clean.tensions, sched)
    a, _ = generate(robot, camp, seed=5)
    b, _ = generate(robot, camp, seed=5)
    np.testing.assert_array_equal(a.tips, b.tips)
    assert np.abs(a.tips - clean.tips).max() > 0      # noise was applied


def test_generator_drops_occluded_frames_and_keeps_counts():
    robot = load_robot()
    data = robot.model_dump(exclude={"source"})
    data["mocap"] = {**data["mocap"], "occlusion_probability": 0.05, "occlusion_frames": 4}
    from tdcr.description import parse_robot
    occl = parse_robot(data)
    camp = Campaign(name="one", trials=[TrialSpec(id="C-0", shape="C", peak_tension=2.0, samples=60, steps=2)])
    ds, stats = generate(occl, camp, seed=1)
    assert len(ds) == 60
    assert stats.dropped_occluded > 0
    # dropped frames leave gaps in the trial clock
    assert np.diff(ds.time).max() > 1.5 / robot.mocap.rate


def test_sim_plot_writes_png(tmp_path, capsys):
    out = tmp_path / "shapes.png"
    assert main(["sim", "plot", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert _json_line(capsys)["path"] == str(out)
