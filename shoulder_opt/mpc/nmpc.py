"""Nonlinear MPC with CasADi ``Opti`` (ipopt): the accuracy reference of :class:`TrackingMPC`.

Same model, constraints and weights as the QP-based MPC, without linearisation: multiple
shooting on rotation matrices, ``R_{k+1} = expm([omega_k]x dt) R_k`` (Rodrigues),
leg lengths ``|R_k m_i - a_i|`` within the stroke, leg rates ``(c_i x s_i) . omega_k`` within the
valve bounds, ZYX angles of ``R_k`` within the workspace box, ``|omega_k - omega_{k-1}| <= dw``.
Tracking cost ``sum q/2 |R_k - Rref_k|_F^2`` (equal to ``q |log(R Rref^T)|^2`` to second order;
the per-axis weights of the QP are replaced by their mean: the Frobenius error is isotropic).
Warm started from the previous solution shifted by one sample.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from shoulder_opt.errors import ControlError
from shoulder_opt.mpc._common import MPCSettings, check_step_input, make_settings
from shoulder_opt.mpc.result import MPCStatus, MPCStep
from shoulder_opt import so3

__all__ = ["NonlinearMPC"]


def _expm(w):
    th2 = ca.dot(w, w)
    th = ca.sqrt(th2 + 1e-16)
    a = ca.if_else(th2 < 1e-10, 1 - th2 / 6, ca.sin(th) / th)
    b = ca.if_else(th2 < 1e-10, 0.5 - th2 / 24, (1 - ca.cos(th)) / (th * th))
    S = ca.skew(w)
    return ca.DM.eye(3) + a * S + b * (S @ S)


class NonlinearMPC:
    """CasADi/ipopt NMPC with the interface of :class:`TrackingMPC` (``step``, ``reset``,
    ``set_leg_failure``). Arguments as :class:`TrackingMPC`, plus ``solver`` (``"ipopt"`` or
    ``"fatrop"``), ``max_iter`` and ``tol`` of the NLP solver."""

    def __init__(self, robot, horizon: int = 20, dt: float = 0.01, solver: str = "ipopt", leg_rate_limit=None,
                 actuators=None, tracking_weight=1e3, terminal_weight=None, input_weight=1e-3,
                 input_change_weight=1e-1, max_angular_acceleration=50.0, workspace_margin=1e-3,
                 stroke_margin=1e-4, leg_rate_margin=0.02, clip_reference: bool = True, max_iter: int = 100,
                 tol: float = 1e-8) -> None:
        self.settings: MPCSettings = make_settings(
            robot, horizon, dt, leg_rate_limit, actuators, tracking_weight, terminal_weight, input_weight,
            input_change_weight, max_angular_acceleration, workspace_margin, stroke_margin, leg_rate_margin)
        if solver not in ("ipopt", "fatrop"):
            raise ControlError(f"solver must be 'ipopt' or 'fatrop', got {solver!r}")
        if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
            raise ControlError(f"max_iter must be a positive integer, got {max_iter!r}")
        self.robot, self.solver_name = robot, solver
        self.horizon, self.dt = self.settings.horizon, self.settings.dt
        self.clip_reference = bool(clip_reference)
        s, N = self.settings, self.horizon
        g = robot.geometry
        a_pts, m_pts = np.array(g.base_points), np.array(g.moving_points)
        opti = ca.Opti()
        X = [opti.variable(3, 3) for _ in range(N + 1)]
        W = opti.variable(3, N)
        p_R0 = opti.parameter(3, 3)
        p_ref = [opti.parameter(3, 3) for _ in range(N + 1)]
        p_wprev = opti.parameter(3)
        p_lo, p_hi = opti.parameter(4), opti.parameter(4)
        opti.subject_to(ca.vec(X[0]) == ca.vec(p_R0))
        qbar = float(np.mean(s.Q)) / 2
        qN = float(np.mean(s.Q_terminal)) / 2
        cost = 0
        lmin, lmax = s.stroke
        for k in range(N):
            w = W[:, k]
            opti.subject_to(ca.vec(X[k + 1]) == ca.vec(_expm(w * s.dt) @ X[k]))
            Rk = X[k]
            for i in range(4):
                c = Rk @ m_pts[i]
                L = c - a_pts[i]
                rate = ca.dot(ca.cross(c, L), w) / ca.norm_2(L)
                opti.subject_to(opti.bounded(p_lo[i], rate, p_hi[i]))
            wprev = p_wprev if k == 0 else W[:, k - 1]
            opti.subject_to(opti.bounded(-s.dw, w - wprev, s.dw))
            cost += ca.dot(s.R * w, w) + ca.dot(s.S * (w - wprev), w - wprev)
        for k in range(1, N + 1):
            Rk = X[k]
            E = Rk - p_ref[k]
            cost += (qN if k == N else qbar) * ca.sumsqr(E)
            for i in range(4):
                opti.subject_to(opti.bounded(lmin, ca.norm_2(Rk @ m_pts[i] - a_pts[i]), lmax))
            tm = s.theta_max
            opti.subject_to(opti.bounded(-np.sin(tm), Rk[2, 0], np.sin(tm)))  # theta_y = -asin(R31)
            opti.subject_to(opti.bounded(-tm, ca.atan2(Rk[2, 1], Rk[2, 2]), tm))
            opti.subject_to(opti.bounded(-tm, ca.atan2(Rk[1, 0], Rk[0, 0]), tm))
        opti.minimize(cost)
        if solver == "ipopt":
            opti.solver("ipopt", {"print_time": False, "expand": True, "ipopt.print_level": 0, "ipopt.sb": "yes"},
                        {"max_iter": max_iter, "tol": tol, "acceptable_tol": 1e-6})
        else:
            opti.solver("fatrop", {"print_time": False, "structure_detection": "auto", "expand": True,
                                   "fatrop.print_level": 0}, )
        self._opti, self._X, self._W = opti, X, W
        self._p = (p_R0, p_ref, p_wprev, p_lo, p_hi)
        self._rate_lo, self._rate_hi = s.rate_lo.copy(), s.rate_hi.copy()
        self.failed_legs: dict[int, str] = {}
        self.reset()

    def reset(self) -> None:
        """Forget the previous solution (warm start) and command."""
        self._plan = None
        self._Xs = None
        self._omega_prev = np.zeros(3)

    def set_leg_failure(self, leg: int, mode: str | None) -> None:
        """As :meth:`TrackingMPC.set_leg_failure` ('stuck': rate bound [0, 0], 'limp': none)."""
        from shoulder_opt.mpc.qp_mpc import TrackingMPC

        TrackingMPC.set_leg_failure(self, leg, mode)
        self._rate_lo = np.where(np.isinf(self._rate_lo), -1e3, self._rate_lo)
        self._rate_hi = np.where(np.isinf(self._rate_hi), 1e3, self._rate_hi)

    def step(self, angles, reference) -> MPCStep:
        """One sample, see :meth:`TrackingMPC.step`."""
        t0 = time.perf_counter()
        N = self.horizon
        a, r = check_step_input(angles, reference, N)
        lim = self.settings.theta_max
        clipped = bool(self.clip_reference and np.any(np.abs(r) > lim))
        if clipped:
            r = np.clip(r, -lim, lim)
        R0 = so3.rotations_batch(a[None])[0]
        Rref = so3.rotations_batch(r)
        opti = self._opti
        p_R0, p_ref, p_wprev, p_lo, p_hi = self._p
        opti.set_value(p_R0, R0)
        for k in range(N + 1):
            opti.set_value(p_ref[k], Rref[k])
        opti.set_value(p_wprev, self._omega_prev)
        opti.set_value(p_lo, self._rate_lo)
        opti.set_value(p_hi, self._rate_hi)
        if self._plan is not None:
            Wg = np.vstack((self._plan[1:], self._plan[-1:]))
            Xg = list(self._Xs[1:]) + [self._Xs[-1]]
            Xg[0] = R0
        else:
            Wg = np.zeros((N, 3))
            Xg = [R0] + list(Rref[1:])
        opti.set_initial(self._W, Wg.T)
        for k in range(N + 1):
            opti.set_initial(self._X[k], Xg[k])
        tq = time.perf_counter()
        try:
            sol = opti.solve()
            ok, stats = True, opti.stats()
        except RuntimeError:
            ok, stats, sol = False, opti.stats(), None
        qp_time = time.perf_counter() - tq
        status_text = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", 0))
        J0 = self.robot._legs(R0[None]).J[0]
        if not ok:
            omega = np.zeros(3)
            status = MPCStatus.FALLBACK_ZERO
            if self._plan is not None and len(self._plan) > 1:
                omega = self._plan[1].copy()
                ld = J0 @ omega
                with np.errstate(divide="ignore", invalid="ignore"):
                    ratio = np.where(ld > 0, ld / self._rate_hi, np.where(ld < 0, ld / self._rate_lo, 0.0))
                omega = omega / max(1.0, float(np.nanmax(ratio)))
                status = MPCStatus.FALLBACK_PREVIOUS_PLAN
                self._plan = self._plan[1:]
            else:
                self._plan = None
            self._omega_prev = omega
            pred = np.tile(a, (N + 1, 1))
            return MPCStep(omega, J0 @ omega, status, status_text, pred, np.zeros((N, 3)),
                           time.perf_counter() - t0, qp_time, iters, clipped)
        Wv = np.asarray(sol.value(self._W)).reshape(3, N).T
        Xs = np.array([np.asarray(sol.value(x)) for x in self._X])
        self._plan, self._Xs, self._omega_prev = Wv, Xs, Wv[0].copy()
        status = MPCStatus.SOLVED if status_text == "Solve_Succeeded" else MPCStatus.SOLVED_INACCURATE
        omega = Wv[0].copy()
        return MPCStep(omega, J0 @ omega, status, status_text, so3.angles_batch(Xs), Wv,
                       time.perf_counter() - t0, qp_time, iters, clipped, solver=self.solver_name)
