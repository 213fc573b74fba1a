"""Independent reference computations for the tests (no code from the package under test)."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

LIMIT = np.pi / 6


def workspace_angles(limit: float = LIMIT):
    """Hypothesis strategy: ZYX angles (3,) uniformly inside the cube |theta| <= limit."""
    comp = st.floats(min_value=-limit, max_value=limit, allow_nan=False, allow_infinity=False)
    return st.tuples(comp, comp, comp).map(np.array)


def zyx_matrix(angles) -> np.ndarray:
    """Rz(tz) Ry(ty) Rx(tx) by scipy (independent of the package)."""
    tx, ty, tz = angles
    return Rotation.from_euler("ZYX", [tz, ty, tx]).as_matrix()


def dh_product(t1: float, t2: float, t3: float) -> np.ndarray:
    """Product of the three modified D-H rotations of Table 1 (alpha_{i-1} = 90 deg)."""

    def rot(t):
        c, s = np.cos(t), np.sin(t)
        # modified D-H: Rx(alpha_{i-1}) Rz(theta_i) with alpha = 90 deg
        Rx = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=float)
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        return Rx @ Rz

    return rot(t1) @ rot(t2) @ rot(t3)


def reference_lengths(angles, lb=0.20, lp=0.25, ld=0.05, lk=0.01, alpha=np.pi / 6) -> np.ndarray:
    """Vector-loop eq. (12) written out from the paper and NOTES.md (legs 1, 2 on P1; 3, 4 on P2)."""
    R = zyx_matrix(angles)
    return reference_lengths_R(R, lb, lp, ld, lk, alpha)


def reference_lengths_R(R, lb=0.20, lp=0.25, ld=0.05, lk=0.01, alpha=np.pi / 6) -> np.ndarray:
    sa, ca = np.sin(alpha), np.cos(alpha)
    a = [
        np.array([lb * sa, -lb * ca, 0]),
        np.array([-lb * sa, -lb * ca, 0]),
        np.array([-lb * sa, lb * ca, 0]),
        np.array([lb * sa, lb * ca, 0]),
    ]
    p = R @ np.array([0, 0, lp])
    P1, P2 = np.array([0, -ld, -lk]), np.array([0, ld, -lk])
    bp = [P1, P1, P2, P2]
    return np.array([np.linalg.norm(p + R @ bp[i] - a[i]) for i in range(4)])


def fd_jacobian(R, h: float = 1e-6, lengths_of_R=reference_lengths_R) -> np.ndarray:
    """Central finite differences of the lengths under R <- expm([w]x h) R (base-frame omega)."""
    J = np.zeros((4, 3))
    for j in range(3):
        w = np.zeros(3)
        w[j] = h
        S = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        J[:, j] = (lengths_of_R(expm(S) @ R) - lengths_of_R(expm(-S) @ R)) / (2 * h)
    return J


def angle_distance(a, b) -> float:
    """Largest absolute difference of angles, wrapped to (-pi, pi]."""
    d = (np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi
    return float(np.max(np.abs(d)))
