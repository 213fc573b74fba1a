"""Slow, readable kinematics oracles written from the paper's equations (no package code).

- :func:`ik_lengths`: the vector loop of eqs. (12)-(15), ``l_i = |R (0, 0, lp) + R bp_i - a_i|``;
- :func:`fk_branches`: every rotation that reproduces four lengths, found by brute force
  (scipy ``least_squares`` on the vector loop from a grid of starts over all of SO(3));
- :func:`minors`: the minor determinants ``det(J without row i)`` by numpy.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

DEFAULT = {"lb": 0.20, "lp": 0.25, "ld": 0.05, "lk": 0.01, "alpha": np.pi / 6}


def rotation(angles) -> np.ndarray:
    """Eq. (2), ``Rz(tz) Ry(ty) Rx(tx)``, by scipy."""
    tx, ty, tz = angles
    return Rotation.from_euler("ZYX", [tz, ty, tx]).as_matrix()


def ik_lengths_R(R, lb=0.20, lp=0.25, ld=0.05, lk=0.01, alpha=np.pi / 6) -> np.ndarray:
    """Leg lengths [m] at rotation R: base points on a circle of radius lb at +-alpha from the
    y axis, legs 1, 2 on the platform point P1 = (0, -ld, -lk), legs 3, 4 on P2 = (0, ld, -lk)."""
    sa, ca = np.sin(alpha), np.cos(alpha)
    a = np.array([[lb * sa, -lb * ca, 0], [-lb * sa, -lb * ca, 0], [-lb * sa, lb * ca, 0], [lb * sa, lb * ca, 0]])
    bp = np.array([[0, -ld, -lk], [0, -ld, -lk], [0, ld, -lk], [0, ld, -lk]])
    p = R @ np.array([0, 0, lp])
    return np.array([np.linalg.norm(p + R @ bp[i] - a[i]) for i in range(4)])


def ik_lengths(angles, **geometry) -> np.ndarray:
    """Leg lengths [m] at ZYX angles [rad]."""
    return ik_lengths_R(rotation(angles), **geometry)


def fk_branches(lengths, tol: float = 1e-9, **geometry) -> list[np.ndarray]:
    """Every distinct rotation (3, 3) whose lengths match ``lengths`` within ``tol`` [m]."""
    found: list[np.ndarray] = []
    grid = [
        (x, y, z)
        for x in np.linspace(-np.pi, np.pi, 5, endpoint=False)
        for y in (-1.2, -0.4, 0.4, 1.2)
        for z in np.linspace(-np.pi, np.pi, 5, endpoint=False)
    ]
    for start in grid:
        sol = least_squares(
            lambda v: ik_lengths_R(Rotation.from_rotvec(v).as_matrix(), **geometry) - lengths,
            Rotation.from_euler("ZYX", start[::-1]).as_rotvec(),
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
        )
        R = Rotation.from_rotvec(sol.x).as_matrix()
        if np.max(np.abs(ik_lengths_R(R, **geometry) - lengths)) < tol and all(
            np.linalg.norm(R - Q) > 1e-6 for Q in found
        ):
            found.append(R)
    return found


def minors(J) -> np.ndarray:
    """``DM_i = det(J with row i removed)`` for J (4, 3)."""
    return np.array([np.linalg.det(np.delete(J, i, axis=0)) for i in range(4)])
