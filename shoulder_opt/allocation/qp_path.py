"""QP allocation path through :mod:`shoulder_opt.qp` (any backend, persistent handles).

The same problem as the exact path, written as QPs over the forces ``f`` (4) [N], plus an
epigraph variable ``t`` [N] for the piecewise-linear objectives:

* ``min_norm`` / ``preload``: ``min 1/2 f'Wf + rho/2 |f - f_prev|^2``;
* ``min_max``: ``min t`` s.t. ``-t <= f_i <= t``;
* ``max_margin``: ``max t`` s.t. ``t <= f_i - lower_i``, ``t <= upper_i - f_i``;

subject to ``J^T f = tau`` (or a soft torque ``+ 1/2 (J^T f - tau)' S (J^T f - tau)``), the bounds
intersected with the preload ``f_i >= preload`` and the step bound ``|f_i - f_prev,i| <= max_step``
(box constraints), failed actuators fixed (``lb = ub``), and any extra ``l <= C f <= u``.
The two linear objectives are LPs: without a continuity term they get the tiny regularisation
``regularization/2 f'Wf`` (default 1e-6 [1/N]) that selects, among equally good forces, the
minimum-norm one, which is the exact path's tie-break; with a continuity term ``P = rho I`` on
``f``; ``t`` always gets ``regularization/2 t^2`` (positive definite ``P`` for active-set
solvers). The quadratic objectives' main QP has no tie-break (``build_allocation_qp`` refuses
one). When a requirement cannot be met, the same priority as the exact path applies, with one
small LP or QP per level (each with its own persistent handle, and the same tie-breaks for every
objective: ``regularization`` in the rate stage, ``regularization / scale`` in the preload stage):
bounded least squares of the torque error (only when no rate or preload stage met the torque),
then the smallest achievable largest step, then the largest achievable minimum force.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from shoulder_opt._validation import as_finite_scalar, real_array
from shoulder_opt.actuators import N_LEGS
from shoulder_opt.allocation.result import AllocationStatus
from shoulder_opt.allocation.spec import AllocationSpec, Objective
from shoulder_opt.errors import AllocationError, QPError, SolverNotFound
from shoulder_opt.qp import QPSolution, QPStatus, QuadraticProgram, make_solver
from shoulder_opt.qp.contract import Accuracy
from shoulder_opt.qp.registry import LIMIT_SETTINGS, resolve

_LP = (Objective.MIN_MAX, Objective.MAX_MARGIN)
_ONES4 = np.ones((N_LEGS, 1))
#: a relaxed level's margin inside the achieved one, relative to the force scale (``QPAllocation``)
RELAX_SLACK = 1e-6
#: relaxation-stage answers worth one more try from a new handle (see ``QPAllocation._relax``)
_RETRY = (QPStatus.MAX_ITER, QPStatus.SOLVED_INACCURATE)
_EYE3 = np.eye(3)


def _hcat(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Columns of ``left`` then ``right`` (both 2-D; ``np.c_`` costs ~15 us per call)."""
    return np.concatenate((left, right), axis=1)


#: tie-break weight of the linear objectives' QPs [1/N] (see :func:`build_allocation_qp`)
DEFAULT_REGULARIZATION = 1e-6

#: default solver settings (common names of the QP layer); user settings override
DEFAULT_SETTINGS = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 4000}


class _Builder:
    """Fixed-structure QP data for one stage kind: ``main``, ``lsq``, ``rate`` or ``preload``."""

    def __init__(self, spec: AllocationSpec, regularization: float) -> None:
        self.spec = spec
        self.cons = spec.constraints
        self.S = spec.torque_weight
        self.eps = regularization
        # the preload stage's tie-break, scaled so that it cannot buy a norm reduction with the level
        # it finds: gaining ds of the level moves f by ds / n_i along the null space, which costs
        # eps |f| ds / n_i; with eps = regularization / scale (|f| <= scale) that stays below ds
        # unless n_i < regularization (1e-6). With the plain 1e-6 1/N, near the faces where
        # n_i -> 0, the preload stage gave up 2.8-4.5 N of the largest smallest force for forces
        # 0.8-2.5 kN smaller (a correctness review, against scipy's linprog)
        scale = max(1.0, float(np.abs(spec.lower).max()), float(np.abs(spec.upper).max()))
        self.eps_relax = regularization / scale
        self.fixed = dict(spec.failed)
        self.work = list(spec.working)
        self.lo, self.hi = spec.lower.copy(), spec.upper.copy()
        for leg, value in spec.failed:
            self.lo[leg] = self.hi[leg] = value

    def nx(self, kind: str) -> int:
        if kind == "lsq":
            return N_LEGS + 3
        if kind == "main":
            return N_LEGS + (self.spec.objective in _LP)
        return N_LEGS + 1

    def box(self, prev, step, preload):
        """Force box ``(lb, ub)`` (4,) from bounds, preload and step bound; may be empty."""
        lb, ub = self.lo.copy(), self.hi.copy()
        w = self.work
        if preload is not None:
            lb[w] = np.maximum(lb[w], preload)
        if prev is not None and step is not None:
            lb[w] = np.maximum(lb[w], prev[w] - step)
            ub[w] = np.minimum(ub[w], prev[w] + step)
        return lb, ub

    def data(self, kind, J, tau, prev, step=None, preload=None):
        """Dict of QuadraticProgram fields for the stage (dense matrices: fixed patterns)."""
        spec, nf = self.spec, N_LEGS
        nx = self.nx(kind)
        P = np.zeros((nx, nx))
        q = np.zeros(nx)
        C_rows, l_rows, u_rows = [], [], []
        w = spec.weights
        rho = spec.continuity if prev is not None else 0.0
        hard_torque = self.S is None
        lb, ub = self.box(prev, step, preload) if kind in ("main", "preload") else self.box(None, None, None)
        if kind == "main":
            if spec.objective in _LP:
                if rho > 0:
                    P[:nf, :nf] = rho * np.eye(nf)
                else:
                    P[:nf, :nf] = self.eps * np.diag(w)
                P[nf, nf] = self.eps  # keeps P positive definite for active-set solvers
                q[nf] = 1.0 if spec.objective is Objective.MIN_MAX else -1.0
                E, z = np.eye(nf), np.zeros(nf)
                if spec.objective is Objective.MIN_MAX:  # f - t <= 0, -f - t <= 0
                    C_rows += [_hcat(E, -_ONES4), _hcat(-E, -_ONES4)]
                    l_rows += [np.full(nf, -np.inf)] * 2
                    u_rows += [z, z]
                else:  # t - f <= -lower, t + f <= upper (physical bounds)
                    lo, hi = spec.lower, spec.upper
                    dead = np.array([i not in self.work for i in range(nf)])
                    C_rows += [_hcat(-E, _ONES4), _hcat(E, _ONES4)]
                    l_rows += [np.full(nf, -np.inf)] * 2
                    u_rows += [np.where(dead, np.inf, -lo), np.where(dead, np.inf, hi)]
            else:
                P[:nf, :nf] = np.diag(w) + rho * np.eye(nf)
            if rho > 0:
                q[:nf] -= rho * prev
        elif kind == "lsq":  # min 1/2 |r|^2 (+ 1e-9/2 f'Wf) s.t. J^T f - r = tau
            P[:nf, :nf] = 1e-9 * np.diag(w)
            P[nf:, nf:] = np.eye(3)
        else:
            eps = self.eps_relax if kind == "preload" else self.eps  # (sparse ProxQP misreads the rate LP
            P[:nf, :nf] = eps * np.diag(w)  # with the smaller one as primal infeasible: 46 of 279 samples)
            P[nf, nf] = eps
            E = np.eye(nf)
            dead = np.array([i not in self.work for i in range(nf)])
            if kind == "rate":  # min d: f - d <= prev, -f - d <= -prev
                q[nf] = 1.0
                C_rows += [_hcat(E, -_ONES4), _hcat(-E, -_ONES4)]
                l_rows += [np.full(nf, -np.inf)] * 2
                u_rows += [np.where(dead, np.inf, prev), np.where(dead, np.inf, -prev)]
            else:  # preload stage: max s, s - f_i <= 0
                q[nf] = -1.0
                C_rows.append(_hcat(-E, _ONES4))
                l_rows.append(np.full(nf, -np.inf))
                u_rows.append(np.where(dead, np.inf, 0.0))
        if self.S is not None and kind != "lsq":
            P[:nf, :nf] += J @ np.diag(self.S) @ J.T
            q[:nf] -= J @ (self.S * tau)
        if self.cons is not None:
            C, l, u = self.cons
            C_rows.append(_hcat(C, np.zeros((C.shape[0], nx - nf))))
            l_rows.append(l)
            u_rows.append(u)
        out = {"P": P, "q": q, "lb": np.r_[lb, np.full(nx - nf, -np.inf)], "ub": np.r_[ub, np.full(nx - nf, np.inf)]}
        if kind == "rate":
            out["lb"][nf] = 0.0
        if kind == "lsq":
            out["A"] = _hcat(J.T, -_EYE3)
            out["b"] = np.array(tau, dtype=float)
        elif hard_torque:
            out["A"] = _hcat(J.T, np.zeros((3, nx - nf)))
            out["b"] = np.array(tau, dtype=float)
        if C_rows:
            out["C"], out["l"], out["u"] = np.vstack(C_rows), np.concatenate(l_rows), np.concatenate(u_rows)
        return out


def build_allocation_qp(
    J: np.ndarray,
    torque: np.ndarray,
    spec: AllocationSpec | None = None,
    previous: np.ndarray | None = None,
    regularization: float | None = None,
) -> QuadraticProgram:
    """The allocation QP (main stage) for one sample, to inspect or solve with :mod:`shoulder_opt.qp`.

    Args:
        J: Jacobian at the pose. Shape (4, 3) [m/rad].
        torque: required torque ``J^T f``. Shape (3,) [N m].
        spec: the problem (default ``AllocationSpec()``).
        previous: previous forces (continuity, ``max_step``). Shape (4,) [N], or None.
        regularization: tie-break weight of the linear objectives (``min_max``, ``max_margin``):
            ``regularization/2 f'Wf`` (without a continuity term or ``previous``) and
            ``regularization/2 t^2`` [1/N], finite and >= 0; None (the default) is
            :data:`DEFAULT_REGULARIZATION` = 1e-6, what the allocator uses. ``min_norm`` and
            ``preload`` minimise ``1/2 f'Wf`` already, so a tie-break has no meaning there: they
            refuse a number.
    Returns:
        :class:`shoulder_opt.qp.QuadraticProgram` over ``x = f`` (4,) [N], or ``x = (f, t)`` (5,) for
        ``min_max`` / ``max_margin``.
    Raises:
        AllocationError: malformed input, a ``regularization`` with ``min_norm`` / ``preload``, or a
            preload / step bound that empties a leg's force box (the allocator relaxes it instead,
            see :class:`~shoulder_opt.allocation.AllocationStatus`).
    """
    if spec is None:
        spec = AllocationSpec()
    if not isinstance(spec, AllocationSpec):
        raise AllocationError(f"spec must be an AllocationSpec, got {type(spec).__name__}")
    J, tau, prev = _inputs(J, torque, previous)
    if regularization is None:
        reg = DEFAULT_REGULARIZATION
    elif spec.objective not in _LP:
        name = Objective(spec.objective).value
        raise AllocationError(
            "regularization is the tie-break of the linear objectives (min_max, max_margin); objective "
            f"{name!r} minimises 1/2 f'Wf already, where it would have no effect: leave it None"
        )
    else:
        reg = as_finite_scalar(regularization, "regularization", "1/N", AllocationError)
        if reg < 0:
            raise AllocationError(f"regularization must be >= 0 [1/N], got {regularization!r}")
    b = _Builder(spec, reg)
    step = spec.max_step if prev is not None else None
    lb, ub = b.box(prev, step, spec.preload)
    if np.any(lb > ub):
        i = int(np.flatnonzero(lb > ub)[0])
        raise AllocationError(f"leg {i}: preload / step bound leave no admissible force ({lb[i]:.6g} > {ub[i]:.6g} N)")
    return QuadraticProgram(**b.data("main", J, tau, prev, step, spec.preload))


def _inputs(J, torque, previous):
    """Checked copies: real arrays (complex, boolean and text refused, as ForceAllocator does),
    the shapes, finite values."""
    J = np.array(real_array(J, "J", "(4, 3)", "m/rad", AllocationError))
    tau = np.array(real_array(torque, "torque", "(3,)", "N m", AllocationError))
    prev = None if previous is None else np.array(real_array(previous, "previous", "(4,)", "N", AllocationError))
    if J.shape != (N_LEGS, 3) or tau.shape != (3,) or (prev is not None and prev.shape != (N_LEGS,)):
        got = f"{J.shape}, {tau.shape}" + ("" if prev is None else f", {prev.shape}")
        raise AllocationError(f"need J (4, 3), torque (3,), previous (4,) or None; got {got}")
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(tau)) and (prev is None or np.all(np.isfinite(prev)))):
        raise AllocationError("J, torque and previous must be finite")
    return J, tau, prev


class QPAllocation:
    """Per-sample QP allocation with one persistent solver handle per stage (created lazily).

    ``home_J`` (4, 3) [m/rad]: a Jacobian to set the main handle up with at construction, so that a
    bad solver name or setting fails there and not in the control loop.
    """

    def __init__(
        self,
        spec: AllocationSpec,
        solver: str,
        settings: dict,
        home_J: np.ndarray,
        regularization: float = DEFAULT_REGULARIZATION,
    ) -> None:
        self.spec = spec
        self.solver = solver
        self.builder = _Builder(spec, regularization)
        self.settings = {**DEFAULT_SETTINGS, **settings}
        self._handles: dict = {}
        try:
            solver, backend = resolve(solver)  # the registry's spelling ("daqp", "OSQP" included)
        except SolverNotFound as exc:
            raise AllocationError(f"unknown or uninstalled QP solver {solver!r}: {exc}") from None
        self.solver = solver
        ignored = [
            k for k, v in settings.items() if k in LIMIT_SETTINGS and v is not None and k not in backend.supported
        ]
        if ignored:  # the allocator's own defaults may be dropped quietly, what the caller set may not
            raise AllocationError(f"solver_settings {ignored}: QP solver {solver!r} does not support them")
        try:
            eps_abs = Accuracy.from_settings(self.settings).eps_abs  # the settings' tolerances checked first
        except QPError as exc:
            raise AllocationError(f"solver_settings: {exc}") from None
        scale = max(1.0, float(np.abs(spec.lower).max()), float(np.abs(spec.upper).max()))
        self.tol = max(10 * eps_abs, 1e-9) * scale
        # a relaxed level is set this far inside what its stage achieved: at the exact level the next
        # stage's feasible set is a point (the smallest largest step, the largest smallest force),
        # where ADMM solvers run out of iterations; 1e-6 of the force scale (3.4 mN here) is not
        self.slack = max(self.tol, RELAX_SLACK * scale)
        try:
            self._stage("main", home_J, np.zeros(3), None, None, None, solve=False)
        except QPError as exc:
            raise AllocationError(f"QP solver {solver!r} cannot be set up: {exc}") from exc

    def _stage(self, kind, J, tau, prev, step, preload, solve=True):
        """Update (or create) the handle of ``kind`` and solve; returns QPSolution or None if the box is empty."""
        data = self.builder.data(kind, J, tau, prev, step, preload)
        if (data["lb"] > data["ub"]).any():
            return None
        handle = self._handles.get(kind)
        if handle is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # settings a backend does not know
                handle = make_solver(QuadraticProgram(**data), self.solver, **self.settings)
            self._handles[kind] = handle
        else:
            handle.update(**data)
        return handle.solve() if solve else None

    def _relax(self, kind, J, tau, prev, step=None, preload=None, fresh=False):
        """Solve stage ``kind`` of a sample that needs relaxing (``lsq``, ``rate``, ``preload``, then
        ``main`` at the relaxed levels) -> ``(QPSolution or None, iterations)``. An answer that ran out
        of iterations or stopped short is tried once more from a new handle: the handle's warm start
        and step-size state come from another pose or from the infeasible first attempt (OSQP's adapted
        rho made it run out of iterations where a new handle converges). A time limit is not retried
        (that would double it). ``fresh``: from a new handle at once."""
        if fresh:
            self._handles.pop(kind, None)
        sol = self._stage(kind, J, tau, prev, step, preload)
        its = _its(sol)
        if sol is None or sol.status not in _RETRY or (sol.found if kind == "main" else self._usable(sol)):
            return sol, its
        self._handles.pop(kind, None)
        sol = self._stage(kind, J, tau, prev, step, preload)
        return sol, its + _its(sol)

    def solve(
        self, J: np.ndarray, tau: np.ndarray, prev: np.ndarray | None
    ) -> tuple[np.ndarray, AllocationStatus, int]:
        """One sample -> ``(f (4,), status, iterations)``; never raises on finite input.

        J (4, 3) [m/rad], tau (3,) [N m], prev (4,) [N] or None (finite).
        """
        spec, b = self.spec, self.builder
        step = spec.max_step if prev is not None else None
        preload = spec.preload
        iters = 0
        status = AllocationStatus.OPTIMAL
        try:
            sol = self._stage("main", J, tau, prev, step, preload)
            iters += _its(sol)
            if sol is None or not sol.found:
                # The torque is checked first (bounded least squares) only when no relaxation stage
                # proves it reachable: a rate or preload stage with the hard torque that is solved
                # has met it. The least-squares LP is the hard one for ADMM solvers (a 1e-9 tie-break
                # along the null space): OSQP ran out of iterations on 86 of 111 preload-infeasible
                # samples of a warm-started sequence, and most samples only need the preload stage.
                f_ls = None
                reached = b.S is not None  # a soft torque has nothing to reach
                ps = None
                for kind in ("rate", "preload"):
                    if (step if kind == "rate" else preload) is None:
                        continue
                    # the rate stage finds the smallest step; the preload stage runs at the (relaxed) step
                    sol, its = self._relax(kind, J, tau, prev, step if kind == "preload" else None)
                    iters += its
                    if not reached and not self._usable(sol):
                        ls, its = self._relax("lsq", J, tau, None, None)
                        iters += its
                        if not self._usable(ls):
                            return _failed(iters)
                        reached, f_ls = True, self._clip(ls.x[:N_LEGS])
                        fresh = True  # the torque is reachable: this stage is feasible, its answer was not
                        if np.linalg.norm(J.T @ f_ls - tau) > 1e-5 * (1.0 + np.linalg.norm(tau)):
                            status = AllocationStatus.INFEASIBLE
                            tau = J.T @ f_ls
                            fresh = False
                        # the same stage again: for the torque the bounds can produce, or from a new
                        # handle (sparse ProxQP called some of these LPs primal infeasible)
                        sol, its = self._relax(kind, J, tau, prev, step if kind == "preload" else None, fresh=fresh)
                        iters += its
                    reached = reached or self._usable(sol)
                    if kind == "rate":
                        if self._usable(sol) and sol.x[N_LEGS] > step:
                            step = sol.x[N_LEGS] + self.slack
                            if status is AllocationStatus.OPTIMAL:
                                status = AllocationStatus.RATE_LIMITED
                    else:
                        ps = sol
                        if self._usable(ps) and ps.x[N_LEGS] < preload:
                            preload = ps.x[N_LEGS] - self.slack
                            if status is AllocationStatus.OPTIMAL:
                                status = AllocationStatus.PRELOAD_INFEASIBLE
                if not reached:  # no relaxation stage ran: the torque itself
                    ls, its = self._relax("lsq", J, tau, None, None)
                    iters += its
                    if not self._usable(ls):
                        return _failed(iters)
                    f_ls = self._clip(ls.x[:N_LEGS])
                    if np.linalg.norm(J.T @ f_ls - tau) > 1e-5 * (1.0 + np.linalg.norm(tau)):
                        status = AllocationStatus.INFEASIBLE
                        tau = J.T @ f_ls
                sol, its = self._relax("main", J, tau, prev, step, preload)
                iters += its
                if sol is None or not sol.found:
                    if f_ls is not None and status is AllocationStatus.INFEASIBLE:
                        return f_ls, status, iters
                    if (
                        status is AllocationStatus.PRELOAD_INFEASIBLE
                        and ps is not None
                        and ps.x is not None
                        and self._usable(ps)
                    ):
                        # at the largest reachable preload the feasible set can shrink to a point,
                        # where OSQP runs out of iterations; the preload stage's forces are that
                        # point (torque, bounds and step met; the largest smallest force)
                        return self._clip(ps.x[:N_LEGS]), status, iters
                    return _failed(iters)
        except QPError:
            return _failed(iters)
        f = self._clip(sol.x[:N_LEGS])
        if b.S is not None and np.linalg.norm(J.T @ f - tau) > 1e-5 * (1.0 + np.linalg.norm(tau)):
            status = AllocationStatus.INFEASIBLE  # soft torque traded away: it is not produced
        return f, status, iters

    def _usable(self, sol: QPSolution | None) -> bool:
        """A relaxation stage's answer can set the relaxed level: solved, or solved_inaccurate with
        a primal residual within the force tolerance (OSQP often stops short of the 1e-9 duality
        gap on these small LPs with an exact x; the final stage must still be solved)."""
        if sol is None or sol.x is None:
            return False
        return sol.found or (sol.status is QPStatus.SOLVED_INACCURATE and sol.primal_residual <= self.tol)

    def _clip(self, x):
        f = np.clip(np.asarray(x, dtype=float), self.builder.lo, self.builder.hi)
        for leg, value in self.spec.failed:
            f[leg] = value
        return f


def _its(sol) -> int:
    if sol is None:
        return 0
    it = getattr(sol, "iterations", 0)
    return int(it) if it is not None and it > 0 else 0


def _failed(iters):
    return np.full(N_LEGS, math.nan), AllocationStatus.SOLVER_FAILED, iters
