"""Native ProxSuite (ProxQP) backends, dense and sparse, with persistent handles.

ProxQP solves ``min 1/2 x'Hx + g'x  s.t.  Ax = b,  l <= Cx <= u`` (dense: also
``l_box <= x <= u_box``). Its duals follow this layer's convention directly (``z > 0`` on an
active upper side). The dense handle keeps dense buffers and writes the updated pattern values
into them; the sparse handle (no native box constraints) stacks ``[C; I]`` once and keeps index
maps. After the first solve the handle uses ``WARM_START_WITH_PREVIOUS_RESULT``.

Layer default: ``eps_primal_inf = eps_dual_inf = 1e-9`` (ProxSuite's own default, 1e-4, reports
small feasible QPs as primal infeasible: e.g. a one-variable QP with three two-sided rows, found
by the property-based tests). Pass either setting to override it.

Time limit: ProxSuite 0.8 has none and holds the GIL while it solves. Its loops are all bounded
(``max_iter`` outer iterations, each up to ``max_iter_in`` inner Newton steps, each with at most
``nb_iterative_refinement`` refinement passes), but the product is the problem: on data it cannot
solve (an entry of ``q`` of 1e200, a QP at the edge of feasibility) every outer iteration runs
all ``max_iter_in`` = 1500 inner steps, 15 million with the defaults, minutes to hours
(docs/robustness.md). So the layer runs a solve in chunks: ProxSuite's ``max_iter`` and
``max_iter_in`` are set per chunk so that the chunk's worst case (``max_iter x max_iter_in`` inner
steps at the cost per step measured on this handle, estimated at set-up before its first solve:
:func:`first_step_cost`) fits in :data:`SAFETY` of the time left, with at least :data:`INNER_MIN`
inner steps per outer iteration, and the next chunk continues from the previous one's iterate and
proximal parameters (``WARM_START_WITH_PREVIOUS_RESULT``). A solve that needs one chunk, every warm-started MPC solve,
is one ProxSuite call as before; the caller's ``max_iter`` (outer iterations) and ``max_iter_in``
bound the whole solve and every chunk.

The one-shot routes (``qpsolvers:proxqp``, ``casadi:proxqp``) cannot set ``max_iter_in`` nor
continue from an iterate with its proximal parameters; they take ProxSuite's ``max_iter`` only.
:func:`solve_in_runs` bounds them with what they have: ProxSuite is deterministic, so a run with
a larger ``max_iter`` repeats the previous run's outer iterations exactly, then goes on. Each run's
``max_iter`` is chosen so that its worst case (the previous run's time again, plus
the worst-case time of an outer iteration, :func:`probe_outer_iteration`, for every further one)
fits in :data:`SAFETY` of the time left.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
import scipy.sparse as sp
from proxsuite import proxqp

from shoulder_opt.errors import SolverError
from shoulder_opt.qp.backends.base import DEFAULT_TIME_LIMIT, Backend, stack_rows
from shoulder_opt.qp.contract import Accuracy, certifies_primal_infeasibility
from shoulder_opt.qp.parametric import ParametricSolver, Pattern
from shoulder_opt.qp.problem import QuadraticProgram
from shoulder_opt.qp.solution import QPSolution, QPStatus, failed

_O = proxqp.QPSolverOutput
_STATUS = {
    _O.PROXQP_SOLVED: QPStatus.SOLVED,
    _O.PROXQP_MAX_ITER_REACHED: QPStatus.MAX_ITER,
    _O.PROXQP_PRIMAL_INFEASIBLE: QPStatus.PRIMAL_INFEASIBLE,
    _O.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: QPStatus.PRIMAL_INFEASIBLE,
    _O.PROXQP_DUAL_INFEASIBLE: QPStatus.DUAL_INFEASIBLE,
}


_clock = time.perf_counter
_MAX_ITER = _O.PROXQP_MAX_ITER_REACHED
_CONTINUE = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
#: layer default for ProxQP's infeasibility-detection tolerances (see the module docstring)
_INFEASIBILITY_TOL = 1e-9

#: share of the time left that one chunk may take in the worst case at the measured cost per step
SAFETY = 0.5
#: at most this many inner steps in the first chunk of a solve (the cost per step measured on
#: earlier data, or the set-up time on the first solve, may be lower than on this data); each
#: further chunk at most GROWTH x the previous one
MAX_FIRST_CHUNK = 20_000
GROWTH = 8
#: least inner steps per outer iteration a chunk allows: ProxQP's outer loop needs its inner
#: problems solved (with 10, some Maros-Meszaros problems, e.g. QSHARE2B, ended "solved" by
#: ProxSuite with duals of the wrong sign, 1.8e2 off: the contract reported solved_inaccurate)
INNER_MIN = 30


_DEFAULTS = proxqp.dense.QP(1, 0, 0).settings
#: ProxSuite's default ``max_iter`` (outer iterations) and ``max_iter_in`` (inner steps per outer
#: iteration; 1500): what the one-shot routes run with, since they cannot set ``max_iter_in``
DEFAULT_MAX_ITER, INNER_STEPS = int(_DEFAULTS.max_iter), int(_DEFAULTS.max_iter_in)
#: inner steps of :func:`probe_outer_iteration`'s solve
PROBE_STEPS = 20
#: the probe's linear term: makes every inner step of the probe run (see :func:`probe_outer_iteration`)
PROBE_GRADIENT = 1e200
#: outer iterations :func:`solve_in_runs` allows the first run at least, whatever the time limit:
#: every ordinary solve ends within it (ProxQP needed at most 16 on the project's test QPs, the
#: qpsolvers suite, the Maros-Meszaros subset and the benchmark sets), so it is one run as before
MIN_FIRST_RUN = 30
#: share of the time limit the first run of :func:`solve_in_runs` may take at the probe's estimate;
#: below :data:`SAFETY`: on the fuzz suite's QPs the probe was low by up to 1.5x through CasADi
#: (its formulation and the data differ from the probe's); later runs use measured times too
FIRST_SHARE = 0.25
#: measured :func:`probe_outer_iteration` per problem structure (cleared when it holds this many)
_PROBED: dict[tuple, float] = {}
_PROBED_MAX = 256


def step_cost(elapsed: float, steps: int) -> float:
    """Cost [s] of one inner step: ``elapsed`` [s] of a ProxSuite solve over its ``steps`` inner
    steps (``info.iter``), at least 1 ns. Set-up done inside the solve counts: an upper estimate."""
    return max(elapsed / max(steps, 1), 1e-9)


def first_step_cost(problem: QuadraticProgram, sparse: bool, setup_time: float) -> float:
    """Cost [s] of one inner step on a handle's first solve, before any is measured: the smaller of
    the handle's set-up time (high for small problems, whose set-up is mostly Python) and the
    per-step cost of :func:`probe_outer_iteration` (high too: its time includes a factorisation),
    at least 1 ns. Both are upper estimates; the probe runs once per structure and process."""
    probe = probe_outer_iteration(problem, sparse=sparse) / INNER_STEPS
    return max(min(setup_time, probe), 1e-9)


def probe_outer_iteration(
    problem: QuadraticProgram, sparse: bool = True, box_rows: bool = False, split_rows: bool = False
) -> float:
    """Worst-case time [s] of one ProxQP outer iteration on ``problem``'s structure, estimated high:
    :data:`INNER_STEPS` inner steps at the :func:`step_cost` of a probe.

    The probe is one outer iteration of :data:`PROBE_STEPS` inner steps on a ProxSuite handle (dense
    or sparse backend) with ``problem``'s matrices and bounds and the linear term set to
    :data:`PROBE_GRADIENT` in every entry, data on which no inner loop converges. Its time includes
    ProxSuite's set-up work inside the solve (the factorisation), so the estimate is high: measured
    against one whole outer iteration timed on such data, 1.7x (HS21, n = 2) to 16x (QSC205,
    n = 203) on Maros-Meszaros problems. Costs one set-up and :data:`PROBE_STEPS` steps (0.3 ms for
    n = 2, 20-60 ms for a few hundred rows), once per structure (shape and sparsity pattern) per
    process. The probe's rows are those the route hands ProxSuite: ``box_rows`` adds the ``n``
    identity rows (infinite bounds) even without ``lb``/``ub`` (CasADi always stacks them),
    ``split_rows`` stacks ``C`` twice (qpsolvers splits a two-sided row into two one-sided ones).
    ``inf`` when ProxSuite fails on the probe (:func:`solve_in_runs` then makes one run of
    :data:`MIN_FIRST_RUN` outer iterations).
    """
    key = (sparse, box_rows, split_rows, problem.n, problem.n_eq, problem.n_in, problem.lb is not None) + tuple(
        _pattern_key(M) for M in (problem.P, problem.A, problem.C)
    )
    known = _PROBED.get(key)
    if known is not None:
        return known
    n, n_eq = problem.n, problem.n_eq
    rows: list[sp.csc_matrix] = []
    lo: list[Any] = []
    up: list[Any] = []
    for _ in range(2 if split_rows else 1):
        if problem.n_in:
            rows.append(sp.csc_matrix(problem.C))
            lo.append(problem.l)
            up.append(problem.u)
    if problem.lb is not None or box_rows:
        rows.append(sp.identity(n, format="csc"))
        lo.append(np.full(n, -np.inf) if problem.lb is None else problem.lb)
        up.append(np.full(n, np.inf) if problem.ub is None else problem.ub)
    m = sum(r.shape[0] for r in rows)
    P = sp.csc_matrix(problem.P)
    A = sp.csc_matrix(problem.A) if n_eq else None
    C = sp.csc_matrix(sp.vstack(rows, format="csc")) if m else None
    if sparse:
        qp: proxqp.dense.QP | proxqp.sparse.QP = proxqp.sparse.QP(n, n_eq, m)
    else:
        qp = proxqp.dense.QP(n, n_eq, m)
        P, A, C = P.toarray(), None if A is None else A.toarray(), None if C is None else C.toarray()
    st = qp.settings
    st.verbose = False
    st.max_iter, st.max_iter_in = 1, PROBE_STEPS + 1  # ProxSuite makes max_iter_in - 1 Newton steps
    try:
        qp.init(
            P,
            np.full(n, PROBE_GRADIENT),
            A,
            problem.b if n_eq else None,
            C,
            np.concatenate(lo) if m else None,
            np.concatenate(up) if m else None,
        )
        t0 = _clock()
        qp.solve()
        outer = INNER_STEPS * step_cost(_clock() - t0, qp.results.info.iter)
    except Exception:  # noqa: BLE001 - no estimate: one first run of MIN_FIRST_RUN, then the limit
        outer = math.inf
    if len(_PROBED) >= _PROBED_MAX:
        _PROBED.clear()
    _PROBED[key] = outer
    return outer


def _pattern_key(M: Any) -> tuple:
    """Hashable shape and sparsity pattern of a matrix (dense: its shape only)."""
    if M is None:
        return ()
    if not sp.issparse(M):
        return M.shape
    csc = sp.csc_matrix(M)
    return (csc.shape, csc.indptr.tobytes(), csc.indices.tobytes())


_R = TypeVar("_R")


def solve_in_runs(
    run: Callable[[int], tuple[_R, bool]], time_limit: float, max_iter: int, outer_time: float
) -> tuple[_R, bool, float]:
    """Time limit for ProxQP behind an interface that takes ``max_iter`` (outer iterations) only.

    ``run(k)`` solves the whole problem from the same start with ProxSuite's ``max_iter = k`` and
    returns ``(result, stopped_at_k)``. An outer iteration takes at most ``outer_time`` [s]
    (:func:`probe_outer_iteration`), so the first run gets the ``k`` whose worst case fits in
    :data:`FIRST_SHARE` of ``time_limit`` [s], but at least :data:`MIN_FIRST_RUN` (so that ordinary
    solves keep their answer at any limit: the bound is ``MIN_FIRST_RUN x outer_time`` when that is
    more than the limit). A run stopped at ``k < max_iter`` is run again with more outer iterations: ProxSuite
    is deterministic, so the next run repeats this one (its time again) and goes on; its ``k`` is
    what that worst case allows in :data:`SAFETY` of the time left. When not one more outer
    iteration fits, the solve has reached its time limit. ``outer_time`` is raised when a run shows
    it was low (``k`` outer iterations took longer than ``k x outer_time``).

    Returns ``(last result, time limit reached, outer_time)``. A solve that ends within the first
    run, every ordinary one, is that one run: the same answer as one call with ``max_iter``.
    """
    t0 = _clock()
    k = min(max_iter, max(MIN_FIRST_RUN, int(FIRST_SHARE * time_limit / outer_time)))
    while True:
        start = _clock()
        out, stopped = run(k)
        end = _clock()
        if not stopped or k >= max_iter:
            return out, False, outer_time
        took = end - start
        outer_time = max(outer_time, took / k)
        more = int((SAFETY * (time_limit - (end - t0)) - took) / outer_time)
        if more < 1:
            return out, True, outer_time
        k = min(max_iter, k + more)


def chunk_limits(budget: int, outer_left: int, inner_max: int) -> tuple[int, int]:
    """ProxSuite's ``(max_iter, max_iter_in)`` for a chunk of at most ``budget`` inner steps.

    ``outer_left`` outer iterations remain of the solve's ``max_iter``; ``inner_max`` is the
    caller's ``max_iter_in``. As many of the remaining outer iterations as the budget allows with
    at least :data:`INNER_MIN` inner steps each (restarts are rare: a restart resets ProxSuite's
    BCL tolerances, and its infeasibility detection needs long runs of outer iterations), then as
    many inner steps each as fit. ``max_iter x max_iter_in <= budget`` whenever ``budget >= 2``
    (ProxSuite's inner loop makes ``max_iter_in - 1`` Newton steps: 2 is the least that steps).
    """
    inner = min(inner_max, max(budget // max(outer_left, 1), INNER_MIN), max(budget, 2))
    return max(1, min(budget // inner, outer_left)), inner


#: layer vector name -> ProxSuite dense ``update`` keyword
_DENSE_NAME = {"q": "g", "b": "b", "l": "l", "u": "u", "lb": "l_box", "ub": "u_box"}


class _ProxQPBase(ParametricSolver):
    """Shared solve / warm start logic; subclasses build ``self._qp``."""

    _box_in_z = False  # dense: box duals appended to z; sparse: box rows stacked into C
    _sparse = False  # ProxSuite's sparse backend (the probe of first_step_cost uses the same)
    #: ProxSuite handle, built by the subclass's ``_setup``
    _qp: proxqp.dense.QP | proxqp.sparse.QP
    #: setup time [s] not yet reported, handed to the next solution
    _pending_setup: float

    def _configure(self) -> None:
        st = self._qp.settings
        st.verbose = False
        st.eps_primal_inf = st.eps_dual_inf = _INFEASIBILITY_TOL
        for key, value in self.settings.items():
            if key == "time_limit":
                continue
            if not hasattr(st, key):
                raise SolverError(f"{self.solver}: unknown ProxQP setting {key!r}")
            setattr(st, key, value)
        #: limits of a whole solve: time [s], outer iterations, inner steps per outer iteration
        self._time_limit = float(self.settings.get("time_limit", DEFAULT_TIME_LIMIT))
        self._max_iter, self._max_iter_in = int(st.max_iter), int(st.max_iter_in)
        self._chunk = (self._max_iter, self._max_iter_in)  # what ProxSuite's settings hold
        #: time of one inner step [s]: measured on the last chunk; estimated at set-up before that
        self._step_cost = 1e-9
        self._first = True
        self._ws: tuple | None = None

    def _bind_results(self) -> None:
        """Keep ProxSuite's result vectors: numpy views of its fixed-size buffers, live across
        solves (the dimensions never change after ``init``), so ``_solve`` copies from them
        without going through the bindings each time."""
        res = self._qp.results
        self._rx, self._ry, self._rz, self._rinfo = res.x, res.y, res.z, res.info

    def _estimate_step_cost(self, t0: float) -> None:
        """End of the set-up begun at ``t0`` [s]: the first solve's inner-step cost estimate
        (:func:`first_step_cost`, probed here rather than inside a control step) and the set-up
        time it reports."""
        self._step_cost = first_step_cost(self._snapshot()(), self._sparse, _clock() - t0)
        self._pending_setup = _clock() - t0

    def _solve(self) -> QPSolution:
        setup_time, self._pending_setup = self._pending_setup, 0.0
        snap = self._snap or self._snapshot()
        qp, info = self._qp, self._rinfo
        t0 = now = _clock()
        deadline = t0 + self._time_limit
        ws, self._ws = self._ws, None
        # cost of an inner step: measured on the last chunk (estimated high at set-up before the first)
        cost = self._step_cost
        budget = min(MAX_FIRST_CHUNK, int(SAFETY * self._time_limit / cost))
        outer = inner = 0
        status = QPStatus.ERROR
        try:
            while True:
                chunk = chunk_limits(budget, self._max_iter - outer, self._max_iter_in)
                if chunk != self._chunk:
                    qp.settings.max_iter, qp.settings.max_iter_in = self._chunk = chunk
                if ws is not None:
                    qp.solve(*ws)  # ProxSuite sets initial_guess = WARM_START
                else:
                    qp.solve()
                end = _clock()
                if ws is not None or self._first:  # from now on: continue from the last result
                    qp.settings.initial_guess = _CONTINUE
                    ws, self._first = None, False
                steps = info.iter
                outer += info.iter_ext
                inner += steps
                cost = self._step_cost = step_cost(end - now, steps)
                if info.status != _MAX_ITER or outer >= self._max_iter:
                    status = _STATUS.get(info.status, QPStatus.ERROR)
                    break
                budget = min(GROWTH * budget, int(SAFETY * (deadline - end) / cost))
                if budget < 2:  # not even one Newton step fits in the time left
                    status = QPStatus.TIME_LIMIT
                    break
                now = end
        except Exception as exc:  # noqa: BLE001
            self._cold_start()
            return failed(QPStatus.ERROR, self.solver, snap, setup_time=setup_time, solve_time=_clock() - t0, info=exc)
        solve_time = _clock() - t0
        # copies: the next solve overwrites ProxSuite's result buffers
        x, y, z_all = self._rx.copy(), self._ry.copy(), self._rz.copy()
        if status is not QPStatus.SOLVED:
            self._cold_start()
        n_in = self._n_in
        z_box = z_all[n_in : n_in + self._n] if self._has_box else None
        if status is QPStatus.PRIMAL_INFEASIBLE and not certifies_primal_infeasibility(snap(), y, z_all[:n_in], z_box):
            # ProxSuite's claim without a Farkas certificate: a feasible 2-variable LP was called
            # primal infeasible after 3 iterations (3 of 145 random QPs); not proven, an error
            status, info = QPStatus.ERROR, "primal infeasibility claimed without a certificate"
        return self._finish(
            x,
            y,
            z_all[:n_in],
            z_box,
            status,
            inner,
            setup_time,
            solve_time,
            info,
            zall=z_all,
        )

    def _cold_start(self) -> None:
        """After a solve ProxSuite did not solve: the next one starts from zero with the default
        proximal parameters, not from this iterate (an iterate of 1e200 with the penalties at their
        bounds left every later solve of the handle at its time limit, whatever the data)."""
        for v in (self._rx, self._ry, self._rz):
            v[:] = 0.0
        st = self._qp.settings
        self._qp.update(rho=st.default_rho, mu_eq=st.default_mu_eq, mu_in=st.default_mu_in)

    def _warm_start(self, x, y, z, z_box) -> None:
        res = self._qp.results
        x = np.array(res.x) if x is None else x
        y = np.array(res.y) if y is None else y
        z_all = np.array(res.z)
        if z is not None:
            z_all[: self._n_in] = z
        if z_box is not None and self._has_box:
            z_all[self._n_in : self._n_in + self._n] = z_box
        if isinstance(self, ProxQPDenseSolver) and self._has_box:
            # ProxSuite 0.8 dense with box constraints: solve(x, y, z) rejects z with the box
            # duals and, given only the n_in rows, corrupts memory (observed: 15M iterations,
            # then free(): invalid pointer). Explicit warm starts are therefore ignored here;
            # the implicit warm start from the previous result still applies.
            warnings.warn(
                "proxqp (dense) with box bounds ignores explicit warm starts (ProxSuite limitation); use proxqp_sparse",
                RuntimeWarning,
                stacklevel=3,
            )
            return
        self._ws = (x, y, z_all)


class ProxQPDenseSolver(_ProxQPBase):
    """Persistent ProxQP dense handle."""

    solver = "proxqp"

    def _setup(self) -> None:
        t0 = time.perf_counter()
        n, n_eq, n_in = self._n, self._n_eq, self._n_in
        self._dense = {
            k: pat.matrix(self._mat[k]) if pat.dense else pat.matrix(self._mat[k]).toarray()
            for k, pat in self._pat.items()
        }
        self._qp = proxqp.dense.QP(n, n_eq, n_in, self._has_box)
        self._configure()
        v, d = self._vec, self._dense
        args = dict(H=d["P"], g=v["q"], A=d.get("A"), b=v["b"], C=d.get("C"), l=v["l"], u=v["u"])
        if self._has_box:
            args.update(l_box=v["lb"], u_box=v["ub"])
        self._qp.init(**args)
        self._bind_results()
        self._estimate_step_cost(t0)

    def _apply(self, vec: dict[str, np.ndarray], mat: dict[str, np.ndarray]) -> None:
        kw: dict[str, Any] = {}
        for key, value in mat.items():
            pat, buf = self._pat[key], self._dense[key]
            buf[pat.rows, pat.cols] = value
            kw["H" if key == "P" else key] = buf
        for key, value in vec.items():  # l/u (lb/ub) go in pairs: the unchanged side as is
            kw[_DENSE_NAME[key]] = value
        if ("l" in kw) is not ("u" in kw):
            kw.setdefault("l", self._vec["l"])
            kw.setdefault("u", self._vec["u"])
        if ("l_box" in kw) is not ("u_box" in kw):
            kw.setdefault("l_box", self._vec["lb"])
            kw.setdefault("u_box", self._vec["ub"])
        self._qp.update(**kw)


def _csc(pat: Pattern, data: np.ndarray) -> sp.csc_matrix:
    """CSC matrix on the handle's fixed pattern, explicit zeros kept.

    ProxSuite's sparse ``update`` copies the new values position by position into the pattern
    it got at ``init`` without checking it, so every matrix it sees must carry the *same*
    pattern. ``sp.csc_matrix(dense_array)`` would drop the entries that happen to be zero (a
    dense-pattern matrix whose zeros move between updates then gets its values scrambled).
    """
    return sp.csc_matrix((data, pat.indices, pat.indptr), shape=pat.shape)


class ProxQPSparseSolver(_ProxQPBase):
    """Persistent ProxQP sparse handle (box bounds stacked as identity rows of C)."""

    solver = "proxqp_sparse"
    _sparse = True

    def _setup(self) -> None:
        t0 = time.perf_counter()
        n, n_eq, n_in = self._n, self._n_eq, self._n_in
        self._m = n_in + (n if self._has_box else 0)
        blocks: list[tuple[str, Pattern | None]] = [("C", self._pat["C"])] if n_in else []
        if self._has_box:
            blocks.append(("I", None))
        self._Cst, self._pos = stack_rows(blocks, n)
        self._Cx = self._Cst.data
        if n_in:
            self._Cx[self._pos["C"]] = self._mat["C"]
        v = self._vec
        self._lo_index, self._up_index = self._gather_index("l", "lb"), self._gather_index("u", "ub")
        self._lo, self._up = self._packed[self._lo_index], self._packed[self._up_index]
        self._qp = proxqp.sparse.QP(n, n_eq, self._m)
        self._configure()
        P = _csc(self._pat["P"], self._mat["P"])
        A = _csc(self._pat["A"], self._mat["A"]) if n_eq else None
        self._qp.init(
            P,
            v["q"],
            A,
            v["b"],
            self._Cst if self._m else None,
            self._lo if self._m else None,
            self._up if self._m else None,
        )
        self._bind_results()
        self._estimate_step_cost(t0)

    def _apply(self, vec: dict[str, np.ndarray], mat: dict[str, np.ndarray]) -> None:
        kw: dict[str, Any] = {}
        if "P" in mat:
            kw["H"] = _csc(self._pat["P"], mat["P"])
        if "A" in mat:
            kw["A"] = _csc(self._pat["A"], mat["A"])
        if "C" in mat:
            self._Cx[self._pos["C"]] = mat["C"]
            kw["C"] = self._Cst
        if "q" in vec:
            kw["g"] = vec["q"]
        if "b" in vec:
            kw["b"] = vec["b"]
        if "l" in vec or "lb" in vec or "u" in vec or "ub" in vec:
            np.take(self._packed, self._lo_index, out=self._lo)
            np.take(self._packed, self._up_index, out=self._up)
            kw["l"], kw["u"] = self._lo, self._up
        self._qp.update(**kw)


def _dense(problem: QuadraticProgram, settings: dict[str, Any], name: str, accuracy: Accuracy) -> ParametricSolver:
    return ProxQPDenseSolver(problem, settings, name, accuracy)


def _sparse(problem: QuadraticProgram, settings: dict[str, Any], name: str, accuracy: Accuracy) -> ParametricSolver:
    return ProxQPSparseSolver(problem, settings, name, accuracy)


def translate(common: dict[str, Any]) -> dict[str, Any]:
    """ProxQP's ``eps_abs``/``eps_rel`` and its duality-gap test (``check_duality_gap`` with
    ``eps_duality_gap_abs/rel``): the whole contract."""
    out: dict[str, Any] = {
        "eps_abs": common["eps_abs"],
        "eps_rel": common["eps_rel"],
        "check_duality_gap": True,
        "eps_duality_gap_abs": common["eps_gap_abs"],
        "eps_duality_gap_rel": common["eps_gap_rel"],
    }
    for key in ("max_iter", "time_limit", "verbose"):  # time_limit: enforced by the handle
        if key in common:
            out[key] = common[key]
    return out


_SUPPORTED = ("max_iter", "time_limit", "verbose")

BACKENDS = {
    "proxqp": Backend(
        make=_dense,
        translate=translate,
        supported=_SUPPORTED,
        description="ProxSuite ProxQP dense (native, persistent)",
    ),
    "proxqp_sparse": Backend(
        make=_sparse,
        translate=translate,
        supported=_SUPPORTED,
        description="ProxSuite ProxQP sparse (native, persistent)",
    ),
}
