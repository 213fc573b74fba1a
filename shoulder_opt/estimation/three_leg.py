"""The three-leg mechanism of the per-sample estimator's isolation (numba kernels): each leg
hypothesis's exact implied bias (:func:`three_leg_bias`, the window's input), the spread of
``|n_leg|`` at an estimate (the singular-face test) and, once a leg is isolated, the check of its
residuals against the three-leg pose (:func:`isolated_leg_check`: its own fit, the other legs'
hypotheses, the readmission's residual).

Shapes: ``R`` (3, 3) rotation, ``m``, ``a`` (4, 3) platform and base points [m], lengths (4,) [m],
``J`` (4, 3) [m/rad]; legs 0..3.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from shoulder_opt import so3
from shoulder_opt.kinematics import legs
from shoulder_opt.kinematics.least_squares import parity_of

__all__ = [
    "REISOLATION_FIT",
    "REISOLATION_MARGIN",
    "THREE_LEG_LARGE",
    "THREE_LEG_REACH",
    "THREE_LEG_STEPS",
    "TRACK_ALT_BIAS",
    "TRACK_ALT_RATE",
    "TRACK_ALT_SSR",
    "TRACK_BIAS",
    "TRACK_LEN",
    "TRACK_N",
    "TRACK_ORDER",
    "TRACK_RR",
    "TRACK_S",
    "TRACK_ZERO",
    "abs_null_std",
    "isolated_leg_check",
    "three_leg_bias",
]

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _solve3_rows(J: np.ndarray, j: int, b: np.ndarray) -> tuple[bool, float, float, float]:
    """Cramer's rule for the 3x3 system of the rows of J (4, 3) other than ``j``: ``J_k d = b_k``."""
    r0, r1, r2 = (1, 2, 3) if j == 0 else ((0, 2, 3) if j == 1 else ((0, 1, 3) if j == 2 else (0, 1, 2)))
    a, b_, c = J[r0, 0], J[r0, 1], J[r0, 2]
    d, e, f = J[r1, 0], J[r1, 1], J[r1, 2]
    g, h, i = J[r2, 0], J[r2, 1], J[r2, 2]
    A0, A1, A2 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A0 + b_ * A1 + c * A2
    scale = (abs(a) + abs(b_) + abs(c)) * (abs(d) + abs(e) + abs(f)) * (abs(g) + abs(h) + abs(i))
    if not abs(det) > 1e-10 * scale:
        return False, 0.0, 0.0, 0.0
    y0, y1, y2 = b[r0], b[r1], b[r2]
    inv = 1.0 / det
    return (
        True,
        (A0 * y0 + (c * h - b_ * i) * y1 + (b_ * f - c * e) * y2) * inv,
        (A1 * y0 + (a * i - c * g) * y1 + (c * d - a * f) * y2) * inv,
        (A2 * y0 + (b_ * g - a * h) * y1 + (a * e - b_ * d) * y2) * inv,
    )


#: Newton steps at most of :func:`three_leg_bias` (two were the rule: a 10-20 mm bias needs more,
#: and with two its hypothesis left the true leg's window inconsistent); a solve whose first step
#: is longer than ``THREE_LEG_LARGE`` [rad] that then moves more than ``THREE_LEG_REACH`` times
#: that step has wandered to another branch of the three-leg mechanism (a 20 mm bias's hypotheses
#: jumped between +23 and -37 mm from sample to sample): no exact bias, the sample leaves the
#: window. Smaller first steps are not checked (near the singular faces a right solve moves far)
THREE_LEG_STEPS, THREE_LEG_REACH, THREE_LEG_LARGE = 8, 2.0, 0.3


@_jit
def three_leg_bias(
    R: np.ndarray,
    lm: np.ndarray,
    r: np.ndarray,
    J: np.ndarray,
    j: int,
    m: np.ndarray,
    a: np.ndarray,
    sw: np.ndarray,
    sigma: float,
    R_out: np.ndarray,
) -> tuple[float, float]:
    """Bias on leg j that makes the four lengths ``lm`` (4,) [m] consistent, ``lm_j - l_j(R_3)``
    [m], with ``R_3`` the pose fitting the other three legs exactly (Newton from R (3, 3), where
    the residuals ``r = l(R) - lm`` (4,) [m] and the Jacobian J (4, 3) [m/rad] were evaluated, at
    most ``THREE_LEG_STEPS`` steps; ``R_3`` is written to ``R_out`` (3, 3) when it is found), and
    the sensitivity ``a_j`` [1/m] at that pose: the weight of the
    bias in the isolation window is ``a_j^2``, the inverse of its variance, and where hypothesis j
    implies a large bias its three-leg pose is far from the four-leg fit (the sensitivity there
    made wrong hypotheses' SSR up to 0.36 of their true value, and a 2 mm bias was blamed on
    another leg in 7 of 20 seeded runs). ``(nan, nan)`` at the three-leg singularity, or when the
    solve wanders to another branch (``THREE_LEG_REACH``)."""
    nb = np.empty(4)
    for i in range(4):
        nb[i] = -r[i]
    ok, d0, d1, d2 = _solve3_rows(J, j, nb)
    if not ok:
        return math.nan, math.nan
    R0, R1, l1, J1 = R.copy(), np.empty((3, 3)), np.empty(4), np.empty((4, 3))
    first = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    reach, moved = (THREE_LEG_REACH * first if first > THREE_LEG_LARGE else math.inf), 0.0
    for _ in range(THREE_LEG_STEPS):  # Newton on the three other legs, to convergence
        moved += math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if moved > reach:  # it wanders off to another branch of the three-leg mechanism
            return math.nan, math.nan
        so3.exp_left_into(d0, d1, d2, R0, R1)
        legs.jacobian_into(R1, m, a, l1, J1)
        for i in range(4):
            nb[i] = lm[i] - l1[i]
        ok, d0, d1, d2 = _solve3_rows(J1, j, nb)
        if not ok:
            return math.nan, math.nan
        if d0 * d0 + d1 * d1 + d2 * d2 < 1e-24:
            break
        R0[:, :] = R1
    R_out[:, :] = R1
    nw = np.empty(4)
    parity_of(J1, nb, sw, nw)  # fills the whitened unit null vector at R1 (NaN if singular)
    return -(l1[j] - lm[j] + J1[j, 0] * d0 + J1[j, 1] * d1 + J1[j, 2] * d2), nw[j] * sw[j] / sigma


@_jit
def abs_null_std(R: np.ndarray, leg: int, C: np.ndarray, m: np.ndarray, a: np.ndarray, n0: float) -> float:
    """Standard deviation of ``|n_leg|`` at R [1] for a pose covariance C (3, 3) [rad^2] (left
    rotation vector): ``sqrt(g^T C g)`` with the gradient g by forward differences (1e-6 rad)."""
    h = 1e-6
    Rk, lk, Jk, DM, nk, g = np.empty((3, 3)), np.empty(4), np.empty((4, 3)), np.empty(4), np.empty(4), np.empty(3)
    for k in range(3):
        e0, e1, e2 = (h if k == 0 else 0.0), (h if k == 1 else 0.0), (h if k == 2 else 0.0)
        so3.exp_left_into(e0, e1, e2, R, Rk)
        legs.jacobian_into(Rk, m, a, lk, Jk)
        if legs.minors_null_into(Jk, DM, nk) <= 0.0:
            return math.inf
        g[k] = (abs(nk[leg]) - n0) / h
    v = 0.0
    for i in range(3):
        for j in range(3):
            v += g[i] * C[i, j] * g[j]
    return math.sqrt(v) if v >= 0.0 else math.inf


#: the isolated leg's check (:func:`isolated_leg_check`): samples, then per hypothesis h (the fault
#: on leg h: the isolated leg's residual r [m] against the three-leg pose is ``g_h (c + d t)``,
#: ``g_h = n_h / n_k``, 1 for the isolated leg k) the weighted sums ``sum w g^2``, ``sum w g^2 t``,
#: ``sum w g^2 t^2``, ``sum w g r``, ``sum w g r t`` (t [samples since the isolation], ``w = 1 / var``
#: [1/m^2]), then ``sum w r^2``, the isolated leg's model (1: a constant bias, 2: a bias and a
#: rate); the outputs: the isolated leg's bias at the newest sample [m], the best other
#: hypothesis's bias on its leg [m], its rate [m/sample] (0: a constant fitted best) and its SSR
#: [1], and the newest residual against no fault, normalised [1]
TRACK_N, TRACK_S, TRACK_RR, TRACK_ORDER, TRACK_BIAS, TRACK_ALT_BIAS, TRACK_ALT_RATE, TRACK_ALT_SSR = (
    0, 1, 21, 22, 23, 24, 25, 26,
)  # fmt: skip
TRACK_ZERO, TRACK_LEN = 27, 28
#: the margin that re-isolates, in isolation thresholds: the check runs on every sample over a
#: growing record (a sequential test), and along the figure-eight the hypotheses separate by about
#: 10 a second while the noise moves the margin by tens (one threshold re-isolated correct ones)
REISOLATION_MARGIN = 4.0
#: how far the other leg's hypothesis may miss the consistency bound and still re-isolate: the
#: residual is ``n_h / n_k`` times that leg's fault to first order only (1-27 % off at 5 mm), so a
#: right alternative came out 1.07-1.6 times the bound, one after a bias ended 2.5-25 times (review)
REISOLATION_FIT = 2.0


@_jit
def _line_fit(A: float, B: float, Cc: float, p: float, q: float, rr: float, pen: float) -> tuple[float, float, float]:
    """``(score, intercept, rate)`` of the better of a constant and a line (the line taken when it
    reduces the SSR by more than ``pen``, which its score carries) to sums as in the check's layout."""
    if not A > 0.0:
        return rr, 0.0, 0.0
    c_only = p / A
    ssr_c = max(rr - p * c_only, 0.0)
    det = A * Cc - B * B
    if det > 1e-12 * A * Cc:
        c0 = (Cc * p - B * q) / det
        c1 = (A * q - B * p) / det
        ssr_l = max(rr - c0 * p - c1 * q, 0.0)
        if ssr_l + pen < ssr_c:
            return ssr_l + pen, c0, c1
    return ssr_c, c_only, 0.0


@_jit
def isolated_leg_check(
    R: np.ndarray,
    m: np.ndarray,
    a: np.ndarray,
    k: int,
    lk: float,
    t: float,
    var_k: float,
    C: np.ndarray,
    pen: float,
    ln: np.ndarray,
    J: np.ndarray,
    DM: np.ndarray,
    n: np.ndarray,
    track: np.ndarray,
) -> tuple[float, int, float]:
    """Three-leg mode: the isolated leg k's reading ``lk`` [m] against the three-leg pose R at time
    ``t`` [samples since the isolation].

    Its residual ``r = lk - l_k(R)`` (variance ``var_k + J_k C J_k^T``, ``C`` (3, 3) the pose's
    covariance [rad^2], ``var_k`` the leg's noise variance [m^2]) is the leg's own fault if leg k
    is the faulty one, and ``(n_h / n_k) b_h`` if leg h is (three legs fit exactly, and
    ``n^T J = 0``). Returns ``(z, h, margin)``: ``z`` the residual against the bias and rate fitted
    (weighted least squares) to the leg's earlier residuals, normalised by the prediction's
    standard deviation [1] (NaN before three samples, or when the variance is not positive: then
    nothing is added); ``h`` the other leg whose hypothesis fits all residuals so far best and
    ``margin`` its score's advantage over leg k's (each a constant, or a line when that reduces the
    SSR by more than ``pen``, which its score carries). Adds the sample to ``track``
    (``TRACK_LEN``) and writes the biases at ``t``. ``ln`` (4,), ``J`` (4, 3), ``DM``, ``n`` (4,): scratch."""
    legs.jacobian_into(R, m, a, ln, J)
    var = var_k
    for i in range(3):
        for j in range(3):
            var += J[k, i] * C[i, j] * J[k, j]
    if not (var > 0.0 and var < math.inf) or legs.minors_null_into(J, DM, n) == 0.0 or n[k] == 0.0:
        track[TRACK_ZERO] = math.nan  # no residual this sample (a readmission's run restarts)
        return math.nan, -1, 0.0
    r = lk - ln[k]
    track[TRACK_ZERO] = r / math.sqrt(var)
    z = math.nan
    at = TRACK_S + 5 * k
    A, B, Cc, p, q = track[at], track[at + 1], track[at + 2], track[at + 3], track[at + 4]
    line = track[TRACK_ORDER] == 2.0
    if line and track[TRACK_N] >= 2.0:  # the prediction at t of a line and its variance
        det = A * Cc - B * B
        if det > 0.0:
            c0 = (Cc * p - B * q) / det
            c1 = (A * q - B * p) / det
            pvar = (Cc - 2.0 * B * t + A * t * t) / det
            z = (r - c0 - c1 * t) / math.sqrt(var + pvar)
    elif not line and A > 0.0:  # of a constant
        z = (r - p / A) / math.sqrt(var + 1.0 / A)
    w = 1.0 / var
    track[TRACK_N] += 1.0
    track[TRACK_RR] += w * r * r
    for h in range(4):
        g = 1.0 if h == k else n[h] / n[k]
        at = TRACK_S + 5 * h
        wg = w * g
        track[at] += wg * g
        track[at + 1] += wg * g * t
        track[at + 2] += wg * g * t * t
        track[at + 3] += wg * r
        track[at + 4] += wg * r * t
    rr = track[TRACK_RR]
    k_score, alt, alt_score = math.inf, -1, math.inf
    for h in range(4):
        at = TRACK_S + 5 * h
        score, c0, c1 = _line_fit(track[at], track[at + 1], track[at + 2], track[at + 3], track[at + 4], rr, pen)
        if h == k:
            k_score = score
            if line:
                _, c0, c1 = _line_fit(track[at], track[at + 1], track[at + 2], track[at + 3], track[at + 4], rr, 0.0)
                track[TRACK_BIAS] = c0 + c1 * t
            else:
                track[TRACK_BIAS] = track[at + 3] / track[at]
        elif score < alt_score:
            alt, alt_score = h, score
            track[TRACK_ALT_BIAS], track[TRACK_ALT_RATE] = c0 + c1 * t, c1
            track[TRACK_ALT_SSR] = score - pen if c1 != 0.0 else score
    if track[TRACK_N] < 3.0:
        z = math.nan
    return z, alt, k_score - alt_score
