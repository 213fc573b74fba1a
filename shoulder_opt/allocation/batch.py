"""Vectorised exact allocation over N samples (same maths as :mod:`.nullspace`, numpy arrays).

Samples the vectorised path does not cover (infeasible torque, rank-deficient J, failed
actuators) fall back to the per-sample exact path, so answers are identical.
"""

from __future__ import annotations

import numpy as np

from shoulder_opt.allocation.nullspace import N_EPS, REL_TOL, solve_exact
from shoulder_opt.allocation.result import AllocationStatus, Objective
from shoulder_opt.allocation.spec import AllocationSpec

_SIGN = np.array([1.0, -1.0, 1.0, -1.0])


def _cross(a, b):
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def null_vectors_batch(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit null vectors (N, 4) (``sum > 0``) and minors DM (N, 4) of Jacobians (N, 4, 3)."""
    j1, j2, j3, j4 = J[:, 0], J[:, 1], J[:, 2], J[:, 3]
    c34 = _cross(j3, j4)
    DM = np.stack([np.einsum("ni,ni->n", j2, c34), np.einsum("ni,ni->n", j1, c34),
                   np.einsum("ni,ni->n", j1, _cross(j2, j4)), np.einsum("ni,ni->n", j1, _cross(j2, j3))], axis=1)
    v = DM * _SIGN
    norm = np.sqrt(np.einsum("ni,ni->n", v, v))
    norm = np.where(np.sum(v, axis=1) < 0, -norm, norm)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / norm[:, None], DM


def min_norm_particular(J: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """``f_p = J (J^T J)^-1 tau`` for J (N, 4, 3), tau (N, 3), with the symmetric 3x3 adjugate in closed form."""
    M = np.swapaxes(J, 1, 2) @ J
    a, b, c, d, e, f = M[:, 0, 0], M[:, 0, 1], M[:, 0, 2], M[:, 1, 1], M[:, 1, 2], M[:, 2, 2]
    A00, A01, A02 = d * f - e * e, c * e - b * f, b * e - c * d
    A11, A12, A22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * A00 + b * A01 + c * A02
    t0, t1, t2 = tau[:, 0], tau[:, 1], tau[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = 1.0 / det
        y = np.stack(((A00 * t0 + A01 * t1 + A02 * t2) * inv, (A01 * t0 + A11 * t1 + A12 * t2) * inv,
                      (A02 * t0 + A12 * t1 + A22 * t2) * inv), axis=1)
    return (J @ y[:, :, None])[:, :, 0]


def _interval(fp, n, lo, hi, tol):
    """Per-sample ``[a, b]`` for ``lo - tol <= fp + lambda n <= hi + tol``; ok False for a violated n_i ~ 0 leg."""
    small = np.abs(n) < N_EPS
    safe = np.where(small, 1.0, n)
    t1, t2 = (lo - fp) / safe, (hi - fp) / safe
    neg = n < 0
    t1, t2 = np.where(neg, t2, t1), np.where(neg, t1, t2)
    t1 = np.where(small, -np.inf, t1)
    t2 = np.where(small, np.inf, t2)
    ok = ~np.any(small & ((fp < lo - tol) | (fp > hi + tol)), axis=1)
    return t1.max(axis=1), t2.min(axis=1), ok


def concave_max_batch(s, r, a, b, ref):
    """Vectorised :func:`.nullspace.concave_max`: lines s, r (N, K); a, b, ref (N,)."""
    up, down, flat = s > N_EPS, s < -N_EPS, np.abs(s) <= N_EPS
    v = np.where(flat, r, np.inf).min(axis=1)
    su, ru = s[:, :, None], r[:, :, None]
    sd, rd = s[:, None, :], r[:, None, :]
    pair = up[:, :, None] & down[:, None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        h = su * (rd - ru) / np.where(pair, su - sd, 1.0) + ru
        v = np.minimum(v, np.where(pair, h, np.inf).min(axis=(1, 2)))
        safe = np.where(flat, 1.0, s)
        x = (v[:, None] - r) / safe
        lam_l = np.where(up, x, -np.inf).max(axis=1)
        lam_r = np.where(down, x, np.inf).min(axis=1)
    any_up, any_down = up.any(axis=1), down.any(axis=1)
    unb = ~np.isfinite(v)
    lam_l = np.where(unb, np.where(any_up, np.inf, -np.inf), lam_l)
    lam_r = np.where(unb, np.where(any_up, np.inf, np.where(any_down, -np.inf, np.inf)), lam_r)
    bad = lam_l > lam_r
    mid = 0.5 * (lam_l + lam_r)
    lam_l, lam_r = np.where(bad, mid, lam_l), np.where(bad, mid, lam_r)
    lo_, hi_ = np.maximum(lam_l, a), np.minimum(lam_r, b)
    empty = lo_ > hi_
    end = np.where(lam_r < a, a, b)
    lo_, hi_ = np.where(empty, end, lo_), np.where(empty, end, hi_)
    return np.clip(ref, lo_, hi_), lo_, hi_


def solve_exact_batch(spec: AllocationSpec, J: np.ndarray, tau: np.ndarray, n=None):
    """Exact allocation of N independent samples.

    Args:
        spec: settings (``continuity`` / ``max_step`` do not apply: no previous forces).
        J: Shape (N, 4, 3). tau: Shape (N, 3). n: unit null vectors (N, 4) or None.
    Returns:
        ``(forces (N, 4), status (N,) str array of AllocationStatus values, n (N, 4))``.
    """
    N = J.shape[0]
    lo, hi = spec.bounds.lower, spec.bounds.upper
    tol = REL_TOL * max(1.0, np.abs(lo).max(), np.abs(hi).max())
    if n is None:
        n, _ = null_vectors_batch(J)
    # minimum-norm particular solution: f_p = J (J^T J)^-1 tau
    fp = min_norm_particular(J, tau)
    a, b, ok = _interval(fp, n, lo, hi, tol)
    fallback = ~ok | (a > b) | ~np.all(np.isfinite(n), axis=1) | ~np.all(np.isfinite(fp), axis=1)
    if spec.failed:
        fallback[:] = True
    status = np.full(N, AllocationStatus.OPTIMAL.value, dtype="<U18")
    if spec.preload is not None:
        p = spec.preload
        pa, pb, pok = _interval(fp, n, np.full(4, p), np.full(4, np.inf), 0.0)
        a2, b2 = np.maximum(a, pa), np.minimum(b, pb)
        relax = (~pok | (a2 > b2)) & ~fallback
        if np.any(relax):
            _, qa, qb = concave_max_batch(n, fp, a, b, np.zeros(N))
            a2, b2 = np.where(relax, qa, a2), np.where(relax, qb, b2)
            status[relax] = AllocationStatus.PRELOAD_INFEASIBLE.value
        a, b = a2, b2
    w = spec.weights
    wn = n * w
    ref = -(wn * fp).sum(axis=1) / (wn * n).sum(axis=1)
    obj = spec.objective
    with np.errstate(invalid="ignore"):
        if obj is Objective.MIN_NORM or obj is Objective.PRELOAD:
            lam = np.clip(ref, a, b)
        elif obj is Objective.MIN_MAX:
            lam = concave_max_batch(np.concatenate((n, -n), axis=1), np.concatenate((fp, -fp), axis=1), a, b, ref)[0]
        else:
            lam = concave_max_batch(np.concatenate((n, -n), axis=1), np.concatenate((fp - lo, hi - fp), axis=1), a, b, ref)[0]
    f = np.clip(fp + lam[:, None] * n, lo, hi)
    for i in np.flatnonzero(fallback):
        fi, st, ni, _, _ = solve_exact(spec, J[i], tau[i], None)
        f[i] = fi
        status[i] = st.value
        if ni is not None:
            n[i] = ni
    return f, status, n
