"""Issue 15: a model file with a VALID checksum over broken contents is a ModelError (in `tdcr evaluate`,
in the estimator node at start-up and in load_model), never a KeyError / TypeError traceback."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tdcr.cli.main import main as tdcr
from tdcr.errors import ModelError
from tdcr.learning import artifact
from tdcr.learning.artifact import load_model, save_artifact
from tdcr.learning.data import Normaliser
from tdcr.learning.mlp import MLP, MLPConfig


def valid_model(path, robot):
    torch.manual_seed(0)
    config = MLPConfig()
    rng = np.random.default_rng(0)
    norm = Normaliser.fit(rng.uniform(0, 4.9, (50, robot.n_tendons)), rng.normal(0, 0.05, (50, 2, 3)))
    return save_artifact(path, kind="mlp", config=config.to_dict(), module=MLP(config), normaliser=norm,
                         tendon_names=robot.tendon_names, robot=robot)


def rewrite(path, change):
    """Apply `change` to the payload and store it with a correct checksum (only the contents are broken)."""
    payload = torch.load(path, weights_only=True)
    change(payload)
    payload["checksum"] = artifact._checksum(payload)
    torch.save(payload, path)
    return path


def _set(key, value):
    def change(p):
        p[key] = value
    return change


def _norm(key, value):
    def change(p):
        p["normalisation"][key] = value
    return change


BROKEN = {
    "empty_normalisation": _set("normalisation", {}),
    "tendon_names_not_a_list": _set("tendon_names", "p1,p2,p3,d1,d2,d3"),
    "tendon_names_of_numbers": _set("tendon_names", [1, 2, 3, 4, 5, 6]),
    "tendon_names_a_number": _set("tendon_names", 6),
    "in_mean_wrong_shape": _norm("in_mean", [0.0, 1.0]),
    "out_std_zero": _norm("out_std", [0.0] * 6),
    "in_std_nan": _norm("in_std", [float("nan")] * 6),
    "normalisation_strings": _norm("in_mean", ["a"] * 6),
    "robot_not_a_mapping": _set("robot", "gaanet-tdcr-v1"),
    "config_not_a_mapping": _set("config", [1, 2]),
    "history_text": lambda p: p["config"].update(history="ten"),
    "kind_number": _set("kind", 7),
    "metrics_list": _set("metrics", [1]),
    "state_dict_empty": _set("state_dict", {}),
    "config_negative_width": lambda p: p["config"].update(hidden=[-4]),
    # finite, positive and small, yet every normalised input overflows float32 (found by bench/fuzz_inputs.py)
    "in_std_tiny": _norm("in_std", [1e-40] * 6),
    "weight_nan": lambda p: next(t for t in p["state_dict"].values() if t.is_floating_point()).fill_(float("nan")),
}


@pytest.mark.parametrize("name", sorted(BROKEN))
def test_broken_contents_with_a_valid_checksum_are_a_model_error(tmp_path, robot, name):
    path = rewrite(valid_model(tmp_path / "m.pt", robot), BROKEN[name])
    with pytest.raises(ModelError, match="m.pt"):
        load_model(path, robot=robot)


def test_evaluate_reports_a_broken_model_as_an_error(tmp_path, robot, twin_dataset, capsys):
    _, data = twin_dataset
    for name in ("empty_normalisation", "tendon_names_not_a_list"):
        path = rewrite(valid_model(tmp_path / f"{name}.pt", robot), BROKEN[name])
        assert tdcr(["evaluate", "--model", str(path), "--data", str(data)]) == 1
        err = capsys.readouterr().err
        assert f"{name}.pt" in err and "Traceback" not in err and "KeyError" not in err


def test_estimator_node_refuses_a_broken_model_at_start_up(tmp_path, robot, node_process):
    path = rewrite(valid_model(tmp_path / "broken.pt", robot), BROKEN["tendon_names_not_a_list"])
    proc = node_process("tdcr.nodes.estimator", ["--ros-args", "-p", f"model:={path}"])
    assert proc.proc.wait(60) == 1
    out = proc.output()
    assert "estimator: error: model file" in out and "tendon_names" in out and "Traceback" not in out
