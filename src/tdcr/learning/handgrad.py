"""Hand-written forward and backward of the seed-stacked GAANet and MLP: one training step, no autograd.

Why: the networks are tiny (GAANet ~120 k parameters on 6-long sequences, batch 28), so an autograd
step is all framework overhead: ~300 recorded ops, their backward nodes and an Adam over 30 tensors
(profiled: 4.9 ms per GAANet step on an idle core, of which the matmuls are 0.7 ms). Here one step is
~100 plain tensor ops under no_grad, the gradients are written straight into one flat buffer, and one
fused Adam (torch.optim.Adam, fused=True) updates one flat parameter tensor that holds every weight of
every seed (Adam is element-wise, so S seeds in one tensor are S independent Adams).

The maths is that of stacked.py (the networks of gaanet.py / mlp.py, seed axis first) and of
loss.GeometricLoss; only the layout of the weights is chosen for the matmuls:
  * encoder conv i (1 x k, right zero-pad):   W (S, k C_in, C_out),  row j C_in + c_in = w[c_out, c_in, j]
  * attention (eq. 3): Q | K | V in one product, W (S, C, 2 d_k + C), b (S, 2 d_k + C)
  * decoder deconv i (stride = kernel = k):   W (S, C_in, k C_out),  column j C_out + c_out = w[c_in, c_out, j]
  * head: W (S, L C_0, 6), row l C_0 + c = weight[o, c L + l] (torch flattens (C, L))
`to_stacked` / `from_stacked` convert to and from stacked.py's parameter dicts (the eager modules'
names and shapes), so validation, export and every loader are unchanged.
Backward formulas: BatchNorm (training mode) dh = gamma rstd (dy - mean(dy) - xhat mean(dy xhat));
ReLU and dropout fold into one mask r = (y > 0) m / (1 - p); max-pool routes the gradient to the
arg-max (ties only occur at zeros, whose mask is 0); softmax dA -> A (dA - sum(A dA)).
test_learning_handgrad.py checks gradients and Adam steps against autograd on the eager modules.
"""

from __future__ import annotations

import math

import torch

from tdcr.learning.gaanet import GAANetConfig
from tdcr.learning.mlp import MLPConfig
from tdcr.learning.stacked import BN_EPS, BN_MOMENTUM, Params, StackedGAANet, StackedMLP

ADAM_BETAS = (0.9, 0.999)   # torch.optim.Adam defaults (the paper names Adam, no other settings)
ADAM_EPS = 1e-8


class FlatParams:
    """Named views into one flat parameter tensor and one flat gradient tensor of the same layout."""

    def __init__(self, shapes: dict[str, tuple[int, ...]]):
        self.shapes = shapes
        total = sum(math.prod(s) for s in shapes.values())
        self.flat = torch.zeros(total, requires_grad=True)      # the leaf Adam updates in place
        self.grad = torch.zeros(total)
        self.flat.grad = self.grad                               # Adam reads it; never zeroed (overwritten)
        data = self.flat.detach()
        self.p: dict[str, torch.Tensor] = {}
        self.g: dict[str, torch.Tensor] = {}
        off = 0
        for name, shape in shapes.items():
            n = math.prod(shape)
            self.p[name] = data[off:off + n].view(shape)
            self.g[name] = self.grad[off:off + n].view(shape)
            off += n


class _Batchnorm:
    """Training-mode BatchNorm1d over the rows of (S, N, C) per seed and channel, with its backward."""

    @staticmethod
    def forward(h: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor, rm: torch.Tensor,
                rv: torch.Tensor, nbt: torch.Tensor) -> tuple[torch.Tensor, tuple]:
        n = h.shape[1]
        # two-pass statistics from sums (torch.var_mean over dim 1 is 10x slower at these shapes)
        mean = h.sum(1, keepdim=True).mul_(1.0 / n)                             # (S, 1, C)
        xc = h - mean
        var = xc.square().sum(1, keepdim=True).mul_(1.0 / n)                    # biased, as BatchNorm1d
        rstd = var.add(BN_EPS).rsqrt_()
        xhat = xc.mul_(rstd)
        y = torch.addcmul(beta[:, None], xhat, gamma[:, None])
        # running statistics as torch: momentum 0.1, the unbiased batch variance
        rm.mul_(1 - BN_MOMENTUM).add_(mean[:, 0], alpha=BN_MOMENTUM)
        rv.mul_(1 - BN_MOMENTUM).add_(var[:, 0], alpha=BN_MOMENTUM * n / max(1, n - 1))
        nbt.add_(1)
        return y, (xhat, rstd, gamma)

    @staticmethod
    def backward(dy: torch.Tensor, saved: tuple, dgamma: torch.Tensor, dbeta: torch.Tensor) -> torch.Tensor:
        xhat, rstd, gamma = saved
        n = dy.shape[1]
        torch.sum(dy, 1, out=dbeta)
        torch.sum(dy * xhat, 1, out=dgamma)
        # dh = gamma rstd (dy - dbeta / N - xhat dgamma / N)
        t = torch.addcmul(dbeta[:, None], xhat, dgamma[:, None]).mul_(-1.0 / n).add_(dy)
        return t.mul_(gamma[:, None] * rstd)


def _mask(y: torch.Tensor, keep: torch.Tensor | None) -> torch.Tensor:
    """ReLU and dropout as one factor: relu(y) * keep = y * r with r = (y > 0) keep.

    (y > 0) as max(sign(y), 0): a bool -> float conversion costs 5x more at these sizes."""
    r = y.sign().clamp_(min=0)
    return r if keep is None else r.mul_(keep)


class _ThroughStacked:
    """Evaluation and export of a hand-trained stack go through stacked.py's function (`self.ref`),
    with the weights converted by the subclass's `to_stacked`."""

    def eval_forward(self, x: torch.Tensor) -> torch.Tensor:
        """Eval-mode outputs (running statistics, no dropout) through stacked.py's function."""
        with torch.inference_mode():
            pred, _ = self.ref.forward(self.to_stacked(), self.bufs, x, False)
        return pred

    def export(self, s: int):
        return self.ref.export(self.to_stacked(), self.bufs, s)


class HandGAANet(_ThroughStacked):
    """S stacked GAANets (no tension history, decoder kernel = stride) with a hand-written step."""

    def __init__(self, cfg: GAANetConfig, seeds: list[int]):
        if not supports_gaanet(cfg):
            raise ValueError("the hand-written step covers GAANet without history and with kernel = pool")
        self.cfg = cfg
        self.S = len(seeds)
        self.ref = StackedGAANet(cfg, seeds)                  # the seeds' initial weights, stacked.py layout
        self.n_enc = len(cfg.channels)
        self.k = cfg.kernel_size
        self.pool = cfg.pool
        self.enc_len = []
        length = cfg.n_tendons
        for _ in cfg.channels:
            self.enc_len.append(length)
            length = -(-length // cfg.pool)
        self.latent_len = length
        self.dec_in = (*reversed(cfg.channels), cfg.channels[0])
        self.out_len = length * self.k ** self.n_enc
        self.fp = FlatParams(self._shapes())
        self.bufs = {k: v.clone() for k, v in self.ref.bufs.items()}
        self.from_stacked(self.ref.params)

    # -- layout -----------------------------------------------------------------------------------
    def _shapes(self) -> dict[str, tuple[int, ...]]:
        cfg, S, k = self.cfg, self.S, self.k
        shapes: dict[str, tuple[int, ...]] = {}
        widths = (1, *cfg.channels)
        for i in range(self.n_enc):
            shapes[f"enc{i}.w"] = (S, k * widths[i], widths[i + 1])
            shapes[f"enc{i}.g"] = (S, widths[i + 1])
            shapes[f"enc{i}.b"] = (S, widths[i + 1])
        c = cfg.channels[-1]
        if cfg.attention:
            shapes["att.w"] = (S, c, 2 * cfg.d_k + c)
            shapes["att.b"] = (S, 2 * cfg.d_k + c)
        for i in range(self.n_enc):
            shapes[f"dec{i}.w"] = (S, self.dec_in[i], k * self.dec_in[i + 1])
            shapes[f"dec{i}.g"] = (S, self.dec_in[i + 1])
            shapes[f"dec{i}.b"] = (S, self.dec_in[i + 1])
        shapes["head.w"] = (S, self.out_len * cfg.channels[0], cfg.n_outputs)
        shapes["head.b"] = (S, cfg.n_outputs)
        return shapes

    @torch.no_grad()
    def from_stacked(self, params: Params) -> None:
        p, cfg, S = self.fp.p, self.cfg, self.S
        for i in range(self.n_enc):
            w = params[f"encoder.{i}.conv.weight"]                               # (S, C_out, C_in, k)
            p[f"enc{i}.w"].copy_(w.permute(0, 3, 2, 1).reshape(S, -1, w.shape[1]))
            p[f"enc{i}.g"].copy_(params[f"encoder.{i}.bn.weight"])
            p[f"enc{i}.b"].copy_(params[f"encoder.{i}.bn.bias"])
        if cfg.attention:
            p["att.w"].copy_(torch.cat([params[f"attention.{n}.weight"] for n in "qkv"], 1).transpose(1, 2))
            p["att.b"].copy_(torch.cat([params[f"attention.{n}.bias"] for n in "qkv"], 1))
        for i in range(self.n_enc):
            w = params[f"decoder.{i}.deconv.weight"]                             # (S, C_in, C_out, k)
            p[f"dec{i}.w"].copy_(w.permute(0, 1, 3, 2).reshape(S, w.shape[1], -1))
            p[f"dec{i}.g"].copy_(params[f"decoder.{i}.bn.weight"])
            p[f"dec{i}.b"].copy_(params[f"decoder.{i}.bn.bias"])
        hw = params["head.weight"]                                               # (S, 6, C_0 L)
        c0 = cfg.channels[0]
        p["head.w"].copy_(hw.reshape(S, -1, c0, self.out_len).transpose(2, 3).reshape(S, -1, self.out_len * c0)
                          .transpose(1, 2))
        p["head.b"].copy_(params["head.bias"])

    @torch.no_grad()
    def to_stacked(self, which: str = "p") -> Params:
        """stacked.py's parameter dict (eager names and shapes) of the parameters ('p') or gradients ('g')."""
        src = self.fp.p if which == "p" else self.fp.g
        cfg, S, k = self.cfg, self.S, self.k
        out: Params = {}
        widths = (1, *cfg.channels)
        for i in range(self.n_enc):
            out[f"encoder.{i}.conv.weight"] = (src[f"enc{i}.w"].reshape(S, k, widths[i], widths[i + 1])
                                               .permute(0, 3, 2, 1).contiguous())
            out[f"encoder.{i}.bn.weight"] = src[f"enc{i}.g"].clone()
            out[f"encoder.{i}.bn.bias"] = src[f"enc{i}.b"].clone()
        if cfg.attention:
            w = src["att.w"].transpose(1, 2)
            b = src["att.b"]
            d = cfg.d_k
            for name, a, z in (("q", 0, d), ("k", d, 2 * d), ("v", 2 * d, w.shape[1])):
                out[f"attention.{name}.weight"] = w[:, a:z].contiguous()
                out[f"attention.{name}.bias"] = b[:, a:z].clone()
        for i in range(self.n_enc):
            c_in, c_out = self.dec_in[i], self.dec_in[i + 1]
            out[f"decoder.{i}.deconv.weight"] = (src[f"dec{i}.w"].reshape(S, c_in, k, c_out)
                                                 .permute(0, 1, 3, 2).contiguous())
            out[f"decoder.{i}.bn.weight"] = src[f"dec{i}.g"].clone()
            out[f"decoder.{i}.bn.bias"] = src[f"dec{i}.b"].clone()
        c0 = cfg.channels[0]
        hw = src["head.w"].transpose(1, 2).reshape(S, -1, self.out_len, c0).transpose(2, 3)
        out["head.weight"] = hw.reshape(S, -1, c0 * self.out_len).contiguous()
        out["head.bias"] = src["head.b"].clone()
        return out

    # -- one step ---------------------------------------------------------------------------------
    def n_dropout(self) -> int:
        """Dropout units per sample (one keep factor each, drawn per step)."""
        if self.cfg.dropout <= 0:
            return 0
        n = sum(length * c for length, c in zip(self.enc_len, self.cfg.channels))
        length = self.latent_len
        for i in range(self.n_enc):
            length *= self.k
            n += length * self.dec_in[i + 1]
        return n

    @torch.no_grad()
    def forward_backward(self, x: torch.Tensor, dloss, keep: torch.Tensor | None):
        """x (S, B, m) -> writes the gradient of the loss into self.fp.grad; returns dloss's extras.

        `dloss(pred) -> (dpred, extras)` is the loss's own gradient wrt the (S, B, 6) outputs;
        `keep` (S, B, n_dropout()) the dropout factors (0 or 1 / (1 - p)), or None without dropout.
        """
        cfg, p, g, bufs, S, k = self.cfg, self.fp.p, self.fp.g, self.bufs, self.S, self.k
        B = x.shape[1]
        saved = []
        off = 0

        def take(length: int, c: int) -> torch.Tensor | None:
            nonlocal off
            if keep is None:
                return None
            part = keep[:, :, off:off + length * c].reshape(S, B * length, c)
            off += length * c
            return part

        h = x.unsqueeze(-1)                                                     # (S, B, L, 1)
        for i in range(self.n_enc):
            length, c_in = h.shape[2], h.shape[3]
            u = h.new_zeros(S, B, length, k, c_in)                              # right zero-pad, k shifts
            for j in range(k):
                u[:, :, :length - j, j] = h[:, :, j:]
            u = u.reshape(S, B * length, k * c_in)
            z = torch.bmm(u, p[f"enc{i}.w"])                                    # (S, B L, C_out)
            nm = f"encoder.{i}.bn"
            y, bn = _Batchnorm.forward(z, p[f"enc{i}.g"], p[f"enc{i}.b"], bufs[f"{nm}.running_mean"],
                                       bufs[f"{nm}.running_var"], bufs[f"{nm}.num_batches_tracked"])
            r = _mask(y, take(length, y.shape[2]))
            a = y.mul_(r).reshape(S, B, length, -1)
            out_len = -(-length // self.pool)
            extra = out_len * self.pool - length
            if extra:
                a = torch.cat([a, a.new_full((S, B, extra, a.shape[3]), float("-inf"))], 2)
            a = a.reshape(S, B, out_len, self.pool, -1)
            if self.pool == 2:        # max of two: a float selector (Tensor.max with indices is 6x slower)
                a0, a1 = a[:, :, :, 0], a[:, :, :, 1]
                hp = torch.maximum(a0, a1)
                arg = (a0 - a1).sign_().clamp_(min=0)        # 1 where a0 wins; ties only at masked zeros
            else:
                hp, arg = a.max(3)                                              # ceil-mode max-pool
            saved.append((u, bn, r, arg, length))
            h = hp
        z_lat = h.reshape(S, B * self.latent_len, -1)                           # (S, B L, C) tokens
        if cfg.attention:
            d = cfg.d_k
            qkv = torch.baddbmm(p["att.b"][:, None], z_lat, p["att.w"])          # (S, B L, 2 d_k + C)
            q = qkv[..., :d].reshape(S * B, self.latent_len, d)
            kk = qkv[..., d:2 * d].reshape(S * B, self.latent_len, d)
            v = qkv[..., 2 * d:].reshape(S * B, self.latent_len, -1)
            att = torch.softmax(torch.bmm(q, kk.transpose(1, 2)).mul_(1.0 / math.sqrt(d)), -1)   # eq. (3)
            h = torch.bmm(att, v).reshape(S, B * self.latent_len, -1)
            if cfg.residual:
                h = h.add_(z_lat)
        else:
            h = z_lat
        dec_saved = []
        length = self.latent_len
        for i in range(self.n_enc):
            c_out = self.dec_in[i + 1]
            z = torch.bmm(h, p[f"dec{i}.w"]).reshape(S, B * length * k, c_out)  # position l k + j
            length *= k
            nm = f"decoder.{i}.bn"
            y, bn = _Batchnorm.forward(z, p[f"dec{i}.g"], p[f"dec{i}.b"], bufs[f"{nm}.running_mean"],
                                       bufs[f"{nm}.running_var"], bufs[f"{nm}.num_batches_tracked"])
            r = _mask(y, take(length, c_out))
            dec_saved.append((h, bn, r))
            h = y.mul_(r)                                                       # (S, B L, C_out) tokens
        flat = h.reshape(S, B, -1)                                              # (S, B, L C_0)
        pred = torch.baddbmm(p["head.b"][:, None], flat, p["head.w"])           # (S, B, 6)
        dpred, extras = dloss(pred)

        # -- backward ---------------------------------------------------------------------------
        torch.bmm(flat.transpose(1, 2), dpred, out=g["head.w"])
        torch.sum(dpred, 1, out=g["head.b"])
        dh = torch.bmm(dpred, p["head.w"].transpose(1, 2))                      # (S, B, L C_0)
        length = self.out_len
        for i in reversed(range(self.n_enc)):
            h_in, bn, r = dec_saved[i]
            c_out = self.dec_in[i + 1]
            dy = dh.reshape(S, B * length, c_out).mul_(r)
            dz = _Batchnorm.backward(dy, bn, g[f"dec{i}.g"], g[f"dec{i}.b"])
            length //= k
            dz = dz.reshape(S, B * length, k * c_out)
            torch.bmm(h_in.transpose(1, 2), dz, out=g[f"dec{i}.w"])
            dh = torch.bmm(dz, p[f"dec{i}.w"].transpose(1, 2))                  # (S, B L, C_in)
        if cfg.attention:
            d = cfg.d_k
            dout = dh.reshape(S * B, self.latent_len, -1)
            datt = torch.bmm(dout, v.transpose(1, 2))                           # (S B, L, L)
            dv = torch.bmm(att.transpose(1, 2), dout)
            ds = att * (datt - (att * datt).sum(-1, keepdim=True))
            ds.mul_(1.0 / math.sqrt(d))
            dq = torch.bmm(ds, kk)
            dk = torch.bmm(ds.transpose(1, 2), q)
            dqkv = torch.cat([dq, dk, dv], -1).reshape(S, B * self.latent_len, -1)
            torch.bmm(z_lat.transpose(1, 2), dqkv, out=g["att.w"])
            torch.sum(dqkv, 1, out=g["att.b"])
            dz_lat = torch.bmm(dqkv, p["att.w"].transpose(1, 2))
            if cfg.residual:
                dz_lat.add_(dh)
        else:
            dz_lat = dh
        dh = dz_lat.reshape(S, B, self.latent_len, -1)
        for i in reversed(range(self.n_enc)):
            u, bn, r, arg, length = saved[i]
            out_len = dh.shape[2]
            c = dh.shape[3]
            if self.pool == 2:
                d0 = dh * arg
                da = torch.stack([d0, dh - d0], 3)
            else:
                da = dh.new_zeros(S, B, out_len, self.pool, c).scatter_(3, arg.unsqueeze(3), dh.unsqueeze(3))
            da = da.reshape(S, B, out_len * self.pool, c)[:, :, :length].reshape(S, B * length, c)
            dz = _Batchnorm.backward(da.mul_(r), bn, g[f"enc{i}.g"], g[f"enc{i}.b"])
            torch.bmm(u.transpose(1, 2), dz, out=g[f"enc{i}.w"])
            if i:
                du = torch.bmm(dz, p[f"enc{i}.w"].transpose(1, 2)).reshape(S, B, length, k, -1)
                dh = du[:, :, :, 0].clone()
                for j in range(1, k):
                    dh[:, :, j:] += du[:, :, :length - j, j]
        return extras



class HandMLP(_ThroughStacked):
    """S stacked MLPs (eq. 2) with a hand-written step; weights W (S, in, out), b (S, out)."""

    def __init__(self, cfg: MLPConfig, seeds: list[int]):
        self.cfg = cfg
        self.S = len(seeds)
        self.ref = StackedMLP(cfg, seeds)
        widths = (cfg.n_tendons, *cfg.hidden, cfg.n_outputs)
        shapes: dict[str, tuple[int, ...]] = {}
        for i in range(len(widths) - 1):
            shapes[f"l{i}.w"] = (self.S, widths[i], widths[i + 1])
            shapes[f"l{i}.b"] = (self.S, widths[i + 1])
        self.n_layers = len(widths) - 1
        self.fp = FlatParams(shapes)
        self.bufs: Params = {}
        self.from_stacked(self.ref.params)

    @torch.no_grad()
    def from_stacked(self, params: Params) -> None:
        for i, name in enumerate(self.ref.linears):
            self.fp.p[f"l{i}.w"].copy_(params[f"{name}.weight"].transpose(1, 2))
            self.fp.p[f"l{i}.b"].copy_(params[f"{name}.bias"])

    @torch.no_grad()
    def to_stacked(self, which: str = "p") -> Params:
        src = self.fp.p if which == "p" else self.fp.g
        out: Params = {}
        for i, name in enumerate(self.ref.linears):
            out[f"{name}.weight"] = src[f"l{i}.w"].transpose(1, 2).contiguous()
            out[f"{name}.bias"] = src[f"l{i}.b"].clone()
        return out

    def n_dropout(self) -> int:
        return sum(self.cfg.hidden) if self.cfg.dropout > 0 else 0

    @torch.no_grad()
    def forward_backward(self, x: torch.Tensor, dloss, keep: torch.Tensor | None):
        p, g = self.fp.p, self.fp.g
        acts, masks = [x], []
        h = x
        off = 0
        for i in range(self.n_layers):
            h = torch.baddbmm(p[f"l{i}.b"][:, None], h, p[f"l{i}.w"])
            if i < self.n_layers - 1:
                kp = None
                if keep is not None:
                    kp = keep[:, :, off:off + h.shape[2]]
                    off += h.shape[2]
                r = _mask(h, kp)
                h = h.mul_(r)
                masks.append(r)
                acts.append(h)
        dpred, extras = dloss(h)
        d = dpred
        for i in reversed(range(self.n_layers)):
            torch.bmm(acts[i].transpose(1, 2), d, out=g[f"l{i}.w"])
            torch.sum(d, 1, out=g[f"l{i}.b"])
            if i:
                d = torch.bmm(d, p[f"l{i}.w"].transpose(1, 2)).mul_(masks[i - 1])
        return extras



class StackedLoss:
    """Per-seed loss of eq. (4)-(7) (MSE on normalised outputs + weighted geometric penalties, as
    loss.GeometricLoss) and its gradient wrt the (S, B, 6) outputs, for the sum over seeds."""

    def __init__(self, out_mean: torch.Tensor, out_std: torch.Tensor, L_p: float, L_d: float, scale2: float,
                 constraints: bool):
        self.mean, self.std = out_mean, out_std
        self.L_p, self.L_d, self.scale2 = L_p, L_d, scale2
        self.constraints = constraints
        # the three vectors whose lengths eq. (5)-(7) bound, as rows of A times [u_p; u_d]
        self.A = torch.tensor([[1.0, -1.0], [0.0, 1.0], [1.0, 0.0]])
        self.limits = torch.tensor([L_d, L_p + L_d, L_p])

    def __call__(self, pred: torch.Tensor, y: torch.Tensor, w: torch.Tensor):
        """-> dpred (S, B, 6), (mse (S,), total (S,)); w (S, 3) the penalty weights of Algorithm 1."""
        S, B, n_out = pred.shape
        err = pred - y
        mse = err.square().mean((1, 2))                                         # Algorithm 1 line 17
        dpred = err.mul(2.0 / (B * n_out))
        if not self.constraints:
            return dpred, (mse, mse)
        u = torch.addcmul(self.mean, pred, self.std).reshape(S, B, 2, 3)        # metres
        vecs = torch.matmul(self.A, u)                       # (S, B, 3, 3): u_p - u_d, u_d, u_p
        n = torch.linalg.vector_norm(vecs, dim=-1)                              # (S, B, 3)
        e = torch.relu(n - self.limits)
        pens = e.square().mean(1).div_(self.scale2)                             # (S, 3): P1, P2, P3
        # d/dvec of w mean_B(e^2) / scale2 = w 2 e / (B scale2) vec / n (e > 0 only where n > limit > 0)
        coef = (e / n.clamp_min(1e-12)).mul_(w[:, None, :]).mul_(2.0 / (B * self.scale2))
        du = torch.matmul(self.A.T, vecs * coef[..., None])                    # (S, B, 2, 3)
        dpred.addcmul_(du.reshape(S, B, n_out), self.std)
        total = mse + (w * pens).sum(1)                                         # eq. (4)
        return dpred, (mse, total)


def supports_gaanet(cfg: GAANetConfig) -> bool:
    return not cfg.history and cfg.kernel_size == cfg.pool and bool(cfg.channels)


def hand_network(kind: str, config: dict, seeds: list[int]) -> HandGAANet | HandMLP:
    if kind == "mlp":
        return HandMLP(MLPConfig.from_dict(config), seeds)
    if kind == "gaanet":
        return HandGAANet(GAANetConfig.from_dict(config), seeds)
    raise ValueError(f"no hand-written step for kind {kind!r}")
