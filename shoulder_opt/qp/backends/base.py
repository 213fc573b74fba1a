"""Backend descriptor shared by the backend modules."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from shoulder_opt.qp.contract import CONTRACT_SETTINGS
from shoulder_opt.qp.parametric import ParametricSolver
from shoulder_opt.qp.solution import QPSolution, QPStatus, failed

#: settings that are not part of the accuracy contract, translated where the solver has them
LIMIT_SETTINGS = ("max_iter", "time_limit", "verbose")
#: common setting names, translated per solver by :mod:`shoulder_opt.qp.registry`
COMMON_SETTINGS = CONTRACT_SETTINGS + LIMIT_SETTINGS
#: ``time_limit`` [s] given to every solver that supports one when the caller sets none: far above
#: any solve a controller or a benchmark makes (they pass their own), it only bounds a solver that
#: would otherwise not return (HiGHS's QP solver ran over 5 minutes on a 6-variable QP, ProxQP up to
#: max_iter x max_iter_in = 15 million inner iterations, in the fuzz suite: docs/robustness.md)
DEFAULT_TIME_LIMIT = 10.0
#: OSQP (every route) polishes when the requested eps_abs is below this
POLISH_BELOW = 1e-6


@dataclass(frozen=True)
class Backend:
    """How to run one solver.

    ``make(problem, settings, name, accuracy) -> ParametricSolver`` builds a handle with
    *translated* settings and the :class:`~shoulder_opt.qp.contract.Accuracy` it is checked
    against; ``translate(common) -> dict`` maps the common settings to the solver's own names:
    ``common`` always holds the four contract tolerances (defaults filled in) and those of
    ``max_iter``, ``time_limit``, ``verbose`` listed in ``supported`` that the caller gave;
    ``native_handle`` is False for backends that rebuild (or call a fixed-structure function) at
    each solve; ``extra`` is the install hint.
    """

    make: Callable[..., ParametricSolver]
    translate: Callable[[dict[str, Any]], dict[str, Any]]
    supported: tuple = LIMIT_SETTINGS
    extra: str = ""
    native_handle: bool = True
    description: str = ""


def rename(mapping: dict[str, tuple]) -> Callable[[dict[str, Any]], dict[str, Any]]:
    """Translator that renames each common key to one or more solver keys."""

    def translate(common: dict[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in common.items():
            for target in mapping.get(key, ()):
                out[target] = value
        return out

    return translate


def stack_rows(blocks: list, n: int) -> tuple:
    """Stack row blocks into one CSC matrix and map each block's data into the stacked data.

    ``blocks`` is a list of ``(key, Pattern)``, with ``(key, None)`` meaning an ``n x n``
    identity block. Returns ``(stacked, pos)`` where ``stacked`` is a canonical CSC matrix
    (identity entries set to 1, others 0) and ``pos[key][k]`` is the index in ``stacked.data``
    of the block's k-th pattern entry.
    """
    labelled, sizes, start = [], [], 1
    for key, pat in blocks:
        if pat is None:
            indices, indptr, shape = np.arange(n), np.arange(n + 1), (n, n)
        else:
            indices, indptr, shape = pat.indices, pat.indptr, pat.shape
        nnz = int(indices.size)
        labelled.append(sp.csc_matrix((np.arange(start, start + nnz, dtype=np.float64), indices, indptr), shape=shape))
        sizes.append((key, nnz))
        start += nnz
    if not labelled:
        return sp.csc_matrix((0, n)), {}
    stacked = sp.csc_matrix(sp.vstack(labelled, format="csc"))
    stacked.sort_indices()
    order = np.empty(stacked.nnz, dtype=np.int64)
    order[stacked.data.astype(np.int64) - 1] = np.arange(stacked.nnz)
    pos, offset = {}, 0
    for key, nnz in sizes:
        pos[key] = order[offset : offset + nnz]
        offset += nnz
    stacked.data = np.zeros(stacked.nnz)
    if any(p is None for _, p in blocks):
        key = next(k for k, p in blocks if p is None)
        stacked.data[pos[key]] = 1.0
    return stacked, pos


def guess_status(text: str) -> QPStatus:
    """Map a solver's free-text status of a failed solve to a :class:`QPStatus`."""
    t = text.lower().replace("_", " ")
    if "dual infeas" in t or "dualinfeas" in t or "unbounded" in t:
        return QPStatus.DUAL_INFEASIBLE
    if "infeas" in t or "inconsistent" in t:
        return QPStatus.PRIMAL_INFEASIBLE
    if ("iter" in t and ("max" in t or "limit" in t)) or "working set recalc" in t:
        # qpOASES: "Maximum number of working set recalculations performed." (nWSR)
        return QPStatus.MAX_ITER
    if "time" in t and ("limit" in t or "max" in t):
        return QPStatus.TIME_LIMIT
    return QPStatus.ERROR


#: HiGHS's QP solver stops an unbounded ray at |x| = 1e7 and reports "Optimal"
HIGHS_RAY_BOUND = 1e7
#: relative tolerance of the ray test of :func:`is_descent_ray` (HiGHS's point is ``x0 + t d`` with
#: ``t >= 1e7``: ``x / |x|`` is ``d`` to ``|x0| / 1e7``)
RAY_TOL = 1e-6


def is_descent_ray(prob: Any, d: np.ndarray, tol: float = RAY_TOL) -> bool:
    """Whether the unit vector ``d`` is (to ``tol``) a direction of unbounded descent of ``prob``:
    ``P d = 0`` and ``q'd < 0`` (the objective falls without bound along it), ``A d = 0``, and
    ``d`` in the recession cone of the inequalities (``C_i d <= 0`` where ``u_i`` is finite,
    ``>= 0`` where ``l_i`` is, the same for the box). ``P`` and the rows are measured relative to
    their largest entries; ``q'd`` relative to ``|q|``."""

    def big(M: Any) -> float:
        if M is None or M.shape[0] == 0:
            return 1.0
        top = float(abs(M).max()) if not sp.issparse(M) else (float(abs(M).max()) if M.nnz else 0.0)
        return top if top > 0 else 1.0

    if np.linalg.norm(prob.P @ d, np.inf) > tol * big(prob.P):
        return False
    if not float(prob.q @ d) < -tol * max(float(np.linalg.norm(prob.q)), 1e-300):
        return False
    if prob.A is not None and np.linalg.norm(prob.A @ d, np.inf) > tol * big(prob.A):
        return False
    sides = []
    if prob.C is not None:
        sides.append((np.asarray(prob.C @ d).ravel(), prob.l, prob.u, tol * big(prob.C)))
    if prob.lb is not None:
        sides.append((d, prob.lb, prob.ub, tol))
    for v, lo, hi, t in sides:
        if np.any(v[np.isfinite(hi)] > t) or np.any(v[np.isfinite(lo)] < -t):
            return False
    return True


def check_highs(sol: QPSolution) -> QPSolution:
    """HiGHS "optimal" on an unbounded QP: an ``x`` that missed the contract with some
    ``|x_i| >= 1e7`` (HiGHS's ray bound) becomes ``dual_infeasible`` when ``x / |x|`` is a ray of
    unbounded descent (:func:`is_descent_ray`); otherwise it stays ``solved_inaccurate`` (a bounded
    problem's optimum may lie that far out)."""
    if sol.status is not QPStatus.SOLVED_INACCURATE or sol.x is None:
        return sol
    x = np.asarray(sol.x, dtype=float)
    if np.max(np.abs(x), initial=0.0) < HIGHS_RAY_BOUND * (1 - 1e-9):
        return sol
    prob = sol.problem
    if prob is None or not is_descent_ray(prob, x / np.linalg.norm(x)):
        return sol
    return failed(
        QPStatus.DUAL_INFEASIBLE, sol.solver, sol.source, sol.iterations, sol.setup_time, sol.solve_time, sol.info
    )


_LIBC = ctypes.CDLL(None)


@contextlib.contextmanager
def silenced_stdout() -> Iterator[None]:
    """Send file descriptor 1 to ``/dev/null`` for the block (C libraries' banners).

    Only for solvers that print without an option to stop it (qpOASES prints its copyright
    banner whenever CasADi builds a qpOASES solver, whatever ``printLevel`` says); used around
    set-up, never around a solve.
    """
    sys.stdout.flush()
    _LIBC.fflush(None)
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        _LIBC.fflush(None)  # C's buffered stdout: out before fd 1 comes back
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)
