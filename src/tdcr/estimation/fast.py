"""Fast batch-1 inference: the eval-mode GAANet (or MLP) folded into a few fused numpy operations.

The paper's GAANet took 6.4x its MLP's time per sample (0.460 vs 0.072 ms, Sec. V); in eager PyTorch
batch-1 time is dominated by per-module dispatch (~30 modules), not arithmetic (~0.3 M multiply-adds).
In eval mode the network is linear between its few non-linearities, so we fold:
  * the input standardisation into the first convolution, the output de-standardisation into the
    head, and every BatchNorm (running statistics) into the convolution before it;
  * each encoder conv (zero-padded 1x2 kernel) into one matmul over a gathered (k C_in, L) map whose
    columns are ordered by slot of the max-pooling window, so the pool is one element-wise maximum;
  * the attention into the first transposed conv D: softmax rows sum to 1 and ignore per-row
    constants, so scores and D (A V + Z) come from one stacked product with the latent Z;
  * the transposed convs (stride = kernel, position-wise) into per-position matrices whose outputs
    stay position-permuted; the permutation is undone in the head's columns.
Dropout is the identity in eval mode. What remains per sample: 7 small matmuls, the ReLUs, the pools
and one L x L softmax, run as one numba call (`_forward`) for the paper's structure and as numpy
operations otherwise. `equivalence_error` checks the fold against the module.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from tdcr.errors import ModelError

DTYPE = np.float32   # as the trained network; the fold's own rounding stays ~1e-7 of the outputs' scale


def _np(t) -> np.ndarray:
    return t.detach().cpu().double().numpy()


def _single(v) -> int:
    return int(v if isinstance(v, int) else v[0])


def _bn_fold(bn) -> tuple[np.ndarray, np.ndarray]:
    """Eval BatchNorm as y = s * x + b per channel."""
    s = _np(bn.weight) / np.sqrt(_np(bn.running_var) + bn.eps)
    return s, _np(bn.bias) - _np(bn.running_mean) * s


def _probe_dense(layer, c_in: int, length: int) -> np.ndarray:
    """The dense matrix (C_out*L_out, C_in*L) of a bias-free linear torch layer, by applying it to a basis."""
    import copy

    import torch

    n = c_in * length
    basis = torch.eye(n, dtype=torch.float64).reshape(n, c_in, length)
    with torch.no_grad():
        out = copy.deepcopy(layer).double()(basis)      # (n, C_out, L_out)
    return out.reshape(n, -1).numpy().T.copy()          # (C_out*L_out, n)


@dataclass
class _Enc:
    """One encoder block in token layout: its pooled map is stored flat as (L_out, C), position-major.
    The conv output comes as (pool, L_out, C), slot of the pooling window first (a short last
    window repeats a position), so max-pooling is a maximum of contiguous blocks."""

    w: np.ndarray             # block 0: (pool L_out C, m + 1) dense on [t, 1]; else (k C_in, C) for U @ w
    b: np.ndarray             # (L_out C,) BN shift, added after the pool (max(a + b, c + b) = max(a, c) + b)
    gather: np.ndarray | None  # (pool L_out, k C_in) indices into the previous [map, 0] buffer
    pool: int
    l_out: int
    out: np.ndarray           # (L_out C + 1,) this block's pooled map, then a 0 (the next conv's padding)


def _pool_info(pool) -> int:
    size, stride = _single(pool.kernel_size), _single(pool.stride)
    if stride != size or not pool.ceil_mode or _single(pool.padding) != 0 or _single(pool.dilation) != 1:
        raise ModelError("fused path: only non-overlapping ceil-mode max-pooling is supported")
    return size


def _encoder(module, in_mean: np.ndarray, in_std: np.ndarray, *, ones_feature: bool) -> list[_Enc]:
    """The encoder blocks; with `ones_feature` the last map gets an extra channel that is always 1
    (zero weights, shift 1: ReLU(1) = 1), so the attention's biases ride along in its matmuls."""
    from torch import nn

    blocks: list[_Enc] = []
    c_in, length = 1, module.cfg.n_tendons
    for i, block in enumerate(module.encoder):
        conv = block.conv
        if _single(conv.stride) != 1 or _single(conv.dilation) != 1 or _single(conv.padding) != 0 or conv.groups != 1:
            raise ModelError("fused path: encoder convs must have stride 1, no dilation, padding by block.pad")
        left, right = block.pad.padding
        k, c_out = _single(conv.kernel_size), conv.out_channels
        l_conv = length + left + right - k + 1
        size = _pool_info(block.pool)
        l_out = -(-l_conv // size)
        slot_pos = [[min(lo * size + j, l_conv - 1) for lo in range(l_out)] for j in range(size)]  # (pool, L_out)
        s, shift = _bn_fold(block.bn)
        if conv.bias is not None:
            shift = shift + s * _np(conv.bias)
        if i == 0:
            # Block 0 is tiny (m inputs): one dense matrix, which also absorbs x = (t - mean) / std
            # (torch zero-pads after the standardisation, as the probe does): it works on [t, 1].
            dense = _probe_dense(nn.Sequential(block.pad, conv), c_in, length)         # (C Lc, m), rows (c, l)
            dense = dense * np.repeat(s, l_conv)[:, None]
            rows = [c * l_conv + p for j in range(size) for p in slot_pos[j] for c in range(c_out)]
            w = np.concatenate([dense[rows] / in_std[None, :], -(dense[rows] @ (in_mean / in_std))[:, None]], axis=1)
            gather = None
        else:
            wt = _np(conv.weight) * s[:, None, None]                                     # (C, C_in, k)
            w = wt.transpose(2, 1, 0).reshape(k * c_in, c_out)                          # [j C_in + ci, c]
            pad_index = c_in * length                                                   # the trailing 0
            gather = np.full((size * l_out, k * c_in), pad_index, dtype=np.intp)
            for slot in range(size):
                for lo, p in enumerate(slot_pos[slot]):
                    for j in range(k):
                        src = p + j - left                                             # input position
                        if 0 <= src < length:
                            gather[slot * l_out + lo, j * c_in:(j + 1) * c_in] = src * c_in + np.arange(c_in)
        if ones_feature and i == len(module.encoder) - 1:
            if gather is None:
                raise ModelError("fused path: attention after a single encoder block is not supported")
            w = np.concatenate([w, np.zeros((w.shape[0], 1))], axis=1)
            shift = np.append(shift, 1.0)
            c_out += 1
        out = np.zeros(l_out * c_out + 1, DTYPE)
        blocks.append(_Enc(np.ascontiguousarray(w, DTYPE), np.tile(shift, l_out).astype(DTYPE), gather,
                           size, l_out, out))
        c_in, length = c_out, l_out
    return blocks


# --- One compiled call for the paper's structure ---------------------------------------------------
# FusedGAANet._numpy_call makes ~30 numpy calls a sample. Back to back that is 45 us, but live at 120 Hz
# each sample follows an 8 ms sleep, after which this VM runs cold: 450-520 us (measured, paper model).
# `_forward` is the same arithmetic in one numba call, BLAS for the products: 13-19 us back to back,
# 240-290 us after the sleep, interleaved in one process (docs/estimation.md, "Fewer, larger native
# calls"). Loops instead of BLAS were no faster cold and slower warm (measured). FusedGAANet uses
# it for the paper's structure (two encoder blocks, attention, two decoder blocks), the numpy path for
# any other. Its softmax is the max-subtracted one, which cannot overflow, for every latent length.

@njit(cache=True, nogil=True)
def _forward(t1, w0, b0, pool0, x1, g1, w1, b1, pool1, h1, w_att, c, n_latent, b_mat, n_dec, w_dec,
             b_dec, w_head, b_head):
    # encoder block 0: one dense product on [t, 1], max over the pooling window's slots, shift, ReLU
    y0 = w0 @ t1
    n0 = b0.shape[0]
    z0 = np.empty(n0 + 1, np.float32)     # block 0's map + a trailing 0 (the next conv's padding)
    for q in range(n0):
        v = y0[q]
        for j in range(1, pool0):
            v = max(v, y0[j * n0 + q])
        z0[q] = max(v + b0[q], 0.0)
    z0[n0] = 0.0
    for r in range(g1.shape[0]):
        for q in range(g1.shape[1]):
            x1[r, q] = z0[g1[r, q]]       # block 1's gathered input
    # encoder block 1: the gathered conv as one product, then pool, shift, ReLU; tokens (L, C + 1)
    y1 = (x1 @ w1).reshape(-1)
    n1 = b1.shape[0]
    for q in range(n1):
        v = y1[q]
        for j in range(1, pool1):
            v = max(v, y1[j * n1 + q])
        h1[q] = max(v + b1[q], 0.0)
    tokens = h1.reshape(n_latent, c + 1)
    # attention folded with decoder block 1: scores and values from one product, softmax over keys
    g = w_att @ np.ascontiguousarray(tokens.T)                 # (C + 1 + 2 n_dec, L)
    st = np.ascontiguousarray(g[:c + 1].T) @ np.ascontiguousarray(tokens.T)   # st[j, i]: query i, key j
    a = b_mat[:n_latent]                                       # A^T, written in place
    for i in range(n_latent):
        top = st[0, i]
        for j in range(1, n_latent):
            top = max(top, st[j, i])
        total = 0.0
        for j in range(n_latent):
            e = np.exp(st[j, i] - top)
            a[j, i] = e
            total += e
        for j in range(n_latent):
            a[j, i] = a[j, i] / total
    y = np.ascontiguousarray(g[c + 1:]).reshape(n_dec, 2 * n_latent) @ b_mat
    for r in range(y.shape[0]):
        for q in range(y.shape[1]):
            y[r, q] = max(y[r, q], 0.0)
    # decoder block 2 (positions permuted), then the head with the permutation undone
    z = (w_dec @ y.reshape(w_dec.shape[1], -1)).reshape(-1)
    for q in range(z.shape[0]):
        z[q] = max(z[q] + b_dec[q], 0.0)
    out = w_head @ z
    res = np.empty(out.shape[0])
    for q in range(out.shape[0]):
        res[q] = out[q] + b_head[q]
    return res


class FusedGAANet:
    """Eval-mode GAANet as folded numpy arrays: `__call__((m,) N) -> (2, 3) m`.

    Not re-entrant (it reuses its buffers): one instance per thread.
    """

    kind = "gaanet"

    def __init__(self, module, normaliser) -> None:
        from torch import nn

        if getattr(module, "history", None) is not None:
            raise ModelError("the fused path covers the paper's GAANet; this one has a tension-history GRU "
                             "(cfg.history > 0): run it eager (fast=false)")
        module = module.eval()
        in_mean, in_std = np.asarray(normaliser.in_mean, float), np.asarray(normaliser.in_std, float)
        out_mean, out_std = np.asarray(normaliser.out_mean, float), np.asarray(normaliser.out_std, float)
        self.attention = not isinstance(module.attention, nn.Identity)
        self.enc = _encoder(module, in_mean, in_std, ones_feature=self.attention)
        self._t1 = np.ones(module.cfg.n_tendons + 1, DTYPE)         # [t, 1], block 0's input
        self.c_latent = module.encoder[-1].conv.out_channels
        self.l_latent = length = self.enc[-1].l_out

        # Decoder blocks as position-wise matrices in channel layout (C, L): rows ordered (c, j) so
        # the (C k, L) product reshapes for free into (C, k L), column j L + l = position l k + j.
        dec: list[tuple[np.ndarray, np.ndarray]] = []
        pos = np.arange(length)                                     # pos[col] = true position of column col
        c_in = self.c_latent
        for block in module.decoder:
            d = block.deconv
            k = _single(d.kernel_size)
            if (_single(d.stride) != k or _single(d.padding) != 0 or _single(d.output_padding) != 0
                    or _single(d.dilation) != 1 or d.groups != 1):
                raise ModelError("fused path: transposed convs must have stride = kernel, no padding")
            wt = _np(d.weight)                                      # (C_in, C_out, k)
            s, b = _bn_fold(block.bn)
            if d.bias is not None:
                b = b + s * _np(d.bias)
            w = (wt * s[None, :, None]).transpose(1, 2, 0).reshape(-1, wt.shape[0])  # (C_out k, C_in)
            dec.append((w, np.repeat(np.repeat(b, k), length)))     # bias flat over the (C_out k, L) product
            pos = np.concatenate([pos * k + j for j in range(k)])
            c_in, length = wt.shape[1], length * k
        self.c_dec = c_in

        # Attention folded with the first decoder block D. With Q = W_q Z + b_q, K = W_k Z + b_k, the
        # scores Q^T K equal Z^T (W_q^T W_k) Z + 1 (W_k^T b_q)^T Z up to per-row constants (which the
        # softmax ignores), and D (V A^T + Z) = (D W_v) Z A^T + D Z + D b_v (rows of A sum to 1). So one
        # product G = [s W_q^T W_k; s (W_k^T b_q)^T; (D W_v, D) interleaved] [Z; 1] gives scores and
        # values, the biases coming from the latent's constant-1 channel (see _encoder).
        att = module.attention
        c = self.c_latent
        if self.attention:
            w1, b1 = dec[0]
            b1 = b1.reshape(-1, self.l_latent)[:, 0]
            wq, bq, wk = _np(att.q.weight), _np(att.q.bias), _np(att.k.weight)
            wv, bv = _np(att.v.weight), _np(att.v.bias)
            scale = float(att.scale)
            self.n_dec = nd = w1.shape[0]
            # Rows (r, 0) = (D W_v)[r], (r, 1) = D[r] (zero without the residual): G[c + 1:] then views as
            # (n_dec, 2 L) = [D W_v Z | D Z], and one product with [A^T; I] gives D W_v Z A^T + D Z.
            vd = np.stack([w1 @ wv, w1 if att.residual else np.zeros_like(w1)], axis=1).reshape(2 * nd, c)
            w_att = np.concatenate([scale * wq.T @ wk, scale * (wk.T @ bq)[None, :], vd])  # (C + 1 + 2 n_dec, C)
            bias = np.zeros((w_att.shape[0], 1))
            bias[c + 1::2, 0] = w1 @ bv + b1                        # D b_v + BN shift, on the (D W_v) rows
            self.w_att = np.ascontiguousarray(np.concatenate([w_att, bias], axis=1), DTYPE)  # x [Z; 1]
            self._b = np.zeros((2 * self.l_latent, self.l_latent), DTYPE)
            self._b[self.l_latent:] = np.eye(self.l_latent)         # [A^T; I]
            dec = dec[1:]
        self.dec = [(np.ascontiguousarray(w, DTYPE), b.astype(DTYPE)) for w, b in dec]

        # Head with the column permutation undone and the output de-standardisation folded in.
        wh, bh = _np(module.head.weight), _np(module.head.bias)
        perm = (np.arange(self.c_dec)[:, None] * length + pos[None, :]).reshape(-1)
        self.w_head = np.ascontiguousarray(wh[:, perm] * out_std[:, None], DTYPE)
        self.b_head = (bh * out_std + out_mean).astype(DTYPE)
        self.n_outputs = wh.shape[0]
        self._kernel_args = self._kernel_arguments()
        self.kernel = "numba" if self._kernel_args is not None else "numpy"

    def _kernel_arguments(self) -> tuple | None:
        """`_forward`'s arrays for the paper's structure (two encoder blocks, attention, one decoder
        block after it); None for any other structure (the numpy path runs it)."""
        if not (self.attention and len(self.enc) == 2 and self.enc[0].gather is None and len(self.dec) == 1):
            return None
        e0, e1 = self.enc
        w_dec, b_dec = self.dec[0]
        return (e0.w, e0.b, e0.pool, np.zeros(e1.gather.shape, DTYPE), e1.gather, e1.w, e1.b, e1.pool,
                e1.out[:-1], self.w_att, self.c_latent, self.l_latent, self._b, self.n_dec, w_dec, b_dec,
                self.w_head, self.b_head)

    @staticmethod
    def _block(e: _Enc, x: np.ndarray) -> np.ndarray:
        """Conv + BN + ReLU + max-pool of one encoder block; x = previous [map, 0] buffer."""
        y = e.w @ x if e.gather is None else (x.take(e.gather) @ e.w).reshape(-1)  # (pool L_out C,)
        n = e.b.shape[0]
        out = e.out[:-1]
        np.maximum(y[:n], y[n:2 * n], out=out)               # max-pool over the window's slots
        for j in range(2, e.pool):
            np.maximum(out, y[j * n:(j + 1) * n], out=out)
        out += e.b                                           # BN shift
        np.maximum(out, 0.0, out=out)                        # ReLU (dropout is the identity in eval)
        return e.out

    def __call__(self, tensions: np.ndarray) -> np.ndarray:
        """(m,) tensions [N] -> (2, 3) tip positions [m], float64."""
        self._t1[:-1] = tensions
        if self._kernel_args is not None:
            return _forward(self._t1, *self._kernel_args).reshape(-1, 3)
        return self._numpy_call()

    def _numpy_call(self) -> np.ndarray:
        """The forward pass as numpy operations on the [t, 1] buffer (any structure the fold covers)."""
        h = self._t1
        for e in self.enc:
            h = self._block(e, h)
        if self.attention:
            c, L = self.c_latent, self.l_latent
            tokens = h[:-1].reshape(L, c + 1)                  # (L, C + 1): the latent as tokens, then a 1
            g = self.w_att @ tokens.T                          # (C + 1 + 2 n_dec, L), biases included
            st = g[:c + 1].T @ tokens.T                        # (L, L): st[j, i] = score of query i, key j
            a_t = self._b[:L]                                  # A^T: softmax over keys, eq. (3)
            if L == 2:                                         # the paper's 6 -> 3 -> 2: a logistic
                # weight of key 0 = 1 / (1 + e^d), d = s1 - s0, evaluated from e^-|d| <= 1 so nothing
                # overflows for any score (issue 17): the max-subtracted softmax of two scores.
                d = st[1] - st[0]
                e = np.exp(-np.abs(d))
                a_t[0] = np.where(d > 0, e, 1.0) / (1.0 + e)
                np.subtract(1.0, a_t[0], out=a_t[1])
            else:
                st -= st.max(axis=0)
                np.exp(st, out=st)
                np.divide(st, st.sum(axis=0), out=a_t)
            y = g[c + 1:].reshape(self.n_dec, 2 * L) @ self._b  # (C_1 k, L) = D W_v Z A^T + D Z + biases
            np.maximum(y, 0.0, out=y)
        else:
            y = h[:-1].reshape(self.l_latent, self.c_latent).T
        for w, b in self.dec:
            y = w @ y.reshape(w.shape[1], -1)                  # (C_out k, L): positions permuted
            flat = y.reshape(-1)
            flat += b
            np.maximum(flat, 0.0, out=flat)
        out = self.w_head @ y.reshape(-1)
        out += self.b_head
        return out.astype(np.float64).reshape(-1, 3)

    def predict(self, tensions: np.ndarray) -> np.ndarray:
        """(N, m) -> (N, 2, 3): the batch-1 path applied per sample (the live node uses __call__)."""
        t = np.atleast_2d(np.asarray(tensions, dtype=np.float64))
        return np.stack([self(row) for row in t]) if len(t) else np.empty((0, self.n_outputs // 3, 3))


class FusedMLP:
    """The MLP baseline (eq. 2) with the standardisations folded into its first and last layers."""

    kind = "mlp"
    kernel = "numpy"

    def __init__(self, module, normaliser) -> None:
        from torch import nn

        linears = [m for m in module.modules() if isinstance(m, nn.Linear)]
        in_mean, in_std = np.asarray(normaliser.in_mean, DTYPE), np.asarray(normaliser.in_std, DTYPE)
        out_mean, out_std = np.asarray(normaliser.out_mean, DTYPE), np.asarray(normaliser.out_std, DTYPE)
        self.layers = [(_np(m.weight), _np(m.bias)) for m in linears]
        w, b = self.layers[0]
        self.layers[0] = (w / in_std[None, :], b - w @ (in_mean / in_std))
        w, b = self.layers[-1]
        self.layers[-1] = (w * out_std[:, None], b * out_std + out_mean)
        self.n_outputs = self.layers[-1][0].shape[0]

    def __call__(self, tensions: np.ndarray) -> np.ndarray:
        h = np.asarray(tensions, dtype=DTYPE)
        for w, b in self.layers[:-1]:
            h = w @ h
            h += b
            np.maximum(h, 0.0, out=h)
        w, b = self.layers[-1]
        return (w @ h + b).reshape(-1, 3)

    def predict(self, tensions: np.ndarray) -> np.ndarray:
        t = np.atleast_2d(np.asarray(tensions, dtype=DTYPE))
        return np.stack([self(row) for row in t]) if len(t) else np.empty((0, self.n_outputs // 3, 3))


def fuse(module, normaliser) -> FusedGAANet | FusedMLP:
    """The fused fast path for a trained module (GAANet or MLP), or ModelError if it cannot be folded."""
    name = type(module).__name__
    if name == "GAANet":
        return FusedGAANet(module, normaliser)
    if name == "MLP":
        return FusedMLP(module, normaliser)
    raise ModelError(f"no fused fast path for a {name}; run it eager (fast=false)")


TOLERANCE_M = 1e-6   # the fold must reproduce the module to this (max |difference| over the tips)


def probe_tensions(n_tendons: int, low: float, high: float, *, n: int = 256, seed: int = 0) -> np.ndarray:
    """Tensions to check a fold on: the corners of the box, random points inside it and far outside
    (a fold error that hides inside the training range shows on extreme inputs)."""
    rng = np.random.default_rng(seed)
    inside = rng.uniform(low, high, (n, n_tendons))
    corners = np.where(rng.random((32, n_tendons)) < 0.5, low, high)
    extreme = rng.uniform(-10 * high, 10 * high, (32, n_tendons))
    return np.concatenate([inside, corners, extreme])


def checked_fuse(module, normaliser, *, low: float, high: float) -> FusedGAANet | FusedMLP:
    """`fuse`, then verify the fold against the module on probe tensions; ModelError above TOLERANCE_M."""
    fused = fuse(module, normaliser)
    probe = probe_tensions(len(normaliser.in_mean), low, high)
    inside = probe[:-32]
    err = equivalence_error(fused, module, normaliser, inside)
    if not np.isfinite(err) or err > TOLERANCE_M:
        raise ModelError(f"the fused fast path differs from the network by {err:.3g} m (> {TOLERANCE_M:g} m) "
                         "on tensions within the limits: refusing it")
    out = fused.predict(probe[-32:])
    if not np.isfinite(out).all():
        raise ModelError("the fused fast path returns non-finite tips on extreme tensions: refusing it")
    fused.equivalence_error_m = err
    return fused


def equivalence_error(fused, module, normaliser, tensions: np.ndarray) -> float:
    """Max |fused - module| over `tensions` (N, m), in m: how exactly the fold reproduces the network."""
    import torch

    module = module.eval()
    with torch.inference_mode():
        x = torch.as_tensor(normaliser.normalise_input(np.asarray(tensions)))
        ref = normaliser.denormalise_output(module(x).double().numpy())
    return float(np.max(np.abs(fused.predict(tensions) - ref)))
