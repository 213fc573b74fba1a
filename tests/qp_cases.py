"""Shared small QPs and independent checks for the QP-layer tests (not a test module)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import qpsolvers
import scipy.sparse as sp

from shoulder_opt.qp import QuadraticProgram, available_solvers

#: high-accuracy settings (common names, translated by the layer)
TIGHT = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=200_000)

#: per solver: (settings, KKT tolerance)
_SOLVER_TOL = {
    "osqp": 1e-5,
    "qpsolvers:osqp": 1e-5,
    "casadi:osqp": 1e-5,
    # CasADi's ProxQP interface has no check_duality_gap option: x is only ~1e-5 accurate
    "casadi:proxqp": 1e-4,
}


#: backends that cannot be told the whole contract and miss it on the shared small QPs: every
#: claimed success comes back ``solved_inaccurate`` (x kept). Tests assert exactly that.
CANNOT_MEET = {
    "casadi:proxqp": "CasADi's ProxQP interface takes no duality-gap tolerance "
    "(check_duality_gap unknown): the gap stays ~1e-4",
}


def solver_settings(name: str) -> dict:
    """Tight settings restricted to what the solver supports (avoids 'ignored' warnings)."""
    from shoulder_opt.qp.registry import resolve

    _, backend = resolve(name)
    out = {k: v for k, v in TIGHT.items() if k in ("eps_abs", "eps_rel") or k in backend.supported}
    return out


def kkt_tol(name: str) -> float:
    return _SOLVER_TOL.get(name, 1e-6)


def rand_pd(rng: np.random.Generator, n: int) -> np.ndarray:
    M = rng.standard_normal((n, n))
    return M @ M.T + n * 0.1 * np.eye(n)


@dataclass
class Case:
    name: str
    problem: QuadraticProgram
    expect: str = "solved"  # solved / primal_infeasible / dual_infeasible
    unique_x: bool = True  # x is unique (P positive definite on the feasible set)
    needs_pd: bool = False  # has P = 0 (solvers requiring P > 0 cannot do it)
    redundant: bool = False  # linearly dependent equality rows


def cases() -> list:
    rng = np.random.default_rng(1234)
    n = 6
    P = rand_pd(rng, n)
    q = rng.standard_normal(n)
    A = rng.standard_normal((2, n))
    b = rng.standard_normal(2)
    C = rng.standard_normal((4, n))
    x0 = rng.uniform(-0.2, 0.3, n)  # strictly inside the box, feasible for every case below
    b = A @ x0
    c0 = C @ x0
    l = c0 - np.array([0.1, 0.2, np.inf, 0.05])
    u = c0 + np.array([0.1, np.inf, 0.3, 0.05])
    lb, ub = -0.3 * np.ones(n), 0.4 * np.ones(n)
    out = [
        Case("unconstrained", QuadraticProgram(P, q)),
        Case("eq_only", QuadraticProgram(P, q, A=A, b=b)),
        Case("box_only", QuadraticProgram(P, 3 * q, lb=lb, ub=ub)),
        Case("two_sided", QuadraticProgram(P, 5 * q, C=C, l=l, u=u)),
        Case("mixed_dense", QuadraticProgram(P, 5 * q, A=A[:1], b=b[:1], C=C, l=l, u=u, lb=lb, ub=ub)),
        Case(
            "mixed_sparse",
            QuadraticProgram(
                sp.csc_matrix(P), 5 * q, A=sp.csc_matrix(A[:1]), b=b[:1], C=sp.csr_matrix(C), l=l, u=u, lb=lb, ub=ub
            ),
        ),
        Case(
            "one_sided_box",
            QuadraticProgram(P, 5 * q, lb=np.where(q > 0, -0.1, -np.inf), ub=np.where(q > 0, np.inf, 0.2)),
        ),
        Case(
            "redundant",
            QuadraticProgram(
                P,
                q,
                A=np.vstack([A, A[:1]]),
                b=np.concatenate([b, b[:1]]),
                C=np.vstack([C[:1], C[:1]]),
                l=np.repeat(l[:1], 2),
                u=np.repeat(u[:1], 2),
            ),
            redundant=True,
        ),
        Case(
            "lp_zero_P",
            QuadraticProgram(np.zeros((n, n)), q, A=np.ones((1, n)), b=[0.5], lb=lb, ub=ub),
            unique_x=False,
            needs_pd=True,
        ),
        Case(
            "infeasible",
            QuadraticProgram(P, q, C=np.vstack([np.eye(n)[:1], -np.eye(n)[:1]]), l=[1.0, 0.0], u=[2.0, 1.0]),
            expect="primal_infeasible",
        ),
        Case(
            "unbounded",
            QuadraticProgram(
                np.diag([1.0] * (n - 1) + [0.0]), np.r_[np.zeros(n - 1), -1.0], C=np.eye(n)[:1], l=[-1.0], u=[1.0]
            ),
            expect="dual_infeasible",
            needs_pd=True,
        ),
    ]
    return out


def reference(prob: QuadraticProgram):
    """Independent high-accuracy (x, objective): closed-form KKT solve for equality-only
    problems, else clarabel called directly through qpsolvers in G/h form at 1e-10."""
    P = prob.P.toarray() if sp.issparse(prob.P) else np.asarray(prob.P)
    if prob.n_in == 0 and prob.lb is None:
        A = np.zeros((0, prob.n)) if prob.A is None else np.asarray(prob.A.toarray() if sp.issparse(prob.A) else prob.A)
        b = np.zeros(0) if prob.b is None else prob.b
        K = np.block([[P, A.T], [A, np.zeros((A.shape[0], A.shape[0]))]])
        sol = np.linalg.solve(K, np.concatenate([-prob.q, b]))
        x = sol[: prob.n]
        return x, 0.5 * x @ P @ x + prob.q @ x
    G, h = [], []
    if prob.n_in:
        C = prob.C.toarray() if sp.issparse(prob.C) else np.asarray(prob.C)
        fu, fl = np.isfinite(prob.u), np.isfinite(prob.l)
        G += [C[fu], -C[fl]]
        h += [prob.u[fu], -prob.l[fl]]
    A = None if prob.A is None else (prob.A.toarray() if sp.issparse(prob.A) else prob.A)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        x = qpsolvers.solve_qp(
            sp.csc_matrix(P),
            np.array(prob.q),
            sp.csc_matrix(np.vstack(G)) if G else None,
            np.concatenate(h) if h else None,
            None if A is None else sp.csc_matrix(A),
            None if prob.b is None else np.array(prob.b),
            None if prob.lb is None else np.array(prob.lb),
            None if prob.ub is None else np.array(prob.ub),
            solver="clarabel",
            tol_gap_abs=1e-11,
            tol_gap_rel=1e-11,
            tol_feas=1e-11,
        )
    return x, 0.5 * x @ P @ x + prob.q @ x


def check_kkt(prob: QuadraticProgram, sol, tol: float) -> None:
    """Stationarity, primal feasibility, dual sign and complementarity, from the raw data."""
    P = prob.P.toarray() if sp.issparse(prob.P) else np.asarray(prob.P)
    x = sol.x
    scale = 1.0 + np.abs(prob.q).max()
    grad = P @ x + prob.q
    if prob.n_eq:
        A = prob.A.toarray() if sp.issparse(prob.A) else np.asarray(prob.A)
        assert np.abs(A @ x - prob.b).max() <= tol * scale
        grad = grad + A.T @ sol.y
    rows = []
    if prob.n_in:
        C = prob.C.toarray() if sp.issparse(prob.C) else np.asarray(prob.C)
        grad = grad + C.T @ sol.z
        rows.append((C @ x, prob.l, prob.u, sol.z))
    if prob.lb is not None:
        grad = grad + sol.z_box
        rows.append((x, prob.lb, prob.ub, sol.z_box))
    assert np.abs(grad).max() <= 10 * tol * scale, f"stationarity {np.abs(grad).max():.2e}"
    for val, lo, up, mult in rows:
        assert (val <= up + tol * scale).all() and (val >= lo - tol * scale).all()
        zmax = 1.0 + np.abs(mult).max()
        # z > 0 only where the upper side is active, z < 0 only where the lower side is
        gap_up = np.where(np.isfinite(up), up - val, np.inf)
        gap_lo = np.where(np.isfinite(lo), val - lo, np.inf)
        pos, neg = np.maximum(mult, 0), np.maximum(-mult, 0)
        assert (pos[np.isinf(gap_up)] <= 10 * tol * zmax).all(), "z > 0 on a row without upper"
        assert (neg[np.isinf(gap_lo)] <= 10 * tol * zmax).all(), "z < 0 on a row without lower"
        fin_u, fin_l = np.isfinite(gap_up), np.isfinite(gap_lo)
        assert (pos[fin_u] * gap_up[fin_u]).max(initial=0) <= 100 * tol * zmax * scale
        assert (neg[fin_l] * gap_lo[fin_l]).max(initial=0) <= 100 * tol * zmax * scale


def solvers() -> list:
    return available_solvers()


def _dense(M):
    return None if M is None else (M.toarray() if sp.issparse(M) else np.asarray(M))


def contract_met(
    prob: QuadraticProgram,
    sol,
    eps_abs: float,
    eps_rel: float,
    eps_gap_abs: float | None = None,
    eps_gap_rel: float | None = None,
) -> bool:
    """The accuracy contract written out from its definition (docs/qp.md), with dense numpy:
    an oracle for the layer's compiled check (not a copy of it)."""
    ga = eps_abs if eps_gap_abs is None else eps_gap_abs
    gr = eps_rel if eps_gap_rel is None else eps_gap_rel
    x = sol.x
    P, A, C = _dense(prob.P), _dense(prob.A), _dense(prob.C)
    n = prob.n
    y = sol.y if sol.y is not None else np.zeros(prob.n_eq)
    z = sol.z if sol.z is not None else np.zeros(prob.n_in)
    zb = sol.z_box if (sol.z_box is not None and prob.lb is not None) else np.zeros(n)

    def inf(v):
        return float(np.max(np.abs(v))) if np.size(v) else 0.0

    viol, sp_terms, rd_terms = [0.0], [0.0], [0.0]
    Aty, Ctz = np.zeros(n), np.zeros(n)
    gap = x @ P @ x + prob.q @ x
    gap_terms = [abs(x @ P @ x), abs(prob.q @ x)]
    if prob.n_eq:
        viol.append(inf(A @ x - prob.b))
        sp_terms += [inf(A @ x), inf(prob.b)]
        Aty = A.T @ y
        gap += prob.b @ y
        gap_terms.append(abs(prob.b @ y))
    pairs = []
    if prob.n_in:
        cx = C @ x
        viol += [float(np.max(cx - prob.u)), float(np.max(prob.l - cx))]
        sp_terms.append(inf(cx))
        Ctz = C.T @ z
        pairs.append((prob.l, prob.u, z))
    if prob.lb is not None:
        viol += [float(np.max(x - prob.ub)), float(np.max(prob.lb - x))]
        sp_terms.append(inf(x))
        pairs.append((prob.lb, prob.ub, zb))
    for lo, up, mult in pairs:
        fu, fl = np.isfinite(up), np.isfinite(lo)
        rd_terms += [
            float(np.max(np.maximum(mult[~fu], 0.0), initial=0.0)),
            float(np.max(np.maximum(-mult[~fl], 0.0), initial=0.0)),
        ]
        term = up[fu] @ np.maximum(mult[fu], 0.0) + lo[fl] @ np.minimum(mult[fl], 0.0)
        gap += term
        gap_terms.append(abs(term))
    rd_terms.append(inf(P @ x + prob.q + Aty + Ctz + zb))
    sd = max(inf(P @ x), inf(prob.q), inf(Aty), inf(Ctz), inf(zb), inf(Aty + Ctz + zb))
    r_p, r_d, r_g = max(viol), max(rd_terms), abs(gap)
    return bool(
        r_p <= eps_abs + eps_rel * max(sp_terms) and r_d <= eps_abs + eps_rel * sd and r_g <= ga + gr * max(gap_terms)
    )
