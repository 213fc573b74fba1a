"""qpsolvers' own test problems (``qpsolvers.problems``, shipped with the package) in this layer's
form, with their reference solutions where qpsolvers gives one (not a test module).

qpsolvers states them as ``min 1/2 x'Px + q'x  s.t.  Gx <= h, Ax = b, lb <= x <= ub``; here
``G`` becomes rows of ``C`` with ``l = -inf``, ``u = h``. Two more problems qpsolvers' suite uses
as failure cases are written out: an infeasible one and an unbounded one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import qpsolvers.problems as qpp

from shoulder_opt.qp import QuadraticProgram

NAMES = ("qpsut01", "qpsut02", "qpsut03", "qpsut04", "qpsut05", "qptest", "qpgurdu", "qpgurabs", "qpgureq")


@dataclass(frozen=True)
class PortedProblem:
    name: str
    problem: QuadraticProgram
    x: np.ndarray | None  # reference primal solution (None: qpsolvers gives none)
    expect: str = "solved"  # solved / primal_infeasible / dual_infeasible


def _convert(qp) -> QuadraticProgram:
    kw = {}
    if qp.G is not None:
        kw.update(C=qp.G, l=np.full(qp.G.shape[0], -np.inf), u=qp.h)
    if qp.A is not None:
        kw.update(A=qp.A, b=qp.b)
    if qp.lb is not None or qp.ub is not None:
        kw.update(lb=qp.lb, ub=qp.ub)
    return QuadraticProgram(qp.P, qp.q, **kw)


def problems() -> list:
    out = []
    for name in NAMES:
        qp, sol = getattr(qpp, f"get_{name}")()
        out.append(PortedProblem(name, _convert(qp), None if sol.x is None else np.asarray(sol.x)))
    # x_1 >= 1 and x_1 <= 0: infeasible; a zero curvature direction with a descent: unbounded
    out.append(
        PortedProblem(
            "infeasible",
            QuadraticProgram(
                np.eye(2), np.ones(2), C=np.array([[1.0, 0.0], [1.0, 0.0]]), l=[1.0, -np.inf], u=[np.inf, 0.0]
            ),
            None,
            "primal_infeasible",
        )
    )
    out.append(
        PortedProblem(
            "unbounded",
            QuadraticProgram(np.diag([1.0, 0.0]), np.array([0.0, -1.0]), C=np.array([[1.0, 0.0]]), l=[-1.0], u=[1.0]),
            None,
            "dual_infeasible",
        )
    )
    return out
