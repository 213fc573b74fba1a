"""Least-squares forward kinematics of the Hydraulic Shoulder (four lengths, three angles).

Model: measured lengths ``l = l(R) + e`` with independent noise ``Var(e_i) = sigma^2 / w_i``
(``w`` the per-leg weights, relative inverse variances; default all 1). The estimate minimises
``sum_i w_i (l_i(R) - l_i)^2`` by Levenberg-Marquardt iterating on the rotation itself,
``R <- expm([d]x) R`` with ``d`` a small rotation in the base frame, so the iteration has the
same conditioning everywhere (no Euler-angle singularity). The Jacobian of ``l(expm([d]x) R)``
at ``d = 0`` is the velocity Jacobian ``J`` (rows ``c_i x s_i``); the single-sample solver
adds the residual-weighted second derivatives of the lengths (exact Newton steps, quadratic
convergence also on noisy data, see :func:`shoulder_opt.estimation._kernels.evaluate_newton`),
the batch solver takes Gauss-Newton steps. To first order the estimation error ``d`` has covariance ``(J^T W J)^-1 sigma^2``
[rad^2], in those rotation-vector coordinates (``R_true = expm([d]x) R_hat``).

With four legs and three angles the weighted residual ``W^1/2 (l - l(R_hat))`` always points
along the unit null vector ``n_w`` of ``(W^1/2 J)^T``: its signed size, the *parity*
``n_w^T W^1/2 (l - l(R_hat))`` [m], is the redundancy that exposes a bad sensor (see
:mod:`shoulder_opt.estimation.faults`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from shoulder_opt._validation import as_finite_scalar, as_vector, as_vector_or_batch
from shoulder_opt.errors import InputError, KinematicsError
from shoulder_opt.estimation import _fast
from shoulder_opt.estimation import _vectorised as _vec
from shoulder_opt import so3

__all__ = ["LeastSquaresResult", "BatchLeastSquaresResult", "forward_kinematics_lsq", "forward_kinematics_lsq_batch"]


@dataclass(frozen=True, eq=False)
class LeastSquaresResult:
    """Least-squares forward kinematics for one set of four lengths.

    ``angles``, ``iterations`` and ``converged`` are set by the solver; the other attributes are
    computed from the final rotation on first access (and cached): a controller that only
    reads the angles pays for nothing else.

    Attributes:
        angles: ZYX estimate ``(theta_x, theta_y, theta_z)``. Shape (3,) [rad].
        rotation: its rotation matrix. Shape (3, 3).
        residual: ``max_i |l_i(angles) - l_i|``. [m]
        residuals: ``l_i(angles) - l_i``. Shape (4,) [m].
        cost: ``sum_i w_i (l_i(angles) - l_i)^2`` [m^2].
        parity: ``n_w^T W^1/2 (l - l(angles))``, the one redundant residual direction [m]
            (0 when fewer than four legs carry weight).
        iterations: Levenberg-Marquardt iterations used.
        converged: the last step was shorter than ``xtol``. False means "best fit found so far"
            (e.g. lengths far from any pose); check ``residual``.
        covariance: ``(J^T W J)^-1 sigma^2`` in rotation-vector coordinates, shape (3, 3)
            [rad^2]; None when no ``sigma`` was given.
        angle_covariance: the same mapped to the ZYX angles, ``E^-1 C E^-T`` (``omega = E
            angle_rates``). Shape (3, 3) [rad^2] or None.
    """

    angles: np.ndarray
    iterations: int
    converged: bool
    _R: tuple = field(repr=False)  # final rotation, row-major 9-tuple
    _lengths: tuple = field(repr=False)  # measured lengths [m]
    _weights: tuple = field(repr=False)
    _sigma: float | None = field(default=None, repr=False)
    _model: _fast.Model | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if len(self._R) != 9 or len(self._lengths) != 4 or len(self._weights) != 4 or self._model is None:
            raise InputError("LeastSquaresResult needs a 9-tuple rotation, 4 lengths, 4 weights and the model")

    @cached_property
    def _eval(self):
        """``(cost, r, J rows, A)`` at the final rotation (:func:`_fast.evaluate`)."""
        return _fast.evaluate(self._model, self._R, self._lengths, self._weights)[:4]

    @cached_property
    def rotation(self) -> np.ndarray:
        return np.array(self._R).reshape(3, 3)

    @cached_property
    def residuals(self) -> np.ndarray:
        return np.array(self._eval[1])

    @cached_property
    def residual(self) -> float:
        r = self._eval[1]
        return max(abs(r[0]), abs(r[1]), abs(r[2]), abs(r[3]))

    @cached_property
    def cost(self) -> float:
        return float(self._eval[0])

    @cached_property
    def parity(self) -> float:
        w = self._weights
        if not all(x > 0.0 for x in w):
            return 0.0
        _, r, Js, _ = self._eval
        sw = [math.sqrt(x) for x in w]
        nw, _ = _fast.minors_null(Js, sw)
        return float(-sum(a * b * c for a, b, c in zip(nw, sw, r)))

    @cached_property
    def covariance(self) -> np.ndarray | None:
        if self._sigma is None:
            return None
        inv = _fast.inverse_sym3(self._eval[3])
        return np.full((3, 3), np.inf) if inv is None else np.array(inv) * self._sigma**2

    @cached_property
    def angle_covariance(self) -> np.ndarray | None:
        cov = self.covariance
        if cov is None:
            return None
        if not np.isfinite(cov).all():
            return np.full((3, 3), np.inf)
        Einv = np.linalg.inv(so3.euler_rate_matrix(self.angles))
        return Einv @ cov @ Einv.T


@dataclass(frozen=True)
class BatchLeastSquaresResult:
    """Least-squares forward kinematics over N samples (leading axis N).

    Attributes:
        angles: Shape (N, 3) [rad].  residual: Shape (N,) [m] (max abs).
        residuals: ``l(angles) - l``, shape (N, 4) [m].  cost: Shape (N,) [m^2].
        parity: Shape (N,) [m].  iterations: Shape (N,) int.  converged: Shape (N,) bool.
        covariance: Shape (N, 3, 3) [rad^2] (rotation-vector coordinates) or None.
    """

    angles: np.ndarray
    residual: np.ndarray
    residuals: np.ndarray
    cost: np.ndarray
    parity: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    covariance: np.ndarray | None = None


# ----------------------------------------------------------------- validation
def check_weights(weights) -> np.ndarray:
    """Per-leg weights: shape (4,), finite, >= 0, at least three positive."""
    if weights is None:
        return np.ones(4)
    w = as_vector(weights, 4, "weights", "1 (relative inverse variances)")
    if np.any(w < 0.0) or np.count_nonzero(w > 0.0) < 3:
        raise InputError(f"weights must be >= 0 with at least three positive legs (three angles need three lengths), got {w.tolist()}")
    return w


def check_sigma(sigma, name: str = "sigma") -> float | None:
    if sigma is None:
        return None
    s = as_finite_scalar(sigma, name, "m")
    if s <= 0.0:
        raise InputError(f"{name} must be a positive length noise level [m], got {s}")
    return s


def check_solver(xtol, max_iter) -> tuple[float, int]:
    xtol = as_finite_scalar(xtol, "xtol", "rad")
    if xtol <= 0.0:
        raise InputError(f"xtol must be a positive step tolerance [rad], got {xtol}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise InputError(f"max_iter must be a positive integer, got {max_iter!r}")
    return xtol, int(max_iter)


def _check_lengths(lengths) -> tuple[np.ndarray, bool]:
    l, single = as_vector_or_batch(lengths, 4, "lengths", "m", error=KinematicsError)
    if np.any(l <= 0.0):
        bad = np.argwhere(l <= 0.0)[0]
        raise KinematicsError(f"lengths must be positive [m], got {l[tuple(bad)]} at index {tuple(int(i) for i in bad)}")
    return l, single


_UNIT = (1.0, 1.0, 1.0, 1.0)
_F64 = np.dtype(np.float64)


def _fast_lengths(lengths):
    """Four finite positive floats from a float64 ndarray of shape (4,) or a tuple / list of
    four Python floats, else None (the caller then validates fully)."""
    t = type(lengths)
    if t is np.ndarray:
        if lengths.shape != (4,) or lengths.dtype != _F64:
            return None
        l1, l2, l3, l4 = lengths.tolist()
    elif t is tuple or t is list:
        if len(lengths) != 4:
            return None
        l1, l2, l3, l4 = lengths
        if not (type(l1) is float and type(l2) is float and type(l3) is float and type(l4) is float):
            return None
    else:
        return None
    # positive (so no -inf) and a finite sum (so no inf; NaN fails the comparisons)
    if l1 > 0.0 and l2 > 0.0 and l3 > 0.0 and l4 > 0.0 and l1 + l2 + l3 + l4 < math.inf:
        return (l1, l2, l3, l4)
    return None


def _default_start(model: _fast.Model, lm) -> tuple:
    """Best closed-form branch (inside the workspace first, then by residual), else home."""
    cands = _fast.closed_form_candidates(model, lm)
    if not cands:
        return (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    best = cands[0][0]  # lowest residual: ranked first when inside the cube and above the base
    if len(cands) == 1 or (best[8] > 0.0 and _fast.clearly_inside(model, best)):
        return best
    return rank_candidates(model, cands)[0][0]


def rank_candidates(model: _fast.Model, cands):
    """Workspace preference: inside the cube first, then the upper half-space (``p_z > 0``, not
    the mirror image in the base plane), then by residual."""
    return sorted(cands, key=lambda c: (not _fast.in_workspace(model, c[0]), c[0][8] <= 0.0, c[1]))


def _model(robot) -> _fast.Model:
    model = getattr(robot, "_estimation_model", None)
    if model is None:
        model = _fast.Model(robot)
        robot._estimation_model = model  # geometry is frozen: the cache never goes stale
    return model


def _default_start_batch(robot, l: np.ndarray) -> np.ndarray:
    """Per-sample :func:`rank_candidates` choice over the closed-form branches, else home. (N, 3)."""
    fk = robot.forward_kinematics_batch(l, tol=1e3, on_failure="mask")
    cand, res = fk.candidates, fk.candidate_residuals
    finite = np.isfinite(res)
    c = np.where(finite[..., None], cand, 0.0)
    inside = np.all(np.abs(c) <= robot.geometry.workspace_limit + 1e-12, axis=-1)
    upper = np.cos(c[..., 0]) * np.cos(c[..., 1]) > 0.0
    key = np.where(finite, res, np.inf) + 1e6 * ~inside + 1e3 * ~upper
    best = np.argmin(key, axis=1)
    rows = np.arange(len(l))
    return np.where(finite[rows, best][:, None], c[rows, best], 0.0)


# ------------------------------------------------------------------ single
def forward_kinematics_lsq(robot, lengths, guess=None, weights=None, sigma=None, xtol: float = 1e-12, max_iter: int = 50):
    """Least-squares pose from four leg lengths (see the module docstring for the model).

    Args:
        robot: :class:`~shoulder_opt.kinematics.robot.HydraulicShoulder`.
        lengths: measured ``l``. Shape (4,) [m]; shape (N, 4) dispatches to
            :func:`forward_kinematics_lsq_batch`.
        guess: ZYX start ``(theta_x, theta_y, theta_z)``, shape (3,) [rad]. Default: the best
            closed-form branch when one exists, else the home pose.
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
    lm = _fast_lengths(lengths)
    if lm is None:  # not a plain finite positive 4-vector: full validation (and batch dispatch)
        l, single = _check_lengths(lengths)
        if not single:
            return forward_kinematics_lsq_batch(robot, l, guess=guess, weights=weights, sigma=sigma, xtol=xtol, max_iter=max_iter)
        lm = tuple(l[0].tolist())
    if weights is None:
        wt = _UNIT
    else:
        wt = tuple(check_weights(weights).tolist())
    s = None if sigma is None else check_sigma(sigma)
    if xtol != 1e-12 or max_iter != 50:
        xtol, max_iter = check_solver(xtol, max_iter)
    model = _model(robot)
    if guess is None:
        R0 = _default_start(model, lm)
    else:
        g = as_vector(guess, 3, "guess", "rad")
        R0 = _fast.rotation_from_angles(*g.tolist())
    # Newton on the exact Hessian (quadratic convergence on noisy data); the last step (shorter
    # than xtol, or predicted by the quadratic rate to leave an error below xtol / 10) is taken
    # without re-evaluating: the result evaluates the final R on access
    R, it, conv, _, _, _, _ = _fast.gauss_newton(model, R0, lm, wt, xtol, max_iter, skip_last_eval=True, second_order=True,
                                         predict_stop=True, lean=True)
    res = object.__new__(LeastSquaresResult)  # fields as the constructor sets them, minus its checks
    res.__dict__.update(angles=np.array(_fast.angles_from_rotation(R)), iterations=it, converged=conv,
                        _R=R, _lengths=lm, _weights=wt, _sigma=s, _model=model)
    return res


# ------------------------------------------------------------------- batch
def forward_kinematics_lsq_batch(robot, lengths, guess=None, weights=None, sigma=None, xtol: float = 1e-12, max_iter: int = 50):
    """Vectorised :func:`forward_kinematics_lsq` over N samples (same algorithm, per-sample
    damping and stopping, numpy across samples).

    Args:
        lengths: Shape (N, 4) or (4,) [m].
        guess: Shape (3,) or (N, 3) [rad]; default best closed-form branch per sample, else home.
        weights: Shape (4,), shared by all samples.  sigma: [m] or None.
    Returns:
        :class:`BatchLeastSquaresResult`.
    """
    l, _ = _check_lengths(lengths)
    w = check_weights(weights)
    s = check_sigma(sigma)
    xtol, max_iter = check_solver(xtol, max_iter)
    N = len(l)
    if guess is None:
        a0 = _default_start_batch(robot, l)
    else:
        g, single = as_vector_or_batch(guess, 3, "guess", "rad")
        if not single and len(g) != N:
            raise InputError(f"guess must have shape (3,) or ({N}, 3) [rad] to match lengths, got {g.shape}")
        a0 = np.broadcast_to(g, (N, 3))
    model = _model(robot)
    kernels = _fast.compiled_kernels()
    if kernels is not None:  # the same iteration compiled, one sample at a time (shoulder_opt.estimation._jit)
        R0 = so3.rotations_batch(np.asarray(a0, dtype=float)).reshape(N, 9)
        Rk, rk, Jk, cost, Ak, iters, conv = kernels.batch_gauss_newton(R0, l, w, model.a_array, model.m_array,
                                                                       xtol, max_iter)
        R, r, J, A = Rk.T, rk.T, Jk.transpose(1, 2, 0), Ak.T  # the (..., N) layout of the numpy path
        return _batch_result(R, r, J, A, cost, iters, conv, w, s, N)
    R = np.ascontiguousarray(so3.rotations_batch(np.asarray(a0, dtype=float)).reshape(N, 9).T)
    lT = np.ascontiguousarray(l.T)
    cost, r, J, A, g = _vec.evaluate(model, R, lT, w)
    iters = np.zeros(N, dtype=int)
    conv = np.zeros(N, dtype=bool)
    slack = 1e-15 * math.sqrt(float(w.sum()))
    # compact state of the samples still iterating; finished ones are written back and dropped
    idx = np.arange(N)
    Ra, ra, Ja, ca, Aa, ga, la = R.copy(), r.copy(), J.copy(), cost.copy(), A.copy(), g.copy(), lT
    lam = np.zeros(N)
    for _ in range(max_iter):
        if idx.size == 0:
            break
        Ad = Aa.copy()
        damp = 1.0 + lam
        Ad[0] *= damp
        Ad[3] *= damp
        Ad[5] *= damp
        Ad[(0, 3, 5),] += 1e-15 * (Aa[0] + Aa[3] + Aa[5])
        d = -_vec.solve_sym3(Ad, ga)
        step = np.sqrt(np.einsum("in,in->n", d, d))
        Rt = _vec.exp_left(d, Ra)
        ct, rt, Jt, At, gt = _vec.evaluate(model, Rt, la, w)
        iters[idx] += 1
        acc = ct <= ca * (1.0 + 1e-8) + slack * np.sqrt(ca) + 1e-30  # round-off slack
        Ra[:, acc], ra[:, acc], Ja[..., acc], ca[acc], Aa[:, acc], ga[:, acc] = Rt[:, acc], rt[:, acc], Jt[..., acc], ct[acc], At[:, acc], gt[:, acc]
        lam = np.where(acc, np.where(lam < 1e-7, 0.0, lam * 0.1), np.maximum(lam * 10.0, 1e-6))
        small = step < xtol
        stuck = ~acc & (lam > 1e12)
        done = (acc & small) | stuck
        if np.any(done):
            di = idx[done]
            R[:, di], r[:, di], J[..., di], cost[di], A[:, di] = Ra[:, done], ra[:, done], Ja[..., done], ca[done], Aa[:, done]
            conv[di] = (acc & small)[done] | (stuck & (step < 1e3 * xtol))[done]
            keep = ~done
            idx, lam = idx[keep], lam[keep]
            Ra, ra, Ja, ca, Aa, ga, la = Ra[:, keep], ra[:, keep], Ja[..., keep], ca[keep], Aa[:, keep], ga[:, keep], la[:, keep]
    if idx.size:
        R[:, idx], r[:, idx], J[..., idx], cost[idx], A[:, idx] = Ra, ra, Ja, ca, Aa
    return _batch_result(R, r, J, A, cost, iters, conv, w, s, N)


def _batch_result(R, r, J, A, cost, iters, conv, w, s, N) -> "BatchLeastSquaresResult":
    """Parity, covariance and angles from the final iterates (R (9, N), r (4, N), J (4, 3, N), A (6, N))."""
    r = np.ascontiguousarray(r.T)
    Jn = np.moveaxis(J, -1, 0)  # (N, 4, 3)
    parity = np.zeros(N)
    if np.all(w > 0):
        sw = np.sqrt(w)
        from shoulder_opt.kinematics.robot import null_vector_from_jacobian

        nw = null_vector_from_jacobian(Jn) / sw  # null vector of (W^1/2 J)^T: W^-1/2 n
        nw /= np.linalg.norm(nw, axis=1, keepdims=True)
        parity = -np.einsum("nk,nk->n", nw, r * sw)
    A = np.moveaxis(A[[0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(3, 3, N), -1, 0)
    R = np.moveaxis(R.reshape(3, 3, N), -1, 0)
    cov = None
    if s is not None:
        cov = np.full((N, 3, 3), np.inf)
        ok = np.linalg.det(A) > 1e-14 * np.einsum("nii->n", A) ** 3
        cov[ok] = np.linalg.inv(A[ok]) * s**2
    return BatchLeastSquaresResult(
        angles=so3.angles_batch(R),
        residual=np.max(np.abs(r), axis=1),
        residuals=r,
        cost=cost,
        parity=parity,
        iterations=iters,
        converged=conv,
        covariance=cov,
    )
