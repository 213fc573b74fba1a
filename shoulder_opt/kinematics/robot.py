"""The Hydraulic Shoulder: inverse kinematics, Jacobians, minors and conditioning.

Model (paper eqs. 12-15 and NOTES.md): for the platform rotation ``R`` the moving point of leg i,
relative to the rotation centre C, is ``c_i = R @ m_i`` with ``m_i = bp_i + (0, 0, lp)``; the leg
vector is ``L_i = c_i - a_i``, its length ``l_i = |L_i|`` and its unit vector ``s_i = L_i / l_i``.
The Jacobian ``ldot = J @ omega`` (omega the platform angular velocity in the base frame) has rows
``(c_i x s_i)^T``; it equals ``J_l @ J_p`` of eqs. (34) and (40) with erratum 1 fixed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from shoulder_opt import so3
from shoulder_opt._validation import as_finite_scalar, as_vector_or_batch, read_only, real_array
from shoulder_opt.errors import InputError
from shoulder_opt.geometry import ShoulderGeometry
from shoulder_opt.kinematics import closed_form, least_squares, legs
from shoulder_opt.kinematics.closed_form import (
    BatchForwardKinematicsResult,
    ForwardKinematicsResult,
)
from shoulder_opt.kinematics.least_squares import (
    BatchLeastSquaresResult,
    LeastSquaresResult,
)


@dataclass(frozen=True)
class LegState:
    """Everything about the four legs at one or N poses (leading axis N for batches).

    Attributes:
        lengths: ``l_i``. Shape (4,) or (N, 4) [m].
        unit_vectors: ``s_i``. Shape (4, 3) or (N, 4, 3).
        moving_points: ``c_i``, relative to C in {A}. Shape (4, 3) or (N, 4, 3) [m].
        J: Jacobian ``ldot = J omega``. Shape (4, 3) or (N, 4, 3) [m/rad].
    """

    lengths: np.ndarray
    unit_vectors: np.ndarray
    moving_points: np.ndarray
    J: np.ndarray


@dataclass(frozen=True)
class Conditioning:
    """Conditioning of the 4x3 Jacobian at one or N poses.

    Attributes:
        sigma_min, sigma_max: extreme singular values of J [m/rad]. Shape () or (N,).
        det_JtJ: ``det(J^T J)`` (eq. 41) [m^6/rad^6]. Shape () or (N,).
        condition_number: ``sigma_max / sigma_min`` [1] (inf at a singularity). Shape () or (N,).
    """

    sigma_min: np.ndarray
    sigma_max: np.ndarray
    det_JtJ: np.ndarray
    condition_number: np.ndarray

    @property
    def inverse_condition_number(self) -> np.ndarray:
        """``sigma_min / sigma_max`` in [0, 1]; 0 at a singularity (and for J = 0)."""
        smin, smax = np.asarray(self.sigma_min), np.asarray(self.sigma_max)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(smax > 0, smin / np.where(smax > 0, smax, 1.0), 0.0)[()]  # a scalar for one J


def _tolerance(tol: object, unit: str) -> float:
    """A finite ``tol >= 0`` [unit] as a float; InputError otherwise (NaN made every test False)."""
    value = as_finite_scalar(tol, "tol", unit)
    if value < 0:
        raise InputError(f"tol must be >= 0 [{unit}], got {value}")
    return value


def _angles(angles: object) -> tuple[np.ndarray, bool]:
    """``(angles (N, 3) float64 C-contiguous, was_single)``; finiteness is checked by the kernels
    (:func:`_raise_angles` gives the message)."""
    a = real_array(angles, "angles", "(3,) or (N, 3)", "rad")
    if a.shape == (3,):
        return a.reshape(1, 3), True
    if a.ndim == 2 and a.shape[1] == 3:
        return a, False
    _raise_angles(angles)
    raise InputError(f"angles must have shape (3,) or (N, 3) [rad], got {angles!r}")  # not reached


def _raise_angles(angles: object) -> None:
    """Raise the :class:`InputError` of :func:`as_vector_or_batch` for bad angles."""
    as_vector_or_batch(angles, 3, "angles", "rad")


class HydraulicShoulder:
    """Kinematic model of the Hydraulic Shoulder (Sadjadian & Taghirad).

    Every pose argument is ZYX angles ``(theta_x, theta_y, theta_z)`` [rad], shape (3,) or (N, 3);
    batch inputs give batch outputs with a leading axis N. Methods with a ``_from_rotation``
    suffix take rotation matrices (3, 3) or (N, 3, 3) instead.

    Args:
        geometry: dimensions, stroke and workspace (defaults of NOTES.md).
    """

    def __init__(self, geometry: ShoulderGeometry | None = None) -> None:
        if geometry is None:
            geometry = ShoulderGeometry()
        if not isinstance(geometry, ShoulderGeometry):
            raise InputError(f"geometry must be a ShoulderGeometry, got {type(geometry).__name__}")
        self.geometry = geometry
        #: base points ``a_i`` in {A}, read-only. Shape (4, 3) [m].
        self.base_points = read_only(geometry.base_points)
        #: moving points ``m_i`` relative to the rotation centre in the platform frame (``c_i = R m_i``),
        #: read-only. Shape (4, 3) [m].
        self.moving_points = read_only(geometry.moving_points)
        #: ``(k1, ..., k5)`` of eq. (17), the constants of the closed-form forward kinematics,
        #: read-only. Shape (5,) [m^2].
        self.closed_form_constants = read_only(geometry.k)
        self._built = True

    def __setattr__(self, name: str, value: object) -> None:
        # immutable once built: a new geometry assigned afterwards left the kernels' points behind
        # (IK on the old points, within_stroke and repr on the new geometry)
        if getattr(self, "_built", False):
            raise InputError(
                f"HydraulicShoulder is immutable (cannot set {name!r}): build HydraulicShoulder(geometry) anew"
            )
        object.__setattr__(self, name, value)

    def __repr__(self) -> str:
        return f"HydraulicShoulder({self.geometry!r})"

    def __reduce__(self) -> tuple[type[HydraulicShoulder], tuple[ShoulderGeometry]]:
        """Copies and pickles are rebuilt from the geometry, so their arrays are read-only again (a
        pickled numpy array comes back writable, which numba compiles as another type: the first
        call of a copy would load or compile kernels)."""
        return HydraulicShoulder, (self.geometry,)

    # ----------------------------------------------------------------- legs
    def legs_from_rotation(self, R: object) -> LegState:
        """Leg lengths, unit vectors, moving points and Jacobian for rotation(s) ``R`` (3, 3) or (N, 3, 3)."""
        Rs, single = so3.as_rotations(R)
        state = LegState(*legs.legs_batch(Rs, self.moving_points, self.base_points))
        return _first(state) if single else state

    def legs(self, angles: object) -> LegState:
        """Leg lengths, unit vectors, moving points and Jacobian at ZYX ``angles`` (3,) or (N, 3) [rad]."""
        a, single = _angles(angles)
        n = len(a)
        state = LegState(np.empty((n, 4)), np.empty((n, 4, 3)), np.empty((n, 4, 3)), np.empty((n, 4, 3)))
        if not legs.legs_at_angles_into(
            a, self.moving_points, self.base_points, state.lengths, state.unit_vectors, state.moving_points, state.J
        ):
            _raise_angles(angles)
        return _first(state) if single else state

    # ------------------------------------------------------ inverse kinematics
    def inverse_kinematics(self, angles: object) -> np.ndarray:
        """Leg lengths at ZYX ``angles``.

        Args:
            angles: Shape (3,) or (N, 3) [rad].
        Returns:
            ``l``. Shape (4,) or (N, 4) [m].
        """
        a, single = _angles(angles)
        out = np.empty((len(a), 4))
        if not legs.lengths_at_angles_into(a, self.moving_points, self.base_points, out):
            _raise_angles(angles)
        return out[0] if single else out

    def inverse_kinematics_from_rotation(self, R: object) -> np.ndarray:
        """Leg lengths for rotation(s) ``R`` (3, 3) or (N, 3, 3) (checked to be rotations within
        :data:`shoulder_opt.so3.ROTATION_TOL`). Shape (4,) or (N, 4) [m]."""
        Rs, single = so3.as_rotations(R)
        out = legs.lengths_batch(Rs, self.moving_points, self.base_points)
        return out[0] if single else out

    # ---------------------------------------------------------------- Jacobian
    def jacobian(self, angles: object) -> np.ndarray:
        """4x3 Jacobian ``ldot = J @ omega``, omega in the base frame [rad/s].

        Args:
            angles: Shape (3,) or (N, 3) [rad].
        Returns:
            Shape (4, 3) or (N, 4, 3) [m/rad].
        """
        a, single = _angles(angles)
        J = np.empty((len(a), 4, 3))
        if not legs.jacobian_at_angles_batch_into(a, self.moving_points, self.base_points, J):
            _raise_angles(angles)
        return J[0] if single else J

    def jacobian_from_rotation(self, R: object) -> np.ndarray:
        """4x3 Jacobian for rotation(s) ``R``. Shape (4, 3) or (N, 4, 3) [m/rad]."""
        Rs, single = so3.as_rotations(R)
        J = legs.jacobian_batch(Rs, self.moving_points, self.base_points)[1]
        return J[0] if single else J

    def actuated_legs_jacobian(self, angles: object) -> np.ndarray:
        """``J_l`` of eq. (34), erratum 1 fixed: ``ldot = J_l @ (pdot, omega)``.

        Row i is ``(s_i^T, (R bp_i x s_i)^T)``. Shape (4, 6) or (N, 4, 6).
        """
        a, single = _angles(angles)
        st = self.legs(a)
        r_bp = np.swapaxes(so3.rotations_batch(a) @ np.asarray(self.geometry.platform_points).T, 1, 2)
        Jl = np.concatenate((st.unit_vectors, np.cross(r_bp, st.unit_vectors)), axis=-1)
        return Jl[0] if single else Jl

    def passive_leg_jacobian(self, angles: object) -> np.ndarray:
        """``J_p`` of eq. (40): ``(pdot, omega) = J_p @ omega`` with ``pdot = omega x p``.

        Shape (6, 3) or (N, 6, 3); the top block is ``-[p]x`` with ``p = R (0, 0, lp)`` (eq. 8).
        """
        a, single = as_vector_or_batch(angles, 3, "angles", "rad")
        Rs = so3.rotations_batch(np.ascontiguousarray(a))
        p = Rs[:, :, 2] * self.geometry.lp
        Jp = np.concatenate((-so3.hat(p), np.broadcast_to(np.eye(3), (len(a), 3, 3))), axis=1)
        return Jp[0] if single else Jp

    # ------------------------------------------------- singularity measures
    def minor_determinants(self, angles: object) -> np.ndarray:
        """``DM_i = det(J with row i removed)``: Jacobian determinant of the three-leg mechanism
        without leg i (paper section 5).

        Args:
            angles: Shape (3,) or (N, 3) [rad].
        Returns:
            Shape (4,) or (N, 4) [m^3/rad^3].
        """
        J = self.jacobian(angles)
        DM = legs.minors_null_batch(J.reshape(-1, 4, 3))[0]
        return DM[0] if J.ndim == 2 else DM

    def null_vector(self, angles: object) -> np.ndarray:
        """Unit vector ``n`` spanning the null space of ``J^T`` (internal forces: ``J^T n = 0``).

        Computed in closed form from the signed minors, ``n ~ (DM1, -DM2, DM3, -DM4)``, so
        ``n_i = 0`` exactly where the three-leg mechanism without leg i is singular. Sign fixed
        so that ``sum(n) > 0`` (at the home pose every component is positive: all legs pushing).

        Returns:
            Shape (4,) or (N, 4) [1].
        Raises:
            InputError: bad angles, or a pose where J has rank below 3 (all four minors 0; no
                unique null vector), see :func:`null_vector_from_jacobian`.
        """
        return null_vector_from_jacobian(self.jacobian(angles))

    def conditioning(self, angles: object) -> Conditioning:
        """Singular values, ``det(J^T J)`` and condition number of J at ``angles``."""
        return conditioning_from_jacobian(self.jacobian(angles))

    # ------------------------------------------------------------ workspace
    def in_workspace(self, angles: ArrayLike, tol: float = 1e-12) -> np.ndarray | bool:
        """True where every ``|theta| <= workspace_limit + tol``. Shape () or (N,)."""
        a, single = as_vector_or_batch(angles, 3, "angles", "rad")
        tol = _tolerance(tol, "rad")
        ok = np.all(np.abs(a) <= self.geometry.workspace_limit + tol, axis=-1)
        return bool(ok[0]) if single else ok

    def within_stroke(self, lengths: ArrayLike, tol: float = 1e-12) -> np.ndarray | bool:
        """True where every leg length lies in ``[stroke_min, stroke_max]`` (+- tol). Shape () or (N,)."""
        l, single = as_vector_or_batch(lengths, 4, "lengths", "m")
        tol = _tolerance(tol, "m")
        g = self.geometry
        ok = np.all((l >= g.stroke_min - tol) & (l <= g.stroke_max + tol), axis=-1)
        return bool(ok[0]) if single else ok

    def warm_up(self) -> bool:
        """Compile (the first time ever, seconds) or load from the on-disk cache every kernel that
        the per-sample calls use, so that no control-loop call pays for it. Returns True."""
        home = np.zeros(3)
        l = self.inverse_kinematics(home)
        self.legs(home)
        self.legs_from_rotation(np.eye(3))
        self.inverse_kinematics_from_rotation(np.eye(3))
        self.jacobian_from_rotation(np.eye(3))
        self.null_vector(home)
        self.forward_kinematics(l)
        self.forward_kinematics_batch(l[None])
        self.forward_kinematics_lsq(l, sigma=1e-4)
        self.forward_kinematics_lsq(l, guess=home)
        self.forward_kinematics_lsq(l[None], sigma=1e-4)
        return True

    def forward_kinematics(
        self, lengths: object, tol: float = 1e-6
    ) -> ForwardKinematicsResult | BatchForwardKinematicsResult:
        """Closed-form forward kinematics (section 3.2 with erratum 3); lengths (4,) [m] give a
        :class:`ForwardKinematicsResult`, (N, 4) the batch result. See
        :func:`shoulder_opt.kinematics.closed_form.forward_kinematics`."""
        return closed_form.forward_kinematics(self, lengths, tol=tol)

    def forward_kinematics_batch(
        self, lengths: object, tol: float = 1e-6, on_failure: str = "raise"
    ) -> BatchForwardKinematicsResult:
        """Closed-form forward kinematics over (N, 4) lengths. See
        :func:`shoulder_opt.kinematics.closed_form.forward_kinematics_batch`."""
        return closed_form.forward_kinematics_batch(self, lengths, tol=tol, on_failure=on_failure)

    def forward_kinematics_lsq(
        self,
        lengths: object,
        guess: object = None,
        weights: object = None,
        sigma: float | None = None,
        xtol: float = 1e-12,
        max_iter: int = 50,
    ) -> LeastSquaresResult | BatchLeastSquaresResult:
        """Least-squares forward kinematics on all four lengths (Newton on the rotation); lengths
        (4,) [m] give a :class:`LeastSquaresResult`, (N, 4) the batch result. See
        :func:`shoulder_opt.kinematics.least_squares.forward_kinematics_lsq`."""
        return least_squares.forward_kinematics_lsq(
            self, lengths, guess=guess, weights=weights, sigma=sigma, xtol=xtol, max_iter=max_iter
        )


def _first(state: LegState) -> LegState:
    return LegState(state.lengths[0], state.unit_vectors[0], state.moving_points[0], state.J[0])


def _jacobians(J: object) -> tuple[np.ndarray, bool]:
    arr = real_array(J, "J", "(4, 3) or (N, 4, 3)", "m/rad")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"J must be finite [m/rad], got a non-finite entry in shape {arr.shape}")
    if arr.shape == (4, 3):
        return arr[None], True
    if arr.ndim == 3 and arr.shape[1:] == (4, 3):
        return arr, False
    raise InputError(f"J must have shape (4, 3) or (N, 4, 3) [m/rad], got shape {arr.shape}")


def _sample(single: bool, k: int, n: int) -> str:
    return "" if single else f" (sample {k} of {n})"


def minor_determinants_from_jacobian(J: object) -> np.ndarray:
    """``DM_i = det(J without row i)``. J (4, 3) or (N, 4, 3) [m/rad] -> (4,) or (N, 4) [m^3/rad^3].

    Any finite J (its minors are computed on J scaled by a power of two, so they do not overflow
    on the way); minors below ~1e-308 underflow to 0.

    Raises:
        InputError: non-finite J, or a J so large that a minor exceeds float64 (``|J| ~ 5e102``).
    """
    Js, single = _jacobians(J)
    DM = legs.minors_null_scaled_batch(Js)[0]
    if not np.isfinite(DM).all():
        k = int(np.flatnonzero(~np.isfinite(DM).all(axis=1))[0])
        raise InputError(
            f"J too large{_sample(single, k, len(Js))}: its minor determinants exceed float64 [m^3/rad^3] "
            f"(largest |J| entry {np.abs(Js[k]).max():.3g} m/rad)"
        )
    return DM[0] if single else DM


def null_vector_from_jacobian(J: object) -> np.ndarray:
    """Unit null vector of ``J^T`` from the signed minors, sign with ``sum(n) > 0``.

    Scale-free: any finite J of rank 3 (each sample is scaled by a power of two first, so the
    minors neither overflow nor underflow).

    Args:
        J: Shape (4, 3) or (N, 4, 3) [m/rad].
    Returns:
        Shape (4,) or (N, 4) [1].
    Raises:
        InputError: non-finite J, or a J of rank below 3 (all four minors 0: the null space of
            ``J^T`` is not a line, no null vector is unique).
    """
    Js, single = _jacobians(J)
    n = legs.minors_null_scaled_batch(Js)[1]
    bad = np.isnan(n[:, 0])
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"J has rank below 3{_sample(single, k, len(Js))} (all four 3x3 minors are 0): the null space of "
            "J^T is not a line, so it has no unique unit null vector"
        )
    return n[0] if single else n


def conditioning_from_jacobian(J: object) -> Conditioning:
    """Conditioning measures of J (4, 3) or (N, 4, 3) [m/rad]; shapes () or (N,).

    Any finite J; ``det(J^T J)`` below ~1e-308 underflows to 0.

    Raises:
        InputError: non-finite J, or a J so large that ``sigma_max`` or ``det(J^T J)`` exceeds
            float64 (``det`` from ``|J| ~ 1e51`` on).
    """
    Js, single = _jacobians(J)
    sv = np.linalg.svd(Js[0] if single else Js, compute_uv=False)
    smax, smin = sv[..., 0], sv[..., -1]
    with np.errstate(divide="ignore", over="ignore"):
        cond = np.where(smin > 0, smax / np.where(smin > 0, smin, 1.0), np.inf)
        det = (sv[..., 0] * sv[..., 1] * sv[..., 2]) ** 2  # not prod(sv**2): each square may overflow alone
    fine = np.isfinite(smax) & np.isfinite(det)
    if not fine.all():
        k = int(np.flatnonzero(np.atleast_1d(~fine))[0])
        raise InputError(
            f"J too large{_sample(single, k, len(Js))}: det(J^T J) or its largest singular value exceeds float64 "
            f"(largest |J| entry {np.abs(Js[k]).max():.3g} m/rad)"
        )
    return Conditioning(smin, smax, det, cond)
