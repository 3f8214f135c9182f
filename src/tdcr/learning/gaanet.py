"""GAANet, the geometric-aware attention network (paper Sec. IV-B, Fig. 3b), in PyTorch.

Read next to the paper (../shared/seeds/000_*, Sec. IV-B):

    tensions T (B, m)                        m = 6 tendon tensions, normalised
      -> Encoder: [Conv1d k=2 -> BatchNorm -> ReLU -> Dropout(0.1) -> MaxPool] x len(channels)
      -> SelfWeightAttention: softmax(Q K^T / sqrt(d_k)) V in the latent space        (eq. 3)
      -> Decoder: [ConvTranspose1d -> BatchNorm -> ReLU -> Dropout] mirrored on the encoder
      -> flatten -> Linear -> [u_p, u_d] (B, 6), normalised tip positions

The network sees the tensions as a 1-channel sequence of length m in tendon order (p1 p2 p3 d1 d2 d3),
so the 1x2 kernels see neighbouring tendons. The geometric loss (eq. 4-7, Algorithm 1) is in loss.py;
training in train.py. The loss, not the network, knows the robot (L_p, L_d).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
from torch import nn
from torch.nn import functional as F


@dataclass
class GAANetConfig:
    n_tendons: int = 6            # m, input length: one position of the sequence per tendon (eq. 1, T in R^m)
    n_outputs: int = 6            # [u_p, u_d]: two tip positions x 3 (Sec. II)
    channels: tuple[int, ...] = (64, 128)  # encoder widths, one conv block each; the decoder mirrors them
    kernel_size: int = 2          # Sec. IV-B: "the convolution kernel size is 1 x 2"
    dropout: float = 0.1          # Sec. IV-B: "dropout (with a rate of 0.1)"
    pool: int = 2                 # Sec. IV-B: max-pooling after each conv layer (ceil mode: 6 -> 3 -> 2)
    d_k: int = 128                # width of Q and K (the d_k of eq. 3); V keeps the latent width
    attention: bool = True        # the self-weight attention; False for the ablation of Tables II/III
    residual: bool = True         # latent + attention(latent). Not stated in the paper; standard since
                                  # Vaswani et al. 2017, it keeps the latent when the weights are flat
    history: int = 0              # >0: the hysteresis-aware variant (a GRU over this many past samples)
    history_stride: int = 4       # samples between two history steps: 16 x 4 spans ~0.5 s at 120 Hz, back
                                  # past a staircase hold to the last ramp (pull or release)
    gru_hidden: int = 64          # width of that GRU's state
    extra: dict = field(default_factory=dict)  # free-form notes stored with the artefact

    def to_dict(self) -> dict:
        d = asdict(self)
        d["channels"] = list(self.channels)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> GAANetConfig:
        d = dict(d)
        d["channels"] = tuple(int(c) for c in d.get("channels", cls.channels))
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown GAANet config keys {sorted(unknown)}")
        return cls(**d)


class EncoderBlock(nn.Module):
    """Conv (k=2) -> BN -> ReLU -> dropout -> max-pool (Sec. IV-B, encoder)."""

    def __init__(self, c_in: int, c_out: int, cfg: GAANetConfig):
        super().__init__()
        # Explicit right zero-pad so an even kernel keeps the length ("same"), before pooling halves it.
        self.pad = nn.ZeroPad1d((0, cfg.kernel_size - 1))
        self.conv = nn.Conv1d(c_in, c_out, cfg.kernel_size, bias=False)  # BN carries the bias
        self.bn = nn.BatchNorm1d(c_out)
        self.drop = nn.Dropout(cfg.dropout)
        self.pool = nn.MaxPool1d(cfg.pool, ceil_mode=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, C_in, L)
        x = self.conv(self.pad(x))                       # (B, C_out, L)
        x = self.drop(F.relu(self.bn(x)))                # (B, C_out, L)
        return self.pool(x)                              # (B, C_out, ceil(L / 2))


class SelfWeightAttention(nn.Module):
    """Scaled dot-product self-attention over the latent positions, eq. (3)."""

    def __init__(self, width: int, cfg: GAANetConfig):
        super().__init__()
        self.q = nn.Linear(width, cfg.d_k)
        self.k = nn.Linear(width, cfg.d_k)
        self.v = nn.Linear(width, width)
        self.scale = 1.0 / math.sqrt(cfg.d_k)
        self.residual = cfg.residual

    def forward(self, z: torch.Tensor) -> torch.Tensor:                     # (B, C, L) latent
        tokens = z.transpose(1, 2)                                          # (B, L, C)
        q, k, v = self.q(tokens), self.k(tokens), self.v(tokens)            # (B, L, d_k) x2, (B, L, C)
        weights = torch.softmax(q @ k.transpose(1, 2) * self.scale, dim=-1)  # (B, L, L), eq. (3)
        out = weights @ v                                                   # (B, L, C)
        if self.residual:
            out = out + tokens
        return out.transpose(1, 2)                                          # (B, C, L)


class DecoderBlock(nn.Module):
    """Transposed conv (k=2, stride 2: doubles the length) -> BN -> ReLU -> dropout (Sec. IV-B, decoder)."""

    def __init__(self, c_in: int, c_out: int, cfg: GAANetConfig):
        super().__init__()
        self.deconv = nn.ConvTranspose1d(c_in, c_out, cfg.kernel_size, stride=cfg.pool, bias=False)
        self.bn = nn.BatchNorm1d(c_out)
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, C_in, L)
        return self.drop(F.relu(self.bn(self.deconv(x))))  # (B, C_out, 2 L) for kernel = stride = 2


class TensionHistory(nn.Module):
    """Beyond the paper (its Sec. VI future work): a GRU over the recent tension history.

    Tendon friction makes the tip depend on whether a tendon was last pulled or released, which the
    current tensions alone cannot tell; the GRU's last state carries that direction information.
    """

    def __init__(self, cfg: GAANetConfig):
        super().__init__()
        self.gru = nn.GRU(cfg.n_tendons, cfg.gru_hidden, batch_first=True)

    def forward(self, past: torch.Tensor) -> torch.Tensor:  # (B, H, m), oldest first, normalised
        _, h = self.gru(past)                                # h: (1, B, hidden)
        return h[0]                                          # (B, hidden)


def _latent_length(cfg: GAANetConfig) -> int:
    n = cfg.n_tendons
    for _ in cfg.channels:
        n = math.ceil(n / cfg.pool)
    return n


class GAANet(nn.Module):
    """Tensions (B, m) -> normalised tip positions (B, 6); with cfg.history, also the past (B, H, m)."""

    def __init__(self, cfg: GAANetConfig):
        super().__init__()
        if not cfg.channels:
            raise ValueError("GAANet needs at least one encoder block (channels)")
        self.cfg = cfg
        widths = (1, *cfg.channels)
        self.encoder = nn.Sequential(*[EncoderBlock(a, b, cfg) for a, b in zip(widths[:-1], widths[1:])])
        latent = cfg.channels[-1]
        self.attention = SelfWeightAttention(latent, cfg) if cfg.attention else nn.Identity()
        # Decoder "structured symmetrically to the encoder": widths back down, the last block keeps
        # the first encoder width.
        down = (*reversed(cfg.channels), cfg.channels[0])
        self.decoder = nn.Sequential(*[DecoderBlock(a, b, cfg) for a, b in zip(down[:-1], down[1:])])
        length = _latent_length(cfg) * cfg.pool ** len(cfg.channels)
        self.history = TensionHistory(cfg) if cfg.history > 0 else None
        flat = cfg.channels[0] * length + (cfg.gru_hidden if self.history is not None else 0)
        self.head = nn.Linear(flat, cfg.n_outputs)  # "flattened and passed through a fully connected layer"

    def forward(self, tensions: torch.Tensor, past: torch.Tensor | None = None) -> torch.Tensor:
        x = tensions.unsqueeze(1)          # (B, 1, m): one channel, tendons along the sequence
        z = self.encoder(x)                # (B, C_latent, L_latent), e.g. (B, 128, 2)
        z = self.attention(z)              # (B, C_latent, L_latent), eq. (3)
        y = self.decoder(z)                # (B, C_0, L_latent * 2^blocks), e.g. (B, 64, 8)
        y = y.flatten(1)                   # (B, C_0 * L)
        if self.history is not None:
            if past is None:
                raise ValueError("this hysteresis-aware GAANet needs the tension history (B, H, m)")
            y = torch.cat([y, self.history(past)], dim=1)  # (B, C_0 * L + hidden)
        return self.head(y)                # (B, 6) normalised [u_p, u_d]

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
