"""Model artefacts: round trip, torch.load(weights_only=True), refusal of corrupt and foreign files."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
import yaml

from tdcr.description import load_robot
from tdcr.errors import ModelError
from tdcr.learning.artifact import load_model, robot_fingerprint, save_artifact
from tdcr.learning.data import Normaliser
from tdcr.learning.gaanet import GAANet, GAANetConfig
from tdcr.learning.mlp import MLP, MLPConfig
from tdcr.paths import config_dir


@pytest.fixture
def saved(tmp_path):
    robot = load_robot()
    torch.manual_seed(0)
    cfg = GAANetConfig(channels=(8, 16), d_k=8)
    net = GAANet(cfg).eval()
    rng = np.random.default_rng(0)
    norm = Normaliser.fit(rng.uniform(0, 4, (50, 6)), rng.normal(0, 0.05, (50, 2, 3)))
    path = save_artifact(tmp_path / "g.pt", kind="gaanet", config=cfg.to_dict(), module=net, normaliser=norm,
                         tendon_names=robot.tendon_names, robot=robot, metrics={"random": {"x": 1.0}},
                         training={"seed": 0})
    return path, net, norm, robot


def test_round_trip_predicts_like_the_trained_net(saved):
    path, net, norm, robot = saved
    model = load_model(path, robot=robot)
    assert model.kind == "gaanet" and model.tendon_names == robot.tendon_names
    assert not model.module.training
    t = np.random.default_rng(1).uniform(0, 4, (7, 6))
    with torch.no_grad():
        expect = norm.denormalise_output(net(torch.from_numpy(norm.normalise_input(t))).double().numpy())
    got = model.predict(t)
    assert got.shape == (7, 2, 3)
    assert np.allclose(got, expect, atol=1e-6)
    # the batch-1 fast path documented for the live estimator
    with torch.no_grad():
        y = model.module(model.normalise_input(torch.from_numpy(t[:1])))
    assert np.allclose(model.denormalise_output(y).numpy(), got[:1], atol=1e-5)
    assert model.metrics == {"random": {"x": 1.0}}


def test_file_loads_with_weights_only(saved):
    payload = torch.load(saved[0], weights_only=True)
    assert payload["format"] == "tdcr-model" and payload["kind"] == "gaanet"
    assert payload["robot"]["fingerprint"] == robot_fingerprint(saved[3])


def test_mlp_round_trip(tmp_path):
    robot = load_robot()
    net = MLP(MLPConfig(hidden=(16, 16, 16))).eval()
    norm = Normaliser(np.zeros(6), np.ones(6), np.zeros(6), np.ones(6))
    path = save_artifact(tmp_path / "m.pt", kind="mlp", config=net.cfg.to_dict(), module=net, normaliser=norm,
                         tendon_names=robot.tendon_names, robot=robot)
    assert load_model(path, robot=robot).predict(np.ones((2, 6))).shape == (2, 2, 3)


def test_truncated_file_refused(saved, tmp_path):
    data = saved[0].read_bytes()
    bad = tmp_path / "trunc.pt"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelError, match="corrupt"):
        load_model(bad, robot=saved[3])


def test_flipped_weight_refused_by_checksum(saved, tmp_path):
    payload = torch.load(saved[0], weights_only=True)
    key = next(iter(payload["state_dict"]))
    payload["state_dict"][key] = payload["state_dict"][key] + 1e-3   # a silently changed weight
    bad = tmp_path / "flip.pt"
    torch.save(payload, bad)
    with pytest.raises(ModelError, match="checksum"):
        load_model(bad, robot=saved[3])


def test_not_a_model_refused(tmp_path, saved):
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(ModelError, match="not a tdcr model"):
        load_model(other, robot=saved[3])
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00not a zip at all" * 10)
    with pytest.raises(ModelError, match="corrupt"):
        load_model(garbage, robot=saved[3])
    with pytest.raises(ModelError, match="does not exist"):
        load_model(tmp_path / "missing.pt", robot=saved[3])


def _robot_copy(tmp_path, edit):
    for f in ("robot.yaml", "loadcell.dbc"):
        shutil.copy(config_dir() / f, tmp_path / f)
    data = yaml.safe_load((tmp_path / "robot.yaml").read_text())
    edit(data)
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(data))
    return load_robot(tmp_path / "robot.yaml")


def test_model_of_another_robot_refused(saved, tmp_path):
    def longer(d):
        d["segments"][1]["length"] = 0.150
    other = _robot_copy(tmp_path, longer)
    with pytest.raises(ModelError, match=r"segments\.1\.length.*0\.135.*0\.15"):
        load_model(saved[0], robot=other)


def test_irrelevant_description_change_accepted(saved, tmp_path):
    def topic(d):
        d["topics"]["estimate_tips"] = "/other/tips"
    assert load_model(saved[0], robot=_robot_copy(tmp_path, topic)).kind == "gaanet"


def test_bad_input_shape_and_values(saved):
    model = load_model(saved[0], robot=saved[3])
    with pytest.raises(ModelError, match=r"\(N, 6\)"):
        model.predict(np.ones((3, 5)))
    with pytest.raises(ModelError, match="NaN"):
        model.predict(np.full((1, 6), np.nan))
