"""numba kernel of the MPC linearisation (imported through :mod:`shoulder_opt._numba`).

:func:`linearise` computes every array of :class:`shoulder_opt.mpc.formulation.Linearisation`
in one compiled pass over the horizon, with the formulas of :mod:`shoulder_opt.mpc.so3` and of
the robot's batch kinematics (Rodrigues with the same Taylor series near zero, ZYX angles,
``E^{-1}``, the SO(3) logarithm). The nominal rotations are chained one product at a time
(the numpy path uses a prefix scan: same products, associated differently, equal to rounding).
A tracking error within 1e-4 rad of pi is flagged and the caller computes ``phi`` with
:func:`~shoulder_opt.mpc.so3.log_batch` (scipy's branch there). The tests compare both paths.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import boolean, float64, types

from shoulder_opt.mpc.so3 import _SMALL

_A1, _A2, _A3 = float64[:], float64[:, :], float64[:, :, :]
_C2, _C3 = float64[:, ::1], float64[:, :, ::1]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _trig(th2):
    th = math.sqrt(th2)
    if th >= _SMALL:
        s = math.sin(th)
        return s / th, (1.0 - math.cos(th)) / th2, (th - s) / (th2 * th)
    return 1.0 - th2 / 6.0, 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0


@numba.njit([types.Tuple((_C3, _C3, _C3, _C2, _C2, _C3, _C3, _C2, boolean))(_A2, _A2, _A3, float64, _A2, _A2)],
            cache=True, nogil=True, error_model="numpy")
def linearise(R0, wbar, Rref, dt, m, a):
    """``(A, B, R, theta, lengths, J, Minv, phi, near_pi)`` for R0 (3, 3), wbar (N, 3) [rad/s],
    Rref (N+1, 3, 3), dt [s], moving points m (4, 3) and base points a (4, 3) [m]."""
    N = wbar.shape[0]
    A, B = np.empty((N, 3, 3)), np.empty((N, 3, 3))
    R = np.empty((N + 1, 3, 3))
    theta, lengths = np.empty((N + 1, 3)), np.empty((N + 1, 4))
    J = np.empty((N + 1, 4, 3))
    Minv = np.zeros((N, 3, 3))
    phi = np.empty((N, 3))
    near_pi = False
    for i in range(3):
        for j in range(3):
            R[0, i, j] = R0[i, j]
    for k in range(N):
        w0, w1, w2 = wbar[k, 0] * dt, wbar[k, 1] * dt, wbar[k, 2] * dt
        th2 = w0 * w0 + w1 * w1 + w2 * w2
        ta, tb, tc = _trig(th2)
        ka, kb = 1.0 - tb * th2, 1.0 - tc * th2
        # R = ka I + ta S + tb w w',  J_l = kb I + tb S + tc w w'  (S = [w]x)
        ww = ((w0 * w0, w0 * w1, w0 * w2), (w1 * w0, w1 * w1, w1 * w2), (w2 * w0, w2 * w1, w2 * w2))
        S = ((0.0, -w2, w1), (w2, 0.0, -w0), (-w1, w0, 0.0))
        for i in range(3):
            for j in range(3):
                e = 1.0 if i == j else 0.0
                A[k, i, j] = ka * e + ta * S[i][j] + tb * ww[i][j]
                B[k, i, j] = (kb * e + tb * S[i][j] + tc * ww[i][j]) * dt
        for i in range(3):  # R_{k+1} = A_k R_k
            for j in range(3):
                R[k + 1, i, j] = A[k, i, 0] * R[k, 0, j] + A[k, i, 1] * R[k, 1, j] + A[k, i, 2] * R[k, 2, j]
    for k in range(N + 1):
        Rk = R[k]
        for i in range(4):
            m0, m1, m2 = m[i, 0], m[i, 1], m[i, 2]
            c0 = Rk[0, 0] * m0 + Rk[0, 1] * m1 + Rk[0, 2] * m2
            c1 = Rk[1, 0] * m0 + Rk[1, 1] * m1 + Rk[1, 2] * m2
            c2 = Rk[2, 0] * m0 + Rk[2, 1] * m1 + Rk[2, 2] * m2
            L0, L1, L2 = c0 - a[i, 0], c1 - a[i, 1], c2 - a[i, 2]
            ln = math.sqrt(L0 * L0 + L1 * L1 + L2 * L2)
            lengths[k, i] = ln
            s0, s1, s2 = L0 / ln, L1 / ln, L2 / ln
            J[k, i, 0], J[k, i, 1], J[k, i, 2] = c1 * s2 - c2 * s1, c2 * s0 - c0 * s2, c0 * s1 - c1 * s0
        sy = min(max(Rk[2, 0], -1.0), 1.0)
        theta[k, 1] = -math.asin(sy)
        theta[k, 0] = math.atan2(Rk[2, 1], Rk[2, 2])
        theta[k, 2] = math.atan2(Rk[1, 0], Rk[0, 0])
        if k == 0:
            continue
        ty, tz = theta[k, 1], theta[k, 2]
        cy, sny, cz, sz = math.cos(ty), math.sin(ty), math.cos(tz), math.sin(tz)
        M = Minv[k - 1]
        M[0, 0], M[0, 1] = cz / cy, sz / cy
        M[1, 0], M[1, 1] = -sz, cz
        M[2, 0], M[2, 1], M[2, 2] = cz * sny / cy, sz * sny / cy, 1.0
        # phi_k = log(R_k Rref_k^T)
        E = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                E[i, j] = Rk[i, 0] * Rref[k, j, 0] + Rk[i, 1] * Rref[k, j, 1] + Rk[i, 2] * Rref[k, j, 2]
        cs = min(max((E[0, 0] + E[1, 1] + E[2, 2] - 1.0) * 0.5, -1.0), 1.0)
        th = math.acos(cs)
        v0, v1, v2 = E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]
        if th > math.pi - 1e-4:
            near_pi = True
            kk = 0.0
        elif th < _SMALL:
            kk = 0.5 + th * th / 12.0
        else:
            kk = th / (2.0 * math.sin(th))
        phi[k - 1, 0], phi[k - 1, 1], phi[k - 1, 2] = kk * v0, kk * v1, kk * v2
    return A, B, R, theta, lengths, J, Minv, phi, near_pi
