"""The accuracy contract: ``found`` means "accurate as asked" on every backend.

qpsolvers' own test problems with every installed backend at three settings (strict
``eps_abs=1e-8, eps_rel=0``; ``eps_abs`` only; the layer's defaults): a found solution meets the
contract by an independent computation (``qp_cases.contract_met``, written from docs/qp.md) and
matches qpsolvers' reference solution; a claimed but missed success is ``solved_inaccurate``
with ``x`` kept; infeasible / unbounded problems are never found.
"""

from __future__ import annotations

import numpy as np
import pytest
from qp_cases import CANNOT_MEET, contract_met, solvers
from qpsolvers_problems import problems

from shoulder_opt.errors import ProblemError
from shoulder_opt.qp import QPStatus, QuadraticProgram, make_solver, solve
from shoulder_opt.qp.contract import EPS_ABS, EPS_REL, Accuracy

PROBLEMS = {p.name: p for p in problems()}
#: name -> (settings, eps_abs, eps_rel of the contract they mean)
SETTINGS = {
    "strict": ({"eps_abs": 1e-8, "eps_rel": 0.0}, 1e-8, 0.0),
    "eps_abs_only": ({"eps_abs": 1e-8}, 1e-8, EPS_REL),
    "defaults": ({}, EPS_ABS, EPS_REL),
}
#: solvers needing P > 0 cannot take the problems with a singular P (they report error)
_NEEDS_PD = {"qpsolvers:quadprog", "casadi:daqp", "casadi:qrqp"}


@pytest.mark.parametrize("setting", sorted(SETTINGS))
@pytest.mark.parametrize("solver", solvers())
def test_found_means_the_contract_holds(solver, setting):
    kw, eps_abs, eps_rel = SETTINGS[setting]
    found = 0
    for case in PROBLEMS.values():
        sol = solve(case.problem, solver, **kw)
        assert isinstance(sol.status, QPStatus)
        assert (sol.x is not None) is (sol.status in (QPStatus.SOLVED, QPStatus.SOLVED_INACCURATE))
        if case.expect != "solved":
            assert not sol.found, (case.name, sol.status)
            continue
        if sol.status is QPStatus.SOLVED_INACCURATE:  # best effort, and truly outside
            assert not contract_met(case.problem, sol, eps_abs, eps_rel), case.name
        if not sol.found:
            continue
        found += 1
        assert sol.status.ok
        assert contract_met(case.problem, sol, eps_abs, eps_rel), (case.name, sol)
        if case.x is not None and setting == "strict":
            # strongly convex references: x accurate to what the residuals allow
            np.testing.assert_allclose(sol.x, case.x, atol=1e-5, err_msg=case.name)
    if setting == "defaults" and solver not in CANNOT_MEET:  # most of them at the defaults
        assert found >= (4 if solver in _NEEDS_PD else 5), found


def test_eps_abs_alone_keeps_the_layer_eps_rel():
    """Regression (issue 12): eps_abs=1e-8 alone on osqp left OSQP's eps_rel=1e-3 in force and
    qpsut03 came back solved with x off by 0.32."""
    case = PROBLEMS["qpsut03"]
    sol = solve(case.problem, "osqp", eps_abs=1e-8)
    if sol.found:
        np.testing.assert_allclose(sol.x, case.x, atol=1e-4)
    h = make_solver(case.problem, "osqp", eps_abs=1e-8)
    assert h.accuracy == Accuracy(1e-8, EPS_REL, 1e-8, EPS_REL)
    assert h.settings["eps_rel"] == EPS_REL


def test_contract_defaults_and_errors():
    assert Accuracy.from_settings({}) == Accuracy(EPS_ABS, EPS_REL, EPS_ABS, EPS_REL)
    assert Accuracy.from_settings({"eps_abs": 1e-9, "eps_rel": 0}) == Accuracy(1e-9, 0, 1e-9, 0)
    for bad in ({"eps_abs": -1.0}, {"eps_rel": float("nan")}, {"eps_abs": 0, "eps_rel": 0}, {"eps_gap_abs": "x"}):
        with pytest.raises(ProblemError):
            Accuracy.from_settings(bad)


def _nonconvex() -> QuadraticProgram:
    return QuadraticProgram(
        np.diag([1.0, -1.0]), np.zeros(2), C=np.ones((1, 2)), l=[-1.0], u=[1.0], lb=-np.ones(2), ub=np.ones(2)
    )


@pytest.mark.parametrize("solver", solvers())
def test_indefinite_P_is_non_convex_on_every_backend(solver):
    """ProxQP used to accept an indefinite P and say solved: the layer checks P itself."""
    sol = solve(_nonconvex(), solver)
    assert sol.status is QPStatus.NON_CONVEX and not sol.found and sol.x is None


def test_handle_checks_convexity_when_P_changes():
    prob = QuadraticProgram(np.eye(2), np.ones(2), lb=-np.ones(2), ub=np.ones(2))
    h = make_solver(prob, "proxqp")
    assert h.solve().found
    h.update(P=np.diag([1.0, -1.0]))
    assert h.solve().status is QPStatus.NON_CONVEX
    h.update(P=np.eye(2))
    sol = h.solve()
    assert sol.found
    np.testing.assert_allclose(sol.x, -np.ones(2), atol=1e-6)  # x = -P^-1 q inside the box


def test_statuses_are_one_str_enum_with_ok():
    assert [s for s in QPStatus if s.ok] == [QPStatus.SOLVED]
    assert QPStatus("solved_inaccurate") is QPStatus.SOLVED_INACCURATE
    assert str(QPStatus.NON_CONVEX) == "non_convex"


@pytest.mark.parametrize("solver", ["qpsolvers:highs", "osqp"])
def test_solver_banners_stay_off_the_console(solver, capfd):
    prob = PROBLEMS["qpsut01"].problem
    if solver not in solvers():
        pytest.skip(f"{solver} not installed")
    solve(prob, solver, eps_abs=1e-9)  # osqp polishes at this accuracy (prints a note)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


#: a feasible 2-variable LP (x = (0.67397, 0.53669) meets every constraint, objective 5.47331) that
#: every ProxQP route called primal infeasible after 3 iterations (a correctness review's case)
_FEASIBLE_LP = dict(
    P=np.zeros((2, 2)),
    q=[5.734639391516735, 2.9968177699584633],
    A=[[-0.14565883770371663, -0.68482219277553]],
    b=[-0.46570469518741103],
    C=[[-0.8681417950825945, -0.3792773245430252]],
    l=[-2.3860783627015376],
    u=[-0.7453226354700717],
    lb=[0.6371727543759328, -0.48770335539312043],
    ub=[1.8977482673889354, 0.5366874146226088],
)


def test_farkas_certificate_by_hand():
    from shoulder_opt.qp.contract import certifies_primal_infeasibility

    # x1 + x2 = 3 with 0 <= x <= 1: y = 1, z_box = (-1, -1) gives A'y + z_box = 0, 3 - 2 = 1 > 0;
    # the certificate with the layer's signs is y = -1, z_box = (1, 1): -3 + 2 = -1 < 0
    p = QuadraticProgram(np.eye(2), [0.0, 0.0], A=[[1.0, 1.0]], b=[3.0], lb=[0.0, 0.0], ub=[1.0, 1.0])
    assert certifies_primal_infeasibility(p, [-1.0], None, [1.0, 1.0])
    assert not certifies_primal_infeasibility(p, [1.0], None, [-1.0, -1.0])  # the support is > 0
    assert not certifies_primal_infeasibility(p, [-1.0], None, [1.0, 0.5])  # A'y + z_box != 0
    assert not certifies_primal_infeasibility(p, [0.0], None, [0.0, 0.0])  # no certificate at all
    lp = QuadraticProgram(**_FEASIBLE_LP)
    x = np.array([(lp.b[0] - lp.A[0, 1] * lp.ub[1]) / lp.A[0, 0], lp.ub[1]])  # feasible, by hand
    assert lp.l[0] <= (lp.C @ x)[0] <= lp.u[0] and np.all((lp.lb <= x) & (x <= lp.ub))


@pytest.mark.parametrize("solver", [s for s in ("proxqp", "proxqp_sparse") if s in solvers()])
def test_proxqp_infeasibility_without_a_certificate_is_not_believed(solver):
    """ProxQP's native routes called the feasible LP primal infeasible: without a Farkas
    certificate in its duals the claim is an error now; a truly infeasible problem still is."""
    assert solve(QuadraticProgram(**_FEASIBLE_LP), solver).status is not QPStatus.PRIMAL_INFEASIBLE
    empty = QuadraticProgram(np.eye(2), [1.0, 1.0], A=[[1.0, 1.0]], b=[3.0], lb=[0.0, 0.0], ub=[1.0, 1.0])
    assert solve(empty, solver).status is QPStatus.PRIMAL_INFEASIBLE
