"""Rotation parameterisations used by the shoulder.

- ZYX task-space angles ``(theta_x, theta_y, theta_z)`` [rad] with
  ``R = Rz(theta_z) Ry(theta_y) Rx(theta_x)`` (paper eq. 2);
- passive-leg D-H joint angles ``(theta_1, theta_2, theta_3)`` [rad] of Table 1, whose
  rotation is eq. (7) (with erratum 2 of NOTES.md); all equal ``pi/2`` at ``R = I``;
- the map between ZYX angle rates and the angular velocity in the base frame.

General conversions go through :class:`scipy.spatial.transform.Rotation`. The closed-form
matrix expressions below exist only where the hot paths need them (a few microseconds per
call instead of scipy's object overhead); the tests check them against scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from shoulder_opt._validation import as_vector_or_batch
from shoulder_opt.errors import InputError

__all__ = [
    "rotation_from_angles",
    "angles_from_rotation",
    "rotation_from_dh",
    "dh_from_rotation",
    "euler_rate_matrix",
    "angular_velocity_from_rates",
    "rates_from_angular_velocity",
    "skew",
    "so3_exp",
    "so3_log",
]


def _as_rotations(R) -> tuple[np.ndarray, bool]:
    arr = np.asarray(R, dtype=float)
    if arr.shape == (3, 3):
        return arr[None], True
    if arr.ndim == 3 and arr.shape[1:] == (3, 3):
        return arr, False
    raise InputError(f"rotation matrix must have shape (3, 3) or (N, 3, 3), got shape {arr.shape}")


def rotation_from_angles(angles) -> np.ndarray:
    """ZYX angles -> rotation matrix ``Rz(tz) Ry(ty) Rx(tx)`` (eq. 2).

    Args:
        angles: ``(theta_x, theta_y, theta_z)``. Shape (3,) or (N, 3) [rad].
    Returns:
        Shape (3, 3) or (N, 3, 3).
    """
    a, single = as_vector_or_batch(angles, 3, "angles", "rad")
    R = _rotation_from_angles_unchecked(a)
    return R[0] if single else R


def _rotation_from_angles_unchecked(a: np.ndarray) -> np.ndarray:
    """Eq. (2) for validated angles of shape (N, 3). Returns (N, 3, 3)."""
    cx, cy, cz = np.cos(a).T
    sx, sy, sz = np.sin(a).T
    R = np.empty((a.shape[0], 3, 3))
    R[:, 0, 0] = cz * cy
    R[:, 0, 1] = cz * sy * sx - sz * cx
    R[:, 0, 2] = cz * sy * cx + sz * sx
    R[:, 1, 0] = sz * cy
    R[:, 1, 1] = sz * sy * sx + cz * cx
    R[:, 1, 2] = sz * sy * cx - cz * sx
    R[:, 2, 0] = -sy
    R[:, 2, 1] = cy * sx
    R[:, 2, 2] = cy * cx
    return R


def angles_from_rotation(R) -> np.ndarray:
    """Rotation matrix -> ZYX angles ``(theta_x, theta_y, theta_z)``, ``|theta_y| <= pi/2``.

    Args:
        R: Shape (3, 3) or (N, 3, 3), proper rotation(s).
    Returns:
        Shape (3,) or (N, 3) [rad].
    """
    Rs, single = _as_rotations(R)
    if not np.all(np.isfinite(Rs)):
        raise InputError("rotation matrix must be finite")
    zyx = Rotation.from_matrix(Rs).as_euler("ZYX")
    out = zyx[:, ::-1].copy()
    return out[0] if single else out


def _angles_from_rotation_unchecked(R: np.ndarray) -> np.ndarray:
    """Closed-form inverse of eq. (2) for (N, 3, 3) rotations, away from ``|theta_y| = pi/2``."""
    ty = -np.arcsin(np.clip(R[:, 2, 0], -1.0, 1.0))
    tx = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    tz = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    return np.stack((tx, ty, tz), axis=-1)


def rotation_from_dh(dh) -> np.ndarray:
    """Passive-leg D-H angles ``(theta_1, theta_2, theta_3)`` -> rotation matrix (eq. 7, erratum 2).

    Args:
        dh: Shape (3,) or (N, 3) [rad].
    Returns:
        Shape (3, 3) or (N, 3, 3).
    """
    t, single = as_vector_or_batch(dh, 3, "D-H angles", "rad")
    c1, c2, c3 = np.cos(t).T
    s1, s2, s3 = np.sin(t).T
    R = _rotation_from_dh_trig(c1, s1, c2, s2, c3, s3)
    return R[0] if single else R


def _rotation_from_dh_trig(c1, s1, c2, s2, c3, s3) -> np.ndarray:
    """Eq. (7) from the sines and cosines, any common broadcast shape S -> S + (3, 3)."""
    c1, s1, c2, s2, c3, s3 = np.broadcast_arrays(c1, s1, c2, s2, c3, s3)
    R = np.empty(c1.shape + (3, 3))
    R[..., 0, 0] = c1 * c2 * c3 + s1 * s3
    R[..., 0, 1] = -c1 * c2 * s3 + s1 * c3
    R[..., 0, 2] = c1 * s2
    R[..., 1, 0] = -s2 * c3
    R[..., 1, 1] = s2 * s3
    R[..., 1, 2] = c2
    R[..., 2, 0] = s1 * c2 * c3 - c1 * s3
    R[..., 2, 1] = -s1 * c2 * s3 - c1 * c3
    R[..., 2, 2] = s1 * s2
    return R


def dh_from_rotation(R) -> np.ndarray:
    """Rotation matrix -> passive-leg D-H angles (eqs. 9-11), branch ``0 < theta_2 < pi``.

    Raises :class:`InputError` at the D-H singularity ``sin(theta_2) = 0`` (``|R[1, 2]| = 1``),
    far outside the workspace, where theta_1 and theta_3 are not separately defined.

    Args:
        R: Shape (3, 3) or (N, 3, 3).
    Returns:
        Shape (3,) or (N, 3) [rad].
    """
    Rs, single = _as_rotations(R)
    if not np.all(np.isfinite(Rs)):
        raise InputError("rotation matrix must be finite")
    r23 = np.clip(Rs[:, 1, 2], -1.0, 1.0)
    if np.any(1.0 - np.abs(r23) < 1e-12):
        raise InputError("D-H angles undefined: sin(theta_2) = 0 (|R[1, 2]| = 1), theta_1 and theta_3 are coupled there")
    t2 = np.arccos(r23)
    t1 = np.arctan2(Rs[:, 2, 2], Rs[:, 0, 2])  # s2 > 0 divides out of eq. (10)
    t3 = np.arctan2(Rs[:, 1, 1], -Rs[:, 1, 0])  # eq. (11)
    out = np.stack((t1, t2, t3), axis=-1)
    return out[0] if single else out


def euler_rate_matrix(angles) -> np.ndarray:
    """Matrix ``E`` with ``omega = E @ angle_rates`` (omega in the base frame).

    For ``R = Rz Ry Rx``: ``omega = Rz Ry e_x dtx + Rz e_y dty + e_z dtz``. Singular at
    ``|theta_y| = pi/2`` only.

    Args:
        angles: Shape (3,) or (N, 3) [rad].
    Returns:
        Shape (3, 3) or (N, 3, 3) [1].
    """
    a, single = as_vector_or_batch(angles, 3, "angles", "rad")
    _, ty, tz = a.T
    cy, sy, cz, sz = np.cos(ty), np.sin(ty), np.cos(tz), np.sin(tz)
    E = np.zeros((a.shape[0], 3, 3))
    E[:, 0, 0], E[:, 1, 0], E[:, 2, 0] = cz * cy, sz * cy, -sy
    E[:, 0, 1], E[:, 1, 1] = -sz, cz
    E[:, 2, 2] = 1.0
    return E[0] if single else E


def angular_velocity_from_rates(angles, angle_rates) -> np.ndarray:
    """ZYX angle rates [rad/s] -> angular velocity in the base frame [rad/s]. Shapes (3,) or (N, 3)."""
    E = euler_rate_matrix(angles)
    r, single = as_vector_or_batch(angle_rates, 3, "angle_rates", "rad/s")
    out = np.einsum("...ij,...j->...i", E, r[0] if single else r)
    return out


def rates_from_angular_velocity(angles, omega) -> np.ndarray:
    """Angular velocity in the base frame [rad/s] -> ZYX angle rates [rad/s]. Shapes (3,) or (N, 3).

    Raises :class:`InputError` at the Euler singularity ``cos(theta_y) = 0``.
    """
    a, _ = as_vector_or_batch(angles, 3, "angles", "rad")
    if np.any(np.abs(np.cos(a[:, 1])) < 1e-12):
        raise InputError("angle rates undefined at cos(theta_y) = 0 (ZYX gimbal lock)")
    E = euler_rate_matrix(angles)
    w, single = as_vector_or_batch(omega, 3, "omega", "rad/s")
    return np.linalg.solve(E, (w[0] if single else w)[..., None])[..., 0]


def skew(v) -> np.ndarray:
    """Cross-product matrix ``[v]x`` with ``[v]x @ u = v x u``. Shape (3,) -> (3, 3), (N, 3) -> (N, 3, 3)."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def so3_exp(rotation_vector) -> np.ndarray:
    """``expm([w]x)`` for rotation vectors ``w`` [rad]. Shape (3,) -> (3, 3), (N, 3) -> (N, 3, 3)."""
    w = np.asarray(rotation_vector, dtype=float)
    return Rotation.from_rotvec(w).as_matrix()


def so3_log(R) -> np.ndarray:
    """Rotation vector ``w`` with ``expm([w]x) = R``. Shape (3, 3) -> (3,), (N, 3, 3) -> (N, 3) [rad]."""
    return Rotation.from_matrix(np.asarray(R, dtype=float)).as_rotvec()
