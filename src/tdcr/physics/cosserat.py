"""Compiled kernels: Kirchhoff-rod statics with tendon loads, integrated by RK4 and solved by shooting.

Formulation (Rucker & Webster 2011, IEEE T-RO 27(6), written in "cut" form). Cut the robot at arc
length s and balance the part distal of the cut, rod *and* the tendon pieces that cross the cut. The
tendon/backbone contact forces and the knots at the termination disks are then internal, and

    m(s) = H(s) - sum_i tau_i(s) (R r_i) x t_i(s)                                    (1)

where m is the rod's internal moment, tau_i the tension of tendon i where it crosses s, r_i its
(constant, body-frame) routing offset, t_i its unit tangent, and H(s) the moment about p(s) of the
external loads distal of s (backbone and disk weights, payload, tip force). H obeys

    H' = -p' x F(s),     F(s) = F_tip + g * (mass distal of s)                        (2)

and is continuous at the disks (a point weight adds the same moment to M and p x F). For an
inextensible, unshearable rod (v = e3, paper Sec. III) the tendon tangent in the body frame is
w_i / |w_i| with w_i = e3 + u x r_i (Rucker & Webster eq. 12), so with K = diag(EI, EI, GJ) the
body-frame form of (1), K u = R^T H - sum_i tau_i r_i x w_i / |w_i|, gives

    EI u_x = h_x - sum tau_i r_iy c_i/|w_i|,   EI u_y = h_y + sum tau_i r_ix c_i/|w_i|,
    (GJ + sum tau_i |r_i|^2/|w_i|) u_z = h_z,       c_i = 1 + u_x r_iy - u_y r_ix.     (3)

(3) is solved pointwise: c_i/|w_i| = 1/sqrt(1 + (u_z |r_i| / c_i)^2) is 1 to within 1e-9 unless the rod
twists, so a first pass takes it as 1 and a second, exact pass runs only when |u_z r_i| > 4e-5.
Because u comes from the moment algebraically, a varying EI(s) enters exactly, with no K'(s) term
to drop and no jump condition at a diameter step. Unknowns: H(0) (3); residual: H(L) - M_tip.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# A tendon whose axial tangent component c_i falls below this would cross the backbone axis
# (curvature ~ 1/r): the state is non-physical and the integration is abandoned.
C_MIN = 0.2

STATUS_OK = 0
STATUS_MAX_ITER = 1
STATUS_INVALID = 2      # the integration left the physical region (see C_MIN) or produced NaN
STATUS_STALLED = 3      # the line search could not reduce the residual


@njit(cache=True, inline="always")
def _rhs(y, ei, gj, w, g, ftip, tau, rx, ry, dy):
    """dy/ds for y = [p (3), R row-major (9), H (3)]; returns False if the state is non-physical."""
    hx = y[3] * y[12] + y[6] * y[13] + y[9] * y[14]      # h = R^T H (body frame)
    hy = y[4] * y[12] + y[7] * y[13] + y[10] * y[14]
    hz = y[5] * y[12] + y[8] * y[13] + y[11] * y[14]
    nt = tau.shape[0]
    # Pass 1: c_i / |w_i| = 1 (exact when u_z = 0): bending needs no square root.
    sx = 0.0
    sy = 0.0
    for i in range(nt):
        sx += tau[i] * ry[i]
        sy += tau[i] * rx[i]
    ux = (hx - sx) / ei
    uy = (hy + sy) / ei
    ok = True
    sz = 0.0
    rmax2 = 0.0
    for i in range(nt):
        if tau[i] == 0.0:
            continue
        c = 1.0 + ux * ry[i] - uy * rx[i]
        if c < C_MIN:
            ok = False
        r2 = rx[i] * rx[i] + ry[i] * ry[i]
        rmax2 = max(rmax2, r2)
        sz += tau[i] * r2 / c
    uz = hz / (gj + sz)
    # Pass 2, only when torsion makes c_i/|w_i| differ from 1 by more than ~1e-9 (|u_z r| > 4e-5).
    if uz * uz * rmax2 > 1.6e-9:
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for i in range(nt):
            if tau[i] == 0.0:
                continue
            c = 1.0 + ux * ry[i] - uy * rx[i]
            r2 = rx[i] * rx[i] + ry[i] * ry[i]
            wn = np.sqrt(uz * uz * r2 + c * c)
            sx += tau[i] * ry[i] * c / wn
            sy += tau[i] * rx[i] * c / wn
            sz += tau[i] * r2 / wn
        ux = (hx - sx) / ei
        uy = (hy + sy) / ei
        uz = hz / (gj + sz)
    # p' = R e3
    dy[0] = y[5]
    dy[1] = y[8]
    dy[2] = y[11]
    # R' = R [u]x, row by row: (a, b, c) -> (b uz - c uy, c ux - a uz, a uy - b ux)
    for r in range(3):
        a = y[3 + 3 * r]
        b = y[4 + 3 * r]
        c3 = y[5 + 3 * r]
        dy[3 + 3 * r] = b * uz - c3 * uy
        dy[4 + 3 * r] = c3 * ux - a * uz
        dy[5 + 3 * r] = a * uy - b * ux
    # H' = -p' x F
    fx = ftip[0] + w * g[0]
    fy = ftip[1] + w * g[1]
    fz = ftip[2] + w * g[2]
    dy[12] = -(y[8] * fz - y[11] * fy)
    dy[13] = -(y[11] * fx - y[5] * fz)
    dy[14] = -(y[5] * fy - y[8] * fx)
    return ok


@njit(cache=True)
def integrate(h0, hs, ei3, gj3, w3, g, ftip, tau_steps, rx, ry, record, pos, rot, hmom):
    """RK4 from the clamped base (p = 0, R = I) with H(0) = h0; returns (H(L), ok).

    Step k runs over [s_k, s_k + hs[k]] with stiffness/distal mass at its start, midpoint and end in
    ei3/gj3/w3[k] and the tendon tensions crossing it in tau_steps[k]. With `record`, node poses go
    to pos (K, 3), rot (K, 3, 3) and hmom (K, 3).
    """
    n = hs.shape[0]
    y = np.zeros(15)
    y[3] = 1.0
    y[7] = 1.0
    y[11] = 1.0
    y[12] = h0[0]
    y[13] = h0[1]
    y[14] = h0[2]
    k1 = np.empty(15)
    k2 = np.empty(15)
    k3 = np.empty(15)
    k4 = np.empty(15)
    yt = np.empty(15)
    ok = True
    if record:
        _store(y, 0, pos, rot, hmom)
    for k in range(n):
        h = hs[k]
        tau = tau_steps[k]
        ok &= _rhs(y, ei3[k, 0], gj3[k, 0], w3[k, 0], g, ftip, tau, rx, ry, k1)
        for j in range(15):
            yt[j] = y[j] + 0.5 * h * k1[j]
        ok &= _rhs(yt, ei3[k, 1], gj3[k, 1], w3[k, 1], g, ftip, tau, rx, ry, k2)
        for j in range(15):
            yt[j] = y[j] + 0.5 * h * k2[j]
        ok &= _rhs(yt, ei3[k, 1], gj3[k, 1], w3[k, 1], g, ftip, tau, rx, ry, k3)
        for j in range(15):
            yt[j] = y[j] + h * k3[j]
        ok &= _rhs(yt, ei3[k, 2], gj3[k, 2], w3[k, 2], g, ftip, tau, rx, ry, k4)
        for j in range(15):
            y[j] += h * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]) / 6.0
        if not ok or not np.isfinite(y[12] + y[13] + y[14] + y[0] + y[1] + y[2]):
            return y[12:15].copy(), False
        if record:
            _store(y, k + 1, pos, rot, hmom)
    return y[12:15].copy(), ok


@njit(cache=True)
def _store(y, k, pos, rot, hmom):
    for j in range(3):
        pos[k, j] = y[j]
        hmom[k, j] = y[12 + j]
        for i in range(3):
            rot[k, j, i] = y[3 + 3 * j + i]


@njit(cache=True)
def _fd_jacobian(x, hl, fd_step, jac, hs, ei3, gj3, w3, g, ftip, tau_steps, rx, ry):
    """Forward-difference Jacobian of H(L) w.r.t. H(0) into jac; False if an integration failed."""
    dummy_p = np.empty((1, 3))
    dummy_r = np.empty((1, 3, 3))
    for c in range(3):
        xp = x.copy()
        xp[c] += fd_step
        hp, okp = integrate(xp, hs, ei3, gj3, w3, g, ftip, tau_steps, rx, ry, False, dummy_p, dummy_r, dummy_p)
        sign = 1.0
        if not okp:
            xp[c] = x[c] - fd_step
            sign = -1.0
            hp, okp = integrate(xp, hs, ei3, gj3, w3, g, ftip, tau_steps, rx, ry, False,
                                dummy_p, dummy_r, dummy_p)
            if not okp:
                return False
        for r in range(3):
            jac[r, c] = sign * (hp[r] - hl[r]) / fd_step
    return True


@njit(cache=True)
def shoot(h0, mtip, tol, max_iter, fd_step, hs, ei3, gj3, w3, g, ftip, tau_steps, rx, ry,
          pos, rot, hmom, jac, jac_valid):
    """Damped quasi-Newton on H(0) so that H(L) = mtip. Returns (H(0), |residual|, iterations, status,
    jac_valid).

    `jac` (3, 3) carries the Jacobian of H(L) w.r.t. H(0) between calls (warm start): it is refreshed
    by forward differences (3 integrations) when missing or when its step fails, and updated by
    Broyden's rank-one formula after every accepted step. A fresh-Jacobian step is halved until the
    residual norm decreases. With STATUS_OK the recorded poses (pos, rot, hmom) are the solution's.
    """
    x = h0.copy()
    dummy_p = np.empty((1, 3))
    dummy_r = np.empty((1, 3, 3))
    hl, ok = integrate(x, hs, ei3, gj3, w3, g, ftip, tau_steps, rx, ry, False, dummy_p, dummy_r, dummy_p)
    if not ok:
        return x, np.inf, 0, STATUS_INVALID, False
    res = hl - mtip
    norm = np.sqrt(np.sum(res * res))
    it = 0
    status = STATUS_MAX_ITER
    while it < max_iter:
        if norm <= tol:
            status = STATUS_OK
            break
        it += 1
        fresh = False
        if not jac_valid:
            if not _fd_jacobian(x, hl, fd_step, jac, hs, ei3, gj3, w3, g, ftip, tau_steps, rx, ry):
                return x, norm, it, STATUS_INVALID, False
            jac_valid = True
            fresh = True
        dx = np.linalg.solve(jac, -res)
        alpha = 1.0
        improved = False
        for _ in range(12 if fresh else 1):
            xt = x + alpha * dx
            ht, okt = integrate(xt, hs, ei3, gj3, w3, g, ftip, tau_steps, rx, ry, False,
                                dummy_p, dummy_r, dummy_p)
            if okt:
                rt = ht - mtip
                nt = np.sqrt(np.sum(rt * rt))
                if nt < norm or nt <= tol:
                    # Broyden: jac += (dr - jac dx) dx^T / (dx . dx)
                    step = xt - x
                    dr = rt - res
                    den = np.sum(step * step)
                    if den > 0.0:
                        corr = dr - jac @ step
                        for r in range(3):
                            for c in range(3):
                                jac[r, c] += corr[r] * step[c] / den
                    x = xt
                    hl = ht
                    res = rt
                    norm = nt
                    improved = True
                    break
            alpha *= 0.5
        if not improved:
            if fresh:
                status = STATUS_STALLED
                break
            jac_valid = False
    if norm <= tol:
        status = STATUS_OK
    if status == STATUS_OK:
        integrate(x, hs, ei3, gj3, w3, g, ftip, tau_steps, rx, ry, True, pos, rot, hmom)
    return x, norm, it, status, jac_valid
