"""SO(3): the one module for rotations (every layer uses it).

Conventions (the project's, see ``docs/model.md``):

- ZYX task-space angles ``(theta_x, theta_y, theta_z)`` [rad], ``R = Rz(theta_z) Ry(theta_y) Rx(theta_x)``
  (paper eq. 2);
- passive-leg D-H joint angles ``(theta_1, theta_2, theta_3)`` [rad] (Table 1, eq. 7 with the
  erratum on its (2, 1) entry); all equal ``pi/2`` at ``R = I``;
- rotation vectors ``w`` [rad] with ``exp(w) = expm([w]x)``; perturbations act on the left,
  in the base frame: ``R <- exp(d) R``; the left Jacobian ``J_l(w)`` gives
  ``exp(w + d) ~ exp(J_l(w) d) exp(w)``.

Two kinds of functions:

- **public, validated** (``exp``, ``log``, ``hat``, ``left_jacobian``, ``rotation_from_angles``, ...):
  accept one item or a batch (leading axis N), check shapes and finiteness and raise
  :class:`~shoulder_opt.errors.InputError` with what was expected;
- **kernels** (numba ``njit``, ``cache=True``): the one implementation of each formula. The
  ``*_batch`` kernels take C-contiguous float64 arrays and do not validate (other layers call them
  with arrays they have validated); the scalar kernels (``exp_into``, ``log_of``, ``angles_of``,
  ...) are building blocks for the other layers' kernels.

The tests check every kernel against :mod:`scipy.spatial.transform` and finite differences.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from shoulder_opt._validation import as_finite_scalar, as_vector_or_batch, real_array
from shoulder_opt.errors import InputError

__all__ = [
    "hat",
    "exp",
    "log",
    "angle_between",
    "increment_rates",
    "left_jacobian",
    "exp_and_left_jacobian",
    "rotation_from_angles",
    "angles_from_rotation",
    "rotation_from_dh",
    "dh_from_rotation",
    "euler_rate_matrix",
    "euler_rate_inverse",
    "angular_velocity_from_rates",
    "rates_from_angular_velocity",
]

#: below this rotation angle [rad] the coefficients of Rodrigues' formula use their Taylor series
SMALL_ANGLE = 1e-6
#: within this of pi [rad] the logarithm reads the axis from the symmetric part of R
NEAR_PI = 1e-4

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


# ------------------------------------------------------------------------------- scalar kernels
@_jit
def trig_coefficients(th2: float) -> tuple[float, float, float]:
    """``(sin t / t, (1 - cos t) / t^2, (t - sin t) / t^3)`` for ``t^2 = th2`` (series near 0)."""
    th = math.sqrt(th2)
    if th >= SMALL_ANGLE:
        s = math.sin(th)
        return s / th, (1.0 - math.cos(th)) / th2, (th - s) / (th2 * th)
    return 1.0 - th2 / 6.0, 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0


@_jit
def exp_into(w0: float, w1: float, w2: float, out: np.ndarray) -> None:
    """``out = exp(w)``, Rodrigues: ``(1 - b t^2) I + a [w]x + b w w^T``. ``out`` (3, 3)."""
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    a, b, _ = trig_coefficients(th2)
    k = 1.0 - b * th2
    out[0, 0], out[0, 1], out[0, 2] = k + b * w0 * w0, b * w0 * w1 - a * w2, b * w0 * w2 + a * w1
    out[1, 0], out[1, 1], out[1, 2] = b * w1 * w0 + a * w2, k + b * w1 * w1, b * w1 * w2 - a * w0
    out[2, 0], out[2, 1], out[2, 2] = b * w2 * w0 - a * w1, b * w2 * w1 + a * w0, k + b * w2 * w2


@_jit
def exp_and_left_jacobian_into(w0: float, w1: float, w2: float, R: np.ndarray, Jl: np.ndarray) -> None:
    """``R = exp(w)`` and ``Jl = J_l(w) = (1 - c t^2) I + b [w]x + c w w^T``. Both (3, 3)."""
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    a, b, c = trig_coefficients(th2)
    ka, kc = 1.0 - b * th2, 1.0 - c * th2
    ww00, ww01, ww02, ww11, ww12, ww22 = w0 * w0, w0 * w1, w0 * w2, w1 * w1, w1 * w2, w2 * w2
    R[0, 0], R[0, 1], R[0, 2] = ka + b * ww00, b * ww01 - a * w2, b * ww02 + a * w1
    R[1, 0], R[1, 1], R[1, 2] = b * ww01 + a * w2, ka + b * ww11, b * ww12 - a * w0
    R[2, 0], R[2, 1], R[2, 2] = b * ww02 - a * w1, b * ww12 + a * w0, ka + b * ww22
    Jl[0, 0], Jl[0, 1], Jl[0, 2] = kc + c * ww00, c * ww01 - b * w2, c * ww02 + b * w1
    Jl[1, 0], Jl[1, 1], Jl[1, 2] = c * ww01 + b * w2, kc + c * ww11, c * ww12 - b * w0
    Jl[2, 0], Jl[2, 1], Jl[2, 2] = c * ww02 - b * w1, c * ww12 + b * w0, kc + c * ww22


@_jit
def matmul3_into(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """``out = A @ B`` for (3, 3) matrices (``out`` must alias neither)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@_jit
def exp_left_into(d0: float, d1: float, d2: float, R: np.ndarray, out: np.ndarray) -> None:
    """``out = exp(d) @ R`` for R (3, 3) (``out`` must not alias ``R``)."""
    E = np.empty((3, 3))
    exp_into(d0, d1, d2, E)
    matmul3_into(E, R, out)


@_jit
def log_of(R: np.ndarray) -> tuple[float, float, float]:
    """Rotation vector of R (3, 3), angle in [0, pi]; exact also near pi (axis from ``R + R^T``)."""
    cs = (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) * 0.5
    cs = 1.0 if cs > 1.0 else (-1.0 if cs < -1.0 else cs)
    v0, v1, v2 = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]  # 2 sin(t) n
    sin_t = 0.5 * math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    th = math.atan2(sin_t, cs)
    if th < SMALL_ANGLE:
        k = 0.5 + th * th / 12.0
        return k * v0, k * v1, k * v2
    if th <= math.pi - NEAR_PI:
        k = th / (2.0 * math.sin(th))
        return k * v0, k * v1, k * v2
    # near pi: (R + R^T) / 2 = cos(t) I + (1 - cos(t)) n n^T; the largest diagonal gives n
    d = 1.0 - cs
    n00, n11, n22 = (R[0, 0] - cs) / d, (R[1, 1] - cs) / d, (R[2, 2] - cs) / d
    if n00 >= n11 and n00 >= n22:
        n0 = math.sqrt(max(n00, 0.0))
        n1, n2 = (R[0, 1] + R[1, 0]) / (2.0 * d * n0), (R[0, 2] + R[2, 0]) / (2.0 * d * n0)
    elif n11 >= n22:
        n1 = math.sqrt(max(n11, 0.0))
        n0, n2 = (R[0, 1] + R[1, 0]) / (2.0 * d * n1), (R[1, 2] + R[2, 1]) / (2.0 * d * n1)
    else:
        n2 = math.sqrt(max(n22, 0.0))
        n0, n1 = (R[0, 2] + R[2, 0]) / (2.0 * d * n2), (R[1, 2] + R[2, 1]) / (2.0 * d * n2)
    norm = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    if n0 * v0 + n1 * v1 + n2 * v2 < 0.0:  # the sign of the axis from the antisymmetric part
        norm = -norm
    return th * n0 / norm, th * n1 / norm, th * n2 / norm


@_jit
def rotation_into(tx: float, ty: float, tz: float, out: np.ndarray) -> None:
    """``out = Rz(tz) Ry(ty) Rx(tx)`` (eq. 2). ``out`` (3, 3)."""
    cx, sx, cy, sy, cz, sz = math.cos(tx), math.sin(tx), math.cos(ty), math.sin(ty), math.cos(tz), math.sin(tz)
    out[0, 0], out[0, 1], out[0, 2] = cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx
    out[1, 0], out[1, 1], out[1, 2] = sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx
    out[2, 0], out[2, 1], out[2, 2] = -sy, cy * sx, cy * cx


@_jit
def angles_of(R: np.ndarray) -> tuple[float, float, float]:
    """ZYX angles of R (3, 3), ``|theta_y| <= pi/2``; at gimbal lock (``|R[2, 0]| = 1``)
    ``theta_x = 0`` and ``theta_z`` carries the whole rotation about the vertical."""
    s = R[2, 0]
    s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    ty = -math.asin(s)
    if abs(s) < 1.0 - 1e-14:
        return math.atan2(R[2, 1], R[2, 2]), ty, math.atan2(R[1, 0], R[0, 0])
    return 0.0, ty, math.atan2(-R[0, 1], R[1, 1])


@_jit
def euler_rate_into(ty: float, tz: float, out: np.ndarray) -> None:
    """``out = E`` with ``omega = E @ angle_rates`` (ZYX, omega in the base frame). ``out`` (3, 3)."""
    cy, sy, cz, sz = math.cos(ty), math.sin(ty), math.cos(tz), math.sin(tz)
    out[0, 0], out[0, 1], out[0, 2] = cz * cy, -sz, 0.0
    out[1, 0], out[1, 1], out[1, 2] = sz * cy, cz, 0.0
    out[2, 0], out[2, 1], out[2, 2] = -sy, 0.0, 1.0


@_jit
def euler_rate_inverse_into(ty: float, tz: float, out: np.ndarray) -> None:
    """``out = E^-1`` (``angle_rates = E^-1 omega``); requires ``cos(theta_y) != 0``. ``out`` (3, 3)."""
    cy, sy, cz, sz = math.cos(ty), math.sin(ty), math.cos(tz), math.sin(tz)
    out[0, 0], out[0, 1], out[0, 2] = cz / cy, sz / cy, 0.0
    out[1, 0], out[1, 1], out[1, 2] = -sz, cz, 0.0
    out[2, 0], out[2, 1], out[2, 2] = cz * sy / cy, sz * sy / cy, 1.0


@_jit
def dh_rotation_into(c1: float, s1: float, c2: float, s2: float, c3: float, s3: float, out: np.ndarray) -> None:
    """``out`` = eq. (7) with erratum 2 from the cosines and sines of the D-H angles. ``out`` (3, 3)."""
    out[0, 0], out[0, 1], out[0, 2] = c1 * c2 * c3 + s1 * s3, -c1 * c2 * s3 + s1 * c3, c1 * s2
    out[1, 0], out[1, 1], out[1, 2] = -s2 * c3, s2 * s3, c2
    out[2, 0], out[2, 1], out[2, 2] = s1 * c2 * c3 - c1 * s3, -s1 * c2 * s3 - c1 * c3, s1 * s2


# -------------------------------------------------------------------------------- batch kernels
@_jit
def exp_and_left_jacobian_batch(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(exp(w), J_l(w))`` for rotation vectors (N, 3) [rad] -> two (N, 3, 3). Unchecked."""
    R, Jl = np.empty((w.shape[0], 3, 3)), np.empty((w.shape[0], 3, 3))
    for k in range(w.shape[0]):
        exp_and_left_jacobian_into(w[k, 0], w[k, 1], w[k, 2], R[k], Jl[k])
    return R, Jl


#: what a batch of three numbers describes (the ``kind`` of :func:`rotations_batch`, :func:`vectors_batch`)
ROTATION_VECTOR, ZYX_ANGLES, DH_ANGLES = 0, 1, 2


@_jit
def rotations_batch(v: np.ndarray, kind: int = ZYX_ANGLES) -> np.ndarray:
    """Rotations (N, 3, 3) of (N, 3) [rad]: ZYX angles (eq. 2; ``kind=ZYX_ANGLES``, the default),
    rotation vectors (``exp``; ``ROTATION_VECTOR``) or D-H angles (eq. 7 with erratum 2;
    ``DH_ANGLES``). Unchecked."""
    out = np.empty((v.shape[0], 3, 3))
    for k in range(v.shape[0]):
        if kind == ROTATION_VECTOR:
            exp_into(v[k, 0], v[k, 1], v[k, 2], out[k])
        elif kind == ZYX_ANGLES:
            rotation_into(v[k, 0], v[k, 1], v[k, 2], out[k])
        else:
            c1, s1, c2, s2 = math.cos(v[k, 0]), math.sin(v[k, 0]), math.cos(v[k, 1]), math.sin(v[k, 1])
            dh_rotation_into(c1, s1, c2, s2, math.cos(v[k, 2]), math.sin(v[k, 2]), out[k])
    return out


@_jit
def vectors_batch(R: np.ndarray, kind: int = ZYX_ANGLES) -> np.ndarray:
    """(N, 3) [rad] of rotations (N, 3, 3): ZYX angles (``kind=ZYX_ANGLES``, the default) or
    rotation vectors (``log``; ``ROTATION_VECTOR``). Unchecked."""
    out = np.empty((R.shape[0], 3))
    for k in range(R.shape[0]):
        if kind == ROTATION_VECTOR:
            out[k, 0], out[k, 1], out[k, 2] = log_of(R[k])
        else:
            out[k, 0], out[k, 1], out[k, 2] = angles_of(R[k])
    return out


@_jit
def chain(A: np.ndarray, R0: np.ndarray) -> np.ndarray:
    """``R_0 = R0``, ``R_{k+1} = A_k R_k`` for A (N, 3, 3), R0 (3, 3): all ``R_k``, (N + 1, 3, 3)."""
    n = A.shape[0]
    R = np.empty((n + 1, 3, 3))
    R[0] = R0
    for k in range(n):
        for i in range(3):
            for j in range(3):
                R[k + 1, i, j] = A[k, i, 0] * R[k, 0, j] + A[k, i, 1] * R[k, 1, j] + A[k, i, 2] * R[k, 2, j]
    return R


@_jit
def euler_rate_batch(angles: np.ndarray, inverse: bool) -> np.ndarray:
    """``E`` (or ``E^-1`` with ``inverse``) at ZYX angles (N, 3) -> (N, 3, 3). Unchecked."""
    out = np.empty((angles.shape[0], 3, 3))
    for k in range(angles.shape[0]):
        if inverse:
            euler_rate_inverse_into(angles[k, 1], angles[k, 2], out[k])
        else:
            euler_rate_into(angles[k, 1], angles[k, 2], out[k])
    return out


# ------------------------------------------------------------------------- validated public API
#: largest ``|R^T R - I|`` entry a rotation matrix may have (float64 products of a few rotations
#: stay below 1e-14; a matrix integrated without re-orthonormalisation drifts far less than this)
ROTATION_TOL = 1e-6


def angles_between_batch(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Unchecked :func:`angle_between`: rotations (N or 1, 3, 3) each -> (N,) [rad]."""
    return np.linalg.norm(vectors_batch(np.ascontiguousarray(A @ np.swapaxes(B, 1, 2)), ROTATION_VECTOR), axis=1)


def increment_rates_batch(R: np.ndarray, dt: float) -> np.ndarray:
    """Unchecked :func:`increment_rates`: rotations (N, 3, 3), ``dt`` > 0 [s] -> (N - 1, 3) [rad/s]."""
    return vectors_batch(np.ascontiguousarray(R[1:] @ np.swapaxes(R[:-1], 1, 2)), ROTATION_VECTOR) / dt


def as_rotations(R: object) -> tuple[np.ndarray, bool]:
    """``(rotations (N, 3, 3) float64 C-contiguous, was_single)`` for a finite (3, 3) or
    (N, 3, 3) input of rotation matrices (``|R^T R - I| <= ROTATION_TOL`` entrywise, ``det R > 0``);
    raises :class:`InputError` otherwise, naming the first matrix that is not a rotation."""
    arr = real_array(R, "rotation matrix", "(3, 3) or (N, 3, 3)", "1")  # no complex / bool / text
    if arr.shape == (3, 3):
        arr, single = arr[None], True
    elif arr.ndim == 3 and arr.shape[1:] == (3, 3):
        single = False
    else:
        raise InputError(f"rotation matrix must have shape (3, 3) or (N, 3, 3), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError("rotation matrix must be finite")
    gram_error = np.abs(np.einsum("nki,nkj->nij", arr, arr) - np.eye(3)).max(axis=(1, 2))
    bad = (gram_error > ROTATION_TOL) | (np.linalg.det(arr) <= 0.0)
    if np.any(bad):
        k = int(np.argmax(bad))
        which = "" if single else f" (matrix {k} of {arr.shape[0]})"
        raise InputError(
            f"rotation matrix must be orthonormal with det +1 (|R^T R - I| <= {ROTATION_TOL:g}){which}: "
            f"|R^T R - I| = {gram_error[k]:.3g}, det R = {np.linalg.det(arr[k]):.6g}"
        )
    return arr, single


def _vectors(value: object, name: str, unit: str) -> tuple[np.ndarray, bool]:
    v, single = as_vector_or_batch(value, 3, name, unit)
    return np.ascontiguousarray(v), single


def hat(v: object) -> np.ndarray:
    """Cross-product matrix ``[v]x`` with ``[v]x @ u = v x u``. Shape (3,) -> (3, 3), (N, 3) -> (N, 3, 3)."""
    w, single = _vectors(v, "v", "any")
    S = np.zeros((len(w), 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -w[:, 2], w[:, 1]
    S[:, 1, 0], S[:, 1, 2] = w[:, 2], -w[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -w[:, 1], w[:, 0]
    return S[0] if single else S


#: largest rotation-vector norm the public exponentials take [rad]: Rodrigues' formula (one
#: implementation, the kernels') is exact up to it; beyond, ``|w|^3`` in the left Jacobian overflows
#: from ~5.6e102 rad and ``|w|^2`` in the exponential from ~1.3e154 rad (a NaN rotation). Far below
#: it the angle modulo 2 pi has no significant digit left (the spacing of floats is 2 rad at 1e16)
MAX_ROTATION_VECTOR_NORM = 1e100


def _rotation_vectors(value: object) -> tuple[np.ndarray, bool]:
    """Rotation vectors (N, 3) [rad] for the public exponentials: finite, of norm at most
    :data:`MAX_ROTATION_VECTOR_NORM`, else :class:`InputError`."""
    w, single = _vectors(value, "rotation_vector", "rad")
    with np.errstate(over="ignore"):  # a norm that overflows is inf: above the bound as well
        big = np.einsum("ij,ij->i", w, w) > MAX_ROTATION_VECTOR_NORM**2
    if big.any():
        k = int(np.flatnonzero(big)[0])
        raise InputError(
            f"rotation_vector must have a norm of at most {MAX_ROTATION_VECTOR_NORM:g} rad, got {w[k].tolist()}"
            + ("" if single else f" (row {k})")
        )
    return w, single


def exp(rotation_vector: object) -> np.ndarray:
    """``expm([w]x)`` for rotation vectors [rad]. Shape (3,) -> (3, 3), (N, 3) -> (N, 3, 3).

    Raises:
        InputError: a non-finite entry, or a norm above :data:`MAX_ROTATION_VECTOR_NORM`."""
    w, single = _rotation_vectors(rotation_vector)
    R = rotations_batch(w, ROTATION_VECTOR)
    return R[0] if single else R


def log(R: object) -> np.ndarray:
    """Rotation vector ``w`` with ``exp(w) = R``, angle in [0, pi]. Shape (3, 3) -> (3,), (N, 3, 3) -> (N, 3) [rad]."""
    Rs, single = as_rotations(R)
    w = vectors_batch(Rs, ROTATION_VECTOR)
    return w[0] if single else w


def angle_between(R_a: object, R_b: object) -> np.ndarray:
    """Rotation angle of ``R_a R_b^T`` (the geodesic distance on SO(3)) [rad], in [0, pi]. Shapes
    (3, 3) and (3, 3) -> (), (N, 3, 3) and (N, 3, 3) -> (N,) (or one of them (3, 3))."""
    A, single_a = as_rotations(R_a)
    B, single_b = as_rotations(R_b)
    if not (len(A) == len(B) or single_a or single_b):
        raise InputError(
            "R_a and R_b must hold as many rotations, or one of them be a single (3, 3) rotation; "
            f"got {len(A)} and {len(B)}"
        )
    angle = angles_between_batch(A, B)
    return angle[0] if single_a and single_b else angle


def increment_rates(R: object, dt: float) -> np.ndarray:
    """The constant base-frame angular velocity that takes each rotation of a sequence to the next
    in ``dt`` [s]: ``log(R[k+1] R[k]^T) / dt``. Shape (N, 3, 3) -> (N - 1, 3) [rad/s] (the exact
    command of a sampled motion, for replaying it to a filter)."""
    Rs, single = as_rotations(R)
    if single:
        raise InputError("increment_rates needs a sequence of rotations (N, 3, 3), got a single (3, 3) rotation")
    h = as_finite_scalar(dt, "dt", "s")
    if not h > 0.0:
        raise InputError(f"increment_rates needs a time step dt > 0 [s], got dt={dt!r}")
    with np.errstate(over="ignore"):
        rates = increment_rates_batch(Rs, h)
    if not np.all(np.isfinite(rates)):
        raise InputError(f"increment_rates: dt={dt!r} [s] is too small, the rates overflow")
    return rates


def left_jacobian(rotation_vector: object) -> np.ndarray:
    """Left Jacobian ``J_l(w)``: ``exp(w + d) ~ exp(J_l(w) d) exp(w)``. Shape (3,) -> (3, 3), (N, 3) -> (N, 3, 3)."""
    return exp_and_left_jacobian(rotation_vector)[1]


def exp_and_left_jacobian(rotation_vector: object) -> tuple[np.ndarray, np.ndarray]:
    """``(exp(w), J_l(w))``. Shapes (3,) -> two (3, 3); (N, 3) -> two (N, 3, 3).

    Raises:
        InputError: a non-finite entry, or a norm above :data:`MAX_ROTATION_VECTOR_NORM`."""
    w, single = _rotation_vectors(rotation_vector)
    R, Jl = exp_and_left_jacobian_batch(w)
    return (R[0], Jl[0]) if single else (R, Jl)


def rotation_from_angles(angles: object) -> np.ndarray:
    """ZYX angles -> rotation matrix ``Rz(tz) Ry(ty) Rx(tx)`` (eq. 2). Shape (3,) -> (3, 3), (N, 3) -> (N, 3, 3)."""
    a, single = _vectors(angles, "angles", "rad")
    R = rotations_batch(a)
    return R[0] if single else R


def angles_from_rotation(R: object) -> np.ndarray:
    """Rotation matrix -> ZYX angles ``(theta_x, theta_y, theta_z)``, ``|theta_y| <= pi/2``.
    Shape (3, 3) -> (3,), (N, 3, 3) -> (N, 3) [rad]."""
    Rs, single = as_rotations(R)
    a = vectors_batch(Rs)
    return a[0] if single else a


def rotation_from_dh(dh: object) -> np.ndarray:
    """Passive-leg D-H angles ``(theta_1, theta_2, theta_3)`` [rad] -> rotation (eq. 7, erratum 2).
    Shape (3,) -> (3, 3), (N, 3) -> (N, 3, 3)."""
    t, single = _vectors(dh, "D-H angles", "rad")
    R = rotations_batch(t, DH_ANGLES)
    return R[0] if single else R


def dh_from_rotation(R: object) -> np.ndarray:
    """Rotation -> passive-leg D-H angles (eqs. 9-11), branch ``0 < theta_2 < pi``.

    Raises :class:`InputError` at the D-H singularity ``sin(theta_2) = 0`` (``|R[1, 2]| = 1``), far
    outside the workspace, where theta_1 and theta_3 are not separately defined.
    Shape (3, 3) -> (3,), (N, 3, 3) -> (N, 3) [rad].
    """
    Rs, single = as_rotations(R)
    r23 = np.clip(Rs[:, 1, 2], -1.0, 1.0)
    if np.any(1.0 - np.abs(r23) < 1e-12):
        raise InputError(
            "D-H angles undefined: sin(theta_2) = 0 (|R[1, 2]| = 1), theta_1 and theta_3 are coupled there"
        )
    t2 = np.arccos(r23)
    t1 = np.arctan2(Rs[:, 2, 2], Rs[:, 0, 2])  # s2 > 0 divides out of eq. (10)
    t3 = np.arctan2(Rs[:, 1, 1], -Rs[:, 1, 0])  # eq. (11)
    out = np.stack((t1, t2, t3), axis=-1)
    return out[0] if single else out


def euler_rate_matrix(angles: object) -> np.ndarray:
    """``E`` with ``omega = E @ angle_rates`` (omega in the base frame); singular at ``|theta_y| = pi/2``.
    Shape (3,) -> (3, 3), (N, 3) -> (N, 3, 3) [1]."""
    a, single = _vectors(angles, "angles", "rad")
    E = euler_rate_batch(a, False)
    return E[0] if single else E


def _check_gimbal(a: np.ndarray) -> None:
    if np.any(np.abs(np.cos(a[:, 1])) < 1e-12):
        raise InputError("angle rates undefined at cos(theta_y) = 0 (ZYX gimbal lock)")


def euler_rate_inverse(angles: object) -> np.ndarray:
    """``E^-1`` (``angle_rates = E^-1 @ omega``). Raises :class:`InputError` at ``cos(theta_y) = 0``.
    Shape (3,) -> (3, 3), (N, 3) -> (N, 3, 3) [1]."""
    a, single = _vectors(angles, "angles", "rad")
    _check_gimbal(a)
    M = euler_rate_batch(a, True)
    return M[0] if single else M


def _paired(angles: object, vectors: object, name: str, unit: str) -> tuple[np.ndarray, np.ndarray, bool]:
    a, single_a = _vectors(angles, "angles", "rad")
    v, single_v = _vectors(vectors, name, unit)
    if len(a) != len(v) and not (single_a or single_v):
        raise InputError(f"{name} must have shape (3,) or ({len(a)}, 3) [{unit}] to match angles, got {v.shape}")
    n = len(v) if single_a and not single_v else len(a)  # a single one pairs with each of N (N = 0 too)
    return np.broadcast_to(a, (n, 3)), np.broadcast_to(v, (n, 3)), single_a and single_v


def angular_velocity_from_rates(angles: object, angle_rates: object) -> np.ndarray:
    """ZYX angle rates [rad/s] -> angular velocity in the base frame [rad/s]. Shapes (3,) or (N, 3)."""
    a, r, single = _paired(angles, angle_rates, "angle_rates", "rad/s")
    out = np.einsum("nij,nj->ni", euler_rate_batch(np.ascontiguousarray(a), False), r)
    return out[0] if single else out


def rates_from_angular_velocity(angles: object, omega: object) -> np.ndarray:
    """Angular velocity in the base frame [rad/s] -> ZYX angle rates [rad/s]. Shapes (3,) or (N, 3).

    Raises :class:`InputError` at the Euler singularity ``cos(theta_y) = 0``.
    """
    a, w, single = _paired(angles, omega, "omega", "rad/s")
    _check_gimbal(a)
    out = np.einsum("nij,nj->ni", euler_rate_batch(np.ascontiguousarray(a), True), w)
    return out[0] if single else out
