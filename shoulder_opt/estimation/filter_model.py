"""Process and measurement model of the SO(3) filter: one predict-and-update step (:func:`step_into`).

Error state (10): ``delta`` (3) [rad] with ``R_true = exp(delta) R_hat`` (left, base frame, as in
:mod:`shoulder_opt.so3`), ``d_omega`` (3) [rad/s] and ``d_b`` (4) [m], the per-leg sensor biases.

Process model (sample time ``h``): ``R <- exp(omega h) R``. With a commanded angular velocity ``u``
(the one applied over the sample) omega is ``u`` with variance ``var_u`` (the command's error, white);
without, omega is a random walk driven by white angular acceleration of density ``q``
[(rad/s^2)^2 s] (constant-velocity model). Each active bias is a random walk of density ``qb_i``
[m^2/s] (0: bias state off). Linearised, ``delta' = E delta + J_l(omega h) h
d_omega`` with ``E = exp(omega h)`` (the adjoint of SO(3) is the rotation itself).

Measurement: ``l_i = l_i(R) + b_i + N(0, var_i)`` through the leg kernels of
:mod:`shoulder_opt.kinematics.legs`; its Jacobian in ``delta`` is the velocity Jacobian ``J``, in
``b_i`` the unit vector. The update is an iterated EKF (Gauss-Newton on the posterior),
re-linearised while its last step ``|d|`` [rad] has ``|d|^2 >= xtol`` (the next correction, the
linearisation error, is of order ``|d|^2``).

Innovation test: ``NIS = y^T S^-1 y`` at the prediction. Above ``t_alarm`` with four legs in use,
the four leave-one-out statistics ``NIS_-k`` (the three other legs against the prediction: the
linearised comparison of the three-leg solution with the predicted pose) decide: one consistent
subset (``NIS_-k <= t_iso``) while every other is inconsistent (``> t_sep`` and ``> ISO_RATIO
NIS_-k``) isolates leg k for this
sample (three-leg update); every subset inconsistent (``> t_sep``) is a pose jump or garbage (no
update: the caller re-initialises from the per-sample least squares when the four lengths agree
among themselves, else keeps the prediction); anything else is an unexplained inconsistency
(``UNEXPLAINED``: updated from the most consistent three-leg subset when it is consistent,
``NIS_-k <= t_iso``, else from all four, so that a slow drift below the isolation test does not
drag the pose; unless the NIS exceeds ``GROSS`` times its threshold: ``GROSS_OUTLIER``, no
update). With three legs in use an alarm is unexplained (no redundancy left).

All kernels are numba ``njit`` (``cache=True``), unchecked: the caller validates.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from shoulder_opt import so3
from shoulder_opt.estimation.faults import chi2_quantile
from shoulder_opt.kinematics import legs
from shoulder_opt.kinematics.least_squares import inverse_sym3_into, parity_of, solve_sym3

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")

NX = 10
#: parameter vector layout (fixed at construction; ``P_M`` / ``P_A``: the moving and base points
#: (4, 3) [m]; ``P_VAR``: the length variances (4,) [m^2]; ``P_SW``: sqrt of the weights (4,))
P_DT, P_Q, P_VAR_U, P_T_ALARM4, P_T_ALARM3, P_T_ISO, P_T_SEP, P_T_PARITY, P_XTOL, P_MAXIT, P_SIGMA = range(11)
P_VAR, P_SW = 11, 15
P_T_LEG, P_CONFIRM, P_READMIT, P_STRIDE, P_QBIAS, P_QDRIFT, P_WINDOW, P_M, P_A = 19, 20, 21, 22, 23, 24, 25, 26, 38
#: ``P_CUSUM``: threshold of the parity CUSUM (inf: off); ``P_VAR_C``: variance of the command's
#: correlated error as the shadow pose models it [(rad/s)^2]
P_CUSUM, P_VAR_C = 50, 51
#: ``P_ADAPT``: threshold of the process-noise test (inf: fixed process noise); ``P_ADAPT_HOLD``:
#: quiet samples after which its scale is halved; ``P_BETA``: the test's forgetting factor
P_ADAPT, P_ADAPT_HOLD, P_BETA = 52, 53, 54
PAR_LEN = 55
#: state vector layout: the sample's lengths (4,) [m] (for the fault tracker), R (3, 3),
#: x = (omega (3), biases (4)), P (10, 10), exclusions (4), bias densities (4) [m^2/s], the previous
#: lengths (4,) [m], started flag; then the fault tracker's fields
#: (:mod:`shoulder_opt.estimation.filter_faults`), scratch, and the tracker's offsets
#: (``confirm_samples`` entries)
S_L, S_R, S_X, S_P, S_EXCL, S_QB, S_PREV, S_STARTED = 0, 4, 13, 20, 120, 124, 128, 132
T_LEG, T_FAULT, T_PHASE, T_COUNT, T_FROZEN, T_REBIAS, T_CLEAN = 133, 134, 135, 136, 137, 138, 139
T_OKRUN, T_B0, T_V0, T_SAMPLE, T_UNEXPL, T_LAST, T_NOFF = 140, 141, 142, 143, 144, 145, 146
#: the two sides of the parity CUSUM, and its value when the tracked leg became suspect; the shadow
#: pose (dead-reckoned with the command from the last sample at which the CUSUM was zero): valid
#: flag, rotation (3, 3), its covariance (3, 3) [rad^2] and its age [s]; the CUSUM's alarm flag (set
#: at the threshold, cleared when the CUSUM is back at zero)
T_GPOS, T_GNEG, T_GSUS, T_SHADOW, S_RS, S_PS, T_SAGE, T_ALARM = 147, 148, 149, 150, 151, 160, 169, 170
#: the process-noise test (:func:`~shoulder_opt.estimation.filter_faults.process_test`): the scale
#: of the process noise (1: as set up), its quiet samples, and the exponentially weighted means of
#: the pose innovation (3) [rad] and of the parity [1] with their covariances (3, 3) [rad^2] and [1]
T_SCALE, T_QUIET, S_EW, T_EWZ, S_EWM, T_EWMZ = 171, 172, 173, 176, 177, 186
#: scratch of :func:`step_into`: ``W_ROWS`` rows of ``NX`` (its matrices are slices: neither an
#: allocation nor a reshape per sample), by rows: its own arrays, then those of the prediction, the
#: NIS, the iterated update, the output and the shadow pose (the fault tracker's)
W_STEP, W_PRED, W_NIS, W_UPD, W_FILL, W_SHADOW, W_ROWS = 0, 21, 37, 42, 81, 82, 91
#: the scratch in the state vector, then the tracker's offsets
S_WS = 187
S_OFF = S_WS + W_ROWS * NX
#: isolation needs the second-best subset ``ISO_RATIO`` times less consistent than the best (a pose
#: error, unlike a single-leg fault, makes all four subsets comparably inconsistent)
ISO_RATIO = 4.0
#: an unexplained NIS above ``GROSS`` times its alarm threshold is not used at all (prediction kept)
GROSS = 100.0
#: step codes
UPDATED, ISOLATED, JUMP, UNEXPLAINED, PREDICTED, GROSS_OUTLIER = 0, 1, 2, 3, 4, 5
#: output layout (``O_STATUS`` .. ``O_SAMPLE``: written by the fault tracker)
O_ANG, O_OMEGA, O_COV, O_INNOV, O_BIAS, O_NIS, O_PARITY, O_LEG = 0, 3, 6, 15, 19, 23, 24, 25
O_A, O_LOO, O_IT, O_USED, O_NIS_LEG, O_POST = 26, 30, 34, 35, 39, 43
O_STATUS, O_FAULT, O_FLEG, O_EVENT, O_EV_LEG, O_EV_FAULT, O_SAMPLE = 47, 48, 49, 50, 51, 52, 53
#: ``O_SCALE``: the process-noise scale the sample's prediction used; ``O_DHAT``: the pose
#: innovation (the four-leg least-squares rotation from the innovations, (3,) [rad]), ``O_DCOV``:
#: its covariance at the prediction (3, 3) [rad^2], ``O_RHO``: the largest ratio of a single-leg
#: fault's pose innovation to its parity, both squared and normalised [1], ``O_ZVAR``: the parity's
#: variance [1] (NaN without four legs)
O_SCALE, O_DHAT, O_DCOV, O_RHO, O_ZVAR = 54, 55, 58, 67, 68
OUT_LEN = 69


def state_size(confirm_samples: int) -> int:
    """Length of the state vector (the tracker keeps up to ``confirm_samples`` offsets)."""
    return S_OFF + confirm_samples


@_jit
def chol_into(S: np.ndarray, n: int, L: np.ndarray) -> bool:
    """Lower Cholesky factor L of the leading n x n block of S; False unless positive definite."""
    for i in range(n):
        for j in range(i + 1):
            s = S[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if not s > 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    return True


@_jit
def chol_solve(L: np.ndarray, n: int, b: np.ndarray) -> None:
    """``b <- S^-1 b`` (length n) with ``S = L L^T``."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * b[k]
        b[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, n):
            s -= L[k, i] * b[k]
        b[i] = s / L[i, i]


@_jit
def predict_into(
    R: np.ndarray,
    x: np.ndarray,
    P: np.ndarray,
    u: np.ndarray,
    has_u: bool,
    qb: np.ndarray,
    scale: float,
    par: np.ndarray,
    ws: np.ndarray,
) -> None:
    """Propagate R (3, 3), x = (omega, b) (7,) and P (10, 10) over one sample, in place: with
    ``has_u`` omega is the command ``u`` (variance ``scale var_u``, uncorrelated), else the random
    walk (density ``scale q``; module docstring). ``ws``: scratch, 16 rows."""
    if has_u:  # the command is the angular velocity over the sample, +- var_u: omega decoupled
        for i in range(3):
            x[i] = u[i]
        for i in range(NX):
            for j in range(3):
                P[i, 3 + j] = 0.0
                P[3 + j, i] = 0.0
        for j in range(3):
            P[3 + j, 3 + j] = scale * par[P_VAR_U]
    h = par[P_DT]
    E, Jl, Rt, G, FP = ws[0:3, 0:3], ws[0:3, 3:6], ws[0:3, 6:9], ws[3:6, 0:6], ws[6:16]
    so3.exp_and_left_jacobian_into(x[0] * h, x[1] * h, x[2] * h, E, Jl)
    so3.matmul3_into(E, R, Rt)
    R[:, :] = Rt
    # P <- F P F^T + Q, F = I but rows 0..2 = [E, Jl h, 0]
    for i in range(3):
        for j in range(3):
            G[i, j] = E[i, j]
            G[i, 3 + j] = Jl[i, j] * h
    FP[:, :] = P
    for i in range(3):
        for j in range(NX):
            s = 0.0
            for k in range(6):
                s += G[i, k] * P[k, j]
            FP[i, j] = s
    P[:, :] = FP
    for i in range(NX):
        for j in range(3):
            s = 0.0
            for k in range(6):
                s += FP[i, k] * G[j, k]
            P[i, j] = s
    q = 0.0 if has_u else scale * par[P_Q]
    for i in range(3):
        P[i, i] += q * h * h * h / 3.0
        P[i, 3 + i] += q * h * h / 2.0
        P[3 + i, i] += q * h * h / 2.0
        P[3 + i, 3 + i] += q * h
    for i in range(4):
        P[6 + i, 6 + i] += qb[i] * h
    for i in range(NX):
        for j in range(i):
            s = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = P[j, i] = s


@_jit
def _innovation_model(
    R: np.ndarray,
    b: np.ndarray,
    lm: np.ndarray,
    m: np.ndarray,
    a: np.ndarray,
    P: np.ndarray,
    par: np.ndarray,
    y: np.ndarray,
    J: np.ndarray,
    PH: np.ndarray,
    S: np.ndarray,
    ln: np.ndarray,
) -> None:
    """For all four legs at R: innovations ``y = lm - l(R) - b`` (4,), J (4, 3), ``P H^T`` (10, 4)
    and ``S = H P H^T + diag(var)`` (4, 4) (rows of unusable legs are garbage, never read); ``ln``
    (4,): scratch for the lengths ``l(R)``."""
    legs.jacobian_into(R, m, a, ln, J)
    for i in range(4):
        y[i] = lm[i] - ln[i] - b[i]
    for r in range(NX):
        for i in range(4):
            PH[r, i] = P[r, 0] * J[i, 0] + P[r, 1] * J[i, 1] + P[r, 2] * J[i, 2] + P[r, 6 + i]
    for i in range(4):
        for j in range(4):
            S[i, j] = J[i, 0] * PH[0, j] + J[i, 1] * PH[1, j] + J[i, 2] * PH[2, j] + PH[6 + i, j]
        S[i, i] += par[P_VAR + i]


@_jit
def _nis(S: np.ndarray, y: np.ndarray, idx: np.ndarray, n: int, ws: np.ndarray) -> float:
    """``y_I^T S_II^-1 y_I`` over the n legs ``idx[:n]`` (inf when S_II is not positive definite);
    ``ws``: scratch, 5 rows."""
    Ss, L, v, w = ws[0:4, 0:4], ws[0:4, 4:8], ws[4, 0:4], ws[4, 4:8]
    for p in range(n):
        v[p] = w[p] = y[idx[p]]
        for q in range(n):
            Ss[p, q] = S[idx[p], idx[q]]
    if not chol_into(Ss, n, L):
        return math.inf
    chol_solve(L, n, w)
    s = 0.0
    for p in range(n):
        s += v[p] * w[p]
    return s


@_jit
def loo_nis(S: np.ndarray, y: np.ndarray, k: int, A: np.ndarray) -> float:
    """NIS of the three legs other than k (``solve_sym3`` on the 3 x 3 block; ``A``: scratch (6,))."""
    r0, r1, r2 = (1, 2, 3) if k == 0 else ((0, 2, 3) if k == 1 else ((0, 1, 3) if k == 2 else (0, 1, 2)))
    A[0], A[1], A[2] = S[r0, r0], S[r0, r1], S[r0, r2]
    A[3], A[4], A[5] = S[r1, r1], S[r1, r2], S[r2, r2]
    ok, x0, x1, x2 = solve_sym3(A, y[r0], y[r1], y[r2], True)
    if not ok:
        return math.inf
    return y[r0] * x0 + y[r1] * x1 + y[r2] * x2


@_jit
def leave_one_out_into(S: np.ndarray, y: np.ndarray, A: np.ndarray, loo: np.ndarray) -> tuple[int, float, float]:
    """The four leave-one-out NIS of innovation ``y`` (4,) with covariance ``S`` (4, 4) into ``loo``
    (4,); returns ``(leg of the smallest, smallest, second smallest)``. ``A``: scratch (6,)."""
    best, second, kbest = math.inf, math.inf, -1
    for k in range(4):
        v = loo_nis(S, y, k, A)
        loo[k] = v
        if v < best:
            second, best, kbest = best, v, k
        elif v < second:
            second = v
    return kbest, best, second


@_jit
def isolates(best: float, second: float, par: np.ndarray) -> bool:
    """The onset test's decision: the most consistent three-leg subset is consistent and every
    other is inconsistent, and ``ISO_RATIO`` times less consistent (module docstring)."""
    return best <= par[P_T_ISO] and second > max(par[P_T_SEP], ISO_RATIO * best)


@_jit
def solution_covariance_into(J: np.ndarray, par: np.ndarray, leg: int, A: np.ndarray, C: np.ndarray) -> bool:
    """Covariance ``C = (sum_i J_i^T J_i / var_i)^-1`` (3, 3) [rad^2] of the least-squares rotation
    from the legs other than ``leg`` (-1: all four) at Jacobian J (4, 3); False (C inf) when
    singular. ``A``: scratch (6,), the packed normal matrix."""
    for i in range(6):
        A[i] = 0.0
    for i in range(4):
        if i != leg:
            w = 1.0 / par[P_VAR + i]
            A[0] += w * J[i, 0] * J[i, 0]
            A[1] += w * J[i, 0] * J[i, 1]
            A[2] += w * J[i, 0] * J[i, 2]
            A[3] += w * J[i, 1] * J[i, 1]
            A[4] += w * J[i, 1] * J[i, 2]
            A[5] += w * J[i, 2] * J[i, 2]
    return inverse_sym3_into(A, 1.0, C)


@_jit
def _pose_innovation(
    J: np.ndarray, y: np.ndarray, S: np.ndarray, par: np.ndarray, out: np.ndarray, ws: np.ndarray
) -> None:
    """The pose innovation ``d = G y``, ``G = C J^T V^-1`` (the four-leg least-squares rotation that
    the innovations ``y`` (4,) ask for; ``C = (J^T V^-1 J)^-1``), its covariance ``G S G^T`` at the
    prediction (``S`` (4, 4) the innovations' covariance: ``C + P_rot`` plus the compensated
    biases' share), the parity's variance ``a^T S a`` (``a = O_A``: 1 without bias states) and
    ``rho = max_k (g_k^T (G S G^T)^-1 g_k) (a^T S a) / a_k^2``, ``g_k`` the pose innovation and
    ``a_k`` the parity of a unit fault on leg k, into ``out`` (``O_DHAT``, ``O_DCOV``, ``O_ZVAR``,
    ``O_RHO``; rho inf when a leg has no parity). On healthy sensors ``d`` and the parity are
    independent (a least-squares estimate and its residual). ``ws``: scratch, 5 rows."""
    A, C, G = ws[0, 0:6], ws[1:4, 0:3], ws[1:4, 3:7]
    if not solution_covariance_into(J, par, -1, A, C):
        return
    for r in range(3):
        for k in range(4):
            G[r, k] = (C[r, 0] * J[k, 0] + C[r, 1] * J[k, 1] + C[r, 2] * J[k, 2]) / par[P_VAR + k]
    for r in range(3):
        out[O_DHAT + r] = G[r, 0] * y[0] + G[r, 1] * y[1] + G[r, 2] * y[2] + G[r, 3] * y[3]
        for c in range(3):
            v = 0.0
            for i in range(4):
                for j in range(4):
                    v += G[r, i] * S[i, j] * G[c, j]
            out[O_DCOV + 3 * r + c] = v
    var_z = 0.0
    for i in range(4):
        for j in range(4):
            var_z += out[O_A + i] * S[i, j] * out[O_A + j]
    out[O_ZVAR] = var_z
    B = ws[0, 6:10]
    A[0], A[1], A[2] = out[O_DCOV], out[O_DCOV + 1], out[O_DCOV + 2]
    A[3], A[4], A[5] = out[O_DCOV + 4], out[O_DCOV + 5], out[O_DCOV + 8]
    rho = 0.0
    for k in range(4):
        ok, x0, x1, x2 = solve_sym3(A, G[0, k], G[1, k], G[2, k], True)
        a = out[O_A + k]
        if not ok or not a != 0.0:
            rho = math.inf
            break
        B[k] = (G[0, k] * x0 + G[1, k] * x1 + G[2, k] * x2) * var_z / (a * a)
        rho = max(rho, B[k])
    out[O_RHO] = rho


@_jit
def usable(v: float) -> bool:
    """A length reading that can enter an update: finite and positive."""
    return v > 0.0 and v < math.inf


@_jit
def step_into(
    lm: np.ndarray,
    u: np.ndarray,
    has_u: bool,
    R: np.ndarray,
    x: np.ndarray,
    P: np.ndarray,
    exclude: np.ndarray,
    qb: np.ndarray,
    scale: float,
    par: np.ndarray,
    m: np.ndarray,
    a: np.ndarray,
    out: np.ndarray,
    ws: np.ndarray,
) -> int:
    """One filter sample in place on R (3, 3), x = (omega (3), b (4)) (7,) and P (10, 10).

    ``lm`` (4,) [m]: a channel that is not finite and positive is unusable this sample;
    ``exclude`` (4,): 1 = leg excluded by the caller; ``scale``: of the process noise. Fills ``out``
    (``OUT_LEN``; the pose innovation whenever four legs are in use) and
    returns the step code (``UPDATED``, ``ISOLATED``, ``JUMP``, ``UNEXPLAINED``, ``GROSS_OUTLIER``,
    ``PREDICTED``; module docstring). ``ws``: scratch (``W_ROWS``, ``NX``).
    """
    predict_into(R, x, P, u, has_u, qb, scale, par, ws[W_PRED:W_NIS])
    out[O_SCALE] = scale
    b = x[3:7]
    idx = np.empty(4, dtype=np.int64)
    n = 0
    for i in range(4):
        if usable(lm[i]) and exclude[i] == 0.0:
            idx[n] = i
            n += 1
    w = ws[W_STEP:W_PRED]
    y, r, nw, ln, J, PH, S = w[0, 0:4], w[0, 4:8], w[1, 0:4], w[1, 4:8], w[3:7, 0:3], w[7:17, 0:4], w[17:21, 0:4]
    _innovation_model(R, b, lm, m, a, P, par, y, J, PH, S, ln)
    all_usable = True
    for i in range(4):
        ok = usable(lm[i])
        all_usable = all_usable and ok
        out[O_INNOV + i] = y[i] if ok else math.nan
        out[O_NIS_LEG + i] = y[i] * y[i] / S[i, i] if ok else math.nan
        out[O_LOO + i] = math.nan
        out[O_A + i] = math.nan
    out[O_PARITY] = math.nan
    out[O_LEG] = -1.0
    code = UPDATED
    sigma = par[P_SIGMA]
    if all_usable:
        for i in range(4):
            r[i] = -y[i]
        z = parity_of(J, r, par[P_SW : P_SW + 4], nw) / sigma
        out[O_PARITY] = z
        for i in range(4):
            out[O_A + i] = nw[i] * par[P_SW + i] / sigma
    nis = _nis(S, y, idx, n, ws[W_NIS:W_UPD]) if n >= 3 else math.nan
    out[O_NIS] = nis
    for i in range(14):
        out[O_DHAT + i] = math.nan
    if all_usable and n == 4:
        _pose_innovation(J, y, S, par, out, ws[W_NIS:W_UPD])
    if n < 3:
        code = PREDICTED
    elif n == 4 and nis > par[P_T_ALARM4]:
        kbest, best, second = leave_one_out_into(S, y, w[2, 0:6], out[O_LOO : O_LOO + 4])
        if isolates(best, second, par):
            code = ISOLATED
            out[O_LEG] = kbest
        elif best > par[P_T_SEP]:
            code = JUMP  # every three legs disagree with the prediction: a pose jump, or garbage
        else:
            code = GROSS_OUTLIER if nis > GROSS * par[P_T_ALARM4] else UNEXPLAINED
            # no single leg explains it, but the most consistent three legs may agree with the
            # prediction: then update from them (a slow drift must not drag the pose meanwhile)
            if code == UNEXPLAINED and best > par[P_T_ISO]:
                kbest = -1
        if kbest >= 0 and (code == ISOLATED or code == UNEXPLAINED):
            n = 0
            for i in range(4):
                if i != kbest:
                    idx[n] = i
                    n += 1
    elif n == 3 and nis > par[P_T_ALARM3]:
        code = GROSS_OUTLIER if nis > GROSS * par[P_T_ALARM3] else UNEXPLAINED
    used = code != PREDICTED and code != JUMP and code != GROSS_OUTLIER
    out[O_IT] = _iterated_update(lm, R, x, P, idx, n, par, m, a, y, J, PH, S, ws[W_UPD:W_FILL]) if used else 0
    for i in range(4):
        out[O_USED + i] = 0.0
    if used:
        for p in range(n):
            out[O_USED + idx[p]] = 1.0
    fill_state_into(R, x, P, lm, m, a, out, ws[W_FILL, 0:4])
    return code


@_jit
def _iterated_update(
    lm: np.ndarray,
    R: np.ndarray,
    x: np.ndarray,
    P: np.ndarray,
    idx: np.ndarray,
    n: int,
    par: np.ndarray,
    m: np.ndarray,
    a: np.ndarray,
    y: np.ndarray,
    J: np.ndarray,
    PH: np.ndarray,
    S: np.ndarray,
    ws: np.ndarray,
) -> int:
    """Iterated EKF update on the legs ``idx[:n]`` (3 or 4), in place; returns the iterations.
    ``y``, ``J``, ``PH``, ``S``: the innovation model at the prediction (:func:`_innovation_model`,
    the first linearisation; overwritten by the next ones). ``ws``: scratch, 39 rows."""
    R0, Ri, e, e_new = ws[0:3, 0:3], ws[0:3, 3:6], ws[3], ws[4]
    K, bi, ln, v = ws[5:15, 0:4], ws[25, 0:4], ws[26, 0:4], ws[26, 4:8]
    Ss, L = ws[35:39, 0:4], ws[35:39, 4:8]
    for i in range(3):
        for j in range(3):
            R0[i, j] = Ri[i, j] = R[i, j]
    for i in range(NX):
        e[i] = 0.0
    max_it = int(par[P_MAXIT])
    it = 0
    while it < max_it:
        it += 1
        if it > 1:  # re-linearise at the current iterate
            for i in range(4):
                bi[i] = x[3 + i] + e[6 + i]
            _innovation_model(Ri, bi, lm, m, a, P, par, y, J, PH, S, ln)
        for p in range(n):
            i = idx[p]
            for q in range(n):
                Ss[p, q] = S[i, idx[q]]
            # residual of the linearisation at the current iterate: y_i + H_i e, with the row
            # H_i = (J_i, 0, 0, 0, unit vector of bias i)
            v[p] = y[i] + J[i, 0] * e[0] + J[i, 1] * e[1] + J[i, 2] * e[2] + e[6 + i]
        if not chol_into(Ss, n, L):
            return -it
        chol_solve(L, n, v)
        for r in range(NX):
            s = 0.0
            for p in range(n):
                s += PH[r, idx[p]] * v[p]
            e_new[r] = s
        step = math.sqrt((e_new[0] - e[0]) ** 2 + (e_new[1] - e[1]) ** 2 + (e_new[2] - e[2]) ** 2)
        for i in range(NX):
            e[i] = e_new[i]
        so3.exp_left_into(e[0], e[1], e[2], R0, Ri)
        if step * step < par[P_XTOL]:  # the next correction, O(step^2) [rad], is below xtol
            break
    # gain K = P H^T S^-1 at the last linearisation; P <- P - K (P H^T)^T, symmetrised
    for r in range(NX):
        for p in range(n):
            v[p] = PH[r, idx[p]]
        chol_solve(L, n, v)
        for p in range(n):
            K[r, p] = v[p]
    for r in range(NX):
        for c in range(r + 1):
            s = 0.0
            for p in range(n):
                s += K[r, p] * PH[c, idx[p]]
            P[r, c] -= s
            if c != r:
                P[c, r] = P[r, c]
    for i in range(3):
        for j in range(3):
            R[i, j] = Ri[i, j]
    for i in range(7):
        x[i] += e[3 + i]
    return it


@_jit
def fill_state_into(
    R: np.ndarray,
    x: np.ndarray,
    P: np.ndarray,
    lm: np.ndarray,
    m: np.ndarray,
    a: np.ndarray,
    out: np.ndarray,
    ln: np.ndarray,
) -> None:
    """Angles, omega, rotation covariance, biases and posterior residuals into ``out`` (``ln``
    (4,): scratch)."""
    tx, ty, tz = so3.angles_of(R)
    out[O_ANG], out[O_ANG + 1], out[O_ANG + 2] = tx, ty, tz
    for i in range(3):
        out[O_OMEGA + i] = x[i]
        for j in range(3):
            out[O_COV + 3 * i + j] = P[i, j]
    legs.lengths_into(R, m, a, ln)
    for i in range(4):
        out[O_BIAS + i] = x[3 + i]
        out[O_POST + i] = lm[i] - ln[i] - x[3 + i] if usable(lm[i]) else math.nan


def thresholds(false_alarm_rate: float, isolation_rate: float) -> dict[str, float]:
    """Chi-square thresholds of the tests: ``alarm4`` / ``alarm3`` (NIS over four / three legs at
    ``false_alarm_rate``), ``parity`` (one dof, same rate), ``iso3`` (a three-leg subset consistent
    at ``isolation_rate``) and ``leg`` (one leg consistent at ``isolation_rate``)."""
    a, b = 1.0 - false_alarm_rate, 1.0 - isolation_rate
    return {
        "alarm4": float(chi2_quantile(a, 4)),
        "alarm3": float(chi2_quantile(a, 3)),
        "parity": float(chi2_quantile(a, 1)),
        "iso3": float(chi2_quantile(b, 3)),
        "leg": float(chi2_quantile(b, 1)),
    }
