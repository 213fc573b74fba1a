"""Slow, readable least-squares oracles (no package code): scipy's ``least_squares`` on the
vector-loop lengths of ``reference_kinematics.py`` and finite-difference derivatives of the cost."""

from __future__ import annotations

import numpy as np
from reference_kinematics import ik_lengths_R
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation


def lsq_fit(lengths, start_R, weights=None) -> np.ndarray:
    """Rotation (3, 3) minimising ``sum w (l(R) - lengths)^2``, R = exp(v) start_R, from v = 0."""
    sw = np.sqrt(np.ones(4) if weights is None else weights)
    sol = least_squares(
        lambda v: sw * (ik_lengths_R(Rotation.from_rotvec(v).as_matrix() @ start_R) - lengths),
        np.zeros(3),
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
    )
    return Rotation.from_rotvec(sol.x).as_matrix() @ start_R


def cost(R, lengths, weights=None) -> float:
    r = ik_lengths_R(R) - lengths
    return float(np.sum((np.ones(4) if weights is None else weights) * r * r))


def cost_hessian(R, lengths, weights=None, h: float = 1e-5) -> np.ndarray:
    """Hessian (3, 3) of ``d -> cost(expm([d]x) R)`` at d = 0 by central differences [m^2/rad^2]."""

    def f(d):
        return cost(Rotation.from_rotvec(d).as_matrix() @ R, lengths, weights)

    H = np.empty((3, 3))
    E = np.eye(3) * h
    for i in range(3):
        for j in range(3):
            H[i, j] = (f(E[i] + E[j]) - f(E[i] - E[j]) - f(-E[i] + E[j]) + f(-E[i] - E[j])) / (4 * h * h)
    return 0.5 * (H + H.T)


def length_jacobian(R, h: float = 1e-6) -> np.ndarray:
    """d l(expm([d]x) R) / d d at 0 by central differences (4, 3) [m/rad]."""
    return np.column_stack(
        [
            (
                ik_lengths_R(Rotation.from_rotvec(e).as_matrix() @ R)
                - ik_lengths_R(Rotation.from_rotvec(-e).as_matrix() @ R)
            )
            / (2 * h)
            for e in np.eye(3) * h
        ]
    )
