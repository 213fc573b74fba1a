"""Benchmark metrics in qpbenchmark's methodology.

- A solve is **found** when the solver returned a solution (an ``x``: status ``solved`` or
  ``solved_inaccurate``), as qpbenchmark's ``found``; a **success** when the layer's contract is
  met (``QPSolution.found``) *and* its primal residual, dual residual and duality gap are all within
  the tolerance of the settings (qpbenchmark's success test; at ``eps_rel = 0`` the two coincide).
- Settings and their tolerances (primal = dual = gap): ``default`` 1 (solver defaults, checked
  loosely, as qpbenchmark does), ``low_accuracy`` 1e-3, ``mid_accuracy`` 1e-6, ``high_accuracy``
  1e-9; the solver is asked for the same accuracy (``eps_abs``, ``eps_rel = 0``).
- Aggregates over a problem set are **shifted geometric means** ``shgeom(v, sh) = exp(mean(log(v +
  sh))) - sh`` with shift ``sh = 10``; runtimes enter in microseconds (qpbenchmark uses seconds on
  problems that take seconds; the shoulder's QPs take microseconds, and a 10 s shift would flatten
  every difference). Reports give them relative to the best solver (1.0 = best).
- **Solves not found are charged the time limit** as runtime (qpbenchmark's rule); a found solve
  that misses the tolerance keeps its measured runtime. Residual and gap means are taken over the
  solves that returned an ``x``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from shoulder_opt.errors import InputError

SHIFT = 10.0


@dataclass(frozen=True)
class Settings:
    """A benchmark accuracy setting: the tolerance used both for the solver and for the check."""

    name: str
    tolerance: float
    solver_settings: dict


SETTINGS = {
    "default": Settings("default", 1.0, {}),
    "low_accuracy": Settings("low_accuracy", 1e-3, {"eps_abs": 1e-3, "eps_rel": 0.0}),
    "mid_accuracy": Settings("mid_accuracy", 1e-6, {"eps_abs": 1e-6, "eps_rel": 0.0}),
    "high_accuracy": Settings("high_accuracy", 1e-9, {"eps_abs": 1e-9, "eps_rel": 0.0}),
}


def shgeom(values: Sequence[float] | np.ndarray, shift: float = SHIFT) -> float:
    """Shifted geometric mean ``exp(mean(log(v + shift))) - shift`` of non-negative values."""
    v = np.asarray(values, dtype=float).ravel()
    if v.size == 0:
        return math.nan
    if np.any(~np.isfinite(v)) or np.any(v < 0):
        raise InputError("shifted geometric mean needs finite non-negative values")
    if not (isinstance(shift, (int, float)) and not isinstance(shift, bool) and math.isfinite(shift) and shift > 0):
        raise InputError(f"shift must be a positive finite number, got {shift!r}")
    return float(np.exp(np.mean(np.log(v + shift))) - shift)


def is_success(found: bool, primal_residual: float, dual_residual: float, duality_gap: float, tolerance: float) -> bool:
    """qpbenchmark's success rule: the solver reports a solution and the layer's checks pass."""
    if not found:
        return False
    vals = (primal_residual, dual_residual, duality_gap)
    return all(v is not None and math.isfinite(v) and abs(v) <= tolerance for v in vals)


def charged_runtime(runtime: float, found: bool, time_limit: float) -> float:
    """Runtime counted in the aggregates [s]: the measured one when found, else the time limit."""
    return float(runtime) if found else float(time_limit)
