"""Least-squares forward kinematics of the Hydraulic Shoulder (four lengths, three angles).

Model: measured lengths ``l = l(R) + e`` with independent noise ``Var(e_i) = sigma^2 / w_i``
(``w`` the per-leg weights, relative inverse variances; default all 1). The estimate minimises
``sum_i w_i (l_i(R) - l_i)^2`` iterating on the rotation itself, ``R <- expm([d]x) R`` with ``d``
a small rotation in the base frame, so the iteration has the same conditioning everywhere (no
Euler-angle singularity). The Jacobian of ``l(expm([d]x) R)`` at ``d = 0`` is the velocity
Jacobian ``J`` (rows ``c_i x s_i``); the steps are Newton steps on the exact Hessian where it is
positive definite (quadratic convergence also on noisy data), else Levenberg-Marquardt steps on
``J^T W J`` (:func:`newton_into`). To first order the estimation error ``d`` has covariance
``(J^T W J)^-1 sigma^2`` [rad^2], in those rotation-vector coordinates (``R_true = expm([d]x) R_hat``).

With four legs and three angles the weighted residual ``W^1/2 (l - l(R_hat))`` always points
along the unit null vector ``n_w`` of ``(W^1/2 J)^T``: its signed size, the *parity*
``n_w^T W^1/2 (l - l(R_hat))`` [m], is the redundancy that exposes a bad sensor (see
:mod:`shoulder_opt.estimation.faults`).

The numba kernels here are the one implementation of the iteration: :func:`solve_into` for one
sample (the single call and, in a loop, the batch) and :func:`newton_into` for the estimator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from shoulder_opt import so3
from shoulder_opt._validation import as_finite_scalar, as_integer, as_vector, as_vector_or_batch, real_array
from shoulder_opt.errors import InputError, KinematicsError
from shoulder_opt.kinematics import closed_form, legs

__all__ = [
    "BatchLeastSquaresResult",
    "LeastSquaresResult",
    "check_sigma",
    "check_solver",
    "check_weights",
    "forward_kinematics_lsq",
]

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")

#: layout of the output row of :func:`solve_into`
_ANG, _ROT, _RES, _RMAX, _COST, _PAR, _IT, _CONV, _COV, _ACOV = 0, 3, 12, 16, 17, 18, 19, 20, 21, 30
LSQ_LEN = 39


@dataclass(frozen=True)
class LeastSquaresResult:
    """Least-squares forward kinematics for one set of four lengths (read-only arrays).

    Attributes:
        angles: ZYX estimate ``(theta_x, theta_y, theta_z)``. Shape (3,) [rad].
        rotation: its rotation matrix. Shape (3, 3).
        residual: ``max_i |l_i(angles) - l_i|`` [m].
        residuals: ``l_i(angles) - l_i``. Shape (4,) [m].
        cost: ``sum_i w_i (l_i(angles) - l_i)^2`` [m^2].
        parity: ``n_w^T W^1/2 (l - l(angles))``, the one redundant residual direction [m]
            (0 when fewer than four legs carry weight).
        iterations: iterations used.
        converged: the last step was shorter than ``xtol``. False means "best fit found so far"
            (e.g. lengths far from any pose); check ``residual``.
        covariance: ``(J^T W J)^-1 sigma^2`` in rotation-vector coordinates, shape (3, 3)
            [rad^2] (inf where ``J^T W J`` is singular); None when no ``sigma`` was given.
        angle_covariance: the same mapped to the ZYX angles, ``E^-1 C E^-T`` (``omega = E
            angle_rates``). Shape (3, 3) [rad^2] or None.
    """

    angles: np.ndarray
    rotation: np.ndarray
    residual: float
    residuals: np.ndarray
    cost: float
    parity: float
    iterations: int
    converged: bool
    covariance: np.ndarray | None = None
    angle_covariance: np.ndarray | None = None


@dataclass(frozen=True)
class BatchLeastSquaresResult:
    """Least-squares forward kinematics over N samples: the fields of :class:`LeastSquaresResult`
    with a leading axis N (angles (N, 3) [rad], rotation (N, 3, 3), residual (N,) [m], residuals
    (N, 4) [m], cost (N,) [m^2], parity (N,) [m], iterations (N,) int, converged (N,) bool,
    covariance and angle_covariance (N, 3, 3) [rad^2] or None)."""

    angles: np.ndarray
    rotation: np.ndarray
    residual: np.ndarray
    residuals: np.ndarray
    cost: np.ndarray
    parity: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    covariance: np.ndarray | None = None
    angle_covariance: np.ndarray | None = None


# ------------------------------------------------------------------------------------ kernels
@_jit
def evaluate_into(
    R: np.ndarray,
    lm: np.ndarray,
    w: np.ndarray,
    m: np.ndarray,
    a: np.ndarray,
    r: np.ndarray,
    J: np.ndarray,
    A: np.ndarray,
    g: np.ndarray,
    S: np.ndarray,
    lengths: np.ndarray,
    units: np.ndarray,
    points: np.ndarray,
) -> float:
    """Residuals, Jacobian and the normal equations of the cost at R (3, 3).

    Fills ``r = l(R) - lm`` (4,) [m], ``J`` (4, 3) [m/rad], ``A = J^T W J`` and ``S = sum_i w_i r_i
    H_i`` as 6 entries ``(00, 01, 02, 11, 12, 22)``, ``g = J^T W r`` (3,); returns the cost
    ``sum w r^2`` [m^2]. ``H_i`` is the Hessian of ``l_i(expm([d]x) R)`` at ``d = 0``: with
    ``c_i = R m_i``, ``H_i = ((a_i . c_i) I - sym(a_i c_i^T) - j_i j_i^T) / l_i`` (from ``l_i^2(d) =
    l_i^2 + 2 d . (a_i x c_i) + d^T ((a_i . c_i) I - sym(a_i c_i^T)) d + O(d^3)``), so ``A + S`` is
    half the exact Hessian of the cost in rotation-vector coordinates. Scratch: ``lengths`` (4,),
    ``units`` and ``points`` (4, 3).
    """
    legs.leg_state_into(R, m, a, lengths, units, points, J)
    cost = 0.0
    for k in range(6):
        A[k] = 0.0
        S[k] = 0.0
    g[0] = g[1] = g[2] = 0.0
    for i in range(4):
        ln = lengths[i]
        ri = ln - lm[i]
        r[i] = ri
        wi = w[i]
        j0, j1, j2 = J[i, 0], J[i, 1], J[i, 2]
        cx, cy, cz = points[i, 0], points[i, 1], points[i, 2]
        ax, ay, az = a[i, 0], a[i, 1], a[i, 2]
        wj0, wj1, wj2 = wi * j0, wi * j1, wi * j2
        f = wi * ri / ln
        ac = ax * cx + ay * cy + az * cz
        cost += wi * ri * ri
        A[0] += wj0 * j0
        A[1] += wj0 * j1
        A[2] += wj0 * j2
        A[3] += wj1 * j1
        A[4] += wj1 * j2
        A[5] += wj2 * j2
        g[0] += wj0 * ri
        g[1] += wj1 * ri
        g[2] += wj2 * ri
        S[0] += f * (ac - ax * cx - j0 * j0)
        S[3] += f * (ac - ay * cy - j1 * j1)
        S[5] += f * (ac - az * cz - j2 * j2)
        S[1] -= f * (0.5 * (ax * cy + cx * ay) + j0 * j1)
        S[2] -= f * (0.5 * (ax * cz + cx * az) + j0 * j2)
        S[4] -= f * (0.5 * (ay * cz + cy * az) + j1 * j2)
    return cost


@_jit
def add_prior(R: np.ndarray, Q: np.ndarray, mu: float, cost: float, A: np.ndarray, g: np.ndarray) -> float:
    """``cost + mu |log(R Q^T)|^2`` (a pose prior of information ``mu`` [m^2/rad^2] about Q), with
    its Gauss-Newton terms added to A and g in place."""
    M = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            M[i, j] = R[i, 0] * Q[j, 0] + R[i, 1] * Q[j, 1] + R[i, 2] * Q[j, 2]
    e0, e1, e2 = so3.log_of(M)
    A[0], A[3], A[5] = A[0] + mu, A[3] + mu, A[5] + mu
    g[0], g[1], g[2] = g[0] + mu * e0, g[1] + mu * e1, g[2] + mu * e2
    return cost + mu * (e0 * e0 + e1 * e1 + e2 * e2)


@_jit
def solve_sym3(A: np.ndarray, b0: float, b1: float, b2: float, positive: bool) -> tuple[bool, float, float, float]:
    """``(ok, x)`` with ``A x = b`` for symmetric A (6 entries) by the adjugate; ok False when
    ``|det A| <= 1e-14 trace(A)^3`` (numerically singular) or, with ``positive``, when
    ``det A <= 1e-14 trace(A)^3``."""
    a00, a01, a02, a11, a12, a22 = A[0], A[1], A[2], A[3], A[4], A[5]
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if not ((det if positive else abs(det)) > 1e-14 * (a00 + a11 + a22) ** 3):
        return False, 0.0, 0.0, 0.0
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    inv = 1.0 / det
    return (
        True,
        (c00 * b0 + c01 * b1 + c02 * b2) * inv,
        (c01 * b0 + c11 * b1 + c12 * b2) * inv,
        (c02 * b0 + c12 * b1 + c22 * b2) * inv,
    )


@_jit
def inverse_sym3_into(A: np.ndarray, scale: float, out: np.ndarray) -> bool:
    """``out = scale A^-1`` (3, 3) for symmetric positive definite A (6 entries); inf (and False)
    when ``det A <= 1e-14 trace(A)^3``."""
    for j in range(3):
        ok, x0, x1, x2 = solve_sym3(A, 1.0 if j == 0 else 0.0, 1.0 if j == 1 else 0.0, 1.0 if j == 2 else 0.0, True)
        if not ok:
            out[:, :] = math.inf
            return False
        out[0, j], out[1, j], out[2, j] = scale * x0, scale * x1, scale * x2
    return True


@_jit
def newton_into(
    R: np.ndarray,
    lm: np.ndarray,
    w: np.ndarray,
    m: np.ndarray,
    a: np.ndarray,
    xtol: float,
    max_iter: int,
    Q: np.ndarray,
    mu: float,
    predict_stop: bool,
    r: np.ndarray,
    J: np.ndarray,
    A: np.ndarray,
) -> tuple[int, bool, float]:
    """Damped Newton on ``sum_i w_i (l_i(R) - lm_i)^2 (+ mu |log(R Q^T)|^2 when mu > 0)``,
    iterating ``R <- expm([d]x) R`` in place from the start R (3, 3).

    Each step solves ``(A + S + lam diag(A)) d = -g`` where that is positive definite
    (Sylvester), else the Levenberg-Marquardt system ``(A + lam diag(A)) d = -g``. A step is
    accepted when it does not raise the cost beyond round-off (then ``lam <- lam / 10``, 0 below
    1e-7), else ``lam <- max(10 lam, 1e-6)``; stop (converged) when an accepted step is shorter
    than ``xtol`` [rad]; an undamped step shorter than ``xtol`` is taken without evaluating its
    cost. ``predict_stop``: in the quadratic phase (two undamped Newton steps, the second below
    a tenth of the first) the next step is predicted as ``K |d|^2`` with ``K = |d| / |d_prev|^2``;
    when that is below ``1e-4 xtol`` the step is taken and the iteration stops (converged).
    ``lam > 1e12``: no descent possible, converged when the last step was below ``1e3 xtol``.

    Returns ``(iterations, converged, cost)``; r (4,) [m], J (4, 3) and A (6,) (with the prior)
    are those of the final R.
    """
    lengths, units, points = np.empty(4), np.empty((4, 3)), np.empty((4, 3))
    g, S = np.empty(3), np.empty(6)
    Rt, rt, Jt = np.empty((3, 3)), np.empty(4), np.empty((4, 3))
    At, gt, St = np.empty(6), np.empty(3), np.empty(6)
    Ad = np.empty(6)
    cost = evaluate_into(R, lm, w, m, a, r, J, A, g, S, lengths, units, points)
    if mu > 0.0:
        cost = add_prior(R, Q, mu, cost, A, g)
    lam = 0.0
    it = 0
    converged = False
    wsum = w[0] + w[1] + w[2] + w[3]
    prev = 0.0  # length of the last accepted step when it was an undamped Newton step, else 0
    skipped = False
    while it < max_iter:
        it += 1
        for k in range(6):
            Ad[k] = A[k]
        if lam > 0.0:
            Ad[0], Ad[3], Ad[5] = A[0] * (1.0 + lam), A[3] * (1.0 + lam), A[5] * (1.0 + lam)
        h00, h01, h11 = Ad[0] + S[0], Ad[1] + S[1], Ad[3] + S[3]
        newton = False
        have = False
        d0 = d1 = d2 = 0.0
        if h00 > 0.0 and h00 * h11 - h01 * h01 > 0.0:
            for k in range(6):
                At[k] = Ad[k] + S[k]
            have, d0, d1, d2 = solve_sym3(At, -g[0], -g[1], -g[2], True)
            newton = have and lam == 0.0
        if not have:
            have, d0, d1, d2 = solve_sym3(Ad, -g[0], -g[1], -g[2], False)
            if not have:  # singular normal matrix: fall back to damping
                lam = max(lam * 10.0, 1e-6)
                if lam > 1e12:
                    break
                continue
        step = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        so3.exp_left_into(d0, d1, d2, R, Rt)
        if lam == 0.0 and (
            step < xtol
            or (predict_stop and newton and 0.0 < step < 0.1 * prev and step * step * step < 1e-4 * xtol * prev * prev)
        ):
            R[:, :] = Rt
            converged = skipped = True
            break
        cost_t = evaluate_into(Rt, lm, w, m, a, rt, Jt, At, gt, St, lengths, units, points)
        if mu > 0.0:
            cost_t = add_prior(Rt, Q, mu, cost_t, At, gt)
        if cost_t <= cost * (1.0 + 1e-8) + 1e-15 * math.sqrt(cost * wsum) + 1e-30:  # round-off slack
            R[:, :] = Rt
            r[:] = rt
            J[:, :] = Jt
            A[:] = At
            g[:] = gt
            S[:] = St
            cost = cost_t
            prev = step if newton else 0.0
            lam = 0.0 if lam < 1e-7 else lam * 0.1
            if step < xtol:
                converged = True
                break
        else:
            lam = max(lam * 10.0, 1e-6)
            if lam > 1e12:  # no descent possible: at a (numerical) minimum
                converged = step < 1e3 * xtol
                break
    if skipped:  # the last step was not evaluated: r, J and A of the returned R
        cost = evaluate_into(R, lm, w, m, a, r, J, A, g, S, lengths, units, points)
        if mu > 0.0:
            cost = add_prior(R, Q, mu, cost, A, g)
    return it, converged, cost


@_jit
def start_into(lm: np.ndarray, k: np.ndarray, limit: float, R: np.ndarray) -> None:
    """The default start R (3, 3): the best closed-form branch (inside the workspace, above the
    base plane, lowest residual; clipped cosines allowed), else the home pose."""
    B = np.empty((4, 8))
    order = np.empty(4, dtype=np.int64)
    n, c1, c2, s2 = closed_form.branches_into(lm[0], lm[1], lm[2], lm[3], k, math.inf, limit, B, order)
    if n > 0:
        closed_form.branch_rotation_into(B, order[0], c1, c2, s2, R)
    else:
        for i in range(3):
            for j in range(3):
                R[i, j] = 1.0 if i == j else 0.0


@_jit
def parity_of(J: np.ndarray, r: np.ndarray, sw: np.ndarray, nw: np.ndarray) -> float:
    """Parity ``n_w^T W^1/2 (l - l(R))`` [m] from J (4, 3), r = l(R) - l (4,) and the square roots of
    the weights ``sw`` (4,); fills the whitened unit null vector ``n_w ~ W^-1/2 n`` of
    ``(W^1/2 J)^T`` (4,). 0 (and ``n_w`` NaN) when a weight is zero or J has rank below 3."""
    DM = np.empty(4)
    if legs.minors_null_into(J, DM, nw) == 0.0 or not (sw[0] > 0.0 and sw[1] > 0.0 and sw[2] > 0.0 and sw[3] > 0.0):
        nw[:] = math.nan
        return 0.0
    nn = 0.0
    for i in range(4):
        nw[i] /= sw[i]
        nn += nw[i] * nw[i]
    nn = math.sqrt(nn)
    p = 0.0
    for i in range(4):
        nw[i] /= nn
        p -= nw[i] * sw[i] * r[i]
    return p


@_jit
def solve_into(
    lm: np.ndarray,
    w: np.ndarray,
    m: np.ndarray,
    a: np.ndarray,
    k: np.ndarray,
    limit: float,
    guess: np.ndarray,
    has_guess: bool,
    xtol: float,
    max_iter: int,
    sigma2: float,
    out: np.ndarray,
) -> bool:
    """One least-squares forward kinematics (the module docstring): start at ``guess`` (ZYX, (3,)
    [rad]) or :func:`start_into`, :func:`newton_into` with ``predict_stop``, then fill ``out``
    (``LSQ_LEN``): angles, rotation, residuals, max residual, cost, parity, iterations,
    converged, covariance ``sigma2 (J^T W J)^-1`` and angle covariance. False (nothing computed)
    unless the lengths are finite and positive."""
    if not (lm[0] > 0.0 and lm[1] > 0.0 and lm[2] > 0.0 and lm[3] > 0.0 and lm[0] + lm[1] + lm[2] + lm[3] < math.inf):
        return False
    R = np.empty((3, 3))
    if has_guess:
        so3.rotation_into(guess[0], guess[1], guess[2], R)
    else:
        start_into(lm, k, limit, R)
    r, J, A = np.empty(4), np.empty((4, 3)), np.empty(6)
    it, conv, cost = newton_into(R, lm, w, m, a, xtol, max_iter, R.copy(), 0.0, True, r, J, A)
    tx, ty, tz = so3.angles_of(R)
    out[_ANG], out[_ANG + 1], out[_ANG + 2] = tx, ty, tz
    for i in range(3):
        for j in range(3):
            out[_ROT + 3 * i + j] = R[i, j]
    rmax = 0.0
    for i in range(4):
        out[_RES + i] = r[i]
        rmax = max(rmax, abs(r[i]))
    out[_RMAX], out[_COST], out[_IT], out[_CONV] = rmax, cost, it, 1.0 if conv else 0.0
    sw, nw = np.sqrt(w), np.empty(4)
    out[_PAR] = parity_of(J, r, sw, nw)
    C = np.empty((3, 3))
    if inverse_sym3_into(A, sigma2, C):
        E = np.empty((3, 3))
        so3.euler_rate_inverse_into(ty, tz, E)
        EC = E @ C
        AC = EC @ E.T
    else:
        AC = C
    for i in range(3):
        for j in range(3):
            out[_COV + 3 * i + j] = C[i, j]
            out[_ACOV + 3 * i + j] = AC[i, j]
    return True


@_jit
def solve_batch_into(
    L: np.ndarray,
    w: np.ndarray,
    m: np.ndarray,
    a: np.ndarray,
    k: np.ndarray,
    limit: float,
    guesses: np.ndarray,
    has_guess: bool,
    xtol: float,
    max_iter: int,
    sigma2: float,
    out: np.ndarray,
) -> None:
    """:func:`solve_into` per row of validated lengths L (N, 4) into ``out`` (N, ``LSQ_LEN``);
    ``guesses`` (N, 3) or (1, 3) (shared)."""
    shared = guesses.shape[0] == 1
    for n in range(L.shape[0]):
        solve_into(L[n], w, m, a, k, limit, guesses[0 if shared else n], has_guess, xtol, max_iter, sigma2, out[n])


# ------------------------------------------------------------------------------- validation
def check_weights(weights: object) -> np.ndarray:
    """Per-leg weights: shape (4,), finite, >= 0, at least three positive (default all 1)."""
    if weights is None:
        return np.ones(4)
    w = as_vector(weights, 4, "weights", "1 (relative inverse variances)")
    if np.any(w < 0.0) or np.count_nonzero(w > 0.0) < 3:
        raise InputError(
            "weights must be >= 0 with at least three positive legs (three angles need three lengths), "
            f"got {w.tolist()}"
        )
    return w


def check_sigma(sigma: object, name: str = "sigma") -> float | None:
    """A positive finite length noise level [m], or None."""
    if sigma is None:
        return None
    s = as_finite_scalar(sigma, name, "m")
    if not 0.0 < s <= 1.0:  # above 1 m (twice the stroke) no length measurement means anything
        raise InputError(f"{name} must be a positive length noise level of at most 1 m [m], got {s}")
    return s


def check_solver(xtol: object, max_iter: object) -> tuple[float, int]:
    """``(xtol > 0 [rad], max_iter >= 1)``."""
    xt = as_finite_scalar(xtol, "xtol", "rad")
    if xt <= 0.0:
        raise InputError(f"xtol must be a positive step tolerance [rad], got {xt}")
    return xt, as_integer(max_iter, "max_iter", 1)


def _check_lengths(lengths: object) -> tuple[np.ndarray, bool]:
    l, single = as_vector_or_batch(lengths, 4, "lengths", "m", error=KinematicsError)
    if np.any(l <= 0.0):
        bad = np.argwhere(l <= 0.0)[0]
        raise KinematicsError(
            f"lengths must be positive [m], got {l[tuple(bad)]} at index {tuple(int(i) for i in bad)}"
        )
    return l, single


_UNIT = np.ones(4)
_UNIT.flags.writeable = False
_NO_GUESS = np.zeros((1, 3))


# ------------------------------------------------------------------------------- public API
def _kernel_args(
    robot: closed_form.ShoulderModel,
    w: np.ndarray,
    g: np.ndarray,
    guessed: bool,
    xtol: float,
    max_iter: int,
    s: float | None,
) -> tuple:
    """The arguments of :func:`solve_into` / :func:`solve_batch_into` between ``l`` and ``out``."""
    k, lim = closed_form.model_constants(robot)
    var = 1.0 if s is None else s * s
    return w, robot.moving_points, robot.base_points, k, lim, g, guessed, xtol, max_iter, var


def forward_kinematics_lsq(
    robot: closed_form.ShoulderModel,
    lengths: object,
    guess: object = None,
    weights: object = None,
    sigma: object = None,
    xtol: float = 1e-12,
    max_iter: int = 50,
) -> LeastSquaresResult | BatchLeastSquaresResult:
    """Least-squares pose from four leg lengths (see the module docstring for the model).

    Args:
        robot: :class:`~shoulder_opt.kinematics.robot.HydraulicShoulder`.
        lengths: measured ``l``. Shape (4,) [m]; shape (N, 4): N samples, each by the same
            iteration, and a :class:`BatchLeastSquaresResult`.
        guess: ZYX start ``(theta_x, theta_y, theta_z)``, shape (3,) [rad] (or (3,) / (N, 3) for
            a batch). Default: the best closed-form branch when one exists, else the home pose.
        weights: per-leg weights ``w_i`` (relative inverse variances), shape (4,), >= 0 with at
            least three positive. Default all 1.
        sigma: length noise level [m] (leg i has std ``sigma / sqrt(w_i)``); when given the
            result carries the covariance.
        xtol: stop when the rotation step is shorter than this [rad].
        max_iter: iteration limit.
    Returns:
        :class:`LeastSquaresResult` (or :class:`BatchLeastSquaresResult` for (N, 4) input).
    Raises:
        KinematicsError: non-finite or non-positive lengths, wrong lengths shape.
        InputError: bad guess, weights, sigma, xtol or max_iter.
    """
    l = real_array(lengths, "lengths", "(4,) or (N, 4)", "m", KinematicsError)
    w = _UNIT if weights is None else check_weights(weights)
    s = check_sigma(sigma)
    xtol, max_iter = check_solver(xtol, max_iter)
    if l.shape != (4,):
        l, _ = _check_lengths(lengths)  # raises for a bad shape
        return _batch(robot, l, guess, w, s, xtol, max_iter)
    g = _NO_GUESS[0] if guess is None else as_vector(guess, 3, "guess", "rad")
    out = np.empty(LSQ_LEN)
    if not solve_into(l, *_kernel_args(robot, w, g, guess is not None, xtol, max_iter, s), out):
        _check_lengths(l)  # raises with the message
    out.flags.writeable = False
    v = out.tolist()
    return LeastSquaresResult(
        angles=out[_ANG : _ANG + 3],
        rotation=out[_ROT : _ROT + 9].reshape(3, 3),
        residual=v[_RMAX],
        residuals=out[_RES : _RES + 4],
        cost=v[_COST],
        parity=v[_PAR],
        iterations=int(v[_IT]),
        converged=v[_CONV] == 1.0,
        covariance=None if s is None else out[_COV : _COV + 9].reshape(3, 3),
        angle_covariance=None if s is None else out[_ACOV : _ACOV + 9].reshape(3, 3),
    )


def _batch(
    robot: closed_form.ShoulderModel,
    l: np.ndarray,
    guess: object,
    w: np.ndarray,
    s: float | None,
    xtol: float,
    max_iter: int,
) -> BatchLeastSquaresResult:
    """The (N, 4) case of :func:`forward_kinematics_lsq`, weights, sigma and solver options checked."""
    l = np.ascontiguousarray(l)
    N = len(l)
    if guess is None:
        g = _NO_GUESS
    else:
        g, single = as_vector_or_batch(guess, 3, "guess", "rad")
        if not single and len(g) != N:
            raise InputError(f"guess must have shape (3,) or ({N}, 3) [rad] to match lengths, got {g.shape}")
        g = np.ascontiguousarray(g)
    out = np.empty((N, LSQ_LEN))
    solve_batch_into(l, *_kernel_args(robot, w, g, guess is not None, xtol, max_iter, s), out)
    return BatchLeastSquaresResult(
        angles=out[:, _ANG : _ANG + 3].copy(),
        rotation=out[:, _ROT : _ROT + 9].reshape(N, 3, 3),
        residual=out[:, _RMAX].copy(),
        residuals=out[:, _RES : _RES + 4].copy(),
        cost=out[:, _COST].copy(),
        parity=out[:, _PAR].copy(),
        iterations=out[:, _IT].astype(np.int64),
        converged=out[:, _CONV] == 1.0,
        covariance=None if s is None else out[:, _COV : _COV + 9].reshape(N, 3, 3),
        angle_covariance=None if s is None else out[:, _ACOV : _ACOV + 9].reshape(N, 3, 3),
    )
