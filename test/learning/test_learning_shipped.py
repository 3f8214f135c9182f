"""The shipped report and models must come from the current twin (issue 12)."""

from __future__ import annotations

import json

import pytest

from tdcr.description import load_robot
from tdcr.learning.artifact import robot_fingerprint
from tdcr.paths import models_dir


def test_shipped_report_matches_the_current_twin():
    results = json.loads((models_dir() / "report" / "results.json").read_text())
    prov = results.get("provenance")
    assert prov is not None, "the shipped report records no provenance (twin, campaign, seeds, commit)"
    assert prov["robot_fingerprint"] == robot_fingerprint(load_robot()), \
        "models/report was made with another robot description / twin: regenerate it"
    assert len(prov["seeds"]) >= 3
    # ... and made on the current default twin (the emulated rig's profile and draw): a test may look
    # at the as-built rig (models may not).
    from tdcr.emulation.asbuilt import build_emulated_robot

    assert prov["dataset"].get("twin_fingerprint") == build_emulated_robot(load_robot()).fingerprint(), \
        "models/report was made on another twin (profile or as-built draw): regenerate it"


def test_report_records_its_provenance(twin_dataset, tmp_path):
    from tdcr.learning.protocol import ProtocolConfig, run_protocol
    from tdcr.learning.train import TrainConfig

    ds, _ = twin_dataset
    robot = load_robot()
    cfg = ProtocolConfig(splits=("random",), runs=("mlp",), prbm=False, seeds=(0, 1, 2),
                         train=TrainConfig(epochs=1), artefact_dir=tmp_path)
    res = run_protocol(ds, robot, cfg, progress=False, dataset_info={"campaign": "learning-test", "seed": 3})
    prov = res["provenance"]
    assert prov["robot_fingerprint"] == robot_fingerprint(robot) and prov["seeds"] == [0, 1, 2]
    assert prov["dataset"]["campaign"] == "learning-test" and prov["commit"]
    mlp = res["splits"]["random"]["models"]["mlp"]
    assert mlp["across_seeds"]["n_seeds"] == 3 and set(mlp["seeds"]) == {"0", "1", "2"}
    assert mlp["across_seeds"]["std_mm"] >= 0


def test_reuse_evaluates_every_kept_seed(twin_dataset, tmp_path):
    """`tdcr report --reuse` gives the same figures as the run that trained the artefacts, across seeds too."""
    from tdcr.learning.protocol import ProtocolConfig, run_protocol
    from tdcr.learning.train import TrainConfig

    ds, _ = twin_dataset
    robot = load_robot()
    cfg = ProtocolConfig(splits=("random",), runs=("mlp",), prbm=False, seeds=(0, 1, 2),
                         train=TrainConfig(epochs=1), artefact_dir=tmp_path)
    first = run_protocol(ds, robot, cfg, progress=False)["splits"]["random"]["models"]["mlp"]
    again = run_protocol(ds, robot, ProtocolConfig(**{**cfg.__dict__, "reuse": True}),
                         progress=False)["splits"]["random"]["models"]["mlp"]
    assert again["metrics"]["all"]["overall"]["mean_mm"] == pytest.approx(first["metrics"]["all"]["overall"]["mean_mm"])
    assert again["across_seeds"]["n_seeds"] == 3
    assert again["across_seeds"]["mean_mm"] == pytest.approx(first["across_seeds"]["mean_mm"])
