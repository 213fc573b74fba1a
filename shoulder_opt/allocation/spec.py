"""The allocation problem description: objective, actuators, requirements (frozen, validated)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from shoulder_opt._validation import as_finite_scalar, as_integer, real_array
from shoulder_opt.actuators import (
    N_LEGS,
    ForceBounds,
    HydraulicCylinder,
    as_force_bounds,
)
from shoulder_opt.errors import AllocationError

#: preload used by ``objective="preload"`` when none is given [N]
DEFAULT_PRELOAD = 100.0
#: relative tolerance of the bound and interval checks (times the force scale of the bounds)
REL_TOL = 1e-9


class Objective(str, Enum):
    """How the internal force (the redundancy) is chosen.

    * ``min_norm``: minimum weighted 2-norm ``f^T W f`` (no internal force beyond what the bounds force);
    * ``preload``: every working actuator pushes with at least ``preload`` N, minimum norm among those;
    * ``max_margin``: maximise ``min_i min(f_i - lower_i, upper_i - f_i)`` (distance to the bounds);
    * ``min_max``: minimise ``max_i |f_i|``.
    """

    MIN_NORM = "min_norm"
    PRELOAD = "preload"
    MAX_MARGIN = "max_margin"
    MIN_MAX = "min_max"


def _objective(value: Any) -> Objective:
    try:
        return Objective(value)
    except ValueError:
        choices = ", ".join(o.value for o in Objective)
        raise AllocationError(f"unknown objective {value!r}; expected one of: {choices}") from None


def _real(value: Any, name: str, unit: str) -> float:
    if isinstance(value, bool):
        raise AllocationError(f"{name} must be a real number [{unit}], got {value!r}")
    return as_finite_scalar(value, name, unit, error=AllocationError)


def _nonneg(value: Any, name: str, unit: str, positive: bool = False) -> float:
    out = _real(value, name, unit)
    if out < 0 or (positive and out == 0):
        raise AllocationError(f"{name} must be {'>' if positive else '>='} 0 [{unit}], got {value!r}")
    return out


def _read_only(arr: np.ndarray) -> np.ndarray:
    out = np.array(arr, dtype=np.float64)
    out.setflags(write=False)
    return out


def _positive_vector(value: Any, width: int, name: str, unit: str) -> np.ndarray:
    arr = real_array(value, name, f"() or ({width},)", unit, AllocationError)
    if arr.ndim == 0:
        arr = np.full(width, float(arr))
    if arr.shape != (width,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise AllocationError(f"{name} must be finite and > 0, scalar or shape ({width},) [{unit}], got {value!r}")
    return _read_only(arr)


def _failed(value: Any) -> tuple[tuple[int, float], ...]:
    if value is None:
        return ()
    if isinstance(value, dict):
        items = list(value.items())
    else:
        try:
            items = [(leg, None) for leg in value]
        except TypeError:
            raise AllocationError(
                f"failed must be None, an iterable of legs 0..3 or a mapping {{leg: None | force_N}}, got {value!r}"
            ) from None
    out: dict[int, float] = {}
    for leg, locked in items:
        i = as_integer(leg, "failed actuator index", 0, N_LEGS - 1, what="(0-based leg)", error=AllocationError)
        out[i] = 0.0 if locked is None else _real(locked, f"locked force of leg {i}", "N")
    if len(out) == N_LEGS:
        raise AllocationError("all four actuators marked failed: nothing left to allocate")
    return tuple(sorted(out.items()))


def _constraints(value: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    if value is None:
        return None
    try:
        C, l, u = value
    except (TypeError, ValueError) as exc:
        raise AllocationError("constraints must be (C (m, 4), l (m,), u (m,)) [N]") from exc
    # real numbers only (a complex, text or boolean array was cast silently)
    C = real_array(C, "constraints C", "(m, 4)", "1", AllocationError)
    l = real_array(l, "constraints l", "(m,)", "N", AllocationError)
    u = real_array(u, "constraints u", "(m,)", "N", AllocationError)
    if C.ndim != 2 or C.shape[1] != N_LEGS or l.shape != (C.shape[0],) or u.shape != (C.shape[0],):
        raise AllocationError(
            f"constraints must be (C (m, 4), l (m,), u (m,)), got shapes {C.shape}, {l.shape}, {u.shape}"
        )
    if not np.all(np.isfinite(C)) or np.any(np.isnan(l)) or np.any(np.isnan(u)) or np.any(l > u):
        raise AllocationError("constraints need a finite C and l <= u (no NaN; +-inf allowed in l, u)")
    if C.shape[0] == 0:
        return None  # no rows: no extra constraint (a QP with l/u and no C was refused at every solve)
    return _read_only(C), _read_only(l), _read_only(u)


@dataclass(frozen=True, eq=False)
class AllocationSpec:
    """Everything that defines an allocation problem except the pose, the torque and the solver.

    Construct it directly; every field is validated and normalised in the constructor (raises
    :class:`~shoulder_opt.errors.AllocationError`), e.g.
    ``AllocationSpec(objective="preload", preload=200.0, max_step=50.0)``.

    Attributes:
        objective: :class:`Objective` (a str is accepted: ``"min_norm"``, ``"preload"``,
            ``"max_margin"``, ``"min_max"``).
        actuators: :class:`~shoulder_opt.actuators.HydraulicCylinder` (the same for all legs; the
            default), four of them, :class:`~shoulder_opt.actuators.ForceBounds` or a pair
            ``(lower, upper)`` [N]. Stored as four cylinders or as ForceBounds.
        preload: required minimum force of every working leg, >= 0 [N], or None (``objective="preload"``
            without one uses ``DEFAULT_PRELOAD`` = 100 N); applies with any objective.
        weights: diagonal ``W`` of ``f^T W f``; scalar or (4,), > 0. Stored with shape (4,) [1].
        continuity: weight ``rho`` of ``rho/2 |f - f_prev|^2`` (>= 0; units 1 for the quadratic
            objectives, 1/N for ``min_max`` / ``max_margin``).
        max_step: bound ``|f_i - f_prev,i| <= max_step`` per sample [N] (> 0), or None.
        failed: failed actuators (0-based legs): an iterable of removed legs (zero force) or a
            mapping ``{leg: None | locked_force_N}``. Stored as sorted ``((leg, force_N), ...)``.
        singular_tol: inverse condition number below which a three-leg structure is flagged
            near singular (>= 0).
        constraints: QP path only: ``(C (m, 4), l (m,), u (m,))``, extra ``l <= C f <= u`` [N].
        torque_weight: QP path only: soft torque ``+ 1/2 (J^T f - tau)^T S (J^T f - tau)`` with
            ``S = diag(torque_weight)`` (scalar or (3,), > 0) [1/(N m)^2] instead of ``J^T f = tau``;
            the status is ``infeasible`` (torque not produced) when the soft optimum misses the
            torque by more than ``1e-5 (1 + |tau|)`` N m.
        bounds: (derived) force bounds of the four legs [N].
        cylinders: (derived) the four cylinders, or None for plain force bounds.
        working: (derived) 0-based indices of the working legs.

    Arrays are read-only. Equality is identity (the fields hold arrays).
    """

    objective: Objective | str = Objective.MIN_NORM
    actuators: Any = None
    preload: float | None = None
    weights: Any = None
    continuity: float = 0.0
    max_step: float | None = None
    failed: Any = None
    singular_tol: float = 1e-3
    constraints: Any = None
    torque_weight: Any = None
    bounds: ForceBounds = field(init=False)
    cylinders: tuple[HydraulicCylinder, ...] | None = field(init=False)
    working: tuple[int, ...] = field(init=False)

    def __post_init__(self) -> None:
        bounds, cylinders = as_force_bounds(self.actuators)
        objective = _objective(self.objective)
        preload = None if self.preload is None else _real(self.preload, "preload", "N")
        if preload is not None and preload < 0:
            raise AllocationError(
                f"preload must be >= 0 [N] (the smallest push of every working leg), got {self.preload!r}; "
                "a limit on pulling forces belongs in the force bounds (actuators=(lower, upper))"
            )
        if objective is Objective.PRELOAD and preload is None:
            preload = DEFAULT_PRELOAD
        failed = _failed(self.failed)
        dead = {leg for leg, _ in failed}
        values = {
            "objective": objective,
            "actuators": bounds if cylinders is None else cylinders,
            "preload": preload,
            "weights": _positive_vector(1.0 if self.weights is None else self.weights, N_LEGS, "weights", "1"),
            "continuity": _nonneg(self.continuity, "continuity", "1 or 1/N"),
            "max_step": None if self.max_step is None else _nonneg(self.max_step, "max_step", "N", positive=True),
            "failed": failed,
            "singular_tol": _nonneg(self.singular_tol, "singular_tol", "1"),
            "constraints": _constraints(self.constraints),
            "torque_weight": (
                None
                if self.torque_weight is None
                else _positive_vector(self.torque_weight, 3, "torque_weight", "1/(N m)^2")
            ),
            "bounds": bounds,
            "cylinders": cylinders,
            "working": tuple(i for i in range(N_LEGS) if i not in dead),
        }
        for name, value in values.items():
            object.__setattr__(self, name, value)

    @property
    def lower(self) -> np.ndarray:
        """Lower force bounds. Shape (4,) [N], read-only."""
        return self.bounds.lower

    @property
    def upper(self) -> np.ndarray:
        """Upper force bounds. Shape (4,) [N], read-only."""
        return self.bounds.upper

    @property
    def force_tolerance(self) -> float:
        """Tolerance of the bound checks, ``1e-9 max(1, |bounds|)`` [N]."""
        return REL_TOL * max(1.0, float(np.abs(self.lower).max()), float(np.abs(self.upper).max()))

    @property
    def needs_qp(self) -> bool:
        """True if the problem has QP-only data (``constraints`` or ``torque_weight``)."""
        return self.constraints is not None or self.torque_weight is not None
