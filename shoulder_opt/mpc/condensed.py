"""The tracking-MPC QP in condensed form: omega over the horizon (and the slacks) only.

Same model, cost and constraints as :mod:`shoulder_opt.mpc.formulation`; the state deviations
are eliminated through the linearised dynamics, ``d = G (omega - wbar)`` with ``G`` (3N, 3N)
block lower triangular, ``G[k, j] = A_k A_{k-1} ... A_{j+1} B_j`` (block of ``d_{k+1}`` on
``omega_j``). Variables ``x = (omega_0..omega_{N-1}, s^l_1..s^l_N, s^w_1..s^w_N)``, ``n = 5 N``,
no equality constraints, dense ``P`` (changes every sample through ``G``) and dense ``C``:

    P = blockdiag(2 G' Q G + P_omega, 2 rho_2),  q_omega = 2 G' Q (phi - G wbar) + q_prev,
    stroke rows  J G omega -+ s^l  vs  l_min/max - lbar + J G wbar,
    workspace rows  E^-1 G omega -+ s^w  vs  -+theta_max - theta_bar + E^-1 G wbar.

Dense solvers (ProxQP dense, DAQP, quadprog, qpOASES) work on this form directly; see
``benchmarks/results/control_loop.md`` for which form wins with which backend.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from shoulder_opt.mpc.formulation import MPCStructure
from shoulder_opt.mpc.linearisation import Linearisation
from shoulder_opt.mpc.problem import MPCSettings


class CondensedMPCStructure(MPCStructure):
    """Dense condensed tracking QP; same interface as :class:`~shoulder_opt.mpc.formulation.SparseMPCStructure`."""

    formulation = "condensed"

    def __init__(self, settings: MPCSettings, soft: bool = False) -> None:
        N = settings.horizon
        super().__init__(settings, soft, (5 if soft else 3) * N, 0)
        R, S, penalty = settings.R, settings.S, self.penalty
        n_w = 3 * N
        self.A = self.b = None
        rows, sl = self.rows, self.slices
        D = np.eye(N) - np.eye(N, k=-1)
        self._Pw = 2.0 * (np.kron(np.eye(N), np.diag(R)) + np.kron(D.T @ D, np.diag(S)))
        self.P = np.zeros((self.n, self.n))
        self.C = np.zeros((rows.n_in, self.n))
        k = np.arange(N)
        C = self.C
        dw = sl["omega_change"]
        C[dw, :n_w] = (sp.eye(n_w) - sp.eye(n_w, k=-3)).toarray()
        self._st: tuple[str, ...]
        self._ws: tuple[str, ...]
        if penalty is not None:
            rho1l, rho1w, rho2l, rho2w = penalty
            self.P[n_w:, n_w:] = 2.0 * np.diag(np.concatenate((np.full(N, rho2l), np.full(N, rho2w))))
            self.q[n_w : n_w + N], self.q[n_w + N :] = rho1l, rho1w
            e4, e3 = np.repeat(k, 4), np.repeat(k, 3)
            C[sl["stroke_lo"].start + np.arange(4 * N), n_w + e4] = 1.0
            C[sl["stroke_hi"].start + np.arange(4 * N), n_w + e4] = -1.0
            C[sl["workspace_lo"].start + np.arange(3 * N), n_w + N + e3] = 1.0
            C[sl["workspace_hi"].start + np.arange(3 * N), n_w + N + e3] = -1.0
            C[sl["slack"], n_w:] = np.eye(2 * N)
            self._st, self._ws = ("stroke_lo", "stroke_hi"), ("workspace_lo", "workspace_hi")
        else:
            self._st, self._ws = ("stroke",), ("workspace",)
        # block-diagonal positions of J_k on omega_k in the rate rows
        r = sl["rate"].start + 4 * k[:, None, None] + np.arange(4)[None, :, None] + np.zeros((1, 1, 3), int)
        c = 3 * k[:, None, None] + np.zeros((1, 4, 1), int) + np.arange(3)[None, None, :]
        self._rate_idx = (r.ravel(), c.ravel())
        self._G = np.zeros((N, 3, N, 3))
        self.matrices = ("P", "C")

    def _gamma(self, lin: Linearisation) -> np.ndarray:
        G, N = self._G, self.N
        G[0, :, 0] = lin.B[0]
        for k in range(1, N):
            G[k, :, :k] = np.einsum("ab,bjc->ajc", lin.A[k], G[k - 1, :, :k])
            G[k, :, k] = lin.B[k]
        return G.reshape(3 * N, 3 * N)

    def fill(self, lin: Linearisation, limits: tuple) -> None:
        """Write the values of one sample into ``P``, ``q``, ``C``, ``l``, ``u`` (see the sparse form)."""
        N, n_w = self.N, 3 * self.N
        G = self._gamma(lin)
        c = G @ lin.wbar.ravel()
        QG = self._Qd2[:, None] * G
        self.P[:n_w, :n_w] = G.T @ QG + self._Pw
        self.q[:n_w] = QG.T @ (lin.phi.ravel() - c)
        self.q[:3] -= self._S2 * limits[2]
        G3 = G.reshape(N, 3, n_w)
        JG = np.matmul(lin.J[1:], G3).reshape(4 * N, n_w)
        MG = np.matmul(lin.Minv, G3).reshape(3 * N, n_w)
        sl, C = self.slices, self.C
        C[self._rate_idx] = lin.J[:-1].ravel()
        for r in self._st:
            C[sl[r], :n_w] = JG
        for r in self._ws:
            C[sl[r], :n_w] = MG
        c3 = c.reshape(N, 3)
        offsets = (np.einsum("kab,kb->ka", lin.J[1:], c3), np.einsum("kab,kb->ka", lin.Minv, c3))
        self.rows.fill_bounds(self.l, self.u, lin, limits, offsets)

    def start(self, lin: Linearisation) -> np.ndarray:
        x = np.zeros(self.n)
        x[: 3 * self.N] = lin.wbar.ravel()
        return x

    def shift_duals(self, y: np.ndarray | None, z: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """Duals of the rows of ``C`` advanced by one sample (no equalities in this form)."""
        return None, z[self.rows.shift]

    def deviations(self, x: np.ndarray, lin: Linearisation) -> np.ndarray:
        G = self._G.reshape(3 * self.N, 3 * self.N)
        return (G @ (x[: 3 * self.N] - lin.wbar.ravel())).reshape(self.N, 3)

    def omega(self, x: np.ndarray) -> np.ndarray:
        return x[: 3 * self.N].reshape(self.N, 3)

    def slacks(self, x: np.ndarray) -> np.ndarray:
        if not self.soft:
            return np.zeros((self.N, 2))
        return x[3 * self.N :].reshape(2, self.N).T
