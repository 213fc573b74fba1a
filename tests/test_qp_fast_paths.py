"""Fast paths of the persistent handles: float64 arrays of the right shape skip the converting
checks, ProxSuite's result buffers are read through cached views. They must give the same
results as the checked path (lists, other dtypes) and reject the same bad inputs."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from qp_cases import check_kkt, kkt_tol, rand_pd, solver_settings

from shoulder_opt.errors import ProblemError
from shoulder_opt.qp import QuadraticProgram, make_solver, solve

NATIVE = ["osqp", "proxqp", "proxqp_sparse"]


def _problem(seed: int = 3) -> QuadraticProgram:
    rng = np.random.default_rng(seed)
    n = 10
    P = rand_pd(rng, n) + n * np.eye(n)
    A = rng.standard_normal((2, n))
    C = rng.standard_normal((4, n))
    x0 = rng.uniform(-0.2, 0.2, n)
    return QuadraticProgram(
        sp.csc_matrix(P),
        rng.standard_normal(n),
        A=sp.csc_matrix(A),
        b=A @ x0,
        C=sp.csc_matrix(C),
        l=C @ x0 - 0.2,
        u=C @ x0 + 0.2,
        lb=-np.ones(n),
        ub=np.ones(n),
    )


def _sequence(prob: QuadraticProgram, seed: int = 4):
    rng = np.random.default_rng(seed)
    for k in range(6):
        yield dict(
            q=prob.q + 0.3 * rng.standard_normal(prob.n),
            b=prob.b * (1 + 0.1 * k),
            l=prob.l - 0.05 * k,
            u=prob.u + 0.02 * k,
            lb=-np.ones(prob.n) * (1 - 0.05 * k),
            ub=np.ones(prob.n) * (1 + 0.1 * k),
        )
    yield dict(l=prob.l - 0.3)  # one side only: the stored u pairs with it
    yield dict(ub=np.full(prob.n, 0.5))


@pytest.mark.parametrize("solver", NATIVE)
def test_float64_arrays_and_lists_give_identical_solutions(solver):
    prob = _problem()
    fast, checked = (
        make_solver(prob, solver, **solver_settings(solver)),
        make_solver(prob, solver, **solver_settings(solver)),
    )
    fast.solve()
    checked.solve()
    for kw in _sequence(prob):
        fast.update(**kw)
        checked.update(**{k: v.tolist() for k, v in kw.items()})  # lists: the converting path
        a, b = fast.solve(), checked.solve()
        assert a.found and b.found
        # same data into the same algorithm: equal up to round-off (two ProxSuite dense
        # instances differ in the last bits with their buffers' alignment)
        for name in ("x", "y", "z", "z_box"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-12)
        assert a.iterations == b.iterations
        cur = fast.problem
        for key in kw:
            np.testing.assert_array_equal(getattr(cur, key), getattr(checked.problem, key))
        check_kkt(cur, a, kkt_tol(solver))
        # and the same as a fresh solve of the current data
        np.testing.assert_allclose(a.x, solve(cur, solver, **solver_settings(solver)).x, atol=100 * kkt_tol(solver))


@pytest.mark.parametrize("solver", NATIVE)
def test_solutions_keep_their_values_after_later_solves(solver):
    # ProxSuite's result buffers are read through cached views: each solution must hold copies
    prob = _problem()
    h = make_solver(prob, solver, **solver_settings(solver))
    sols, xs = [], []
    for kw in _sequence(prob):
        h.update(**kw)
        s = h.solve()
        sols.append(s)
        xs.append((s.x.copy(), s.z.copy(), s.z_box.copy()))
    assert not np.array_equal(xs[0][0], xs[-1][0])
    for s, (x, z, zb) in zip(sols, xs, strict=False):
        np.testing.assert_array_equal(s.x, x)
        np.testing.assert_array_equal(s.z, z)
        np.testing.assert_array_equal(s.z_box, zb)
        check_kkt(s.problem, s, kkt_tol(solver))  # each against the data it was solved for


@pytest.mark.parametrize("solver", NATIVE)
def test_caller_mutation_after_update_does_not_change_the_handle(solver):
    prob = _problem()
    h = make_solver(prob, solver, **solver_settings(solver))
    q = prob.q + 1.0
    h.update(q=q)
    s = h.solve()
    q[:] = 1e6  # the caller reuses its buffer
    np.testing.assert_array_equal(h.problem.q, prob.q + 1.0)
    np.testing.assert_array_equal(s.problem.q, prob.q + 1.0)


@pytest.mark.parametrize("solver", NATIVE)
@pytest.mark.parametrize("as_list", [False, True], ids=["ndarray", "list"])
@pytest.mark.parametrize(
    "field, bad",
    [
        ("q", np.nan),
        ("q", np.inf),
        ("b", -np.inf),
        ("b", np.nan),
        ("l", np.nan),
        ("u", np.nan),
        ("lb", np.nan),
        ("ub", np.nan),
        ("l", 5.0),  # above the stored u
        ("ub", -5.0),  # below the stored lb
    ],
)
def test_bad_values_rejected_on_both_paths(solver, as_list, field, bad):
    prob = _problem()
    h = make_solver(prob, solver, **solver_settings(solver))
    ref = h.solve()
    v = np.array(getattr(prob, field), dtype=float)
    v[1] = bad
    with pytest.raises(ProblemError):
        h.update(**{field: v.tolist() if as_list else v})
    s = h.solve()  # unchanged and usable
    assert s.found
    np.testing.assert_allclose(s.x, ref.x, atol=1e-7)
    np.testing.assert_array_equal(getattr(h.problem, field), getattr(prob, field))


@pytest.mark.parametrize("solver", NATIVE)
def test_wrong_shapes_and_dtypes(solver):
    prob = _problem()
    h = make_solver(prob, solver, **solver_settings(solver))
    for kw in (
        dict(q=np.zeros(prob.n + 1)),
        dict(b=np.zeros(3)),
        dict(l=np.zeros((2, 3))),
        dict(lb=np.zeros(prob.n - 1)),
    ):
        with pytest.raises(ProblemError):
            h.update(**kw)
    # float32 / int arrays go through the converting path and mean the same numbers
    q32 = prob.q.astype(np.float32)
    h.update(q=q32)
    np.testing.assert_array_equal(h.problem.q, q32.astype(np.float64))
    qbe = (prob.q + 0.5).astype(">f8")  # float64, but not the native dtype object
    h.update(q=qbe)
    np.testing.assert_array_equal(h.problem.q, prob.q + 0.5)
    assert h.problem.q.dtype.isnative
    h.update(lb=-np.ones(prob.n, dtype=int))
    assert h.problem.lb.dtype == np.float64
    assert h.solve().found
