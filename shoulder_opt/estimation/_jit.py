"""numba kernel of the per-sample least squares (imported through :mod:`shoulder_opt._numba`).

:func:`gauss_newton` is :func:`shoulder_opt.estimation._fast.gauss_newton` with
``second_order=True`` and ``skip_last_eval=True`` (the only way the library calls it): damped
Newton on ``A + S`` where that is positive definite, else damped Gauss-Newton, the same
acceptance, damping and stopping rules, the optional pose prior, ``predict_stop``. The residual
kernel is :func:`shoulder_opt.estimation._kernels.evaluate_newton` as a loop over the legs with
every expression in the same order, so both paths agree to rounding (the tests compare them).

Output buffer (``GN_LEN`` float64): ``R`` ``[0:9]`` (row major), iterations ``[9]``, converged
``[10]``, cost ``[11]``, residuals ``[12:16]`` [m], Jacobian rows ``[16:28]`` [m/rad], normal
matrix ``A`` ``[28:34]`` (a00 a01 a02 a11 a12 a22).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import boolean, float64, int64, types

GN_LEN = 34
_T9, _T4 = types.UniTuple(float64, 9), types.UniTuple(float64, 4)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _evaluate_newton(R, lm, w, a, m, r, J, A, g, S):
    """Fills r (4), J (4, 3), A (6), g (3), S (6) at R (9,); returns the cost."""
    cost = 0.0
    for k in range(6):
        A[k] = 0.0
        S[k] = 0.0
    for k in range(3):
        g[k] = 0.0
    for i in range(4):
        mx, my, mz = m[i, 0], m[i, 1], m[i, 2]
        ax, ay, az = a[i, 0], a[i, 1], a[i, 2]
        cx = R[0] * mx + R[1] * my + R[2] * mz
        cy = R[3] * mx + R[4] * my + R[5] * mz
        cz = R[6] * mx + R[7] * my + R[8] * mz
        Lx, Ly, Lz = cx - ax, cy - ay, cz - az
        ln = math.sqrt(Lx * Lx + Ly * Ly + Lz * Lz)
        inv = 1.0 / ln
        j0 = (cy * Lz - cz * Ly) * inv
        j1 = (cz * Lx - cx * Lz) * inv
        j2 = (cx * Ly - cy * Lx) * inv
        ri = ln - lm[i]
        wi = w[i]
        wj0, wj1, wj2 = wi * j0, wi * j1, wi * j2
        f = wi * ri * inv
        ac = ax * cx + ay * cy + az * cz
        r[i] = ri
        J[i, 0], J[i, 1], J[i, 2] = j0, j1, j2
        cost += wi * ri * ri
        A[0] += wj0 * j0
        A[1] += wj0 * j1
        A[2] += wj0 * j2
        A[3] += wj1 * j1
        A[4] += wj1 * j2
        A[5] += wj2 * j2
        g[0] += wj0 * ri
        g[1] += wj1 * ri
        g[2] += wj2 * ri
        S[0] += f * (ac - ax * cx - j0 * j0)
        S[3] += f * (ac - ay * cy - j1 * j1)
        S[5] += f * (ac - az * cz - j2 * j2)
        S[1] -= f * (0.5 * (ax * cy + cx * ay) + j0 * j1)
        S[2] -= f * (0.5 * (ax * cz + cx * az) + j0 * j2)
        S[4] -= f * (0.5 * (ay * cz + cy * az) + j1 * j2)
    return cost


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _exp_left(d0, d1, d2, R, out):
    """out = expm([d]x) @ R (Rodrigues, as ``_fast.exp_left``)."""
    t2 = d0 * d0 + d1 * d1 + d2 * d2
    if t2 < 1e-16:
        s, c = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    else:
        t = math.sqrt(t2)
        s, c = math.sin(t) / t, (1.0 - math.cos(t)) / t2
    e00 = 1.0 + c * (d0 * d0 - t2)
    e11 = 1.0 + c * (d1 * d1 - t2)
    e22 = 1.0 + c * (d2 * d2 - t2)
    e01, e10 = c * d0 * d1 - s * d2, c * d0 * d1 + s * d2
    e02, e20 = c * d0 * d2 + s * d1, c * d0 * d2 - s * d1
    e12, e21 = c * d1 * d2 - s * d0, c * d1 * d2 + s * d0
    for j in range(3):
        r0j, r1j, r2j = R[j], R[3 + j], R[6 + j]
        out[j] = e00 * r0j + e01 * r1j + e02 * r2j
        out[3 + j] = e10 * r0j + e11 * r1j + e12 * r2j
        out[6 + j] = e20 * r0j + e21 * r1j + e22 * r2j


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _add_prior(R, Q, mu, cost, A, g):
    """cost + mu |log(R Q^T)|^2, with A and g updated in place (as ``_fast._add_prior``)."""
    m00 = R[0] * Q[0] + R[1] * Q[1] + R[2] * Q[2]
    m11 = R[3] * Q[3] + R[4] * Q[4] + R[5] * Q[5]
    m22 = R[6] * Q[6] + R[7] * Q[7] + R[8] * Q[8]
    m01 = R[0] * Q[3] + R[1] * Q[4] + R[2] * Q[5]
    m10 = R[3] * Q[0] + R[4] * Q[1] + R[5] * Q[2]
    m02 = R[0] * Q[6] + R[1] * Q[7] + R[2] * Q[8]
    m20 = R[6] * Q[0] + R[7] * Q[1] + R[8] * Q[2]
    m12 = R[3] * Q[6] + R[4] * Q[7] + R[5] * Q[8]
    m21 = R[6] * Q[3] + R[7] * Q[4] + R[8] * Q[5]
    vx, vy, vz = 0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01)
    sin_t = math.sqrt(vx * vx + vy * vy + vz * vz)
    cos_t = 0.5 * (m00 + m11 + m22 - 1.0)
    t = math.atan2(sin_t, cos_t)
    f = 1.0 + sin_t * sin_t / 6.0 if sin_t < 1e-8 else t / sin_t
    e0, e1, e2 = vx * f, vy * f, vz * f
    A[0] += mu
    A[3] += mu
    A[5] += mu
    g[0] += mu * e0
    g[1] += mu * e1
    g[2] += mu * e2
    return cost + mu * (e0 * e0 + e1 * e1 + e2 * e2)


@numba.njit([float64[::1](_T9, _T4, _T4, float64[:, :], float64[:, :], float64, int64, boolean, _T9, float64, boolean)],
            cache=True, nogil=True, error_model="numpy")
def gauss_newton(R0, lm, w, a, m, xtol, max_iter, has_prior, Q, mu, predict_stop):
    """See the module doc; ``a``, ``m``: base and moving points (4, 3) [m]."""
    out = np.empty(GN_LEN)
    lmv = np.array(lm)
    wv = np.array(w)
    Qv = np.array(Q)
    R = np.array(R0)
    r, J = np.empty(4), np.empty((4, 3))
    A, g, S = np.empty(6), np.empty(3), np.empty(6)
    Rt = np.empty(9)
    rt, Jt = np.empty(4), np.empty((4, 3))
    At, gt, St = np.empty(6), np.empty(3), np.empty(6)
    cost = _evaluate_newton(R, lmv, wv, a, m, r, J, A, g, S)
    if has_prior:
        cost = _add_prior(R, Qv, mu, cost, A, g)
    lam = 0.0
    it = 0
    converged = False
    wsum = wv[0] + wv[1] + wv[2] + wv[3]
    prev = 0.0
    while it < max_iter:
        it += 1
        a00, a01, a02, a11, a12, a22 = A[0], A[1], A[2], A[3], A[4], A[5]
        if lam > 0.0:
            a00, a11, a22 = a00 * (1.0 + lam), a11 * (1.0 + lam), a22 * (1.0 + lam)
        have_d = False
        newton = False
        d0 = d1 = d2 = 0.0
        h00, h01, h02, h11, h12, h22 = a00 + S[0], a01 + S[1], a02 + S[2], a11 + S[3], a12 + S[4], a22 + S[5]
        c00 = h11 * h22 - h12 * h12
        c01 = h02 * h12 - h01 * h22
        c02 = h01 * h12 - h02 * h11
        det = h00 * c00 + h01 * c01 + h02 * c02
        if h00 > 0.0 and h00 * h11 - h01 * h01 > 0.0 and det > 1e-14 * (h00 + h11 + h22) ** 3:
            g0, g1, g2 = g[0], g[1], g[2]
            inv = -1.0 / det
            c11 = h00 * h22 - h02 * h02
            c12 = h01 * h02 - h00 * h12
            c22 = h00 * h11 - h01 * h01
            d0 = (c00 * g0 + c01 * g1 + c02 * g2) * inv
            d1 = (c01 * g0 + c11 * g1 + c12 * g2) * inv
            d2 = (c02 * g0 + c12 * g1 + c22 * g2) * inv
            have_d = True
            newton = lam == 0.0
        if not have_d:  # Gauss-Newton on A (+ damping): solve_sym3
            c00 = a11 * a22 - a12 * a12
            c01 = a02 * a12 - a01 * a22
            c02 = a01 * a12 - a02 * a11
            det = a00 * c00 + a01 * c01 + a02 * c02
            scale = (a00 + a11 + a22) ** 3
            if not (abs(det) > 1e-14 * scale):
                lam = max(lam * 10.0, 1e-6)
                if lam > 1e12:
                    break
                continue
            c11 = a00 * a22 - a02 * a02
            c12 = a01 * a02 - a00 * a12
            c22 = a00 * a11 - a01 * a01
            b0, b1, b2 = g[0], g[1], g[2]
            inv = 1.0 / det
            d0 = -((c00 * b0 + c01 * b1 + c02 * b2) * inv)
            d1 = -((c01 * b0 + c11 * b1 + c12 * b2) * inv)
            d2 = -((c02 * b0 + c12 * b1 + c22 * b2) * inv)
        step = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if lam == 0.0 and (
            step < xtol
            or (predict_stop and newton and 0.0 < step < 0.1 * prev and step * step * step < 1e-4 * xtol * prev * prev)
        ):
            _exp_left(d0, d1, d2, R, Rt)
            R[:] = Rt
            for i in range(4):
                r[i] = r[i] + J[i, 0] * d0 + J[i, 1] * d1 + J[i, 2] * d2
            converged = True
            break
        _exp_left(d0, d1, d2, R, Rt)
        cost_t = _evaluate_newton(Rt, lmv, wv, a, m, rt, Jt, At, gt, St)
        if has_prior:
            cost_t = _add_prior(Rt, Qv, mu, cost_t, At, gt)
        if cost_t <= cost * (1.0 + 1e-8) + 1e-15 * math.sqrt(cost * wsum) + 1e-30:
            R[:] = Rt
            r[:] = rt
            J[:, :] = Jt
            A[:] = At
            g[:] = gt
            S[:] = St
            cost = cost_t
            prev = step if newton else 0.0
            lam = 0.0 if lam < 1e-7 else lam * 0.1
            if step < xtol:
                converged = True
                break
        else:
            lam = max(lam * 10.0, 1e-6)
            if lam > 1e12:
                converged = step < 1e3 * xtol
                break
    out[0:9] = R
    out[9] = it
    out[10] = 1.0 if converged else 0.0
    out[11] = cost
    out[12:16] = r
    for i in range(4):
        out[16 + 3 * i], out[17 + 3 * i], out[18 + 3 * i] = J[i, 0], J[i, 1], J[i, 2]
    out[28:34] = A
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _solve_sym3_unguarded(A, b):
    """As ``_vectorised.solve_sym3`` for one sample (no singularity guard: inf / NaN propagate)."""
    a00, a01, a02, a11, a12, a22 = A[0], A[1], A[2], A[3], A[4], A[5]
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    inv = 1.0 / det
    b0, b1, b2 = b[0], b[1], b[2]
    return ((c00 * b0 + c01 * b1 + c02 * b2) * inv, (c01 * b0 + c11 * b1 + c12 * b2) * inv,
            (c02 * b0 + c12 * b1 + c22 * b2) * inv)


@numba.njit([types.Tuple((float64[:, ::1], float64[:, ::1], float64[:, :, ::1], float64[::1], float64[:, ::1],
                          int64[::1], boolean[::1]))(float64[:, :], float64[:, :], float64[:], float64[:, :],
                                                     float64[:, :], float64, int64)],
            cache=True, nogil=True, error_model="numpy")
def batch_gauss_newton(R0, lm, w, a, m, xtol, max_iter):
    """The batch least squares of :func:`shoulder_opt.estimation.lsq.forward_kinematics_lsq_batch`
    (damped Gauss-Newton on ``A``, evaluated at the final iterate), one sample at a time.

    Args: starts R0 (N, 9) row-major, lengths lm (N, 4) [m], weights w (4,), points a, m (4, 3).
    Returns ``(R (N, 9), r (N, 4), J (N, 4, 3), cost (N,), A (N, 6), iterations (N,), converged (N,))``.
    """
    N = R0.shape[0]
    Ro, ro, Jo = np.empty((N, 9)), np.empty((N, 4)), np.empty((N, 4, 3))
    co, Ao = np.empty(N), np.empty((N, 6))
    its, conv = np.zeros(N, dtype=np.int64), np.zeros(N, dtype=np.bool_)
    slack = 1e-15 * math.sqrt(w[0] + w[1] + w[2] + w[3])
    R, Rt = np.empty(9), np.empty(9)
    r, J, A, g, S = np.empty(4), np.empty((4, 3)), np.empty(6), np.empty(3), np.empty(6)
    rt, Jt, At, gt = np.empty(4), np.empty((4, 3)), np.empty(6), np.empty(3)
    Ad = np.empty(6)
    for k in range(N):
        R[:] = R0[k]
        lk = lm[k]
        cost = _evaluate_newton(R, lk, w, a, m, r, J, A, g, S)
        lam = 0.0
        it = 0
        ok = False
        for _ in range(max_iter):
            Ad[:] = A
            damp = 1.0 + lam
            Ad[0] *= damp
            Ad[3] *= damp
            Ad[5] *= damp
            tr = 1e-15 * (A[0] + A[3] + A[5])
            Ad[0] += tr
            Ad[3] += tr
            Ad[5] += tr
            s0, s1, s2 = _solve_sym3_unguarded(Ad, g)
            d0, d1, d2 = -s0, -s1, -s2
            step = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            _exp_left(d0, d1, d2, R, Rt)
            ct = _evaluate_newton(Rt, lk, w, a, m, rt, Jt, At, gt, S)
            it += 1
            acc = ct <= cost * (1.0 + 1e-8) + slack * math.sqrt(cost) + 1e-30
            if acc:
                R[:] = Rt
                r[:] = rt
                J[:, :] = Jt
                A[:] = At
                g[:] = gt
                cost = ct
                lam = 0.0 if lam < 1e-7 else lam * 0.1
            else:
                lam = max(lam * 10.0, 1e-6)
            small = step < xtol
            stuck = (not acc) and lam > 1e12
            if (acc and small) or stuck:
                ok = (acc and small) or (stuck and step < 1e3 * xtol)
                break
        Ro[k], ro[k], Jo[k], co[k], Ao[k] = R, r, J, cost, A
        its[k], conv[k] = it, ok
    return Ro, ro, Jo, co, Ao, its, conv
