"""Vectorised SO(3) helpers for the MPC hot path (no validation, no scipy object overhead).

All take batches: rotation vectors ``w`` of shape (N, 3) [rad], rotations (N, 3, 3). They are
written as a few whole-array numpy operations (no per-sample Python loop), since at the MPC's
batch sizes (N ~ 20) each numpy call costs about as much as its arithmetic. The tests
(``tests/test_mpc_so3.py``) check them against :mod:`scipy.spatial.transform` and finite
differences.
"""

from __future__ import annotations

import numpy as np

_SMALL = 1e-6

#: ``[w]x = (w @ _SKEW).reshape(3, 3)``: the skew-symmetric matrix as a linear map of ``w``
_SKEW = np.zeros((3, 9))
_SKEW[2, 1], _SKEW[1, 2] = -1.0, 1.0  # row 0: (0, -w2, w1)
_SKEW[2, 3], _SKEW[0, 5] = 1.0, -1.0  # row 1: (w2, 0, -w0)
_SKEW[1, 6], _SKEW[0, 7] = -1.0, 1.0  # row 2: (-w1, w0, 0)
_EYE9 = np.eye(3).ravel()
# flat (row-major) positions of R[2,1], R[0,2], R[1,0] and of their transposes, and of the diagonal
_VEE_P, _VEE_M, _DIAG = np.array([7, 2, 3]), np.array([5, 6, 1]), np.array([0, 4, 8])


def skew_batch(w: np.ndarray) -> np.ndarray:
    """``[w]x`` for (N, 3) -> (N, 3, 3)."""
    return (w @ _SKEW).reshape(w.shape[:-1] + (3, 3))


def _basis(w: np.ndarray):
    """``(theta^2, basis)`` with basis (N, 3, 9) = (I, [w]x, w w') flattened row-major."""
    n = len(w)
    B = np.empty((n, 3, 9))
    B[:, 0] = _EYE9
    np.matmul(w, _SKEW, out=B[:, 1])
    np.multiply(w[:, :, None], w[:, None, :], out=B[:, 2].reshape(n, 3, 3))
    th2 = B[:, 2, _DIAG].sum(axis=1)
    return th2, B


def _trig(th2: np.ndarray):
    """``(sin t / t, (1 - cos t) / t^2, (t - sin t) / t^3)`` with Taylor series near ``t = 0``."""
    th = np.sqrt(th2)
    if th.size and th.min() >= _SMALL:  # common case: no series needed
        s = np.sin(th)
        return s / th, (1.0 - np.cos(th)) / th2, (th - s) / (th2 * th)
    small = th < _SMALL
    ths = np.where(small, 1.0, th)
    s, c = np.sin(ths), np.cos(ths)
    a = np.where(small, 1.0 - th2 / 6.0, s / ths)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - c) / (ths * ths))
    cc = np.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - s) / (ths * ths * ths))
    return a, b, cc


def exp_batch(w: np.ndarray) -> np.ndarray:
    """``expm([w]x)`` for (N, 3) -> (N, 3, 3) (Rodrigues: ``I + a S + b S^2``, ``S^2 = w w' - t^2 I``)."""
    th2, B = _basis(w)
    a, b, _ = _trig(th2)
    K = np.stack((1.0 - b * th2, a, b), axis=-1)[:, None, :]  # (N, 1, 3)
    return np.matmul(K, B).reshape(len(w), 3, 3)


def exp_and_left_jacobian(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``expm([w]x)`` and the left Jacobian ``J_l(w)`` with
    ``expm([w + d]x) ~ expm([J_l(w) d]x) expm([w]x)``. Shapes (N, 3) -> two (N, 3, 3).

    Both are combinations of ``(I, S, w w')``: ``R = (1 - b t^2) I + a S + b w w'``,
    ``J_l = (1 - c t^2) I + b S + c w w'``; one batched matmul forms both.
    """
    n = len(w)
    th2, B = _basis(w)
    a, b, c = _trig(th2)
    K = np.stack((1.0 - b * th2, a, b, 1.0 - c * th2, b, c), axis=-1).reshape(n, 2, 3)
    RJ = np.matmul(K, B).reshape(n, 2, 3, 3)
    return RJ[:, 0], RJ[:, 1]


def log_batch(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of rotations (N, 3, 3) -> (N, 3) [rad], angle in [0, pi]."""
    F = R.reshape(len(R), 9)
    cos = (F[:, 0] + F[:, 4] + F[:, 8] - 1.0) * 0.5
    np.minimum(np.maximum(cos, -1.0, out=cos), 1.0, out=cos)
    th = np.arccos(cos)
    v = F[:, _VEE_P] - F[:, _VEE_M]
    if th.size == 0:
        return v
    if th.min() >= _SMALL and th.max() <= np.pi - 1e-4:  # common case: no series, no pi branch
        return (th / (2.0 * np.sin(th)))[:, None] * v
    near_pi = th > np.pi - 1e-4
    small = th < _SMALL
    k = np.where(small, 0.5 + th * th / 12.0, th / (2.0 * np.where(small | near_pi, 1.0, np.sin(th))))
    out = k[:, None] * v
    if near_pi.any():
        from scipy.spatial.transform import Rotation

        out[near_pi] = Rotation.from_matrix(R[near_pi]).as_rotvec()
    return out


def chain(A: np.ndarray, R0: np.ndarray) -> np.ndarray:
    """``R_0 = R0``, ``R_{k+1} = A_k R_k`` for ``A`` (N, 3, 3): all ``R_k``, shape (N + 1, 3, 3).

    An inclusive prefix scan of the products (``ceil(log2 N)`` batched matmuls instead of N
    small ones); the products of rotations stay orthogonal to rounding.
    """
    n = len(A)
    M = A.copy()
    s = 1
    while s < n:
        M[s:] = np.matmul(M[s:], M[:-s])  # right side evaluated before the assignment
        s *= 2
    R = np.empty((n + 1, 3, 3))
    R[0] = R0
    np.matmul(M, R0, out=R[1:])
    return R


def euler_rate_inverse(angles: np.ndarray) -> np.ndarray:
    """``E(theta)^{-1}`` (ZYX, omega in the base frame): ``theta_dot = E^{-1} omega``.
    Shapes (N, 3) -> (N, 3, 3); requires ``cos(theta_y) != 0``."""
    ty, tz = angles[:, 1], angles[:, 2]
    cy, sy, cz, sz = np.cos(ty), np.sin(ty), np.cos(tz), np.sin(tz)
    M = np.zeros((len(angles), 3, 3))
    M[:, 0, 0], M[:, 0, 1] = cz / cy, sz / cy
    M[:, 1, 0], M[:, 1, 1] = -sz, cz
    M[:, 2, 0], M[:, 2, 1], M[:, 2, 2] = cz * sy / cy, sz * sy / cy, 1.0
    return M


def angles_batch(R: np.ndarray) -> np.ndarray:
    """ZYX angles ``(theta_x, theta_y, theta_z)`` of rotations (N, 3, 3) -> (N, 3) [rad], away
    from ``|theta_y| = pi/2`` (closed form, as ``rotations._angles_from_rotation_unchecked``)."""
    F = R.reshape(len(R), 9)
    out = np.empty((len(R), 3))
    s = np.minimum(np.maximum(F[:, 6], -1.0), 1.0)
    np.arcsin(s, out=out[:, 1])
    np.negative(out[:, 1], out=out[:, 1])
    np.arctan2(F[:, 7], F[:, 8], out=out[:, 0])
    np.arctan2(F[:, 3], F[:, 0], out=out[:, 2])
    return out

