"""Validated allocation settings shared by the exact and the QP paths."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shoulder_opt.actuators import N_LEGS, ForceBounds
from shoulder_opt.allocation.result import Objective
from shoulder_opt.errors import AllocationError

#: preload used by ``objective="preload"`` when none is given [N]
DEFAULT_PRELOAD = 100.0


def as_objective(objective) -> Objective:
    """``Objective`` from a str or enum; raises AllocationError naming the valid choices."""
    try:
        return Objective(objective)
    except ValueError:
        choices = ", ".join(o.value for o in Objective)
        raise AllocationError(f"unknown objective {objective!r}; expected one of: {choices}") from None


def _nonneg(value, name: str, unit: str, allow_none: bool = False, positive: bool = False):
    if value is None and allow_none:
        return None
    if isinstance(value, bool):
        raise AllocationError(f"{name} must be a real number [{unit}], got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise AllocationError(f"{name} must be a real number [{unit}], got {value!r}") from exc
    if not np.isfinite(out) or out < 0 or (positive and out == 0):
        raise AllocationError(f"{name} must be finite and {'>' if positive else '>='} 0 [{unit}], got {value!r}")
    return out


def as_failed(failed) -> tuple[tuple[int, float], ...]:
    """Normalise failed actuators to ``((leg, fixed_force), ...)``, legs 0-based, sorted.

    ``failed`` is None, an iterable of leg indices (removed: zero force), or a mapping
    ``{leg: None | force}`` (None = removed, a number = locked at that measured force [N]).
    """
    if failed is None:
        return ()
    items = failed.items() if isinstance(failed, dict) else ((leg, None) for leg in failed)
    out = {}
    for leg, value in items:
        if isinstance(leg, bool) or not isinstance(leg, (int, np.integer)) or not 0 <= int(leg) < N_LEGS:
            raise AllocationError(f"failed actuator index must be an integer 0..3 (0-based leg), got {leg!r}")
        if value is None:
            force = 0.0
        else:
            try:
                force = float(value)
            except (TypeError, ValueError) as exc:
                raise AllocationError(f"locked force of leg {int(leg)} must be a number [N], got {value!r}") from exc
            if not np.isfinite(force):
                raise AllocationError(f"locked force of leg {int(leg)} must be finite [N], got {value!r}")
        out[int(leg)] = force
    if len(out) == N_LEGS:
        raise AllocationError("all four actuators marked failed: nothing left to allocate")
    return tuple(sorted(out.items()))


@dataclass(frozen=True)
class AllocationSpec:
    """Everything that defines an allocation problem except the pose and the torque.

    Attributes:
        objective: :class:`Objective`.
        bounds: actuator force bounds (4 legs) [N].
        weights: diagonal ``W`` of the norm ``f^T W f``. Shape (4,) [1], > 0.
        preload: required minimum force of each working leg [N], or None.
        continuity: weight ``rho`` of ``rho/2 |f - f_prev|^2`` (units: 1 for the quadratic
            objectives, 1/N for ``min_max``/``max_margin``), >= 0.
        max_step: bound ``|f_i - f_prev,i| <= max_step`` per sample [N], or None.
        failed: ``((leg, fixed_force), ...)`` of failed actuators (0-based legs).
        singular_tol: inverse condition number below which a three-leg structure is near singular.
    """

    objective: Objective
    bounds: ForceBounds
    weights: np.ndarray
    preload: float | None
    continuity: float
    max_step: float | None
    failed: tuple[tuple[int, float], ...]
    singular_tol: float

    def __post_init__(self) -> None:
        # Python-float copies for the per-sample exact path
        lo, hi = self.bounds.lower.tolist(), self.bounds.upper.tolist()
        object.__setattr__(self, "_lo", lo)
        object.__setattr__(self, "_hi", hi)
        object.__setattr__(self, "_tol", 1e-9 * max(1.0, max(map(abs, lo)), max(map(abs, hi))))
        object.__setattr__(self, "_w", self.weights.tolist())
        plain = self.objective is Objective.MIN_NORM and self.preload is None and not self.failed
        object.__setattr__(self, "_plain", plain)
        dead = {leg for leg, _ in self.failed}
        object.__setattr__(self, "_working", tuple(i for i in range(N_LEGS) if i not in dead))

    @property
    def working(self) -> tuple[int, ...]:
        """0-based indices of the working legs."""
        return self._working


def make_spec(bounds: ForceBounds, objective="min_norm", weights=None, preload=None, continuity=0.0,
              max_step=None, failed=None, singular_tol=1e-3) -> AllocationSpec:
    """Validate and bundle allocation settings (raises :class:`AllocationError`)."""
    obj = as_objective(objective)
    if weights is None:
        w = np.ones(N_LEGS)
    else:
        try:
            w = np.asarray(weights, dtype=float)
        except (TypeError, ValueError) as exc:
            raise AllocationError(f"weights must be numeric, scalar or shape (4,), got {weights!r}") from exc
        if w.ndim == 0:
            w = np.full(N_LEGS, float(w))
        if w.shape != (N_LEGS,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise AllocationError(f"weights must be finite and > 0, scalar or shape (4,), got {weights!r}")
    w = w.copy()
    w.setflags(write=False)
    p = None
    if preload is not None:
        if isinstance(preload, bool):
            raise AllocationError(f"preload must be a real number [N], got {preload!r}")
        try:
            p = float(preload)
        except (TypeError, ValueError) as exc:
            raise AllocationError(f"preload must be a real number [N], got {preload!r}") from exc
        if not np.isfinite(p):
            raise AllocationError(f"preload must be finite [N], got {preload!r}")
    if obj is Objective.PRELOAD and p is None:
        p = DEFAULT_PRELOAD
    rho = _nonneg(continuity, "continuity", "1 or 1/N")
    step = _nonneg(max_step, "max_step", "N", allow_none=True, positive=True)
    tol = _nonneg(singular_tol, "singular_tol", "1")
    return AllocationSpec(obj, bounds, w, p, rho, step, as_failed(failed), tol)
