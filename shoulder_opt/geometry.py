"""Geometry of the Hydraulic Shoulder (Sadjadian & Taghirad), as an immutable value type.

Frames and conventions follow ``shared/reference/NOTES.md``: the base frame {A} has its origin
at the rotation centre C, the actuator base points ``a_i`` lie in the plane z = 0 (eq. 13), the
platform centre is ``p = R @ (0, 0, lp)`` (eq. 8) and the moving points in the platform frame {B}
(origin P) are ``P1 = (0, -ld, -lk)`` for legs 1 and 2 and ``P2 = (0, +ld, -lk)`` for legs 3 and 4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from shoulder_opt._validation import coerce_real_fields, read_only
from shoulder_opt.errors import GeometryError

#: Leg i (0-based) attaches to moving point ``LEG_TO_MOVING_POINT[i]`` (0 = P1, 1 = P2).
LEG_TO_MOVING_POINT = (0, 0, 1, 1)

#: admissible ``lb``, ``lp``, ``ld`` [m]: a micrometre to a kilometre. Beyond, eq. (17)'s constants
#: (squares of lengths) overflow float64, and below the Jacobian and its 3x3 minors (lengths
#: cubed) underflow to 0 or NaN.
LENGTH_RANGE = (1e-6, 1e3)
#: largest admissible ``stroke_max`` [m] (a leg of a geometry within :data:`LENGTH_RANGE` is at
#: most about 2.5 km long)
STROKE_MAX = 1e4


@dataclass(frozen=True)
class ShoulderGeometry:
    """Dimensions, stroke and workspace of the shoulder. Lengths [m], angles [rad].

    Attributes:
        lb: distance from C to each base point A_i [m], in ``[1e-6, 1e3]``.
        lp: distance from C to the platform centre P [m], in ``[1e-6, 1e3]``.
        ld: half distance between the moving points P1, P2 along y of {B} [m], in ``[1e-6, 1e3]``.
        lk: offset of the moving points below P along z of {B} [m]; ``0 <= lk < lp``.
        alpha: angle between C A_4 and the y0 axis [rad], ``0 < alpha < pi/2``.
        stroke_min, stroke_max: admissible actuator lengths [m],
            ``0 < stroke_min < stroke_max <= 1e4``.
        workspace_limit: bound on each ZYX angle, ``|theta| <= workspace_limit`` [rad].

    The length range (:data:`LENGTH_RANGE`, :data:`STROKE_MAX`) keeps every derived quantity
    (eq. 17's constants, Jacobians, minors) a finite nonzero float64; outside it the constructor
    raises :class:`~shoulder_opt.errors.GeometryError` naming the range.

    Defaults are the companion MATLAB code's values (NOTES.md) with the paper's convention.
    """

    lb: float = 0.20
    lp: float = 0.25
    ld: float = 0.05
    lk: float = 0.01
    alpha: float = math.pi / 6
    stroke_min: float = 0.15
    stroke_max: float = 0.40
    workspace_limit: float = math.pi / 6

    def __post_init__(self) -> None:
        names = ("lb", "lp", "ld", "lk", "alpha", "stroke_min", "stroke_max", "workspace_limit")
        coerce_real_fields(self, names, GeometryError)
        lo, hi = LENGTH_RANGE
        for name in ("lb", "lp", "ld"):
            if not lo <= getattr(self, name) <= hi:
                raise GeometryError(
                    f"ShoulderGeometry.{name} must be a length in [{lo:g}, {hi:g}] [m], got {getattr(self, name)}"
                )
        if self.lk < 0.0:
            raise GeometryError(f"ShoulderGeometry.lk must be >= 0 [m], got {self.lk}")
        if not self.lk < self.lp:
            raise GeometryError(
                f"ShoulderGeometry.lk must be smaller than lp (moving points above C), got lk={self.lk}, lp={self.lp}"
            )
        if not 0.0 < self.alpha < math.pi / 2:
            raise GeometryError(f"ShoulderGeometry.alpha must lie in (0, pi/2) [rad], got {self.alpha}")
        if not 0.0 < self.stroke_min < self.stroke_max <= STROKE_MAX:
            raise GeometryError(
                f"stroke limits must satisfy 0 < stroke_min < stroke_max <= {STROKE_MAX:g} [m], got "
                f"{self.stroke_min}, {self.stroke_max}"
            )
        if not 0.0 < self.workspace_limit < math.pi / 2:
            raise GeometryError(
                f"ShoulderGeometry.workspace_limit must lie in (0, pi/2) [rad], got {self.workspace_limit}"
            )

    # -- derived quantities (cached: the dataclass is frozen, so they never go stale) --
    @cached_property
    def base_points(self) -> np.ndarray:
        """Base points ``a_i`` in {A}, eq. (13). Shape (4, 3) [m]. Read-only."""
        s, c = self.lb * math.sin(self.alpha), self.lb * math.cos(self.alpha)
        return read_only([[s, -c, 0.0], [-s, -c, 0.0], [-s, c, 0.0], [s, c, 0.0]])

    @cached_property
    def platform_points(self) -> np.ndarray:
        """Moving point of each leg in {B} relative to P (``bp_i``, eq. 14). Shape (4, 3) [m]."""
        p1, p2 = (0.0, -self.ld, -self.lk), (0.0, self.ld, -self.lk)
        return read_only([(p1, p2)[j] for j in LEG_TO_MOVING_POINT])

    @cached_property
    def moving_points(self) -> np.ndarray:
        """Moving point of each leg in {B} relative to C: ``bp_i + (0, 0, lp)``. Shape (4, 3) [m]."""
        return read_only(self.platform_points + np.array([0.0, 0.0, self.lp]))

    @property
    def k(self) -> tuple[float, float, float, float, float]:
        """Coefficients ``(k1, ..., k5)`` of eq. (17) [m^2]."""
        h = self.lp - self.lk
        sa, ca = math.sin(self.alpha), math.cos(self.alpha)
        return (
            self.lb**2 + self.ld**2 + h**2,
            2 * self.lb * h * ca,
            -2 * self.lb * h * sa,
            2 * self.lb * self.ld * sa,
            -2 * self.lb * self.ld * ca,
        )
