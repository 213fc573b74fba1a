"""Backends through :mod:`qpsolvers`: every installed solver as ``qpsolvers:<name>``.

qpsolvers solves ``min 1/2 x'Px + q'x  s.t.  Gx <= h,  Ax = b,  lb <= x <= ub``. Two-sided rows
``l <= Cx <= u`` become ``C x <= u`` (finite u) and ``-C x <= -l`` (finite l); rows with
``l == u`` become equalities. Duals are mapped back: ``z = z_upper - z_lower`` (qpsolvers'
``z >= 0``), equality-row duals go to ``z`` of those rows, ``z_box`` is already in this layer's
convention. The handle rebuilds at each solve, warm starting ``x`` (``initvals``) for solvers
that use it. qpsolvers only reports ``found``; failure statuses are read from its ``extras``
when the solver gives them, else ``error``.

``qpsolvers:proxqp`` (ProxQP's sparse backend, the layer's matrices being CSC; ``backend="dense"``
passes through): qpsolvers forwards ``max_iter`` (outer iterations) but ProxSuite's one-shot
``solve`` takes neither ``max_iter_in`` nor a time limit. The handle enforces ``time_limit`` with
:func:`~shoulder_opt.qp.backends.proxqp_backend.solve_in_runs`, the worst-case time of an outer
iteration measured once per handle by
:func:`~shoulder_opt.qp.backends.proxqp_backend.probe_outer_iteration`.
"""

from __future__ import annotations

import contextlib
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import qpsolvers
import scipy.sparse as sp

from shoulder_opt.errors import SolverError
from shoulder_opt.qp.backends import base
from shoulder_opt.qp.backends.proxqp_backend import DEFAULT_MAX_ITER, probe_outer_iteration, solve_in_runs
from shoulder_opt.qp.contract import EPS_ABS, EPS_REL, Accuracy
from shoulder_opt.qp.parametric import ParametricSolver, RebuildSolver
from shoulder_opt.qp.problem import QuadraticProgram
from shoulder_opt.qp.solution import QPStatus

#: solvers whose qpsolvers interface uses ``initvals``
_WARM = {"osqp", "proxqp", "daqp"}


def _translate(inner: str) -> Callable[[dict[str, Any]], dict[str, Any]]:
    """The contract (and limits) in ``inner``'s own names (see docs/qp.md, backend table)."""

    def translate(common: dict[str, Any]) -> dict[str, Any]:
        a, r = common["eps_abs"], common["eps_rel"]
        ga, gr = common["eps_gap_abs"], common["eps_gap_rel"]
        it, tl = common.get("max_iter"), common.get("time_limit")
        out: dict[str, Any] = {}
        if inner == "osqp":
            out.update(eps_abs=min(a, ga), eps_rel=min(r, gr), check_dualgap=True)
            if out["eps_abs"] < base.POLISH_BELOW:
                out["polishing"] = True
        elif inner in ("proxqp", "piqp"):
            out.update(eps_abs=a, eps_rel=r, check_duality_gap=True, eps_duality_gap_abs=ga, eps_duality_gap_rel=gr)
        elif inner == "clarabel":
            out.update(tol_feas=a, tol_gap_abs=ga, tol_gap_rel=gr)
        elif inner == "daqp":
            out.update(primal_tol=a, dual_tol=a)
        elif inner == "highs":
            out.update(primal_feasibility_tolerance=a, dual_feasibility_tolerance=a)
        if it is not None:
            key = {"daqp": "iter_limit", "highs": "qp_iteration_limit"}.get(inner, "max_iter")
            out[key] = int(it)
        if tl is not None:
            out["time_limit"] = float(tl)
        if "verbose" in common:
            out["verbose"] = bool(common["verbose"])
        return out

    return translate


#: common limit settings each qpsolvers route translates (the contract goes to every one)
_LIMITS = {
    "osqp": ("max_iter", "time_limit", "verbose"),
    "proxqp": ("max_iter", "time_limit", "verbose"),
    "clarabel": ("max_iter", "time_limit", "verbose"),
    "piqp": ("max_iter", "verbose"),
    "daqp": ("max_iter", "verbose"),
    "highs": ("max_iter", "time_limit", "verbose"),
    "quadprog": ("verbose",),
}


def _mat(M: Any, sparse: bool) -> Any:
    if M is None:
        return None
    # writable copies: some wrappers (daqp dense, piqp sparse: "array is not writeable") reject
    # the layer's read-only arrays
    if sparse:
        return sp.csc_matrix(M, dtype=np.float64, copy=True)
    return M.toarray() if sp.issparse(M) else np.array(M, dtype=np.float64)


def _vstack(blocks: list, sparse: bool) -> Any:
    blocks = [b for b in blocks if b is not None and b.shape[0]]
    if not blocks:
        return None
    if sparse:
        return sp.csc_matrix(sp.vstack(blocks, format="csc"))
    return np.vstack(blocks)


def _failure_status(inner: str, extras: dict[str, Any], caught: list) -> QPStatus:
    """Status of a failed qpsolvers solve from what the wrapper kept.

    ``extras["info"].status`` (ProxQP, PIQP, OSQP) or ``extras["status"]`` (Clarabel) name the
    outcome. qpsolvers' quadprog wrapper swallows exactly one ValueError silently, quadprog's
    "constraints are inconsistent, no solution!": no warning means primal infeasible. DAQP's exit
    flag and HiGHS's model status are not kept by qpsolvers: ``error``.
    """
    info = extras.get("info") if extras else None
    text = getattr(info, "status", None) if info is not None else None
    if text is None and extras:
        text = extras.get("status")
    if text is not None:
        return base.guess_status(str(text))
    if inner == "quadprog" and not caught:
        return QPStatus.PRIMAL_INFEASIBLE
    return QPStatus.ERROR


def _unbounded_below(exc: Exception, prob: QuadraticProgram) -> bool:
    """True when ``exc`` is qpsolvers' ``ProblemError("problem is unbounded below ...")`` and
    the problem has a checked unbounded ray.

    qpsolvers' unconstrained shortcut (Clarabel's wrapper) solves ``P x = -q`` with scipy's
    ``lsqr`` at its default tolerance and raises that error when ``|P x + q| > 1e-8``, which also
    happens on some positive definite ``P``. The claim is therefore checked here: for an
    unconstrained QP, ``d = -(P x + q)`` with ``x`` the least-squares solution lies in the
    null space of ``P`` and has ``q'd = -|d|^2``; scaled to ``|d|_inf = 1`` it is accepted when
    ``|P d|_inf <= EPS_REL * max(1, |P|_max)`` and ``q'd < -EPS_ABS * max(1, |q|_inf)``.
    """
    if not isinstance(exc, qpsolvers.ProblemError) or "unbounded below" not in str(exc):
        return False
    if prob.n_eq or prob.n_in or prob.lb is not None:
        return False
    P = prob.P.toarray() if not isinstance(prob.P, np.ndarray) else prob.P
    x = np.linalg.lstsq(P, -prob.q, rcond=None)[0]
    d = -(P @ x + prob.q)
    size = float(np.abs(d).max(initial=0.0))
    if size == 0.0:
        return False
    d = d / size
    p_scale = max(1.0, float(np.abs(P).max(initial=0.0)))
    q_scale = max(1.0, float(np.abs(prob.q).max(initial=0.0)))
    return bool(np.abs(P @ d).max() <= EPS_REL * p_scale and prob.q @ d < -EPS_ABS * q_scale)


def solve_once(prob: QuadraticProgram, settings: dict[str, Any], initvals: np.ndarray | None, inner: str) -> tuple:
    """One qpsolvers solve of ``prob`` with ``inner`` (a qpsolvers solver name).

    Returns the raw answer ``(x, y, z, z_box, status, iterations, setup_time, solve_time,
    info)`` in the layer's convention, for :meth:`ParametricSolver._finish`.
    """
    t0 = time.perf_counter()
    try:
        sparse = inner in qpsolvers.sparse_solvers
        P = _mat(prob.P, sparse)
        C = _mat(prob.C, sparse)
        A = _mat(prob.A, sparse)
        up = lo = eq = np.zeros(0, dtype=np.int64)
        l_in = u_in = np.zeros(0)
        if prob.l is not None and prob.u is not None:  # given exactly when C is
            l_in, u_in = prob.l, prob.u
            is_eq = (l_in == u_in) & np.isfinite(u_in)
            up = np.flatnonzero(np.isfinite(u_in) & ~is_eq)
            lo = np.flatnonzero(np.isfinite(l_in) & ~is_eq)
            eq = np.flatnonzero(is_eq)
        G = _vstack([C[up] if up.size else None, -C[lo] if lo.size else None], sparse)
        h = np.concatenate([u_in[up], -l_in[lo]]) if G is not None else None
        A_all = _vstack([A, C[eq] if eq.size else None], sparse)
        b_all = None
        if A_all is not None:
            b_all = np.concatenate([prob.b if prob.n_eq else [], l_in[eq] if eq.size else []])
        lb = None if prob.lb is None else np.array(prob.lb)  # writable copies: some solvers
        ub = None if prob.ub is None else np.array(prob.ub)  # reject read-only buffers
        qp = qpsolvers.Problem(P, np.array(prob.q), G, h, A_all, b_all, lb, ub)
        settings = dict(settings)
        verbose = bool(settings.pop("verbose", False))
        if inner == "highs":
            settings.setdefault("output_flag", verbose)
        setup_time = time.perf_counter() - t0
        t1 = time.perf_counter()
        # HiGHS prints its banner when the first Highs object of the process is built, before
        # qpsolvers can pass output_flag: silence fd 1 around a quiet HiGHS call
        # (and OSQP 1.1 prints a polishing note whatever verbose says)
        noisy = inner == "highs" or (inner == "osqp" and settings.get("polishing"))
        quiet = base.silenced_stdout() if noisy and not verbose else contextlib.nullcontext()
        with warnings.catch_warnings(record=True) as caught, quiet:
            warnings.simplefilter("always")
            sol = qpsolvers.solve_problem(
                qp, inner, initvals=initvals if inner in _WARM else None, verbose=verbose, **settings
            )
        solve_time = time.perf_counter() - t1
    except Exception as exc:  # noqa: BLE001 - solver failures must not escape
        status = QPStatus.DUAL_INFEASIBLE if _unbounded_below(exc, prob) else QPStatus.ERROR
        return (None, None, None, None, status, -1, 0.0, time.perf_counter() - t0, exc)
    if not sol.found or sol.x is None:
        caught = [w for w in caught if "warm-start" not in str(w.message)]
        status = _failure_status(inner, sol.extras, caught)
        return (None, None, None, None, status, -1, setup_time, solve_time, sol.extras)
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
    return (np.array(sol.x), y, z, z_box, QPStatus.SOLVED, -1, setup_time, solve_time, sol.extras)


class ProxQPRuns:
    """``qpsolvers:proxqp`` one-shot solves within the layer's ``time_limit`` (see the module
    docstring): :func:`solve_once` in runs of growing ``max_iter``, all from the same start."""

    def __init__(self) -> None:
        #: worst-case time of one outer iteration [s], probed on the first solve; None before
        self.outer_time: float | None = None

    def __call__(self, prob: QuadraticProgram, settings: dict[str, Any], initvals: np.ndarray | None) -> tuple:
        """:func:`solve_once`'s answer; status ``time_limit`` when the limit, not ProxQP, ended it."""
        t0 = time.perf_counter()
        sets = dict(settings)
        time_limit = float(sets.pop("time_limit", base.DEFAULT_TIME_LIMIT))
        max_iter = int(sets.pop("max_iter", DEFAULT_MAX_ITER))
        probe = 0.0
        if self.outer_time is None:
            self.outer_time = probe_outer_iteration(prob, sets.get("backend", "sparse") != "dense", split_rows=True)
            probe = time.perf_counter() - t0

        def run(k: int) -> tuple[tuple, bool]:
            out = solve_once(prob, {**sets, "max_iter": k}, initvals, "proxqp")
            return out, out[4] is QPStatus.MAX_ITER

        out, timed_out, self.outer_time = solve_in_runs(run, max(time_limit - probe, 1e-9), max_iter, self.outer_time)
        solve_time = time.perf_counter() - t0 - probe - out[6]
        if timed_out:
            return (None, None, None, None, QPStatus.TIME_LIMIT, -1, out[6] + probe, solve_time, out[8])
        return (*out[:6], out[6] + probe, solve_time, out[8])


#: 1-variable QP every solver sets up (to tell rejected settings from solver failures)
_PROBE = QuadraticProgram(
    np.eye(1), np.zeros(1), C=np.eye(1), l=-np.ones(1), u=np.ones(1), lb=-np.ones(1), ub=np.ones(1)
)
#: (solver, repr(settings)) -> rejection message or None, so each settings set is tried once
_CHECKED: dict[tuple, str | None] = {}


def check_settings(inner: str, name: str, settings: dict[str, Any]) -> None:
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
        info = solve_once(_PROBE, settings, None, inner)[-1]
        exc = info if isinstance(info, BaseException) else None
        _CHECKED[key] = None if exc is None else f"{type(exc).__name__}: {exc}"
    if _CHECKED[key] is not None:
        raise SolverError(
            f"{name}: setting(s) {sorted(settings)} rejected (the solver also "
            f"fails on a trivial QP with them): {_CHECKED[key]}"
        )


def _backend(inner: str) -> base.Backend:
    def make(problem: QuadraticProgram, settings: dict[str, Any], name: str, accuracy: Accuracy) -> ParametricSolver:
        if inner == "proxqp":  # time_limit: the handle's (ProxQPRuns), not a ProxSuite keyword
            check_settings(inner, name, {k: v for k, v in settings.items() if k != "time_limit"})
            return RebuildSolver(problem, settings, name, ProxQPRuns(), accuracy)
        check_settings(inner, name, settings)

        def one_shot(prob, sets, x0):
            return solve_once(prob, sets, x0, inner)

        return RebuildSolver(
            problem, settings, name, one_shot, accuracy, post=base.check_highs if inner == "highs" else None
        )

    return base.Backend(
        make=make,
        translate=_translate(inner),
        supported=_LIMITS.get(inner, ()),
        extra="pip install shoulder_opt[solvers]",
        native_handle=False,
        description=f"{inner} through qpsolvers (rebuilt each solve)",
    )


BACKENDS = {f"qpsolvers:{name}": _backend(name) for name in qpsolvers.available_solvers}
