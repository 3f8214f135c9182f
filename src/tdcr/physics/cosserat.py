"""Compiled kernels: Kirchhoff-rod statics with tendon loads, integrated by RK4 and solved by shooting.

Formulation (Rucker & Webster 2011, IEEE T-RO 27(6), in "cut" form, with disk-wise tendon routing).
Cut the robot at arc length s and balance the part distal of the cut: rod *and* the tendon pieces
that cross the cut. Tendon/disk contact forces, hole friction and the knots at the termination disks
are then internal, and the rod's internal moment (exerted by the distal part on the proximal one) is

    m(s) = H(s) - sum_i tau_i(s) (A_i - p(s)) x e_i                                   (1)

where tendon i crosses the cut with tension tau_i on the straight chord from hole A_i (in the disk
at the proximal end of the current subsegment) along the unit direction e_i towards the next hole:
between disks a tendon runs straight, not along the backbone (this matters here: the 4 mm necks
bend far more sharply than the tendon line). H(s) is the moment about p(s) of the external loads
distal of s (backbone and disk weights, payload, tip force); it obeys

    H' = -p' x F(s),     F(s) = F_tip + g * (mass distal of s)                        (2)

and is continuous at the disks (a point weight adds the same moment to M and p x F). The rod is
inextensible and unshearable (v = e3; the paper neglects extension, Sec. III), p' = R e3, R' = R[u]x,
and the constitutive law K u = R^T m with K = diag(EI, EI, GJ)(s) gives u algebraically from (1):
a varying EI(s) enters exactly, with no K'(s) term to drop and no jump condition at a diameter step.
The chord directions e_i depend on the next disk's pose, so they are an input of `integrate` (in the
frame of the proximal disk) and `equilibrium` iterates them to a fixed point around the shooting.
Unknowns of the shooting: H(0) (3) only, since the base force F(0) is known in advance (the weight
distal of the cut does not depend on the shape); residual: H(L) - M_tip.

All compiled kernels live in this one file on purpose: numba's on-disk cache (cache=True) is keyed on
the file of each function, so a kernel calling a kernel of another file would keep a stale copy.
"""

from __future__ import annotations

import numpy as np
from numba import njit

STATUS_OK = 0
STATUS_MAX_ITER = 1
STATUS_INVALID = 2      # the integration produced NaN or inf
STATUS_STALLED = 3      # the line search could not reduce the residual


@njit(cache=True)
def _rhs(y, ei, gj, w, g, ftip, tau, amat, emat, uvx, uvy, dy):
    """dy/ds for y = [p (3), R row-major (9), H (3)], tendon chords through amat (m,3) along emat (m,3).

    (uvx, uvy) is the viscous part of the bending curvature (body frame, see `creep` in twin.py): with a
    Prony-series modulus the moment is m = EI0 (u - sum_j f_j u_vj), so u = m / EI0 + uv.
    """
    mx = 0.0
    my = 0.0
    mz = 0.0
    for i in range(tau.shape[0]):
        ti = tau[i]
        if ti == 0.0:
            continue
        dx = amat[i, 0] - y[0]
        dyy = amat[i, 1] - y[1]
        dz = amat[i, 2] - y[2]
        mx += ti * (dyy * emat[i, 2] - dz * emat[i, 1])
        my += ti * (dz * emat[i, 0] - dx * emat[i, 2])
        mz += ti * (dx * emat[i, 1] - dyy * emat[i, 0])
    wx = y[12] - mx                                     # m = H - tendon moment (world)
    wy = y[13] - my
    wz = y[14] - mz
    ux = (y[3] * wx + y[6] * wy + y[9] * wz) / ei + uvx  # u = K^-1 R^T m + uv
    uy = (y[4] * wx + y[7] * wy + y[10] * wz) / ei + uvy
    uz = (y[5] * wx + y[8] * wy + y[11] * wz) / gj
    _kinematics(y, ux, uy, uz, w, g, ftip, dy)


@njit(cache=True)
def _kinematics(y, ux, uy, uz, w, g, ftip, dy):
    """p' = R e3, R' = R [u]x, H' = -p' x F into dy."""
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


CONT_MAX_ITER = 30
CONT_TOL = 1e-13       # 1/m, on the curvature update of the continuous-path solve


@njit(cache=True)
def _rhs_cont(y, ei, gj, w, g, ftip, tau, rx, ry, uvx, uvy, ug, dy):
    """dy/ds with the tendons following the backbone at their pitch radius (Rucker & Webster 2011).

    Tendon i crosses the cut at p + R r_i along its own tangent t_i = R w_i / |w_i|, w_i = e3 + u x r_i
    (v = e3), so the body-frame moment is m_b = R^T H - sum_i tau_i r_i x w_i / |w_i|, implicit in u.
    Solved per stage by a Newton-like iteration whose matrix J = I + K^-1 sum_i tau_i (|r_i|^2 I - r_i r_i^T)
    is the exact Jacobian at w = e3 (the normalisation's derivative is second order in |u r|);
    `ug` (3,) carries the last stage's u as the first guess.
    """
    hx = y[3] * y[12] + y[6] * y[13] + y[9] * y[14]     # R^T H
    hy = y[4] * y[12] + y[7] * y[13] + y[10] * y[14]
    hz = y[5] * y[12] + y[8] * y[13] + y[11] * y[14]
    jac = np.zeros((3, 3))
    jac[0, 0] = 1.0
    jac[1, 1] = 1.0
    jac[2, 2] = 1.0
    for i in range(tau.shape[0]):
        ti = tau[i]
        if ti == 0.0:
            continue
        jac[0, 0] += ti * ry[i] * ry[i] / ei
        jac[0, 1] -= ti * rx[i] * ry[i] / ei
        jac[1, 0] -= ti * rx[i] * ry[i] / ei
        jac[1, 1] += ti * rx[i] * rx[i] / ei
        jac[2, 2] += ti * (rx[i] * rx[i] + ry[i] * ry[i]) / gj
    ux = ug[0]
    uy = ug[1]
    uz = ug[2]
    res = np.empty(3)
    for _ in range(CONT_MAX_ITER):
        mx = hx
        my = hy
        mz = hz
        for i in range(tau.shape[0]):
            ti = tau[i]
            if ti == 0.0:
                continue
            wx = -uz * ry[i]
            wy = uz * rx[i]
            wz = 1.0 + ux * ry[i] - uy * rx[i]
            nw = np.sqrt(wx * wx + wy * wy + wz * wz)
            mx -= ti * (ry[i] * wz) / nw                 # r x w = (ry wz, -rx wz, rx wy - ry wx)
            my -= ti * (-rx[i] * wz) / nw
            mz -= ti * (rx[i] * wy - ry[i] * wx) / nw
        res[0] = ux - (mx / ei + uvx)
        res[1] = uy - (my / ei + uvy)
        res[2] = uz - mz / gj
        d = _solve3(jac, res)
        ux -= d[0]
        uy -= d[1]
        uz -= d[2]
        if abs(d[0]) + abs(d[1]) + abs(d[2]) <= CONT_TOL * (1.0 + abs(ux) + abs(uy) + abs(uz)):
            break
    ug[0] = ux
    ug[1] = uy
    ug[2] = uz
    _kinematics(y, ux, uy, uz, w, g, ftip, dy)


@njit(cache=True)
def integrate(h0, hs, ei3, gj3, w3, g, ftip, tau_steps, step_sub, echord, rx, ry, uv, cont, pos, rot, hmom):
    """RK4 from the clamped base (p = 0, R = I) with H(0) = h0; returns (H(L), ok).

    `uv` (n, 2) is the viscous curvature of each step (zeros: elastic); `cont` 1 routes the tendons
    along the backbone (continuous path, `_rhs_cont`, echord unused) instead of disk-to-disk chords.

    Step k runs over [s_k, s_k + hs[k]] with stiffness/distal mass at its start, midpoint and end in
    ei3/gj3/w3[k], the tendon tensions crossing it in tau_steps[k], and lies in subsegment
    step_sub[k], whose chord directions (in the frame of its proximal disk) are echord[sub] (m, 3).
    Node poses go to pos (K, 3), rot (K, 3, 3) and hmom (K, 3) unless pos has a single row (no record;
    a run-time switch rather than a bool argument, so numba compiles one specialisation, not two).
    """
    n = hs.shape[0]
    record = pos.shape[0] > 1
    m = rx.shape[0]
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
    amat = np.zeros((m, 3))
    emat = np.zeros((m, 3))
    ug = np.zeros(3)
    if record:
        _store(y, 0, pos, rot, hmom)
    for k in range(n):
        if cont == 1:
            h = hs[k]
            tau = tau_steps[k]
            ax = uv[k, 0]
            ay = uv[k, 1]
            _rhs_cont(y, ei3[k, 0], gj3[k, 0], w3[k, 0], g, ftip, tau, rx, ry, ax, ay, ug, k1)
            for j in range(15):
                yt[j] = y[j] + 0.5 * h * k1[j]
            _rhs_cont(yt, ei3[k, 1], gj3[k, 1], w3[k, 1], g, ftip, tau, rx, ry, ax, ay, ug, k2)
            for j in range(15):
                yt[j] = y[j] + 0.5 * h * k2[j]
            _rhs_cont(yt, ei3[k, 1], gj3[k, 1], w3[k, 1], g, ftip, tau, rx, ry, ax, ay, ug, k3)
            for j in range(15):
                yt[j] = y[j] + h * k3[j]
            _rhs_cont(yt, ei3[k, 2], gj3[k, 2], w3[k, 2], g, ftip, tau, rx, ry, ax, ay, ug, k4)
            for j in range(15):
                y[j] += h * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]) / 6.0
            if not np.isfinite(y[12] + y[13] + y[14] + y[0] + y[1] + y[2] + y[3] + y[7] + y[11]):
                return y[12:15].copy(), False
            if record:
                _store(y, k + 1, pos, rot, hmom)
            continue
        if k == 0 or step_sub[k] != step_sub[k - 1]:
            # Entering a subsegment at its proximal disk: holes A_i = p + R r_i, chords e_i = R e_loc.
            sub = step_sub[k]
            for i in range(m):
                for r in range(3):
                    amat[i, r] = y[r] + y[3 + 3 * r] * rx[i] + y[4 + 3 * r] * ry[i]
                    emat[i, r] = (y[3 + 3 * r] * echord[sub, i, 0] + y[4 + 3 * r] * echord[sub, i, 1]
                                  + y[5 + 3 * r] * echord[sub, i, 2])
        h = hs[k]
        tau = tau_steps[k]
        ax = uv[k, 0]
        ay = uv[k, 1]
        _rhs(y, ei3[k, 0], gj3[k, 0], w3[k, 0], g, ftip, tau, amat, emat, ax, ay, k1)
        for j in range(15):
            yt[j] = y[j] + 0.5 * h * k1[j]
        _rhs(yt, ei3[k, 1], gj3[k, 1], w3[k, 1], g, ftip, tau, amat, emat, ax, ay, k2)
        for j in range(15):
            yt[j] = y[j] + 0.5 * h * k2[j]
        _rhs(yt, ei3[k, 1], gj3[k, 1], w3[k, 1], g, ftip, tau, amat, emat, ax, ay, k3)
        for j in range(15):
            yt[j] = y[j] + h * k3[j]
        _rhs(yt, ei3[k, 2], gj3[k, 2], w3[k, 2], g, ftip, tau, amat, emat, ax, ay, k4)
        for j in range(15):
            y[j] += h * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]) / 6.0
        if not np.isfinite(y[12] + y[13] + y[14] + y[0] + y[1] + y[2] + y[3] + y[7] + y[11]):
            return y[12:15].copy(), False
        if record:
            _store(y, k + 1, pos, rot, hmom)
    return y[12:15].copy(), True


@njit(cache=True)
def _store(y, k, pos, rot, hmom):
    for j in range(3):
        pos[k, j] = y[j]
        hmom[k, j] = y[12 + j]
        for i in range(3):
            rot[k, j, i] = y[3 + 3 * j + i]


@njit(cache=True)
def _solve3(a, b):
    """x = a^-1 b for a 3x3 system by Cramer's rule (no LAPACK: keeps the JIT compile short)."""
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    det = a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02
    x = np.empty(3)
    if det == 0.0:
        x[:] = np.nan
        return x
    inv = np.empty((3, 3))
    inv[0, 0] = c00
    inv[1, 0] = c01
    inv[2, 0] = c02
    inv[0, 1] = a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]
    inv[1, 1] = a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]
    inv[2, 1] = a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]
    inv[0, 2] = a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]
    inv[1, 2] = a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]
    inv[2, 2] = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    for r in range(3):
        x[r] = (inv[r, 0] * b[0] + inv[r, 1] * b[1] + inv[r, 2] * b[2]) / det
    return x


@njit(cache=True)
def _least_squares(a, b, k):
    """argmin |a[:, :k] g - b| for a tall a with small k: regularised normal equations, Gauss-Jordan.
    (Plain loops, no BLAS/LAPACK: those make numba's compile several times longer.)"""
    n = a.shape[0]
    m = np.zeros((k, k))
    rhs = np.zeros(k)
    for i in range(k):
        for j in range(k):
            acc = 0.0
            for r in range(n):
                acc += a[r, i] * a[r, j]
            m[i, j] = acc
        acc = 0.0
        for r in range(n):
            acc += a[r, i] * b[r]
        rhs[i] = acc
    scale = 0.0
    for i in range(k):
        scale = max(scale, m[i, i])
    for i in range(k):
        m[i, i] += 1e-12 * scale + 1e-300
    for c in range(k):
        piv = c
        for r in range(c + 1, k):
            if abs(m[r, c]) > abs(m[piv, c]):
                piv = r
        if piv != c:
            for j in range(k):
                tmp = m[c, j]
                m[c, j] = m[piv, j]
                m[piv, j] = tmp
            tmp = rhs[c]
            rhs[c] = rhs[piv]
            rhs[piv] = tmp
        for r in range(k):
            if r != c and m[c, c] != 0.0:
                fct = m[r, c] / m[c, c]
                for j in range(k):
                    m[r, j] -= fct * m[c, j]
                rhs[r] -= fct * rhs[c]
    out = np.empty(k)
    for i in range(k):
        out[i] = rhs[i] / m[i, i] if m[i, i] != 0.0 else 0.0
    return out


@njit(cache=True)
def _fd_jacobian(x, hl, fd_step, jac, hs, ei3, gj3, w3, g, ftip, tau_steps, step_sub, echord, rx, ry, uv, cont):
    """Forward-difference Jacobian of H(L) w.r.t. H(0) into jac; False if an integration failed."""
    dummy_p = np.empty((1, 3))
    dummy_r = np.empty((1, 3, 3))
    for c in range(3):
        xp = x.copy()
        xp[c] += fd_step
        hp, okp = integrate(xp, hs, ei3, gj3, w3, g, ftip, tau_steps, step_sub, echord, rx, ry, uv, cont,
                            dummy_p, dummy_r, dummy_p)
        sign = 1.0
        if not okp:
            xp[c] = x[c] - fd_step
            sign = -1.0
            hp, okp = integrate(xp, hs, ei3, gj3, w3, g, ftip, tau_steps, step_sub, echord, rx, ry, uv, cont,
                                dummy_p, dummy_r, dummy_p)
            if not okp:
                return False
        for r in range(3):
            jac[r, c] = sign * (hp[r] - hl[r]) / fd_step
    return True


@njit(cache=True)
def shoot(h0, mtip, tol, max_iter, fd_step, hs, ei3, gj3, w3, g, ftip, tau_steps, step_sub, echord, rx, ry,
          uv, cont, pos, rot, hmom, jac, jac_valid):
    """Damped quasi-Newton on H(0) so that H(L) = mtip. Returns (H(0), |residual|, iterations, status,
    jac_valid).

    `jac` (3, 3) carries the Jacobian of H(L) w.r.t. H(0) between calls (warm start): it is refreshed
    by forward differences (3 integrations) when missing or when its step fails, and updated by
    Broyden's rank-one formula after every accepted step. A fresh-Jacobian step is halved until the
    residual norm decreases. With STATUS_OK the recorded poses (pos, rot, hmom) are the solution's.
    """
    x = h0.copy()
    # The initial and every trial integration record the poses, so the accepted one is in the buffers
    # on return without an extra integration.
    hl, ok = integrate(x, hs, ei3, gj3, w3, g, ftip, tau_steps, step_sub, echord, rx, ry, uv, cont, pos, rot, hmom)
    if not ok:
        return x, np.inf, 0, STATUS_INVALID, False
    res = hl - mtip
    norm = np.sqrt(np.sum(res * res))
    it = 0
    status = STATUS_MAX_ITER
    last_accepted = True
    while it < max_iter:
        if norm <= tol:
            status = STATUS_OK
            break
        it += 1
        fresh = False
        if not jac_valid:
            if not _fd_jacobian(x, hl, fd_step, jac, hs, ei3, gj3, w3, g, ftip, tau_steps, step_sub, echord,
                                rx, ry, uv, cont):
                return x, norm, it, STATUS_INVALID, False
            jac_valid = True
            fresh = True
        dx = _solve3(jac, -res)
        if not np.isfinite(dx[0] + dx[1] + dx[2]):
            if fresh:
                return x, norm, it, STATUS_STALLED, False
            jac_valid = False
            continue
        alpha = 1.0
        improved = False
        for _ in range(12 if fresh else 1):
            xt = x + alpha * dx
            ht, okt = integrate(xt, hs, ei3, gj3, w3, g, ftip, tau_steps, step_sub, echord, rx, ry, uv, cont,
                                pos, rot, hmom)
            last_accepted = False
            if okt:
                rt = ht - mtip
                nt = np.sqrt(np.sum(rt * rt))
                if nt < norm or nt <= tol:
                    # Broyden: jac += (dr - jac dx) dx^T / (dx . dx)
                    step = xt - x
                    dr = rt - res
                    den = np.sum(step * step)
                    if den > 0.0:
                        corr = np.empty(3)
                        for r in range(3):
                            corr[r] = dr[r] - (jac[r, 0] * step[0] + jac[r, 1] * step[1] + jac[r, 2] * step[2])
                        for r in range(3):
                            for c in range(3):
                                jac[r, c] += corr[r] * step[c] / den
                    x = xt
                    hl = ht
                    res = rt
                    norm = nt
                    improved = True
                    last_accepted = True
                    break
            alpha *= 0.5
        if not improved:
            if fresh:
                status = STATUS_STALLED
                break
            jac_valid = False
    if norm <= tol:
        status = STATUS_OK
    if status == STATUS_OK and not last_accepted:
        integrate(x, hs, ei3, gj3, w3, g, ftip, tau_steps, step_sub, echord, rx, ry, uv, cont, pos, rot, hmom)
    return x, norm, it, status, jac_valid


# --- Outer loop: tendon chords and friction tensions to a fixed point around the shooting ----------
# The straight chord of a tendon in a subsegment depends on the pose of the next disk, and the capstan
# friction at each hole on the angle between consecutive chords (tdcr.physics.friction), so both are
# unknown until the shape is: this kernel alternates "tensions from chords -> shoot -> chords from the
# shape", with Anderson mixing of the chord directions (Walker & Ni 2011; memory `memory`), until no
# chord direction moves by more than `chord_tol`. One call is one equilibrium, with no Python in the loop.

STATUS_CHORDS = 4       # the chord fixed point did not settle within max_passes


@njit(cache=True)
def _frictional_tensions(t_act, tau_prev, mu, mu_s, slip, decide, chords, rot, disk_nodes, term_sub, tau_out):
    """Capstan clip from the actuator to the knot (see friction.py), wraps from the chords' world angles.

    With mu_s > mu (stick-slip) a piece sticks while its ratio to the piece before stays inside
    exp(+-mu_s theta) and, once it breaks loose, slips to the kinetic bound exp(+-mu theta). Whether
    each piece slips (slip[i, k]: +1 to the upper, -1 to the lower bound, 0 stick) is decided when
    `decide` is set (the first chord pass) and then kept, so the chord fixed point sees a continuous
    map. With mu_s == mu this is the plain clip.
    """
    m = t_act.shape[0]
    for i in range(m):
        prev = t_act[i]
        # direction of the tendon before hole 0: along the base axis (world z of the clamped base)
        bx = 0.0
        by = 0.0
        bz = 1.0
        for k in range(tau_out.shape[1]):
            if k >= term_sub[i]:
                tau_out[i, k] = 0.0
                continue
            if mu > 0.0:
                n = disk_nodes[k]
                cx = rot[n, 0, 0] * chords[k, i, 0] + rot[n, 0, 1] * chords[k, i, 1] + rot[n, 0, 2] * chords[k, i, 2]
                cy = rot[n, 1, 0] * chords[k, i, 0] + rot[n, 1, 1] * chords[k, i, 1] + rot[n, 1, 2] * chords[k, i, 2]
                cz = rot[n, 2, 0] * chords[k, i, 0] + rot[n, 2, 1] * chords[k, i, 1] + rot[n, 2, 2] * chords[k, i, 2]
                dot = bx * cx + by * cy + bz * cz
                nrm = np.sqrt((cx * cx + cy * cy + cz * cz) * (bx * bx + by * by + bz * bz))
                c = min(1.0, max(-1.0, dot / nrm))
                theta = np.arccos(c)
                lo = prev * np.exp(-mu * theta)
                hi = prev * np.exp(mu * theta)
                if mu_s > mu:
                    if decide:
                        slip[i, k] = 0
                        if tau_prev[i, k] > prev * np.exp(mu_s * theta):
                            slip[i, k] = 1
                        elif tau_prev[i, k] < prev * np.exp(-mu_s * theta):
                            slip[i, k] = -1
                    if slip[i, k] == 1:
                        cur = hi
                    elif slip[i, k] == -1:
                        cur = lo
                    else:
                        cur = tau_prev[i, k]
                else:
                    cur = min(hi, max(lo, tau_prev[i, k]))
                bx = cx
                by = cy
                bz = cz
            else:
                cur = prev
            tau_out[i, k] = cur
            prev = cur


@njit(cache=True)
def _chords_of(pos, rot, disk_nodes, rx, ry, out):
    """Unit chord directions (n_sub, m, 3) between consecutive holes, in the proximal disk's frame."""
    for k in range(out.shape[0]):
        a = disk_nodes[k]
        b = disk_nodes[k + 1]
        for i in range(rx.shape[0]):
            d = np.empty(3)
            for r in range(3):
                ha = pos[a, r] + rot[a, r, 0] * rx[i] + rot[a, r, 1] * ry[i]
                hb = pos[b, r] + rot[b, r, 0] * rx[i] + rot[b, r, 1] * ry[i]
                d[r] = hb - ha
            nrm = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            for r in range(3):
                out[k, i, r] = (rot[a, 0, r] * d[0] + rot[a, 1, r] * d[1] + rot[a, 2, r] * d[2]) / nrm


@njit(cache=True)
def equilibrium(h0, chords, t_act, tau_prev, mu, mu_s, mtip, tol, max_iter, fd_step, chord_tol, max_passes,
                memory, hs, ei3, gj3, w3, g, ftip, step_sub, crossing, disk_nodes, term_sub, rx, ry, uv, cont,
                pos, rot, hmom, jac, jac_valid, tau_out):
    """Returns (H(0), residual, newton_iterations, passes, status, jac_valid); chords/tau_out updated.

    pos/rot hold the previous solution on entry (used for the first pass's wrap angles) and the new
    one on return. On a status other than STATUS_OK nothing returned is an equilibrium.
    """
    n_sub = chords.shape[0]
    m = chords.shape[1]
    nx = n_sub * m * 2
    tau_steps = np.zeros((hs.shape[0], m))
    new = np.empty((n_sub, m, 3))
    x = np.empty(nx)
    for k in range(n_sub):
        for i in range(m):
            x[(k * m + i) * 2] = chords[k, i, 0]
            x[(k * m + i) * 2 + 1] = chords[k, i, 1]
    dxh = np.zeros((nx, memory))
    dfh = np.zeros((nx, memory))
    x_prev = np.zeros(nx)
    f_prev = np.zeros(nx)
    nh = 0
    have_prev = False
    best = np.inf
    iters = 0
    status = STATUS_MAX_ITER
    res = np.inf
    slip = np.zeros((m, n_sub), dtype=np.int64)
    for passes in range(1, max_passes + 1):
        _frictional_tensions(t_act, tau_prev, mu, mu_s, slip, passes == 1, chords, rot, disk_nodes, term_sub,
                             tau_out)
        for s in range(hs.shape[0]):
            for i in range(m):
                tau_steps[s, i] = tau_out[i, step_sub[s]] if crossing[s, i] else 0.0
        h0, res, it, status, jac_valid = shoot(h0, mtip, tol, max_iter, fd_step, hs, ei3, gj3, w3, g, ftip,
                                               tau_steps, step_sub, chords, rx, ry, uv, cont, pos, rot, hmom,
                                               jac, jac_valid)
        iters += it
        if status != STATUS_OK:
            return h0, res, iters, passes, status, jac_valid
        _chords_of(pos, rot, disk_nodes, rx, ry, new)
        f = np.empty(nx)
        move = 0.0
        for k in range(n_sub):
            for i in range(m):
                for c in range(2):
                    j = (k * m + i) * 2 + c
                    f[j] = new[k, i, c] - x[j]
                    move = max(move, abs(f[j]))
        if move < chord_tol:
            for k in range(n_sub):
                for i in range(m):
                    for c in range(3):
                        chords[k, i, c] = new[k, i, c]
            return h0, res, iters, passes, STATUS_OK, jac_valid
        if move > 0.9 * best:                # Anderson stagnates: restart the history
            nh = 0
            have_prev = False
        best = min(best, move)
        if have_prev:
            if nh == memory:                 # drop the oldest column
                for c in range(memory - 1):
                    for j in range(nx):
                        dxh[j, c] = dxh[j, c + 1]
                        dfh[j, c] = dfh[j, c + 1]
                nh -= 1
            for j in range(nx):
                dxh[j, nh] = x[j] - x_prev[j]
                dfh[j, nh] = f[j] - f_prev[j]
            nh += 1
        for j in range(nx):
            x_prev[j] = x[j]
            f_prev[j] = f[j]
        have_prev = True
        if nh > 0:
            gamma = _least_squares(dfh, f, nh)
            for j in range(nx):
                acc = 0.0
                for c in range(nh):
                    acc += (dxh[j, c] + dfh[j, c]) * gamma[c]
                x[j] = x[j] + f[j] - acc
        else:
            for j in range(nx):
                x[j] += f[j]
        for k in range(n_sub):
            for i in range(m):
                a = x[(k * m + i) * 2]
                b = x[(k * m + i) * 2 + 1]
                zz = 1.0 - a * a - b * b
                if zz <= 0.0:                # a chord would turn backwards: outside the robot's range
                    return h0, res, iters, passes, STATUS_INVALID, jac_valid
                chords[k, i, 0] = a
                chords[k, i, 1] = b
                chords[k, i, 2] = np.sqrt(zz)
    return h0, res, iters, max_passes, STATUS_CHORDS, jac_valid


@njit(cache=True)
def step_curvatures(rotations, hs):
    """(n, 2) 1/m: mean bending curvature (body x, y) of each integration step, the log map of
    R_k^T R_{k+1} (axis * angle) over the step length, from the node frames rotations (n + 1, 3, 3).
    The creep state's input (tdcr.physics.creep), once per twin step."""
    n = hs.shape[0]
    out = np.empty((n, 2))
    for k in range(n):
        r0 = rotations[k]
        r1 = rotations[k + 1]
        a = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                a[i, j] = r0[0, i] * r1[0, j] + r0[1, i] * r1[1, j] + r0[2, i] * r1[2, j]
        vx = 0.5 * (a[2, 1] - a[1, 2])
        vy = 0.5 * (a[0, 2] - a[2, 0])
        vz = 0.5 * (a[1, 0] - a[0, 1])
        sin = np.sqrt(vx * vx + vy * vy + vz * vz)
        cos = 0.5 * (a[0, 0] + a[1, 1] + a[2, 2] - 1.0)
        scale = np.arctan2(sin, cos) / sin if sin > 1e-12 else 1.0
        out[k, 0] = vx * scale / hs[k]
        out[k, 1] = vy * scale / hs[k]
    return out
