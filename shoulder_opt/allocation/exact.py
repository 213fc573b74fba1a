"""The exact allocation: null vector, interval of admissible internal force, closed-form 1-D optimum.

With four working legs every solution of ``J^T f = tau`` is ``f = f_p + lambda n``: ``n`` the
unit null vector of ``J^T`` (from the 3x3 minors, :func:`~shoulder_opt.kinematics.legs.minors_null_into`),
``f_p`` the minimum-norm particular solution (``f_p . n = 0``, so ``lambda = n . f``). Each leg bound
``lower_i <= f_p,i + lambda n_i <= upper_i`` is an interval of lambda; their intersection is the
admissible set. Requirements are applied in priority order, each relaxed to its best achievable
value when it cannot be met:

1. bounds (hard) and torque: if the interval is empty the torque is infeasible; the forces
   minimising ``|J^T f - tau|`` within the bounds come from the bounded least squares
   ``scipy.optimize.lsq_linear(method="bvls")`` (a different, finite active-set algorithm: the
   one fallback of this module, :func:`least_squares_forces`), then the remaining requirements
   and the objective are applied to the achieved torque ``J^T f_ls``;
2. force-step bound ``|f - f_prev| <= max_step`` (else the smallest achievable largest step);
3. preload ``f_i >= preload`` (else the largest achievable minimum force);
4. objective, in closed form on the final interval: the quadratic ones by clipping the stationary
   point, ``min_max`` / ``max_margin`` (a max-min of lines) from the up/down line pair
   intersections, ties broken towards minimum norm; with a continuity term on a piecewise-linear
   objective the minimum over the finite set of breakpoints and per-piece stationary points.

With failed actuators the force is determined: the locked legs keep their force, the working ones
solve ``J_w^T f_w = tau - J_failed^T f_locked`` (3x3, unique), checked against the bounds; a
near-singular three-leg structure is flagged; where that fails, the bounded least squares gives
the forces. When the working legs' rows of J are rank deficient (a J of rank 2 or less with four
working legs, or the remaining legs' rows with an inverse condition number at most ``RANK_TOL``)
the forces producing the torque form a set of more than one dimension, which this module's
closed form does not cover (the QP path solves it): the bounded least squares gives the forces,
no requirement or objective is applied, and the status says so, ``singular`` (or ``infeasible``
when even the least squares misses the torque).

The kernels are numba functions with explicit signatures (inputs: float64 arrays of any layout;
compiled on import, cached on disk), unchecked except for finiteness, which they report as a code.
One inner function, :func:`allocate_into`; the entries :func:`allocate_one`,
:func:`allocate_one_from_least_squares`, :func:`allocate_one_at_angles`, :func:`allocate_batch` and
:func:`allocate_batch_at_angles` are thin loops over it.

Parameter vector (``PARAM_LEN`` float64, :func:`parameters`): lower ``[0:4]`` [N], upper ``[4:8]`` [N],
weights ``[8:12]``, bound tolerance ``[12]`` [N], preload ``[13]`` (NaN: none) [N], continuity ``[14]``,
max step ``[15]`` (NaN: none) [N], objective code ``[16]``, singular_tol ``[17]``, failed mask
``[18:22]`` (1: failed), locked forces ``[22:26]`` [N].

Output of one sample (``OUT_LEN`` float64): forces ``[0:4]`` [N], torque error ``[4:7]`` [N m],
unit null vector ``[7:11]``, minors ``[11:15]``, internal force ``[15]`` [N], margin ``[16]`` [N],
smallest working force ``[17]`` [N], near singular ``[18]`` (0/1). The return value (and, in the
batch entries, the code array) is the code of :class:`~shoulder_opt.allocation.AllocationStatus`,
or ``CODE_NEEDS_LSQ`` / ``CODE_BAD_INPUT``.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import float64, int64, types
from scipy.optimize import lsq_linear

from shoulder_opt.allocation.result import AllocationStatus
from shoulder_opt.allocation.spec import AllocationSpec, Objective
from shoulder_opt.kinematics.legs import jacobian_at_angles_into, minors_null_into

PARAM_LEN = 26
OUT_LEN = 19
#: the at-angles entries also write J (4, 3) [m/rad] into ``[OUT_LEN:OUT_LEN_ANGLES]``
OUT_LEN_ANGLES = OUT_LEN + 12
#: |n_i| below this is treated as zero (leg i's force independent of lambda)
N_EPS = 1e-12
#: inverse condition number of the working legs' rows of J at or below which they are rank deficient
#: (the forces that produce a torque are then not unique: ``singular``)
RANK_TOL = 1e-12
CODE_OPTIMAL = AllocationStatus.OPTIMAL.code
CODE_PRELOAD = AllocationStatus.PRELOAD_INFEASIBLE.code
CODE_RATE = AllocationStatus.RATE_LIMITED.code
CODE_SINGULAR = AllocationStatus.SINGULAR.code
CODE_INFEASIBLE = AllocationStatus.INFEASIBLE.code
#: the torque is infeasible (or J rank deficient): run :func:`least_squares_forces`, call again with it
CODE_NEEDS_LSQ = -1
#: a non-finite J, torque, angle, an infinite previous force, or previous forces partly NaN
CODE_BAD_INPUT = -2
NAN4 = np.full(4, math.nan)  # "no previous forces" / "no least-squares forces yet" (a kernel constant)
OBJECTIVE_CODE = {Objective.MIN_NORM: 0, Objective.PRELOAD: 1, Objective.MAX_MARGIN: 2, Objective.MIN_MAX: 3}

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
# read-only any-layout inputs: every float64 array converts without a new compilation
_V = types.Array(float64, 1, "A", readonly=True)
_M = types.Array(float64, 2, "A", readonly=True)
_T = types.Array(float64, 3, "A", readonly=True)
_OUT1, _OUT2, _OUT3 = float64[::1], float64[:, ::1], float64[:, :, ::1]
_CODES = types.Array(types.int8, 1, "C")


def parameters(spec: AllocationSpec) -> np.ndarray:
    """Parameter vector of the kernels for ``spec``. Shape (PARAM_LEN,)."""
    P = np.zeros(PARAM_LEN)
    P[0:4], P[4:8], P[8:12] = spec.lower, spec.upper, spec.weights
    P[12] = spec.force_tolerance
    P[13] = math.nan if spec.preload is None else spec.preload
    P[14] = spec.continuity
    P[15] = math.nan if spec.max_step is None else spec.max_step
    P[16] = OBJECTIVE_CODE[Objective(spec.objective)]
    P[17] = spec.singular_tol
    for leg, force in spec.failed:
        P[18 + leg], P[22 + leg] = 1.0, force
    P.setflags(write=False)
    return P


def least_squares_forces(spec: AllocationSpec, J: np.ndarray, torque: np.ndarray) -> np.ndarray:
    """Forces (4,) [N] within the bounds minimising ``|J^T f - torque|``, failed legs at their locked force.

    Bounded-variable least squares (``scipy.optimize.lsq_linear(method="bvls")``) over the working
    legs whose bounds are not equal (those with ``lower == upper`` are fixed there).
    """
    f = np.zeros(4)
    for leg, force in spec.failed:
        f[leg] = force
    free = [i for i in spec.working if spec.lower[i] < spec.upper[i]]
    for i in spec.working:
        if i not in free:
            f[i] = spec.lower[i]
    if free:
        lo, hi = spec.lower[free], spec.upper[free]
        with np.errstate(all="ignore"):  # huge torques: scaled below; nothing may leak as a warning
            rhs = torque - J.T @ f
            # the bounded problem is invariant under scaling rhs and bounds together: keep it
            # far from overflow (a torque of 1e308 N m squares to inf inside the solver)
            scale = float(np.max(np.abs(rhs), initial=0.0))
            scale = scale / 1e6 if math.isfinite(scale) and scale > 1e100 else 1.0
            res = lsq_linear(J[free].T, rhs / scale, bounds=(lo / scale, hi / scale), method="bvls", tol=1e-12)
            x = np.asarray(res.x, dtype=np.float64) * scale
        if not np.all(np.isfinite(x)):  # the solver failed anyway: the bounded point nearest zero
            x = np.zeros(len(free))
        f[free] = np.clip(x, lo, hi)
    return f


@_jit
def interval(fp: np.ndarray, n: np.ndarray, lo: np.ndarray, hi: np.ndarray, tol: float) -> tuple[float, float, bool]:
    """``(a, b, ok)``: lambda with ``lo_i - tol <= fp_i + lambda n_i <= hi_i + tol`` for the 4 legs;
    ``ok`` False if a leg with ``n_i ~ 0`` violates its bounds."""
    a, b, ok = -math.inf, math.inf, True
    for i in range(4):
        ni = n[i]
        if abs(ni) < N_EPS:
            if fp[i] < lo[i] - tol or fp[i] > hi[i] + tol:
                ok = False
            continue
        t1, t2 = (lo[i] - fp[i]) / ni, (hi[i] - fp[i]) / ni
        if ni < 0:
            t1, t2 = t2, t1
        a = max(a, t1)
        b = min(b, t2)
    return a, b, ok


@_jit
def concave_max(s: np.ndarray, r: np.ndarray, K: int, a: float, b: float, ref: float) -> tuple[float, float, float]:
    """argmax over ``[a, b]`` of ``g(lambda) = min_k (s_k lambda + r_k)`` closest to ``ref``.

    Returns ``(lambda, lo, hi)`` with ``[lo, hi]`` the whole argmax set within ``[a, b]``. Exact: the
    optimum of a 1-D max-min is set by one rising and one falling line (or a flat one).
    """
    v = math.inf
    has_up, has_down = False, False
    for k in range(K):
        if s[k] > N_EPS:
            has_up = True
        elif s[k] < -N_EPS:
            has_down = True
        elif r[k] < v:
            v = r[k]
    for u in range(K):
        su = s[u]
        if not su > N_EPS:
            continue
        for d in range(K):
            sd = s[d]
            if sd < -N_EPS:
                h = su * (r[d] - r[u]) / (su - sd) + r[u]
                v = min(v, h)
    if v == math.inf:
        if has_up:
            lam_l, lam_r = math.inf, math.inf
        elif has_down:
            lam_l, lam_r = -math.inf, -math.inf
        else:
            lam_l, lam_r = -math.inf, math.inf
    else:
        lam_l, lam_r = -math.inf, math.inf
        for k in range(K):
            if s[k] > N_EPS:
                lam_l = max(lam_l, (v - r[k]) / s[k])
            elif s[k] < -N_EPS:
                lam_r = min(lam_r, (v - r[k]) / s[k])
        if lam_l > lam_r:  # rounding
            lam_l = lam_r = 0.5 * (lam_l + lam_r)
    lo_, hi_ = max(lam_l, a), min(lam_r, b)
    if lo_ > hi_:
        lo_ = hi_ = a if lam_r < a else b
    return min(max(ref, lo_), hi_), lo_, hi_


@_jit
def _pl_value(s, r, K, c, a, b, h, lam0):
    """``(c clipped to [a, b], -min_k (s_k c + r_k) + h/2 (c - lam0)^2)``."""
    c = min(max(c, a), b)
    g = math.inf
    for k in range(K):
        g = min(g, s[k] * c + r[k])
    return c, -g + 0.5 * h * (c - lam0) ** 2


@_jit
def convex_pl_quadratic_min(s: np.ndarray, r: np.ndarray, K: int, a: float, b: float, h: float, lam0: float) -> float:
    """argmin over ``[a, b]`` of ``-min_k (s_k lambda + r_k) + h/2 (lambda - lam0)^2``, ``h > 0``: the
    ends, the stationary point of each piece and the breakpoints are enumerated (finite, exact)."""
    best, best_val = _pl_value(s, r, K, a, a, b, h, lam0)
    c, val = _pl_value(s, r, K, b, a, b, h, lam0)
    if val < best_val:
        best, best_val = c, val
    for k in range(K):
        c, val = _pl_value(s, r, K, lam0 + s[k] / h, a, b, h, lam0)
        if val < best_val:
            best, best_val = c, val
    for i in range(K):
        for j in range(i + 1, K):
            if abs(s[i] - s[j]) > N_EPS:
                c, val = _pl_value(s, r, K, (r[j] - r[i]) / (s[i] - s[j]), a, b, h, lam0)
                if val < best_val:
                    best, best_val = c, val
    return best


@_jit
def particular_solution(J: np.ndarray, n: np.ndarray, DM: np.ndarray, tau: np.ndarray, fp: np.ndarray) -> None:
    """Minimum-norm ``fp`` (4,) with ``J^T fp = tau``: Cramer's rule on the three rows of the largest
    ``|DM_k|`` (leg k dropped), then the component along ``n`` removed."""
    k = 0
    for i in range(1, 4):
        if abs(DM[i]) > abs(DM[k]):
            k = i
    r0, r1, r2 = (1, 2, 3) if k == 0 else ((0, 2, 3) if k == 1 else ((0, 1, 3) if k == 2 else (0, 1, 2)))
    det = DM[k]
    # x_a = tau . (r_b x r_c) / det for the cyclic (a, b, c) of the kept rows
    for a, b, c in ((r0, r1, r2), (r1, r2, r0), (r2, r0, r1)):
        x0 = J[b, 1] * J[c, 2] - J[b, 2] * J[c, 1]
        x1 = J[b, 2] * J[c, 0] - J[b, 0] * J[c, 2]
        x2 = J[b, 0] * J[c, 1] - J[b, 1] * J[c, 0]
        fp[a] = (tau[0] * x0 + tau[1] * x1 + tau[2] * x2) / det
    fp[k] = 0.0
    proj = fp[0] * n[0] + fp[1] * n[1] + fp[2] * n[2] + fp[3] * n[3]
    for i in range(4):
        fp[i] -= proj * n[i]


@_jit
def _finish(J, tau, f, n, P, out):
    """Forces f (4,) into ``out`` with the torque error, internal force, margin and smallest working force
    (all NaN when f is not finite: a failed QP solve)."""
    margin, fmin, lam = math.inf, math.inf, 0.0
    for i in range(4):
        out[i] = f[i]
        lam += n[i] * f[i]
        if P[18 + i] == 0.0:
            margin = min(margin, f[i] - P[i], P[4 + i] - f[i])
            fmin = min(fmin, f[i])
    for j in range(3):
        out[4 + j] = J[0, j] * f[0] + J[1, j] * f[1] + J[2, j] * f[2] + J[3, j] * f[3] - tau[j]
    if not math.isfinite(f[0] + f[1] + f[2] + f[3]):
        out[4] = out[5] = out[6] = lam = margin = fmin = math.nan
    out[15], out[16], out[17] = lam, margin, fmin


@_jit
def _minors_and_null(J, out):
    """Minors and unit null vector into ``out`` (NaN if J is rank deficient); True if J is rank deficient."""
    n = out[7:11]
    norm = minors_null_into(J, out[11:15], n)
    scale = 0.0
    for i in range(4):
        for j in range(3):
            scale = max(scale, abs(J[i, j]))
    if norm > 1e-14 * scale**3:
        return False
    n[0] = n[1] = n[2] = n[3] = math.nan
    return True


@_jit
def _working_legs(J, P, out, work, Jw):
    """Working legs into ``work`` (4,); with one to three of them their rows into ``Jw[:nw]`` and
    their inverse condition number ``sv_min / sv_max`` (0 for zero rows); with three checked
    against ``singular_tol`` (``out[18]``).

    Returns ``(number of working legs, inverse condition number (1 with four legs))``.
    """
    nw = 0
    for i in range(4):
        if P[18 + i] == 0.0:
            work[nw] = i
            nw += 1
    inv_cond = 1.0
    if nw < 4:
        for r in range(nw):
            for j in range(3):
                Jw[r, j] = J[work[r], j]
        sv = np.linalg.svd(Jw[:nw].copy())[1]
        inv_cond = sv[nw - 1] / sv[0] if sv[0] > 0.0 else 0.0
    out[18] = 1.0 if nw == 3 and inv_cond < P[17] else 0.0
    return nw, inv_cond


@_jit
def _determined(J, tau, prev, has_prev, ls, has_ls, rank_deficient, P, out):
    """Failed actuators or rank-deficient J: the working legs take the rest of the torque directly.

    When the working legs' rows of J are rank deficient (``rank_deficient`` J with four working
    legs, or fewer legs with an inverse condition number at most ``RANK_TOL``) the forces that
    produce the torque are not unique and no requirement or objective is applied to them: a
    torque the bounded least squares meets is ``CODE_SINGULAR``, one it misses ``CODE_INFEASIBLE``.
    """
    work, Jw = np.empty(4, np.int64), np.empty((3, 3))
    nw, inv_cond = _working_legs(J, P, out, work, Jw)
    not_unique = rank_deficient if nw == 4 else inv_cond <= RANK_TOL
    lo, hi, tol = P[0:4], P[4:8], P[12]
    f = np.empty(4)
    rhs = np.empty(3)
    for j in range(3):
        rhs[j] = tau[j]
    for i in range(4):
        if P[18 + i] != 0.0:
            f[i] = P[22 + i]
            for j in range(3):
                rhs[j] -= J[i, j] * f[i]
    found = False
    if nw == 3 and not not_unique:
        cand = np.linalg.solve(Jw.T.copy(), rhs)
        found = True
        for r in range(3):
            i = work[r]
            if not (lo[i] - tol <= cand[r] <= hi[i] + tol):
                found = False
        if found:
            for r in range(3):
                i = work[r]
                f[i] = min(max(cand[r], lo[i]), hi[i])
    if not found and not has_ls:
        return CODE_NEEDS_LSQ
    code = CODE_OPTIMAL
    if not found:
        err, tn = 0.0, 0.0
        for r in range(nw):
            f[work[r]] = ls[work[r]]
        sc = 1.0 + max(abs(tau[0]), abs(tau[1]), abs(tau[2]))  # scaled sums: no overflow for huge torques
        for j in range(3):
            e = -rhs[j]
            for r in range(nw):
                e += J[work[r], j] * f[work[r]]
            err += (e / sc) ** 2
            tn += (tau[j] / sc) ** 2
        if not math.sqrt(err) <= 1e-8 * (1.0 / sc + math.sqrt(tn)):
            code = CODE_INFEASIBLE
    if code == CODE_OPTIMAL and not_unique:
        code = CODE_SINGULAR
    elif code == CODE_OPTIMAL:
        step, preload = P[15], P[13]
        worst, fmin = 0.0, math.inf
        for r in range(nw):
            i = work[r]
            if has_prev:
                worst = max(worst, abs(f[i] - prev[i]))
            fmin = min(fmin, f[i])
        if has_prev and not math.isnan(step) and worst > step + tol:
            code = CODE_RATE
        elif not math.isnan(preload) and fmin < preload - tol:
            code = CODE_PRELOAD
    _finish(J, tau, f, out[7:11], P, out)
    return code


@_jit
def allocate_into(
    J: np.ndarray, tau: np.ndarray, prev: np.ndarray, ls: np.ndarray, P: np.ndarray, out: np.ndarray
) -> int:
    """One allocation into ``out`` (OUT_LEN); returns the status code (see the module docstring).

    ``prev``: previous forces (4,), all NaN = none (some NaN: CODE_BAD_INPUT); ``ls``: NaN, or the forces of
    :func:`least_squares_forces` after a ``CODE_NEEDS_LSQ`` return.
    """
    for i in range(4):
        for j in range(3):
            if not math.isfinite(J[i, j]):
                return CODE_BAD_INPUT
    for j in range(3):
        if not math.isfinite(tau[j]):
            return CODE_BAD_INPUT
    missing = 0
    for i in range(4):
        if math.isinf(prev[i]):
            return CODE_BAD_INPUT
        if math.isnan(prev[i]):
            missing += 1
    if 0 < missing < 4:  # some legs without a previous force: the step bound cannot mean anything
        return CODE_BAD_INPUT
    has_prev = missing == 0
    has_ls = not math.isnan(ls[0])
    rank_deficient = _minors_and_null(J, out)
    if rank_deficient or P[18] + P[19] + P[20] + P[21] > 0.0:
        return _determined(J, tau, prev, has_prev, ls, has_ls, rank_deficient, P, out)
    out[18] = 0.0
    n, DM = out[7:11], out[11:15]
    lo, hi, tol = P[0:4], P[4:8], P[12]
    fp = np.empty(4)
    f = out[0:4]
    code = CODE_OPTIMAL
    if has_ls:  # infeasible torque: the remaining requirements at the achieved torque J^T ls
        code = CODE_INFEASIBLE
        achieved = np.empty(3)
        for j in range(3):
            achieved[j] = J[0, j] * ls[0] + J[1, j] * ls[1] + J[2, j] * ls[2] + J[3, j] * ls[3]
        particular_solution(J, n, DM, achieved, fp)
        a, b, ok = interval(fp, n, lo, hi, 1e3 * tol)
        if not ok or a > b:  # numerically the least-squares point is the only candidate
            for i in range(4):
                f[i] = ls[i]
            _finish(J, tau, f, n, P, out)
            return code
    else:
        particular_solution(J, n, DM, tau, fp)
        if not (math.isfinite(fp[0] + fp[1] + fp[2] + fp[3])):  # a torque whose forces overflow
            return CODE_NEEDS_LSQ
        a, b, ok = interval(fp, n, lo, hi, tol)
        if not ok or a > b:
            return CODE_NEEDS_LSQ
    s8, r8 = np.empty(8), np.empty(8)
    step = P[15]
    if has_prev and not math.isnan(step):
        plo, phi = np.empty(4), np.empty(4)
        for i in range(4):
            plo[i], phi[i] = prev[i] - step, prev[i] + step
        ra, rb, rok = interval(fp, n, plo, phi, 0.0)
        if not rok or max(a, ra) > min(b, rb):
            # smallest achievable largest step: its argmax set replaces the interval
            for i in range(4):
                d = fp[i] - prev[i]
                s8[2 * i], r8[2 * i], s8[2 * i + 1], r8[2 * i + 1] = n[i], d, -n[i], -d
            _, a, b = concave_max(s8, r8, 8, a, b, 0.0)
            if code == CODE_OPTIMAL:
                code = CODE_RATE
        else:
            a, b = max(a, ra), min(b, rb)
    preload = P[13]
    if not math.isnan(preload):
        plo, phi = np.full(4, preload), np.full(4, math.inf)
        pa, pb, pok = interval(fp, n, plo, phi, 0.0)
        if not pok or max(a, pa) > min(b, pb):
            # largest achievable minimum force: its argmax set replaces the interval
            _, a, b = concave_max(n, fp, 4, a, b, 0.0)
            if code == CODE_OPTIMAL:
                code = CODE_PRELOAD
        else:
            a, b = max(a, pa), min(b, pb)
    # objective on the final interval
    w = P[8:12]
    swn, swnn, lam0 = 0.0, 0.0, 0.0
    for i in range(4):
        swn += w[i] * n[i] * fp[i]
        swnn += w[i] * n[i] * n[i]
    rho = P[14] if has_prev else 0.0
    if rho > 0.0:
        for i in range(4):
            lam0 += n[i] * (prev[i] - fp[i])
    obj = int(P[16])
    if obj <= 1:  # min_norm, preload
        lam = min(max((-swn + rho * lam0) / (swnn + rho), a), b)
    else:
        for i in range(4):
            if obj == 3:  # min_max: lines of -|f_i|
                s8[2 * i], r8[2 * i], s8[2 * i + 1], r8[2 * i + 1] = n[i], fp[i], -n[i], -fp[i]
            else:  # max_margin: lines of f_i - lower_i and upper_i - f_i
                s8[i], r8[i], s8[4 + i], r8[4 + i] = n[i], fp[i] - lo[i], -n[i], hi[i] - fp[i]
        if rho > 0.0:
            lam = convex_pl_quadratic_min(s8, r8, 8, a, b, rho, lam0)
        else:
            lam = concave_max(s8, r8, 8, a, b, -swn / swnn)[0]
    for i in range(4):
        f[i] = min(max(fp[i] + lam * n[i], lo[i]), hi[i])
    _finish(J, tau, f, n, P, out)
    return code


@numba.njit(int64(_M, _V, _V, _V, _OUT1), cache=True, nogil=True, error_model="numpy")
def allocate_one(J: np.ndarray, tau: np.ndarray, prev: np.ndarray, P: np.ndarray, out: np.ndarray) -> int:
    """One sample at a Jacobian J (4, 3) [m/rad] -> code; see :func:`allocate_into`."""
    return allocate_into(J, tau, prev, NAN4, P, out)


@numba.njit(int64(_M, _V, _V, _V, _V, _OUT1), cache=True, nogil=True, error_model="numpy")
def allocate_one_from_least_squares(
    J: np.ndarray, tau: np.ndarray, prev: np.ndarray, ls: np.ndarray, P: np.ndarray, out: np.ndarray
) -> int:
    """The second call after ``CODE_NEEDS_LSQ``, with ``ls`` from :func:`least_squares_forces` -> code."""
    return allocate_into(J, tau, prev, ls, P, out)


@numba.njit(int64(_V, _M, _M, _V, _V, _V, _OUT1), cache=True, nogil=True, error_model="numpy")
def allocate_one_at_angles(
    angles: np.ndarray, m: np.ndarray, a: np.ndarray, tau: np.ndarray, prev: np.ndarray, P: np.ndarray, out: np.ndarray
) -> int:
    """One sample at ZYX angles (3,) [rad] (J from the leg kernel with the geometry m, a (4, 3) [m],
    kept in ``out[OUT_LEN:OUT_LEN_ANGLES]``) -> code; out (OUT_LEN_ANGLES,)."""
    if not (math.isfinite(angles[0]) and math.isfinite(angles[1]) and math.isfinite(angles[2])):
        return CODE_BAD_INPUT
    J = out[OUT_LEN:OUT_LEN_ANGLES].reshape((4, 3))
    jacobian_at_angles_into(angles[0], angles[1], angles[2], m, a, np.empty(4), J)
    return allocate_into(J, tau, prev, NAN4, P, out)


@numba.njit(types.void(_T, _M, _V, _OUT2, _CODES), cache=True, nogil=True, error_model="numpy")
def allocate_batch(J: np.ndarray, tau: np.ndarray, P: np.ndarray, out: np.ndarray, codes: np.ndarray) -> None:
    """N independent samples (no previous forces) at Jacobians J (N, 4, 3); out (N, OUT_LEN), codes (N,)."""
    for k in range(J.shape[0]):
        codes[k] = allocate_into(J[k], tau[k], NAN4, NAN4, P, out[k])


@numba.njit(types.void(_M, _M, _M, _M, _V, _OUT2, _CODES), cache=True, nogil=True, error_model="numpy")
def allocate_batch_at_angles(
    angles: np.ndarray, m: np.ndarray, a: np.ndarray, tau: np.ndarray, P: np.ndarray, out: np.ndarray, codes: np.ndarray
) -> None:
    """N independent samples at ZYX angles (N, 3) [rad]; out (N, OUT_LEN_ANGLES) (J in the tail), codes (N,)."""
    lengths = np.empty(4)
    for k in range(angles.shape[0]):
        if not (math.isfinite(angles[k, 0]) and math.isfinite(angles[k, 1]) and math.isfinite(angles[k, 2])):
            codes[k] = CODE_BAD_INPUT
            continue
        J = out[k, OUT_LEN:OUT_LEN_ANGLES].reshape((4, 3))
        jacobian_at_angles_into(angles[k, 0], angles[k, 1], angles[k, 2], m, a, lengths, J)
        codes[k] = allocate_into(J, tau[k], NAN4, NAN4, P, out[k])


@numba.njit(types.void(_M, _V, _V, _V, _OUT1), cache=True, nogil=True, error_model="numpy")
def describe(J: np.ndarray, tau: np.ndarray, forces: np.ndarray, P: np.ndarray, out: np.ndarray) -> None:
    """Fill ``out`` (OUT_LEN) for forces found elsewhere (the QP path): minors, null vector, three-leg
    check, torque error, internal force, margin, smallest force (NaN where the forces are NaN)."""
    _minors_and_null(J, out)
    _working_legs(J, P, out, np.empty(4, np.int64), np.empty((3, 3)))
    _finish(J, tau, forces, out[7:11], P, out)
