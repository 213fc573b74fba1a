"""Backends through :mod:`qpsolvers`: every installed solver as ``qpsolvers:<name>``.

qpsolvers solves ``min 1/2 x'Px + q'x  s.t.  Gx <= h,  Ax = b,  lb <= x <= ub``. Two-sided rows
``l <= Cx <= u`` become ``C x <= u`` (finite u) and ``-C x <= -l`` (finite l); rows with
``l == u`` become equalities. Duals are mapped back: ``z = z_upper - z_lower`` (qpsolvers'
``z >= 0``), equality-row duals go to ``z`` of those rows, ``z_box`` is already in this layer's
convention. The handle rebuilds at each solve, warm starting ``x`` (``initvals``) for solvers
that use it. qpsolvers only reports ``found``; failure statuses are read from its ``extras``
when the solver gives them, else ``error``.
"""

from __future__ import annotations

import time
import warnings
from typing import Any, Dict, Optional

import numpy as np
import qpsolvers
import scipy.sparse as sp

from shoulder_opt.errors import SolverError
from shoulder_opt.qp.backends.base import Backend, check_highs, guess_status, rename
from shoulder_opt.qp.parametric import ParametricSolver, RebuildSolver
from shoulder_opt.qp.problem import QuadraticProgram
from shoulder_opt.qp.solution import QPSolution, QPStatus, failed, make_solution

#: solvers whose qpsolvers interface uses ``initvals``
_WARM = {"osqp", "proxqp", "daqp"}

_TRANSLATIONS = {
    "osqp": {"eps_abs": ("eps_abs",), "eps_rel": ("eps_rel",), "max_iter": ("max_iter",),
             "time_limit": ("time_limit",)},
    "proxqp": {"eps_abs": ("eps_abs",), "eps_rel": ("eps_rel",), "max_iter": ("max_iter",)},
    "clarabel": {"eps_abs": ("tol_feas", "tol_gap_abs"), "eps_rel": ("tol_gap_rel",),
                 "max_iter": ("max_iter",), "time_limit": ("time_limit",)},
    "piqp": {"eps_abs": ("eps_abs",), "eps_rel": ("eps_rel",), "max_iter": ("max_iter",)},
    "daqp": {"eps_abs": ("primal_tol",), "max_iter": ("iter_limit",)},
    "highs": {"eps_abs": ("primal_feasibility_tolerance", "dual_feasibility_tolerance"),
              "max_iter": ("qp_iteration_limit",), "time_limit": ("time_limit",)},
    "quadprog": {},
}


def _mat(M: Any, sparse: bool) -> Any:
    if M is None:
        return None
    if sparse:
        return sp.csc_matrix(M)
    # a writable copy: some wrappers (daqp) reject the layer's read-only arrays
    return M.toarray() if sp.issparse(M) else np.array(M, dtype=np.float64)


def _vstack(blocks: list, sparse: bool) -> Any:
    blocks = [b for b in blocks if b is not None and b.shape[0]]
    if not blocks:
        return None
    if sparse:
        return sp.csc_matrix(sp.vstack(blocks, format="csc"))
    return np.vstack(blocks)


def solve_once(prob: QuadraticProgram, settings: Dict[str, Any], initvals: Optional[np.ndarray],
               name: str, inner: str) -> QPSolution:
    """One qpsolvers solve of ``prob`` with ``inner`` (a qpsolvers solver name)."""
    t0 = time.perf_counter()
    try:
        sparse = inner in qpsolvers.sparse_solvers
        P = _mat(prob.P, sparse)
        C = _mat(prob.C, sparse)
        A = _mat(prob.A, sparse)
        up = lo = eq = np.zeros(0, dtype=np.int64)
        if prob.n_in:
            is_eq = (prob.l == prob.u) & np.isfinite(prob.u)
            up = np.flatnonzero(np.isfinite(prob.u) & ~is_eq)
            lo = np.flatnonzero(np.isfinite(prob.l) & ~is_eq)
            eq = np.flatnonzero(is_eq)
        G = _vstack([C[up] if up.size else None, -C[lo] if lo.size else None], sparse)
        h = np.concatenate([prob.u[up], -prob.l[lo]]) if G is not None else None
        A_all = _vstack([A, C[eq] if eq.size else None], sparse)
        b_all = None
        if A_all is not None:
            b_all = np.concatenate([prob.b if prob.n_eq else [], prob.l[eq] if eq.size else []])
        lb = None if prob.lb is None else np.array(prob.lb)  # writable copies: some solvers
        ub = None if prob.ub is None else np.array(prob.ub)  # reject read-only buffers
        qp = qpsolvers.Problem(P, np.array(prob.q), G, h, A_all, b_all, lb, ub)
        settings = dict(settings)
        verbose = bool(settings.pop("verbose", False))
        if inner == "highs":
            settings.setdefault("output_flag", verbose)
        setup_time = time.perf_counter() - t0
        t1 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = qpsolvers.solve_problem(qp, inner, initvals=initvals if inner in _WARM
                                          else None, verbose=verbose, **settings)
        solve_time = time.perf_counter() - t1
    except Exception as exc:  # noqa: BLE001 - solver failures must not escape
        return failed(QPStatus.ERROR, name, prob, solve_time=time.perf_counter() - t0, info=exc)
    if not sol.found or sol.x is None:
        status = guess_status(repr(sol.extras)) if sol.extras else QPStatus.ERROR
        return failed(status, name, prob, setup_time=setup_time, solve_time=solve_time,
                      info=sol.extras)
    n_up, n_eq = up.size, prob.n_eq
    y = z = None
    if (n_eq + eq.size == 0 or sol.y is not None) and (G is None or sol.z is not None):
        y_all = np.zeros(0) if sol.y is None else np.asarray(sol.y)
        z_ineq = np.zeros(0) if sol.z is None else np.asarray(sol.z)
        y = np.array(y_all[:n_eq])
        z = np.zeros(prob.n_in)
        z[eq] = y_all[n_eq:]
        z[up] += z_ineq[:n_up]
        z[lo] -= z_ineq[n_up:]
    z_box = None
    if prob.lb is not None and sol.z_box is not None:
        z_box = np.array(sol.z_box)
    out = make_solution(np.array(sol.x), y, z, z_box, QPStatus.SOLVED, name, prob,
                        -1, setup_time, solve_time, sol.extras)
    return check_highs(out) if inner == "highs" else out


#: 1-variable QP every solver sets up (to tell rejected settings from solver failures)
_PROBE = QuadraticProgram(np.eye(1), np.zeros(1), C=np.eye(1), l=-np.ones(1), u=np.ones(1),
                          lb=-np.ones(1), ub=np.ones(1))
#: (solver, repr(settings)) -> rejection message or None, so each settings set is tried once
_CHECKED: Dict[tuple, Optional[str]] = {}


def check_settings(inner: str, name: str, settings: Dict[str, Any]) -> None:
    """Raise :class:`SolverError` when ``inner`` rejects ``settings`` on a trivial QP.

    The handle rebuilds at each solve, so without this a misspelt setting would only show as
    ``status=error`` at every solve. qpsolvers' HiGHS and PIQP wrappers ignore unknown names.
    """
    if not settings:
        return
    key = (inner, repr(sorted(settings.items(), key=lambda kv: kv[0])))
    if key not in _CHECKED:
        if len(_CHECKED) > 256:
            _CHECKED.clear()
        sol = solve_once(_PROBE, settings, None, name, inner)
        exc = sol.info if isinstance(sol.info, BaseException) else None
        _CHECKED[key] = None if exc is None else f"{type(exc).__name__}: {exc}"
    if _CHECKED[key] is not None:
        raise SolverError(f"{name}: setting(s) {sorted(settings)} rejected (the solver also "
                          f"fails on a trivial QP with them): {_CHECKED[key]}")


def _backend(inner: str) -> Backend:
    def make(problem: QuadraticProgram, settings: Dict[str, Any],
             name: str) -> ParametricSolver:
        check_settings(inner, name, settings)

        def one_shot(prob, sets, x0):
            return solve_once(prob, sets, x0, name, inner)
        return RebuildSolver(problem, settings, name, one_shot)

    table = dict(_TRANSLATIONS.get(inner, {}))
    table["verbose"] = ("verbose",)
    return Backend(make=make, translate=rename(table), supported=tuple(table),
                   extra="pip install shoulder_opt[solvers]", native_handle=False,
                   description=f"{inner} through qpsolvers (rebuilt each solve)")


BACKENDS = {f"qpsolvers:{name}": _backend(name) for name in qpsolvers.available_solvers}
