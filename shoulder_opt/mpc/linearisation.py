"""The MPC linearisation: the nominal plan of one sample, one numba pass over the horizon.

Model (see :mod:`shoulder_opt.mpc.formulation`): ``R_{k+1} = exp(omega_k dt) R_k``, linearised
along the nominal plan ``Rbar_0 = R0``, ``Rbar_{k+1} = A_k Rbar_k`` with

    A_k = exp(wbar_k dt),  B_k = J_l(wbar_k dt) dt,
    phi_k = log(Rbar_k Rref_k^T)  (k = 1..N),  Minv_k = E(theta(Rbar_k))^{-1}  (k = 1..N),

and the leg lengths / Jacobians at every ``Rbar_k`` (k = 0..N). Every formula comes from
:mod:`shoulder_opt.so3` (Rodrigues and the left Jacobian, the logarithm, ZYX angles, ``E^-1``)
and :mod:`shoulder_opt.kinematics.legs` (lengths and J): this module only chains them.

The kernels are unchecked (C-contiguous float64 arrays built by :class:`~shoulder_opt.mpc.TrackingMPC`).
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from shoulder_opt import so3
from shoulder_opt.kinematics import legs

__all__ = ["Linearisation", "linearise", "plan_excess", "predicted_angles"]

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


class Linearisation(NamedTuple):
    """Nominal plan of one sample (k = 0..N unless noted).

    Attributes: ``A`` (N,3,3), ``B`` (N,3,3) [s] (dynamics), ``wbar`` (N,3) [rad/s],
    ``R`` (N+1,3,3), ``theta`` (N+1,3) [rad], ``lengths`` (N+1,4) [m], ``J`` (N+1,4,3) [m/rad],
    ``Minv`` (N,3,3) (``E^{-1}`` at k = 1..N), ``phi`` (N,3) [rad] (k = 1..N).
    """

    A: np.ndarray
    B: np.ndarray
    wbar: np.ndarray
    R: np.ndarray
    theta: np.ndarray
    lengths: np.ndarray
    J: np.ndarray
    Minv: np.ndarray
    phi: np.ndarray


@_jit
def linearise_kernel(
    R0: np.ndarray, wbar: np.ndarray, Rref: np.ndarray, dt: float, m: np.ndarray, a: np.ndarray
) -> tuple[np.ndarray, ...]:
    """``(A, B, R, theta, lengths, J, Minv, phi)`` for R0 (3, 3), wbar (N, 3) [rad/s],
    Rref (N+1, 3, 3), dt [s], moving points m (4, 3) and base points a (4, 3) [m]."""
    N = wbar.shape[0]
    A, B = np.empty((N, 3, 3)), np.empty((N, 3, 3))
    R = np.empty((N + 1, 3, 3))
    theta, lengths = np.empty((N + 1, 3)), np.empty((N + 1, 4))
    J = np.empty((N + 1, 4, 3))
    Minv = np.empty((N, 3, 3))
    phi = np.empty((N, 3))
    E = np.empty((3, 3))
    R[0] = R0
    for k in range(N):
        so3.exp_and_left_jacobian_into(wbar[k, 0] * dt, wbar[k, 1] * dt, wbar[k, 2] * dt, A[k], B[k])
        for i in range(3):
            for j in range(3):
                B[k, i, j] *= dt
                R[k + 1, i, j] = A[k, i, 0] * R[k, 0, j] + A[k, i, 1] * R[k, 1, j] + A[k, i, 2] * R[k, 2, j]
    for k in range(N + 1):
        Rk = R[k]
        legs.jacobian_into(Rk, m, a, lengths[k], J[k])
        theta[k, 0], theta[k, 1], theta[k, 2] = so3.angles_of(Rk)
        if k == 0:
            continue
        so3.euler_rate_inverse_into(theta[k, 1], theta[k, 2], Minv[k - 1])
        for i in range(3):  # E = R_k Rref_k^T
            for j in range(3):
                E[i, j] = Rk[i, 0] * Rref[k, j, 0] + Rk[i, 1] * Rref[k, j, 1] + Rk[i, 2] * Rref[k, j, 2]
        phi[k - 1, 0], phi[k - 1, 1], phi[k - 1, 2] = so3.log_of(E)
    return A, B, R, theta, lengths, J, Minv, phi


def linearise(
    R0: np.ndarray, wbar: np.ndarray, Rref: np.ndarray, dt: float, m: np.ndarray, a: np.ndarray
) -> Linearisation:
    """The :class:`Linearisation` along ``wbar`` (N, 3) [rad/s] from ``R0`` (3, 3) with the
    reference rotations ``Rref`` (N+1, 3, 3), sample time ``dt`` [s], the robot's moving / base
    points ``m``, ``a`` (4, 3) [m]. Unchecked (C-contiguous float64 input)."""
    A, B, R, theta, lengths, J, Minv, phi = linearise_kernel(R0, wbar, Rref, dt, m, a)
    return Linearisation(A, B, wbar, R, theta, lengths, J, Minv, phi)


@_jit
def predicted_angles(d: np.ndarray, Rbar: np.ndarray) -> np.ndarray:
    """ZYX angles of ``exp(d_k) Rbar_k`` (``d_0 = 0``), k = 0..N, for deviations d (N, 3) [rad]
    and nominal rotations Rbar (N+1, 3, 3). Shape (N+1, 3) [rad]."""
    N = d.shape[0]
    out = np.empty((N + 1, 3))
    Rk = np.empty((3, 3))
    out[0, 0], out[0, 1], out[0, 2] = so3.angles_of(Rbar[0])
    for k in range(N):
        so3.exp_left_into(d[k, 0], d[k, 1], d[k, 2], Rbar[k + 1], Rk)
        out[k + 1, 0], out[k + 1, 1], out[k + 1, 2] = so3.angles_of(Rk)
    return out


@_jit
def plan_excess(
    J: np.ndarray,
    lengths: np.ndarray,
    theta: np.ndarray,
    plan: np.ndarray,
    rate_lo: np.ndarray,
    rate_hi: np.ndarray,
    stroke_lo: float,
    stroke_hi: float,
    theta_max: float,
) -> np.ndarray:
    """Excess of a plan over the limits at the poses of its linearisation (``J`` (N+1, 4, 3) [m/rad],
    ``lengths`` (N+1, 4) [m], ``theta`` (N+1, 3) [rad] of :func:`linearise` along ``plan`` (N, 3)
    [rad/s]), largest over the legs / axes, per sample. Shape (3, N): row 0 the leg rates
    ``J_k plan_k`` against ``[rate_lo, rate_hi]`` (4,) [m/s] at k = 0..N-1, row 1 the lengths
    against ``[stroke_lo, stroke_hi]`` [m] and row 2 ``|theta|`` against ``theta_max`` [rad], both
    at k = 1..N; negative when within (``-inf`` for a leg without rate bounds)."""
    N = plan.shape[0]
    out = np.empty((3, N))
    for k in range(N):
        e = -np.inf
        for i in range(4):
            ld = J[k, i, 0] * plan[k, 0] + J[k, i, 1] * plan[k, 1] + J[k, i, 2] * plan[k, 2]
            e = max(e, ld - rate_hi[i], rate_lo[i] - ld)
        out[0, k] = e
        e = -np.inf
        for i in range(4):
            L = lengths[k + 1, i]
            e = max(e, L - stroke_hi, stroke_lo - L)
        out[1, k] = e
        e = -np.inf
        for j in range(3):
            e = max(e, abs(theta[k + 1, j]) - theta_max)
        out[2, k] = e
    return out
