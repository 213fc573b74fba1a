"""Solution of a QP, verified by the layer against its accuracy contract.

Dual sign convention (the same for every backend; OSQP's convention)::

    L(x, y, z, z_box) = 1/2 x'Px + q'x + y'(Ax - b) + z'(Cx) + z_box'x

so at a KKT point ``P x + q + A'y + C'z + z_box = 0`` and, for each inequality row / bound,
``z_i >= 0`` when the upper side is active, ``z_i <= 0`` when the lower side is active, and
``z_i = 0`` when the row is inactive. ``y`` has any sign.

After every solve the layer computes the primal residual, dual residual and duality gap itself
(:mod:`shoulder_opt.qp.contract`) and sets ``status=solved`` (``found=True``) only when they meet
the contract asked for. A solver that claims success without meeting it gives
``status=solved_inaccurate``, ``found=False``, with ``x`` and the duals still there (best effort,
residuals filled in). Every other status has ``x = y = z = z_box = None``, ``objective`` NaN and
residuals ``inf``.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from shoulder_opt._validation import real_array
from shoulder_opt.errors import ProblemError
from shoulder_opt.qp.contract import problem_residuals
from shoulder_opt.qp.problem import QuadraticProgram


class QPStatus(str, enum.Enum):
    """Outcome of a QP solve; ``.ok`` is True only for ``solved`` (contract met)."""

    SOLVED = "solved"
    SOLVED_INACCURATE = "solved_inaccurate"
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    NON_CONVEX = "non_convex"
    MAX_ITER = "max_iter"
    TIME_LIMIT = "time_limit"
    ERROR = "error"

    def __str__(self) -> str:
        return self.value

    @property
    def ok(self) -> bool:
        """True iff the solve met the accuracy contract (status ``solved``)."""
        return self is QPStatus.SOLVED


_INF = float("inf")
_NAN = float("nan")

ProblemSource = QuadraticProgram | Callable[[], QuadraticProgram]


def _checked_point(
    prob: QuadraticProgram, x: Any, y: Any, z: Any, z_box: Any
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """``x`` (n,), ``y`` (n_eq,), ``z`` (n_in,), ``z_box`` (n,) (each but ``x`` may be None) as
    real float64 arrays of their lengths, or ProblemError naming the one that is not (the residual
    kernel reads by the problem's sizes: a shorter array was read past its end)."""
    if not isinstance(prob, QuadraticProgram):
        raise ProblemError(f"prob must be a QuadraticProgram, got {type(prob).__name__}")

    def vector(name: str, value: Any, size: int) -> np.ndarray:
        arr = real_array(value, name, f"({size},)", "1", ProblemError)
        if arr.shape != (size,):
            raise ProblemError(f"{name} must have shape ({size},), got shape {arr.shape}")
        return arr

    duals = [
        None if v is None else vector(k, v, m)
        for k, v, m in (("y", y, prob.n_eq), ("z", z, prob.n_in), ("z_box", z_box, prob.n))
    ]
    return vector("x", x, prob.n), duals[0], duals[1], duals[2]


def primal_residual(prob: QuadraticProgram, x: np.ndarray) -> float:
    """Inf-norm of the constraint violation of ``x`` (equalities, inequalities, bounds)."""
    return float(problem_residuals(prob, *_checked_point(prob, x, None, None, None))[0])


def dual_residual(
    prob: QuadraticProgram, x: np.ndarray, y: np.ndarray | None, z: np.ndarray | None, z_box: np.ndarray | None
) -> float:
    """Inf-norm of ``P x + q + A'y + C'z + z_box`` and of the duals' sign violations."""
    return float(problem_residuals(prob, *_checked_point(prob, x, y, z, z_box))[2])


def duality_gap(
    prob: QuadraticProgram, x: np.ndarray, y: np.ndarray | None, z: np.ndarray | None, z_box: np.ndarray | None
) -> float:
    """qpbenchmark's duality gap ``|x'Px + q'x + b'y + u'z+ + l'z- + ub'z_box+ + lb'z_box-|``.

    This is qpsolvers' ``Solution.duality_gap`` with ``G = [C; -C]``, ``h = [u; -l]``
    rewritten for two-sided rows; only finite bounds contribute.
    """
    return float(problem_residuals(prob, *_checked_point(prob, x, y, z, z_box))[4])


@dataclass(frozen=True, eq=False)
class QPSolution:
    """Result of a QP solve.

    Attributes
    ----------
    x : (n,) primal solution; ``None`` unless ``status`` is ``solved`` or ``solved_inaccurate``.
    y : (n_eq,) equality duals; ``z`` : (n_in,) duals of the rows of C;
        ``z_box`` : (n,) bound duals (``None`` if the problem has no bounds). Sign convention in
        the module docstring.
    status : :class:`QPStatus`.
    found : True iff ``status`` is ``solved``: the layer's residuals meet the contract.
    objective : ``1/2 x'Px + q'x`` at ``x`` (NaN without ``x``).
    iterations : solver iterations (-1 when the solver does not report them).
    setup_time, solve_time : seconds spent in solver setup / (re)build and in the solve call.
    solver : name of the backend, e.g. ``"osqp"`` or ``"qpsolvers:clarabel"``.
    primal_residual, dual_residual, duality_gap : the layer's residuals
        (:mod:`shoulder_opt.qp.contract`) computed at solve time; ``inf`` without ``x``.
    """

    x: np.ndarray | None
    y: np.ndarray | None
    z: np.ndarray | None
    z_box: np.ndarray | None
    status: QPStatus
    iterations: int = -1
    setup_time: float = 0.0
    solve_time: float = 0.0
    solver: str = ""
    info: Any = field(default=None, repr=False)
    primal_residual: float = _INF
    dual_residual: float = _INF
    duality_gap: float = _INF
    objective: float = _NAN
    source: ProblemSource | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        # read-only: the handle keeps x and the duals as the next warm start (a caller writing
        # into them changed the next solve, and a 'found' solution's x could be NaN)
        for name in ("x", "y", "z", "z_box"):
            value = getattr(self, name)
            if isinstance(value, np.ndarray) and value.flags.writeable:
                value.flags.writeable = False

    @property
    def found(self) -> bool:
        """True iff the solve met the accuracy contract (``status == solved``)."""
        return self.status is QPStatus.SOLVED

    @cached_property
    def problem(self) -> QuadraticProgram | None:
        """Problem data this solution was computed for."""
        src = self.source
        if src is None or isinstance(src, QuadraticProgram):
            return src
        return src()


def failed(
    status: QPStatus,
    solver: str,
    problem: ProblemSource | None = None,
    iterations: int = -1,
    setup_time: float = 0.0,
    solve_time: float = 0.0,
    info: Any = None,
) -> QPSolution:
    """Solution object for a solve that gave no ``x`` (a claimed success becomes ``error``)."""
    if status is QPStatus.SOLVED or status is QPStatus.SOLVED_INACCURATE:
        status = QPStatus.ERROR
    return QPSolution(None, None, None, None, status, iterations, setup_time, solve_time, solver, info, source=problem)
