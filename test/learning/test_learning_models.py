"""GAANet and MLP: shapes, ablation switches, the attention of eq. (3), reproducible training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tdcr.description import load_robot
from tdcr.learning.data import make_split
from tdcr.learning.gaanet import GAANet, GAANetConfig, SelfWeightAttention
from tdcr.learning.mlp import MLP, MLPConfig
from tdcr.learning.train import TrainConfig, train_model


@pytest.mark.parametrize("cfg", [GAANetConfig(), GAANetConfig(attention=False), GAANetConfig(channels=(16, 32, 64)),
                                 GAANetConfig(history=5)])
def test_gaanet_maps_tensions_to_six_outputs(cfg):
    net = GAANet(cfg).eval()
    past = torch.randn(4, cfg.history, 6) if cfg.history else None
    assert net(torch.randn(4, 6), past).shape == (4, 6)
    # Round trip of the config, as the artefact stores it.
    assert GAANetConfig.from_dict(cfg.to_dict()) == cfg


def test_hysteresis_variant_needs_history():
    net = GAANet(GAANetConfig(history=4)).eval()
    with pytest.raises(ValueError, match="history"):
        net(torch.randn(2, 6))


def test_attention_is_eq3():
    cfg = GAANetConfig(d_k=8, residual=False)
    att = SelfWeightAttention(16, cfg)
    z = torch.randn(3, 16, 2)                                  # (B, C, L)
    tokens = z.transpose(1, 2)
    q, k, v = att.q(tokens), att.k(tokens), att.v(tokens)
    expect = torch.softmax(q @ k.transpose(1, 2) / np.sqrt(8), -1) @ v
    assert torch.allclose(att(z), expect.transpose(1, 2), atol=1e-6)


def test_no_attention_has_no_qkv():
    names = [n for n, _ in GAANet(GAANetConfig(attention=False)).named_parameters()]
    assert not any("attention" in n for n in names)


def test_mlp_three_hidden_relu_layers():
    net = MLP(MLPConfig(hidden=(32, 32, 32)))
    linears = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    assert len(linears) == 4 and sum(isinstance(m, torch.nn.ReLU) for m in net.modules()) == 3
    assert net(torch.randn(5, 6)).shape == (5, 6)


def _train(ds, seed, kind="gaanet", cfg=None):
    split = make_split(ds, "random", seed=0)
    return train_model(ds, split, load_robot(), kind=kind, model_config=(cfg or GAANetConfig(channels=(8, 16), d_k=8)).to_dict(),
                       cfg=TrainConfig(epochs=2, batch_size=28, lr=1e-3, seed=seed), progress=False)


def test_training_is_deterministic_for_a_seed(twin_dataset):
    ds, _ = twin_dataset
    a, b, c = _train(ds, 1), _train(ds, 1), _train(ds, 2)
    for k, v in a.module.state_dict().items():
        assert torch.equal(v, b.module.state_dict()[k]), k
    assert any(not torch.equal(v, c.module.state_dict()[k]) for k, v in a.module.state_dict().items())
    assert [h["val_mse"] for h in a.history] == [h["val_mse"] for h in b.history]


def test_training_lowers_the_loss(twin_dataset):
    ds, _ = twin_dataset
    split = make_split(ds, "random", seed=0)
    res = train_model(ds, split, load_robot(), kind="mlp", model_config=MLPConfig(hidden=(64, 64, 64)).to_dict(),
                      cfg=TrainConfig(epochs=3, lr=3e-3, constraints=False), progress=False)
    assert res.history[-1]["train_mse"] < 0.5 * res.history[0]["train_mse"]
    assert res.best_epoch >= 1 and np.isfinite(res.best_val_mse)
