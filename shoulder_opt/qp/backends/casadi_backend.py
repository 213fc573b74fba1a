"""Backends through CasADi's ``conic`` QP interface: ``casadi:<plugin>``.

CasADi solves ``min 1/2 x'Hx + g'x  s.t.  lba <= a x <= uba,  lbx <= x <= ubx``; the layer stacks
``a = [A; C]`` (equalities as ``lba = uba = b``). CasADi's multipliers ``lam_a``/``lam_x`` follow
this layer's convention (positive on an active upper bound). The ``conic`` Function depends only
on the sparsity patterns, so the handle builds it once and calls it with new values, warm
starting ``x0``, ``lam_a0`` and ``lam_x0`` from the previous solution.

Plugins checked to work on a smoke test: ``qpoases``, ``osqp``, ``qrqp``, ``proxqp``, ``daqp``,
``highs``. Left out: ``hpipm`` (needs an OCP structure, rejects general ``a``), ``superscs``
(returned a wrong optimum on the smoke test), ``ipqp`` (hit max_iter on a 2-variable QP),
``cbc``/``clp`` (LP solvers), ``fatrop``/``nlpsol`` (need extra structure/options).

``casadi:proxqp``: CasADi's ProxQP interface forwards ``max_iter`` (outer iterations) but neither
``max_iter_in`` nor a time limit, and builds a new ProxQP solver at each call (no warm start). The
handle enforces ``time_limit`` with :func:`~shoulder_opt.qp.backends.proxqp_backend.solve_in_runs`:
one ``conic`` Function per ``max_iter`` it runs (building one takes ~0.2 ms), the worst-case time
of an outer iteration measured once per handle by
:func:`~shoulder_opt.qp.backends.proxqp_backend.probe_outer_iteration` (counted in the set-up time).
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from shoulder_opt.qp.backends.base import (
    DEFAULT_TIME_LIMIT,
    POLISH_BELOW,
    Backend,
    check_highs,
    guess_status,
    silenced_stdout,
    stack_rows,
)
from shoulder_opt.qp.backends.proxqp_backend import DEFAULT_MAX_ITER, probe_outer_iteration, solve_in_runs
from shoulder_opt.qp.contract import Accuracy
from shoulder_opt.qp.parametric import ParametricSolver
from shoulder_opt.qp.problem import QuadraticProgram
from shoulder_opt.qp.solution import QPSolution, QPStatus, failed

PLUGINS = ("qpoases", "osqp", "qrqp", "proxqp", "daqp", "highs")

_QUIET: dict[str, dict[str, Any]] = {
    "qpoases": {"printLevel": "none"},
    "osqp": {"osqp": {"verbose": False}},
    "qrqp": {"print_iter": False, "print_header": False, "print_info": False},
    "highs": {"highs": {"output_flag": False}},
    "proxqp": {"proxqp": {"verbose": False}},
    "daqp": {},
}


def _translate(plugin: str):
    def translate(common: dict[str, Any]) -> dict[str, Any]:
        eps, rel = common["eps_abs"], common["eps_rel"]
        gap_abs, gap_rel = common["eps_gap_abs"], common["eps_gap_rel"]
        it, tl, verbose = common.get("max_iter"), common.get("time_limit"), common.get("verbose")
        top: dict[str, Any] = {}
        inner: dict[str, Any] = {}
        if plugin == "qpoases":  # active set to machine precision: no tolerance mapped
            if it is not None:
                top["nWSR"] = int(it)
            if tl is not None:
                top["CPUtime"] = float(tl)
            if verbose:
                top["printLevel"] = "high"
        elif plugin == "qrqp":
            top["constr_viol_tol"] = top["dual_inf_tol"] = eps
            if it is not None:
                top["max_iter"] = int(it)
            if verbose:
                top.update(print_iter=True, print_header=True, print_info=True)
        elif plugin == "osqp":
            inner.update(eps_abs=min(eps, gap_abs), eps_rel=min(rel, gap_rel))
            if inner["eps_abs"] < POLISH_BELOW:
                inner["polishing"] = True
            for key, value in (("max_iter", it), ("verbose", verbose)):
                if value is not None:
                    inner[key] = value
        elif plugin == "proxqp":  # CasADi's interface has no duality-gap option
            inner.update(eps_abs=eps, eps_rel=rel)
            for key, value in (("max_iter", it), ("verbose", verbose)):
                if value is not None:
                    inner[key] = value
            if tl is not None:  # enforced by the handle (solve_in_runs), not a CasADi option
                top[TIME_LIMIT_KEY] = float(tl)
        elif plugin == "daqp":
            inner.update(primal_tol=eps, dual_tol=eps)
            if it is not None:
                inner["iter_limit"] = int(it)
        elif plugin == "highs":
            inner["primal_feasibility_tolerance"] = inner["dual_feasibility_tolerance"] = eps
            if it is not None:
                inner["qp_iteration_limit"] = int(it)
            if tl is not None:
                inner["time_limit"] = float(tl)
            if verbose:
                inner["output_flag"] = True
        if inner:
            top[plugin] = inner
        return top

    return translate


#: top-level key of ``casadi:proxqp``'s translated settings holding the layer's time limit [s]
TIME_LIMIT_KEY = "time_limit"

_SUPPORTED = {
    "qpoases": ("max_iter", "time_limit", "verbose"),
    "qrqp": ("max_iter", "verbose"),
    # CasADi 3.8's OSQP interface only forwards a fixed list of OSQP settings, without
    # time_limit (osqp_interface.cpp: "Not recognised")
    "osqp": ("max_iter", "verbose"),
    "proxqp": ("max_iter", "time_limit", "verbose"),
    "daqp": ("max_iter",),
    "highs": ("max_iter", "time_limit", "verbose"),
}


#: DAQP exit flags (casadi passes them through as ``return_status``)
_DAQP_FLAGS = {-1: QPStatus.PRIMAL_INFEASIBLE, -3: QPStatus.DUAL_INFEASIBLE, -4: QPStatus.MAX_ITER}


def _failure_status(plugin: str, status: Any) -> QPStatus:
    if plugin == "daqp" and isinstance(status, (int, float)):
        return _DAQP_FLAGS.get(int(status), QPStatus.ERROR)
    return guess_status(str(status))


def _sparsity(pat_shape: tuple, indptr: np.ndarray, indices: np.ndarray) -> ca.Sparsity:
    return ca.Sparsity(int(pat_shape[0]), int(pat_shape[1]), [int(v) for v in indptr], [int(v) for v in indices])


class CasadiSolver(ParametricSolver):
    """Handle around one ``casadi.conic`` Function (built once, called per solve)."""

    def _setup(self) -> None:
        t0 = time.perf_counter()
        plugin = self.solver.split(":", 1)[1]
        n = self._n
        pp = self._pat["P"]
        self._hsp = _sparsity(pp.shape, pp.indptr, pp.indices)
        blocks = [(k, self._pat[k]) for k in ("A", "C") if k in self._pat]
        self._a, self._pos = stack_rows(blocks, n)
        for key, pos in self._pos.items():
            self._a.data[pos] = self._mat[key]
        self._asp = _sparsity(self._a.shape, self._a.indptr, self._a.indices)
        opts: dict[str, Any] = {"error_on_fail": False}
        for key, value in _QUIET.get(plugin, {}).items():
            opts[key] = dict(value) if isinstance(value, dict) else value
        for key, value in self.settings.items():
            if isinstance(value, dict) and isinstance(opts.get(key), dict):
                opts[key].update(value)
            else:
                opts[key] = value
        plugin_opts = opts.get(plugin)
        inner: dict[str, Any] = plugin_opts if isinstance(plugin_opts, dict) else {}
        #: casadi:proxqp: time limit [s], caller's max_iter, worst time of an outer iteration [s], one
        #: conic Function per max_iter run (solve_in_runs); None for the other plugins
        self._time_limit: float | None = None
        if plugin == "proxqp":
            self._time_limit = float(opts.pop(TIME_LIMIT_KEY, DEFAULT_TIME_LIMIT))
            self._max_iter = int(inner.get("max_iter", DEFAULT_MAX_ITER))
            self._opts = opts
            self._runs: dict[int, ca.Function] = {}
        self._conic_opts = opts
        self._f = self._conic()
        if self._time_limit is not None:
            self._runs[self._max_iter] = self._f
            sparse = inner.get("backend", "sparse") != "dense"
            self._outer_time = probe_outer_iteration(self.problem, sparse, box_rows=True)
        self._quiet = bool(inner.get("polishing")) and not inner.get("verbose")
        self._x0: np.ndarray | None = None
        self._lam_a0: np.ndarray | None = None
        self._lam_x0: np.ndarray | None = None
        self._pending_setup = time.perf_counter() - t0

    def _conic(self) -> Any:
        """The CasADi conic Function of this handle's plugin, sparsity and options."""
        plugin, opts = self.solver.split(":", 1)[1], self._conic_opts
        if plugin == "qpoases" and opts.get("printLevel", "none") == "none":
            with silenced_stdout():  # its banner ignores printLevel
                return ca.conic("qp", plugin, {"h": self._hsp, "a": self._asp}, opts)
        return ca.conic("qp", plugin, {"h": self._hsp, "a": self._asp}, opts)

    def _apply(self, vec, mat) -> None:
        for key in ("A", "C"):
            if key in mat:
                self._a.data[self._pos[key]] = mat[key]

    def _solve(self) -> QPSolution:
        setup_time, self._pending_setup = self._pending_setup, 0.0
        snap = self._snapshot()
        plugin = self.solver.split(":", 1)[1]
        n_eq, n_in, v = self._n_eq, self._n_in, self._vec
        t0 = time.perf_counter()
        try:
            args = {
                "h": ca.DM(self._hsp, self._mat["P"]),
                "g": v["q"],
                "a": ca.DM(self._asp, self._a.data.copy()),
                "lba": self._packed[self._gather_index("b", "l")],
                "uba": self._packed[self._gather_index("b", "u")],
                "lbx": v["lb"] if self._has_box else -np.inf,
                "ubx": v["ub"] if self._has_box else np.inf,
            }
            if self._x0 is not None:
                args["x0"] = self._x0
            if self._lam_a0 is not None:
                args["lam_a0"] = self._lam_a0
            if self._lam_x0 is not None:
                args["lam_x0"] = self._lam_x0
            timed_out = False
            if self._time_limit is not None:
                (out, stats), timed_out, self._outer_time = solve_in_runs(
                    lambda k: self._run(k, args), self._time_limit, self._max_iter, self._outer_time
                )
            elif self._quiet:  # OSQP 1.1 prints a polishing note whatever verbose says
                with silenced_stdout():
                    out = self._f(**args)
                stats = self._f.stats()
            else:
                out = self._f(**args)
                stats = self._f.stats()
        except Exception as exc:  # noqa: BLE001 - solver failures must not escape
            return failed(
                QPStatus.ERROR, self.solver, snap, setup_time=setup_time, solve_time=time.perf_counter() - t0, info=exc
            )
        solve_time = time.perf_counter() - t0
        iters = int(stats.get("iter_count", -1) or -1)
        if timed_out:
            return failed(QPStatus.TIME_LIMIT, self.solver, snap, iters, setup_time, solve_time, stats)
        if not stats.get("success", False):
            status = _failure_status(plugin, stats.get("return_status", ""))
            if plugin == "qpoases":
                # its plugin hot-starts from the failed solve's internal state: every later solve
                # of the handle was primal_infeasible, the original data too. Start afresh.
                t1 = time.perf_counter()
                self._f = self._conic()
                self._x0 = self._lam_a0 = self._lam_x0 = None
                self._pending_setup = time.perf_counter() - t1
            return failed(status, self.solver, snap, iters, setup_time, solve_time, stats)
        x = np.array(out["x"]).reshape(-1)
        lam_a = np.array(out["lam_a"]).reshape(-1)
        lam_x = np.array(out["lam_x"]).reshape(-1)
        self._x0, self._lam_a0, self._lam_x0 = x, lam_a, lam_x
        sol = self._finish(
            x,
            lam_a[:n_eq],
            lam_a[n_eq : n_eq + n_in],
            lam_x if self._has_box else None,
            QPStatus.SOLVED,
            iters,
            setup_time,
            solve_time,
            stats,
        )
        return check_highs(sol) if plugin == "highs" else sol

    def _run(self, max_iter: int, args: dict[str, Any]) -> tuple[tuple[Any, dict], bool]:
        """casadi:proxqp: one call with ProxSuite's ``max_iter`` (its Function built on first use);
        ``((out, stats), stopped at max_iter)`` for :func:`solve_in_runs`."""
        f = self._runs.get(max_iter)
        if f is None:
            if len(self._runs) > 32:
                self._runs = {self._max_iter: self._f}
            opts = {**self._opts, "proxqp": {**self._opts["proxqp"], "max_iter": max_iter}}
            f = self._runs[max_iter] = ca.conic("qp", "proxqp", {"h": self._hsp, "a": self._asp}, opts)
        out = f(**args)
        stats = f.stats()
        return (out, stats), stats.get("return_status") == "PROXQP_MAX_ITER_REACHED"

    def _warm_start(self, x, y, z, z_box) -> None:
        if x is not None:
            self._x0 = x
        if y is not None or z is not None:
            lam = np.zeros(self._n_eq + self._n_in)
            if y is not None:
                lam[: self._n_eq] = y
            if z is not None:
                lam[self._n_eq :] = z
            self._lam_a0 = lam
        if z_box is not None:
            self._lam_x0 = z_box


def _backend(plugin: str) -> Backend:
    def make(problem: QuadraticProgram, settings: dict[str, Any], name: str, accuracy: Accuracy) -> ParametricSolver:
        return CasadiSolver(problem, settings, name, accuracy)

    return Backend(
        make=make,
        translate=_translate(plugin),
        supported=_SUPPORTED[plugin],
        native_handle=False,
        description=f"CasADi conic plugin {plugin}",
    )


BACKENDS = {f"casadi:{p}": _backend(p) for p in PLUGINS if ca.has_conic(p)}
