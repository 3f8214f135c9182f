"""The hand-written training step (handgrad) against autograd on the eager modules and loss.GeometricLoss.

The reference is the plain eager torch path: gaanet.GAANet / mlp.MLP in training mode, the paper's
loss (loss.GeometricLoss) and torch.optim.Adam, with the dropout layers swapped for the same fixed
keep factors the hand-written step uses (eager dropout draws its own random masks).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from torch import nn

from tdcr.learning.data import Normaliser
from tdcr.learning.gaanet import GAANet, GAANetConfig
from tdcr.learning.handgrad import ADAM_BETAS, ADAM_EPS, StackedLoss, hand_network
from tdcr.learning.loss import GeometricLoss, PenaltySchedule
from tdcr.learning.mlp import MLP, MLPConfig

L_P, L_D = 0.10, 0.08       # shorter than the random tips below: every penalty of eq. (5)-(7) is active


class FixedKeep(nn.Module):
    """Dropout with given keep factors (B, C, L) or (B, C): what the hand-written step drew."""

    def __init__(self):
        super().__init__()
        self.keep: torch.Tensor | None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.keep


def _eager(kind: str, cfg, seed: int, net) -> tuple[nn.Module, list[tuple[FixedKeep, int, int]]]:
    """The eager module of `seed` (training mode) with its dropout layers replaced by FixedKeep, and
    those layers with the (length, channels) of their block of handgrad's keep factors, in its order."""
    torch.manual_seed(seed)
    m = GAANet(cfg) if kind == "gaanet" else MLP(cfg)
    m.train()
    layers: list[tuple[FixedKeep, int, int]] = []
    if kind == "gaanet":
        blocks = [(blk, n, c) for blk, n, c in zip(m.encoder, net.enc_len, cfg.channels)]
        length = net.latent_len
        for i, blk in enumerate(m.decoder):
            length *= cfg.kernel_size
            blocks.append((blk, length, net.dec_in[i + 1]))
        for blk, n, c in blocks:
            blk.drop = FixedKeep()
            layers.append((blk.drop, n, c))
    else:
        mods = list(m.net)
        for i, layer in enumerate(mods):
            if isinstance(layer, nn.Dropout):
                m.net[i] = FixedKeep()
                layers.append((m.net[i], 1, mods[i - 2].out_features))
    return m, layers


def _set_keep(layers, keep: torch.Tensor | None, kind: str) -> None:
    """handgrad's (B, n) keep factors, block by block in (L, C) token order -> each layer's (B, C, L)."""
    off = 0
    for fk, n, c in layers:
        block = keep[:, off:off + n * c]
        fk.keep = block.reshape(-1, n, c).transpose(1, 2) if kind == "gaanet" else block
        off += n * c


def _normaliser() -> Normaliser:
    """Output scale that puts the untrained networks' tips (u_p ~ (0, 0, 0.12), u_d ~ (0.1, 0, 0.25) m,
    std 0.06 m) mostly, not all, beyond L_P, L_D: every penalty and its ReLU's zero region are hit."""
    return Normaliser(np.zeros(6), np.ones(6), np.array([0.0, 0.0, 0.12, 0.1, 0.0, 0.25]), np.full(6, 0.06))


@pytest.mark.parametrize("kind,cfg", [("gaanet", GAANetConfig()),
                                      ("gaanet", GAANetConfig(attention=False, residual=False)),
                                      ("gaanet", GAANetConfig(channels=(16, 32, 24), kernel_size=3, pool=3, d_k=8)),
                                      ("mlp", MLPConfig()), ("mlp", MLPConfig(hidden=(32, 16), dropout=0.2))])
def test_hand_step_is_autograd_on_the_eager_module(kind, cfg):
    """Three Adam steps with dropout and every geometric penalty active: same loss, gradients and weights."""
    seeds = [3, 7]
    norm = _normaliser()
    net = hand_network(kind, cfg.to_dict(), seeds)
    loss = StackedLoss(torch.tensor(norm.out_mean, dtype=torch.float32), torch.tensor(norm.out_std, dtype=torch.float32),
                       L_P, L_D, norm.length_scale ** 2, constraints=True)
    opt = torch.optim.Adam([net.fp.flat], lr=1e-3, betas=ADAM_BETAS, eps=ADAM_EPS, fused=True)
    w = torch.tensor([[1.0, 2.0, 0.5], [0.3, 1.0, 3.0]])
    robot = SimpleNamespace(segment_lengths=(L_P, L_D))
    refs, opts, geo = [], [], []
    for s, seed in enumerate(seeds):
        refs.append(_eager(kind, cfg, seed, net))
        opts.append(torch.optim.Adam(refs[-1][0].parameters(), lr=1e-3))
        geo.append(GeometricLoss(robot, norm, PenaltySchedule(w=tuple(w[s].tolist()))))
    gen = torch.Generator().manual_seed(1)
    for _ in range(3):
        x = torch.randn(2, 28, 6, generator=gen)
        y = torch.randn(2, 28, 6, generator=gen) * 2.0        # far tips: the penalties are non-zero
        n_drop = net.n_dropout()
        keep = None
        if n_drop:
            keep = (torch.rand(2, 28, n_drop, generator=gen) >= cfg.dropout).float() / (1 - cfg.dropout)
        mse, total = net.forward_backward(x, lambda pred, y=y: loss(pred, y, w), keep)
        grads = net.to_stacked("g")
        opt.step()
        for s in range(2):
            ref, layers = refs[s]
            if keep is not None:
                _set_keep(layers, keep[s], kind)
            pred = ref(x[s])
            ref_total, ref_mse = geo[s](pred, y[s])
            assert all(float(p) > 0 for p in geo[s].penalties(pred.detach())), "a penalty is inactive: the test would not see it"
            opts[s].zero_grad()
            ref_total.backward()
            assert float(mse[s]) == pytest.approx(float(ref_mse.detach()), rel=1e-5)
            assert float(total[s]) == pytest.approx(float(ref_total.detach()), rel=1e-5)
            for name, prm in ref.named_parameters():
                assert torch.allclose(grads[name][s], prm.grad, rtol=1e-4, atol=1e-6), name
            opts[s].step()
        got = net.to_stacked()
        for s in range(2):
            for name, prm in refs[s][0].named_parameters():
                if name == "attention.k.bias":
                    # q.(k + b) shifts every score of a query alike: softmax ignores it, so this gradient
                    # is 0 up to rounding (checked above), and Adam turns rounding noise into lr-sized steps.
                    continue
                assert torch.allclose(got[name][s], prm.detach(), rtol=1e-4, atol=1e-6), name
            for name, buf in refs[s][0].named_buffers():      # BatchNorm running statistics
                assert torch.allclose(net.bufs[name][s].float(), buf.float(), rtol=1e-4, atol=1e-6), name


def test_layout_round_trip():
    net = hand_network("gaanet", GAANetConfig().to_dict(), [0, 1])
    before = net.ref.params
    net.from_stacked(before)
    after = net.to_stacked()
    for k, v in before.items():
        assert torch.equal(after[k], v), k
