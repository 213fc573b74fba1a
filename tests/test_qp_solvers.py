"""Every installed backend on a shared set of small QPs: KKT, reference, statuses."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from qp_cases import (
    CANNOT_MEET,
    cases,
    check_kkt,
    contract_met,
    kkt_tol,
    rand_pd,
    reference,
    solver_settings,
    solvers,
)

from shoulder_opt.qp import QPStatus, QuadraticProgram, available_solvers, solve

CASES = {c.name: c for c in cases()}
FEASIBLE = [c for c in CASES.values() if c.expect == "solved"]

#: what each backend reports on the infeasible and the unbounded case, asserted exactly (a
#: change of a backend's behaviour must show here). ``error`` where the route loses the status:
#: qpsolvers keeps neither DAQP's exit flag nor HiGHS's model status; quadprog needs P > 0
#: (the unbounded case has a singular P); qrqp stops with "Failed to calculate search direction";
#: native ProxQP 0.8 (infeasibility tolerance 1e-9, see proxqp_backend) and CasADi's ProxQP run
#: to max_iter; DAQP through CasADi needs P > 0.
EXPECTED_STATUS = {
    "osqp": ("primal_infeasible", "dual_infeasible"),
    "proxqp": ("max_iter", "dual_infeasible"),
    "proxqp_sparse": ("max_iter", "dual_infeasible"),
    "qpsolvers:clarabel": ("primal_infeasible", "dual_infeasible"),
    "qpsolvers:daqp": ("error", "error"),
    "qpsolvers:highs": ("error", "dual_infeasible"),
    "qpsolvers:osqp": ("primal_infeasible", "dual_infeasible"),
    "qpsolvers:piqp": ("primal_infeasible", "dual_infeasible"),
    "qpsolvers:proxqp": ("primal_infeasible", "dual_infeasible"),
    "qpsolvers:quadprog": ("primal_infeasible", "error"),
    "casadi:qpoases": ("primal_infeasible", "dual_infeasible"),
    "casadi:osqp": ("primal_infeasible", "dual_infeasible"),
    "casadi:qrqp": ("error", "error"),
    "casadi:proxqp": ("max_iter", "max_iter"),
    "casadi:daqp": ("primal_infeasible", "error"),
    "casadi:highs": ("primal_infeasible", "dual_infeasible"),
}
#: solvers requiring P positive definite
_NEEDS_PD = {
    "qpsolvers:quadprog": "quadprog requires P positive definite",
    "casadi:daqp": "DAQP through CasADi requires P positive definite",
    "casadi:qrqp": "qrqp fails on singular P (LP / unbounded direction)",
}
#: (solver, case) pairs that genuinely fail on degenerate input, with the reason
_DEGENERATE = {
    ("casadi:qrqp", "redundant"): "qrqp cannot handle linearly dependent constraints",
    ("casadi:daqp", "redundant"): "DAQP rejects linearly dependent equality rows",
    (
        "qpsolvers:clarabel",
        "unconstrained",
    ): "qpsolvers' unconstrained shortcut (scipy lsqr, default tolerance) fails its own "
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
    kw = solver_settings(solver)
    if not sol.found:  # honest miss at 1e-9 (HiGHS's QP dual floor ~1e-7, CasADi's ProxQP gap)
        assert sol.status is QPStatus.SOLVED_INACCURATE and sol.x is not None, sol.status
        assert not contract_met(prob, sol, kw["eps_abs"], kw["eps_rel"])
        assert solver in CANNOT_MEET or solver.endswith("highs") or solver == "proxqp", solver
        return
    assert sol.status is QPStatus.SOLVED and sol.status.ok
    assert contract_met(prob, sol, kw["eps_abs"], kw["eps_rel"])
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
    # CasADi's ProxQP runs to max_iter in 3-5 s on the idle 2-core machine (the time limit is
    # enforced by re-runs, solve_in_runs): under CI's load that came close to the 10 s default and
    # once reached it (time_limit); the status asserted here is the solver's, not the machine's
    settings = {"time_limit": 120.0} if solver in ("casadi:proxqp", "qpsolvers:proxqp") else {}
    sol = solve(CASES[kind].problem, solver, **settings)
    # never a usable x, never an exception
    assert not sol.found
    assert sol.x is None and np.isnan(sol.objective) and sol.primal_residual == np.inf
    assert solver in EXPECTED_STATUS, f"{solver}: add it to EXPECTED_STATUS"
    expected = EXPECTED_STATUS[solver][0 if kind == "infeasible" else 1]
    assert sol.status == QPStatus(expected), f"{solver}: {sol.status} ({sol.info!r})"


def test_plain_alias_maps_to_qpsolvers():
    prob = CASES["box_only"].problem
    assert solve(prob, "clarabel").solver == "qpsolvers:clarabel"
    assert solve(prob, "osqp").solver == "osqp"
    assert solve(prob, "proxqp").solver == "proxqp"


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 7), m=st.integers(0, 5))
def test_random_feasible_qps_found_means_accurate(seed, n, m):
    """Random feasible QPs (feasible by construction) at the strict contract 1e-9: for osqp,
    proxqp, proxqp_sparse and clarabel, ``found`` implies the contract holds by an independent
    residual computation, KKT and agreement with the independent reference; a miss is reported
    as solved_inaccurate (x kept) or max_iter, never as found.

    (Before the contract, ProxQP returned ``solved`` on some of these with the true duality gap
    at 1e-3..0.8 and x off by up to 0.1: the intermittent failure of this test.)"""
    rng = np.random.default_rng(seed)
    P = rand_pd(rng, n)
    x0 = rng.uniform(-1, 1, n)
    C = rng.standard_normal((m, n))
    width = rng.uniform(0.0, 1.0, m)
    l = np.where(rng.random(m) < 0.2, -np.inf, C @ x0 - width)
    u = np.where(rng.random(m) < 0.2, np.inf, C @ x0 + width)
    prob = QuadraticProgram(
        P,
        5 * rng.standard_normal(n),
        C=C if m else None,
        l=l if m else None,
        u=u if m else None,
        lb=x0 - 1.0,
        ub=x0 + rng.uniform(0.1, 1.0, n),
    )
    x_ref, _ = reference(prob)
    for solver in ("osqp", "proxqp", "proxqp_sparse", "clarabel"):
        kw = solver_settings(solver)
        sol = solve(prob, solver, **kw)
        if not sol.found:
            assert sol.status in (QPStatus.SOLVED_INACCURATE, QPStatus.MAX_ITER), sol.status
            assert (sol.x is not None) is (sol.status is QPStatus.SOLVED_INACCURATE)
            assert not contract_met(prob, sol, kw["eps_abs"], kw["eps_rel"])
            continue
        assert contract_met(prob, sol, kw["eps_abs"], kw["eps_rel"]), (solver, sol)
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
    for c, a, b in zip(C[:, 0], l, u, strict=False):
        r = sorted((a / c, b / c))
        lo, hi = max(lo, r[0]), min(hi, r[1])
    assert lo < hi and prob.q[0] > 0 and -prob.q[0] / P[0, 0] < lo  # feasible, optimum at the lower end
    sol = solve(prob, solver, eps_abs=1e-9)
    assert sol.found and abs(sol.x[0] - lo) < 1e-6


HIGHS_ROUTES = [s for s in ("qpsolvers:highs", "casadi:highs") if s in available_solvers()]


@pytest.mark.parametrize("solver", HIGHS_ROUTES)
def test_highs_far_optimum_of_a_bounded_qp_is_not_called_unbounded(solver):
    """HiGHS's answer beyond its 1e7 ray bound was turned into dual_infeasible whatever the problem:
    a strictly convex QP (never unbounded) with its optimum at x = (2e7, -1), and a box-bounded one,
    were called unbounded. Now only a ray of unbounded descent is; a far point that misses the
    contract stays solved_inaccurate, and the optimum is checked against the closed form -P^-1 q."""
    qp = QuadraticProgram(np.diag([1e-3, 1.0]), np.array([-2e4, 1.0]), C=np.array([[1.0, -1.0]]), l=[-np.inf], u=[3e7])
    sol = solve(qp, solver)
    assert sol.status in (QPStatus.SOLVED, QPStatus.SOLVED_INACCURATE)
    np.testing.assert_allclose(sol.x, [2e7, -1.0], rtol=1e-3, atol=1e-3)
    box = QuadraticProgram(np.eye(2), np.array([-2e7, 1.0]), lb=[-1e8, -1e8], ub=[1e8, 1e8])
    assert solve(box, solver, eps_abs=1e-9, eps_rel=0).status is not QPStatus.DUAL_INFEASIBLE


def test_descent_ray_test_against_the_definition():
    """is_descent_ray: P d = 0 and q'd < 0 and d in the constraints' recession cone, each part
    failing on its own (sampled unit directions, compared with the definition evaluated here)."""
    from shoulder_opt.qp.backends.base import is_descent_ray

    P = np.diag([0.0, 1.0, 0.0])  # free directions e0 and e2
    q = np.array([-1.0, 0.0, 1.0])
    C, l, u = np.array([[1.0, 0.0, 1.0]]), np.array([-np.inf]), np.array([5.0])
    rng = np.random.default_rng(0)
    for lb, ub in ((None, None), ([-np.inf, -1, -np.inf], [np.inf, 1, 0.0])):
        qp = QuadraticProgram(P, q, C=C, l=l, u=u, lb=lb, ub=ub)
        directions = [*rng.normal(size=(200, 3)), *(rng.normal(size=(200, 3)) * [1.0, 0.0, 1.0])]
        outcomes = []
        for d in directions:
            d = d / np.linalg.norm(d)
            cone = (C @ d)[0] <= 1e-12 and (ub is None or d[2] <= 1e-12)
            expected = abs(d[1]) <= 1e-12 and q @ d < 0 and cone
            assert is_descent_ray(qp, d) == expected
            outcomes.append(expected)
        assert 20 < sum(outcomes) < 200  # both answers sampled
