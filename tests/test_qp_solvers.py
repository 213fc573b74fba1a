"""Every installed backend on a shared set of small QPs: KKT, reference, statuses."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from shoulder_opt.qp import QPStatus, available_solvers, solve
from shoulder_opt.qp import QuadraticProgram
from qp_cases import cases, check_kkt, kkt_tol, rand_pd, reference, solver_settings, solvers

CASES = {c.name: c for c in cases()}
FEASIBLE = [c for c in CASES.values() if c.expect == "solved"]

#: solvers that cannot report infeasibility / unboundedness as such (with the reason)
_NO_DETECT = {
    "qpsolvers:quadprog": "quadprog needs P > 0 and reports failures only as a ValueError text",
    "qpsolvers:daqp": "qpsolvers' daqp wrapper reports only an exit flag (no status text)",
    "qpsolvers:highs": "qpsolvers' highs wrapper keeps no model status in extras",
    "qpsolvers:proxqp": "qpsolvers only reports found=False",
    "qpsolvers:osqp": "qpsolvers only reports found=False",
    "qpsolvers:piqp": "qpsolvers only reports found=False",
    "qpsolvers:clarabel": "qpsolvers only reports found=False",
    "casadi:qrqp": "qrqp stops with 'Failed to calculate search direction'",
}
#: (solver, case) pairs a solver genuinely cannot classify, with the reason
_NO_DETECT_CASE = {
    ("proxqp", "infeasible"): "ProxQP 0.8 runs to max_iter on this infeasible QP",
    ("proxqp_sparse", "infeasible"): "ProxQP 0.8 runs to max_iter on this infeasible QP",
    ("casadi:proxqp", "infeasible"): "ProxQP 0.8 runs to max_iter on this infeasible QP",
    ("casadi:proxqp", "unbounded"): "CasADi's ProxQP interface runs to max_iter",
    ("casadi:daqp", "unbounded"): "DAQP needs P > 0 (singular P -> generic failure)",
}
#: solvers requiring P positive definite
_NEEDS_PD = {"qpsolvers:quadprog": "quadprog requires P positive definite",
             "casadi:daqp": "DAQP through CasADi requires P positive definite",
             "casadi:qrqp": "qrqp fails on singular P (LP / unbounded direction)"}
#: (solver, case) pairs that genuinely fail on degenerate input, with the reason
_DEGENERATE = {
    ("casadi:qrqp", "redundant"): "qrqp cannot handle linearly dependent constraints",
    ("casadi:daqp", "redundant"): "DAQP rejects linearly dependent equality rows",
    ("qpsolvers:clarabel", "unconstrained"):
        "qpsolvers' unconstrained shortcut (scipy lsqr, default tolerance) fails its own "
        "1e-8 cost check and raises 'unbounded below' on this positive definite P",
}


def _skip_if_unsupported(solver: str, case) -> None:
    if case.needs_pd and solver in _NEEDS_PD and case.expect == "solved":
        pytest.skip(_NEEDS_PD[solver])
    if (solver, case.name) in _DEGENERATE:
        pytest.skip(_DEGENERATE[(solver, case.name)])


@pytest.mark.parametrize("case", FEASIBLE, ids=lambda c: c.name)
@pytest.mark.parametrize("solver", solvers())
def test_feasible_kkt_and_reference(solver, case):
    _skip_if_unsupported(solver, case)
    prob = case.problem
    sol = solve(prob, solver, **solver_settings(solver))
    assert sol.found, f"{solver} on {case.name}: {sol.status} ({sol.info!r})"
    assert sol.status in (QPStatus.SOLVED, QPStatus.SOLVED_INACCURATE)
    assert sol.solver == solver or solver in ("daqp", "piqp", "clarabel", "quadprog", "highs")
    tol = kkt_tol(solver)
    check_kkt(prob, sol, tol)
    x_ref, f_ref = reference(prob)
    assert abs(sol.objective - f_ref) <= 10 * tol * (1 + abs(f_ref))
    if case.unique_x:
        np.testing.assert_allclose(sol.x, x_ref, atol=100 * tol)
    # the layer's own residuals agree with the KKT check
    assert sol.primal_residual <= 10 * tol * (1 + np.abs(prob.q).max())
    assert sol.dual_residual <= 10 * tol * (1 + np.abs(prob.q).max())
    assert sol.duality_gap <= 1e3 * tol * (1 + abs(f_ref))
    assert sol.solve_time >= 0 and sol.setup_time >= 0


@pytest.mark.parametrize("kind", ["infeasible", "unbounded"])
@pytest.mark.parametrize("solver", solvers())
def test_infeasible_and_unbounded_status(solver, kind):
    case = CASES[kind]
    _skip_if_unsupported(solver, case)
    sol = solve(case.problem, solver)
    # never a usable x, never an exception
    assert not sol.found
    assert sol.x is None and np.isnan(sol.objective) and sol.primal_residual == np.inf
    if solver in _NO_DETECT:
        pytest.xfail(_NO_DETECT[solver])
    if (solver, kind) in _NO_DETECT_CASE:
        pytest.xfail(_NO_DETECT_CASE[(solver, kind)])
    assert sol.status == QPStatus(case.expect), f"{solver}: {sol.status} ({sol.info!r})"


def test_plain_alias_maps_to_qpsolvers():
    prob = CASES["box_only"].problem
    assert solve(prob, "clarabel").solver == "qpsolvers:clarabel"
    assert solve(prob, "osqp").solver == "osqp"
    assert solve(prob, "proxqp").solver == "proxqp"


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 7), m=st.integers(0, 5))
def test_random_feasible_qps_native_backends_agree(seed, n, m):
    """Random feasible QPs (feasible by construction): osqp, proxqp, proxqp_sparse and
    clarabel satisfy KKT and agree with the independent reference."""
    rng = np.random.default_rng(seed)
    P = rand_pd(rng, n)
    x0 = rng.uniform(-1, 1, n)
    C = rng.standard_normal((m, n))
    width = rng.uniform(0.0, 1.0, m)
    l = np.where(rng.random(m) < 0.2, -np.inf, C @ x0 - width)
    u = np.where(rng.random(m) < 0.2, np.inf, C @ x0 + width)
    prob = QuadraticProgram(P, 5 * rng.standard_normal(n), C=C if m else None,
                            l=l if m else None, u=u if m else None,
                            lb=x0 - 1.0, ub=x0 + rng.uniform(0.1, 1.0, n))
    x_ref, f_ref = reference(prob)
    for solver in ("osqp", "proxqp", "proxqp_sparse", "clarabel"):
        sol = solve(prob, solver, **solver_settings(solver))
        assert sol.found, (solver, sol.status)
        check_kkt(prob, sol, kkt_tol(solver))
        np.testing.assert_allclose(sol.x, x_ref, atol=100 * kkt_tol(solver))


@pytest.mark.parametrize("solver", [s for s in ("proxqp", "proxqp_sparse") if s in available_solvers()])
def test_proxqp_does_not_report_a_small_feasible_qp_infeasible(solver):
    """Regression (hypothesis example seed=248952, n=1, m=3 of the test above): ProxSuite's default
    infeasibility tolerance (1e-4) called this feasible one-variable QP primal infeasible; the
    layer's default is 1e-9. The optimum is checked by hand: with q > 0 and tiny P it is the lower
    end of the feasible interval."""
    rng = np.random.default_rng(248952)
    P = rand_pd(rng, 1)
    x0 = rng.uniform(-1, 1, 1)
    C = rng.standard_normal((3, 1))
    width = rng.uniform(0.0, 1.0, 3)
    l = np.where(rng.random(3) < 0.2, -np.inf, C @ x0 - width)
    u = np.where(rng.random(3) < 0.2, np.inf, C @ x0 + width)
    prob = QuadraticProgram(P, 5 * rng.standard_normal(1), C=C, l=l, u=u, lb=x0 - 1.0, ub=x0 + rng.uniform(0.1, 1.0, 1))
    lo, hi = float(prob.lb[0]), float(prob.ub[0])
    for c, a, b in zip(C[:, 0], l, u):
        r = sorted((a / c, b / c))
        lo, hi = max(lo, r[0]), min(hi, r[1])
    assert lo < hi and prob.q[0] > 0 and -prob.q[0] / P[0, 0] < lo  # feasible, optimum at the lower end
    sol = solve(prob, solver, eps_abs=1e-9)
    assert sol.found and abs(sol.x[0] - lo) < 1e-6
