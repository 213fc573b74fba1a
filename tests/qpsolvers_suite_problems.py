"""The problems of qpsolvers' own test suite (github.com/qpsolvers/qpsolvers, ``tests/``, HEAD
69b15d2) in this layer's form, with KKT-certified references (data module, not a test module).

``tests/qpsolvers_problems.py`` already ports the nine problems shipped in ``qpsolvers.problems``
(qpsut01-05, qptest, qpgurdu, qpgurabs, qpgureq); this module ports every *other* distinct
problem that qpsolvers' tests solve, their data and their expected answers, not their test code.
qpsolvers' form ``min 1/2 x'Px + q'x  s.t.  Gx <= h, Ax = b, lb <= x <= ub`` becomes rows of ``C``
with ``l = -inf``, ``u = h`` (:func:`from_qpsolvers`); a one-dimensional ``G`` or ``A`` is one row.

References. qpsolvers prints most expected solutions to 8 decimals and takes the others from DAQP
at run time. Here every reference ``x`` is recomputed independently and certified:

* ``enumeration``: exact active-set enumeration (:func:`enumerate_active_sets`): each subset of
  at most ``n`` inequality rows is made active, the KKT equalities are solved with numpy, and the
  first point that is primal feasible with nonnegative multipliers is the optimum (unique: every
  solvable problem here has ``P`` positive definite);
* ``closed form``: the KKT linear system (unconstrained / equality-only problems);
* ``printed``: qpsolvers' answer is exact as printed (``[2]*149 + [3]``, ``-0.71875``...).

Whatever the route, :func:`certify` then re-derives KKT multipliers for the reference from scratch
(nonnegative least squares on the active rows) and requires stationarity, feasibility and
complementarity to round-off; the multipliers are stored (``duals``, this layer's sign
convention) because the tests' bound on ``|x - x_ref|`` uses them. Where qpsolvers printed an
answer it is kept in ``printed_x`` with half a unit of its last digit as ``printed_atol``; the
tests check the reference against it. Infeasible and unbounded problems carry an explicit
certificate (a Farkas combination or an unbounded ray), checked by the tests.

Skipped, with reasons:

* duplicates of the nine in ``qpsolvers_problems.py``: ``test_solve_problem.py``'s qpsut01-05,
  qptest, qpgurdu/abs/eq tests and ``test_clarabel.py`` (qpsut01); ``test_solve_qp.py::
  get_test_warmstart``, ``test_combine_linear_box_inequalities.py`` (the same 36 shapes as
  ``get_test_all_shapes``), ``test_timings.py`` (qpmad demo) and every solver-specific
  ``test_problem``/``get_sd3310_problem`` call are duplicates of problems ported below;
  two of the 36 ``all_shapes`` variants (no constraint; ``G, h`` only) are ``no_cons`` and
  ``no_eq`` and are not repeated;
* not convex: ``test_scs.py::test_unbounded_below`` and ``test_quadprog.py::test_non_psd_cost``
  use ``P - I`` with ``eig(P) = (0.62, 6.0, 77.4)``: indefinite;
* not a QP or not solved: ``test_quadprog.py::test_quadprog_value_error`` (inconsistent
  shapes), ``test_proxqp.py``/``test_piqp.py`` invalid-argument tests, ``test_problem.py``
  (condition numbers, shape checks), ``test_conversions.py``, ``test_utils.py``,
  ``test_sip.py`` NaN / ``-inf`` rejection tests;
* ``test_solve_ls.py::get_test_medium_sparse``/``large_sparse``: random least squares with
  n = 1500 / 15000 and no expected answer (only "x is not None"); too slow for this suite.

``test_qpoases.py::test_unfeasible`` (``lb = 1 > ub = -1``) is not a solver case in this layer:
``QuadraticProgram`` rejects it on construction; its data is kept in :data:`REJECTED`.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import qpsolvers.problems as qpp
import scipy.sparse as sp
from qpsolvers_problems import PortedProblem
from scipy.optimize import nnls

from shoulder_opt.qp import QuadraticProgram


@dataclass(frozen=True)
class SuiteProblem(PortedProblem):
    origin: str = ""  # qpsolvers test file :: function
    reference: str = ""  # how ``x`` was obtained (module docstring)
    printed_x: np.ndarray | None = None  # qpsolvers' expected x as printed in its test
    printed_atol: float = 0.0  # half a unit of the last printed digit
    duals: tuple | None = None  # (y, z, z_box) certifying x, this layer's convention
    # infeasible: Farkas multipliers (y, w), w >= 0 over inequality_rows(problem), with
    # A'y + sum w_k a_k = 0 and b'y + sum w_k c_k < 0; unbounded: a ray d with P d = 0,
    # A d = 0, a_k'd <= 0 and q'd < 0
    certificate: tuple | np.ndarray | None = None


def _dense(M):
    return None if M is None else (M.toarray() if sp.issparse(M) else np.asarray(M, float))


def from_qpsolvers(P, q, G=None, h=None, A=None, b=None, lb=None, ub=None) -> QuadraticProgram:
    """qpsolvers' ``Gx <= h`` form to this layer's (1-D ``G``/``A`` are single rows)."""
    n = np.shape(q)[0]
    kw = {}
    if G is not None:
        G = G if sp.issparse(G) else np.asarray(G, float).reshape(-1, n)
        h = np.asarray(h, float).reshape(-1)
        kw.update(C=G, l=np.full(h.size, -np.inf), u=h)
    if A is not None:
        A = A if sp.issparse(A) else np.asarray(A, float).reshape(-1, n)
        kw.update(A=A, b=np.asarray(b, float).reshape(-1))
    if lb is not None or ub is not None:
        kw.update(lb=lb, ub=ub)
    return QuadraticProgram(P, np.asarray(q, float).reshape(-1), **kw)


def inequality_rows(prob: QuadraticProgram):
    """Every finite inequality side as ``a'x <= c``, in order: rows of C (upper side, then
    lower side, row by row), then the bounds (``ub``, then ``lb``, index by index).
    Returns a list of (a, c, kind ``"C"``/``"B"``, index, sign +1 upper / -1 lower)."""
    C = _dense(prob.C)
    out = []
    for i in range(prob.n_in):
        if np.isfinite(prob.u[i]):
            out.append((C[i], prob.u[i], "C", i, 1.0))
        if np.isfinite(prob.l[i]):
            out.append((-C[i], -prob.l[i], "C", i, -1.0))
    if prob.lb is not None:
        e = np.eye(prob.n)
        for i in range(prob.n):
            if np.isfinite(prob.ub[i]):
                out.append((e[i], prob.ub[i], "B", i, 1.0))
            if np.isfinite(prob.lb[i]):
                out.append((-e[i], -prob.lb[i], "B", i, -1.0))
    return out


def certify(prob: QuadraticProgram, x: np.ndarray, tol: float = 1e-9) -> tuple:
    """KKT multipliers ``(y, z, z_box)`` for ``x`` (OSQP's signs), from nonnegative least squares
    on the rows active at ``x``; raises ``ValueError`` unless ``x`` is optimal to round-off."""
    P, A = _dense(prob.P), _dense(prob.A)
    x = np.asarray(x, float)
    rows = inequality_rows(prob)
    scale = 1.0 + np.abs(x).max() + np.abs(prob.q).max()
    slack = np.array([c - a @ x for a, c, *_ in rows])
    if slack.size and slack.min() < -tol * scale:
        raise ValueError(f"reference infeasible by {-slack.min():.2e}")
    eq = prob.b is not None
    if eq and np.abs(A @ x - prob.b).max() > tol * scale:
        raise ValueError("reference violates Ax = b")
    active = [k for k, s in enumerate(slack) if s <= tol * (1.0 + abs(rows[k][1]))]
    # columns: +A', -A' (free y as a difference of nonnegatives), then the active rows
    cols = ([A.T, -A.T] if eq else []) + [np.array([rows[k][0] for k in active]).reshape(-1, prob.n).T]
    E = np.hstack(cols) if cols else np.zeros((prob.n, 0))
    g = P @ x + prob.q
    lam, res = nnls(E, -g, maxiter=50 * max(E.shape[1], 1)) if E.shape[1] else (np.zeros(0), np.linalg.norm(g))
    if res > 1e-9 * scale * (1.0 + np.abs(P).max()):
        raise ValueError(f"no nonnegative multipliers: stationarity residual {res:.2e}")
    m = prob.n_eq
    y = lam[:m] - lam[m : 2 * m] if eq else None
    z = np.zeros(prob.n_in) if prob.n_in else None
    zb = np.zeros(prob.n) if prob.lb is not None else None
    for k, val in zip(active, lam[2 * m :], strict=True):
        _, _, kind, i, sign = rows[k]
        if kind == "C":
            z[i] += sign * val
        else:
            zb[i] += sign * val
    return y, z, zb


def enumerate_active_sets(prob: QuadraticProgram) -> np.ndarray:
    """Exact minimiser of a small strictly convex QP by enumerating active sets (dense)."""
    P, A = _dense(prob.P), _dense(prob.A)
    n, m = prob.n, prob.n_eq
    rows = inequality_rows(prob)
    Aeq = A if m else np.zeros((0, n))
    beq = prob.b if m else np.zeros(0)
    for k in range(0, min(n - m, len(rows)) + 1):
        for S in itertools.combinations(range(len(rows)), k):
            E = np.vstack([Aeq] + [rows[j][0][None] for j in S])
            e = np.concatenate([beq, [rows[j][1] for j in S]])
            K = np.block([[P, E.T], [E, np.zeros((E.shape[0], E.shape[0]))]])
            if np.linalg.matrix_rank(K) < K.shape[0]:
                continue
            sol = np.linalg.solve(K, np.concatenate([-prob.q, e]))
            x, lam = sol[:n], sol[n + m :]
            if (lam >= -1e-12).all() and all(a @ x <= c + 1e-12 * (1 + abs(c)) for a, c, *_ in rows):
                return x
    raise ValueError("no active set gives a KKT point (infeasible?)")


def _closed_form(prob: QuadraticProgram) -> np.ndarray:
    P, A = _dense(prob.P), _dense(prob.A)
    if A is None:
        return np.linalg.solve(P, -prob.q)
    m = A.shape[0]
    K = np.block([[P, A.T], [A, np.zeros((m, m))]])
    return np.linalg.solve(K, np.concatenate([-prob.q, prob.b]))[: prob.n]


def _solved(name, origin, prob, how, printed=None, digits=None, exact=None) -> SuiteProblem:
    if how == "enumeration":
        x = enumerate_active_sets(prob)
    elif how == "closed form":
        x = _closed_form(prob)
    else:
        x = np.asarray(exact, float)
    pr = None if printed is None else np.asarray(printed, float)
    atol = 0.0 if digits is None else 0.5 * 10.0 ** (-digits)
    return SuiteProblem(
        name, prob, x, "solved", origin=origin, reference=how, printed_x=pr, printed_atol=atol, duals=certify(prob, x)
    )


# --- the data ------------------------------------------------------------------------------


def sd3310():
    """tests/problems.py::get_sd3310_problem (= test_solve_qp.py::get_dense_problem)."""
    M = np.array([[1.0, 2.0, 0.0], [-8.0, 3.0, 2.0], [0.0, 1.0, 1.0]])
    P = M.T @ M
    q = np.array([3.0, 2.0, 3.0]) @ M
    G = np.array([[1.0, 2.0, 1.0], [2.0, 0.0, 1.0], [-1.0, 2.0, -1.0]])
    h = np.array([3.0, 2.0, -2.0])
    A = np.array([1.0, 1.0, 1.0])
    b = np.array([1.0])
    return P, q, G, h, A, b


def sparse150():
    """test_solve_qp.py::get_sparse_problem (also test_cvxopt.py/test_kvxopt.py)."""
    n = 150
    M = sp.lil_matrix(sp.eye(n))
    for i in range(1, n - 1):
        M[i, i + 1] = -1
        M[i, i - 1] = 1
    P = sp.csc_matrix(M @ M.T)
    return P, -np.ones(n), sp.csc_matrix(-sp.eye(n)), -2.0 * np.ones(n)


def _shapes() -> list:
    """test_solve_qp.py::get_test_all_shapes: 3 x 3 x 4 variants (qpsolvers takes DAQP's answer
    as the reference); the two that repeat no_cons / no_eq are left out."""
    P, q, G, h, _, _ = sd3310()
    A = np.array([[1.0, 0.0, 0.0], [0.0, 0.4, 0.5]])
    b = np.array([-0.5, -1.2])
    lb = np.array([-0.5, -2, -0.8])
    ub = np.array([+1.0, +1.0, +1.0])
    ineq = {"G0": (None, None), "G3": (G, h), "G1": (G[0], h[:1])}
    eqs = {"A0": (None, None), "A2": (A, b), "A1": (A[0], b[:1])}
    box = {"free": (None, None), "lb": (lb, None), "ub": (None, ub), "lbub": (lb, ub)}
    out = []
    for (gi, (Gc, hc)), (ai, (Ac, bc)), (bi, (lc, uc)) in itertools.product(ineq.items(), eqs.items(), box.items()):
        if ai == "A0" and bi == "free" and gi in ("G0", "G3"):
            continue  # = no_cons / no_eq below
        prob = from_qpsolvers(P, q, Gc, hc, Ac, bc, lc, uc)
        how = "closed form" if (gi == "G0" and bi == "free") else "enumeration"
        out.append(_solved(f"shapes_{gi}_{ai}_{bi}", "test_solve_qp.py::get_test_all_shapes", prob, how))
    return out


def problems() -> list:
    """All ported problems (solvable ones carry a certified ``x`` and ``duals``)."""
    P, q, G, h, A, b = sd3310()
    out = [
        _solved(
            "sd3310",
            "test_solve_qp.py::get_test (tests/problems.py::get_sd3310_problem)",
            from_qpsolvers(P, q, G, h, A, b),
            "enumeration",
            [0.30769231, -0.69230769, 1.38461538],
            8,
        ),
        _solved(
            "sd3310_bounds",
            "test_solve_qp.py::get_test_bounds",
            from_qpsolvers(P, q, G, h, A, b, [-1.0, -2.0, -0.5], [1.0, -0.2, 1.0]),
            "enumeration",
            [0.41463415, -0.41463415, 1.0],
            8,
        ),
        _solved(
            "sd3310_no_cons",
            "test_solve_qp.py::get_test_no_cons",
            from_qpsolvers(P, q),
            "closed form",
            [-0.64705882, -1.17647059, -1.82352941],
            8,
        ),
        _solved(
            "sd3310_no_eq",
            "test_solve_qp.py::get_test_no_eq",
            from_qpsolvers(P, q, G, h),
            "enumeration",
            [-0.49025721, -1.57755261, -0.66484801],
            8,
        ),
        _solved(
            "sd3310_no_ineq",
            "test_solve_qp.py::get_test_no_ineq",
            from_qpsolvers(P, q, A=A, b=b),
            "closed form",
            [0.28026906, -1.55156951, 2.27130045],
            8,
        ),
        _solved(
            "sd3310_one_ineq",
            "test_solve_qp.py::get_test_one_ineq",
            from_qpsolvers(P, q, G[1], h[1:2], A, b),
            "enumeration",
            [0.30769231, -0.69230769, 1.38461538],
            8,
        ),
    ]
    # tests/problems.py::get_infinite_inequality_problem: G row 0 disabled by h = +inf
    Gi = np.array([[4.0, 2.0, 0.0], [-1.0, 2.0, -1.0]])
    out.append(
        _solved(
            "infinite_inequality",
            "test_solve_qp.py::get_test_infinite_inequality",
            from_qpsolvers(P, q, Gi, [np.inf, -2.0], A, b, [-0.5, -0.4, -0.5], [1.0, 1.0, 1.0]),
            "enumeration",
            [0.4, -0.4, 1.0],
            8,
        )
    )
    # tests/problems.py::get_qpmad_demo_problem; x = (1, 2, 3, 4, -23/32 x 16) is exact
    lb = np.r_[1.0, 2.0, 3.0, 4.0, [-5.0] * 16]
    ub = np.r_[1.0, 2.0, 3.0, 4.0, [0.5] * 16]
    x_qpmad = np.r_[1.0, 2.0, 3.0, 4.0, [-0.71875] * 16]
    out.append(
        _solved(
            "qpmad_demo",
            "test_solve_qp.py::get_test_qpmad_demo",
            from_qpsolvers(np.eye(20), np.ones(20), np.vstack([np.ones(20), -np.ones(20)]), [1.5, 1.5], lb=lb, ub=ub),
            "printed",
            x_qpmad,
            8,
            x_qpmad,
        )
    )
    Ps, qs, Gs, hs = sparse150()
    x_s = np.r_[[2.0] * 149, 3.0]
    out.append(
        _solved(
            "sparse150", "test_solve_qp.py::get_test_sparse", from_qpsolvers(Ps, qs, Gs, hs), "printed", x_s, 14, x_s
        )
    )
    x_sb = np.r_[[2.2] * 149, 2.4]
    out.append(
        _solved(
            "sparse150_bounds",
            "test_solve_qp.py::get_test_sparse_bounds",
            from_qpsolvers(Ps, qs, Gs, hs, lb=2.2 * np.ones(150), ub=2.4 * np.ones(150)),
            "printed",
            x_sb,
            14,
            x_sb,
        )
    )
    # qpsolvers.problems.get_qpsut01 with infinite sides (reference there: DAQP at run time)
    for name, origin, edit in (
        (
            "qpsut01_inf_box",
            "test_solve_problem.py::get_test_infinite_box_bounds (also test_cvxopt.py::test_infinite_box_bounds)",
            "box",
        ),
        ("qpsut01_inf_h0", "test_solve_problem.py::get_test_infinite_linear_bounds", 0),
        ("qpsut01_inf_h1", "test_cvxopt.py::test_infinite_linear_bounds", 1),
    ):
        qp, _ = qpp.get_qpsut01()
        G1, h1, lb1, ub1 = qp.G.copy(), qp.h.copy(), qp.lb.copy(), qp.ub.copy()
        if edit == "box":
            lb1[1], ub1[1] = -np.inf, np.inf
        else:
            h1[edit] = np.inf
        out.append(_solved(name, origin, from_qpsolvers(qp.P, qp.q, G1, h1, qp.A, qp.b, lb1, ub1), "enumeration"))
    # test_solve_ls.py: min 1/2 |R x - s|^2 is P = R'R, q = -R's
    R = np.array([[1.0, 2.0, 0.0], [2.0, 3.0, 4.0], [0.0, 4.0, 1.0]])
    s = np.array([3.0, 2.0, 3.0])
    out.append(
        _solved(
            "ls_sd",
            "test_solve_ls.py::get_test (get_problem_and_solution)",
            from_qpsolvers(R.T @ R, -R.T @ s, G, h, A, b),
            "enumeration",
            [2.0 / 3, -1.0 / 3, 2.0 / 3],
            14,
        )
    )
    out.append(
        _solved(
            "ls_identity",
            "test_solve_ls.py::get_test_mixed_sparse_args (R = I)",
            from_qpsolvers(np.eye(3), -s, G, h, A, b),
            "enumeration",
        )
    )
    # test_sip.py
    P2, q2 = np.array([[4.0, 1.0], [1.0, 2.0]]), np.array([1.0, 1.0])
    out.append(
        _solved(
            "sip_native_bounds",
            "test_sip.py::test_native_variable_bounds",
            from_qpsolvers(P2, q2, A=[[1.0, 1.0]], b=[1.0], lb=[0.0, 0.0], ub=[0.7, 0.7]),
            "enumeration",
            [0.3, 0.7],
            5,
        )
    )
    out.append(
        _solved(
            "sip_fixed_bound",
            "test_sip.py::test_fixed_variable_bound",
            from_qpsolvers(np.eye(1), [-2.0], lb=[1.0], ub=[1.0]),
            "enumeration",
            [1.0],
            5,
        )
    )
    out.append(
        _solved(
            "sip_infinite_row",
            "test_sip.py::test_infinite_linear_inequality_duals",
            from_qpsolvers(P2, q2, [[-1.0, -1.0], [1.0, 0.0], [0.0, -1.0]], [-1.0, np.inf, -0.8]),
            "enumeration",
        )
    )
    out.append(
        _solved(
            "pyqpmad_box",
            "test_pyqpmad.py::test_box_constraints",
            from_qpsolvers(np.eye(2), [-1.0, -1.0], lb=[0.0, 0.0], ub=[0.5, 0.5]),
            "enumeration",
            [0.5, 0.5],
            8,
        )
    )
    out += _shapes()

    # --- expected failures, each with a certificate -------------------------------------------
    # sum(x) = 42 and G[0] x = sum(x) <= 3: rows (A, G[0]) combined with (-1, +1) give 0 <= -39
    G42 = np.array([[1.0, 1.0, 1.0], [2.0, 0.0, 1.0], [-1.0, 2.0, -1.0]])
    out.append(
        SuiteProblem(
            "unfeasible_eq42",
            from_qpsolvers(P, q, G42, h, A, [42.0]),
            None,
            "primal_infeasible",
            origin="test_unfeasible_problem.py::get_unfeasible_problem",
            certificate=(np.array([-1.0]), np.array([1.0, 0.0, 0.0])),
        )
    )
    # x >= 2 (G = -I, h = -2) against ub = 1.5: G row i + box row i give 0 <= -0.5
    out.append(
        SuiteProblem(
            "sparse150_unfeasible",
            from_qpsolvers(Ps, qs, Gs, hs, lb=0.5 * np.ones(150), ub=1.5 * np.ones(150)),
            None,
            "primal_infeasible",
            origin="test_solve_qp.py::get_test_sparse_unfeasible",
            certificate=(None, np.eye(450)[0] + np.eye(450)[150]),
        )
    )  # G row 0 + ub row 0
    # P = v v' and q orthogonal to v: d = -q has P d = 0 and q'd = -|q|^2 < 0
    v = np.array([5.4, -1.2, -1e-2, 1e4])
    qu = np.array([-1.0, -2, 0, 3e-4])
    out.append(
        SuiteProblem(
            "rank1_unbounded",
            from_qpsolvers(np.outer(v, v), qu),
            None,
            "dual_infeasible",
            origin="test_solve_qp.py::get_test_raise_on_unbounded_below",
            certificate=-qu,
        )
    )
    return out


#: problems qpsolvers' tests pose that this layer rejects on construction (ProblemError)
REJECTED = {
    "qpoases_lb_gt_ub": (
        "test_qpoases.py::test_unfeasible",
        dict(zip("PqGhAb", sd3310(), strict=True), lb=np.ones(3), ub=-np.ones(3)),
    ),
}
