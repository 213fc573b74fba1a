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

from shoulder_opt._validation import coerce_real_fields, read_only, real_array
from shoulder_opt.errors import AllocationError, GeometryError

N_LEGS = 4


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


@dataclass(frozen=True)
class ForceBounds:
    """Per-leg force bounds ``lower <= f <= upper`` [N] (pull negative, push positive).

    Attributes:
        lower: scalar or shape (4,) [N]; finite.
        upper: scalar or shape (4,) [N]; finite, ``lower <= upper``.

    Stored as read-only arrays of shape (4,).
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

    @property
    def force_bounds(self) -> ForceBounds:
        """Itself (so ForceBounds and HydraulicCylinder share this attribute)."""
        return self

    def contains(self, forces: ArrayLike, tol: float = 0.0) -> np.ndarray | bool:
        """True where every ``lower - tol <= f <= upper + tol``. forces: (4,) or (N, 4) [N]."""
        f = np.asarray(forces, dtype=float)
        ok = np.all((f >= self.lower - tol) & (f <= self.upper + tol), axis=-1)
        return bool(ok) if ok.ndim == 0 else ok

    def margin(self, forces: ArrayLike) -> np.ndarray | float:
        """Smallest distance to a bound, ``min_i min(f_i - lower_i, upper_i - f_i)`` [N] (< 0 if violated)."""
        f = np.asarray(forces, dtype=float)
        m = np.minimum(f - self.lower, self.upper - f).min(axis=-1)
        return float(m) if np.ndim(m) == 0 else m


@dataclass(frozen=True)
class HydraulicCylinder:
    """Valve-controlled differential hydraulic cylinder (the same model for each leg).

    Attributes:
        bore_diameter: piston diameter D [m] (default 0.025).
        rod_diameter: rod diameter d [m], ``0 <= d < D`` (default 0.012).
        supply_pressure: p_s [Pa] (default 7e6 = 70 bar).
        tank_pressure: p_t [Pa], ``0 <= p_t < p_s`` (default 2e5 = 2 bar).
        rated_flow: rated valve flow Q [m^3/s] (default 12 L/min = 2e-4 m^3/s).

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
        if self.bore_diameter <= 0:
            raise GeometryError(f"HydraulicCylinder.bore_diameter must be > 0 [m], got {self.bore_diameter}")
        if not 0 <= self.rod_diameter < self.bore_diameter:
            raise GeometryError(
                f"HydraulicCylinder.rod_diameter must satisfy 0 <= d < bore [m], got {self.rod_diameter}"
            )
        if not 0 <= self.tank_pressure < self.supply_pressure:
            raise GeometryError(
                "HydraulicCylinder pressures must satisfy 0 <= tank < supply [Pa], got "
                f"tank={self.tank_pressure}, supply={self.supply_pressure}"
            )
        if self.rated_flow <= 0:
            raise GeometryError(f"HydraulicCylinder.rated_flow must be > 0 [m^3/s], got {self.rated_flow}")
        try:  # finite inputs whose areas, forces or speeds overflow (a bore of 1e300 m) are no cylinder
            derived: tuple[float, ...] = (self.max_push_force, self.max_pull_force, *self.velocity_bounds)
        except OverflowError:
            derived = (math.inf,)
        if not all(math.isfinite(v) for v in derived):
            raise GeometryError(
                "HydraulicCylinder dimensions, pressures or flow are too large or small: "
                f"its forces or speeds are not finite numbers, got {derived}"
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
        """``f = p_A A_p - p_B A_a`` [N] from chamber pressures [Pa]."""
        f = np.asarray(p_piston, dtype=float) * self.piston_area - np.asarray(p_rod, dtype=float) * self.annulus_area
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
