"""Leg kernels: lengths, unit vectors, moving points and the 4x3 Jacobian at a rotation.

The one implementation of the model of eqs. (12)-(15) (project notation, ``docs/model.md``): for the
platform rotation ``R`` the moving point of leg i relative to the rotation centre is
``c_i = R @ m_i`` (``m_i`` the platform point plus ``(0, 0, lp)``), the leg vector
``L_i = c_i - a_i``, its length ``l_i = |L_i|``, its unit vector ``s_i = L_i / l_i`` and the
Jacobian row ``(c_i x s_i)^T`` (``ldot = J @ omega``, omega in the base frame).

numba kernels (``cache=True``), unchecked: ``m`` and ``a`` are the (4, 3) moving and base points
[m] of the geometry, rotations C-contiguous float64. Every other layer's kernel that needs a leg
length or a Jacobian row calls :func:`leg_state_into` or :func:`jacobian_into`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from shoulder_opt import so3

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
#: the kernels' array arguments (C-contiguous float64; unchecked)
Array = np.ndarray


@_jit
def leg_vector(
    R: np.ndarray, m: np.ndarray, a: np.ndarray, i: int
) -> tuple[float, float, float, float, float, float, float]:
    """``(c_i, L_i = c_i - a_i, l_i)`` of leg i at R (3, 3): moving point, leg vector [m] and length [m]."""
    m0, m1, m2 = m[i, 0], m[i, 1], m[i, 2]
    c0 = R[0, 0] * m0 + R[0, 1] * m1 + R[0, 2] * m2
    c1 = R[1, 0] * m0 + R[1, 1] * m1 + R[1, 2] * m2
    c2 = R[2, 0] * m0 + R[2, 1] * m1 + R[2, 2] * m2
    L0, L1, L2 = c0 - a[i, 0], c1 - a[i, 1], c2 - a[i, 2]
    return c0, c1, c2, L0, L1, L2, math.sqrt(L0 * L0 + L1 * L1 + L2 * L2)


@_jit
def leg_state_into(R: Array, m: Array, a: Array, lengths: Array, units: Array, points: Array, J: Array) -> None:
    """Fill lengths (4,) [m], unit vectors (4, 3), moving points (4, 3) [m] and J (4, 3) [m/rad] at R (3, 3)."""
    for i in range(4):
        c0, c1, c2, L0, L1, L2, ln = leg_vector(R, m, a, i)
        s0, s1, s2 = L0 / ln, L1 / ln, L2 / ln
        lengths[i] = ln
        units[i, 0], units[i, 1], units[i, 2] = s0, s1, s2
        points[i, 0], points[i, 1], points[i, 2] = c0, c1, c2
        J[i, 0], J[i, 1], J[i, 2] = c1 * s2 - c2 * s1, c2 * s0 - c0 * s2, c0 * s1 - c1 * s0


@_jit
def jacobian_into(R: np.ndarray, m: np.ndarray, a: np.ndarray, lengths: np.ndarray, J: np.ndarray) -> None:
    """Fill lengths (4,) [m] and J (4, 3) [m/rad] at R (3, 3)."""
    for i in range(4):
        c0, c1, c2, L0, L1, L2, ln = leg_vector(R, m, a, i)
        lengths[i] = ln
        J[i, 0] = (c1 * L2 - c2 * L1) / ln
        J[i, 1] = (c2 * L0 - c0 * L2) / ln
        J[i, 2] = (c0 * L1 - c1 * L0) / ln


@_jit
def jacobian_at_angles_into(
    tx: float, ty: float, tz: float, m: np.ndarray, a: np.ndarray, lengths: np.ndarray, J: np.ndarray
) -> None:
    """Fill lengths (4,) [m] and J (4, 3) [m/rad] at ZYX angles [rad]."""
    R = np.empty((3, 3))
    so3.rotation_into(tx, ty, tz, R)
    jacobian_into(R, m, a, lengths, J)


@_jit
def legs_batch(R: np.ndarray, m: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(lengths (N, 4), units (N, 4, 3), points (N, 4, 3), J (N, 4, 3))`` at rotations R (N, 3, 3)."""
    n = R.shape[0]
    lengths, units = np.empty((n, 4)), np.empty((n, 4, 3))
    points, J = np.empty((n, 4, 3)), np.empty((n, 4, 3))
    for k in range(n):
        leg_state_into(R[k], m, a, lengths[k], units[k], points[k], J[k])
    return lengths, units, points, J


@_jit
def lengths_into(R: np.ndarray, m: np.ndarray, a: np.ndarray, out: np.ndarray) -> None:
    """Fill the leg lengths (4,) [m] at R (3, 3)."""
    for i in range(4):
        out[i] = leg_vector(R, m, a, i)[6]


@_jit
def lengths_batch(R: np.ndarray, m: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Leg lengths (N, 4) [m] at rotations R (N, 3, 3)."""
    n = R.shape[0]
    out = np.empty((n, 4))
    for k in range(n):
        lengths_into(R[k], m, a, out[k])
    return out


@_jit
def rotation_at_into(angles: np.ndarray, k: int, R: np.ndarray) -> bool:
    """``R`` (3, 3) = eq. (2) at row k of ZYX angles (N, 3) [rad]; False when one is not finite."""
    tx, ty, tz = angles[k, 0], angles[k, 1], angles[k, 2]
    if not (math.isfinite(tx) and math.isfinite(ty) and math.isfinite(tz)):
        return False
    so3.rotation_into(tx, ty, tz, R)
    return True


@_jit
def lengths_at_angles_into(angles: np.ndarray, m: np.ndarray, a: np.ndarray, out: np.ndarray) -> bool:
    """Leg lengths ``out`` (N, 4) [m] at ZYX angles (N, 3) [rad]; False (and ``out`` partly
    filled) when an angle is not finite."""
    R = np.empty((3, 3))
    for k in range(angles.shape[0]):
        if not rotation_at_into(angles, k, R):
            return False
        lengths_into(R, m, a, out[k])
    return True


@_jit
def legs_at_angles_into(q: Array, m: Array, a: Array, lengths: Array, units: Array, points: Array, J: Array) -> bool:
    """:func:`leg_state_into` at ZYX angles ``q`` (N, 3) [rad] into (N, ...) outputs; False when
    an angle is not finite."""
    R = np.empty((3, 3))
    for k in range(q.shape[0]):
        if not rotation_at_into(q, k, R):
            return False
        leg_state_into(R, m, a, lengths[k], units[k], points[k], J[k])
    return True


@_jit
def jacobian_at_angles_batch_into(angles: np.ndarray, m: np.ndarray, a: np.ndarray, J: np.ndarray) -> bool:
    """J (N, 4, 3) [m/rad] at ZYX angles (N, 3) [rad]; False when an angle is not finite."""
    lengths = np.empty(4)
    for k in range(angles.shape[0]):
        tx, ty, tz = angles[k, 0], angles[k, 1], angles[k, 2]
        if not (math.isfinite(tx) and math.isfinite(ty) and math.isfinite(tz)):
            return False
        jacobian_at_angles_into(tx, ty, tz, m, a, lengths, J[k])
    return True


@_jit
def jacobian_batch(R: np.ndarray, m: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(lengths (N, 4) [m], J (N, 4, 3) [m/rad])`` at rotations R (N, 3, 3)."""
    n = R.shape[0]
    lengths, J = np.empty((n, 4)), np.empty((n, 4, 3))
    for k in range(n):
        jacobian_into(R[k], m, a, lengths[k], J[k])
    return lengths, J


@_jit
def minors_null_into(J: np.ndarray, DM: np.ndarray, n: np.ndarray) -> float:
    """Minor determinants ``DM_i = det(J without row i)`` (4,) [m^3/rad^3] and the unit null vector
    ``n ~ (DM1, -DM2, DM3, -DM4)`` of ``J^T`` with ``sum(n) > 0`` (4,) for J (4, 3).

    Returns the norm of ``(DM1, -DM2, DM3, -DM4)``; 0 when J has rank below 3 (``n`` is then NaN).
    """
    for i in range(4):
        r0, r1, r2 = (1, 2, 3) if i == 0 else ((0, 2, 3) if i == 1 else ((0, 1, 3) if i == 2 else (0, 1, 2)))
        DM[i] = (
            J[r0, 0] * (J[r1, 1] * J[r2, 2] - J[r1, 2] * J[r2, 1])
            - J[r0, 1] * (J[r1, 0] * J[r2, 2] - J[r1, 2] * J[r2, 0])
            + J[r0, 2] * (J[r1, 0] * J[r2, 1] - J[r1, 1] * J[r2, 0])
        )
    v0, v1, v2, v3 = DM[0], -DM[1], DM[2], -DM[3]
    norm = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2 + v3 * v3)
    if norm == 0.0 or not math.isfinite(norm):
        n[0] = n[1] = n[2] = n[3] = math.nan
        return 0.0 if norm == 0.0 else norm
    if v0 + v1 + v2 + v3 < 0.0:
        norm = -norm
    n[0], n[1], n[2], n[3] = v0 / norm, v1 / norm, v2 / norm, v3 / norm
    return abs(norm)


@_jit
def minors_null_batch(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(DM (N, 4), n (N, 4))`` for J (N, 4, 3) (see :func:`minors_null_into`)."""
    N = J.shape[0]
    DM, n = np.empty((N, 4)), np.empty((N, 4))
    for k in range(N):
        minors_null_into(J[k], DM[k], n[k])
    return DM, n


#: largest-entry range of J in which :func:`minors_null_scaled_batch` needs no scaling (minors
#: within 2^+-90 up to a factor 6, their squares far from over- and underflow)
_SAFE_LOW, _SAFE_HIGH = 2.0**-30, 2.0**30


@_jit
def minors_null_scaled_batch(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`minors_null_batch` for any finite J (N, 4, 3): a sample whose largest entry lies
    outside ``[2^-30, 2^30]`` is first scaled by the power of two ``2^-e`` next to that entry
    (exact), so its minors neither overflow nor underflow on the way; ``DM`` is scaled back by
    ``2^(3e)`` (``inf`` where it does not fit a float64, 0 where it underflows), ``n`` is
    scale-free. The same results as :func:`minors_null_batch` where that one neither overflows
    nor underflows; ``n`` is NaN only where J has rank below 3. For the public functions of
    bare Jacobians; the per-sample kernels keep :func:`minors_null_into` (no extra work)."""
    N = J.shape[0]
    DM, n = np.empty((N, 4)), np.empty((N, 4))
    Jk = np.empty((4, 3))
    for k in range(N):
        big = 0.0
        for i in range(4):
            for j in range(3):
                big = max(big, abs(J[k, i, j]))
        if _SAFE_LOW <= big <= _SAFE_HIGH:  # minors and their squares fit: no scaling (the same result)
            minors_null_into(J[k], DM[k], n[k])
            continue
        e = math.frexp(big)[1] if big > 0.0 else 0
        for i in range(4):
            for j in range(3):
                Jk[i, j] = math.ldexp(J[k, i, j], -e)  # (2^-e itself overflows for subnormal J)
        minors_null_into(Jk, DM[k], n[k])
        for i in range(4):
            DM[k, i] = math.ldexp(DM[k, i], 3 * e)
    return DM, n
