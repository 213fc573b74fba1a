"""Exact allocation path: null vector, interval of admissible internal force, 1-D optimum.

With four working legs every solution of ``J^T f = tau`` is ``f = f_p + lambda n``: ``n`` the
unit null vector of ``J^T`` (signed 3x3 minors, ``n ~ (DM1, -DM2, DM3, -DM4)``), ``f_p`` the
minimum-norm particular solution (``f_p . n = 0``, so ``lambda = n . f``). Each leg bound
``lower_i <= f_p,i + lambda n_i <= upper_i`` is an interval of lambda; their intersection is
the admissible set. Requirements are applied in priority order, each relaxed to its best
achievable value when it cannot be met:

1. bounds (hard) and torque: if the interval is empty the torque is infeasible; the forces
   minimising ``|J^T f - tau|`` within the bounds come from the 4-D bounded least squares
   ``scipy.optimize.lsq_linear(method="bvls")`` (a finite active-set method), then the
   objective is applied to the achieved torque;
2. force-step bound ``|f - f_prev| <= max_step`` (else the smallest achievable largest step);
3. preload ``f_i >= preload`` (else the largest achievable minimum force);
4. objective, in closed form on the final interval: the quadratic ones by clipping the
   stationary point, ``min_max`` / ``max_margin`` (a max-min of lines) from the up/down line
   pair intersections, with ties broken towards minimum norm; with a continuity term on a
   piecewise-linear objective the minimum is taken over the finite set of breakpoints and
   per-piece stationary points. No iterations anywhere on the four-leg path.

With failed actuators the remaining legs are solved directly (3x3, unique forces).
This module works on Python floats per sample (fast for controllers);
:mod:`shoulder_opt.allocation.batch` is the vectorised version.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import lsq_linear

from shoulder_opt.allocation.result import AllocationStatus, Objective
from shoulder_opt.allocation.spec import AllocationSpec

_INF = math.inf
#: |n_i| below this is treated as zero (leg i's force independent of lambda)
N_EPS = 1e-12
#: relative tolerance for interval emptiness and bound checks (times the force scale)
REL_TOL = 1e-9


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def null_and_particular(J, tau):
    """Unit null vector, minors and minimum-norm particular solution from Python-float rows.

    Args:
        J: 4 rows of 3 floats. tau: 3 floats.
    Returns:
        ``(n, DM, fp)`` lists of 4 floats, or ``(None, DM, None)`` if J is rank deficient.
    """
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2), (d0, d1, d2) = J
    t0, t1, t2 = tau
    # pairwise cross products of rows (j1..j4 = a, b, c, d)
    cd0, cd1, cd2 = c1 * d2 - c2 * d1, c2 * d0 - c0 * d2, c0 * d1 - c1 * d0
    bd0, bd1, bd2 = b1 * d2 - b2 * d1, b2 * d0 - b0 * d2, b0 * d1 - b1 * d0
    bc0, bc1, bc2 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
    D1 = b0 * cd0 + b1 * cd1 + b2 * cd2
    D2 = a0 * cd0 + a1 * cd1 + a2 * cd2
    D3 = a0 * bd0 + a1 * bd1 + a2 * bd2
    D4 = a0 * bc0 + a1 * bc1 + a2 * bc2
    DM = [D1, D2, D3, D4]
    norm = math.sqrt(D1 * D1 + D2 * D2 + D3 * D3 + D4 * D4)
    scale = max(abs(a0), abs(a1), abs(a2), abs(b0), abs(b1), abs(b2), abs(c0), abs(c1), abs(c2), abs(d0), abs(d1), abs(d2))
    if not norm > 1e-14 * scale**3:
        return None, DM, None
    if D1 - D2 + D3 - D4 < 0:
        norm = -norm
    n = [D1 / norm, -D2 / norm, D3 / norm, -D4 / norm]
    # particular solution with the leg of largest |DM_k| dropped (Cramer's rule on the kept rows)
    m1, m2, m3, m4 = abs(D1), abs(D2), abs(D3), abs(D4)
    if m1 >= m2 and m1 >= m3 and m1 >= m4:  # rows b, c, d
        f0 = [0.0, (cd0 * t0 + cd1 * t1 + cd2 * t2) / D1, -(bd0 * t0 + bd1 * t1 + bd2 * t2) / D1,
              (bc0 * t0 + bc1 * t1 + bc2 * t2) / D1]
    elif m2 >= m3 and m2 >= m4:  # rows a, c, d
        ad0, ad1, ad2 = a1 * d2 - a2 * d1, a2 * d0 - a0 * d2, a0 * d1 - a1 * d0
        ac0, ac1, ac2 = a1 * c2 - a2 * c1, a2 * c0 - a0 * c2, a0 * c1 - a1 * c0
        f0 = [(cd0 * t0 + cd1 * t1 + cd2 * t2) / D2, 0.0, -(ad0 * t0 + ad1 * t1 + ad2 * t2) / D2,
              (ac0 * t0 + ac1 * t1 + ac2 * t2) / D2]
    elif m3 >= m4:  # rows a, b, d
        ad0, ad1, ad2 = a1 * d2 - a2 * d1, a2 * d0 - a0 * d2, a0 * d1 - a1 * d0
        ab0, ab1, ab2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        f0 = [(bd0 * t0 + bd1 * t1 + bd2 * t2) / D3, -(ad0 * t0 + ad1 * t1 + ad2 * t2) / D3, 0.0,
              (ab0 * t0 + ab1 * t1 + ab2 * t2) / D3]
    else:  # rows a, b, c
        ac0, ac1, ac2 = a1 * c2 - a2 * c1, a2 * c0 - a0 * c2, a0 * c1 - a1 * c0
        ab0, ab1, ab2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        f0 = [(bc0 * t0 + bc1 * t1 + bc2 * t2) / D4, -(ac0 * t0 + ac1 * t1 + ac2 * t2) / D4,
              (ab0 * t0 + ab1 * t1 + ab2 * t2) / D4, 0.0]
    n0, n1, n2, n3 = n
    proj = f0[0] * n0 + f0[1] * n1 + f0[2] * n2 + f0[3] * n3
    fp = [f0[0] - proj * n0, f0[1] - proj * n1, f0[2] - proj * n2, f0[3] - proj * n3]
    return n, DM, fp


def interval(fp, n, lo, hi, legs, tol):
    """``[a, b]`` of lambda with ``lo_i - tol <= fp_i + lambda n_i <= hi_i + tol`` for i in legs.

    Returns ``(a, b, ok)``; ``ok`` False if some leg with ``n_i ~ 0`` violates its bounds.
    """
    a, b, ok = -_INF, _INF, True
    for i in legs:
        ni = n[i]
        if abs(ni) < N_EPS:
            if fp[i] < lo[i] - tol or fp[i] > hi[i] + tol:
                ok = False
            continue
        t1, t2 = (lo[i] - fp[i]) / ni, (hi[i] - fp[i]) / ni
        if ni < 0:
            t1, t2 = t2, t1
        if t1 > a:
            a = t1
        if t2 < b:
            b = t2
    return a, b, ok


def concave_max(lines, a, b, ref):
    """argmax over ``[a, b]`` of ``g(lambda) = min_k (s_k lambda + r_k)`` closest to ``ref``.

    Returns ``(lambda, lo, hi)`` with ``[lo, hi]`` the whole argmax set within ``[a, b]``.

    ``lines`` is a list of ``(s_k, r_k)``. Exact: the optimum of a 1-D max-min is set by one
    rising and one falling line (or a flat one); the argmax set is ``[lambda_L, lambda_R]``.
    """
    ups = [(s, r) for s, r in lines if s > N_EPS]
    downs = [(s, r) for s, r in lines if s < -N_EPS]
    v = min((r for s, r in lines if abs(s) <= N_EPS), default=_INF)
    for su, ru in ups:
        for sd, rd in downs:
            h = su * (rd - ru) / (su - sd) + ru
            if h < v:
                v = h
    if v == _INF:
        lam_l, lam_r = (_INF, _INF) if ups else ((-_INF, -_INF) if downs else (-_INF, _INF))
    else:
        lam_l = max(((v - r) / s for s, r in ups), default=-_INF)
        lam_r = min(((v - r) / s for s, r in downs), default=_INF)
        if lam_l > lam_r:  # rounding
            lam_l = lam_r = 0.5 * (lam_l + lam_r)
    lo_, hi_ = max(lam_l, a), min(lam_r, b)
    if lo_ > hi_:
        lo_ = hi_ = a if lam_r < a else b
    return min(max(ref, lo_), hi_), lo_, hi_


def convex_pl_quadratic_min(lines, a, b, h, lam0):
    """argmin over ``[a, b]`` of ``-min_k (s_k lambda + r_k) + h/2 (lambda - lam0)^2``, ``h > 0``.

    The minimiser is a breakpoint, an end, or the stationary point of one piece; all are
    enumerated (finite, exact).
    """
    cands = [a, b]
    for s, _ in lines:
        cands.append(lam0 + s / h)
    m = len(lines)
    for i in range(m):
        si, ri = lines[i]
        for j in range(i + 1, m):
            sj, rj = lines[j]
            if abs(si - sj) > N_EPS:
                cands.append((rj - ri) / (si - sj))
    best, best_val = a, _INF
    for c in cands:
        c = min(max(c, a), b)
        val = -min(s * c + r for s, r in lines) + 0.5 * h * (c - lam0) ** 2
        if val < best_val:
            best, best_val = c, val
    return best


def _max_min_lines(fp, n, legs, shift=None):
    """Lines of ``f_i - shift_i`` as functions of lambda."""
    if shift is None:
        return [(n[i], fp[i]) for i in legs]
    return [(n[i], fp[i] - shift[i]) for i in legs]


def _abs_lines(fp, n, legs, centre):
    """Lines whose min is ``-max_i |f_i - centre_i|``."""
    out = []
    for i in legs:
        d = fp[i] - centre[i]
        out.append((n[i], d))
        out.append((-n[i], -d))
    return out


def optimise_lambda(spec: AllocationSpec, fp, n, a, b, prev, lo, hi):
    """Objective step on the final interval ``[a, b]`` (all four legs working)."""
    w0, w1, w2, w3 = spec._w
    n0, n1, n2, n3 = n
    legs = range(4)
    swn = w0 * n0 * fp[0] + w1 * n1 * fp[1] + w2 * n2 * fp[2] + w3 * n3 * fp[3]
    swnn = w0 * n0 * n0 + w1 * n1 * n1 + w2 * n2 * n2 + w3 * n3 * n3
    rho = spec.continuity if prev is not None else 0.0
    obj = spec.objective
    if obj is Objective.MIN_NORM or obj is Objective.PRELOAD:
        num = -swn
        if rho:
            num += rho * sum(n[i] * (prev[i] - fp[i]) for i in legs)
        lam = num / (swnn + rho)
        return min(max(lam, a), b)
    if obj is Objective.MIN_MAX:
        lines = _abs_lines(fp, n, legs, (0.0, 0.0, 0.0, 0.0))
    else:  # MAX_MARGIN
        lines = [(n[i], fp[i] - lo[i]) for i in legs] + [(-n[i], hi[i] - fp[i]) for i in legs]
    if rho:
        lam0 = sum(n[i] * (prev[i] - fp[i]) for i in legs)
        return convex_pl_quadratic_min(lines, a, b, rho, lam0)
    return concave_max(lines, a, b, -swn / swnn)[0]


def _lsq(Jw, rhs, lo, hi):
    """Bounded least squares ``min |Jw^T f - rhs|`` s.t. ``lo <= f <= hi`` (BVLS active set)."""
    A = np.asarray(Jw, dtype=float).T
    if np.all(lo == hi):
        return np.array(lo, dtype=float)
    res = lsq_linear(A, np.asarray(rhs, dtype=float), bounds=(lo, hi), method="bvls", tol=1e-12)
    return np.clip(res.x, lo, hi)


def solve_exact(spec: AllocationSpec, J, tau, prev):
    """One allocation on the exact path.

    Args:
        spec: validated settings.
        J: Jacobian, ndarray (4, 3) or 4 rows of 3 floats [m/rad].
        tau: torque, ndarray (3,) or 3 floats [N m].
        prev: previous forces, 4 floats [N], or None.
    Returns:
        ``(forces list (4,), status, n list (4,) | None, DM list (4,), near_singular)``.
    """
    Jl = J.tolist() if isinstance(J, np.ndarray) else J
    tl = tau.tolist() if isinstance(tau, np.ndarray) else tau
    lo, hi, tol = spec._lo, spec._hi, spec._tol
    n, DM, fp = null_and_particular(Jl, tl)
    if spec.failed or n is None:
        return _solve_failed(spec, np.asarray(Jl, dtype=float), np.asarray(tl, dtype=float), prev, n, DM, lo, hi, tol)
    if spec._plain and prev is None:  # fast path: min_norm, no preload, no previous (unrolled)
        f = _plain_min_norm(n, fp, lo, hi, tol, spec._w)
        if f is not None:
            return f, AllocationStatus.OPTIMAL, n, DM, False
    legs = range(4)
    status = AllocationStatus.OPTIMAL
    a, b, ok = interval(fp, n, lo, hi, legs, tol)
    if not ok or a > b:
        status = AllocationStatus.INFEASIBLE
        f_ls = _lsq(Jl, tl, np.array(lo), np.array(hi))
        tau_star = (np.asarray(Jl).T @ f_ls).tolist()
        _, _, fp = null_and_particular(Jl, tau_star)
        a, b, ok = interval(fp, n, lo, hi, legs, 1e3 * tol)
        if not ok or a > b:  # numerically the LS point is the only candidate
            return f_ls.tolist(), status, n, DM, False
    if prev is not None and spec.max_step is not None:
        step = spec.max_step
        ra, rb, rok = interval(fp, n, [p - step for p in prev], [p + step for p in prev], legs, 0.0)
        if not rok or max(a, ra) > min(b, rb):
            # smallest achievable largest step: its argmax set replaces the interval
            _, a, b = concave_max(_abs_lines(fp, n, legs, prev), a, b, 0.0)
            if status is AllocationStatus.OPTIMAL:
                status = AllocationStatus.RATE_LIMITED
        else:
            a, b = max(a, ra), min(b, rb)
    if spec.preload is not None:
        p = spec.preload
        pa, pb, pok = interval(fp, n, [p] * 4, [_INF] * 4, legs, 0.0)
        if not pok or max(a, pa) > min(b, pb):
            # largest achievable minimum force: its argmax set replaces the interval
            _, a, b = concave_max(_max_min_lines(fp, n, legs), a, b, 0.0)
            if status is AllocationStatus.OPTIMAL:
                status = AllocationStatus.PRELOAD_INFEASIBLE
        else:
            a, b = max(a, pa), min(b, pb)
    lam = optimise_lambda(spec, fp, n, a, b, prev, lo, hi)
    f = [min(max(fp[i] + lam * n[i], lo[i]), hi[i]) for i in legs]
    return f, status, n, DM, False


def _plain_min_norm(n, fp, lo, hi, tol, w):
    """``min_norm`` without preload or previous forces; None if a bound is violated for every lambda."""
    a, b = -_INF, _INF
    for i in (0, 1, 2, 3):
        ni, fi = n[i], fp[i]
        if ni > N_EPS:
            t1, t2 = (lo[i] - fi) / ni, (hi[i] - fi) / ni
        elif ni < -N_EPS:
            t1, t2 = (hi[i] - fi) / ni, (lo[i] - fi) / ni
        else:
            if fi < lo[i] - tol or fi > hi[i] + tol:
                return None
            continue
        if t1 > a:
            a = t1
        if t2 < b:
            b = t2
    if a > b:
        return None
    w0, w1, w2, w3 = w
    n0, n1, n2, n3 = n
    lam = -(w0 * n0 * fp[0] + w1 * n1 * fp[1] + w2 * n2 * fp[2] + w3 * n3 * fp[3]) / (
        w0 * n0 * n0 + w1 * n1 * n1 + w2 * n2 * n2 + w3 * n3 * n3)
    lam = a if lam < a else (b if lam > b else lam)
    return [min(max(fp[0] + lam * n0, lo[0]), hi[0]), min(max(fp[1] + lam * n1, lo[1]), hi[1]),
            min(max(fp[2] + lam * n2, lo[2]), hi[2]), min(max(fp[3] + lam * n3, lo[3]), hi[3])]


def _solve_failed(spec, J, tau, prev, n, DM, lo, hi, tol):
    """Failed actuators (fixed forces): the remaining legs solve the torque alone."""
    f = np.zeros(4)
    for leg, value in spec.failed:
        f[leg] = value
    work = list(spec.working)
    Jw = J[work]
    rhs = tau - J.T @ f
    lo_w, hi_w = np.array(lo)[work], np.array(hi)[work]
    near_singular = False
    status = AllocationStatus.OPTIMAL
    fw = None
    if len(work) == 3:
        sv = np.linalg.svd(Jw, compute_uv=False)
        inv_cond = sv[-1] / sv[0] if sv[0] > 0 else 0.0
        near_singular = bool(inv_cond < spec.singular_tol)
        if inv_cond > 1e-12:
            cand = np.linalg.solve(Jw.T, rhs)
            if np.all(cand >= lo_w - tol) and np.all(cand <= hi_w + tol):
                fw = np.clip(cand, lo_w, hi_w)
    if fw is None:
        fw = _lsq(Jw, rhs, lo_w, hi_w)
        err = np.linalg.norm(Jw.T @ fw - rhs)
        if err > 1e-8 * (1.0 + np.linalg.norm(tau)):
            status = AllocationStatus.INFEASIBLE
    f[work] = fw
    if status is AllocationStatus.OPTIMAL:
        if prev is not None and spec.max_step is not None and np.max(np.abs(fw - np.asarray(prev)[work])) > spec.max_step + tol:
            status = AllocationStatus.RATE_LIMITED
        elif spec.preload is not None and fw.min() < spec.preload - tol:
            status = AllocationStatus.PRELOAD_INFEASIBLE
    return f.tolist(), status, n, DM, near_singular
