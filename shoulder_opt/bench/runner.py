"""Run problem sets through every QP backend, cold and in sequence (warm), isolated per solver.

Each job (solver x settings x mode) runs in one worker process, one solve at a time: timing runs are
sequential, never parallel. The parent waits for each solve's record with a deadline; a solver that
hangs past it is killed and recorded as ``time_limit``, one that crashes the process (a segfault in C)
is recorded as ``error``; the worker is restarted on the next problem and the run goes on.

Modes:
- ``cold``: ``shoulder_opt.qp.solve(problem, solver, **settings)`` per problem (set-up every time,
  like ``qpsolvers.solve_qp``);
- ``warm``: for each sequence, ``make_solver`` on its first problem, then ``update`` with the next
  problem's data and ``solve()`` (persistent handle, warm started from the previous solution).
"""

from __future__ import annotations

import importlib
import math
import multiprocessing as mp
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace

from shoulder_opt import qp
from shoulder_opt.bench.metrics import SETTINGS, is_success
from shoulder_opt.bench.problemset import ProblemSet, load_problem_set

MODES = ("cold", "warm")


@dataclass
class SolveRecord:
    """One solve of one problem. Times [s]."""

    set: str
    problem: str
    sequence: str
    index: int
    solver: str
    settings: str
    mode: str
    status: str
    found: bool
    success: bool
    runtime: float  # wall time of the layer call (update + solve in warm mode, set-up + solve cold)
    solver_time: float  # the solver's own reported set-up + solve time (nan when unknown)
    iterations: float
    objective: float
    primal_residual: float
    dual_residual: float
    duality_gap: float
    n: int = 0
    error: str = ""


@dataclass
class Job:
    set_dir: str
    solver: str
    settings: str
    mode: str
    time_limit: float
    start: int = 0  # first problem (position in the set) to solve
    extra_solvers: dict = field(default_factory=dict)  # name -> "module:function" (tests)


def _resolve(job: Job):
    """The cold-solve callable and whether a persistent handle is available."""
    if job.solver in job.extra_solvers:
        mod, attr = job.extra_solvers[job.solver].split(":")
        return getattr(importlib.import_module(mod), attr), None
    return (lambda problem, **kw: qp.solve(problem, solver=job.solver, **kw)), (
        lambda problem, **kw: qp.make_solver(problem, solver=job.solver, **kw)
    )


def _record(pset: ProblemSet, k: int, job: Job, sol, wall: float, error: str = "") -> SolveRecord:
    bp = pset.problems[k]
    tol = SETTINGS[job.settings].tolerance
    nan = math.nan
    status, found, success, solver_time, iters, obj, pr, dr, gap = "error", False, False, nan, nan, nan, nan, nan, nan
    if sol is not None:
        status = str(getattr(sol.status, "value", sol.status))
        # qpbenchmark's "found": the solver returned a solution (the runtime is charged the time limit
        # otherwise); success: the layer's contract is met (found) and the residuals are within tol
        found = sol.x is not None
        if found:
            pr, dr, gap = float(sol.primal_residual), float(sol.dual_residual), float(sol.duality_gap)
            obj = float(sol.objective) if sol.objective is not None else nan
        success = is_success(bool(sol.found), pr, dr, gap, tol)
        st = (sol.setup_time or 0.0) + (sol.solve_time or 0.0)
        solver_time = st if st > 0 else nan
        if sol.iterations is not None and sol.iterations >= 0:  # < 0: unknown
            iters = float(sol.iterations)
    return SolveRecord(
        pset.name,
        bp.name,
        bp.sequence,
        bp.index,
        job.solver,
        job.settings,
        job.mode,
        status,
        found,
        success,
        wall,
        solver_time,
        iters,
        obj,
        pr,
        dr,
        gap,
        int(bp.problem.n),
        error,
    )


def run_job_inline(pset: ProblemSet, job: Job, emit: Callable[[SolveRecord], None]) -> None:
    """Solve ``pset.problems[job.start:]`` for ``job`` in this process, calling ``emit(record)``."""
    cold, persistent = _resolve(job)
    settings = dict(SETTINGS[job.settings].solver_settings)
    settings["time_limit"] = job.time_limit
    clock = time.perf_counter
    handle, handle_seq = None, None
    for k in range(job.start, len(pset.problems)):
        bp = pset.problems[k]
        sol, err = None, ""
        t0 = clock()
        try:
            if job.mode == "cold" or persistent is None:
                sol = cold(bp.problem, **settings)
            else:
                if handle is None or handle_seq != bp.sequence:
                    handle, handle_seq = persistent(bp.problem, **settings), bp.sequence
                else:
                    qp = bp.problem
                    handle.update(q=qp.q, b=qp.b, l=qp.l, u=qp.u, lb=qp.lb, ub=qp.ub, P=qp.P, A=qp.A, C=qp.C)
                sol = handle.solve()
        except Exception as exc:  # a backend bug must not stop the benchmark: record it
            err = f"{type(exc).__name__}: {exc}"[:300]
            handle = None
        wall = clock() - t0
        emit(_record(pset, k, job, sol, wall, err))


def _worker(conn, job_dict) -> None:
    warnings.simplefilter("ignore")  # e.g. "setting not supported by this solver": noted once in the report
    # solvers' C libraries print banners (qpOASES, HiGHS) straight to fd 1: keep the parent's output readable
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    job = Job(**job_dict)
    pset = load_problem_set(job.set_dir)
    run_job_inline(pset, job, lambda rec: conn.send(asdict(rec)))
    conn.send(None)
    conn.close()


def _context():
    try:
        return mp.get_context("fork")
    except ValueError:  # pragma: no cover - not on Linux
        return mp.get_context("spawn")


def run_job_isolated(
    pset: ProblemSet,
    job: Job,
    emit: Callable[[SolveRecord], None],
    deadline_margin: float = 5.0,
    startup_allowance: float = 30.0,
) -> None:
    """Run ``job`` in worker processes, killing and restarting them on hangs and crashes.

    A solve is declared hung after ``2 * time_limit + deadline_margin`` seconds without an answer
    (plus ``startup_allowance`` for the first solve of a worker, which also starts the process and
    loads the set)."""
    ctx = _context()
    start = job.start
    n = len(pset.problems)
    while start < n:
        parent, child = ctx.Pipe(duplex=False)
        spec = asdict(job)
        spec["start"] = start
        proc = ctx.Process(target=_worker, args=(child, spec), daemon=True)
        proc.start()
        child.close()
        k = start
        finished = False
        while k < n:
            # the first record also pays for the worker's start-up and loading the set
            wait = job.time_limit * 2 + deadline_margin + (startup_allowance if k == start else 0.0)
            if not parent.poll(wait):
                proc.kill()
                proc.join()
                emit(_failure(pset, k, job, "time_limit", f"no answer within {wait:.0f} s: killed"))
                k += 1
                break
            try:
                msg = parent.recv()
            except EOFError:
                proc.join()
                emit(_failure(pset, k, job, "error", f"worker died (exit code {proc.exitcode})"))
                k += 1
                break
            if msg is None:
                finished = True
                break
            emit(SolveRecord(**msg))
            k += 1
        parent.close()
        if proc.is_alive():
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
        if finished or k >= n:
            return
        start = k


def _failure(pset: ProblemSet, k: int, job: Job, status: str, error: str) -> SolveRecord:
    """A solve that did not return (timeout, crash): charged the time limit, no numbers."""
    return replace(_record(pset, k, job, None, job.time_limit, error), status=status)
