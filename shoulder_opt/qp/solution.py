"""Solution of a QP and residuals computed by the layer itself.

Dual sign convention (the same for every backend; OSQP's convention)::

    L(x, y, z, z_box) = 1/2 x'Px + q'x + y'(Ax - b) + z'(Cx) + z_box'x

so at a KKT point ``P x + q + A'y + C'z + z_box = 0`` and, for each inequality row / bound,
``z_i >= 0`` when the upper side is active, ``z_i <= 0`` when the lower side is active, and
``z_i = 0`` when the row is inactive. ``y`` has any sign.

When ``found`` is False, ``x``, ``y``, ``z`` and ``z_box`` are ``None`` (no best-effort iterate is
returned), ``objective`` is NaN and the residuals are ``inf``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Callable, Optional, Union

import numpy as np

from shoulder_opt.qp.problem import QuadraticProgram


class QPStatus(str, enum.Enum):
    """Outcome of a QP solve."""

    SOLVED = "solved"
    SOLVED_INACCURATE = "solved_inaccurate"
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    MAX_ITER = "max_iter"
    TIME_LIMIT = "time_limit"
    ERROR = "error"

    def __str__(self) -> str:
        return self.value


_USABLE = (QPStatus.SOLVED, QPStatus.SOLVED_INACCURATE)
_INF = float("inf")

ProblemSource = Union[QuadraticProgram, Callable[[], QuadraticProgram]]


def _dot_finite(bound: Optional[np.ndarray], mult: np.ndarray) -> float:
    """``bound' mult`` over finite entries of ``bound`` (``inf * 0`` counts as 0)."""
    if bound is None:
        return 0.0
    mask = np.isfinite(bound)
    return float(bound[mask] @ mult[mask])


def primal_residual(prob: QuadraticProgram, x: np.ndarray) -> float:
    """Inf-norm of the constraint violation of ``x`` (equalities, inequalities, bounds)."""
    res = 0.0
    if prob.A is not None and prob.n_eq:
        res = max(res, float(np.max(np.abs(prob.A @ x - prob.b))))
    if prob.C is not None and prob.n_in:
        cx = prob.C @ x
        res = max(res, float(np.max(np.maximum(cx - prob.u, 0.0))),
                  float(np.max(np.maximum(prob.l - cx, 0.0))))
    if prob.lb is not None and prob.n:
        res = max(res, float(np.max(np.maximum(x - prob.ub, 0.0))),
                  float(np.max(np.maximum(prob.lb - x, 0.0))))
    return res


def dual_residual(prob: QuadraticProgram, x: np.ndarray, y: Optional[np.ndarray],
                  z: Optional[np.ndarray], z_box: Optional[np.ndarray]) -> float:
    """Inf-norm of ``P x + q + A'y + C'z + z_box``."""
    g = prob.P @ x + prob.q
    if prob.n_eq and y is not None:
        g = g + prob.A.T @ y
    if prob.n_in and z is not None:
        g = g + prob.C.T @ z
    if z_box is not None:
        g = g + z_box
    return float(np.max(np.abs(g))) if g.size else 0.0


def duality_gap(prob: QuadraticProgram, x: np.ndarray, y: Optional[np.ndarray],
                z: Optional[np.ndarray], z_box: Optional[np.ndarray]) -> float:
    """qpbenchmark's duality gap ``|x'Px + q'x + b'y + u'z+ + l'z- + ub'z_box+ + lb'z_box-|``.

    This is qpsolvers' ``Solution.duality_gap`` with ``G = [C; -C]``, ``h = [u; -l]``
    rewritten for two-sided rows; only finite bounds contribute.
    """
    gap = float(x @ (prob.P @ x) + prob.q @ x)
    if prob.n_eq and y is not None:
        gap += float(prob.b @ y)
    if prob.n_in and z is not None:
        gap += _dot_finite(prob.u, np.maximum(z, 0.0)) + _dot_finite(prob.l, np.minimum(z, 0.0))
    if z_box is not None and prob.lb is not None:
        gap += _dot_finite(prob.ub, np.maximum(z_box, 0.0))
        gap += _dot_finite(prob.lb, np.minimum(z_box, 0.0))
    return abs(gap)


@dataclass(frozen=True, eq=False)
class QPSolution:
    """Result of a QP solve.

    Attributes
    ----------
    x : (n,) primal solution, ``None`` when ``found`` is False.
    y : (n_eq,) equality duals; ``z`` : (n_in,) duals of the rows of C;
        ``z_box`` : (n,) bound duals (``None`` if the problem has no bounds). Sign convention in
        the module docstring. ``None`` when not found (or when the solver gives no duals).
    status : :class:`QPStatus`.
    found : True iff ``x`` is usable (status solved / solved_inaccurate and ``x`` NaN-free).
    objective : ``1/2 x'Px + q'x`` at ``x`` (computed lazily; NaN when not found).
    iterations : solver iterations (-1 when the solver does not report them).
    setup_time, solve_time : seconds spent in solver setup / (re)build and in the solve call.
    solver : name of the backend, e.g. ``"osqp"`` or ``"qpsolvers:clarabel"``.
    primal_residual, dual_residual, duality_gap : computed lazily (on first access) by the layer
        from the problem data at solve time; ``inf`` when not found.
    """

    x: Optional[np.ndarray]
    y: Optional[np.ndarray]
    z: Optional[np.ndarray]
    z_box: Optional[np.ndarray]
    status: QPStatus
    iterations: int = -1
    setup_time: float = 0.0
    solve_time: float = 0.0
    solver: str = ""
    info: Any = field(default=None, repr=False)
    _problem: Optional[ProblemSource] = field(default=None, repr=False)

    @property
    def found(self) -> bool:
        """True iff ``x`` is usable."""
        return self.x is not None and self.status in _USABLE

    @cached_property
    def problem(self) -> Optional[QuadraticProgram]:
        """Problem data this solution was computed for."""
        src = self._problem
        if src is None or isinstance(src, QuadraticProgram):
            return src
        return src()

    @cached_property
    def objective(self) -> float:
        """Objective value ``1/2 x'Px + q'x`` at ``x`` (no constant term)."""
        if not self.found or self.problem is None:
            return float("nan")
        return self.problem.objective(self.x)

    @cached_property
    def primal_residual(self) -> float:
        """Inf-norm of the constraint violation of ``x``."""
        if not self.found or self.problem is None:
            return float("inf")
        return primal_residual(self.problem, self.x)

    @cached_property
    def dual_residual(self) -> float:
        """Inf-norm of ``P x + q + A'y + C'z + z_box``."""
        if not self.found or self.problem is None or not self._has_duals():
            return float("inf")
        return dual_residual(self.problem, self.x, self.y, self.z, self.z_box)

    @cached_property
    def duality_gap(self) -> float:
        """qpbenchmark's duality gap (see :func:`duality_gap`)."""
        if not self.found or self.problem is None or not self._has_duals():
            return float("inf")
        return duality_gap(self.problem, self.x, self.y, self.z, self.z_box)

    def _has_duals(self) -> bool:
        prob = self.problem
        return not ((prob.n_eq and self.y is None) or (prob.n_in and self.z is None)
                    or (prob.lb is not None and self.z_box is None))


def failed(status: QPStatus, solver: str, problem: Optional[ProblemSource] = None,
           iterations: int = -1, setup_time: float = 0.0, solve_time: float = 0.0,
           info: Any = None) -> QPSolution:
    """Solution object for a solve that gave no usable ``x``."""
    if status in _USABLE:
        status = QPStatus.ERROR
    return QPSolution(None, None, None, None, status, iterations, setup_time, solve_time,
                      solver, info, problem)


def make_solution(x: Optional[np.ndarray], y: Optional[np.ndarray], z: Optional[np.ndarray],
                  z_box: Optional[np.ndarray], status: QPStatus, solver: str,
                  problem: Optional[ProblemSource], iterations: int = -1,
                  setup_time: float = 0.0, solve_time: float = 0.0,
                  info: Any = None) -> QPSolution:
    """Solution object; downgrades to a failure when ``x`` is missing or not finite.

    This is on the persistent handles' hot path: the finiteness screen is one dot product and
    the frozen dataclass is filled through ``__dict__`` (same result as the constructor).
    """
    usable = status is QPStatus.SOLVED or status is QPStatus.SOLVED_INACCURATE
    if not usable or x is None or not (x.dot(x) < _INF or np.isfinite(x).all()):
        if usable:
            status = QPStatus.ERROR
        return failed(status, solver, problem, iterations, setup_time, solve_time, info)
    sol = object.__new__(QPSolution)
    sol.__dict__.update(x=x, y=y, z=z, z_box=z_box, status=status, iterations=iterations,
                        setup_time=setup_time, solve_time=solve_time, solver=solver,
                        info=info, _problem=problem)
    return sol
