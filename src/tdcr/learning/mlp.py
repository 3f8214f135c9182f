"""The MLP baseline (paper Sec. IV-A, Fig. 3a, eq. 2): tensions -> three hidden ReLU layers -> tips."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn


@dataclass
class MLPConfig:
    n_tendons: int = 6                              # input: the m tendon tensions, normalised
    n_outputs: int = 6                              # output: [u_p, u_d], normalised
    hidden: tuple[int, ...] = (256, 256, 256)       # Sec. IV-A: "three hidden layers"
    dropout: float = 0.0                            # not in the paper; kept for a fair search
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> MLPConfig:
        d = dict(d)
        d["hidden"] = tuple(int(h) for h in d.get("hidden", cls.hidden))
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown MLP config keys {sorted(unknown)}")
        return cls(**d)


class MLP(nn.Module):
    """a^(L) = ReLU(W^(L) a^(L-1) + b^(L)) for each hidden layer (eq. 2), a linear output layer."""

    def __init__(self, cfg: MLPConfig):
        super().__init__()
        self.cfg = cfg
        layers: list[nn.Module] = []
        width = cfg.n_tendons
        for h in cfg.hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            if cfg.dropout > 0:
                layers.append(nn.Dropout(cfg.dropout))
            width = h
        layers.append(nn.Linear(width, cfg.n_outputs))
        self.net = nn.Sequential(*layers)

    def forward(self, tensions: torch.Tensor, past: torch.Tensor | None = None) -> torch.Tensor:
        return self.net(tensions)  # (B, m) -> (B, 6)

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
