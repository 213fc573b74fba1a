"""Actuator models for force allocation: hydraulic cylinders and plain force bounds.

Sign convention (NOTES.md): a leg force ``f > 0`` pushes (extends the leg), ``f < 0`` pulls.

Hydraulic cylinder (differential, single rod, valve controlled): piston area
``A_p = pi D^2 / 4``, annulus area ``A_a = pi (D^2 - d^2) / 4``. With supply pressure ``p_s``
and tank pressure ``p_t`` the force ``f = p_A A_p - p_B A_a`` (``p_A`` piston-side, ``p_B``
rod-side chamber pressure) is bounded by

* push: ``f <= p_s A_p - p_t A_a`` (piston chamber at supply, rod chamber at tank);
* pull: ``f >= -(p_s A_a - p_t A_p)`` (rod chamber at supply, piston chamber at tank).

The no-load velocity is limited by the rated valve flow ``Q``: extension up to ``Q / A_p``,
retraction up to ``Q / A_a``.

The default numbers (25 mm bore, 12 mm rod, 7 MPa supply, 0.2 MPa tank, 12 L/min) are
ILLUSTRATIVE small-cylinder figures; the paper gives none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from shoulder_opt._validation import as_finite_scalar, as_vector_or_batch, coerce_real_fields, read_only, real_array
from shoulder_opt.errors import AllocationError, GeometryError

N_LEGS = 4

#: admissible bore and rod diameters of a :class:`HydraulicCylinder` [m] (a rod may also be 0)
DIAMETER_RANGE = (1e-5, 10.0)
#: admissible supply pressure [Pa] (1 kPa to 1 GPa; the tank pressure lies in ``[0, supply)``)
PRESSURE_RANGE = (1e3, 1e9)
#: admissible rated valve flow [m^3/s] (0.06 mL/min to 600 000 L/min)
FLOW_RANGE = (1e-9, 10.0)


class VelocityBounds(NamedTuple):
    """No-load leg-rate limits [m/s]: ``lower <= ldot <= upper`` (``lower < 0`` = retracting)."""

    lower: float
    upper: float


class ChamberPressures(NamedTuple):
    """Chamber pressures [Pa]: ``piston`` (cap side, A) and ``rod`` (annulus side, B).

    Scalars for a scalar force, arrays of the force's shape otherwise.
    """

    piston: np.ndarray | float
    rod: np.ndarray | float


def _per_leg(value: ArrayLike, name: str) -> np.ndarray:
    """Scalar or shape (4,) -> read-only float array (4,); raises AllocationError otherwise."""
    arr = real_array(value, name, "() or (4,)", "N", AllocationError)
    if arr.ndim == 0:
        arr = np.full(N_LEGS, float(arr))
    if arr.shape != (N_LEGS,):
        raise AllocationError(f"{name} must be a scalar or have shape (4,) [N], got shape {arr.shape}")
    if np.any(np.isnan(arr)):
        raise AllocationError(f"{name} must not contain NaN [N], got {arr.tolist()}")
    return read_only(arr)


def _forces(forces: ArrayLike) -> tuple[np.ndarray, bool]:
    """``(forces (N, 4), was_single)`` for finite forces (4,) or (N, 4) [N]; AllocationError otherwise."""
    return as_vector_or_batch(forces, N_LEGS, "forces", "N", AllocationError)


@dataclass(frozen=True, eq=False)
class ForceBounds:
    """Per-leg force bounds ``lower <= f <= upper`` [N] (pull negative, push positive).

    Attributes:
        lower: scalar or shape (4,) [N]; finite.
        upper: scalar or shape (4,) [N]; finite, ``lower <= upper``.

    Stored as read-only arrays of shape (4,). A value: equal (and equally hashed) when both
    arrays are equal entry by entry; copies and pickles are built anew (read-only again).
    """

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        lo, hi = _per_leg(self.lower, "ForceBounds.lower"), _per_leg(self.upper, "ForceBounds.upper")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise AllocationError(f"force bounds must be finite [N], got lower={lo.tolist()}, upper={hi.tolist()}")
        bad = np.flatnonzero(lo > hi)
        if bad.size:
            i = int(bad[0])
            raise AllocationError(f"force bounds need lower <= upper; leg {i + 1}: lower={lo[i]} N > upper={hi[i]} N")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ForceBounds):
            return NotImplemented
        return bool(np.array_equal(self.lower, other.lower) and np.array_equal(self.upper, other.upper))

    def __hash__(self) -> int:
        return hash((tuple(self.lower.tolist()), tuple(self.upper.tolist())))

    def __reduce__(self) -> tuple[type[ForceBounds], tuple[np.ndarray, np.ndarray]]:
        # a pickled numpy array comes back writable: rebuild (validated, read-only)
        return ForceBounds, (self.lower, self.upper)

    @property
    def force_bounds(self) -> ForceBounds:
        """Itself (so ForceBounds and HydraulicCylinder share this attribute)."""
        return self

    def contains(self, forces: ArrayLike, tol: float = 0.0) -> np.ndarray | bool:
        """True where every ``lower - tol <= f <= upper + tol``.

        Args:
            forces: finite, shape (4,) or (N, 4) [N].
            tol: finite slack ``>= 0`` [N].
        Returns:
            bool for (4,), shape (N,) for (N, 4).
        Raises:
            AllocationError: wrong shape, non-finite forces, or a negative / non-finite ``tol``.
        """
        f, single = _forces(forces)
        slack = as_finite_scalar(tol, "tol", "N", AllocationError)
        if slack < 0:
            raise AllocationError(f"tol must be >= 0 [N], got {slack}")
        ok = np.all((f >= self.lower - slack) & (f <= self.upper + slack), axis=-1)
        return bool(ok[0]) if single else ok

    def margin(self, forces: ArrayLike) -> np.ndarray | float:
        """Smallest distance to a bound, ``min_i min(f_i - lower_i, upper_i - f_i)`` [N] (< 0 if violated).

        Args:
            forces: finite, shape (4,) or (N, 4) [N].
        Returns:
            float for (4,), shape (N,) for (N, 4) [N].
        Raises:
            AllocationError: wrong shape or non-finite forces.
        """
        f, single = _forces(forces)
        m = np.minimum(f - self.lower, self.upper - f).min(axis=-1)
        return float(m[0]) if single else m


def _in_range(value: float, name: str, bounds: tuple[float, float], unit: str, alternative: str = "") -> None:
    """GeometryError unless ``bounds[0] <= value <= bounds[1]`` (a HydraulicCylinder field)."""
    lo, hi = bounds
    if not lo <= value <= hi:
        raise GeometryError(f"HydraulicCylinder.{name} must {alternative}lie in [{lo:g}, {hi:g}] [{unit}], got {value}")


@dataclass(frozen=True)
class HydraulicCylinder:
    """Valve-controlled differential hydraulic cylinder (the same model for each leg).

    Attributes:
        bore_diameter: piston diameter D [m] in ``[1e-5, 10]`` (:data:`DIAMETER_RANGE`; default 0.025).
        rod_diameter: rod diameter d [m], ``0 <= d < D``, and ``d >= 1e-5`` unless 0 (default 0.012).
        supply_pressure: p_s [Pa] in ``[1e3, 1e9]`` (:data:`PRESSURE_RANGE`; default 7e6 = 70 bar).
        tank_pressure: p_t [Pa], ``0 <= p_t < p_s`` (default 2e5 = 2 bar).
        rated_flow: rated valve flow Q [m^3/s] in ``[1e-9, 10]`` (:data:`FLOW_RANGE`; default
            12 L/min = 2e-4 m^3/s).

    Outside these ranges (far beyond any hydraulic cylinder) areas, forces or speeds would
    underflow or overflow float64 downstream: the constructor raises
    :class:`~shoulder_opt.errors.GeometryError` naming the range.

    Defaults are illustrative, not from the paper.
    """

    bore_diameter: float = 0.025
    rod_diameter: float = 0.012
    supply_pressure: float = 7.0e6
    tank_pressure: float = 0.2e6
    rated_flow: float = 12.0e-3 / 60.0

    def __post_init__(self) -> None:
        names = ("bore_diameter", "rod_diameter", "supply_pressure", "tank_pressure", "rated_flow")
        coerce_real_fields(self, names, GeometryError)
        _in_range(self.bore_diameter, "bore_diameter", DIAMETER_RANGE, "m")
        if not 0 <= self.rod_diameter < self.bore_diameter:
            raise GeometryError(
                f"HydraulicCylinder.rod_diameter must satisfy 0 <= d < bore [m], got {self.rod_diameter}"
            )
        if self.rod_diameter > 0:
            _in_range(self.rod_diameter, "rod_diameter", DIAMETER_RANGE, "m", "be 0 or ")
        _in_range(self.supply_pressure, "supply_pressure", PRESSURE_RANGE, "Pa")
        if not 0 <= self.tank_pressure < self.supply_pressure:
            raise GeometryError(
                "HydraulicCylinder pressures must satisfy 0 <= tank < supply [Pa], got "
                f"tank={self.tank_pressure}, supply={self.supply_pressure}"
            )
        _in_range(self.rated_flow, "rated_flow", FLOW_RANGE, "m^3/s")
        # within the ranges the areas, forces and speeds are finite; the annulus is > 0 for d < D
        # (d^2 < D^2 in float64 too), checked all the same: a zero one divides the speeds
        if self.annulus_area <= 0.0:
            raise GeometryError(
                f"HydraulicCylinder.rod_diameter {self.rod_diameter} m leaves no annulus in the bore "
                f"{self.bore_diameter} m (rod too thick)"
            )
        if self.supply_pressure * self.annulus_area <= self.tank_pressure * self.piston_area:
            raise GeometryError("HydraulicCylinder cannot pull: p_s A_annulus <= p_t A_piston (rod too thick?)")

    # ------------------------------------------------------------- areas
    @property
    def piston_area(self) -> float:
        """``A_p = pi D^2 / 4`` [m^2]."""
        return math.pi * self.bore_diameter**2 / 4.0

    @property
    def annulus_area(self) -> float:
        """``A_a = pi (D^2 - d^2) / 4`` [m^2]."""
        return math.pi * (self.bore_diameter**2 - self.rod_diameter**2) / 4.0

    # ------------------------------------------------------------ forces
    @property
    def max_push_force(self) -> float:
        """``p_s A_p - p_t A_a`` [N] (> 0)."""
        return self.supply_pressure * self.piston_area - self.tank_pressure * self.annulus_area

    @property
    def max_pull_force(self) -> float:
        """Magnitude of the largest pull, ``p_s A_a - p_t A_p`` [N] (> 0; the bound is ``-max_pull_force``)."""
        return self.supply_pressure * self.annulus_area - self.tank_pressure * self.piston_area

    @property
    def force_bounds(self) -> ForceBounds:
        """``ForceBounds(-max_pull_force, max_push_force)`` for each of the four legs [N]."""
        return ForceBounds(np.full(4, -self.max_pull_force), np.full(4, self.max_push_force))

    # --------------------------------------------------------- velocity
    @property
    def velocity_bounds(self) -> VelocityBounds:
        """No-load leg-rate limits ``(-Q/A_a, Q/A_p)`` [m/s] (retract negative, extend positive)."""
        return VelocityBounds(-self.rated_flow / self.annulus_area, self.rated_flow / self.piston_area)

    # --------------------------------------------------------- pressures
    def chamber_pressures(self, force: ArrayLike) -> ChamberPressures:
        """Chamber pressures that produce ``force`` [N] (scalar or array).

        The split is made unique by the **minimum-pressure convention**: one chamber stays at tank
        pressure. With ``f_0 = p_t (A_p - A_a)`` (the force when both chambers are at tank):

        * ``f >= f_0``: rod chamber at tank, ``p_B = p_t``, ``p_A = (f + p_t A_a) / A_p``;
        * ``f <  f_0``: piston chamber at tank, ``p_A = p_t``, ``p_B = (p_t A_p - f) / A_a``.

        It is continuous at ``f_0`` and reaches ``p_s`` exactly at the push / pull bounds.

        Raises:
            AllocationError: non-finite force, or a force outside the cylinder's bounds (it would
                need more than supply pressure).
        """
        f = np.asarray(force, dtype=float)
        if not np.all(np.isfinite(f)):
            raise AllocationError(f"force must be finite [N], got {force!r}")
        tol = 1e-9 * self.max_push_force
        if np.any(f > self.max_push_force + tol) or np.any(f < -self.max_pull_force - tol):
            raise AllocationError(
                f"force outside the cylinder bounds [{-self.max_pull_force:.6g}, {self.max_push_force:.6g}] N: "
                f"needs more than supply pressure"
            )
        Ap, Aa, pt = self.piston_area, self.annulus_area, self.tank_pressure
        push = f >= pt * (Ap - Aa)
        pA = np.where(push, (f + pt * Aa) / Ap, pt)
        pB = np.where(push, pt, (pt * Ap - f) / Aa)
        if f.ndim == 0:
            return ChamberPressures(float(pA), float(pB))
        return ChamberPressures(pA, pB)

    def force_from_pressures(self, p_piston: ArrayLike, p_rod: ArrayLike) -> np.ndarray | float:
        """``f = p_A A_p - p_B A_a`` [N] from chamber pressures [Pa] (the inverse of
        :meth:`chamber_pressures`).

        Args:
            p_piston: piston-side pressure ``p_A``, finite, a scalar or an array of any shape [Pa].
            p_rod: rod-side pressure ``p_B``, finite, a scalar or an array of the same shape [Pa]
                (a scalar with an array applies to every entry).
        Returns:
            float for two scalars, else an array of the array's shape [N].
        Raises:
            AllocationError: non-numeric or non-finite pressures, shapes that differ, or a force
                that overflows float64.
        """
        pA = real_array(p_piston, "p_piston", "() or the shape of p_rod", "Pa", AllocationError)
        pB = real_array(p_rod, "p_rod", "() or the shape of p_piston", "Pa", AllocationError)
        if pA.shape != pB.shape and pA.ndim and pB.ndim:
            raise AllocationError(
                f"p_piston and p_rod must have the same shape (or one be a scalar) [Pa], got {pA.shape} and {pB.shape}"
            )
        if not (np.isfinite(pA).all() and np.isfinite(pB).all()):
            raise AllocationError("chamber pressures p_piston and p_rod must be finite [Pa]")
        with np.errstate(over="ignore"):
            f = pA * self.piston_area - pB * self.annulus_area
        if not np.isfinite(f).all():
            raise AllocationError("chamber pressures too large [Pa]: the force overflows float64")
        return float(f) if f.ndim == 0 else f


def as_force_bounds(actuators: object) -> tuple[ForceBounds, tuple[HydraulicCylinder, ...] | None]:
    """Normalise ``actuators`` to ``(ForceBounds, cylinders or None)``.

    Accepts a :class:`HydraulicCylinder` (the same for all legs), a sequence of four cylinders,
    a :class:`ForceBounds`, or a pair ``(lower, upper)`` of scalars / (4,) arrays [N].
    """
    if actuators is None:
        actuators = HydraulicCylinder()
    if isinstance(actuators, HydraulicCylinder):
        return actuators.force_bounds, (actuators,) * N_LEGS
    if isinstance(actuators, ForceBounds):
        return actuators, None
    if isinstance(actuators, (list, tuple)):
        if len(actuators) == N_LEGS and all(isinstance(a, HydraulicCylinder) for a in actuators):
            lo = np.array([-a.max_pull_force for a in actuators])
            hi = np.array([a.max_push_force for a in actuators])
            return ForceBounds(lo, hi), tuple(actuators)
        if len(actuators) == 2:
            return ForceBounds(*actuators), None
    raise AllocationError(
        "actuators must be a HydraulicCylinder, four HydraulicCylinders, a ForceBounds or a pair (lower, upper) "
        f"[N], got {actuators!r}"
    )
