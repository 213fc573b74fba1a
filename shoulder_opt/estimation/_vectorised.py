"""Vectorised twin of :mod:`shoulder_opt.estimation._fast` for the batch least squares.

Structure of arrays: a batch of rotations is a (9, N) array (row-major entries), so every
operation runs on contiguous (N,) vectors instead of many tiny (3, 3) matrices (numpy's
stacked ``matmul``/``solve`` on 3x3 blocks are several times slower). Unchecked.
"""

from __future__ import annotations

import numpy as np


def evaluate(model, R: np.ndarray, lm: np.ndarray, w: np.ndarray):
    """Residuals, Jacobian and weighted normal equations at N rotations.

    Args:
        R: (9, N).  lm: measured lengths (4, N) [m].  w: weights (4,).
    Returns:
        ``(cost (N,), r (4, N), J (4, 3, N), A (6, N), g (3, N))`` as in ``_fast.evaluate``.
    """
    N = R.shape[1]
    r = np.empty((4, N))
    J = np.empty((4, 3, N))
    for i, ((ax, ay, az), (mx, my, mz)) in enumerate(zip(model.a, model.m)):
        cx = R[0] * mx + R[1] * my + R[2] * mz
        cy = R[3] * mx + R[4] * my + R[5] * mz
        cz = R[6] * mx + R[7] * my + R[8] * mz
        Lx, Ly, Lz = cx - ax, cy - ay, cz - az
        length = np.sqrt(Lx * Lx + Ly * Ly + Lz * Lz)
        inv = 1.0 / length
        J[i, 0] = (cy * Lz - cz * Ly) * inv
        J[i, 1] = (cz * Lx - cx * Lz) * inv
        J[i, 2] = (cx * Ly - cy * Lx) * inv
        r[i] = length - lm[i]
    wr = w[:, None] * r
    cost = np.einsum("kn,kn->n", wr, r)
    WJ = J * w[:, None, None]
    A = np.stack(
        [
            np.einsum("kn,kn->n", WJ[:, 0], J[:, 0]),
            np.einsum("kn,kn->n", WJ[:, 0], J[:, 1]),
            np.einsum("kn,kn->n", WJ[:, 0], J[:, 2]),
            np.einsum("kn,kn->n", WJ[:, 1], J[:, 1]),
            np.einsum("kn,kn->n", WJ[:, 1], J[:, 2]),
            np.einsum("kn,kn->n", WJ[:, 2], J[:, 2]),
        ]
    )
    g = np.einsum("kin,kn->in", J, wr)
    return cost, r, J, A, g


def solve_sym3(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve N symmetric 3x3 systems (A (6, N), b (3, N)) by the adjugate. Returns (3, N)."""
    a00, a01, a02, a11, a12, a22 = A
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    b0, b1, b2 = b
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
    return np.stack(
        (
            (c00 * b0 + c01 * b1 + c02 * b2) * inv,
            (c01 * b0 + c11 * b1 + c12 * b2) * inv,
            (c02 * b0 + c12 * b1 + c22 * b2) * inv,
        )
    )


def exp_left(d: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``expm([d]x) @ R`` for d (3, N), R (9, N) by Rodrigues' formula. Returns (9, N)."""
    dx, dy, dz = d
    t2 = dx * dx + dy * dy + dz * dz
    t = np.sqrt(t2)
    small = t2 < 1e-16
    ts = np.where(small, 1.0, t)
    s = np.where(small, 1.0 - t2 / 6.0, np.sin(ts) / ts)
    c = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / (ts * ts))
    e00 = 1.0 + c * (dx * dx - t2)
    e11 = 1.0 + c * (dy * dy - t2)
    e22 = 1.0 + c * (dz * dz - t2)
    cxy, cxz, cyz = c * dx * dy, c * dx * dz, c * dy * dz
    e01, e10 = cxy - s * dz, cxy + s * dz
    e02, e20 = cxz + s * dy, cxz - s * dy
    e12, e21 = cyz - s * dx, cyz + s * dx
    out = np.empty_like(R)
    for j in range(3):
        r0, r1, r2 = R[j], R[3 + j], R[6 + j]
        out[j] = e00 * r0 + e01 * r1 + e02 * r2
        out[3 + j] = e10 * r0 + e11 * r1 + e12 * r2
        out[6 + j] = e20 * r0 + e21 * r1 + e22 * r2
    return out
