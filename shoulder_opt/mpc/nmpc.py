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
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from shoulder_opt import so3
from shoulder_opt.errors import ControlError
from shoulder_opt.kinematics import HydraulicShoulder, legs
from shoulder_opt.mpc.controller import MPCController
from shoulder_opt.mpc.problem import TrackingProblem
from shoulder_opt.mpc.result import MPCStatus, MPCStep

__all__ = ["NonlinearMPC"]


def _expm(w):
    th2 = ca.dot(w, w)
    th = ca.sqrt(th2 + 1e-16)
    a = ca.if_else(th2 < 1e-10, 1 - th2 / 6, ca.sin(th) / th)
    b = ca.if_else(th2 < 1e-10, 0.5 - th2 / 24, (1 - ca.cos(th)) / (th * th))
    S = ca.skew(w)
    return ca.DM.eye(3) + a * S + b * (S @ S)


#: ipopt options used unless ``solver_settings`` overrides them
IPOPT_DEFAULTS = {"max_iter": 100, "tol": 1e-8, "acceptable_tol": 1e-6}


class NonlinearMPC(MPCController):
    """CasADi/ipopt NMPC with the interface of :class:`TrackingMPC` (``step``, ``reset``,
    ``set_leg_failure``).

    Args:
        robot: :class:`~shoulder_opt.kinematics.HydraulicShoulder`.
        problem: the :class:`~shoulder_opt.mpc.TrackingProblem` (None: ``TrackingProblem()``); its
            soft-constraint settings do not apply (the NLP keeps every limit hard).
        solver: ``"ipopt"`` or ``"fatrop"``.
        solver_settings: options of the NLP solver (ipopt: default :data:`IPOPT_DEFAULTS`, e.g.
            ``{"max_iter": 100, "tol": 1e-8}``; fatrop: its plugin options).
    """

    def __init__(
        self,
        robot: HydraulicShoulder,
        problem: TrackingProblem | None = None,
        solver: str = "ipopt",
        solver_settings: dict | None = None,
    ) -> None:
        super().__init__(robot, problem)
        if solver not in ("ipopt", "fatrop"):
            raise ControlError(f"solver must be 'ipopt' or 'fatrop', got {solver!r}")
        if solver_settings is not None and not isinstance(solver_settings, dict):
            raise ControlError(f"solver_settings must be a dict, got {type(solver_settings).__name__}")
        self.solver_name = solver
        s, N = self.settings, self.horizon
        a_pts, m_pts = self._base, self._moving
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
        cost: ca.MX = ca.MX(0)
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
        try:
            if solver == "ipopt":
                ipopt_options = {**IPOPT_DEFAULTS, **(solver_settings or {})}
                # Opti creates its solver at the first solve: an unknown or ill-typed option would
                # surface there, inside a control step. A one-variable NLP with the same options now.
                x = ca.SX.sym("x")
                check: dict[str, Any] = {"print_time": False, "ipopt": {**ipopt_options, "print_level": 0, "sb": "yes"}}
                ca.nlpsol("check", "ipopt", {"x": x, "f": x**2}, check)
                opti.solver(
                    "ipopt",
                    {"print_time": False, "expand": True, "ipopt.print_level": 0, "ipopt.sb": "yes"},
                    ipopt_options,
                )
            else:
                opti.solver(
                    "fatrop",
                    {"print_time": False, "structure_detection": "auto", "expand": True, "fatrop.print_level": 0},
                    dict(solver_settings or {}),
                )
        except RuntimeError as exc:
            reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
            raise ControlError(f"cannot set up NLP solver {solver!r} with {solver_settings!r}: {reason}") from exc
        self._opti, self._X, self._W = opti, X, W
        self._p = (p_R0, p_ref, p_wprev, p_lo, p_hi)
        self.reset()

    def reset(self) -> None:
        """Forget the previous solution (warm start) and command."""
        super().reset()
        self._Xs: np.ndarray | None = None

    def set_leg_failure(self, leg: int, mode: str | None) -> None:
        """As :meth:`TrackingMPC.set_leg_failure` ('stuck': rate bound [0, 0], 'limp': none)."""
        super().set_leg_failure(leg, mode)
        self._rate_lo = np.where(np.isinf(self._rate_lo), -1e3, self._rate_lo)
        self._rate_hi = np.where(np.isinf(self._rate_hi), 1e3, self._rate_hi)

    def step(self, angles: ArrayLike, reference: ArrayLike) -> MPCStep:
        """One sample, see :meth:`TrackingMPC.step`."""
        t0 = time.perf_counter()
        N = self.horizon
        checked = self._step_input(angles, reference)
        if checked is None:
            return self._invalid(time.perf_counter() - t0)
        a, r, clipped = checked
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
        if self._plan is not None and self._Xs is not None:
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
        except RuntimeError as exc:
            ok, sol = False, None
            try:
                stats = opti.stats()
            except RuntimeError:  # the solver never ran (e.g. an option it rejected only now)
                stats = {"return_status": f"solver error: {str(exc).splitlines()[-1]}"}
        qp_time = time.perf_counter() - tq
        status_text = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", 0))
        J0 = legs.jacobian_batch(R0[None], self._moving, self._base)[1][0]
        if not ok or sol is None:
            omega, status, remaining = self._fallback_command(J0)
            return MPCStep(
                omega,
                J0 @ omega,
                status,
                np.tile(a, (N + 1, 1)),
                remaining,
                time.perf_counter() - t0,
                qp_time,
                iters,
                reference_clipped=clipped,
                message=status_text,
            )
        Wv = np.asarray(sol.value(self._W)).reshape(3, N).T
        Xs = np.array([np.asarray(sol.value(x)) for x in self._X])
        self._plan, self._Xs, self._omega_prev = Wv, Xs, Wv[0].copy()
        status = MPCStatus.SOLVED if status_text == "Solve_Succeeded" else MPCStatus.SOLVED_INACCURATE
        omega = Wv[0].copy()
        return MPCStep(
            omega,
            J0 @ omega,
            status,
            so3.vectors_batch(Xs),
            Wv,
            time.perf_counter() - t0,
            qp_time,
            iters,
            reference_clipped=clipped,
            solver=self.solver_name,
            message=status_text,
        )
