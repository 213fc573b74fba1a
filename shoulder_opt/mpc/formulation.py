"""The tracking-MPC quadratic program, in sparse (multiple-shooting) form.

Model. The platform rotation ``R`` evolves with the angular velocity ``omega`` (base frame) held
over each sample: ``R_{k+1} = expm([omega_k]x dt) R_k``. The QP is the linearisation of this
model along a nominal plan ``(Rbar_k, wbar_k)``: ``Rbar_0`` is the measured pose and
``Rbar_{k+1} = expm([wbar_k]x dt) Rbar_k`` (the previous solution shifted, or the reference's
angular velocity at the first call), so the nominal plan has no defects (real-time iteration).
With the perturbation ``R_k = expm([d_k]x) Rbar_k`` (base frame) and
``expm([w + u]x dt) ~ expm([J_l(wbar dt) u dt]x) expm([wbar dt]x)``:

    d_0 = 0,   d_{k+1} = A_k d_k + B_k (omega_k - wbar_k),
    A_k = expm([wbar_k]x dt),  B_k = J_l(wbar_k dt) dt.

Decision variables ``x = (d_1, ..., d_N, omega_0, ..., omega_{N-1})``, ``n = 6 N``.

Tracking error on SO(3): ``e_k = log(R_k Rref_k^T) ~ d_k + phi_k`` with
``phi_k = log(Rbar_k Rref_k^T)`` (base frame, first order in ``d_k``).

Cost: ``sum_{k=1..N} e_k' Q_k e_k + sum_k omega_k' R omega_k + sum_k (omega_k - omega_{k-1})'
S (omega_k - omega_{k-1})`` with ``omega_{-1}`` the previously applied command and ``Q_N`` the
terminal weight; ``P`` is constant, only ``q`` changes.

Constraints, rows of ``C`` (``l <= C x <= u``), all linearised at the nominal plan:

- leg rates ``J(Rbar_k) omega_k`` within ``[v_lo, v_hi]``, ``k = 0..N-1`` (exact at k = 0,
  since ``Rbar_0`` is the measured pose);
- strokes ``l(Rbar_k) + J(Rbar_k) d_k`` within ``[l_min, l_max]``, ``k = 1..N``;
- workspace ``theta(Rbar_k) + E(theta_k)^{-1} d_k`` within ``+-theta_max``, ``k = 1..N``;
- rate of change ``|omega_k - omega_{k-1}| <= dw`` (per component), ``k = 0..N-1``.

:class:`SparseMPCStructure` sets the sparsity pattern up once and then writes new values into
the preallocated CSC ``.data`` arrays at fixed index positions (no scipy.sparse construction
per step).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from shoulder_opt.mpc.so3 import euler_rate_inverse, exp_and_left_jacobian, log_batch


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


class SparseMPCStructure:
    """Fixed sparsity pattern and per-step value filling of the sparse tracking QP.

    Args:
        N: horizon (number of control intervals).
        Q, Q_terminal, R, S: diagonal weights, shape (3,) each ([1/rad^2], [s^2/rad^2]).
    """

    def __init__(self, N: int, Q: np.ndarray, Q_terminal: np.ndarray, R: np.ndarray, S: np.ndarray) -> None:
        self.N = N
        n_d = 3 * N
        self.n = 6 * N
        self.n_eq = 3 * N
        self.n_rate, self.n_stroke, self.n_ws, self.n_dw = 4 * N, 4 * N, 3 * N, 3 * N
        self.n_in = self.n_rate + self.n_stroke + self.n_ws + self.n_dw
        k = np.arange(N)
        iw = n_d + 3 * k  # column of omega_k
        idl = 3 * k  # column of d_{k+1}
        # ---- equality: d_{k+1} - A_k d_k - B_k omega_k = -B_k wbar_k
        er, ec = [np.arange(n_d)], [np.arange(n_d)]  # +I on d_{k+1}
        rA, cA = _block_entries(3 * k[1:], 3 * (k[1:] - 1), 3, 3)  # -A_k on d_k, k >= 1
        rB, cB = _block_entries(3 * k, iw, 3, 3)  # -B_k on omega_k
        rows = np.concatenate(er + [rA, rB])
        cols = np.concatenate(ec + [cA, cB])
        self.A, pos = _labelled((self.n_eq, self.n), rows, cols)
        self.A.data[pos[:n_d]] = 1.0
        self._posA = pos[n_d : n_d + rA.size]
        self._posB = pos[n_d + rA.size :]
        # ---- inequality rows
        o_st = self.n_rate
        o_ws = o_st + self.n_stroke
        o_dw = o_ws + self.n_ws
        r1, c1 = _block_entries(4 * k, iw, 4, 3)  # J_k omega_k
        r2, c2 = _block_entries(o_st + 4 * k, idl, 4, 3)  # J_{k+1} d_{k+1}
        r3, c3 = _block_entries(o_ws + 3 * k, idl, 3, 3)  # E^-1_{k+1} d_{k+1}
        r4, c4 = o_dw + np.arange(n_d), n_d + np.arange(n_d)  # +omega_k
        r5, c5 = o_dw + np.arange(3, n_d), n_d + np.arange(n_d - 3)  # -omega_{k-1}
        rows = np.concatenate((r1, r2, r3, r4, r5))
        cols = np.concatenate((c1, c2, c3, c4, c5))
        self.C, pos = _labelled((self.n_in, self.n), rows, cols)
        s = np.cumsum([0, r1.size, r2.size, r3.size, r4.size, r5.size])
        self._posJr, self._posJs, self._posE = pos[s[0] : s[1]], pos[s[1] : s[2]], pos[s[2] : s[3]]
        self.C.data[pos[s[3] : s[4]]] = 1.0
        self.C.data[pos[s[4] : s[5]]] = -1.0
        self.slices = {
            "rate": slice(0, o_st),
            "stroke": slice(o_st, o_ws),
            "workspace": slice(o_ws, o_dw),
            "omega_change": slice(o_dw, self.n_in),
        }
        # ---- cost: constant P
        Qd = np.tile(Q, N)
        Qd[-3:] = Q_terminal
        D = sp.eye(N, format="csc") - sp.eye(N, k=-1, format="csc")
        Pw = sp.kron(sp.eye(N), sp.diags(R)) + sp.kron(D.T @ D, sp.diags(S))
        self.P = sp.csc_matrix(2.0 * sp.block_diag((sp.diags(Qd), Pw)))
        self.P.sort_indices()
        self._Qd2 = 2.0 * Qd
        self._S2 = 2.0 * np.asarray(S, dtype=float)
        self.q = np.zeros(self.n)
        self.b = np.zeros(self.n_eq)
        self.l = np.zeros(self.n_in)
        self.u = np.zeros(self.n_in)

    def fill(self, Rbar0, wbar, Rref, dt, rate_lo, rate_hi, stroke, theta_max, dw, omega_prev, robot):
        """Write the values of one sample into ``A.data``, ``C.data``, ``q``, ``b``, ``l``, ``u``.

        Args:
            Rbar0: measured rotation (3, 3). wbar: nominal omega (N, 3) [rad/s].
            Rref: reference rotations (N + 1, 3, 3). dt [s].
            rate_lo, rate_hi: leg-rate bounds (4,) [m/s] (per leg). stroke: (l_min, l_max) [m].
            theta_max [rad]. dw: bound on each component of omega's change per sample [rad/s].
            omega_prev: previously applied omega (3,) [rad/s]. robot: HydraulicShoulder.
        Returns:
            ``(Rbar (N+1, 3, 3), theta_bar (N+1, 3), lengths_bar (N+1, 4), J_bar (N+1, 4, 3))``.
        """
        N = self.N
        Ak, Bk = exp_and_left_jacobian(wbar * dt)
        Bk *= dt
        Rbar = np.empty((N + 1, 3, 3))
        Rbar[0] = Rbar0
        for k in range(N):
            np.matmul(Ak[k], Rbar[k], out=Rbar[k + 1])
        legs = robot._legs(Rbar)
        lbar, Jbar = legs.lengths, legs.J
        from shoulder_opt.rotations import _angles_from_rotation_unchecked

        th = _angles_from_rotation_unchecked(Rbar)
        Minv = euler_rate_inverse(th[1:])
        phi = log_batch(Rbar[1:] @ np.swapaxes(Rref[1:], 1, 2))
        # matrices
        self.A.data[self._posA] = -Ak[1:].ravel()
        self.A.data[self._posB] = -Bk.ravel()
        self.C.data[self._posJr] = Jbar[:-1].ravel()
        self.C.data[self._posJs] = Jbar[1:].ravel()
        self.C.data[self._posE] = Minv.ravel()
        # vectors
        self.b[:] = -np.einsum("nij,nj->ni", Bk, wbar).ravel()
        n_d = 3 * N
        self.q[:n_d] = self._Qd2 * phi.ravel()
        self.q[n_d:] = 0.0
        self.q[n_d : n_d + 3] = -self._S2 * omega_prev
        sl = self.slices
        self.l[sl["rate"]] = np.tile(rate_lo, N)
        self.u[sl["rate"]] = np.tile(rate_hi, N)
        # stroke / workspace: never tighter than the current violation (keeps the QP feasible when
        # the measured pose is slightly outside; the tracking cost then pulls it back)
        l0, th0 = lbar[0], th[0]
        lo_l = np.minimum(stroke[0], l0 - 1e-4)
        hi_l = np.maximum(stroke[1], l0 + 1e-4)
        self.l[sl["stroke"]] = (lo_l - lbar[1:]).ravel()
        self.u[sl["stroke"]] = (hi_l - lbar[1:]).ravel()
        lo_t = np.minimum(-theta_max, th0 - 1e-4)
        hi_t = np.maximum(theta_max, th0 + 1e-4)
        self.l[sl["workspace"]] = (lo_t - th[1:]).ravel()
        self.u[sl["workspace"]] = (hi_t - th[1:]).ravel()
        dws = sl["omega_change"]
        self.l[dws] = -dw
        self.u[dws] = dw
        self.l[dws.start : dws.start + 3] += omega_prev
        self.u[dws.start : dws.start + 3] += omega_prev
        return Rbar, th, lbar, Jbar

    def predicted_rotations(self, x: np.ndarray, Rbar: np.ndarray) -> np.ndarray:
        """``expm([d_k]x) Rbar_k`` for the solution ``x``; k = 0..N. Shape (N+1, 3, 3)."""
        d = np.zeros((self.N + 1, 3))
        d[1:] = x[: 3 * self.N].reshape(self.N, 3)
        E, _ = exp_and_left_jacobian(d)
        return E @ Rbar

    def omega(self, x: np.ndarray) -> np.ndarray:
        """The planned angular velocities, shape (N, 3) [rad/s]."""
        return x[3 * self.N :].reshape(self.N, 3)
