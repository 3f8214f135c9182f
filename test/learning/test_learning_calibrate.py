"""`tdcr calibrate`: the statics fit recovers a known as-built departure from the description."""

from __future__ import annotations

import json

import numpy as np

from tdcr.cli.main import main
from tdcr.dataset import TipDataset, save_dataset
from tdcr.description import load_robot
from tdcr.learning.calibrate import apply, start_vector
from tdcr.physics.statics import StaticModel


def _dataset(robot, n: int = 36) -> TipDataset:
    rng = np.random.default_rng(0)
    t = rng.uniform(0.3, 4.5, (n, 6))
    model = StaticModel(robot)
    tips = np.stack([model.to_base(model.solve(row).tips[:2]) for row in t])     # tdcr_base, through the mount
    trial = np.array([f"t{k % 6}" for k in range(n)])
    return TipDataset(time=np.arange(n) / 120, tensions=t, tips=tips, trial_id=trial, shape=np.full(n, "P"),
                      payload_g=np.zeros(n), tendon_names=list(robot.tendon_names), meta={"source": "test"})


def test_calibrate_recovers_a_stiffer_segment_and_an_offset_hole(tmp_path, capsys):
    nominal = load_robot()
    x = start_vector(nominal)
    x[1] += np.log(1.4)                      # distal segment 40 % stiffer than its CAD material
    x[2 + 6 + 3] += 6.0                      # hole of d1 6 deg off
    x[2 + 12] += 0.003                       # base clamp 3 mm off along x
    truth = apply(nominal, x)
    data = save_dataset(_dataset(truth), tmp_path / "asbuilt.npz")
    out = tmp_path / "robot.calibrated.yaml"
    rc = main(["calibrate", "--data", str(data), "--out", str(out), "--samples", "36", "--quiet",
               "--friction-trials", "0"])
    assert rc == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["start_mean_tip_error_mm"] > 1.0 and info["fitted_mean_tip_error_mm"] < 0.2
    fitted = load_robot(out)                 # a valid description, readable as any robot file
    assert abs(fitted.segment_modulus(1) / truth.segment_modulus(1) - 1) < 0.05
    assert abs(fitted.tendons.routing[3].angle_deg - truth.tendons.routing[3].angle_deg) < 1.0
    assert abs(fitted.base_mount.translation[0] - truth.base_mount.translation[0]) < 3e-4


def test_calibrate_friction_fits_the_loading_history():
    """Stage 2: a robot with more hole friction and an actuation-path wrap than its description, seen
    over pull-and-release trials; the fit over whole trials brings the tips close."""
    from tdcr.learning.calibrate import calibrate_friction, with_friction
    from tdcr.learning.physics_base import physics_by_trial

    nominal = load_robot()
    truth = with_friction(nominal, 0.15, 1.0, 45.0)
    rows, trial = [], []
    for k, (a, b) in enumerate([(0, 3), (1, 4), (2, 5), (0, 4)]):
        up = np.full((40, 6), 0.3)
        up[:, a] = np.linspace(0.3, 3.5, 40)
        up[:, b] = np.linspace(0.3, 2.0, 40)
        rows.append(np.concatenate([up, up[::-1]]))
        trial += [f"t{k}"] * 80
    t = np.concatenate(rows)
    trial = np.array(trial)
    time_s = np.arange(len(t)) / 120
    tips = physics_by_trial(truth, t, trial, time_s)
    ds = TipDataset(time=time_s, tensions=t, tips=tips, trial_id=trial, shape=np.full(len(t), "C"),
                    payload_g=np.zeros(len(t)), tendon_names=list(nominal.tendon_names), meta={})
    res = calibrate_friction(nominal, ds, trials=4, max_evaluations=40)
    i = res.info
    assert i["start_mean_tip_error_mm"] > 2.0
    assert i["fitted_mean_tip_error_mm"] < 0.25 * i["start_mean_tip_error_mm"]
    assert res.robot.tendons.actuation_wrap_deg > 10.0          # the path the load cells do not see


def test_friction_and_joint_stages_fit_every_trial_by_default():
    """Each paper trial pulls along one direction, so a tendon's hole is seen by the few trials that
    pull near it: fitted on 8 of 36 trials the realistic twin's d1 came out 9.8 deg off (docs/models.md,
    "The demo's 3 mm"). The default is now every trial; a count still picks that many, spread over
    shapes and payloads; the CLI takes `all`."""
    import argparse

    import pytest

    from tdcr.cli.learn import _count_or_all
    from tdcr.learning.calibrate import calibrate_friction, pick_trials

    nominal = load_robot()
    n_trials, rows = 12, 10
    t = np.full((n_trials * rows, 6), 0.3)
    for k in range(n_trials):
        t[k * rows:(k + 1) * rows, k % 6] = np.linspace(0.3, 2.0, rows)
    trial = np.repeat([f"t{k:02d}" for k in range(n_trials)], rows)
    shape = np.where(np.arange(n_trials * rows) // rows % 2 == 0, "C", "S")
    payload = np.where(np.arange(n_trials * rows) // rows % 3 == 0, 10.0, 0.0)
    model = StaticModel(nominal)
    tips = np.stack([model.to_base(model.solve(row).tips[:2]) for row in t])
    ds = TipDataset(time=np.arange(len(t)) / 120, tensions=t, tips=tips, trial_id=trial, shape=shape,
                    payload_g=payload, tendon_names=list(nominal.tendon_names), meta={})
    assert sorted(pick_trials(ds, None, seed=0)) == sorted(ds.trials)
    few = pick_trials(ds, 4, seed=0)
    assert len(few) == 4 and len({(shape[trial == f][0], payload[trial == f][0] > 0) for f in few}) == 4
    res = calibrate_friction(nominal, ds, max_evaluations=1)          # one evaluation: only which trials
    assert sorted(res.info["trials"]) == sorted(ds.trials)
    assert res.info["samples"] == len(ds)
    assert _count_or_all("all") is None and _count_or_all("8") == 8 and _count_or_all("0") == 0
    with pytest.raises(argparse.ArgumentTypeError):
        _count_or_all("-1")
    with pytest.raises(argparse.ArgumentTypeError):
        _count_or_all("some")


def test_joint_stage_recovers_a_planted_creep():
    """Stage 3 with creep: a backbone that relaxes 20 % with a 1.5 s retardation, held pulls of 2 s; the
    fit over whole trials (their times drive the creep) finds the fraction and the time."""
    from tdcr.learning.calibrate import calibrate_friction, with_creep, with_friction
    from tdcr.learning.physics_base import physics_by_trial

    nominal = with_friction(load_robot(), 0.05, 1.0, 0.0)
    truth = with_creep(nominal, 0.2, 1.5)
    rows, trial = [], []
    for k, (a, b) in enumerate([(0, 3), (1, 4), (2, 5)]):
        up = np.full((24, 6), 0.3)
        up[:8, a], up[:8, b] = np.linspace(0.3, 3.0, 8), np.linspace(0.3, 2.0, 8)
        up[8:, a], up[8:, b] = 3.0, 2.0                  # held: the backbone creeps
        rows.append(up)
        trial += [f"t{k}"] * len(up)
    t = np.concatenate(rows)
    trial = np.array(trial)
    time_s = np.tile(np.arange(24) / 12.0, 3)             # 2 s per trial, each from rest
    tips = physics_by_trial(truth, t, trial, time_s)
    ds = TipDataset(time=time_s, tensions=t, tips=tips, trial_id=trial, shape=np.full(len(t), "C"),
                    payload_g=np.zeros(len(t)), tendon_names=list(nominal.tendon_names), meta={})
    res = calibrate_friction(nominal, ds, rows_per_trial=24, max_evaluations=150, statics=True, creep=True)
    p = res.info["parameters"]
    assert res.info["start_mean_tip_error_mm"] > 1.0
    assert res.info["fitted_mean_tip_error_mm"] < 0.3 * res.info["start_mean_tip_error_mm"]
    assert abs(p["creep_fraction"] - 0.2) < 0.06
    assert 0.8 < 10 ** p["creep_log10_tau_s"] < 3.0
    assert res.robot.material.prony and res.robot.material.prony[0].fraction == p["creep_fraction"]
