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
(:func:`kkt_residuals`): a single pass over the nonzeros, cheap enough for every solve of a
persistent handle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Dict, Optional, Tuple

import numba
import numpy as np
import scipy.sparse as sp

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
    def from_settings(cls, settings: Dict[str, Any]) -> "Accuracy":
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
        return bool(res[0] <= self.eps_abs + self.eps_rel * res[1]
                    and res[2] <= self.eps_abs + self.eps_rel * res[3]
                    and res[4] <= self.eps_gap_abs + self.eps_gap_rel * res[5])


#: positions in the residual vector of :func:`kkt_residuals`
R_P, S_P, R_D, S_D, R_G, S_G, XPX, QX = range(8)


@numba.njit(cache=True, nogil=True)
def kkt_residuals(n, p_ptr, p_ind, p_val, q, a_ptr, a_ind, a_val, b, c_ptr, c_ind, c_val,
                  lo, up, lb, ub, has_box, x, y, z, zb, out):  # pragma: no cover - compiled
    """Residuals and scales of the contract into ``out`` (8,).

    ``out = (r_p, s_p, r_d, s_d, r_g, s_g, x'Px, q'x)``. Matrices are CSC ``(ptr, ind, val)``
    with ``n`` columns (``P`` with its full symmetric pattern); an absent ``A``/``C`` has zero
    rows. ``y``/``z``/``zb`` of the right length (zeros when the solver gave none).
    """
    m_eq = b.shape[0]
    m_in = lo.shape[0]
    g = np.empty(n)          # P x
    ga = np.zeros(n)         # A'y
    gc = np.zeros(n)         # C'z
    ax = np.zeros(m_eq)
    cx = np.zeros(m_in)
    xpx = 0.0
    for j in range(n):
        s = 0.0
        for k in range(p_ptr[j], p_ptr[j + 1]):
            s += p_val[k] * x[p_ind[k]]
        g[j] = s              # (P x)_j by symmetry of P
        xpx += s * x[j]
        xj = x[j]
        t = 0.0
        for k in range(a_ptr[j], a_ptr[j + 1]):
            ax[a_ind[k]] += a_val[k] * xj
            t += a_val[k] * y[a_ind[k]]
        ga[j] = t
        t = 0.0
        for k in range(c_ptr[j], c_ptr[j + 1]):
            cx[c_ind[k]] += c_val[k] * xj
            t += c_val[k] * z[c_ind[k]]
        gc[j] = t
    qx = 0.0
    r_p = 0.0
    s_p = 0.0
    r_d = 0.0
    s_d = 0.0
    for j in range(n):
        qx += q[j] * x[j]
        zj = zb[j] if has_box else 0.0
        r = abs(g[j] + q[j] + ga[j] + gc[j] + zj)
        r_d = max(r_d, r)
        s_d = max(s_d, abs(g[j]), abs(q[j]), abs(ga[j]), abs(gc[j]), abs(zj),
                  abs(ga[j] + gc[j] + zj))
    by = 0.0
    for i in range(m_eq):
        r_p = max(r_p, abs(ax[i] - b[i]))
        s_p = max(s_p, abs(ax[i]), abs(b[i]))
        by += b[i] * y[i]
    zin = 0.0
    for i in range(m_in):
        v = cx[i]
        s_p = max(s_p, abs(v))
        r_p = max(r_p, v - up[i], lo[i] - v)
        zi = z[i]
        if zi > 0.0:
            if up[i] < np.inf:
                zin += up[i] * zi
            else:
                r_d = max(r_d, zi)
        elif zi < 0.0:
            if lo[i] > -np.inf:
                zin += lo[i] * zi
            else:
                r_d = max(r_d, -zi)
    zbox = 0.0
    if has_box:
        for j in range(n):
            v = x[j]
            s_p = max(s_p, abs(v))
            r_p = max(r_p, v - ub[j], lb[j] - v)
            zj = zb[j]
            if zj > 0.0:
                if ub[j] < np.inf:
                    zbox += ub[j] * zj
                else:
                    r_d = max(r_d, zj)
            elif zj < 0.0:
                if lb[j] > -np.inf:
                    zbox += lb[j] * zj
                else:
                    r_d = max(r_d, -zj)
    out[0] = r_p
    out[1] = s_p
    out[2] = r_d
    out[3] = s_d
    out[4] = abs(xpx + qx + by + zin + zbox)
    out[5] = max(abs(xpx), abs(qx), abs(by), abs(zin), abs(zbox))
    out[6] = xpx
    out[7] = qx
    # NaN anywhere (x, duals) makes every comparison false: report it as inf
    for k in range(6):
        if not out[k] == out[k]:
            out[k] = np.inf


_EMPTY_F = np.zeros(0)
_EMPTY_I = np.zeros(0, dtype=np.int64)


def csc_arrays(M: Any, n: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(indptr, indices, data)`` (int64, int64, float64) of a matrix with ``n`` columns; an
    absent matrix (``None``) gives a zero-row matrix."""
    if M is None:
        return np.zeros(n + 1, dtype=np.int64), _EMPTY_I, _EMPTY_F
    csc = sp.csc_matrix(M)
    return (csc.indptr.astype(np.int64), csc.indices.astype(np.int64),
            np.asarray(csc.data, dtype=np.float64))


def problem_residuals(prob: Any, x: np.ndarray, y: Optional[np.ndarray],
                      z: Optional[np.ndarray], z_box: Optional[np.ndarray]) -> np.ndarray:
    """Residual vector of :func:`kkt_residuals` for a :class:`QuadraticProgram` (not a hot path).

    Missing duals count as zeros (their residuals then show it).
    """
    n = prob.n
    out = np.empty(8)
    pp, pi, pv = csc_arrays(prob.P, n)
    ap, ai, av = csc_arrays(prob.A, n)
    cp, ci, cv = csc_arrays(prob.C, n)
    has_box = prob.lb is not None
    kkt_residuals(n, pp, pi, pv, np.asarray(prob.q, dtype=np.float64), ap, ai, av,
                  _EMPTY_F if prob.b is None else prob.b, cp, ci, cv,
                  _EMPTY_F if prob.l is None else prob.l, _EMPTY_F if prob.u is None else prob.u,
                  prob.lb if has_box else _EMPTY_F, prob.ub if has_box else _EMPTY_F, has_box,
                  np.asarray(x, dtype=np.float64),
                  np.zeros(prob.n_eq) if y is None else np.asarray(y, dtype=np.float64),
                  np.zeros(prob.n_in) if z is None else np.asarray(z, dtype=np.float64),
                  np.zeros(n) if z_box is None else np.asarray(z_box, dtype=np.float64), out)
    return out


#: relative tolerance of the convexity test (eigenvalue / Cholesky shift)
CONVEXITY_RTOL = 1e-9
#: largest n for which the convexity test factorises P densely
CONVEXITY_DENSE_MAX = 600


def is_convex(P: Any) -> bool:
    """Whether the symmetric ``P`` is positive semidefinite (to ``1e-9 * max|P|``).

    For ``n <= 600`` a Cholesky factorisation of ``P + 1e-9 max|P| I`` (``O(n^3)``, 10-50 us at the
    MPC's sizes; done at set-up and when ``P`` changes, never per solve). Larger (sparse) ``P``:
    the necessary conditions ``P_ii >= 0`` and ``P_ij^2 <= P_ii P_jj`` only, the solver's own
    report covers the rest.
    """
    n = P.shape[0]
    if n == 0:
        return True
    if n <= CONVEXITY_DENSE_MAX:
        dense = P.toarray() if sp.issparse(P) else np.asarray(P)
        scale = float(np.abs(dense).max())
        if scale == 0.0:
            return True
        try:
            np.linalg.cholesky(dense + (CONVEXITY_RTOL * scale) * np.eye(n))
        except np.linalg.LinAlgError:
            return False
        return True
    csc = sp.csc_matrix(P)
    d = csc.diagonal()
    scale = float(np.abs(csc.data).max()) if csc.nnz else 0.0
    tol = CONVEXITY_RTOL * max(scale, 1e-300)
    if (d < -tol).any():
        return False
    coo = csc.tocoo()
    dd = np.maximum(d, 0.0) + tol
    return bool(np.all(coo.data ** 2 <= dd[coo.row] * dd[coo.col] * (1 + 1e-12)))
