"""Vectorised SO(3) helpers for the MPC hot path (no validation, no scipy object overhead).

All take batches: rotation vectors ``w`` of shape (N, 3) [rad], rotations (N, 3, 3). The
tests check them against :mod:`scipy.spatial.transform`.
"""

from __future__ import annotations

import numpy as np

_SMALL = 1e-6


def skew_batch(w: np.ndarray) -> np.ndarray:
    """``[w]x`` for (N, 3) -> (N, 3, 3)."""
    S = np.zeros(w.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -w[..., 2], w[..., 1]
    S[..., 1, 0], S[..., 1, 2] = w[..., 2], -w[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -w[..., 1], w[..., 0]
    return S


def _coefficients(w: np.ndarray):
    th2 = np.einsum("ni,ni->n", w, w)
    th = np.sqrt(th2)
    small = th < _SMALL
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(ths) / ths)  # sin t / t
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / ths**2)  # (1 - cos t) / t^2
    c = np.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - np.sin(ths)) / ths**3)  # (t - sin t) / t^3
    return a, b, c


def exp_and_left_jacobian(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``expm([w]x)`` and the left Jacobian ``J_l(w)`` with
    ``expm([w + d]x) ~ expm([J_l(w) d]x) expm([w]x)``. Shapes (N, 3) -> two (N, 3, 3)."""
    a, b, c = _coefficients(w)
    S = skew_batch(w)
    S2 = S @ S
    eye = np.eye(3)
    R = eye + a[:, None, None] * S + b[:, None, None] * S2
    Jl = eye + b[:, None, None] * S + c[:, None, None] * S2
    return R, Jl


def log_batch(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of rotations (N, 3, 3) -> (N, 3) [rad], angle in [0, pi]."""
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    cos = np.clip((tr - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(cos)
    v = np.stack((R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]), axis=-1)
    sin = np.sin(th)
    near_pi = th > np.pi - 1e-4
    small = th < _SMALL
    k = np.where(small, 0.5 + th**2 / 12.0, th / (2.0 * np.where(small | near_pi, 1.0, sin)))
    out = k[:, None] * v
    if np.any(near_pi):
        from scipy.spatial.transform import Rotation

        out[near_pi] = Rotation.from_matrix(R[near_pi]).as_rotvec()
    return out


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
