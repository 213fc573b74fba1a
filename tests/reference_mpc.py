"""Slow, readable reference for the MPC linearisation (an oracle for the tests, not a copy of the kernel).

Written from the model of ``shoulder_opt.mpc.formulation`` with scipy's ``Rotation`` and finite
differences only: the nominal rollout ``Rbar_{k+1} = exp(wbar_k dt) Rbar_k``, the tracking error
``phi_k = log(Rbar_k Rref_k^T)``, the ZYX angles (scipy's ``as_euler("ZYX")``), the leg lengths of
eq. (12) (``helpers.reference_lengths_R``) and every derivative (``B_k``, ``J``, ``E^{-1}``) by
central differences of those nonlinear maps under left (base-frame) perturbations.
"""

from __future__ import annotations

import numpy as np
from helpers import fd_jacobian, reference_lengths_R
from scipy.spatial.transform import Rotation

H = 1e-6  # central-difference step [rad]


def rot(w) -> np.ndarray:
    return Rotation.from_rotvec(np.asarray(w, dtype=float)).as_matrix()


def log(R) -> np.ndarray:
    return Rotation.from_matrix(R).as_rotvec()


def zyx_angles(R) -> np.ndarray:
    """``(theta_x, theta_y, theta_z)`` with ``R = Rz Ry Rx``."""
    return Rotation.from_matrix(R).as_euler("ZYX")[::-1]


def rollout(R0, omegas, dt: float) -> np.ndarray:
    """``R_0 = R0``, ``R_{k+1} = exp(omega_k dt) R_k``. Shape (N+1, 3, 3)."""
    R = [np.asarray(R0, dtype=float)]
    for w in omegas:
        R.append(rot(np.asarray(w) * dt) @ R[-1])
    return np.array(R)


def left_jacobian_fd(w) -> np.ndarray:
    """``J_l(w)`` with ``exp(w + d) ~ exp(J_l d) exp(w)``, column by column: ``log(exp(w + h e_i) exp(w)^T) / h``."""
    Jl = np.zeros((3, 3))
    for i in range(3):
        e = np.zeros(3)
        e[i] = H
        Jl[:, i] = (log(rot(w + e) @ rot(w).T) - log(rot(w - e) @ rot(w).T)) / (2 * H)
    return Jl


def euler_rate_inverse_fd(R) -> np.ndarray:
    """``E^{-1}``: angle change per base-frame rotation ``d`` (``R <- exp(d) R``), by central differences."""
    M = np.zeros((3, 3))
    for i in range(3):
        e = np.zeros(3)
        e[i] = H
        M[:, i] = (zyx_angles(rot(e) @ R) - zyx_angles(rot(-e) @ R)) / (2 * H)
    return M


def linearisation(R0, wbar, Rref, dt: float) -> dict[str, np.ndarray]:
    """Every array of the kernel's ``Linearisation`` (same names and shapes), computed the slow way."""
    R = rollout(R0, wbar, dt)
    N = len(wbar)
    return {
        "A": np.array([rot(w * dt) for w in wbar]),
        "B": np.array([left_jacobian_fd(w * dt) * dt for w in wbar]),
        "R": R,
        "theta": np.array([zyx_angles(Rk) for Rk in R]),
        "lengths": np.array([reference_lengths_R(Rk) for Rk in R]),
        "J": np.array([fd_jacobian(Rk) for Rk in R]),
        "Minv": np.array([euler_rate_inverse_fd(R[k]) for k in range(1, N + 1)]),
        "phi": np.array([log(R[k] @ Rref[k].T) for k in range(1, N + 1)]),
    }


def prediction_jacobian_fd(R0, wbar, dt: float) -> np.ndarray:
    """``d d_k / d omega_j`` of the nonlinear prediction ``d_k(omega) = log(R_k(omega) Rbar_k^T)``
    at ``omega = wbar`` (k = 1..N, j = 0..N-1), by central differences. Shape (3N, 3N) [s]."""
    N = len(wbar)
    Rbar = rollout(R0, wbar, dt)
    G = np.zeros((3 * N, 3 * N))
    for j in range(N):
        for c in range(3):
            cols = []
            for sgn in (1.0, -1.0):
                w = np.array(wbar, dtype=float)
                w[j, c] += sgn * H
                R = rollout(R0, w, dt)
                cols.append(np.concatenate([log(R[k] @ Rbar[k].T) for k in range(1, N + 1)]))
            G[:, 3 * j + c] = (cols[0] - cols[1]) / (2 * H)
    return G
