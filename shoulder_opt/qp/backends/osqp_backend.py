"""Native OSQP 1.x backend with a persistent, warm-started handle.

OSQP solves ``min 1/2 x'Px + q'x  s.t.  l <= A x <= u``. At setup the layer stacks
``[A; C; I]`` (the identity block only when the problem has box bounds) into OSQP's constraint
matrix once and keeps index maps from each user matrix's data to the stacked data, and from the
full symmetric ``P`` pattern to its upper triangle. Updates write into those buffers and call
``OSQP.update`` (no re-setup). OSQP's dual ``y`` already follows this layer's sign convention:
it is split into ``y`` (equalities), ``z`` (rows of C) and ``z_box``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from shoulder_opt.qp.backends.base import (
    POLISH_BELOW,
    Backend,
    silenced_stdout,
    stack_rows,
)
from shoulder_opt.qp.contract import Accuracy
from shoulder_opt.qp.parametric import ParametricSolver, Pattern
from shoulder_opt.qp.problem import QuadraticProgram
from shoulder_opt.qp.solution import QPSolution, QPStatus, failed

_S = osqp.SolverStatus
_STATUS = {
    int(_S.OSQP_SOLVED): QPStatus.SOLVED,
    int(_S.OSQP_SOLVED_INACCURATE): QPStatus.SOLVED_INACCURATE,
    int(_S.OSQP_PRIMAL_INFEASIBLE): QPStatus.PRIMAL_INFEASIBLE,
    int(_S.OSQP_PRIMAL_INFEASIBLE_INACCURATE): QPStatus.PRIMAL_INFEASIBLE,
    int(_S.OSQP_DUAL_INFEASIBLE): QPStatus.DUAL_INFEASIBLE,
    int(_S.OSQP_DUAL_INFEASIBLE_INACCURATE): QPStatus.DUAL_INFEASIBLE,
    int(_S.OSQP_MAX_ITER_REACHED): QPStatus.MAX_ITER,
    int(_S.OSQP_TIME_LIMIT_REACHED): QPStatus.TIME_LIMIT,
}


_HINTS = {"OSQP_NONCVX_ERROR": " (P is not positive semidefinite: non-convex QP)"}


def _error_name(exc: Exception) -> str:
    """``OSQP_NONCVX_ERROR (...)`` for an ``OSQPException`` carrying the bare code ``4``."""
    try:
        name = osqp.SolverError(int(exc.args[0])).name
    except (IndexError, TypeError, ValueError):
        return str(exc)
    return name + _HINTS.get(name, "")


class OSQPSolver(ParametricSolver):
    """Persistent OSQP handle (see module docstring)."""

    solver = "osqp"

    def _setup(self) -> None:
        t0 = time.perf_counter()
        n, n_eq, n_in = self._n, self._n_eq, self._n_in
        # upper triangle of the (symmetric-pattern) P, in CSC order
        pp = self._pat["P"]
        self._triu = pp.rows <= pp.cols
        counts = np.bincount(pp.cols[self._triu], minlength=n)
        indptr = np.concatenate(([0], np.cumsum(counts)))
        P = sp.csc_matrix((self._mat["P"][self._triu], pp.rows[self._triu], indptr), shape=(n, n))
        # stacked [A; C; I] once, with index maps from each block's data into OSQP's A data
        blocks: list[tuple[str, Pattern | None]] = [(key, self._pat[key]) for key in ("A", "C") if key in self._pat]
        if self._has_box:
            blocks.append(("I", None))
        stacked, self._pos = stack_rows(blocks, n)
        self._Ax = stacked.data.copy()
        for key in ("A", "C"):
            if key in self._pos:
                self._Ax[self._pos[key]] = self._mat[key]
        stacked.data = self._Ax.copy()
        # stacked bounds [b; l; lb] <= . <= [b; u; ub], gathered from the packed vectors
        self._lo_index = self._gather_index("b", "l", "lb")
        self._up_index = self._gather_index("b", "u", "ub")
        self._lo, self._up = self._packed[self._lo_index], self._packed[self._up_index]
        vec = self._vec
        settings = {"verbose": False}
        settings.update(self.settings)
        self._osqp = osqp.OSQP()
        try:
            self._osqp.setup(P, np.array(vec["q"]), stacked, self._lo, self._up, **settings)
        except osqp.OSQPException as exc:  # the bare error code: name it
            raise RuntimeError(f"OSQP setup error {_error_name(exc)}") from exc
        self._k_in, self._k_box = n_eq + n_in, n_eq + n_in + n
        self._quiet_polish = bool(settings.get("polishing")) and not settings.get("verbose")
        self._pending_setup = time.perf_counter() - t0

    def _apply(self, vec: dict[str, np.ndarray], mat: dict[str, np.ndarray]) -> None:
        kw: dict[str, Any] = {}
        if "q" in vec:
            kw["q"] = vec["q"]
        if len(vec) > ("q" in vec):  # a bound changed
            np.take(self._packed, self._lo_index, out=self._lo)
            np.take(self._packed, self._up_index, out=self._up)
            kw["l"], kw["u"] = self._lo, self._up
        if "P" in mat:
            kw["Px"] = mat["P"][self._triu]
        if "A" in mat or "C" in mat:
            for key in ("A", "C"):
                if key in mat:
                    self._Ax[self._pos[key]] = mat[key]
            kw["Ax"] = self._Ax
        self._osqp.update(**kw)

    def _solve(self) -> QPSolution:
        setup_time, self._pending_setup = self._pending_setup, 0.0
        snap = self._snapshot()
        t0 = time.perf_counter()
        try:
            if self._quiet_polish:  # OSQP 1.1 prints a polishing note whatever verbose says
                with silenced_stdout():
                    res = self._osqp.solve(raise_error=False)
            else:
                res = self._osqp.solve(raise_error=False)
        except Exception as exc:  # noqa: BLE001
            return failed(
                QPStatus.ERROR, self.solver, snap, setup_time=setup_time, solve_time=time.perf_counter() - t0, info=exc
            )
        solve_time = time.perf_counter() - t0
        info = res.info
        status = _STATUS.get(info.status_val, QPStatus.ERROR)
        y = res.y
        k_in = self._k_in
        return self._finish(
            res.x,
            y[: self._n_eq],
            y[self._n_eq : k_in],
            y[k_in : self._k_box] if self._has_box else None,
            status,
            info.iter,
            setup_time,
            solve_time,
            info,
            zall=y[self._n_eq :],
        )

    def _warm_start(self, x, y, z, z_box) -> None:
        dual = None
        if y is not None or z is not None or z_box is not None:
            dual = np.zeros(self._lo.size)
            if y is not None:
                dual[: self._n_eq] = y
            if z is not None:
                dual[self._n_eq : self._k_in] = z
            if z_box is not None and self._has_box:
                dual[self._k_in : self._k_box] = z_box
        self._osqp.warm_start(x=x, y=dual)


def _make(problem: QuadraticProgram, settings: dict[str, Any], name: str, accuracy: Accuracy) -> ParametricSolver:
    return OSQPSolver(problem, settings, name, accuracy)


def translate(common: dict[str, Any]) -> dict[str, Any]:
    """OSQP's ``eps_abs``/``eps_rel`` (its primal, dual and, with ``check_dualgap``, gap test
    use both); OSQP has no separate gap tolerance: the tighter of the contract's pairs is sent.
    Polishing is switched on when ``eps_abs < 1e-6`` (ADMM alone rarely gets there)."""
    out: dict[str, Any] = {
        "eps_abs": min(common["eps_abs"], common["eps_gap_abs"]),
        "eps_rel": min(common["eps_rel"], common["eps_gap_rel"]),
        "check_dualgap": True,
    }
    if out["eps_abs"] < POLISH_BELOW:
        out["polishing"] = True
    for key in ("max_iter", "time_limit", "verbose"):
        if key in common:
            out[key] = common[key]
    return out


BACKENDS = {
    "osqp": Backend(make=_make, translate=translate, description="OSQP (native, persistent)"),
}
