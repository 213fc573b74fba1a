"""The tracking-MPC quadratic program: model, linearisation, sparse (multiple-shooting) form.

Model. The platform rotation ``R`` evolves with the angular velocity ``omega`` (base frame) held
over each sample: ``R_{k+1} = expm([omega_k]x dt) R_k``. The QP is the linearisation of this
model along a nominal plan ``(Rbar_k, wbar_k)``: ``Rbar_0`` is the measured pose and
``Rbar_{k+1} = expm([wbar_k]x dt) Rbar_k`` (the previous solution shifted, or the reference's
angular velocity at the first call), so the nominal plan has no defects (real-time iteration).
With the perturbation ``R_k = expm([d_k]x) Rbar_k`` (base frame) and
``expm([w + u]x dt) ~ expm([J_l(wbar dt) u dt]x) expm([wbar dt]x)``:

    d_0 = 0,   d_{k+1} = A_k d_k + B_k (omega_k - wbar_k),
    A_k = expm([wbar_k]x dt),  B_k = J_l(wbar_k dt) dt.

Tracking error on SO(3): ``e_k = log(R_k Rref_k^T) ~ d_k + phi_k`` with
``phi_k = log(Rbar_k Rref_k^T)`` (base frame, first order in ``d_k``).

Cost: ``sum_{k=1..N} e_k' Q_k e_k + sum_k omega_k' R omega_k + sum_k (omega_k - omega_{k-1})'
S (omega_k - omega_{k-1}) + sum_k (rho_1 s_k + rho_2 s_k^2)`` with ``omega_{-1}`` the previously
applied command, ``Q_N`` the terminal weight and ``s_k >= 0`` the constraint slacks below.

Constraints, all linearised at the nominal plan:

- hard: leg rates ``J(Rbar_k) omega_k`` within ``[v_lo, v_hi]``, ``k = 0..N-1`` (exact at k = 0,
  since ``Rbar_0`` is the measured pose) and the rate of change ``|omega_k - omega_{k-1}| <= dw``
  (per component): they are what the valves and the actuators can do, and a command violating
  them would not be realised;
- soft: strokes ``l(Rbar_k) + J(Rbar_k) d_k`` within ``[l_min - s^l_k, l_max + s^l_k]`` and the
  workspace ``theta(Rbar_k) + E(theta_k)^{-1} d_k`` within ``+-(theta_max + s^w_k)``,
  ``k = 1..N``, with one slack per sample and kind (``s^l_k`` [m], ``s^w_k`` [rad]: the largest
  violation of that sample), L1 weight ``rho_1`` plus quadratic ``rho_2`` (keeps ``P`` positive
  definite).

How the soft limits are used (measured, see the MPC tests): an L1 weight large enough to be an
exact penalty in every case (it must exceed the multipliers, ~1e4 per rad when an unreachable
reference pulls the platform against the boundary) makes the first-order solvers slow (OSQP
~10x more iterations) and sometimes fail; a small one lets the tracking cost trade workspace
violation for tracking (0.01 rad with a stuck leg). So the controller solves the *hard* QP first
(no slack variables: pinning slacks to ``[0, 0]`` in one shared QP costs OSQP 4x the
iterations), and only when that is infeasible or fails (a pose already outside, a stuck leg at
the boundary, a plan change the rate bounds cannot absorb) fills and solves the *soft* QP on a
second persistent handle (slacks ``>= 0``, ``rho_1`` = 1e4 per m / 1e3 per rad), which keeps the
problem feasible and the violation as small as the hard rate bounds allow.

:func:`shoulder_opt.mpc.linearisation.linearise` computes the nominal plan quantities shared by
both forms.
:class:`SparseMPCStructure` (variables ``x = (d_1..d_N, omega_0..omega_{N-1}, s^l, s^w)``,
``n = 8 N``) sets the sparsity pattern up once and then writes new values into the
preallocated CSC ``.data`` arrays at fixed index positions (no scipy.sparse construction per
step). The condensed form is in :mod:`shoulder_opt.mpc.condensed`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp

from shoulder_opt.mpc.linearisation import Linearisation
from shoulder_opt.mpc.problem import MPCSettings

INF = np.inf


def _labelled(shape, rows: np.ndarray, cols: np.ndarray) -> tuple[sp.csc_matrix, np.ndarray]:
    """CSC matrix with the given entry positions (in the given order) and the index of each
    entry in the CSC ``data`` array."""
    nnz = rows.size
    M = sp.coo_matrix((np.arange(1, nnz + 1, dtype=float), (rows, cols)), shape=shape).tocsc()
    M.sort_indices()
    pos = np.empty(nnz, dtype=np.int64)
    pos[M.data.astype(np.int64) - 1] = np.arange(nnz)
    M.data = np.zeros(nnz)
    return M, pos


def _block_entries(row0: np.ndarray, col0: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Entry positions of dense (h, w) blocks with top-left corners ``(row0[k], col0[k])``,
    ordered block by block, row-major inside each block."""
    r = row0[:, None, None] + np.arange(h)[None, :, None] + np.zeros((1, 1, w), dtype=np.int64)
    c = col0[:, None, None] + np.zeros((1, h, 1), dtype=np.int64) + np.arange(w)[None, None, :]
    return r.ravel(), c.ravel()


def shift_index(widths: Sequence[int], N: int) -> np.ndarray:
    """Index ``i`` with ``v[i]`` = ``v`` advanced by one sample, for a vector made of blocks of
    ``N`` samples of ``widths[b]`` entries each (sample-major inside each block); the last
    sample is repeated. Used to warm start the duals of the next sample's QP."""
    out, o = [], 0
    k = np.minimum(np.arange(N) + 1, N - 1)
    for w in widths:
        out.append((o + w * k[:, None] + np.arange(w)[None, :]).ravel())
        o += w * N
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


def penalty_of(settings: MPCSettings, soft: bool) -> tuple[float, float, float, float] | None:
    """``(rho_1 stroke [1/m], rho_1 workspace [1/rad], rho_2 stroke [1/m^2], rho_2 workspace
    [1/rad^2])`` of the slacks of the soft QP, None for the hard QP (no slacks)."""
    p = settings.problem
    return p.constraint_penalty + p.constraint_penalty_quadratic if soft else None


class ConstraintRows:
    """Row layout of ``C`` shared by both forms (N samples); ``soft`` adds the slack rows.

    Keeps the sample-independent limits of ``settings``: strokes ``(l_min, l_max)`` [m], the
    workspace half-width ``theta_max`` [rad] and the bound ``dw`` on each component of omega's
    change per sample [rad/s].
    """

    def __init__(self, settings: MPCSettings, soft: bool) -> None:
        self.soft = soft
        self.N = N = settings.horizon
        self.stroke, self.theta_max, self.dw = settings.stroke, settings.theta_max, settings.dw
        sizes: tuple[tuple[str, int], ...]
        if soft:
            sizes = (
                ("rate", 4),
                ("stroke_lo", 4),
                ("stroke_hi", 4),
                ("workspace_lo", 3),
                ("workspace_hi", 3),
                ("omega_change", 3),
                ("slack", 2),
            )
        else:
            sizes = (("rate", 4), ("stroke", 4), ("workspace", 3), ("omega_change", 3))
        self.slices, o = {}, 0
        for name, w in sizes:
            self.slices[name] = slice(o, o + w * N)
            o += w * N
        self.n_in = o
        # the slack rows are (s^l_1..N, s^w_1..N): two blocks of width 1
        self.shift = shift_index([w for name, w in sizes if name != "slack"] + ([1, 1] if soft else []), N)
        sl = self.slices
        lo, hi = ("stroke_lo", "stroke_hi") if soft else ("stroke", "stroke")
        wlo, whi = ("workspace_lo", "workspace_hi") if soft else ("workspace", "workspace")
        self._st, self._ws = (sl[lo], sl[hi]), (sl[wlo], sl[whi])

    def constant_bounds(self, l: np.ndarray, u: np.ndarray) -> None:
        if not self.soft:
            return
        sl = self.slices
        u[sl["stroke_lo"]] = INF
        l[sl["stroke_hi"]] = -INF
        u[sl["workspace_lo"]] = INF
        l[sl["workspace_hi"]] = -INF
        l[sl["slack"]], u[sl["slack"]] = 0.0, INF

    def fill_bounds(
        self, l: np.ndarray, u: np.ndarray, lin: Linearisation, limits: tuple, offsets: tuple | None = None
    ) -> None:
        """State-independent parts of ``l``/``u``, written in place. ``limits = (rate_lo, rate_hi,
        omega_prev)``: per-leg rate bounds (4,) [m/s] and the previously applied command (3,)
        [rad/s]; ``offsets = (stroke (N, 4), workspace (N, 3))`` are added to the state rows'
        right-hand sides (condensed form: ``J G wbar``, ``E^-1 G wbar``)."""
        sl, N = self.slices, self.N
        rate_lo, rate_hi, omega_prev = limits
        stroke, theta_max, dw = self.stroke, self.theta_max, self.dw
        l[sl["rate"]].reshape(N, 4)[:] = rate_lo
        u[sl["rate"]].reshape(N, 4)[:] = rate_hi
        (s_lo, s_hi), (w_lo, w_hi) = self._st, self._ws
        lb, ub = l[s_lo].reshape(N, 4), u[s_hi].reshape(N, 4)
        np.subtract(stroke[0], lin.lengths[1:], out=lb)
        np.subtract(stroke[1], lin.lengths[1:], out=ub)
        tl, tu = l[w_lo].reshape(N, 3), u[w_hi].reshape(N, 3)
        np.subtract(-theta_max, lin.theta[1:], out=tl)
        np.subtract(theta_max, lin.theta[1:], out=tu)
        if offsets is not None:
            lb += offsets[0]
            ub += offsets[0]
            tl += offsets[1]
            tu += offsets[1]
        dws = sl["omega_change"]
        l[dws], u[dws] = -dw, dw
        l[dws.start : dws.start + 3] += omega_prev
        u[dws.start : dws.start + 3] += omega_prev


class MPCStructure:
    """What both forms of the tracking QP share: the constraint rows, the bound vectors ``l``,
    ``u`` (with the sample-independent entries set), ``q`` and the stacked tracking weights.

    Args:
        settings: the horizon ``N``, the diagonal weights ``Q, Q_terminal, R, S`` (3,) each
            ([1/rad^2], [s^2/rad^2]) and the limits.
        soft: the soft QP (slacks weighted by :func:`penalty_of`) instead of the hard one.
        n, n_eq: the number of variables and of equality rows.
    """

    formulation = ""

    def __init__(self, settings: MPCSettings, soft: bool, n: int, n_eq: int) -> None:
        self.N = N = settings.horizon
        self.soft, self.n, self.n_eq = soft, n, n_eq
        self.penalty = penalty_of(settings, soft)
        self.rows = rows = ConstraintRows(settings, soft)
        self.slices = rows.slices
        self.Qd = np.tile(settings.Q, N)  # (3 N,) [1/rad^2], the terminal weight last
        self.Qd[-3:] = settings.Q_terminal
        self._Qd2 = 2.0 * self.Qd
        self._S2 = 2.0 * np.asarray(settings.S, dtype=float)
        self.q = np.zeros(n)
        self.l = np.zeros(rows.n_in)
        self.u = np.zeros(rows.n_in)
        rows.constant_bounds(self.l, self.u)


class SparseMPCStructure(MPCStructure):
    """Fixed sparsity pattern and per-step value filling of the sparse tracking QP (arguments of
    :class:`MPCStructure`)."""

    formulation = "sparse"

    def __init__(self, settings: MPCSettings, soft: bool = False) -> None:
        N = settings.horizon
        super().__init__(settings, soft, (8 if soft else 6) * N, 3 * N)
        R, S, penalty = settings.R, settings.S, self.penalty
        n_d = 3 * N
        k = np.arange(N)
        iw = n_d + 3 * k  # column of omega_k
        idl = 3 * k  # column of d_{k+1}
        isl, isw = 6 * N + k, 7 * N + k  # slack columns
        # ---- equality: d_{k+1} - A_k d_k - B_k omega_k = -B_k wbar_k
        rA, cA = _block_entries(3 * k[1:], 3 * (k[1:] - 1), 3, 3)  # -A_k on d_k, k >= 1
        rB, cB = _block_entries(3 * k, iw, 3, 3)  # -B_k on omega_k
        self.A, pos = _labelled(
            (self.n_eq, self.n), np.concatenate((np.arange(n_d), rA, rB)), np.concatenate((np.arange(n_d), cA, cB))
        )
        self.A.data[pos[:n_d]] = 1.0
        self._posA = pos[n_d : n_d + rA.size]
        self._posB = pos[n_d + rA.size :]
        # ---- inequality rows
        rows, sl = self.rows, self.slices
        o = {key: s.start for key, s in sl.items()}
        st_rows = ("stroke_lo", "stroke_hi") if soft else ("stroke",)
        ws_rows = ("workspace_lo", "workspace_hi") if soft else ("workspace",)
        blocks = (
            [_block_entries(o["rate"] + 4 * k, iw, 4, 3)]  # J_k omega_k
            + [_block_entries(o[r] + 4 * k, idl, 4, 3) for r in st_rows]  # J_{k+1} d_{k+1}
            + [_block_entries(o[r] + 3 * k, idl, 3, 3) for r in ws_rows]
        )  # E^-1_{k+1} d_{k+1}
        e4, e3 = np.repeat(k, 4), np.repeat(k, 3)
        ones = [  # (rows, cols, value)
            (o["omega_change"] + np.arange(n_d), n_d + np.arange(n_d), 1.0),
            (o["omega_change"] + np.arange(3, n_d), n_d + np.arange(n_d - 3), -1.0),
        ]
        if soft:
            ones += [
                (o["stroke_lo"] + np.arange(4 * N), isl[e4], 1.0),
                (o["stroke_hi"] + np.arange(4 * N), isl[e4], -1.0),
                (o["workspace_lo"] + np.arange(3 * N), isw[e3], 1.0),
                (o["workspace_hi"] + np.arange(3 * N), isw[e3], -1.0),
                (o["slack"] + np.arange(2 * N), 6 * N + np.arange(2 * N), 1.0),
            ]
        r_all = np.concatenate([b[0] for b in blocks] + [c[0] for c in ones])
        c_all = np.concatenate([b[1] for b in blocks] + [c[1] for c in ones])
        self.C, pos = _labelled((rows.n_in, self.n), r_all, c_all)
        cut = np.cumsum([0] + [b[0].size for b in blocks])
        p = [pos[cut[i] : cut[i + 1]] for i in range(len(blocks))]
        ns = len(st_rows)
        self._posJr, self._posJs, self._posE = p[0], np.concatenate(p[1 : 1 + ns]), np.concatenate(p[1 + ns :])
        self._dup = ns
        start = cut[-1]
        for r, _, v in ones:
            self.C.data[pos[start : start + r.size]] = v
            start += r.size
        # one scatter per matrix and sample: C.data[_dstC] = concat(J_0..J_N, Minv_1..Minv_N)[_srcC]
        # (rate rows take J_0..J_{N-1}, stroke rows J_1..J_N, workspace rows Minv_1..Minv_N;
        # the soft form has each state row twice) and A.data[_dstA] = -concat(A_1..A_{N-1}, B)
        nJ = 12 * N
        src_st, src_ws = np.arange(12, nJ + 12), nJ + 12 + np.arange(9 * N)
        self._dstC = np.concatenate((self._posJr, self._posJs, self._posE))
        self._srcC = np.concatenate((np.arange(nJ),) + (src_st,) * ns + (src_ws,) * ns)
        self._dstA = np.concatenate((self._posA, self._posB))
        self._shift_y = shift_index([3], N)
        self._shift_z = rows.shift
        # ---- cost: constant P
        D = sp.eye(N, format="csc") - sp.eye(N, k=-1, format="csc")
        Pw = sp.kron(sp.eye(N), sp.diags(R)) + sp.kron(D.T @ D, sp.diags(S))
        diag = [sp.diags(self.Qd), Pw]
        if penalty is not None:
            diag.append(sp.diags(np.concatenate((np.full(N, penalty[2]), np.full(N, penalty[3])))))
        self.P = sp.csc_matrix(2.0 * sp.block_diag(diag))
        self.P.sort_indices()
        self._S2m = -self._S2
        if penalty is not None:
            self.q[6 * N : 7 * N], self.q[7 * N :] = penalty[0], penalty[1]
        self.b = np.zeros(self.n_eq)
        self._b3 = self.b.reshape(N, 3, 1)
        self.matrices = ("A", "C")  # the matrices whose values change per sample

    def fill(self, lin: Linearisation, limits: tuple) -> None:
        """Write the values of one sample into ``A.data``, ``C.data``, ``q``, ``b``, ``l``, ``u``.

        ``limits = (rate_lo, rate_hi, omega_prev)``: per-leg rate bounds (4,) [m/s] and the
        previously applied command (3,) [rad/s] (the other limits are the settings'). All writes
        go to fixed positions of the preallocated arrays (index maps built in ``__init__``).
        """
        N = self.N
        self.A.data[self._dstA] = -np.concatenate((lin.A[1:].reshape(-1), lin.B.reshape(-1)))
        self.C.data[self._dstC] = np.concatenate((lin.J.reshape(-1), lin.Minv.reshape(-1)))[self._srcC]
        np.matmul(lin.B, lin.wbar[:, :, None], out=self._b3)
        np.negative(self.b, out=self.b)
        n_d = 3 * N
        np.multiply(self._Qd2, lin.phi.reshape(-1), out=self.q[:n_d])
        np.multiply(self._S2m, limits[2], out=self.q[n_d : n_d + 3])
        self.rows.fill_bounds(self.l, self.u, lin, limits)

    def start(self, lin: Linearisation) -> np.ndarray:
        """Warm start at the nominal plan (d = 0, omega = wbar, no slack). Shape (n,)."""
        x = np.zeros(self.n)
        x[3 * self.N : 6 * self.N] = lin.wbar.ravel()
        return x

    def shift_duals(self, y: np.ndarray | None, z: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """Duals ``(y, z)`` of this sample's solution advanced by one sample (warm start of the
        next QP, whose sample k is this one's k + 1); ``y`` None when there are no equalities."""
        return (y[self._shift_y] if y is not None else None), z[self._shift_z]

    def deviations(self, x: np.ndarray, lin: Linearisation) -> np.ndarray:
        """``d_1..d_N`` of the solution ``x``. Shape (N, 3) [rad]."""
        return x[: 3 * self.N].reshape(self.N, 3)

    def omega(self, x: np.ndarray) -> np.ndarray:
        """The planned angular velocities, shape (N, 3) [rad/s]."""
        return x[3 * self.N : 6 * self.N].reshape(self.N, 3)

    def slacks(self, x: np.ndarray) -> np.ndarray:
        """Largest stroke [m] and workspace [rad] violation per sample of the plan, shape (N, 2)."""
        if not self.soft:
            return np.zeros((self.N, 2))
        return x[6 * self.N :].reshape(2, self.N).T
