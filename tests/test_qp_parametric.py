"""Persistent handles: update-then-solve equals a fresh solve; warm starts help."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from qp_cases import check_kkt, kkt_tol, rand_pd, reference, solver_settings, solvers

from shoulder_opt.errors import ProblemError
from shoulder_opt.qp import QPStatus, QuadraticProgram, available_solvers, make_solver, solve


def _base_problem(seed: int = 7, sparse: bool = True) -> QuadraticProgram:
    rng = np.random.default_rng(seed)
    n = 8
    P = rand_pd(rng, n)
    P[np.abs(P) < 0.8] = 0.0  # genuinely sparse, still symmetric
    P += n * np.eye(n)
    A = np.zeros((1, n))
    A[0, :4] = 1.0
    C = rng.standard_normal((5, n))
    C[np.abs(C) < 0.5] = 0.0
    x0 = rng.uniform(-0.2, 0.2, n)
    conv = sp.csc_matrix if sparse else np.asarray
    return QuadraticProgram(
        conv(P),
        rng.standard_normal(n),
        A=conv(A),
        b=A @ x0,
        C=conv(C),
        l=C @ x0 - 0.3,
        u=C @ x0 + 0.3,
        lb=-0.5 * np.ones(n),
        ub=0.5 * np.ones(n),
    )


def _updates(prob: QuadraticProgram, rng):
    """Sequence of update kwargs: vectors, then matrix values on the same pattern."""
    n = prob.n
    P = prob.P.toarray() if sp.issparse(prob.P) else np.array(prob.P)
    C = prob.C.toarray() if sp.issparse(prob.C) else np.array(prob.C)
    yield dict(q=rng.standard_normal(n))
    yield dict(l=prob.l - 0.1, u=prob.u + 0.05)
    yield dict(lb=-0.4 * np.ones(n), ub=0.45 * np.ones(n), b=prob.b * 0.5)
    C2 = C * (1 + 0.2 * rng.standard_normal(C.shape))
    yield dict(C=sp.csc_matrix(C2) if sp.issparse(prob.C) else C2)
    P2 = P * 1.3
    yield dict(P=P2, q=rng.standard_normal(n))  # dense P for a sparse problem too
    yield dict(C=C, A=2.0 * (prob.A.toarray() if sp.issparse(prob.A) else prob.A))


@pytest.mark.parametrize("sparse", [True, False], ids=["sparse", "dense"])
@pytest.mark.parametrize("solver", solvers())
def test_update_then_solve_equals_fresh_solve(solver, sparse):
    prob = _base_problem(sparse=sparse)
    settings = solver_settings(solver)
    handle = make_solver(prob, solver, **settings)
    first = handle.solve()
    assert first.x is not None, first.status
    rng = np.random.default_rng(3)
    tol = kkt_tol(solver)
    for kw in _updates(prob, rng):
        handle.update(**kw)
        sol = handle.solve()
        cur = handle.problem
        fresh = solve(cur, solver, **settings)
        # same solver, same data: the same verdict; x kept for best effort (solved_inaccurate)
        assert sol.status is fresh.status and sol.x is not None, (kw.keys(), sol.status)
        check_kkt(cur, sol, tol)
        x_ref, f_ref = reference(cur)
        np.testing.assert_allclose(sol.x, fresh.x, atol=100 * tol)
        np.testing.assert_allclose(sol.x, x_ref, atol=100 * tol)
        assert sol.objective == pytest.approx(f_ref, rel=10 * tol, abs=10 * tol)
    # the first solution still refers to the data it was solved for
    assert first.problem.q is prob.q or np.array_equal(first.problem.q, prob.q)
    check_kkt(prob, first, tol)


def _sequence(n_steps: int = 15):
    prob = _base_problem(seed=11)
    rng = np.random.default_rng(5)
    qs = [prob.q + 0.02 * k * rng.standard_normal(prob.n) for k in range(n_steps)]
    return prob, qs


@pytest.mark.parametrize("solver", ["osqp", "proxqp", "proxqp_sparse"])
def test_warm_start_reduces_iterations(solver):
    prob, qs = _sequence()
    settings = dict(eps_abs=1e-6, eps_rel=1e-6)
    if solver.startswith("proxqp"):
        settings["check_duality_gap"] = True
    handle = make_solver(prob, solver, **settings)
    handle.solve()
    warm = cold = 0
    for q in qs[1:]:
        handle.update(q=q)
        sol = handle.solve()
        assert sol.found
        warm += sol.iterations
        cold_sol = solve(prob.replace(q=q), solver, **settings)
        cold += cold_sol.iterations
        np.testing.assert_allclose(sol.x, cold_sol.x, atol=1e-3)
    assert warm < cold, (warm, cold)


@pytest.mark.parametrize("solver", ["osqp", "proxqp", "proxqp_sparse"])
def test_explicit_warm_start_at_solution(solver):
    prob = _base_problem(seed=2)
    if solver == "proxqp":
        # dense ProxQP ignores explicit warm starts when there are box bounds (see backend)
        prob = prob.replace(lb=None, ub=None)
    ref = solve(prob, solver, eps_abs=1e-9, eps_rel=1e-9)
    cold = solve(prob, solver, eps_abs=1e-6, eps_rel=1e-6)
    handle = make_solver(prob, solver, eps_abs=1e-6, eps_rel=1e-6)
    handle.warm_start(x=ref.x, y=ref.y, z=ref.z, z_box=ref.z_box)
    sol = handle.solve()
    assert sol.found and sol.iterations < cold.iterations
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-4)


@pytest.mark.parametrize("solver", ["qpsolvers:clarabel", "casadi:qpoases"])
def test_fallback_handles_accept_warm_start(solver):
    prob = _base_problem(seed=4)
    handle = make_solver(prob, solver)
    ref = handle.solve()
    handle.warm_start(x=ref.x)
    handle.update(q=prob.q * 1.1)
    sol = handle.solve()
    fresh = solve(prob.replace(q=prob.q * 1.1), solver)
    np.testing.assert_allclose(sol.x, fresh.x, atol=1e-6)


def test_failure_in_handle_then_recovery():
    prob = _base_problem(seed=9)
    handle = make_solver(prob, "osqp")
    assert handle.solve().found
    # make the box infeasible against the equality row: 4 vars summing to 10 within [-.5,.5]
    handle.update(b=[10.0])
    bad = handle.solve()
    assert not bad.found and bad.x is None and bad.status.value == "primal_infeasible"
    handle.update(b=prob.b)
    assert handle.solve().found


def test_proxqp_dense_box_warm_start_is_ignored_with_warning():
    prob = _base_problem(seed=2)
    handle = make_solver(prob, "proxqp")
    with pytest.warns(RuntimeWarning, match="proxqp_sparse"):
        handle.warm_start(x=np.zeros(prob.n))
    assert handle.solve().found


def _moving_zeros_problems(seed: int = 21, n: int = 8, m: int = 6):
    """Same-shape QPs (feasible around a common ``x0``) whose matrices' exact zeros move.

    ``P`` (positive definite), ``A`` and ``C`` have random zero entries, at different
    positions in each QP (the first has many, the second none). A handle set up on the first
    with dense arrays reserves every entry, so any update is on its pattern; backends that
    rebuild a sparse matrix from the values would see a different pattern at each update
    (the proxqp_sparse bug: 'solved' with a primal residual ~1e-1).
    """
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-0.2, 0.2, n)
    out = []
    for frac in (0.6, 0.0, 0.5, 0.7):
        M = rng.standard_normal((n, n))
        P = M @ M.T
        mask = np.triu(rng.random((n, n)) < frac, 1)
        P[mask | mask.T] = 0.0
        P += (np.abs(P).sum(axis=1).max() + 1.0) * np.eye(n)  # diagonally dominant: P > 0
        A = rng.standard_normal((2, n))
        A[rng.random(A.shape) < frac] = 0.0
        A[:, 0] = 1.0  # full row rank
        A[1, 1] = 3.0
        C = rng.standard_normal((m, n))
        C[rng.random(C.shape) < frac] = 0.0
        out.append(
            QuadraticProgram(
                P,
                rng.standard_normal(n),
                A=A,
                b=A @ x0,
                C=C,
                l=C @ x0 - 0.2,
                u=C @ x0 + 0.1,
                lb=x0 - 0.3,
                ub=x0 + rng.uniform(0.05, 0.3, n),
            )
        )
    return out


@pytest.mark.parametrize("storage", ["dense", "sparse_explicit"])
@pytest.mark.parametrize("solver", solvers())
def test_update_with_moving_zeros_equals_fresh_solve(solver, storage):
    """Regression: update-then-solve on a pattern with entries that are zero in one QP and
    nonzero in the next equals a fresh solve and the independent reference (all backends)."""
    probs = _moving_zeros_problems()
    if storage == "sparse_explicit":
        # sparse matrices storing every entry (explicit zeros): the same full pattern
        def full(M):
            M = np.asarray(M)
            rows, cols = np.indices(M.shape)
            return sp.csc_matrix((M.ravel(), (rows.ravel(), cols.ravel())), shape=M.shape)

        probs = [p.replace(P=full(p.P), A=full(p.A), C=full(p.C)) for p in probs]
    settings = solver_settings(solver)
    tol = kkt_tol(solver)
    handle = make_solver(probs[0], solver, **settings)
    assert handle.solve().x is not None
    for prob in probs[1:]:
        handle.update(P=prob.P, A=prob.A, C=prob.C, q=prob.q, b=prob.b, l=prob.l, u=prob.u, lb=prob.lb, ub=prob.ub)
        sol = handle.solve()
        fresh = solve(prob, solver, **settings)
        assert sol.status is fresh.status and sol.x is not None, (sol.status, fresh.status)
        check_kkt(prob, sol, tol)  # the data given, not the handle's own copy
        x_ref, f_ref = reference(prob)
        np.testing.assert_allclose(sol.x, fresh.x, atol=100 * tol)
        np.testing.assert_allclose(sol.x, x_ref, atol=100 * tol)
        assert sol.objective == pytest.approx(f_ref, rel=10 * tol, abs=10 * tol)
        assert sol.primal_residual <= 10 * tol * (1 + np.abs(prob.q).max())


@pytest.mark.parametrize("solver", solvers())
def test_solutions_are_read_only_and_cannot_spoil_the_next_warm_start(solver):
    """The handle warm-starts from the last solution: a caller writing NaN into ``x`` made the next
    solve fail (qpsolvers:osqp: max_iter) while the first still said found."""
    prob = _base_problem(sparse=False)
    handle = make_solver(prob, solver, **solver_settings(solver))
    first = handle.solve()
    assert first.x is not None, first.status
    for name in ("x", "y", "z", "z_box"):
        value = getattr(first, name)
        if value is not None:
            with pytest.raises(ValueError, match="read-only"):
                value[:] = np.nan
    again = handle.solve()
    assert again.status is first.status
    np.testing.assert_allclose(again.x, first.x, atol=1e-5)


def test_a_problem_without_variables_is_refused():
    with pytest.raises(ProblemError, match="no variables"):
        QuadraticProgram(np.zeros((0, 0)), np.zeros(0), A=np.zeros((1, 0)), b=[1.0])


@pytest.mark.parametrize("solver", solvers())
def test_warm_start_refuses_duals_of_constraints_the_handle_does_not_have(solver):
    """z_box on a handle without bounds was dropped (update(lb=...) was refused); a solution's own
    (empty or None) duals still round-trip."""
    prob = QuadraticProgram(P=np.eye(2), q=np.ones(2), C=np.ones((1, 2)), l=[-1.0], u=[1.0])
    handle = make_solver(prob, solver, **solver_settings(solver))
    sol = handle.solve()
    handle.warm_start(x=sol.x, y=sol.y, z=sol.z, z_box=sol.z_box)
    for kwargs in ({"z_box": [5.0, 5.0]}, {"y": [1.0]}):
        with pytest.raises(ProblemError, match="no such constraints"):
            handle.warm_start(**kwargs)


@pytest.mark.skipif("casadi:qpoases" not in available_solvers(), reason="casadi:qpoases not installed")
def test_qpoases_handle_recovers_after_a_failed_solve():
    """CasADi's qpOASES plugin hot-starts from its last solve: after an infeasible update (and a
    scaled q it wrongly calls infeasible) every later solve of the handle was primal_infeasible,
    the original data too. The handle now starts afresh after a failure: it solves what a fresh
    solve of the same data solves, to the same x."""
    rng = np.random.default_rng(0)
    n, m = 4, 3
    M = rng.normal(size=(n, n))
    P, q = M @ M.T + 0.1 * np.eye(n), rng.normal(size=n)
    C, x0 = rng.normal(size=(m, n)), rng.normal(size=n)
    Cx, A = C @ x0, rng.normal(size=(1, n))
    prob = QuadraticProgram(P, q, A=A, b=A @ x0, C=C, l=Cx - 1, u=Cx + 1, lb=x0 - 2, ub=x0 + 2)
    h = make_solver(prob, "casadi:qpoases")
    assert h.solve().found
    h.update(l=np.r_[Cx[0] + 5, Cx[1:] - 1], u=np.r_[Cx[0] + 6, Cx[1:] + 1], lb=x0 - 0.01, ub=x0 + 0.01)
    assert h.solve().status is QPStatus.PRIMAL_INFEASIBLE  # |C_0 (x - x0)| <= 0.01 |C_0|_1 < 5
    h.update(l=Cx - 1, u=Cx + 1, lb=x0 - 2, ub=x0 + 2, q=q * 1e12)
    h.solve()
    for scale in (1.0, 2.0):
        h.update(q=q * scale)
        sol, fresh = h.solve(), solve(h.problem, "casadi:qpoases")
        assert sol.found and fresh.found
        np.testing.assert_allclose(sol.x, fresh.x, atol=1e-7)
