"""Rigid-body dynamics of the moving platform about the rotation centre C.

The moving part (platform plus the moving halves of the legs lumped into it, plus an optional
payload) rotates about the fixed point C (the passive spherical leg). Euler's equation about a
fixed point, all in the base frame {A}:

    tau = I_C alpha + omega x (I_C omega) - m (R c) x g

with ``I_C = R I_C,body R^T`` the inertia about C (parallel-axis theorem from the body inertia
about the centre of mass), ``c`` the centre of mass relative to C in {B}, ``g`` the gravity
vector in {A}. ``tau`` is the torque the actuators must supply, ``tau = J^T f``. The passive leg
carries no moment about C; leg masses and friction are neglected.

The default numbers are ILLUSTRATIVE (the paper gives none): a 2.5 kg platform whose centre
of mass sits 0.24 m above C (the moving points), inertia of a 0.1 m-radius disc.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numba
import numpy as np
from numpy.typing import ArrayLike

from shoulder_opt import so3
from shoulder_opt._validation import as_vector, as_vector_or_batch, read_only, real_array
from shoulder_opt.errors import InputError

STANDARD_GRAVITY = 9.80665

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _world_inertia_times(R: np.ndarray, inertia_body: np.ndarray, v: np.ndarray, dst: np.ndarray) -> None:
    """``dst = R I_body R^T v`` (3,)."""
    b0 = R[0, 0] * v[0] + R[1, 0] * v[1] + R[2, 0] * v[2]
    b1 = R[0, 1] * v[0] + R[1, 1] * v[1] + R[2, 1] * v[2]
    b2 = R[0, 2] * v[0] + R[1, 2] * v[1] + R[2, 2] * v[2]
    c0 = inertia_body[0, 0] * b0 + inertia_body[0, 1] * b1 + inertia_body[0, 2] * b2
    c1 = inertia_body[1, 0] * b0 + inertia_body[1, 1] * b1 + inertia_body[1, 2] * b2
    c2 = inertia_body[2, 0] * b0 + inertia_body[2, 1] * b1 + inertia_body[2, 2] * b2
    for i in range(3):
        dst[i] = R[i, 0] * c0 + R[i, 1] * c1 + R[i, 2] * c2


@_jit
def torque_into(
    angles: np.ndarray,
    omega: np.ndarray,
    alpha: np.ndarray,
    inertia_body: np.ndarray,
    first_moment: np.ndarray,
    gravity: np.ndarray,
    out: np.ndarray,
) -> bool:
    """``tau = I alpha + omega x (I omega) - (R m c) x g`` with ``I = R I_body R^T`` for rows of
    angles, omega, alpha (N, 3) into ``out`` (N, 3) [N m]; False when an input is not finite."""
    R, h, i_al = np.empty((3, 3)), np.empty(3), np.empty(3)
    for n in range(angles.shape[0]):
        fin = True
        for j in range(3):
            fin = fin and math.isfinite(angles[n, j]) and math.isfinite(omega[n, j]) and math.isfinite(alpha[n, j])
        if not fin:
            return False
        so3.rotation_into(angles[n, 0], angles[n, 1], angles[n, 2], R)
        _world_inertia_times(R, inertia_body, omega[n], h)  # I_world v = R (I_body (R^T v))
        _world_inertia_times(R, inertia_body, alpha[n], i_al)
        w0, w1, w2 = omega[n, 0], omega[n, 1], omega[n, 2]
        m0, m1, m2 = first_moment[0], first_moment[1], first_moment[2]
        p0 = R[0, 0] * m0 + R[0, 1] * m1 + R[0, 2] * m2
        p1 = R[1, 0] * m0 + R[1, 1] * m1 + R[1, 2] * m2
        p2 = R[2, 0] * m0 + R[2, 1] * m1 + R[2, 2] * m2
        g0, g1, g2 = gravity[0], gravity[1], gravity[2]
        out[n, 0] = i_al[0] + (w1 * h[2] - w2 * h[1]) - (p1 * g2 - p2 * g1)
        out[n, 1] = i_al[1] + (w2 * h[0] - w0 * h[2]) - (p2 * g0 - p0 * g2)
        out[n, 2] = i_al[2] + (w0 * h[1] - w1 * h[0]) - (p0 * g1 - p1 * g0)
    return True


def _same_shapes(named: dict[str, tuple[np.ndarray, bool]]) -> None:
    """Raise unless the validated ``(rows, was_single)`` pairs came from arrays of one shape (a (3,)
    vector beside a (1, 3) batch included: the result's shape would follow the first argument)."""
    shapes = [(3,) if single else rows.shape for rows, single in named.values()]
    if len(set(shapes)) > 1:
        given = ", ".join(f"{name} {shape}" for name, shape in zip(named, shapes, strict=True))
        raise InputError(f"{', '.join(named)} must have the same shape ((3,) or (N, 3)), got {given}")


_ZEROS3 = np.zeros(3)


def _rows3(value: object, name: str, unit: str) -> tuple[np.ndarray, bool]:
    """``(value as (N, 3) float64 C-contiguous writable, was_single)``; finiteness is checked by the
    kernel. (Always that one array type: a read-only or strided input would make numba compile the
    kernel again, inside whichever control step first passed one.)"""
    arr = real_array(value, name, "(3,) or (N, 3)", unit)
    if arr.shape == (3,):
        return np.require(arr.reshape(1, 3), np.float64, ("C", "W")), True
    if arr.ndim == 2 and arr.shape[1] == 3:
        return np.require(arr, np.float64, ("C", "W")), False
    return as_vector_or_batch(value, 3, name, unit)  # raises


@dataclass(frozen=True)
class RigidBody:
    """Mass properties of one body.

    Attributes:
        mass: m [kg], >= 0.
        com: centre of mass relative to C in the platform frame {B}. Shape (3,) [m].
        inertia: inertia about the centre of mass in {B}, symmetric positive semi-definite
            satisfying the triangle inequalities. Shape (3, 3) [kg m^2].
    """

    mass: float = 2.5
    com: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.24]))
    inertia: np.ndarray = field(default_factory=lambda: np.diag([6.25e-3, 6.25e-3, 1.25e-2]))

    def __post_init__(self) -> None:
        if isinstance(self.mass, (bool, np.bool_, str)):
            raise InputError(f"RigidBody.mass must be a real number [kg], got {self.mass!r}")
        try:
            m = float(self.mass)
        except (TypeError, ValueError) as exc:
            raise InputError(f"RigidBody.mass must be a real number [kg], got {self.mass!r}") from exc
        if not np.isfinite(m) or m < 0:
            raise InputError(f"RigidBody.mass must be finite and >= 0 [kg], got {self.mass}")
        object.__setattr__(self, "mass", m)
        object.__setattr__(self, "com", read_only(as_vector(self.com, 3, "RigidBody.com", "m")))
        try:
            I = np.array(self.inertia, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InputError(f"RigidBody.inertia must be a (3, 3) matrix [kg m^2], got {self.inertia!r}") from exc
        if I.shape != (3, 3) or not np.all(np.isfinite(I)):
            raise InputError(f"RigidBody.inertia must be a finite (3, 3) matrix [kg m^2], got shape {I.shape}")
        scale = max(1.0, float(np.abs(I).max()))
        if not np.allclose(I, I.T, atol=1e-12 * scale):
            raise InputError("RigidBody.inertia must be symmetric")
        ev = np.linalg.eigvalsh(I)
        tol = 1e-12 * scale
        if ev[0] < -tol or ev[2] > ev[0] + ev[1] + tol:
            raise InputError(
                f"RigidBody.inertia must be positive semi-definite with principal moments obeying the triangle "
                f"inequality, got principal moments {ev.tolist()} kg m^2"
            )
        I = (I + I.T) / 2
        I.setflags(write=False)
        object.__setattr__(self, "inertia", I)

    @property
    def inertia_about_c(self) -> np.ndarray:
        """Inertia about C in {B}: ``I_com + m (|c|^2 E - c c^T)``. Shape (3, 3) [kg m^2]."""
        c = self.com
        return self.inertia + self.mass * (c @ c * np.eye(3) - np.outer(c, c))


@dataclass(frozen=True)
class PlatformDynamics:
    """Torque about C that a platform motion needs (Euler's equation about a fixed point).

    Attributes:
        platform: the moving part (default: illustrative :class:`RigidBody`).
        payload: optional extra body carried by the platform (default None).
        gravity: gravity vector in the base frame {A}. Shape (3,) [m/s^2] (default
            ``(0, 0, -9.80665)``: base plane horizontal, platform above it; pass e.g.
            ``(0, -9.80665, 0)`` for a wall-mounted shoulder, zeros to ignore gravity).
    """

    platform: RigidBody = RigidBody()
    payload: RigidBody | None = None
    gravity: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -STANDARD_GRAVITY]))

    def __post_init__(self) -> None:
        if not isinstance(self.platform, RigidBody):
            raise InputError(f"platform must be a RigidBody, got {type(self.platform).__name__}")
        if self.payload is not None and not isinstance(self.payload, RigidBody):
            raise InputError(f"payload must be a RigidBody or None, got {type(self.payload).__name__}")
        object.__setattr__(self, "gravity", read_only(as_vector(self.gravity, 3, "gravity", "m/s^2")))
        self.torque(_ZEROS3, _ZEROS3, _ZEROS3)  # compile / load the torque kernel now, not in a control step

    @cached_property
    def _kernel_constants(self) -> tuple[np.ndarray, np.ndarray]:
        """The constant arrays :meth:`torque` passes to its kernel (derived from the fields)."""
        return np.ascontiguousarray(self.inertia_body), np.ascontiguousarray(self.first_moment)

    # ------------------------------------------------------ mass properties
    @property
    def mass(self) -> float:
        """Total moving mass [kg]."""
        return self.platform.mass + (self.payload.mass if self.payload is not None else 0.0)

    @property
    def first_moment(self) -> np.ndarray:
        """``m c`` of the whole moving part in {B} (c relative to C). Shape (3,) [kg m]."""
        out = self.platform.mass * self.platform.com
        if self.payload is not None:
            out = out + self.payload.mass * self.payload.com
        return out

    @property
    def inertia_body(self) -> np.ndarray:
        """Inertia of the moving part about C in {B}. Shape (3, 3) [kg m^2]."""
        out = self.platform.inertia_about_c
        if self.payload is not None:
            out = out + self.payload.inertia_about_c
        return out

    def inertia_world(self, angles: ArrayLike) -> np.ndarray:
        """``R I_body R^T`` about C in {A}. angles (3,) or (N, 3) [rad] -> (3, 3) or (N, 3, 3) [kg m^2]."""
        a, single = as_vector_or_batch(angles, 3, "angles", "rad")
        R = so3.rotations_batch(a)
        I = R @ self.inertia_body @ np.swapaxes(R, 1, 2)
        return I[0] if single else I

    # -------------------------------------------------------------- torque
    def gravity_torque(self, angles: ArrayLike) -> np.ndarray:
        """Moment of gravity about C in {A}, ``(R m c) x g``. Shape (3,) or (N, 3) [N m]."""
        a, single = as_vector_or_batch(angles, 3, "angles", "rad")
        R = so3.rotations_batch(a)
        tg = np.cross(R @ self.first_moment, self.gravity)
        return tg[0] if single else tg

    def torque(self, angles: ArrayLike, omega: ArrayLike, alpha: ArrayLike) -> np.ndarray:
        """Actuator torque about C needed for the motion, ``I alpha + omega x I omega - tau_gravity``.

        Args:
            angles: ZYX angles. Shape (3,) or (N, 3) [rad].
            omega: angular velocity in {A}. Shape like angles [rad/s].
            alpha: angular acceleration ``d omega / dt`` in {A}. Shape like angles [rad/s^2].
        Returns:
            ``tau`` in {A} (``= J^T f``). Shape (3,) or (N, 3) [N m].
        """
        a, single = rows = _rows3(angles, "angles", "rad")
        w, _ = rows_w = _rows3(omega, "omega", "rad/s")
        al, _ = rows_al = _rows3(alpha, "alpha", "rad/s^2")
        _same_shapes({"angles": rows, "omega": rows_w, "alpha": rows_al})
        out = np.empty(a.shape)
        inertia_body, first_moment = self._kernel_constants
        if not torque_into(a, w, al, inertia_body, first_moment, self.gravity, out):
            as_vector_or_batch(angles, 3, "angles", "rad")
            as_vector_or_batch(omega, 3, "omega", "rad/s")
            as_vector_or_batch(alpha, 3, "alpha", "rad/s^2")
        return out[0] if single else out

    def torque_from_rates(
        self, angles: ArrayLike, angle_rates: ArrayLike, angle_accelerations: ArrayLike
    ) -> np.ndarray:
        """:meth:`torque` for ZYX angle rates: ``omega = E qdot``, ``alpha = E qddot + Edot qdot``.

        Args:
            angles, angle_rates, angle_accelerations: Shape (3,) or (N, 3) [rad, rad/s, rad/s^2].
        Returns:
            Shape (3,) or (N, 3) [N m].
        """
        omega, alpha = angular_motion_from_rates(angles, angle_rates, angle_accelerations)
        return self.torque(angles, omega, alpha)


def euler_rate_matrix_derivative(angles: ArrayLike, angle_rates: ArrayLike) -> np.ndarray:
    """``dE/dt`` of :func:`shoulder_opt.so3.euler_rate_matrix` along ``angle_rates``.

    Shapes (3,) or (N, 3) -> (3, 3) or (N, 3, 3) [1/s].
    """
    a, single = rows = as_vector_or_batch(angles, 3, "angles", "rad")
    r, _ = rows_r = as_vector_or_batch(angle_rates, 3, "angle_rates", "rad/s")
    _same_shapes({"angles": rows, "angle_rates": rows_r})
    _, ty, tz = a.T
    _, dty, dtz = r.T
    cy, sy, cz, sz = np.cos(ty), np.sin(ty), np.cos(tz), np.sin(tz)
    D = np.zeros((a.shape[0], 3, 3))
    D[:, 0, 0] = -sz * cy * dtz - cz * sy * dty
    D[:, 1, 0] = cz * cy * dtz - sz * sy * dty
    D[:, 2, 0] = -cy * dty
    D[:, 0, 1] = -cz * dtz
    D[:, 1, 1] = -sz * dtz
    return D[0] if single else D


def angular_motion_from_rates(
    angles: ArrayLike, angle_rates: ArrayLike, angle_accelerations: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """ZYX angle rates and accelerations -> ``(omega, alpha)`` in the base frame.

    ``omega = E qdot``, ``alpha = E qddot + Edot qdot``. Shapes (3,) or (N, 3) [rad/s, rad/s^2].
    """
    a, single = rows = as_vector_or_batch(angles, 3, "angles", "rad")
    qd, _ = rows_qd = as_vector_or_batch(angle_rates, 3, "angle_rates", "rad/s")
    qdd, _ = rows_qdd = as_vector_or_batch(angle_accelerations, 3, "angle_accelerations", "rad/s^2")
    _same_shapes({"angles": rows, "angle_rates": rows_qd, "angle_accelerations": rows_qdd})
    E = so3.euler_rate_matrix(a)
    Ed = euler_rate_matrix_derivative(a, qd)
    omega = np.einsum("nij,nj->ni", E, qd)
    alpha = np.einsum("nij,nj->ni", E, qdd) + np.einsum("nij,nj->ni", Ed, qd)
    if single:
        return omega[0], alpha[0]
    return omega, alpha
