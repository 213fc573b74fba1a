"""The QP layer's accuracy contract: one definition of "solved" for every backend.

For a solution ``(x, y, z, z_box)`` of ``min 1/2 x'Px + q'x  s.t.  Ax = b, l <= Cx <= u,
lb <= x <= ub`` (duals in the layer's sign convention, see :mod:`shoulder_opt.qp.solution`), the
layer computes from the problem data, with ``v+ = max(v, 0)``, ``v- = min(v, 0)`` and every norm
the infinity norm::

    r_p = max(|Ax - b|, |(Cx - u)+|, |(l - Cx)+|, |(x - ub)+|, |(lb - x)+|)
    r_d = max(|Px + q + A'y + C'z + z_box|, |z+ on rows with u = +inf|, |z- on rows with l = -inf|)
          (the same sign condition for z_box and ub/lb)
    r_g = |x'Px + q'x + b'y + u'z+ + l'z- + ub'z_box+ + lb'z_box-|   (finite bounds only)

(``r_p``, the first term of ``r_d`` and ``r_g`` are qpbenchmark's primal residual, dual residual
and duality gap), and their scales::

    s_p = max(|Ax|, |b|, |Cx|, |x| if the problem has bounds)
    s_d = max(|Px|, |q|, |A'y|, |C'z|, |z_box|, |A'y + C'z + z_box|)
    s_g = max(|x'Px|, |q'x|, |b'y|, |u'z+ + l'z-|, |ub'z_box+ + lb'z_box-|)

A solution meets the contract ``(eps_abs, eps_rel, eps_gap_abs, eps_gap_rel)`` when::

    r_p <= eps_abs + eps_rel * s_p
    r_d <= eps_abs + eps_rel * s_d
    r_g <= eps_gap_abs + eps_gap_rel * s_g

Defaults: ``eps_abs = 1e-6``, ``eps_rel = 1e-6``; ``eps_gap_abs = eps_abs`` and
``eps_gap_rel = eps_rel`` unless given. With ``eps_rel = 0`` the contract is qpbenchmark's success
test at tolerance ``eps_abs``. The scales are the largest term of each sum, so that a solver that
stops on OSQP's or ProxQP's relative criterion with the same ``eps`` meets the contract.

The residuals are computed by one compiled kernel over the CSC arrays of ``P``, ``A`` and ``C``
(:func:`kkt_residuals`): a single pass over the nonzeros, on data packed into a few arrays
(the call overhead of a compiled function grows with its argument count), cheap enough for every
solve of a persistent handle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from shoulder_opt.errors import ProblemError

#: the layer's default absolute tolerance
EPS_ABS = 1e-6
#: the layer's default relative tolerance
EPS_REL = 1e-6

#: names of the contract settings (common to every backend)
CONTRACT_SETTINGS = ("eps_abs", "eps_rel", "eps_gap_abs", "eps_gap_rel")


@dataclass(frozen=True)
class Accuracy:
    """Tolerances of the accuracy contract (see the module docstring for the formula)."""

    eps_abs: float = EPS_ABS
    eps_rel: float = EPS_REL
    eps_gap_abs: float = EPS_ABS
    eps_gap_rel: float = EPS_REL

    @classmethod
    def from_settings(cls, settings: dict[str, Any]) -> Accuracy:
        """Contract of the common settings ``eps_abs``, ``eps_rel``, ``eps_gap_abs``, ``eps_gap_rel``.

        Missing ``eps_abs`` / ``eps_rel`` take the layer defaults (never the solver's); missing gap
        tolerances follow ``eps_abs`` / ``eps_rel``. Raises :class:`ProblemError` on a negative or
        non-finite value, or when all of ``eps_abs``, ``eps_rel`` are zero.
        """
        vals = {}
        for key in CONTRACT_SETTINGS:
            value = settings.get(key)
            if value is None:
                continue
            if isinstance(value, (bool, np.bool_, str, bytes)):  # True was a tolerance of 1, "1e-3" one of 1e-3
                raise ProblemError(f"{key} must be a number, got {value!r}")
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ProblemError(f"{key} must be a number, got {value!r}") from None
            if not (math.isfinite(value) and value >= 0.0):
                raise ProblemError(f"{key} must be finite and >= 0, got {value!r}")
            vals[key] = value
        eps_abs = vals.get("eps_abs", EPS_ABS)
        eps_rel = vals.get("eps_rel", EPS_REL)
        gap_abs = vals.get("eps_gap_abs", eps_abs)
        gap_rel = vals.get("eps_gap_rel", eps_rel)
        if eps_abs == 0.0 and eps_rel == 0.0:
            raise ProblemError("eps_abs and eps_rel cannot both be 0 (no solver can meet that)")
        if gap_abs == 0.0 and gap_rel == 0.0:
            raise ProblemError("eps_gap_abs and eps_gap_rel cannot both be 0")
        return cls(eps_abs, eps_rel, gap_abs, gap_rel)

    def met(self, res: np.ndarray) -> bool:
        """True when the residuals ``res`` of :func:`kkt_residuals` meet the contract."""
        return bool(
            res[0] <= self.eps_abs + self.eps_rel * res[1]
            and res[2] <= self.eps_abs + self.eps_rel * res[3]
            and res[4] <= self.eps_gap_abs + self.eps_gap_rel * res[5]
        )


#: positions in the residual vector of :func:`kkt_residuals`
R_P, S_P, R_D, S_D, R_G, S_G, XPX, QX = range(8)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _row_terms(v, lo, up, z):  # pragma: no cover - compiled
    """Of a row ``lo <= v <= up`` with dual ``z``: its violation, its term of the duality gap
    (finite sides only) and the dual's sign violation (``z`` pushing against an infinite side)."""
    gap = sign = 0.0
    if z > 0.0:
        if up < np.inf:
            gap = up * z
        else:
            sign = z
    elif z < 0.0:
        if lo > -np.inf:
            gap = lo * z
        else:
            sign = -z
    return max(v - up, lo - v), gap, sign


@numba.njit(cache=True, nogil=True, error_model="numpy")
def kkt_residuals(  # pragma: no cover - compiled
    dims: np.ndarray,
    idx: np.ndarray,
    vals: np.ndarray,
    vecs: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    zall: np.ndarray,
    work: np.ndarray,
) -> None:
    """Residuals and scales of the contract into ``work[:8]``.

    ``work[:8] = (r_p, s_p, r_d, s_d, r_g, s_g, x'Px, q'x)``; NaN results are reported as ``inf``;
    ``work[8:]`` (``m_eq + m_in`` entries) is scratch for ``A x`` and ``C x``.
    Packed data (see :func:`pack_structure`): ``dims = (n, m_eq, m_in, has_box)``; ``idx`` = CSC
    ``indptr`` and ``indices`` of ``P`` (full symmetric pattern), ``A``, ``C`` one after the
    other; ``vals`` their values; ``vecs = [q; b; l; u; lb; ub]`` (absent blocks empty);
    ``y`` (m_eq,); ``zall = [z; z_box]`` (m_in + n if has_box).
    """
    n, m_eq, m_in, has_box = dims[0], dims[1], dims[2], dims[3] != 0
    p_nnz = idx[n]
    a0 = n + 1 + p_nnz
    a_nnz = idx[a0 + n]
    c0 = a0 + n + 1 + a_nnz
    p_ptr = idx[: n + 1]
    p_ind = idx[n + 1 : a0]
    a_ptr = idx[a0 : a0 + n + 1]
    a_ind = idx[a0 + n + 1 : c0]
    c_ptr = idx[c0 : c0 + n + 1]
    c_ind = idx[c0 + n + 1 :]
    pv = vals[:p_nnz]
    av = vals[p_nnz : p_nnz + a_nnz]
    cv = vals[p_nnz + a_nnz :]
    q = vecs[:n]
    b = vecs[n : n + m_eq]
    lo_in = vecs[n + m_eq : n + m_eq + m_in]
    up_in = vecs[n + m_eq + m_in : n + m_eq + 2 * m_in]
    lb = vecs[n + m_eq + 2 * m_in : 2 * n + m_eq + 2 * m_in]
    ub = vecs[2 * n + m_eq + 2 * m_in :]
    out = work[:8]
    ax = work[8 : 8 + m_eq]
    cx = work[8 + m_eq : 8 + m_eq + m_in]
    ax[:] = 0.0
    cx[:] = 0.0
    xpx = 0.0
    qx = 0.0
    r_d = 0.0
    s_d = 0.0
    for j in range(n):
        xj = x[j]
        s = 0.0
        for k in range(p_ptr[j], p_ptr[j + 1]):
            s += pv[k] * x[p_ind[k]]
        xpx += s * xj
        ta = 0.0
        for k in range(a_ptr[j], a_ptr[j + 1]):
            i = a_ind[k]
            ax[i] += av[k] * xj
            ta += av[k] * y[i]
        tc = 0.0
        for k in range(c_ptr[j], c_ptr[j + 1]):
            i = c_ind[k]
            cx[i] += cv[k] * xj
            tc += cv[k] * zall[i]
        qj = q[j]
        qx += qj * xj
        zj = zall[m_in + j] if has_box else 0.0
        dual = ta + tc + zj
        r_d = max(r_d, abs(s + qj + dual))
        s_d = max(s_d, abs(s), abs(qj), abs(ta), abs(tc), abs(zj), abs(dual))
    r_p = 0.0
    s_p = 0.0
    by = 0.0
    for i in range(m_eq):
        bi = b[i]
        r_p = max(r_p, abs(ax[i] - bi))
        s_p = max(s_p, abs(ax[i]), abs(bi))
        by += bi * y[i]
    zin = 0.0
    for i in range(m_in):
        viol, gap, sign = _row_terms(cx[i], lo_in[i], up_in[i], zall[i])
        s_p = max(s_p, abs(cx[i]))
        r_p = max(r_p, viol)
        zin += gap
        r_d = max(r_d, sign)
    zbox = 0.0
    if has_box:
        for j in range(n):
            viol, gap, sign = _row_terms(x[j], lb[j], ub[j], zall[m_in + j])
            s_p = max(s_p, abs(x[j]))
            r_p = max(r_p, viol)
            zbox += gap
            r_d = max(r_d, sign)
    out[0] = r_p
    out[1] = s_p
    out[2] = r_d
    out[3] = s_d
    out[4] = abs(xpx + qx + by + zin + zbox)
    out[5] = max(abs(xpx), abs(qx), abs(by), abs(zin), abs(zbox))
    out[6] = xpx
    out[7] = qx
    for k in range(6):  # NaN (in x or the duals) fails every comparison: report it as inf
        if out[k] != out[k]:
            out[k] = np.inf


def pack_structure(
    n: int, m_eq: int, m_in: int, has_box: bool, patterns: Sequence[tuple[np.ndarray, np.ndarray] | None]
) -> tuple[np.ndarray, np.ndarray]:
    """``(dims, idx)`` of :func:`kkt_residuals` from the CSC ``(indptr, indices)`` of ``P``,
    ``A``, ``C`` (``None``: absent, zero rows)."""
    parts = []
    for pat in patterns:
        if pat is None:
            parts += [np.zeros(n + 1, dtype=np.int64)]
        else:
            parts += [np.asarray(pat[0], dtype=np.int64), np.asarray(pat[1], dtype=np.int64)]
    dims = np.array([n, m_eq, m_in, int(has_box)], dtype=np.int64)
    return dims, np.concatenate(parts)


def problem_residuals(
    prob: Any, x: np.ndarray, y: np.ndarray | None, z: np.ndarray | None, z_box: np.ndarray | None
) -> np.ndarray:
    """Residual vector of :func:`kkt_residuals` for a :class:`QuadraticProgram` (not a hot path).

    Missing duals count as zeros (their residuals then show it).
    """
    n, has_box = prob.n, prob.lb is not None
    mats = [sp.csc_matrix(M) if M is not None else None for M in (prob.P, prob.A, prob.C)]
    dims, idx = pack_structure(
        n, prob.n_eq, prob.n_in, has_box, [None if M is None else (M.indptr, M.indices) for M in mats]
    )
    vals = np.concatenate([np.asarray(M.data, dtype=np.float64) for M in mats if M is not None])
    vecs = np.concatenate([v for v in (prob.q, prob.b, prob.l, prob.u, prob.lb, prob.ub) if v is not None])
    zall = np.concatenate(
        [
            np.zeros(prob.n_in) if z is None else np.asarray(z, dtype=np.float64),
            (np.zeros(n) if z_box is None else np.asarray(z_box, dtype=np.float64)) if has_box else np.zeros(0),
        ]
    )
    work = np.empty(8 + prob.n_eq + prob.n_in)
    kkt_residuals(
        dims,
        idx,
        vals,
        vecs,
        np.ascontiguousarray(x, dtype=np.float64),
        np.zeros(prob.n_eq) if y is None else np.ascontiguousarray(y, dtype=np.float64),
        zall,
        work,
    )
    return work[:8]


#: relative tolerance of the convexity test: ``P`` counts as positive semidefinite when
#: ``P + CONVEXITY_RTOL * max|P_ij| * I`` is positive definite (see :func:`is_convex`)
CONVEXITY_RTOL = 1e-9
#: largest n for which a sparse ``P`` is tested densely (a dense ``P`` always is)
CONVEXITY_DENSE_MAX = 600


def convexity_shift(P: Any) -> float:
    """The shift ``delta = CONVEXITY_RTOL * max|P_ij|`` of the convexity test (0 for ``P = 0``)."""
    if sp.issparse(P):
        data = sp.csc_matrix(P).data
        return CONVEXITY_RTOL * float(np.abs(data).max()) if data.size else 0.0
    dense = np.asarray(P)
    return CONVEXITY_RTOL * float(np.abs(dense).max()) if dense.size else 0.0


def shifted_positive_definite_dense(P: Any, delta: float) -> bool:
    """Whether ``P + delta I`` is positive definite, by a dense Cholesky factorisation (LAPACK)."""
    dense = P.toarray() if sp.issparse(P) else np.asarray(P, dtype=np.float64)
    try:
        np.linalg.cholesky(dense + delta * np.eye(dense.shape[0]))
    except np.linalg.LinAlgError:
        return False
    return True


def shifted_positive_definite_sparse(P: Any, delta: float) -> bool:
    """Whether ``P + delta I`` is positive definite, by a sparse symmetric factorisation.

    SuperLU (``scipy.sparse.linalg.splu``) with a symmetric fill-reducing ordering
    (``MMD_AT_PLUS_A``, ``SymmetricMode``) and diagonal pivoting (``diag_pivot_thresh=0``): when
    every pivot is taken on the diagonal (``perm_r == perm_c``) the factorisation is
    ``Q'(P + delta I)Q = L D L'`` with ``D = diag(U)``, whose signs are the inertia (Sylvester's
    law); a matrix is positive definite iff all of them are positive. SuperLU leaves the diagonal
    only at an exactly zero pivot (and stops at a zero column): either means a leading principal
    minor of ``Q'(P + delta I)Q`` is zero, so not positive definite.
    """
    csc = sp.csc_matrix(P, dtype=np.float64)
    csc.sum_duplicates()
    try:
        lu = splu(
            sp.csc_matrix(csc + delta * sp.identity(csc.shape[0], format="csc")),
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
    except RuntimeError:  # "Factor is exactly singular"
        return False
    if not np.array_equal(lu.perm_r, lu.perm_c):  # an off-diagonal pivot: a zero pivot was met
        return False
    return bool(np.all(lu.U.diagonal() > 0.0))


def is_convex(P: Any) -> bool:
    """Whether the symmetric ``P`` is positive semidefinite, to ``delta = 1e-9 max|P_ij|``.

    The test is that ``P + delta I`` is positive definite: exact in exact arithmetic (every
    eigenvalue of ``P`` at least ``-delta``), whatever the size. A dense ``P``, and a sparse one
    with ``n <= 600``, by a dense Cholesky factorisation (10-50 us at the MPC's sizes); a larger
    sparse one by the inertia of a sparse LDL' factorisation
    (:func:`shifted_positive_definite_sparse`). Both are the same test (a Cholesky factorisation
    succeeds iff every pivot of LDL' is positive) with the same ``delta``. Why ``delta``: a positive
    semidefinite ``P`` (singular ones included) has ``P + delta I >= delta I``, far above the
    rounding of the factorisation (about ``n u |P|``, ``u = 1.1e-16``); an eigenvalue below
    ``-delta`` is a direction of negative curvature no solver's tolerance can absorb. Done at
    set-up and when ``P`` changes, never per solve.
    """
    n = P.shape[0]
    if n == 0:
        return True
    delta = convexity_shift(P)
    if delta == 0.0:  # P = 0
        return True
    if not sp.issparse(P) or n <= CONVEXITY_DENSE_MAX:
        return shifted_positive_definite_dense(P, delta)
    return shifted_positive_definite_sparse(P, delta)


#: relative tolerance of a primal-infeasibility certificate (:func:`certifies_primal_infeasibility`)
CERTIFICATE_TOL = 1e-6


def certifies_primal_infeasibility(prob: Any, y: Any, z: Any, z_box: Any, tol: float = CERTIFICATE_TOL) -> bool:
    """True when the duals ``(y, z, z_box)`` (layer convention) prove the problem's constraints
    empty (Farkas): ``A'y + C'z + z_box = 0`` and ``b'y + u'z+ + l'z- + ub'z_box+ + lb'z_box- < 0``,
    both relative to ``|(y, z, z_box)|`` (the first also to the largest coefficient of A and C),
    infinite bounds taking no dual of their sign. A solver's claim of infeasibility without such a
    certificate is not taken as it stands (ProxQP called feasible LPs primal infeasible)."""
    parts: list[np.ndarray] = []
    rows, support, scale = np.zeros(prob.n), 0.0, 1.0  # scale: the largest constraint coefficient
    blocks = (("eq", prob.A, y, None, None), ("in", prob.C, z, prob.l, prob.u), ("box", None, z_box, prob.lb, prob.ub))
    for kind, M, dual, lo, up in blocks:
        if dual is None or np.size(dual) == 0 or (kind == "box" and lo is None) or (kind != "box" and M is None):
            continue
        d = np.asarray(dual, dtype=float).ravel()
        if not np.all(np.isfinite(d)):
            return False
        parts.append(d)
        if M is None:
            rows += d
        else:
            rows += np.asarray(M.T @ d).ravel()
            scale = max(scale, float(abs(M).max()) if M.shape[0] else 0.0)
        if kind == "eq":
            support += float(np.asarray(prob.b, dtype=float) @ d)
            continue
        if lo is None or up is None:  # (the problem fills both sides when one is given)
            return False
        lo_, up_ = np.asarray(lo, dtype=float), np.asarray(up, dtype=float)
        pos, neg = np.maximum(d, 0.0), np.minimum(d, 0.0)
        if np.any((pos > 0) & ~np.isfinite(up_)) or np.any((neg < 0) & ~np.isfinite(lo_)):
            return False
        support += float(np.where(pos > 0, up_, 0.0) @ pos + np.where(neg < 0, lo_, 0.0) @ neg)
    size = max((float(np.abs(p).max()) for p in parts if p.size), default=0.0)
    if size == 0.0:
        return False
    return float(np.abs(rows).max()) <= tol * size * scale and support < -tol * size
