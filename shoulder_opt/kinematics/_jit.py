"""numba kernel of the closed-form forward kinematics (imported through :mod:`shoulder_opt._numba`).

The same maths, in the same order, as :func:`shoulder_opt.kinematics.closed_form.scalar_branches`
and :func:`~shoulder_opt.kinematics.closed_form.forward_kinematics`: the four sign combinations of
eq. (16), every real branch checked against all four lengths, the fold near ``cos(theta_3) = 0``
handled by the linear fourth combination, candidates ordered inside the workspace first, then
above the base plane, then by residual (a stable insertion sort, as Python's sort). Failures are
handed back as codes, and the caller's pure-Python path raises the error with its message.

Output buffer (``FK_LEN`` float64): ``[0]`` number of candidates m, ``[1]`` code (0 ok, < 0 see
``FK_*``), ``[2:14]`` candidate ZYX angles (4, 3) best first [rad], ``[14:18]`` their residuals
[m], ``[18:22]`` outside-the-workspace flags, ``[22:25]`` D-H angles of the best [rad],
``[25]`` best inside the workspace (1.0 / 0.0).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import float64

from shoulder_opt.kinematics.closed_form import _FOLD, FK_BAD_INPUT, FK_LEN, FK_NO_BRANCH, FK_SINGULAR


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _clip1(v):
    return 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)


@numba.njit([float64[::1](float64[:], float64[:], float64, float64)], cache=True, nogil=True, error_model="numpy")
def forward_kinematics(lengths, k, tol, limit):
    """Closed-form FK of one set of lengths (4,) [m] with ``k = (k1..k5)``, residual bound ``tol``
    [m] and workspace ``limit`` [rad] (see the module doc for the buffer)."""
    out = np.full(FK_LEN, np.nan)
    out[0] = 0.0
    if lengths.shape[0] != 4:
        out[1] = FK_BAD_INPUT
        return out
    l1, l2, l3, l4 = lengths[0], lengths[1], lengths[2], lengths[3]
    if not (math.isfinite(l1) and math.isfinite(l2) and math.isfinite(l3) and math.isfinite(l4)) \
            or min(l1, l2, l3, l4) <= 0.0:
        out[1] = FK_BAD_INPUT
        return out
    k1, k2, k3, k4, k5 = k[0], k[1], k[2], k[3], k[4]
    q1, q2, q3, q4 = l1 * l1, l2 * l2, l3 * l3, l4 * l4
    c2 = _clip1((q1 + q2 - q3 - q4) / (4.0 * k2))
    s2 = math.sqrt(1.0 - c2 * c2)
    if s2 < 1e-12:
        out[1] = FK_SINGULAR
        return out
    s3 = ((q1 + q2 + q3 + q4) * 0.25 - k1) / k5 / s2
    c1 = (q1 - q2 - q3 + q4) / (4.0 * k3) / s2
    X = (q1 - q2 + q3 - q4) / (4.0 * k4)
    s3 = _clip1(s3)
    c1 = _clip1(c1)
    c3m = math.sqrt(1.0 - s3 * s3)
    s1m = math.sqrt(1.0 - c1 * c1)
    fold = c3m < _FOLD and s1m > 1e-12
    u1, u2 = k2 * c2, k3 * c1 * s2
    base = k1 + k5 * s2 * s3
    F = np.empty((4, 8))  # rows: outside, tx, ty, tz, residual, s1, s3, c3
    m = 0
    n1 = 2 if s1m > 0.0 else 1
    n3 = 2 if (c3m > 0.0 and not fold) else 1
    for i1 in range(n1):
        s1 = s1m if i1 == 0 else -s1m
        for i3 in range(n3):
            c3 = c3m if i3 == 0 else -c3m
            s3b, b = s3, base
            if fold:
                c3 = (X + c1 * c2 * s3) / s1
                norm = math.hypot(s3, c3)
                s3b, c3 = s3 / norm, c3 / norm
                b = k1 + k5 * s2 * s3b
            u3 = k4 * (s1 * c3 - c1 * c2 * s3b)
            sq1, sq2, sq3, sq4 = b + u1 + u2 + u3, b + u1 - u2 - u3, b - u1 - u2 + u3, b - u1 + u2 - u3
            if sq1 <= 0.0 or sq2 <= 0.0 or sq3 <= 0.0 or sq4 <= 0.0:
                continue
            res = max(abs(math.sqrt(sq1) - l1), abs(math.sqrt(sq2) - l2), abs(math.sqrt(sq3) - l3),
                      abs(math.sqrt(sq4) - l4))
            if res > tol:
                continue
            ty = -math.asin(_clip1(s1 * c2 * c3 - c1 * s3b))
            tx = math.atan2(-s1 * c2 * s3b - c1 * c3, s1 * s2)
            tz = math.atan2(-s2 * c3, c1 * c2 * c3 + s1 * s3b)
            outside = 1.0 if (abs(tx) > limit or abs(ty) > limit or abs(tz) > limit) else 0.0
            neg = s1 < 0.0
            pos = m  # stable insertion by (outside, s1 < 0, residual)
            while pos > 0:
                o, pn, pr = F[pos - 1, 0], F[pos - 1, 5] < 0.0, F[pos - 1, 4]
                if outside < o or (outside == o and (neg < pn or (neg == pn and res < pr))):
                    F[pos] = F[pos - 1]
                    pos -= 1
                else:
                    break
            F[pos, 0], F[pos, 1], F[pos, 2], F[pos, 3] = outside, tx, ty, tz
            F[pos, 4], F[pos, 5], F[pos, 6], F[pos, 7] = res, s1, s3b, c3
            m += 1
    if m == 0:
        out[1] = FK_NO_BRANCH
        return out
    out[0], out[1] = m, 0.0
    for i in range(m):
        out[2 + 3 * i], out[3 + 3 * i], out[4 + 3 * i] = F[i, 1], F[i, 2], F[i, 3]
        out[14 + i], out[18 + i] = F[i, 4], F[i, 0]
    out[22] = math.atan2(F[0, 5], c1)
    out[23] = math.atan2(s2, c2)
    out[24] = math.atan2(F[0, 6], F[0, 7])
    out[25] = 1.0 - F[0, 0]
    return out
