"""Slow, readable references for force allocation, written from the problem statement (not the kernel).

``tau = J^T f`` with ``lower <= f <= upper``: the objectives as textbook optimisation problems solved
by scipy (an LP by HiGHS for ``min_max`` / ``max_margin``, the weighted minimum norm by SLSQP).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import LinearConstraint, linprog, minimize


def min_norm(J, tau, lo, hi, w=None, preload=None):
    """argmin f'Wf s.t. J^T f = tau, max(lo, preload) <= f <= hi, or None if infeasible (by an LP).

    SLSQP from the LP's feasible point; where SLSQP does not converge, scipy's trust-constr from the
    same point. A feasible problem neither solves raises (never reported as infeasible)."""
    w = np.ones(4) if w is None else np.asarray(w, dtype=float)
    lb = lo if preload is None else np.maximum(lo, preload)
    start = linprog(np.zeros(4), A_eq=J.T, b_eq=tau, bounds=list(zip(lb, hi, strict=True)), method="highs")
    if start.status != 0:
        return None
    scale = 1e-6  # forces ~1e3 N: keep the objective O(1) for SLSQP's absolute tolerance
    common = dict(
        fun=lambda f: scale * f @ (w * f),
        x0=start.x,
        jac=lambda f: 2 * scale * w * f,
        bounds=list(zip(lb, hi, strict=True)),
    )
    res = minimize(
        **common,
        method="SLSQP",
        constraints=[{"type": "eq", "fun": lambda f: J.T @ f - tau, "jac": lambda f: J.T}],
        options={"ftol": 1e-14, "maxiter": 500},
    )
    if res.success and np.allclose(J.T @ res.x, tau, atol=1e-6):
        return res.x
    res = minimize(
        **common,
        method="trust-constr",
        hess=lambda f: 2 * scale * np.diag(w),
        constraints=[LinearConstraint(J.T, tau, tau)],
        options={"gtol": 1e-12, "xtol": 1e-14, "maxiter": 5000},
    )
    if res.status in (1, 2) and np.allclose(J.T @ res.x, tau, atol=1e-6):
        return res.x
    raise RuntimeError(
        f"reference min_norm did not converge on a feasible problem (J={J.tolist()}, tau={tau.tolist()})"
    )


def min_max_value(J, tau, lo, hi):
    """min_t t s.t. -t <= f_i <= t, J^T f = tau, lo <= f <= hi (LP over (f, t)); None if infeasible."""
    c = np.r_[np.zeros(4), 1.0]
    E = np.eye(4)
    A_ub = np.block([[E, -np.ones((4, 1))], [-E, -np.ones((4, 1))]])
    res = linprog(
        c,
        A_ub=A_ub,
        b_ub=np.zeros(8),
        A_eq=np.c_[J.T, np.zeros(3)],
        b_eq=tau,
        bounds=list(zip(lo, hi, strict=True)) + [(0, None)],
        method="highs",
    )
    return res.fun if res.status == 0 else None


def max_margin_value(J, tau, lo, hi):
    """max_t t s.t. t <= f_i - lo_i, t <= hi_i - f_i, J^T f = tau, lo <= f <= hi (LP); None if infeasible."""
    c = np.r_[np.zeros(4), -1.0]
    E = np.eye(4)
    A_ub = np.block([[-E, np.ones((4, 1))], [E, np.ones((4, 1))]])
    res = linprog(
        c,
        A_ub=A_ub,
        b_ub=np.r_[-lo, hi],
        A_eq=np.c_[J.T, np.zeros(3)],
        b_eq=tau,
        bounds=list(zip(lo, hi, strict=True)) + [(None, None)],
        method="highs",
    )
    return -res.fun if res.status == 0 else None
