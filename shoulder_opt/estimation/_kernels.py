"""Residual kernels of the per-sample least squares, unrolled over the four legs.

Plain :mod:`math` on Python floats (a numpy call costs about a microsecond; these whole kernels
cost a few). The four legs are written out (the same per-leg block four times) rather than
looped: the loop, its ``zip`` and its list appends cost about 10 % of the kernel. Rotations are
row-major 9-tuples; nothing is validated (callers do). Tested against the library's inverse
kinematics, velocity Jacobian and finite differences in ``tests/test_estimation_fast_paths.py``.
"""

from __future__ import annotations

import math

__all__ = ["evaluate", "evaluate_newton", "normal_equations_newton"]


def evaluate(model, R, lm, w):
    """Residuals ``r = l(R) - lm``, Jacobian rows and the weighted normal equations at ``R``.

    Args:
        model: :class:`shoulder_opt.estimation._fast.Model` (base points ``a_i``, platform
            points ``m_i`` relative to the centre, as float tuples).
        R: rotation, row-major 9-tuple.  lm: measured lengths (4) [m].  w: weights (4).
    Returns:
        ``(cost, r (4) [m], J (4 row tuples) [m/rad], A (6: a00 a01 a02 a11 a12 a22), g (3))``
        with ``cost = sum w r^2``, ``A = J^T W J``, ``g = J^T W r``. Row i of J is
        ``c_i x s_i`` (``c_i = R m_i``, ``s_i`` the unit leg vector).
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    (a0x, a0y, a0z), (a1x, a1y, a1z), (a2x, a2y, a2z), (a3x, a3y, a3z) = model.a
    (m0x, m0y, m0z), (m1x, m1y, m1z), (m2x, m2y, m2z), (m3x, m3y, m3z) = model.m
    l0, l1, l2, l3 = lm
    w0, w1, w2, w3 = w
    sqrt = math.sqrt
    # leg 0
    cx = r00 * m0x + r01 * m0y + r02 * m0z
    cy = r10 * m0x + r11 * m0y + r12 * m0z
    cz = r20 * m0x + r21 * m0y + r22 * m0z
    Lx, Ly, Lz = cx - a0x, cy - a0y, cz - a0z
    l = sqrt(Lx * Lx + Ly * Ly + Lz * Lz)
    inv = 1.0 / l
    j00 = (cy * Lz - cz * Ly) * inv
    j01 = (cz * Lx - cx * Lz) * inv
    j02 = (cx * Ly - cy * Lx) * inv
    r0 = l - l0
    wj0, wj1, wj2 = w0 * j00, w0 * j01, w0 * j02
    cost = w0 * r0 * r0
    a00, a01, a02, a11, a12, a22 = wj0 * j00, wj0 * j01, wj0 * j02, wj1 * j01, wj1 * j02, wj2 * j02
    g0, g1, g2 = wj0 * r0, wj1 * r0, wj2 * r0
    # leg 1
    cx = r00 * m1x + r01 * m1y + r02 * m1z
    cy = r10 * m1x + r11 * m1y + r12 * m1z
    cz = r20 * m1x + r21 * m1y + r22 * m1z
    Lx, Ly, Lz = cx - a1x, cy - a1y, cz - a1z
    l = sqrt(Lx * Lx + Ly * Ly + Lz * Lz)
    inv = 1.0 / l
    j10 = (cy * Lz - cz * Ly) * inv
    j11 = (cz * Lx - cx * Lz) * inv
    j12 = (cx * Ly - cy * Lx) * inv
    r1 = l - l1
    wj0, wj1, wj2 = w1 * j10, w1 * j11, w1 * j12
    cost += w1 * r1 * r1
    a00 += wj0 * j10
    a01 += wj0 * j11
    a02 += wj0 * j12
    a11 += wj1 * j11
    a12 += wj1 * j12
    a22 += wj2 * j12
    g0 += wj0 * r1
    g1 += wj1 * r1
    g2 += wj2 * r1
    # leg 2
    cx = r00 * m2x + r01 * m2y + r02 * m2z
    cy = r10 * m2x + r11 * m2y + r12 * m2z
    cz = r20 * m2x + r21 * m2y + r22 * m2z
    Lx, Ly, Lz = cx - a2x, cy - a2y, cz - a2z
    l = sqrt(Lx * Lx + Ly * Ly + Lz * Lz)
    inv = 1.0 / l
    j20 = (cy * Lz - cz * Ly) * inv
    j21 = (cz * Lx - cx * Lz) * inv
    j22 = (cx * Ly - cy * Lx) * inv
    r2 = l - l2
    wj0, wj1, wj2 = w2 * j20, w2 * j21, w2 * j22
    cost += w2 * r2 * r2
    a00 += wj0 * j20
    a01 += wj0 * j21
    a02 += wj0 * j22
    a11 += wj1 * j21
    a12 += wj1 * j22
    a22 += wj2 * j22
    g0 += wj0 * r2
    g1 += wj1 * r2
    g2 += wj2 * r2
    # leg 3
    cx = r00 * m3x + r01 * m3y + r02 * m3z
    cy = r10 * m3x + r11 * m3y + r12 * m3z
    cz = r20 * m3x + r21 * m3y + r22 * m3z
    Lx, Ly, Lz = cx - a3x, cy - a3y, cz - a3z
    l = sqrt(Lx * Lx + Ly * Ly + Lz * Lz)
    inv = 1.0 / l
    j30 = (cy * Lz - cz * Ly) * inv
    j31 = (cz * Lx - cx * Lz) * inv
    j32 = (cx * Ly - cy * Lx) * inv
    r3 = l - l3
    wj0, wj1, wj2 = w3 * j30, w3 * j31, w3 * j32
    cost += w3 * r3 * r3
    a00 += wj0 * j30
    a01 += wj0 * j31
    a02 += wj0 * j32
    a11 += wj1 * j31
    a12 += wj1 * j32
    a22 += wj2 * j32
    g0 += wj0 * r3
    g1 += wj1 * r3
    g2 += wj2 * r3
    return (
        cost,
        [r0, r1, r2, r3],
        [(j00, j01, j02), (j10, j11, j12), (j20, j21, j22), (j30, j31, j32)],
        (a00, a01, a02, a11, a12, a22),
        (g0, g1, g2),
    )


def evaluate_newton(model, R, lm, w):
    """:func:`evaluate` plus the second-order term of the cost's Hessian.

    Returns ``(cost, r, J, A, g, S)``; ``S = sum_i w_i r_i H_i`` (6 entries like ``A``) with
    ``H_i`` the Hessian of ``l_i(expm([d]x) R)`` at ``d = 0``: with ``c_i = R m_i`` and
    ``a_i`` the base point, ``H_i = ((a_i . c_i) I - sym(a_i c_i^T) - j_i j_i^T) / l_i``
    (from ``l_i^2(d) = l_i^2 + 2 d . (a_i x c_i) + d^T ((a_i . c_i) I - sym(a_i c_i^T)) d +
    O(d^3)``). ``A + S`` is half the exact Hessian of the cost in rotation-vector
    coordinates, so Newton steps converge quadratically also on noisy (non-zero residual) data.
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    (a0x, a0y, a0z), (a1x, a1y, a1z), (a2x, a2y, a2z), (a3x, a3y, a3z) = model.a
    (m0x, m0y, m0z), (m1x, m1y, m1z), (m2x, m2y, m2z), (m3x, m3y, m3z) = model.m
    l0, l1, l2, l3 = lm
    w0, w1, w2, w3 = w
    sqrt = math.sqrt
    # leg 0
    cx = r00 * m0x + r01 * m0y + r02 * m0z
    cy = r10 * m0x + r11 * m0y + r12 * m0z
    cz = r20 * m0x + r21 * m0y + r22 * m0z
    Lx, Ly, Lz = cx - a0x, cy - a0y, cz - a0z
    l = sqrt(Lx * Lx + Ly * Ly + Lz * Lz)
    inv = 1.0 / l
    j00 = (cy * Lz - cz * Ly) * inv
    j01 = (cz * Lx - cx * Lz) * inv
    j02 = (cx * Ly - cy * Lx) * inv
    r0 = l - l0
    wj0, wj1, wj2 = w0 * j00, w0 * j01, w0 * j02
    f = w0 * r0 * inv
    ac = a0x * cx + a0y * cy + a0z * cz
    cost = w0 * r0 * r0
    a00, a01, a02, a11, a12, a22 = wj0 * j00, wj0 * j01, wj0 * j02, wj1 * j01, wj1 * j02, wj2 * j02
    g0, g1, g2 = wj0 * r0, wj1 * r0, wj2 * r0
    s00 = f * (ac - a0x * cx - j00 * j00)
    s11 = f * (ac - a0y * cy - j01 * j01)
    s22 = f * (ac - a0z * cz - j02 * j02)
    s01 = -f * (0.5 * (a0x * cy + cx * a0y) + j00 * j01)
    s02 = -f * (0.5 * (a0x * cz + cx * a0z) + j00 * j02)
    s12 = -f * (0.5 * (a0y * cz + cy * a0z) + j01 * j02)
    # leg 1
    cx = r00 * m1x + r01 * m1y + r02 * m1z
    cy = r10 * m1x + r11 * m1y + r12 * m1z
    cz = r20 * m1x + r21 * m1y + r22 * m1z
    Lx, Ly, Lz = cx - a1x, cy - a1y, cz - a1z
    l = sqrt(Lx * Lx + Ly * Ly + Lz * Lz)
    inv = 1.0 / l
    j10 = (cy * Lz - cz * Ly) * inv
    j11 = (cz * Lx - cx * Lz) * inv
    j12 = (cx * Ly - cy * Lx) * inv
    r1 = l - l1
    wj0, wj1, wj2 = w1 * j10, w1 * j11, w1 * j12
    f = w1 * r1 * inv
    ac = a1x * cx + a1y * cy + a1z * cz
    cost += w1 * r1 * r1
    a00 += wj0 * j10
    a01 += wj0 * j11
    a02 += wj0 * j12
    a11 += wj1 * j11
    a12 += wj1 * j12
    a22 += wj2 * j12
    g0 += wj0 * r1
    g1 += wj1 * r1
    g2 += wj2 * r1
    s00 += f * (ac - a1x * cx - j10 * j10)
    s11 += f * (ac - a1y * cy - j11 * j11)
    s22 += f * (ac - a1z * cz - j12 * j12)
    s01 -= f * (0.5 * (a1x * cy + cx * a1y) + j10 * j11)
    s02 -= f * (0.5 * (a1x * cz + cx * a1z) + j10 * j12)
    s12 -= f * (0.5 * (a1y * cz + cy * a1z) + j11 * j12)
    # leg 2
    cx = r00 * m2x + r01 * m2y + r02 * m2z
    cy = r10 * m2x + r11 * m2y + r12 * m2z
    cz = r20 * m2x + r21 * m2y + r22 * m2z
    Lx, Ly, Lz = cx - a2x, cy - a2y, cz - a2z
    l = sqrt(Lx * Lx + Ly * Ly + Lz * Lz)
    inv = 1.0 / l
    j20 = (cy * Lz - cz * Ly) * inv
    j21 = (cz * Lx - cx * Lz) * inv
    j22 = (cx * Ly - cy * Lx) * inv
    r2 = l - l2
    wj0, wj1, wj2 = w2 * j20, w2 * j21, w2 * j22
    f = w2 * r2 * inv
    ac = a2x * cx + a2y * cy + a2z * cz
    cost += w2 * r2 * r2
    a00 += wj0 * j20
    a01 += wj0 * j21
    a02 += wj0 * j22
    a11 += wj1 * j21
    a12 += wj1 * j22
    a22 += wj2 * j22
    g0 += wj0 * r2
    g1 += wj1 * r2
    g2 += wj2 * r2
    s00 += f * (ac - a2x * cx - j20 * j20)
    s11 += f * (ac - a2y * cy - j21 * j21)
    s22 += f * (ac - a2z * cz - j22 * j22)
    s01 -= f * (0.5 * (a2x * cy + cx * a2y) + j20 * j21)
    s02 -= f * (0.5 * (a2x * cz + cx * a2z) + j20 * j22)
    s12 -= f * (0.5 * (a2y * cz + cy * a2z) + j21 * j22)
    # leg 3
    cx = r00 * m3x + r01 * m3y + r02 * m3z
    cy = r10 * m3x + r11 * m3y + r12 * m3z
    cz = r20 * m3x + r21 * m3y + r22 * m3z
    Lx, Ly, Lz = cx - a3x, cy - a3y, cz - a3z
    l = sqrt(Lx * Lx + Ly * Ly + Lz * Lz)
    inv = 1.0 / l
    j30 = (cy * Lz - cz * Ly) * inv
    j31 = (cz * Lx - cx * Lz) * inv
    j32 = (cx * Ly - cy * Lx) * inv
    r3 = l - l3
    wj0, wj1, wj2 = w3 * j30, w3 * j31, w3 * j32
    f = w3 * r3 * inv
    ac = a3x * cx + a3y * cy + a3z * cz
    cost += w3 * r3 * r3
    a00 += wj0 * j30
    a01 += wj0 * j31
    a02 += wj0 * j32
    a11 += wj1 * j31
    a12 += wj1 * j32
    a22 += wj2 * j32
    g0 += wj0 * r3
    g1 += wj1 * r3
    g2 += wj2 * r3
    s00 += f * (ac - a3x * cx - j30 * j30)
    s11 += f * (ac - a3y * cy - j31 * j31)
    s22 += f * (ac - a3z * cz - j32 * j32)
    s01 -= f * (0.5 * (a3x * cy + cx * a3y) + j30 * j31)
    s02 -= f * (0.5 * (a3x * cz + cx * a3z) + j30 * j32)
    s12 -= f * (0.5 * (a3y * cz + cy * a3z) + j31 * j32)
    return (
        cost,
        [r0, r1, r2, r3],
        [(j00, j01, j02), (j10, j11, j12), (j20, j21, j22), (j30, j31, j32)],
        (a00, a01, a02, a11, a12, a22),
        (g0, g1, g2),
        (s00, s01, s02, s11, s12, s22),
    )


def normal_equations_newton(model, R, lm, w):
    """:func:`evaluate_newton` without the residual list and Jacobian rows:
    ``(cost, None, None, A, g, S)`` (the least-squares iteration needs only these; results
    evaluate the final rotation again for the residuals)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    (a0x, a0y, a0z), (a1x, a1y, a1z), (a2x, a2y, a2z), (a3x, a3y, a3z) = model.a
    (m0x, m0y, m0z), (m1x, m1y, m1z), (m2x, m2y, m2z), (m3x, m3y, m3z) = model.m
    l0, l1, l2, l3 = lm
    w0, w1, w2, w3 = w
    sqrt = math.sqrt
    # leg 0
    cx = r00 * m0x + r01 * m0y + r02 * m0z
    cy = r10 * m0x + r11 * m0y + r12 * m0z
    cz = r20 * m0x + r21 * m0y + r22 * m0z
    Lx, Ly, Lz = cx - a0x, cy - a0y, cz - a0z
    l = sqrt(Lx * Lx + Ly * Ly + Lz * Lz)
    inv = 1.0 / l
    j00 = (cy * Lz - cz * Ly) * inv
    j01 = (cz * Lx - cx * Lz) * inv
    j02 = (cx * Ly - cy * Lx) * inv
    r0 = l - l0
    wj0, wj1, wj2 = w0 * j00, w0 * j01, w0 * j02
    f = w0 * r0 * inv
    ac = a0x * cx + a0y * cy + a0z * cz
    cost = w0 * r0 * r0
    a00, a01, a02, a11, a12, a22 = wj0 * j00, wj0 * j01, wj0 * j02, wj1 * j01, wj1 * j02, wj2 * j02
    g0, g1, g2 = wj0 * r0, wj1 * r0, wj2 * r0
    s00 = f * (ac - a0x * cx - j00 * j00)
    s11 = f * (ac - a0y * cy - j01 * j01)
    s22 = f * (ac - a0z * cz - j02 * j02)
    s01 = -f * (0.5 * (a0x * cy + cx * a0y) + j00 * j01)
    s02 = -f * (0.5 * (a0x * cz + cx * a0z) + j00 * j02)
    s12 = -f * (0.5 * (a0y * cz + cy * a0z) + j01 * j02)
    # leg 1
    cx = r00 * m1x + r01 * m1y + r02 * m1z
    cy = r10 * m1x + r11 * m1y + r12 * m1z
    cz = r20 * m1x + r21 * m1y + r22 * m1z
    Lx, Ly, Lz = cx - a1x, cy - a1y, cz - a1z
    l = sqrt(Lx * Lx + Ly * Ly + Lz * Lz)
    inv = 1.0 / l
    j10 = (cy * Lz - cz * Ly) * inv
    j11 = (cz * Lx - cx * Lz) * inv
    j12 = (cx * Ly - cy * Lx) * inv
    r1 = l - l1
    wj0, wj1, wj2 = w1 * j10, w1 * j11, w1 * j12
    f = w1 * r1 * inv
    ac = a1x * cx + a1y * cy + a1z * cz
    cost += w1 * r1 * r1
    a00 += wj0 * j10
    a01 += wj0 * j11
    a02 += wj0 * j12
    a11 += wj1 * j11
    a12 += wj1 * j12
    a22 += wj2 * j12
    g0 += wj0 * r1
    g1 += wj1 * r1
    g2 += wj2 * r1
    s00 += f * (ac - a1x * cx - j10 * j10)
    s11 += f * (ac - a1y * cy - j11 * j11)
    s22 += f * (ac - a1z * cz - j12 * j12)
    s01 -= f * (0.5 * (a1x * cy + cx * a1y) + j10 * j11)
    s02 -= f * (0.5 * (a1x * cz + cx * a1z) + j10 * j12)
    s12 -= f * (0.5 * (a1y * cz + cy * a1z) + j11 * j12)
    # leg 2
    cx = r00 * m2x + r01 * m2y + r02 * m2z
    cy = r10 * m2x + r11 * m2y + r12 * m2z
    cz = r20 * m2x + r21 * m2y + r22 * m2z
    Lx, Ly, Lz = cx - a2x, cy - a2y, cz - a2z
    l = sqrt(Lx * Lx + Ly * Ly + Lz * Lz)
    inv = 1.0 / l
    j20 = (cy * Lz - cz * Ly) * inv
    j21 = (cz * Lx - cx * Lz) * inv
    j22 = (cx * Ly - cy * Lx) * inv
    r2 = l - l2
    wj0, wj1, wj2 = w2 * j20, w2 * j21, w2 * j22
    f = w2 * r2 * inv
    ac = a2x * cx + a2y * cy + a2z * cz
    cost += w2 * r2 * r2
    a00 += wj0 * j20
    a01 += wj0 * j21
    a02 += wj0 * j22
    a11 += wj1 * j21
    a12 += wj1 * j22
    a22 += wj2 * j22
    g0 += wj0 * r2
    g1 += wj1 * r2
    g2 += wj2 * r2
    s00 += f * (ac - a2x * cx - j20 * j20)
    s11 += f * (ac - a2y * cy - j21 * j21)
    s22 += f * (ac - a2z * cz - j22 * j22)
    s01 -= f * (0.5 * (a2x * cy + cx * a2y) + j20 * j21)
    s02 -= f * (0.5 * (a2x * cz + cx * a2z) + j20 * j22)
    s12 -= f * (0.5 * (a2y * cz + cy * a2z) + j21 * j22)
    # leg 3
    cx = r00 * m3x + r01 * m3y + r02 * m3z
    cy = r10 * m3x + r11 * m3y + r12 * m3z
    cz = r20 * m3x + r21 * m3y + r22 * m3z
    Lx, Ly, Lz = cx - a3x, cy - a3y, cz - a3z
    l = sqrt(Lx * Lx + Ly * Ly + Lz * Lz)
    inv = 1.0 / l
    j30 = (cy * Lz - cz * Ly) * inv
    j31 = (cz * Lx - cx * Lz) * inv
    j32 = (cx * Ly - cy * Lx) * inv
    r3 = l - l3
    wj0, wj1, wj2 = w3 * j30, w3 * j31, w3 * j32
    f = w3 * r3 * inv
    ac = a3x * cx + a3y * cy + a3z * cz
    cost += w3 * r3 * r3
    a00 += wj0 * j30
    a01 += wj0 * j31
    a02 += wj0 * j32
    a11 += wj1 * j31
    a12 += wj1 * j32
    a22 += wj2 * j32
    g0 += wj0 * r3
    g1 += wj1 * r3
    g2 += wj2 * r3
    s00 += f * (ac - a3x * cx - j30 * j30)
    s11 += f * (ac - a3y * cy - j31 * j31)
    s22 += f * (ac - a3z * cz - j32 * j32)
    s01 -= f * (0.5 * (a3x * cy + cx * a3y) + j30 * j31)
    s02 -= f * (0.5 * (a3x * cz + cx * a3z) + j30 * j32)
    s12 -= f * (0.5 * (a3y * cz + cy * a3z) + j31 * j32)
    return cost, None, None, (a00, a01, a02, a11, a12, a22), (g0, g1, g2), (s00, s01, s02, s11, s12, s22)
