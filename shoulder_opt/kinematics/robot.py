"""The Hydraulic Shoulder: inverse kinematics, Jacobians, minors and conditioning.

Model (paper eqs. 12-15 and NOTES.md): for the platform rotation ``R`` the moving point of leg i,
relative to the rotation centre C, is ``c_i = R @ m_i`` with ``m_i = bp_i + (0, 0, lp)``; the leg
vector is ``L_i = c_i - a_i``, its length ``l_i = |L_i|`` and its unit vector ``s_i = L_i / l_i``.
The Jacobian ``ldot = J @ omega`` (omega the platform angular velocity in the base frame) has rows
``(c_i x s_i)^T``; it equals ``J_l @ J_p`` of eqs. (34) and (40) with erratum 1 fixed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shoulder_opt._validation import as_vector_or_batch
from shoulder_opt.errors import InputError
from shoulder_opt.geometry import ShoulderGeometry
from shoulder_opt.kinematics import closed_form
from shoulder_opt import so3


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
        """``sigma_min / sigma_max`` in [0, 1]; 0 at a singularity."""
        return self.sigma_min / self.sigma_max


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product over the last axis (faster than np.cross on small arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _single_angles(angles) -> tuple[float, float, float] | None:
    """Fast path: ``(tx, ty, tz)`` floats for a finite float ndarray of shape (3,), else None."""
    if type(angles) is np.ndarray and angles.shape == (3,) and angles.dtype == np.float64:
        tx, ty, tz = angles.tolist()
        if math.isfinite(tx + ty + tz):
            return tx, ty, tz
    return None


def _zyx_entries(tx: float, ty: float, tz: float) -> tuple[float, ...]:
    """The nine entries of eq. (2), row major."""
    cx, sx, cy, sy, cz, sz = math.cos(tx), math.sin(tx), math.cos(ty), math.sin(ty), math.cos(tz), math.sin(tz)
    return (
        cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx,
        sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx,
        -sy, cy * sx, cy * cx,
    )


def _read_only(values) -> np.ndarray:
    arr = np.array(values, dtype=np.float64)
    arr.flags.writeable = False
    return arr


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
        self.base_points = _read_only(geometry.base_points)
        #: moving points ``m_i`` relative to the rotation centre in the platform frame (``c_i = R m_i``),
        #: read-only. Shape (4, 3) [m].
        self.moving_points = _read_only(geometry.moving_points)
        self._a = np.array(geometry.base_points)
        self._m = np.array(geometry.moving_points)
        self._k = geometry.k
        self._k_array = np.array(self._k, dtype=float)
        self._legs_py = tuple(zip(self._m.tolist(), self._a.tolist()))

    def _single_legs(self, r) -> tuple[list, list, list]:
        """Scalar fast path for one pose from the nine entries ``r`` of R: returns Python lists
        ``(lengths (4), unit vectors (4x3), moving points (4x3))``. Same formulas as :meth:`_legs`."""
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
        lengths, units, points = [], [], []
        for (m0, m1, m2), (a0, a1, a2) in self._legs_py:
            c0 = r00 * m0 + r01 * m1 + r02 * m2
            c1 = r10 * m0 + r11 * m1 + r12 * m2
            c2 = r20 * m0 + r21 * m1 + r22 * m2
            L0, L1, L2 = c0 - a0, c1 - a1, c2 - a2
            l = math.sqrt(L0 * L0 + L1 * L1 + L2 * L2)
            lengths.append(l)
            units.append((L0 / l, L1 / l, L2 / l))
            points.append((c0, c1, c2))
        return lengths, units, points

    @staticmethod
    def _single_jacobian(units, points) -> list:
        return [
            (c1 * s2 - c2 * s1, c2 * s0 - c0 * s2, c0 * s1 - c1 * s0)
            for (c0, c1, c2), (s0, s1, s2) in zip(points, units)
        ]

    def _single_state(self, r) -> LegState:
        lengths, units, points = self._single_legs(r)
        J = self._single_jacobian(units, points)
        return LegState(np.array(lengths), np.array(units), np.array(points), np.array(J))

    def __repr__(self) -> str:
        return f"HydraulicShoulder({self.geometry!r})"

    # ----------------------------------------------------------------- legs
    def legs_from_rotation(self, R) -> LegState:
        """Leg lengths, unit vectors, moving points and Jacobian for rotation(s) ``R``."""
        Rs, single = so3.as_rotations(R)
        if not np.all(np.isfinite(Rs)):
            raise InputError("rotation matrix must be finite")
        state = self._legs(Rs)
        if single:
            return LegState(*(x[0] for x in (state.lengths, state.unit_vectors, state.moving_points, state.J)))
        return state

    def legs(self, angles) -> LegState:
        """Leg lengths, unit vectors, moving points and Jacobian at ZYX ``angles`` [rad]."""
        fast = _single_angles(angles)
        if fast is not None:
            return self._single_state(_zyx_entries(*fast))
        a, single = as_vector_or_batch(angles, 3, "angles", "rad")
        if single:
            return self._single_state(_zyx_entries(*a[0].tolist()))
        return self._legs(so3.rotations_batch(a))

    def _legs(self, Rs: np.ndarray) -> LegState:
        c = Rs @ self._m.T  # (N, 3, 4)
        c = np.swapaxes(c, 1, 2)  # (N, 4, 3)
        L = c - self._a
        lengths = np.sqrt(np.einsum("nij,nij->ni", L, L))
        s = L / lengths[..., None]
        return LegState(lengths, s, c, _cross(c, s))

    # ------------------------------------------------------ inverse kinematics
    def inverse_kinematics(self, angles) -> np.ndarray:
        """Leg lengths at ZYX ``angles``.

        Args:
            angles: Shape (3,) or (N, 3) [rad].
        Returns:
            ``l``. Shape (4,) or (N, 4) [m].
        """
        fast = _single_angles(angles)
        if fast is not None:
            return np.array(self._single_legs(_zyx_entries(*fast))[0])
        a, single = as_vector_or_batch(angles, 3, "angles", "rad")
        if single:
            return np.array(self._single_legs(_zyx_entries(*a[0].tolist()))[0])
        return self._lengths(so3.rotations_batch(a))

    def inverse_kinematics_from_rotation(self, R) -> np.ndarray:
        """Leg lengths for rotation(s) ``R`` (3, 3) or (N, 3, 3). Shape (4,) or (N, 4) [m]."""
        Rs, single = so3.as_rotations(R)
        if not np.all(np.isfinite(Rs)):
            raise InputError("rotation matrix must be finite")
        l = self._lengths(Rs)
        return l[0] if single else l

    def _lengths(self, Rs: np.ndarray) -> np.ndarray:
        L = np.swapaxes(Rs @ self._m.T, 1, 2) - self._a
        return np.sqrt(np.einsum("nij,nij->ni", L, L))

    # ---------------------------------------------------------------- Jacobian
    def jacobian(self, angles) -> np.ndarray:
        """4x3 Jacobian ``ldot = J @ omega``, omega in the base frame [rad/s].

        Args:
            angles: Shape (3,) or (N, 3) [rad].
        Returns:
            Shape (4, 3) or (N, 4, 3) [m/rad].
        """
        fast = _single_angles(angles)
        if fast is not None:
            _, units, points = self._single_legs(_zyx_entries(*fast))
            return np.array(self._single_jacobian(units, points))
        return self.legs(angles).J

    def jacobian_from_rotation(self, R) -> np.ndarray:
        """4x3 Jacobian for rotation(s) ``R``. Shape (4, 3) or (N, 4, 3) [m/rad]."""
        return self.legs_from_rotation(R).J

    def actuated_legs_jacobian(self, angles) -> np.ndarray:
        """``J_l`` of eq. (34), erratum 1 fixed: ``ldot = J_l @ (pdot, omega)``.

        Row i is ``(s_i^T, (R bp_i x s_i)^T)``. Shape (4, 6) or (N, 4, 6).
        """
        a, single = as_vector_or_batch(angles, 3, "angles", "rad")
        Rs = so3.rotations_batch(a)
        st = self._legs(Rs)
        r_bp = np.swapaxes(Rs @ np.asarray(self.geometry.platform_points).T, 1, 2)
        Jl = np.concatenate((st.unit_vectors, _cross(r_bp, st.unit_vectors)), axis=-1)
        return Jl[0] if single else Jl

    def passive_leg_jacobian(self, angles) -> np.ndarray:
        """``J_p`` of eq. (40): ``(pdot, omega) = J_p @ omega`` with ``pdot = omega x p``.

        Shape (6, 3) or (N, 6, 3); the top block is ``-[p]x`` with ``p = R (0, 0, lp)`` (eq. 8).
        """
        a, single = as_vector_or_batch(angles, 3, "angles", "rad")
        Rs = so3.rotations_batch(a)
        p = Rs[:, :, 2] * self.geometry.lp
        Jp = np.concatenate((-so3.hat(p), np.broadcast_to(np.eye(3), (len(a), 3, 3))), axis=1)
        return Jp[0] if single else Jp

    # ------------------------------------------------- singularity measures
    def minor_determinants(self, angles) -> np.ndarray:
        """``DM_i = det(J with row i removed)``: Jacobian determinant of the three-leg mechanism
        without leg i (paper section 5).

        Args:
            angles: Shape (3,) or (N, 3) [rad].
        Returns:
            Shape (4,) or (N, 4) [m^3/rad^3].
        """
        J = self.jacobian(angles)
        return _minor_determinants(J)

    def null_vector(self, angles) -> np.ndarray:
        """Unit vector ``n`` spanning the null space of ``J^T`` (internal forces: ``J^T n = 0``).

        Computed in closed form from the signed minors, ``n ~ (DM1, -DM2, DM3, -DM4)``, so
        ``n_i = 0`` exactly where the three-leg mechanism without leg i is singular. Sign fixed
        so that ``sum(n) > 0`` (at the home pose every component is positive: all legs pushing).

        Returns:
            Shape (4,) or (N, 4) [1].
        """
        return null_vector_from_jacobian(self.jacobian(angles))

    def conditioning(self, angles) -> Conditioning:
        """Singular values, ``det(J^T J)`` and condition number of J at ``angles``."""
        J = self.jacobian(angles)
        return conditioning_from_jacobian(J)

    # ------------------------------------------------------------ workspace
    def in_workspace(self, angles, tol: float = 1e-12) -> np.ndarray | bool:
        """True where every ``|theta| <= workspace_limit + tol``. Shape () or (N,)."""
        a, single = as_vector_or_batch(angles, 3, "angles", "rad")
        ok = np.all(np.abs(a) <= self.geometry.workspace_limit + tol, axis=-1)
        return bool(ok[0]) if single else ok

    def within_stroke(self, lengths, tol: float = 1e-12) -> np.ndarray | bool:
        """True where every leg length lies in ``[stroke_min, stroke_max]`` (+- tol). Shape () or (N,)."""
        l, single = as_vector_or_batch(lengths, 4, "lengths", "m")
        g = self.geometry
        ok = np.all((l >= g.stroke_min - tol) & (l <= g.stroke_max + tol), axis=-1)
        return bool(ok[0]) if single else ok

    def warm_up(self) -> bool:
        """Load the optional compiled (numba) kernels of :meth:`forward_kinematics` and
        :meth:`forward_kinematics_lsq` now, so that no control-loop call pays for them: the first
        time ever they compile (seconds), later they load from the on-disk cache. Returns True if
        the compiled closed form is in use (False: numba is missing or ``SHOULDER_OPT_NO_JIT`` is
        set; the pure-Python paths give the same answers)."""
        from shoulder_opt.estimation import _fast  # estimation builds on kinematics: bound on use

        _fast.compiled_kernels()
        return closed_form.compiled_kernels() is not None

    # forward kinematics lives in closed_form.py; bound here for a single entry point
    def forward_kinematics(self, lengths, tol: float = 1e-6):
        """Closed-form forward kinematics (section 3.2 with erratum 3). See
        :func:`shoulder_opt.kinematics.closed_form.forward_kinematics`."""
        return closed_form.forward_kinematics(self, lengths, tol=tol)

    def forward_kinematics_batch(self, lengths, tol: float = 1e-6, on_failure: str = "raise"):
        """Vectorised closed-form forward kinematics over (N, 4) lengths. See
        :func:`shoulder_opt.kinematics.closed_form.forward_kinematics_batch`."""
        return closed_form.forward_kinematics_batch(self, lengths, tol=tol, on_failure=on_failure)

    def forward_kinematics_lsq(self, lengths, guess=None, weights=None, sigma=None, xtol: float = 1e-12, max_iter: int = 50):
        """Least-squares forward kinematics on all four lengths (Levenberg-Marquardt on the
        rotation); (N, 4) lengths give the vectorised batch form. See
        :func:`shoulder_opt.estimation.lsq.forward_kinematics_lsq`."""
        global _lsq
        if _lsq is None:  # estimation builds on kinematics: bound on first use, not at import
            from shoulder_opt.estimation.lsq import forward_kinematics_lsq as _lsq
        return _lsq(self, lengths, guess=guess, weights=weights, sigma=sigma, xtol=xtol, max_iter=max_iter)


_lsq = None  # shoulder_opt.estimation.lsq.forward_kinematics_lsq, bound on first use


def _minor_determinants(J: np.ndarray) -> np.ndarray:
    """Signed-free minors ``det(J without row i)`` for J (4, 3) or (N, 4, 3)."""
    rows = ((1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2))
    return np.stack([np.linalg.det(J[..., r, :]) for r in rows], axis=-1)


def null_vector_from_jacobian(J: np.ndarray) -> np.ndarray:
    """Unit null vector of ``J^T`` from the signed minors, sign with ``sum(n) > 0``.

    Args:
        J: Shape (4, 3) or (N, 4, 3).
    Returns:
        Shape (4,) or (N, 4).
    """
    DM = _minor_determinants(J)
    n = DM * np.array([1.0, -1.0, 1.0, -1.0])
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = n / norm
    sign = np.where(np.sum(n, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    return n * sign


def conditioning_from_jacobian(J: np.ndarray) -> Conditioning:
    """Conditioning measures of J (4, 3) or (N, 4, 3)."""
    sv = np.linalg.svd(J, compute_uv=False)
    smax, smin = sv[..., 0], sv[..., -1]
    with np.errstate(divide="ignore"):
        cond = np.where(smin > 0, smax / np.where(smin > 0, smin, 1.0), np.inf)
    return Conditioning(smin, smax, np.prod(sv**2, axis=-1), cond)
