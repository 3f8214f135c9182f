"""Compiled statics of the PRBM (tdcr.learning.prbm): energy, analytic gradient and Hessian, damped Newton.

The model (see prbm.py) is a chain of J 3-DoF joints q_j = (a, b, c), R(q_j) = Rx(a) Ry(b) Rz(c), each
in the middle of its subsegment of length l_j. Its potential energy splits in two parts:

* per joint (local): the springs 1/2 (kb (a^2 + b^2) + kt c^2) and the tendon pieces across the joint.
  A tendon piece runs from the hole h_i of disk j-1 to the same hole of disk j; in disk j-1's frame
  it is d_i = a_i + R(q_j) b_i with a_i = (0, 0, l/2) - h_i and b_i = (0, 0, l/2) + h_i, so its
  length depends on q_j alone (a rigid motion of both disks leaves it unchanged): the tendon term's
  Hessian is block-diagonal, 3x3 per joint, from the derivatives of R(q_j).
* gravity (global): V_g = -sum_k mu_k g . p_k. For joint axis w_alpha through the joint centre c,
  dp/dq_alpha = w_alpha x (p - c) and, for alpha not after beta in the chain,
  d2p/dq_alpha dq_beta = w_alpha x (w_beta x (p - c_beta)) (Jacobi identity), so with the suffix sums
  D_j = sum_{k>=j} mu_k (p_k - c_j) every gradient and Hessian entry is O(1):
      dV_g/dq_alpha = -w_alpha . (D_j x g),
      H_alpha,beta = -[(g . w_beta)(w_alpha . D_j) - (g . D_j)(w_alpha . w_beta)], j = joint of beta.

The Newton iteration is the one of the original torch implementation (same damping rule, line search
and stopping test), so it converges to the same equilibrium: Levenberg damping
lambda = 1e-9 + 1.1 max(0, -lambda_min(H)) (lambda_min by Cholesky bisection, only when H is not
positive definite), 12 halvings of the step on the energy, stop when max |step| < tol.
Plain loops, no BLAS/LAPACK (they make numba's compile several times longer, see physics/cosserat.py).
All kernels live in this one file: numba's cache is keyed per file.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

STATUS_OK = 0
STATUS_MAX_ITER = 1     # not converged within the iteration budget
STATUS_INVALID = 2      # the energy, gradient or Hessian became NaN / inf


@njit(cache=True)
def _factor(axis, order, t, out):
    """d^order/dt^order of the elementary rotation about `axis` (0 x, 1 y, 2 z) by t, into out (3, 3)."""
    c, s = math.cos(t), math.sin(t)
    # derivatives of (c, s): order 0 (c, s), 1 (-s, c), 2 (-c, -s); the fixed axis entry is 1, 0, 0.
    if order == 0:
        dc, ds, one = c, s, 1.0
    elif order == 1:
        dc, ds, one = -s, c, 0.0
    else:
        dc, ds, one = -c, -s, 0.0
    for r in range(3):
        for k in range(3):
            out[r, k] = 0.0
    if axis == 0:
        out[0, 0] = one
        out[1, 1] = dc
        out[1, 2] = -ds
        out[2, 1] = ds
        out[2, 2] = dc
    elif axis == 1:
        out[1, 1] = one
        out[0, 0] = dc
        out[0, 2] = ds
        out[2, 0] = -ds
        out[2, 2] = dc
    else:
        out[2, 2] = one
        out[0, 0] = dc
        out[0, 1] = -ds
        out[1, 0] = ds
        out[1, 1] = dc


@njit(cache=True)
def _mat3(a, b, out):
    for r in range(3):
        for k in range(3):
            out[r, k] = a[r, 0] * b[0, k] + a[r, 1] * b[1, k] + a[r, 2] * b[2, k]


@njit(cache=True)
def _rot_derivative(q, n0, n1, n2, tmp, tmp2, fx, fy, fz, out):
    """d^(n0+n1+n2) R / da^n0 db^n1 dc^n2 of R = Rx(a) Ry(b) Rz(c), into out (3, 3)."""
    _factor(0, n0, q[0], fx)
    _factor(1, n1, q[1], fy)
    _factor(2, n2, q[2], fz)
    _mat3(fx, fy, tmp)
    _mat3(tmp, fz, out)


@njit(cache=True)
def _stiffness(theta, lengths, kscale, density):
    """Per joint bending / torsion stiffness and per disk lumped mass for theta = (E, G, r, m)."""
    e, g, r, m = theta[0], theta[1], theta[2], theta[3]
    nj = lengths.shape[0]
    kb = np.empty(nj)
    kt = np.empty(nj)
    mass = np.empty(nj)
    for j in range(nj):
        kb[j] = e * kscale[j] * math.pi * r ** 4 / 4.0 / lengths[j]
        kt[j] = g * kscale[j] * math.pi * r ** 4 / 2.0 / lengths[j]
        mass[j] = m + density * math.pi * r ** 2 * lengths[j]
    return kb, kt, mass


@njit(cache=True)
def _forward(q, lengths, pos, rot, centre, axes):
    """Forward kinematics: disk positions pos (J, 3), disk rotations rot (J, 3, 3), joint centres
    centre (J, 3) and world joint axes axes (J, 3, 3) [axis k of joint j is axes[j, k]]."""
    nj = lengths.shape[0]
    prev = np.eye(3)
    p = np.zeros(3)
    fx = np.empty((3, 3))
    fy = np.empty((3, 3))
    fz = np.empty((3, 3))
    t1 = np.empty((3, 3))
    t2 = np.empty((3, 3))
    for j in range(nj):
        h = lengths[j] / 2.0
        for r in range(3):
            p[r] += prev[r, 2] * h
            centre[j, r] = p[r]
        _factor(0, 0, q[3 * j], fx)
        _factor(1, 0, q[3 * j + 1], fy)
        _factor(2, 0, q[3 * j + 2], fz)
        _mat3(prev, fx, t1)
        _mat3(t1, fy, t2)
        for r in range(3):
            axes[j, 0, r] = prev[r, 0]
            axes[j, 1, r] = t1[r, 1]
            axes[j, 2, r] = t2[r, 2]
        _mat3(t2, fz, t1)
        for r in range(3):
            for k in range(3):
                prev[r, k] = t1[r, k]
                rot[j, r, k] = t1[r, k]
        for r in range(3):
            p[r] += prev[r, 2] * h
            pos[j, r] = p[r]


@njit(cache=True)
def _energy(q, tension, payload, kb, kt, mass, lengths, holes, mask, gvec, pos, rot, centre, axes):
    nj = lengths.shape[0]
    nt = holes.shape[0]
    _forward(q, lengths, pos, rot, centre, axes)
    rj = np.empty((3, 3))
    t1 = np.empty((3, 3))
    fx = np.empty((3, 3))
    fy = np.empty((3, 3))
    fz = np.empty((3, 3))
    t2 = np.empty((3, 3))
    v = 0.0
    for j in range(nj):
        a, b, c = q[3 * j], q[3 * j + 1], q[3 * j + 2]
        v += 0.5 * (kb[j] * (a * a + b * b) + kt[j] * c * c)
        _rot_derivative(q[3 * j: 3 * j + 3], 0, 0, 0, t1, t2, fx, fy, fz, rj)
        h = lengths[j] / 2.0
        for i in range(nt):
            w = tension[i] * mask[i, j]
            if w == 0.0:
                continue
            bx, by, bz = holes[i, 0], holes[i, 1], h
            dx = -holes[i, 0] + rj[0, 0] * bx + rj[0, 1] * by + rj[0, 2] * bz
            dy = -holes[i, 1] + rj[1, 0] * bx + rj[1, 1] * by + rj[1, 2] * bz
            dz = h + rj[2, 0] * bx + rj[2, 1] * by + rj[2, 2] * bz
            v += w * math.sqrt(dx * dx + dy * dy + dz * dz)
        v -= mass[j] * (pos[j, 0] * gvec[0] + pos[j, 1] * gvec[1] + pos[j, 2] * gvec[2])
    last = nj - 1
    v -= payload * (pos[last, 0] * gvec[0] + pos[last, 1] * gvec[1] + pos[last, 2] * gvec[2])
    return v


@njit(cache=True)
def _gradient_hessian(q, tension, payload, kb, kt, mass, lengths, holes, mask, gvec, pos, rot, centre, axes,
                      grad, hess):
    """Analytic gradient (n,) and Hessian (n, n) of the energy at q (n = 3 J)."""
    nj = lengths.shape[0]
    nt = holes.shape[0]
    n = 3 * nj
    _forward(q, lengths, pos, rot, centre, axes)
    for r in range(n):
        grad[r] = 0.0
        for k in range(n):
            hess[r, k] = 0.0
    # gravity: suffix sums of mu_k and mu_k p_k (payload on the last disk)
    dj = np.empty((nj, 3))
    msum = 0.0
    psum = np.zeros(3)
    for j in range(nj - 1, -1, -1):
        mu = mass[j] + (payload if j == nj - 1 else 0.0)
        msum += mu
        for r in range(3):
            psum[r] += mu * pos[j, r]
            dj[j, r] = psum[r] - msum * centre[j, r]
    for j in range(nj):
        dxg0 = dj[j, 1] * gvec[2] - dj[j, 2] * gvec[1]
        dxg1 = dj[j, 2] * gvec[0] - dj[j, 0] * gvec[2]
        dxg2 = dj[j, 0] * gvec[1] - dj[j, 1] * gvec[0]
        gd = dj[j, 0] * gvec[0] + dj[j, 1] * gvec[1] + dj[j, 2] * gvec[2]
        for k in range(3):
            beta = 3 * j + k
            wb0, wb1, wb2 = axes[j, k, 0], axes[j, k, 1], axes[j, k, 2]
            grad[beta] -= wb0 * dxg0 + wb1 * dxg1 + wb2 * dxg2
            gwb = gvec[0] * wb0 + gvec[1] * wb1 + gvec[2] * wb2
            for alpha in range(beta + 1):
                ja, ka = alpha // 3, alpha % 3
                wa0, wa1, wa2 = axes[ja, ka, 0], axes[ja, ka, 1], axes[ja, ka, 2]
                val = -(gwb * (wa0 * dj[j, 0] + wa1 * dj[j, 1] + wa2 * dj[j, 2])
                        - gd * (wa0 * wb0 + wa1 * wb1 + wa2 * wb2))
                hess[alpha, beta] += val
                if alpha != beta:
                    hess[beta, alpha] += val
    # local terms: springs and the tendon pieces across each joint
    rj = np.empty((3, 3))
    dr = np.empty((3, 3, 3))
    ddr = np.empty((3, 3, 3, 3))
    t1 = np.empty((3, 3))
    t2 = np.empty((3, 3))
    fx = np.empty((3, 3))
    fy = np.empty((3, 3))
    fz = np.empty((3, 3))
    cnt = np.zeros(3, dtype=np.int64)
    vv = np.empty((3, 3))
    for j in range(nj):
        qj = q[3 * j: 3 * j + 3]
        o = 3 * j
        grad[o] += kb[j] * qj[0]
        grad[o + 1] += kb[j] * qj[1]
        grad[o + 2] += kt[j] * qj[2]
        hess[o, o] += kb[j]
        hess[o + 1, o + 1] += kb[j]
        hess[o + 2, o + 2] += kt[j]
        active = False
        for i in range(nt):
            if tension[i] * mask[i, j] != 0.0:
                active = True
        if not active:
            continue
        _rot_derivative(qj, 0, 0, 0, t1, t2, fx, fy, fz, rj)
        for k in range(3):
            cnt[0] = 0
            cnt[1] = 0
            cnt[2] = 0
            cnt[k] += 1
            _rot_derivative(qj, cnt[0], cnt[1], cnt[2], t1, t2, fx, fy, fz, dr[k])
            for l in range(k, 3):
                cnt[l] += 1
                _rot_derivative(qj, cnt[0], cnt[1], cnt[2], t1, t2, fx, fy, fz, ddr[k, l])
                cnt[l] -= 1
        h = lengths[j] / 2.0
        for i in range(nt):
            w = tension[i] * mask[i, j]
            if w == 0.0:
                continue
            b0, b1, b2 = holes[i, 0], holes[i, 1], h
            d0 = -holes[i, 0] + rj[0, 0] * b0 + rj[0, 1] * b1 + rj[0, 2] * b2
            d1 = -holes[i, 1] + rj[1, 0] * b0 + rj[1, 1] * b1 + rj[1, 2] * b2
            d2 = h + rj[2, 0] * b0 + rj[2, 1] * b1 + rj[2, 2] * b2
            length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            u0, u1, u2 = d0 / length, d1 / length, d2 / length
            for k in range(3):
                for r in range(3):
                    vv[k, r] = dr[k, r, 0] * b0 + dr[k, r, 1] * b1 + dr[k, r, 2] * b2
            for k in range(3):
                uvk = u0 * vv[k, 0] + u1 * vv[k, 1] + u2 * vv[k, 2]
                grad[o + k] += w * uvk
                for l in range(k, 3):
                    uvl = u0 * vv[l, 0] + u1 * vv[l, 1] + u2 * vv[l, 2]
                    m = ddr[k, l]
                    curv = (u0 * (m[0, 0] * b0 + m[0, 1] * b1 + m[0, 2] * b2)
                            + u1 * (m[1, 0] * b0 + m[1, 1] * b1 + m[1, 2] * b2)
                            + u2 * (m[2, 0] * b0 + m[2, 1] * b1 + m[2, 2] * b2))
                    val = w * ((vv[k, 0] * vv[l, 0] + vv[k, 1] * vv[l, 1] + vv[k, 2] * vv[l, 2] - uvk * uvl) / length
                               + curv)
                    hess[o + k, o + l] += val
                    if l != k:
                        hess[o + l, o + k] += val


@njit(cache=True)
def _cholesky_solve(a, shift, rhs, work, out):
    """Solve (a + shift I) out = rhs by Cholesky into out; False if a + shift I is not positive definite."""
    n = a.shape[0]
    for i in range(n):
        for k in range(i + 1):
            s = a[i, k] + (shift if i == k else 0.0)
            for p in range(k):
                s -= work[i, p] * work[k, p]
            if i == k:
                if not s > 0.0:      # also catches NaN
                    return False
                work[i, i] = math.sqrt(s)
            else:
                work[i, k] = s / work[k, k]
    for i in range(n):
        s = rhs[i]
        for p in range(i):
            s -= work[i, p] * out[p]
        out[i] = s / work[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for p in range(i + 1, n):
            s -= work[p, i] * out[p]
        out[i] = s / work[i, i]
    return True


@njit(cache=True)
def _min_eigenvalue(a, work, rhs, tmp):
    """Lower bound of lambda_min(a) within 1e-13 of its range: bisection on the positive definiteness
    of a - sigma I (Cholesky), started from Gershgorin's interval."""
    n = a.shape[0]
    lo, hi = np.inf, -np.inf
    for i in range(n):
        radius = 0.0
        for k in range(n):
            if k != i:
                radius += abs(a[i, k])
        lo = min(lo, a[i, i] - radius)
        hi = max(hi, a[i, i] + radius)
    hi = min(hi, 0.0)       # called when a is not positive definite: lambda_min <= 0 (up to rounding)
    if hi <= lo:
        return lo
    span = hi - lo
    for _ in range(200):
        if hi - lo <= 1e-13 * span + 1e-300:
            break
        mid = 0.5 * (lo + hi)
        if _cholesky_solve(a, -mid, rhs, work, tmp):
            lo = mid       # a - mid I positive definite: lambda_min > mid
        else:
            hi = mid
    return lo


@njit(cache=True)
def solve_batch(q, tension, payload, theta, lengths, kscale, holes, mask, gvec, density, tip_disks,
                iterations, tol, tips, status, used):
    """Damped Newton on the energy for every sample, in place: q (N, 3J) is the start and the result;
    tips (N, S, 3) the end disks of the segments; status (N,) STATUS_*; used (N,) Newton iterations."""
    ns = q.shape[0]
    n = q.shape[1]
    nj = lengths.shape[0]
    pos = np.empty((nj, 3))
    rot = np.empty((nj, 3, 3))
    centre = np.empty((nj, 3))
    axes = np.empty((nj, 3, 3))
    grad = np.empty(n)
    hess = np.empty((n, n))
    work = np.empty((n, n))
    step = np.empty(n)
    trial = np.empty(n)
    tmp = np.empty(n)
    for s in range(ns):
        kb, kt, mass = _stiffness(theta[s], lengths, kscale, density)
        qs = q[s]
        e0 = _energy(qs, tension[s], payload[s], kb, kt, mass, lengths, holes, mask, gvec, pos, rot, centre, axes)
        st = STATUS_MAX_ITER
        it = 0
        while it < iterations:
            it += 1
            _gradient_hessian(qs, tension[s], payload[s], kb, kt, mass, lengths, holes, mask, gvec, pos, rot,
                              centre, axes, grad, hess)
            # lambda = 1e-9 + 1.1 max(0, -lambda_min(H)); lambda_min > 0 exactly when H is positive definite
            lam = 1e-9
            if not _cholesky_solve(hess, 0.0, grad, work, step):
                lam += 1.1 * max(0.0, -_min_eigenvalue(hess, work, grad, tmp))
            if not _cholesky_solve(hess, lam, grad, work, step):
                st = STATUS_INVALID
                break
            alpha = 1.0
            for _ls in range(12):     # backtracking on the energy
                for r in range(n):
                    trial[r] = qs[r] - alpha * step[r]
                e1 = _energy(trial, tension[s], payload[s], kb, kt, mass, lengths, holes, mask, gvec, pos, rot,
                             centre, axes)
                if e1 <= e0 + 1e-15:
                    break
                alpha /= 2.0
            big = 0.0
            for r in range(n):
                qs[r] -= alpha * step[r]
                big = max(big, abs(step[r]))
            e0 = _energy(qs, tension[s], payload[s], kb, kt, mass, lengths, holes, mask, gvec, pos, rot, centre,
                         axes)
            if not math.isfinite(e0):
                st = STATUS_INVALID
                break
            if big * alpha < tol:
                st = STATUS_OK
                break
        status[s] = st
        used[s] = it
        _forward(qs, lengths, pos, rot, centre, axes)
        for k in range(tip_disks.shape[0]):
            for r in range(3):
                tips[s, k, r] = pos[tip_disks[k], r]


@njit(cache=True)
def shortest_piece(q, lengths, holes, mask):
    """Shortest tendon piece over the joints, as a fraction of its subsegment length, at q (3J,): near 0
    the chain has folded until two holes meet, a kink of the energy where Newton cannot converge."""
    nj = lengths.shape[0]
    rj = np.empty((3, 3))
    t1 = np.empty((3, 3))
    t2 = np.empty((3, 3))
    fx = np.empty((3, 3))
    fy = np.empty((3, 3))
    fz = np.empty((3, 3))
    best = np.inf
    for j in range(nj):
        _rot_derivative(q[3 * j: 3 * j + 3], 0, 0, 0, t1, t2, fx, fy, fz, rj)
        h = lengths[j] / 2.0
        for i in range(holes.shape[0]):
            if mask[i, j] == 0.0:
                continue
            b0, b1, b2 = holes[i, 0], holes[i, 1], h
            d0 = -holes[i, 0] + rj[0, 0] * b0 + rj[0, 1] * b1 + rj[0, 2] * b2
            d1 = -holes[i, 1] + rj[1, 0] * b0 + rj[1, 1] * b1 + rj[1, 2] * b2
            d2 = h + rj[2, 0] * b0 + rj[2, 1] * b1 + rj[2, 2] * b2
            best = min(best, math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) / lengths[j])
    return best
