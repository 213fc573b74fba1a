"""qpsolvers' own test-suite problems (``qpsolvers_suite_problems.py``) through every installed
backend of the QP layer (issue 12): ``found=True`` only with an answer inside the accuracy
contract, and every infeasible / unbounded problem refused with the status the backend reports.

Settings: ``strict`` (``eps_abs=1e-8, eps_rel=0``) runs on every backend and every problem.
``eps_abs_only`` (``eps_abs=1e-8``, so ``eps_rel`` is the layer's 1e-6) and ``defaults`` run, to
keep this file near 20 s on the shared 2-core machine, on the native backends and the qpsolvers
routes only (not CasADi; ``test_qp_contract.py`` runs those at all three), without the 34
``shapes_*`` variants (n = 3 re-combinations of sd3310's data), and with the three n = 150
problems on the native backends only.

Accuracy of ``x``: where the contract holds, ``|x - x*|`` is checked against the bound the
contract itself implies (:func:`_error_bound`, a square root of the residuals over the strong
convexity modulus). It is attained: on ``ls_identity`` (two constraints active with zero
multipliers) PIQP returns a duality gap of 1.7e-9 at ``eps_abs=1e-8, eps_rel=0`` and an x off
by 4.1e-5, 98 % of the bound.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from qp_cases import contract_met
from qpsolvers_suite_problems import REJECTED, from_qpsolvers, inequality_rows, problems

from shoulder_opt.errors import ProblemError
from shoulder_opt.qp import QPStatus, available_solvers, solve
from shoulder_opt.qp.contract import EPS_ABS, EPS_REL

PROBLEMS = {p.name: p for p in problems()}
#: name -> (settings passed, eps_abs and eps_rel of the contract they mean; docs/qp.md)
SETTINGS = {
    "strict": ({"eps_abs": 1e-8, "eps_rel": 0.0}, 1e-8, 0.0),
    "eps_abs_only": ({"eps_abs": 1e-8}, 1e-8, EPS_REL),
    "defaults": ({}, EPS_ABS, EPS_REL),
}
SOLVERS = available_solvers()
RUNS = [(s, st) for s in SOLVERS for st in SETTINGS if st == "strict" or not s.startswith("casadi:")]

#: Status each backend gives on the expected failures when it is not the true one
#: (``primal_infeasible`` / ``dual_infeasible``), with the reason; the same at all settings.
#: Any other status, or a change of one of these, fails the test.
OTHER_STATUS = {
    # qpsolvers' wrappers drop DAQP's exit flag and HiGHS's model status (docs/qp.md table)
    **{
        ("qpsolvers:daqp", p): (QPStatus.ERROR, "qpsolvers drops DAQP's exit flag")
        for p in ("unfeasible_eq42", "sparse150_unfeasible", "rank1_unbounded")
    },
    **{
        ("qpsolvers:highs", p): (QPStatus.ERROR, "qpsolvers drops HiGHS's model status")
        for p in ("unfeasible_eq42", "sparse150_unfeasible", "rank1_unbounded")
    },
    # qrqp (CasADi): "Failed to calculate search direction" on both kinds of failure
    **{
        ("casadi:qrqp", p): (QPStatus.ERROR, "qrqp: failed to calculate search direction")
        for p in ("unfeasible_eq42", "sparse150_unfeasible", "rank1_unbounded")
    },
    # P = v v' is singular: solvers that need P > 0 refuse it before looking for a ray
    ("qpsolvers:quadprog", "rank1_unbounded"): (QPStatus.ERROR, "quadprog: P not positive definite"),
    ("casadi:daqp", "rank1_unbounded"): (QPStatus.ERROR, "DAQP via CasADi needs P > 0"),
    # active-set / proximal iterations that never detect the ray or the inconsistency
    ("casadi:qpoases", "rank1_unbounded"): (QPStatus.MAX_ITER, "qpOASES: nWSR exhausted"),
    ("casadi:proxqp", "rank1_unbounded"): (QPStatus.MAX_ITER, "ProxQP via CasADi: no dual infeasibility detection"),
    ("proxqp_sparse", "unfeasible_eq42"): (QPStatus.MAX_ITER, "docs/qp.md: runs to max_iter"),
}


def _dense(M):
    return None if M is None else (M.toarray() if sp.issparse(M) else np.asarray(M, float))


#: strong convexity modulus lambda_min(P) of each problem
MU = {n: float(np.linalg.eigvalsh(_dense(p.problem.P)).min()) for n, p in PROBLEMS.items()}


def _residuals(prob, x, y, z, zb) -> tuple:
    """(r_p, r_d, r_g) of the contract (docs/qp.md), from the raw data."""
    P, A, C = _dense(prob.P), _dense(prob.A), _dense(prob.C)
    r = P @ x + prob.q
    viol, sign, gap = [0.0], [0.0], x @ P @ x + prob.q @ x
    if prob.n_eq:
        viol.append(np.abs(A @ x - prob.b).max())
        r = r + A.T @ y
        gap += prob.b @ y
    sides = []
    if prob.n_in:
        r = r + C.T @ z
        sides.append((C @ x, prob.l, prob.u, z))
    if prob.lb is not None:
        r = r + zb
        sides.append((x, prob.lb, prob.ub, zb))
    for v, lo, up, m in sides:
        fu, fl = np.isfinite(up), np.isfinite(lo)
        viol += [np.max(v - up, initial=0.0), np.max(lo - v, initial=0.0)]
        sign += [np.max(m[~fu], initial=0.0), np.max(-m[~fl], initial=0.0)]
        gap += up[fu] @ np.maximum(m[fu], 0) + lo[fl] @ np.minimum(m[fl], 0)
    return max(viol), max(np.abs(r).max(), max(sign)), abs(gap)


def _error_bound(case, x, y, z, zb) -> float:
    """Bound on ``|x - x*|_2`` implied by the residuals of ``(x, y, z, zb)`` and P >= mu I.

    With ``e = x - x*`` and any KKT multipliers ``(y*, z*, z_box*)`` of ``x*``, expanding
    ``e'Pe = e'(Px + q) - e'(Px* + q)`` with both stationarity equations, the sign and
    complementarity conditions at ``x*`` and the definition of the gap gives
        mu |e|^2 <= e'Pe <= r_d (|x*|_1 (1 + [box]) + |Cx*|_1)
                            + r_p (|y*|_1 + |z*|_1 + |z_box*|_1) + r_g.
    The square root is the contract's own: it bounds complementarity only through the total gap,
    and ``min x^2/2, x >= 0`` answered with ``x = d, z_box = -d`` has ``r_p = r_d = 0``,
    ``r_g = d^2`` and an error ``d = sqrt(r_g / mu)``.
    """
    prob, xs = case.problem, case.x
    ys, zs, zbs = case.duals
    r_p, r_d, r_g = _residuals(prob, x, y, z, zb)

    def one(v):
        return 0.0 if v is None else float(np.abs(v).sum())

    Cx = 0.0 if prob.C is None else one(_dense(prob.C) @ xs)
    B = r_d * (one(xs) * (2.0 if prob.lb is not None else 1.0) + Cx) + r_p * (one(ys) + one(zs) + one(zbs)) + r_g
    return float(np.sqrt(B / MU[case.name]))


def _ref_duals(case) -> list:
    prob = case.problem
    return [np.zeros(k) if v is None else v for v, k in zip(case.duals, (prob.n_eq, prob.n_in, prob.n), strict=True)]


#: the same bound for each reference itself (its round-off; residuals ~1e-16)
REF_BOUND = {n: _error_bound(p, p.x, *_ref_duals(p)) for n, p in PROBLEMS.items() if p.x is not None}


def _zeros_if_none(case, sol):
    prob = case.problem
    y = sol.y if sol.y is not None else np.zeros(prob.n_eq)
    z = sol.z if sol.z is not None else np.zeros(prob.n_in)
    zb = sol.z_box if (sol.z_box is not None and prob.lb is not None) else np.zeros(prob.n)
    return y, z, zb


# --- the references themselves ---------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(n for n, p in PROBLEMS.items() if p.expect == "solved"))
def test_reference_is_certified_and_matches_qpsolvers(name):
    case = PROBLEMS[name]
    assert MU[name] > 0.1  # strictly convex: x* unique, the x check below applies
    r_p, r_d, r_g = _residuals(case.problem, case.x, *_ref_duals(case))
    assert max(r_p, r_d, r_g) <= 1e-12 * (1.0 + np.abs(case.x).max()) ** 2, (r_p, r_d, r_g)
    if case.printed_x is not None:  # qpsolvers' answer, to the digits it prints
        np.testing.assert_allclose(case.x, case.printed_x, rtol=0, atol=case.printed_atol)


@pytest.mark.parametrize("name", sorted(n for n, p in PROBLEMS.items() if p.expect != "solved"))
def test_failure_certificates(name):
    case = PROBLEMS[name]
    prob = case.problem
    rows = inequality_rows(prob)
    a = np.array([r[0] for r in rows]).reshape(-1, prob.n)
    c = np.array([r[1] for r in rows])
    if case.expect == "primal_infeasible":  # Farkas: a nonnegative combination reads 0 <= -t
        y, w = case.certificate
        assert (w >= 0).all()
        combo, rhs = a.T @ w, c @ w
        if y is not None:
            combo, rhs = combo + _dense(prob.A).T @ y, rhs + prob.b @ y
        assert np.abs(combo).max() == 0.0 and rhs < -0.1
    else:  # unbounded ray
        d = case.certificate
        assert np.abs(_dense(prob.P) @ d).max() <= 1e-12 * np.abs(_dense(prob.P)).max()
        assert prob.q @ d < -1.0 and (a @ d <= 0).all() and prob.A is None


def test_rejected_on_construction():
    for origin, data in REJECTED.values():
        with pytest.raises(ProblemError, match="lb > ub"):
            from_qpsolvers(**data)
        assert origin


def test_expected_status_table_names_failure_problems():
    for _solver, name in OTHER_STATUS:
        assert PROBLEMS[name].expect != "solved", name


# --- every backend, every problem -------------------------------------------------------------

#: the looser settings skip the 34 ``shapes_*`` variants (n = 3) and run the three n = 150
#: problems on the native backends only (time)
NATIVE = ("osqp", "proxqp", "proxqp_sparse")
CASES = [
    (s, st, n)
    for s, st in RUNS
    for n in PROBLEMS
    if st == "strict" or not (n.startswith("shapes_") or (n.startswith("sparse150") and s not in NATIVE))
]


@pytest.mark.parametrize(("solver", "setting", "name"), CASES)
def test_found_means_accurate(solver, setting, name):
    case = PROBLEMS[name]
    kw, eps_abs, eps_rel = SETTINGS[setting]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sol = solve(case.problem, solver, **kw)
    assert isinstance(sol.status, QPStatus)
    assert sol.found is (sol.status is QPStatus.SOLVED)
    assert (sol.x is not None) is (sol.status in (QPStatus.SOLVED, QPStatus.SOLVED_INACCURATE))
    if case.expect != "solved":
        expected, _why = OTHER_STATUS.get((solver, name), (QPStatus(case.expect), ""))
        assert sol.status is expected, (solver, name, sol.status)
        return
    y, z, zb = _zeros_if_none(case, sol)
    if sol.status is QPStatus.SOLVED_INACCURATE:  # best effort, and truly outside
        assert not contract_met(case.problem, sol, eps_abs, eps_rel)
    if not sol.found:
        return
    r = _residuals(case.problem, sol.x, y, z, zb)
    assert contract_met(case.problem, sol, eps_abs, eps_rel), (solver, setting, name, r)
    # x within what its residuals allow, plus the same bound for the reference's round-off
    bound = _error_bound(case, sol.x, y, z, zb) + REF_BOUND[name]
    err = float(np.linalg.norm(sol.x - case.x))
    assert err <= bound, (solver, setting, name, err, bound, r)
