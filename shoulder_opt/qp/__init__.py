"""Solver-agnostic QP layer: one problem description, any solver, a persistent handle.

>>> from shoulder_opt.qp import QuadraticProgram, solve, make_solver
>>> qp = QuadraticProgram(P, q, C=C, l=l, u=u)          # doctest: +SKIP
>>> sol = solve(qp, "osqp", eps_abs=1e-8)                # doctest: +SKIP
>>> h = make_solver(qp, "proxqp"); h.update(q=q2); h.solve()   # doctest: +SKIP

Dual sign convention: Lagrangian ``1/2x'Px + q'x + y'(Ax-b) + z'(Cx) + z_box'x``; ``z >= 0``
on active upper bounds, ``z <= 0`` on active lower bounds (OSQP's). When ``found`` is False
the solution's ``x`` (and duals) are ``None``.
"""

from shoulder_opt.qp.parametric import ParametricSolver
from shoulder_opt.qp.problem import QuadraticProgram
from shoulder_opt.qp.registry import (
    SolverSetupError,
    available_solvers,
    make_solver,
    solve,
)
from shoulder_opt.qp.solution import QPSolution, QPStatus

__all__ = [
    "ParametricSolver",
    "QPSolution",
    "QPStatus",
    "QuadraticProgram",
    "SolverSetupError",
    "available_solvers",
    "make_solver",
    "solve",
]
