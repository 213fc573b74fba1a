"""Scalar fast paths for the per-sample estimator (plain :mod:`math` on a 4x3 problem).

A numpy call costs about a microsecond of overhead; one Gauss-Newton step on four residuals
needs a dozen small array operations, so the per-sample path is written on Python floats.
Rotations are 9-tuples in row-major order. Everything here is unchecked: callers validate.
The batch path in :mod:`shoulder_opt.estimation.lsq` is the vectorised numpy twin, and the
tests check both against each other, against finite differences and against the library's
inverse kinematics.
"""

from __future__ import annotations

import math

import numpy as np

from shoulder_opt import _numba
from shoulder_opt.estimation._kernels import evaluate, evaluate_newton, normal_equations_newton
from shoulder_opt.kinematics.closed_form import scalar_branches

_GN_KERNELS = "shoulder_opt.estimation._jit"
_I9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def compiled_kernels():
    """The compiled Gauss-Newton kernel module, or None (see :mod:`shoulder_opt._numba`)."""
    return _numba.load(_GN_KERNELS)

__all__ = ["Model", "evaluate", "evaluate_newton", "normal_equations_newton", "gauss_newton"]


class Model:
    """Geometry constants of one robot as Python floats."""

    __slots__ = ("a", "m", "k", "limit", "inner_sin", "inner_tan", "a_array", "m_array")

    def __init__(self, robot) -> None:
        g = robot.geometry
        self.a = tuple(tuple(float(x) for x in row) for row in g.base_points)
        self.m = tuple(tuple(float(x) for x in row) for row in g.moving_points)
        self.a_array, self.m_array = np.array(self.a), np.array(self.m)  # for the compiled kernel
        self.k = tuple(float(x) for x in g.k)
        self.limit = float(g.workspace_limit) + 1e-12
        inner = float(g.workspace_limit) - 1e-9  # for clearly_inside (below pi/2 by the geometry's check)
        self.inner_sin, self.inner_tan = math.sin(inner), math.tan(inner)


def solve_sym3(A, b):
    """Solve the symmetric 3x3 system ``A x = b`` (A as 6 unique entries) by the adjugate.

    Returns ``(x, det)``; ``x`` is None when ``A`` is numerically singular.
    """
    a00, a01, a02, a11, a12, a22 = A
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    scale = (a00 + a11 + a22) ** 3
    if not (abs(det) > 1e-14 * scale):
        return None, det
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    b0, b1, b2 = b
    inv = 1.0 / det
    return (
        (c00 * b0 + c01 * b1 + c02 * b2) * inv,
        (c01 * b0 + c11 * b1 + c12 * b2) * inv,
        (c02 * b0 + c12 * b1 + c22 * b2) * inv,
    ), det


def inverse_sym3(A):
    """Inverse of a symmetric positive definite 3x3 (6 entries) as a nested 3x3 tuple, or None."""
    a00, a01, a02, a11, a12, a22 = A
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if not (det > 1e-14 * (a00 + a11 + a22) ** 3):
        return None
    inv = 1.0 / det
    c11 = (a00 * a22 - a02 * a02) * inv
    c12 = (a01 * a02 - a00 * a12) * inv
    c22 = (a00 * a11 - a01 * a01) * inv
    c00, c01, c02 = c00 * inv, c01 * inv, c02 * inv
    return ((c00, c01, c02), (c01, c11, c12), (c02, c12, c22))


def exp_left(d, R):
    """``expm([d]x) @ R`` by Rodrigues' formula (d a rotation vector in the base frame)."""
    dx, dy, dz = d
    t2 = dx * dx + dy * dy + dz * dz
    if t2 < 1e-16:  # series to machine precision for |d| < 1e-8
        s, c = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    else:
        t = math.sqrt(t2)
        s, c = math.sin(t) / t, (1.0 - math.cos(t)) / t2
    # E = I + s K + c K^2,  K = [d]x, K^2 = d d^T - t2 I
    e00 = 1.0 + c * (dx * dx - t2)
    e11 = 1.0 + c * (dy * dy - t2)
    e22 = 1.0 + c * (dz * dz - t2)
    e01, e10 = c * dx * dy - s * dz, c * dx * dy + s * dz
    e02, e20 = c * dx * dz + s * dy, c * dx * dz - s * dy
    e12, e21 = c * dy * dz - s * dx, c * dy * dz + s * dx
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    return (
        e00 * r00 + e01 * r10 + e02 * r20,
        e00 * r01 + e01 * r11 + e02 * r21,
        e00 * r02 + e01 * r12 + e02 * r22,
        e10 * r00 + e11 * r10 + e12 * r20,
        e10 * r01 + e11 * r11 + e12 * r21,
        e10 * r02 + e11 * r12 + e12 * r22,
        e20 * r00 + e21 * r10 + e22 * r20,
        e20 * r01 + e21 * r11 + e22 * r21,
        e20 * r02 + e21 * r12 + e22 * r22,
    )


def log_relative(R, Q):
    """Rotation vector ``w`` with ``expm([w]x) Q = R`` (``w = log(R Q^T)``) [rad]."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    q00, q01, q02, q10, q11, q12, q20, q21, q22 = Q
    # M = R Q^T
    m00 = r00 * q00 + r01 * q01 + r02 * q02
    m11 = r10 * q10 + r11 * q11 + r12 * q12
    m22 = r20 * q20 + r21 * q21 + r22 * q22
    m01 = r00 * q10 + r01 * q11 + r02 * q12
    m10 = r10 * q00 + r11 * q01 + r12 * q02
    m02 = r00 * q20 + r01 * q21 + r02 * q22
    m20 = r20 * q00 + r21 * q01 + r22 * q02
    m12 = r10 * q20 + r11 * q21 + r12 * q22
    m21 = r20 * q10 + r21 * q11 + r22 * q12
    vx, vy, vz = 0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01)
    sin_t = math.sqrt(vx * vx + vy * vy + vz * vz)
    cos_t = 0.5 * (m00 + m11 + m22 - 1.0)
    t = math.atan2(sin_t, cos_t)
    f = 1.0 + sin_t * sin_t / 6.0 if sin_t < 1e-8 else t / sin_t
    return (vx * f, vy * f, vz * f)  # accurate away from t = pi (not needed here)


def distance2(R, Q) -> float:
    """``3 - trace(R^T Q)`` = ``2 (1 - cos(angle))``: a monotone rotation distance."""
    return 3.0 - (R[0] * Q[0] + R[1] * Q[1] + R[2] * Q[2] + R[3] * Q[3] + R[4] * Q[4] + R[5] * Q[5]
                  + R[6] * Q[6] + R[7] * Q[7] + R[8] * Q[8])


def rotation_from_angles(tx, ty, tz):
    """``Rz Ry Rx`` as a 9-tuple (eq. 2)."""
    cx, sx, cy, sy, cz, sz = math.cos(tx), math.sin(tx), math.cos(ty), math.sin(ty), math.cos(tz), math.sin(tz)
    return (
        cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx,
        sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx,
        -sy, cy * sx, cy * cx,
    )  # fmt: skip


def angles_from_rotation(R):
    """ZYX angles ``(tx, ty, tz)`` of a 9-tuple rotation (away from ``|ty| = pi/2``)."""
    r20 = max(-1.0, min(1.0, R[6]))
    return (math.atan2(R[7], R[8]), -math.asin(r20), math.atan2(R[3], R[0]))


def closed_form_candidates(model: Model, lm, gate: float = math.inf):
    """Real branches of the closed-form FK (:func:`~shoulder_opt.kinematics.closed_form.scalar_branches`)
    as rotation matrices.

    Args:
        gate: keep only branches whose residual is at most ``best residual + gate`` [m].
    Returns:
        A list of ``(R 9-tuple, residual max_i |l_i - lm_i| [m])``, best residual first; empty
        at the D-H singularity. Cosines that noise pushed past 1 are clipped (the residual says
        how well the clipped branch fits).
    """
    br = scalar_branches(model.k, *lm)
    if br is None:
        return []
    c1, c2, s2, found, _ = br
    if not found:
        return []
    found.sort()
    best = found[0][0]
    out = []
    for res, s1, s3b, c3 in found:
        if res > best + gate:
            break
        # eq. (7) with erratum 2
        out.append((
            (
                c1 * c2 * c3 + s1 * s3b, -c1 * c2 * s3b + s1 * c3, c1 * s2,
                -s2 * c3, s2 * s3b, c2,
                s1 * c2 * c3 - c1 * s3b, -s1 * c2 * s3b - c1 * c3, s1 * s2,
            ),
            res,
        ))  # fmt: skip
    return out


def in_workspace(model: Model, R) -> bool:
    """Whether the ZYX angles of ``R`` lie in the workspace cube."""
    tx, ty, tz = angles_from_rotation(R)
    lim = model.limit
    return abs(tx) <= lim and abs(ty) <= lim and abs(tz) <= lim


def clearly_inside(model: Model, R) -> bool:
    """Sufficient test for :func:`in_workspace` without trigonometry: all three ZYX angles at
    least 1e-9 rad inside the limit (``|sin ty| = |R20|``, ``tan tx = R21 / R22``, ``tan tz =
    R10 / R00``). False near the boundary, where callers fall back to :func:`in_workspace`."""
    t = model.inner_tan
    return (abs(R[6]) <= model.inner_sin and R[8] > 0.0 and abs(R[7]) <= t * R[8]
            and R[0] > 0.0 and abs(R[3]) <= t * R[0])


def minors_null(Js, sw):
    """Unit null vector of ``(W^1/2 J)^T`` from the signed minors of J, sign ``sum > 0``.

    ``Js`` are the four Jacobian rows, ``sw`` the square roots of the weights. Returns the 4-list
    ``n_w`` (whitened null vector) and the unweighted unit null vector ``n`` of ``J^T``.
    """
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2), (d0, d1, d2) = Js
    # DM_i = det(J without row i); n ~ (DM1, -DM2, DM3, -DM4)
    dm1 = b0 * (c1 * d2 - c2 * d1) - b1 * (c0 * d2 - c2 * d0) + b2 * (c0 * d1 - c1 * d0)
    dm2 = a0 * (c1 * d2 - c2 * d1) - a1 * (c0 * d2 - c2 * d0) + a2 * (c0 * d1 - c1 * d0)
    dm3 = a0 * (b1 * d2 - b2 * d1) - a1 * (b0 * d2 - b2 * d0) + a2 * (b0 * d1 - b1 * d0)
    dm4 = a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0)
    dm2, dm4 = -dm2, -dm4
    norm = math.sqrt(dm1 * dm1 + dm2 * dm2 + dm3 * dm3 + dm4 * dm4)
    if dm1 + dm2 + dm3 + dm4 < 0.0:
        norm = -norm
    n = [dm1 / norm, dm2 / norm, dm3 / norm, dm4 / norm]
    # whitened: n_w ~ W^{-1/2} n (zero weight: that leg carries no information, n_w -> e_i)
    s0, s1, s2, s3 = sw
    if s0 == 1.0 and s1 == 1.0 and s2 == 1.0 and s3 == 1.0:
        return list(n), n
    nw = [x / s if s > 0.0 else 0.0 for x, s in zip(n, sw)]
    nn = math.sqrt(nw[0] * nw[0] + nw[1] * nw[1] + nw[2] * nw[2] + nw[3] * nw[3])
    nw = [x / nn for x in nw] if nn > 0.0 else nw
    return nw, n


def gauss_newton(model: Model, R, lm, w, xtol: float, max_iter: int, prior=None, skip_last_eval: bool = False,
                 second_order: bool = False, predict_stop: bool = False, lean: bool = False):
    """Levenberg-Marquardt on ``sum_i w_i (l_i(R) - lm_i)^2`` iterating ``R <- expm([d]x) R``.

    Args:
        prior: optional ``(Q, mu)``: adds ``mu |log(R Q^T)|^2`` (a pose prior of information mu).
        skip_last_eval: accept a step shorter than ``xtol`` without re-evaluating (the state
            error after it is ``O(|d|^2)``); the returned residuals are then those of the
            previous iterate moved along the last step to first order (``r + J d``, error
            ``O(|d|^2)``), the rows ``J`` and normal matrix those of the previous iterate.
        predict_stop: with ``second_order`` and ``skip_last_eval``: in the quadratic phase
            (two consecutive undamped Newton steps, the second below a tenth of the first),
            the next step is predicted as ``K |d|^2`` with ``K = |d| / |d_prev|^2``; when that
            is below ``1e-4 xtol`` (a wide margin: the rate estimate is rough) the step is taken
            without re-evaluating and the iteration stops (converged). Saves the last
            evaluation in many solves at no loss of accuracy (the tests and the benchmark
            compare against independent minimisers).
        second_order: Newton steps on the exact Hessian ``A + S`` (:func:`evaluate_newton`)
            plus the damping ``lam diag(A)`` where that is positive definite, else damped
            Gauss-Newton steps on ``A``. Quadratic convergence on noisy (non-zero residual) data.
        lean: with ``second_order``: skip the residual list and Jacobian rows
            (:func:`normal_equations_newton`); ``r`` and ``Js`` come back as None.
    Returns:
        ``(R, iterations, converged, cost, r, Js, A)`` at the final (evaluated) iterate.

    With ``second_order`` and ``skip_last_eval`` (how the library calls it) this runs the
    compiled kernel of :mod:`shoulder_opt.estimation._jit` when numba is installed (same
    iteration, equal to rounding); otherwise, or for other flags, the Python code below.
    """
    if skip_last_eval and second_order:
        kernels = compiled_kernels()
        if kernels is not None:
            if prior is None:
                Q, mu, has_prior = _I9, 0.0, False
            else:
                (Q, mu), has_prior = prior, True
            try:
                buf = kernels.gauss_newton(R, lm, w, model.a_array, model.m_array, xtol, max_iter, has_prior, Q,
                                           float(mu), predict_stop)
            except TypeError:  # not tuples of floats (e.g. integer weights): the Python path
                buf = None
            if buf is not None:
                v = buf.tolist()
                R, it, conv, cost, A = tuple(v[0:9]), int(v[9]), v[10] > 0.0, v[11], tuple(v[28:34])
                if lean:
                    return R, it, conv, cost, None, None, A
                Js = [tuple(v[16:19]), tuple(v[19:22]), tuple(v[22:25]), tuple(v[25:28])]
                return R, it, conv, cost, v[12:16], Js, A
    S = None
    kernel = normal_equations_newton if lean else evaluate_newton
    if second_order:
        cost, r, Js, A, g, S = kernel(model, R, lm, w)
    else:
        cost, r, Js, A, g = evaluate(model, R, lm, w)
    if prior is not None:
        cost, A, g = _add_prior(R, prior, cost, A, g)
    lam = 0.0
    it = 0
    converged = False
    wsum = w[0] + w[1] + w[2] + w[3]
    sqrt = math.sqrt
    prev = 0.0  # length of the last accepted step when it was an undamped Newton step, else 0
    predict_stop = predict_stop and skip_last_eval and S is not None
    while it < max_iter:
        it += 1
        a00, a01, a02, a11, a12, a22 = A
        if lam > 0.0:
            a00, a11, a22 = a00 * (1.0 + lam), a11 * (1.0 + lam), a22 * (1.0 + lam)
        d = None
        newton = False
        if S is not None:  # Newton on A + S (+ damping) when positive definite (Sylvester)
            h00, h01, h02, h11, h12, h22 = a00 + S[0], a01 + S[1], a02 + S[2], a11 + S[3], a12 + S[4], a22 + S[5]
            c00 = h11 * h22 - h12 * h12
            c01 = h02 * h12 - h01 * h22
            c02 = h01 * h12 - h02 * h11
            det = h00 * c00 + h01 * c01 + h02 * c02
            if h00 > 0.0 and h00 * h11 - h01 * h01 > 0.0 and det > 1e-14 * (h00 + h11 + h22) ** 3:
                g0, g1, g2 = g
                inv = -1.0 / det
                c11 = h00 * h22 - h02 * h02
                c12 = h01 * h02 - h00 * h12
                c22 = h00 * h11 - h01 * h01
                d = ((c00 * g0 + c01 * g1 + c02 * g2) * inv,
                     (c01 * g0 + c11 * g1 + c12 * g2) * inv,
                     (c02 * g0 + c12 * g1 + c22 * g2) * inv)
                newton = lam == 0.0
        if d is None:  # Gauss-Newton on A (+ damping)
            d, _ = solve_sym3((a00, a01, a02, a11, a12, a22), g)
            if d is None:  # singular normal matrix: fall back to damping
                lam = max(lam * 10.0, 1e-6)
                if lam > 1e12:
                    break
                continue
            d = (-d[0], -d[1], -d[2])
        step = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        if skip_last_eval and lam == 0.0 and (
            step < xtol
            or (predict_stop and newton and 0.0 < step < 0.1 * prev and step * step * step < 1e-4 * xtol * prev * prev)
        ):
            R = exp_left(d, R)
            d0, d1, d2 = d
            r = [ri + j0 * d0 + j1 * d1 + j2 * d2 for ri, (j0, j1, j2) in zip(r, Js)] if r is not None else r
            converged = True
            break
        R_try = exp_left(d, R)
        if S is not None:
            cost_t, r_t, Js_t, A_t, g_t, S_t = kernel(model, R_try, lm, w)
        else:
            cost_t, r_t, Js_t, A_t, g_t = evaluate(model, R_try, lm, w)
            S_t = None
        if prior is not None:
            cost_t, A_t, g_t = _add_prior(R_try, prior, cost_t, A_t, g_t)
        if cost_t <= cost * (1.0 + 1e-8) + 1e-15 * sqrt(cost * wsum) + 1e-30:  # round-off slack
            R, cost, r, Js, A, g, S = R_try, cost_t, r_t, Js_t, A_t, g_t, S_t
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
    return R, it, converged, cost, r, Js, A


def _add_prior(R, prior, cost, A, g):
    Q, mu = prior
    e0, e1, e2 = log_relative(R, Q)
    return (
        cost + mu * (e0 * e0 + e1 * e1 + e2 * e2),
        (A[0] + mu, A[1], A[2], A[3] + mu, A[4], A[5] + mu),
        (g[0] + mu * e0, g[1] + mu * e1, g[2] + mu * e2),
    )


def _solve3(M, b):
    """General 3x3 solve by Cramer's rule (M as 3 row tuples); None when singular."""
    (a, b_, c), (d, e, f), (g, h, i) = M
    A0, A1, A2 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A0 + b_ * A1 + c * A2
    scale = (abs(a) + abs(b_) + abs(c)) * (abs(d) + abs(e) + abs(f)) * (abs(g) + abs(h) + abs(i))
    if not abs(det) > 1e-10 * scale:
        return None
    y0, y1, y2 = b
    inv = 1.0 / det
    return (
        (A0 * y0 + (c * h - b_ * i) * y1 + (b_ * f - c * e) * y2) * inv,
        (A1 * y0 + (a * i - c * g) * y1 + (c * d - a * f) * y2) * inv,
        (A2 * y0 + (b_ * g - a * h) * y1 + (a * e - b_ * d) * y2) * inv,
    )


def three_leg_bias(model: Model, R, lm, r, Js, j: int):
    """Bias on leg j that makes the four lengths consistent: ``lm_j - l_j(R_3)`` with ``R_3``
    the pose fitting the other three legs exactly (two Newton steps from ``R``, where the
    residuals ``r`` and rows ``Js`` were evaluated). None at the three-leg singularity."""
    rows = [k for k in range(4) if k != j]
    d = _solve3([Js[k] for k in rows], [-r[k] for k in rows])
    if d is None:
        return None
    R1 = exp_left(d, R)
    _, r1, J1, _, _ = evaluate(model, R1, lm, (0.0, 0.0, 0.0, 0.0))
    d2 = _solve3([J1[k] for k in rows], [-r1[k] for k in rows])
    if d2 is None:
        return None
    Jj = J1[j]
    return -(r1[j] + Jj[0] * d2[0] + Jj[1] * d2[1] + Jj[2] * d2[2])
