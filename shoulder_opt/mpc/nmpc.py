"""Nonlinear MPC with CasADi ``Opti`` (ipopt or fatrop): the accuracy reference of :class:`TrackingMPC`.

Same model, constraints and weights as the QP-based MPC, without linearisation: multiple
shooting on rotation matrices, ``R_{k+1} = expm([omega_k]x dt) R_k`` (Rodrigues),
leg lengths ``|R_k m_i - a_i|`` within the stroke, leg rates ``(c_i x s_i) . omega_k`` within the
valve bounds, ZYX angles of ``R_k`` within the workspace box, ``|omega_k - omega_{k-1}| <= dw``.
Tracking cost ``sum q/2 |R_k - Rref_k|_F^2`` (equal to ``q |log(R Rref^T)|^2`` to second order;
the per-axis weights of the QP are replaced by their mean: the Frobenius error is isotropic).
Warm started from the previous solution shifted by one sample.

The NLP is written stage by stage, as fatrop's structure detection needs: stage k has the state
``(R_k, P_k)`` with ``P_k = omega_{k-1}`` (the previous command lifted into the state; ``P_0``
is the last applied command) and the control ``omega_k``; the dynamics are the gap-closing
constraints ``(R_{k+1}, P_{k+1}) = (expm([omega_k dt]x) R_k, omega_k)`` and every other
constraint, the rate of change ``omega_k - P_k`` included, depends on one stage only. (Written on
``omega_{k-1}`` directly, that bound couples two stages and fatrop refused every solve.) ipopt
solves the same NLP; its solutions are those of the former formulation to 3e-9 rad/s.
"""

from __future__ import annotations

import math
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
#: fatrop options used unless ``solver_settings`` overrides them (its own defaults are ipopt's,
#: but 1000 iterations: a step that does not converge would take seconds)
FATROP_DEFAULTS = {"max_iter": 100, "tol": 1e-8}
#: fatrop's return flag "stopped at an acceptable point" (``IpSolverReturnFlag::StopAtAcceptablePoint``)
FATROP_ACCEPTABLE = 2


class NonlinearMPC(MPCController):
    """CasADi/ipopt NMPC with the interface of :class:`TrackingMPC` (``step``, ``reset``,
    ``set_leg_failure``).

    Args:
        robot: :class:`~shoulder_opt.kinematics.HydraulicShoulder`.
        problem: the :class:`~shoulder_opt.mpc.TrackingProblem` (None: ``TrackingProblem()``); its
            soft-constraint settings do not apply (the NLP keeps every limit hard).
        solver: ``"ipopt"`` or ``"fatrop"`` (the structure-exploiting interior-point solver
            shipped with CasADi; same algorithm as ipopt, a Riccati-based linear solver).
        solver_settings: options of the NLP solver (ipopt: default :data:`IPOPT_DEFAULTS`;
            fatrop: default :data:`FATROP_DEFAULTS`, e.g. ``{"max_iter": 100, "tol": 1e-8}``),
            checked here on a one-variable NLP.

    A step is ``ok`` when the NLP solver converged (``SOLVED``) or stopped at an acceptable point
    (``SOLVED_INACCURATE``: ipopt's ``Solved_To_Acceptable_Level``, fatrop's return flag 2, which
    CasADi reports as a failure) and the command's leg rates at the measured pose are within the
    bounds to ``problem.plan_tolerance``; ``MPCStep.plan_check`` checks the whole plan at its
    rollout. fatrop agrees with ipopt to 5e-15 rad/s where both converge; it is less robust where
    many leg rates saturate (valves at 0.05-0.1 m/s: it stalls in inertia correction on most
    samples of a figure-eight that ipopt solves; these come back as fallback statuses).

    Raises:
        ControlError: a bad argument, or solver options the solver rejects.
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
        # Stage-wise variables, declared in stage order (what fatrop's structure detection needs):
        # the state of stage k is (R_k, P_k) with P_k = omega_{k-1}, the previous command lifted
        # into the state, so that the rate-of-change bound |omega_k - P_k| <= dw is a constraint of
        # stage k alone (written on omega_{k-1} directly it couples two stages, which fatrop refuses)
        opti = ca.Opti()
        X: list = []
        Pv: list = []
        W: list = []
        for k in range(N + 1):
            X.append(opti.variable(3, 3))
            if k < N:  # P_N would be omega_{N-1} again, used by nothing
                Pv.append(opti.variable(3))
                W.append(opti.variable(3))
        p_R0 = opti.parameter(3, 3)
        p_ref = [opti.parameter(3, 3) for _ in range(N + 1)]
        p_wprev = opti.parameter(3)
        p_lo, p_hi = opti.parameter(4), opti.parameter(4)
        qbar = float(np.mean(s.Q)) / 2
        qN = float(np.mean(s.Q_terminal)) / 2
        cost: ca.MX = ca.MX(0)
        lmin, lmax = s.stroke
        tm = s.theta_max
        for k in range(N + 1):
            Rk = X[k]
            if k < N:
                w = W[k]
                # gap closing: (R_{k+1}, P_{k+1}) = (expm([w_k dt]x) R_k, w_k)
                nxt = _expm(w * s.dt) @ Rk
                if k + 1 < N:
                    opti.subject_to(ca.vertcat(ca.vec(X[k + 1]), Pv[k + 1]) == ca.vertcat(ca.vec(nxt), w))
                else:
                    opti.subject_to(ca.vec(X[k + 1]) == ca.vec(nxt))
                if k == 0:  # the measured pose and the last command
                    opti.subject_to(ca.vertcat(ca.vec(X[0]), Pv[0]) == ca.vertcat(ca.vec(p_R0), p_wprev))
                for i in range(4):
                    c = Rk @ m_pts[i]
                    L = c - a_pts[i]
                    rate = ca.dot(ca.cross(c, L), w) / ca.norm_2(L)
                    opti.subject_to(opti.bounded(p_lo[i], rate, p_hi[i]))
                change = w - Pv[k]
                if math.isfinite(s.dw):
                    opti.subject_to(opti.bounded(-s.dw, change, s.dw))
                cost += ca.dot(s.R * w, w) + ca.dot(s.S * change, change)
            if k >= 1:
                E = Rk - p_ref[k]
                cost += (qN if k == N else qbar) * ca.sumsqr(E)
                for i in range(4):
                    opti.subject_to(opti.bounded(lmin, ca.norm_2(Rk @ m_pts[i] - a_pts[i]), lmax))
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
                fatrop_options = {**FATROP_DEFAULTS, **(solver_settings or {})}
                # fatrop reads its options at the first solve: solve a one-variable NLP with them now
                x = ca.SX.sym("x")
                check = {
                    "print_time": False,
                    "structure_detection": "none",
                    "fatrop": {**fatrop_options, "print_level": 0},
                }
                ca.nlpsol("check", "fatrop", {"x": x, "f": x**2}, check)(x0=1.0)
                opti.solver(
                    "fatrop",
                    {"print_time": False, "structure_detection": "auto", "expand": True, "fatrop.print_level": 0},
                    fatrop_options,
                )
        except RuntimeError as exc:
            reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
            raise ControlError(f"cannot set up NLP solver {solver!r} with {solver_settings!r}: {reason}") from exc
        self._opti, self._X, self._P, self._W = opti, X, Pv, W
        self._Wall = ca.horzcat(*W)  # (3, N): the plan
        eye = np.repeat(np.eye(3)[None], N + 1, axis=0)
        self._plan_excess(eye[0], np.zeros((N, 3)), eye)  # compile / load the plan check's kernels here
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
            # the last solution advanced to this sample: by one, and by the samples the fallbacks
            # since then consumed of its plan (the plan is shorter by as many), padded with its end
            p, Xs = self._plan, self._Xs
            shift = 1 + N - len(p)
            Wg = np.concatenate((p[1:], np.repeat(p[-1:], N - len(p) + 1, axis=0)))
            Xg = list(Xs[shift:]) + [Xs[-1]] * shift
            Xg[0] = R0
        else:
            Wg = np.zeros((N, 3))
            Xg = [R0] + list(Rref[1:])
        for k in range(N):
            opti.set_initial(self._W[k], Wg[k])
        for k in range(N + 1):
            opti.set_initial(self._X[k], Xg[k])
        for k in range(N):
            opti.set_initial(self._P[k], self._omega_prev if k == 0 else Wg[k - 1])
        tq = time.perf_counter()
        value: Any = None
        try:
            value = opti.solve().value
            stats = opti.stats()
        except RuntimeError as exc:
            try:
                stats = opti.stats()
            except RuntimeError:  # the solver never ran (e.g. an option it rejected only now)
                stats = {"return_status": f"solver error: {str(exc).splitlines()[-1]}"}
            if self.solver_name == "fatrop" and stats.get("fatrop", {}).get("return_flag") == FATROP_ACCEPTABLE:
                # fatrop stopped at an acceptable point (its tol_acceptable for acceptable_iter
                # iterations: ipopt's Solved_To_Acceptable_Level), which CasADi reports as a failure
                value = opti.debug.value
        qp_time = time.perf_counter() - tq
        code = stats.get("return_status", "unknown")
        if self.solver_name == "fatrop":  # an integer code, 0: converged to its tolerance
            flag = stats.get("fatrop", {}).get("return_flag", "unknown")
            status_text = f"fatrop return status {code} (flag {flag}, {stats.get('unified_return_status', 'unknown')})"
            converged = code == 0
        else:
            status_text = str(code)
            converged = status_text == "Solve_Succeeded"
        iters = int(stats.get("iter_count", 0))
        J0 = legs.jacobian_batch(R0[None], self._moving, self._base)[1][0]
        excess = None
        if value is not None:
            Wv = np.ascontiguousarray(np.asarray(value(self._Wall), dtype=np.float64).reshape(3, N).T)
            if np.all(np.isfinite(Wv)):
                excess = self._plan_excess(R0, Wv, Rref)
                if not excess.command_rate <= self.problem.plan_tolerance:
                    status_text += (
                        f"; solution rejected: the command's leg rates exceed their bounds by "
                        f"{excess.command_rate:.3g} m/s at the measured pose (plan_tolerance "
                        f"{self.problem.plan_tolerance:g})"
                    )
                    excess = None
            else:
                status_text += "; solution rejected: not finite"
        if excess is None:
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
        Xs = np.array([np.asarray(value(x)) for x in self._X])
        self._plan, self._Xs, self._omega_prev = Wv, Xs, Wv[0].copy()
        status = MPCStatus.SOLVED if converged else MPCStatus.SOLVED_INACCURATE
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
            plan_check=excess.summary(),
        )
