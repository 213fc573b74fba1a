"""Validation paths of QuadraticProgram, the registry and the handle's update."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from shoulder_opt.errors import ProblemError, QPError, SolverError, SolverNotFound
from shoulder_opt.qp import QPStatus, QuadraticProgram, available_solvers, make_solver, solve

P2 = np.array([[2.0, 0.5], [0.5, 1.0]])


def test_properties_and_objective():
    qp = QuadraticProgram(P2, [1.0, -1.0], A=[[1.0, 1.0]], b=[1.0], C=np.eye(2), l=[-1, -1], u=[1, 1], lb=[-2, -2])
    assert (qp.n, qp.n_eq, qp.n_in) == (2, 1, 2)
    assert np.all(qp.ub == np.inf)
    x = np.array([0.3, 0.7])
    assert qp.objective(x) == pytest.approx(0.5 * x @ P2 @ x + x @ [1.0, -1.0])
    for bad in ([np.nan, 1.0], ["a", "b"], [1.0, 2.0, 3.0]):
        with pytest.raises(ProblemError, match="x must be"):
            qp.objective(bad)
    with pytest.raises(ValueError):
        qp.q[0] = 5.0  # vectors are read-only
    with pytest.raises(AttributeError):
        qp.q = np.zeros(2)  # frozen


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(P=np.ones((2, 3)), q=np.ones(2)), "P"),
        (dict(P=P2, q=np.ones(3)), "q"),
        (dict(P=np.array([[1.0, 1.0], [0.0, 1.0]]), q=np.ones(2)), "symmetric"),
        (dict(P=sp.csc_matrix(np.array([[1.0, 1.0], [0.0, 1.0]])), q=np.ones(2)), "symmetric"),
        (dict(P=P2, q=[np.nan, 0.0]), "q"),
        (dict(P=P2, q=[np.inf, 0.0]), "q"),
        (dict(P=P2, q=np.ones(2), A=np.ones((1, 3)), b=[1.0]), "A"),
        (dict(P=P2, q=np.ones(2), A=np.ones((1, 2))), "b"),
        (dict(P=P2, q=np.ones(2), A=np.ones((1, 2)), b=[1.0, 2.0]), "b"),
        (dict(P=P2, q=np.ones(2), C=np.ones((2, 2)), l=[0, 2], u=[1, 1]), "l > u"),
        (dict(P=P2, q=np.ones(2), C=np.ones((2, 2)), l=[0, np.nan]), "l"),
        (dict(P=P2, q=np.ones(2), C=np.ones((2, 2)), u=[1.0]), "u"),
        (dict(P=P2, q=np.ones(2), l=[0.0, 0.0]), "without C"),
        (dict(P=P2, q=np.ones(2), lb=[1, 1], ub=[0, 2]), "lb > ub"),
        (dict(P=P2, q=np.ones(2), C=[[np.inf, 0.0]]), "C"),
    ],
)
def test_problem_errors_name_the_field(kwargs, field):
    with pytest.raises(ProblemError, match=field) as err:
        QuadraticProgram(**kwargs)
    assert isinstance(err.value, ValueError) and isinstance(err.value, QPError)


def test_infinite_bounds_allowed_and_mm_sparse_input():
    qp = QuadraticProgram(
        sp.coo_matrix(P2),
        [1, 1],
        C=sp.csr_matrix(np.eye(2)),
        l=[-np.inf, 0],
        u=[np.inf, np.inf],
        lb=[-np.inf, -1],
        ub=[np.inf, 1],
    )
    assert sp.issparse(qp.P) and qp.P.format == "csc"
    assert solve(qp, "osqp").found


def test_unknown_solver_lists_installed_and_extra():
    qp = QuadraticProgram(P2, np.ones(2))
    with pytest.raises(SolverNotFound) as err:
        solve(qp, "no_such_solver")
    msg = str(err.value)
    assert "osqp" in msg and "pip install shoulder_opt[solvers]" in msg
    assert isinstance(err.value, ValueError)
    with pytest.raises(SolverNotFound, match="shoulder_opt\\[solvers\\]"):
        make_solver(qp, "qpsolvers:gurobi")


def test_available_solvers_has_native_backends():
    names = available_solvers()
    for name in ("osqp", "proxqp", "proxqp_sparse"):
        assert name in names
    assert any(n.startswith("qpsolvers:") for n in names)
    assert any(n.startswith("casadi:") for n in names)


def test_unsupported_common_setting_warns_and_bad_setting_raises():
    qp = QuadraticProgram(P2, np.ones(2))
    with pytest.warns(RuntimeWarning, match="time_limit"):  # CasADi's OSQP interface has none
        assert solve(qp, "casadi:osqp", time_limit=1.0).found
    with pytest.raises(SolverError):
        make_solver(qp, "osqp", not_an_osqp_setting=3)
    with pytest.raises(SolverError):
        make_solver(qp, "proxqp", not_a_proxqp_setting=3)


def test_passthrough_setting_reaches_solver():
    qp = QuadraticProgram(P2, np.ones(2), C=np.eye(2), l=[0.1, 0.1], u=[1, 1])
    sol = solve(qp, "osqp", max_iter=1, eps_abs=1e-12, eps_rel=1e-12, check_termination=1)
    assert sol.status == QPStatus.MAX_ITER and not sol.found and sol.x is None


@pytest.fixture
def handle():
    C = sp.csc_matrix(np.array([[1.0, 0.0], [1.0, 1.0]]))
    qp = QuadraticProgram(sp.csc_matrix(P2), np.ones(2), C=C, l=[-1, -1], u=[1, 1], lb=[-5, -5], ub=[5, 5])
    return make_solver(qp, "osqp", eps_abs=1e-9, eps_rel=1e-9)


@pytest.mark.parametrize(
    "kwargs, exc",
    [
        (dict(q=np.ones(3)), ProblemError),
        (dict(q=[np.nan, 1.0]), ProblemError),
        (dict(l=[2.0, 2.0]), ProblemError),  # l > u with the stored u
        (dict(u=[np.nan, 1.0]), ProblemError),
        (dict(lb=np.zeros(3)), ProblemError),
        (dict(b=[1.0]), ProblemError),  # no equality rows
        (dict(C=np.ones((3, 2))), ProblemError),
        (dict(C=np.array([[1.0, 2.0], [1.0, 1.0]])), SolverError),  # (0, 1) outside pattern
        (dict(C=sp.csc_matrix(np.array([[1.0, 2.0], [1.0, 1.0]]))), SolverError),
        (dict(P=np.array([[2.0, 0.1], [0.2, 1.0]])), ProblemError),  # asymmetric
        (dict(A=np.ones((1, 2))), SolverError),  # set up without A
    ],
)
def test_update_errors(handle, kwargs, exc):
    with pytest.raises(exc):
        handle.update(**kwargs)
    assert handle.solve().found  # handle still usable


def test_update_accepts_dense_and_sparse_same_pattern(handle):
    Cd = np.array([[2.0, 0.0], [0.5, 1.0]])
    handle.update(C=Cd)
    s1 = handle.solve()
    handle.update(C=sp.csr_matrix(Cd))
    s2 = handle.solve()
    # a sparse matrix with an explicit zero inside the pattern is fine too
    Cz = sp.csc_matrix(Cd)
    Cz.data[1] = 0.0
    handle.update(C=Cz)
    assert handle.problem.C.toarray()[1, 0] == 0.0
    np.testing.assert_allclose(s1.x, s2.x, atol=1e-6)
    assert handle.problem.C.shape == (2, 2)
