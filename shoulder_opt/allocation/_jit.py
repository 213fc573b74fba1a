"""numba kernels of the exact four-leg allocation path (imported only through :mod:`._compiled`).

Same maths and operation order as :func:`shoulder_opt.allocation.nullspace.solve_exact`, on
arrays; see :mod:`._compiled` for the buffer and parameter layouts and what is handed back.
Compiled at import with explicit signatures (any memory layout) and cached on disk.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import float64

from shoulder_opt.allocation._compiled import CODE_BAD_INPUT, CODE_FALLBACK, OUT_LEN
from shoulder_opt.allocation.nullspace import N_EPS

jit = numba.njit(cache=True, nogil=True, error_model="numpy")
A1, A2, A3 = float64[:], float64[:, :], float64[:, :, :]


@jit
def interval(fp, n, lo, hi, tol):
    a, b, ok = -math.inf, math.inf, True
    for i in range(4):
        ni = n[i]
        if abs(ni) < N_EPS:
            if fp[i] < lo[i] - tol or fp[i] > hi[i] + tol:
                ok = False
            continue
        t1, t2 = (lo[i] - fp[i]) / ni, (hi[i] - fp[i]) / ni
        if ni < 0:
            t1, t2 = t2, t1
        if t1 > a:
            a = t1
        if t2 < b:
            b = t2
    return a, b, ok

@jit
def concave_max(s, r, K, a, b, ref):
    """argmax over [a, b] of min_k (s_k lam + r_k) closest to ref -> (lam, lo, hi)."""
    v = math.inf
    has_up, has_down = False, False
    for k in range(K):
        if s[k] > N_EPS:
            has_up = True
        elif s[k] < -N_EPS:
            has_down = True
        elif r[k] < v:
            v = r[k]
    for u in range(K):
        su = s[u]
        if not su > N_EPS:
            continue
        ru = r[u]
        for d in range(K):
            sd = s[d]
            if not sd < -N_EPS:
                continue
            h = su * (r[d] - ru) / (su - sd) + ru
            if h < v:
                v = h
    if v == math.inf:
        if has_up:
            lam_l, lam_r = math.inf, math.inf
        elif has_down:
            lam_l, lam_r = -math.inf, -math.inf
        else:
            lam_l, lam_r = -math.inf, math.inf
    else:
        lam_l, lam_r = -math.inf, math.inf
        for k in range(K):
            if s[k] > N_EPS:
                x = (v - r[k]) / s[k]
                if x > lam_l:
                    lam_l = x
            elif s[k] < -N_EPS:
                x = (v - r[k]) / s[k]
                if x < lam_r:
                    lam_r = x
        if lam_l > lam_r:
            lam_l = lam_r = 0.5 * (lam_l + lam_r)
    lo_ = lam_l if lam_l >= a else a
    hi_ = lam_r if lam_r <= b else b
    if lo_ > hi_:
        lo_ = hi_ = a if lam_r < a else b
    lam = ref if ref >= lo_ else lo_
    if lam > hi_:
        lam = hi_
    return lam, lo_, hi_

@jit
def _pl_quadratic(s, r, K, c, a, b, h, lam0):
    """``(c clipped to [a, b], -min_k (s_k c + r_k) + h/2 (c - lam0)^2)``."""
    c = min(max(c, a), b)
    g = math.inf
    for k in range(K):
        e = s[k] * c + r[k]
        if e < g:
            g = e
    return c, -g + 0.5 * h * (c - lam0) ** 2


@jit
def convex_pl_quadratic_min(s, r, K, a, b, h, lam0):
    """argmin over [a, b] of -min_k (s_k lam + r_k) + h/2 (lam - lam0)^2, ``h > 0``: the ends,
    the stationary point of each piece and the breakpoints, in the pure-Python path's order."""
    best, best_val = _pl_quadratic(s, r, K, a, a, b, h, lam0)
    c, val = _pl_quadratic(s, r, K, b, a, b, h, lam0)
    if val < best_val:
        best, best_val = c, val
    for k in range(K):
        c, val = _pl_quadratic(s, r, K, lam0 + s[k] / h, a, b, h, lam0)
        if val < best_val:
            best, best_val = c, val
    for i in range(K):
        for j in range(i + 1, K):
            if abs(s[i] - s[j]) > N_EPS:
                c, val = _pl_quadratic(s, r, K, (r[j] - r[i]) / (s[i] - s[j]), a, b, h, lam0)
                if val < best_val:
                    best, best_val = c, val
    return best


@jit
def core(J, tau, prev, P, out):
    """One four-leg allocation into ``out`` (OUT_LEN); returns the status code."""
    if J.shape[0] != 4 or J.shape[1] != 3 or tau.shape[0] != 3 or prev.shape[0] < 4:
        return CODE_BAD_INPUT
    for i in range(4):
        for j in range(3):
            if not math.isfinite(J[i, j]):
                return CODE_BAD_INPUT
    for j in range(3):
        if not math.isfinite(tau[j]):
            return CODE_BAD_INPUT
    has_prev = True
    for i in range(4):
        if math.isinf(prev[i]):
            return CODE_BAD_INPUT
        if math.isnan(prev[i]):
            has_prev = False
    a0, a1, a2 = J[0, 0], J[0, 1], J[0, 2]
    b0, b1, b2 = J[1, 0], J[1, 1], J[1, 2]
    c0, c1, c2 = J[2, 0], J[2, 1], J[2, 2]
    d0, d1, d2 = J[3, 0], J[3, 1], J[3, 2]
    t0, t1, t2 = tau[0], tau[1], tau[2]
    cd0, cd1, cd2 = c1 * d2 - c2 * d1, c2 * d0 - c0 * d2, c0 * d1 - c1 * d0
    bd0, bd1, bd2 = b1 * d2 - b2 * d1, b2 * d0 - b0 * d2, b0 * d1 - b1 * d0
    bc0, bc1, bc2 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
    D1 = b0 * cd0 + b1 * cd1 + b2 * cd2
    D2 = a0 * cd0 + a1 * cd1 + a2 * cd2
    D3 = a0 * bd0 + a1 * bd1 + a2 * bd2
    D4 = a0 * bc0 + a1 * bc1 + a2 * bc2
    out[11], out[12], out[13], out[14] = D1, D2, D3, D4
    norm = math.sqrt(D1 * D1 + D2 * D2 + D3 * D3 + D4 * D4)
    scale = 0.0
    for i in range(4):
        for j in range(3):
            if abs(J[i, j]) > scale:
                scale = abs(J[i, j])
    if not norm > 1e-14 * scale**3:
        return CODE_FALLBACK
    if D1 - D2 + D3 - D4 < 0:
        norm = -norm
    n = np.empty(4)
    n[0], n[1], n[2], n[3] = D1 / norm, -D2 / norm, D3 / norm, -D4 / norm
    m1, m2, m3, m4 = abs(D1), abs(D2), abs(D3), abs(D4)
    f0 = np.empty(4)
    if m1 >= m2 and m1 >= m3 and m1 >= m4:
        f0[0] = 0.0
        f0[1] = (cd0 * t0 + cd1 * t1 + cd2 * t2) / D1
        f0[2] = -(bd0 * t0 + bd1 * t1 + bd2 * t2) / D1
        f0[3] = (bc0 * t0 + bc1 * t1 + bc2 * t2) / D1
    elif m2 >= m3 and m2 >= m4:
        ad0, ad1, ad2 = a1 * d2 - a2 * d1, a2 * d0 - a0 * d2, a0 * d1 - a1 * d0
        ac0, ac1, ac2 = a1 * c2 - a2 * c1, a2 * c0 - a0 * c2, a0 * c1 - a1 * c0
        f0[0] = (cd0 * t0 + cd1 * t1 + cd2 * t2) / D2
        f0[1] = 0.0
        f0[2] = -(ad0 * t0 + ad1 * t1 + ad2 * t2) / D2
        f0[3] = (ac0 * t0 + ac1 * t1 + ac2 * t2) / D2
    elif m3 >= m4:
        ad0, ad1, ad2 = a1 * d2 - a2 * d1, a2 * d0 - a0 * d2, a0 * d1 - a1 * d0
        ab0, ab1, ab2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        f0[0] = (bd0 * t0 + bd1 * t1 + bd2 * t2) / D3
        f0[1] = -(ad0 * t0 + ad1 * t1 + ad2 * t2) / D3
        f0[2] = 0.0
        f0[3] = (ab0 * t0 + ab1 * t1 + ab2 * t2) / D3
    else:
        ac0, ac1, ac2 = a1 * c2 - a2 * c1, a2 * c0 - a0 * c2, a0 * c1 - a1 * c0
        ab0, ab1, ab2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        f0[0] = (bc0 * t0 + bc1 * t1 + bc2 * t2) / D4
        f0[1] = -(ac0 * t0 + ac1 * t1 + ac2 * t2) / D4
        f0[2] = (ab0 * t0 + ab1 * t1 + ab2 * t2) / D4
        f0[3] = 0.0
    proj = f0[0] * n[0] + f0[1] * n[1] + f0[2] * n[2] + f0[3] * n[3]
    fp = np.empty(4)
    for i in range(4):
        fp[i] = f0[i] - proj * n[i]
    lo, hi, tol = P[0:4], P[4:8], P[12]
    code = 0
    a, b, ok = interval(fp, n, lo, hi, tol)
    if not ok or a > b:
        return CODE_FALLBACK
    s8, r8 = np.empty(8), np.empty(8)
    step = P[15]
    if has_prev and not math.isnan(step):
        plo, phi = np.empty(4), np.empty(4)
        for i in range(4):
            plo[i], phi[i] = prev[i] - step, prev[i] + step
        ra, rb, rok = interval(fp, n, plo, phi, 0.0)
        if not rok or max(a, ra) > min(b, rb):
            for i in range(4):
                d = fp[i] - prev[i]
                s8[2 * i], r8[2 * i], s8[2 * i + 1], r8[2 * i + 1] = n[i], d, -n[i], -d
            _, a, b = concave_max(s8, r8, 8, a, b, 0.0)
            code = 2
        else:
            a, b = max(a, ra), min(b, rb)
    p = P[13]
    if not math.isnan(p):
        plo, phi = np.full(4, p), np.full(4, math.inf)
        pa, pb, pok = interval(fp, n, plo, phi, 0.0)
        if not pok or max(a, pa) > min(b, pb):
            _, a, b = concave_max(n, fp, 4, a, b, 0.0)
            if code == 0:
                code = 1
        else:
            a, b = max(a, pa), min(b, pb)
    # objective on the final interval
    w = P[8:12]
    swn = w[0] * n[0] * fp[0] + w[1] * n[1] * fp[1] + w[2] * n[2] * fp[2] + w[3] * n[3] * fp[3]
    swnn = w[0] * n[0] * n[0] + w[1] * n[1] * n[1] + w[2] * n[2] * n[2] + w[3] * n[3] * n[3]
    rho = P[14] if has_prev else 0.0
    obj = int(P[16])
    if obj <= 1:
        num = -swn
        if rho:
            acc = 0.0
            for i in range(4):
                acc += n[i] * (prev[i] - fp[i])
            num += rho * acc
        lam = num / (swnn + rho)
        lam = min(max(lam, a), b)
    else:
        for i in range(4):
            if obj == 3:
                d = fp[i] - 0.0
                s8[2 * i], r8[2 * i], s8[2 * i + 1], r8[2 * i + 1] = n[i], d, -n[i], -d
            else:
                s8[i], r8[i], s8[4 + i], r8[4 + i] = n[i], fp[i] - lo[i], -n[i], hi[i] - fp[i]
        if rho:
            lam0 = 0.0
            for i in range(4):
                lam0 += n[i] * (prev[i] - fp[i])
            lam = convex_pl_quadratic_min(s8, r8, 8, a, b, rho, lam0)
        else:
            lam, _, _ = concave_max(s8, r8, 8, a, b, -swn / swnn)
    margin, fmin, lam_f = math.inf, math.inf, 0.0
    for i in range(4):
        f = min(max(fp[i] + lam * n[i], lo[i]), hi[i])
        out[i] = f
        out[7 + i] = n[i]
        g = min(f - lo[i], hi[i] - f)
        if g < margin:
            margin = g
        if f < fmin:
            fmin = f
        lam_f += n[i] * out[i]
    for j in range(3):
        out[4 + j] = J[0, j] * out[0] + J[1, j] * out[1] + J[2, j] * out[2] + J[3, j] * out[3] - tau[j]
    out[15], out[16], out[17], out[18] = lam_f, margin, fmin, code
    return code

@jit
def jacobian_from_angles(angles, geom, J):
    """J (4, 3) at ZYX angles from ``geom`` = moving points (4, 3) over base points (4, 3)."""
    tx, ty, tz = angles[0], angles[1], angles[2]
    cx, sx, cy, sy, cz, sz = math.cos(tx), math.sin(tx), math.cos(ty), math.sin(ty), math.cos(tz), math.sin(tz)
    r00, r01, r02 = cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx
    r10, r11, r12 = sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx
    r20, r21, r22 = -sy, cy * sx, cy * cx
    for i in range(4):
        m0, m1, m2 = geom[i, 0], geom[i, 1], geom[i, 2]
        c0 = r00 * m0 + r01 * m1 + r02 * m2
        c1 = r10 * m0 + r11 * m1 + r12 * m2
        c2 = r20 * m0 + r21 * m1 + r22 * m2
        L0, L1, L2 = c0 - geom[4 + i, 0], c1 - geom[4 + i, 1], c2 - geom[4 + i, 2]
        length = math.sqrt(L0 * L0 + L1 * L1 + L2 * L2)
        s0, s1, s2 = L0 / length, L1 / length, L2 / length
        J[i, 0], J[i, 1], J[i, 2] = c1 * s2 - c2 * s1, c2 * s0 - c0 * s2, c0 * s1 - c1 * s0

@numba.njit([float64[::1](A2, A1, A1, A1)], cache=True, nogil=True, error_model="numpy")
def single(J, tau, prev, P):
    out = np.empty(OUT_LEN)
    code = core(J, tau, prev, P, out)
    out[18] = code
    return out

@numba.njit([float64[::1](A1, A1, A1, A1, A2)], cache=True, nogil=True, error_model="numpy")
def single_angles(angles, tau, prev, P, geom):
    out = np.empty(OUT_LEN)
    if angles.shape[0] != 3 or not (math.isfinite(angles[0]) and math.isfinite(angles[1])
                                    and math.isfinite(angles[2])):
        out[18] = CODE_BAD_INPUT
        return out
    J = np.empty((4, 3))
    jacobian_from_angles(angles, geom, J)
    out[18] = core(J, tau, prev, P, out)
    return out


@numba.njit([float64[:, ::1](A3, A2, A1)], cache=True, nogil=True, error_model="numpy")
def batch(J, tau, P):
    N = J.shape[0]
    out = np.empty((N, OUT_LEN))
    prev = np.full(4, math.nan)
    for k in range(N):
        out[k, 18] = core(J[k], tau[k], prev, P, out[k])
    return out


@numba.njit([float64[:, ::1](A2, A2, A1, A2)], cache=True, nogil=True, error_model="numpy")
def batch_angles(angles, tau, P, geom):
    N = angles.shape[0]
    out = np.empty((N, OUT_LEN))
    J = np.empty((4, 3))
    prev = np.full(4, math.nan)
    for k in range(N):
        jacobian_from_angles(angles[k], geom, J)
        out[k, 18] = core(J, tau[k], prev, P, out[k])
    return out
