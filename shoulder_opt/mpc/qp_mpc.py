"""QP-based trajectory-tracking MPC over the kinematic model (real-time iteration).

One QP per sample (:mod:`shoulder_opt.mpc.formulation`), linearised along the previous plan
shifted by one sample (the reference's angular velocity at the first call or after a reset),
solved through a persistent :mod:`shoulder_opt.qp` handle: set up once, then only ``update``
with new values on the same sparsity pattern, warm started at the nominal plan.
"""

from __future__ import annotations

import time

import numpy as np

from shoulder_opt.errors import ControlError, QPError
from shoulder_opt.mpc._common import MPCSettings, check_step_input, make_settings
from shoulder_opt.mpc._qp import QuadraticProgram, make_solver
from shoulder_opt.mpc.formulation import SparseMPCStructure
from shoulder_opt.mpc.result import MPCStatus, MPCStep
from shoulder_opt.mpc.so3 import log_batch
from shoulder_opt.rotations import _angles_from_rotation_unchecked, _rotation_from_angles_unchecked

__all__ = ["TrackingMPC", "build_mpc_qp"]

#: default solver settings per backend name (tight enough that constraint violations stay ~1e-6)
_DEFAULT_SETTINGS = {"osqp": {"eps_abs": 1e-6, "eps_rel": 1e-6, "max_iter": 4000}}


class TrackingMPC:
    """Trajectory-tracking MPC: platform angular velocity as input, constraints in actuator space.

    Args:
        robot: :class:`~shoulder_opt.kinematics.HydraulicShoulder` (geometry, stroke, workspace).
        horizon: number of samples N.
        dt: sample time [s].
        solver: QP backend name of :func:`shoulder_opt.qp.make_solver` (``"osqp"``, ``"proxqp"``, ...).
        leg_rate_limit: leg-rate bound [m/s], scalar (``|ldot_i| <= v``) or shape (4,); overrides
            the actuator model. Default: the no-load velocity bounds of ``actuators`` (default
            ``HydraulicCylinder()`` when :mod:`shoulder_opt.actuators` exists), else DEFAULT_LEG_RATE_LIMIT = 0.4 m/s.
        actuators: ``HydraulicCylinder`` or a sequence of four (their ``velocity_bounds``).
        tracking_weight: ``Q`` on the SO(3) tracking error [1/rad^2], scalar or (3,).
        terminal_weight: ``Q_N`` (default ``Q``).
        input_weight: ``R`` on omega [s^2/rad^2]. input_change_weight: ``S`` on the change of
            omega between samples [s^2/rad^2] (the first change relative to the last command).
        max_angular_acceleration: bound on each component of ``(omega_k - omega_{k-1}) / dt``
            [rad/s^2] (``inf`` for none).
        workspace_margin [rad], stroke_margin [m]: tighten the workspace / stroke bounds (they
            absorb the second-order linearisation error, ~1e-4 rad after an abrupt plan change).
        leg_rate_margin: fraction by which the leg-rate bounds are tightened (the bound holds at
            the start of each sample; J changes by ~1 % over a sample at 2 rad/s).
        clip_reference: clip reference angles into the (tightened) workspace box.
        formulation: ``"sparse"`` (the only one implemented; see the benchmark for the choice).
        solver_settings: passed to ``make_solver`` (defaults: tight tolerances for OSQP).

    Raises:
        ControlError: a bad argument or an unavailable solver.
    """

    def __init__(self, robot, horizon: int = 20, dt: float = 0.01, solver: str = "osqp", leg_rate_limit=None,
                 actuators=None, tracking_weight=1e3, terminal_weight=None, input_weight=1e-3,
                 input_change_weight=1e-1, max_angular_acceleration=50.0, workspace_margin=1e-3,
                 stroke_margin=1e-4, leg_rate_margin=0.02, clip_reference: bool = True, formulation: str = "sparse",
                 solver_settings: dict | None = None) -> None:
        self.settings: MPCSettings = make_settings(
            robot, horizon, dt, leg_rate_limit, actuators, tracking_weight, terminal_weight, input_weight,
            input_change_weight, max_angular_acceleration, workspace_margin, stroke_margin,
            leg_rate_margin)
        if formulation != "sparse":
            raise ControlError(f"formulation must be 'sparse', got {formulation!r}")
        if not isinstance(solver, str):
            raise ControlError(f"solver must be a QP backend name (str), got {solver!r}")
        if solver_settings is not None and not isinstance(solver_settings, dict):
            raise ControlError(f"solver_settings must be a dict, got {type(solver_settings).__name__}")
        self.robot = robot
        self.horizon, self.dt = self.settings.horizon, self.settings.dt
        self.solver_name = solver
        self.clip_reference = bool(clip_reference)
        self.formulation = formulation
        s = self.settings
        self._S = SparseMPCStructure(s.horizon, s.Q, s.Q_terminal, s.R, s.S)
        self._rate_lo, self._rate_hi = s.rate_lo.copy(), s.rate_hi.copy()
        self.failed_legs: dict[int, str] = {}
        self.reset()
        # set the pattern up once at the home pose (values change at every step, pattern never)
        self._fill(np.eye(3), np.zeros((s.horizon, 3)), np.broadcast_to(np.eye(3), (s.horizon + 1, 3, 3)))
        opts = dict(_DEFAULT_SETTINGS.get(solver, {}))
        opts.update(solver_settings or {})
        try:
            self._handle = make_solver(self._problem(), solver=solver, **opts)
        except (QPError, TypeError, ValueError) as exc:
            raise ControlError(f"cannot set up QP solver {solver!r}: {exc}") from exc

    # ------------------------------------------------------------------ public
    @property
    def leg_rate_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Current per-leg bounds ``(lo, hi)`` [m/s] (after :meth:`set_leg_failure`)."""
        return self._rate_lo.copy(), self._rate_hi.copy()

    def reset(self) -> None:
        """Forget the previous plan and command (the next step linearises along the reference)."""
        self._plan: np.ndarray | None = None
        self._omega_prev = np.zeros(3)

    def set_leg_failure(self, leg: int, mode: str | None) -> None:
        """Tell the controller that leg ``leg`` (0..3) failed.

        ``mode="stuck"``: the leg is locked, its rate bound becomes ``[0, 0]`` (the platform can
        only move in the 2-D set of omega with ``J_i omega = 0``). ``mode="limp"``: the leg is
        passive (valve open / removed), its rate bound is dropped. ``mode=None`` restores it.
        """
        if isinstance(leg, bool) or not isinstance(leg, (int, np.integer)) or not 0 <= leg < 4:
            raise ControlError(f"leg must be an integer in 0..3, got {leg!r}")
        s = self.settings
        if mode is None:
            self.failed_legs.pop(int(leg), None)
            self._rate_lo[leg], self._rate_hi[leg] = s.rate_lo[leg], s.rate_hi[leg]
        elif mode == "stuck":
            self.failed_legs[int(leg)] = mode
            self._rate_lo[leg] = self._rate_hi[leg] = 0.0
        elif mode == "limp":
            self.failed_legs[int(leg)] = mode
            self._rate_lo[leg], self._rate_hi[leg] = -np.inf, np.inf
        else:
            raise ControlError(f"mode must be 'stuck', 'limp' or None, got {mode!r}")

    def build_qp(self, angles, reference):
        """The QP this controller would solve at ``angles`` for ``reference`` (no state change)."""
        a, r = check_step_input(angles, reference, self.horizon)
        r = self._clip(r)[0]
        R0 = _rotation_from_angles_unchecked(a[None])[0]
        Rref = _rotation_from_angles_unchecked(r)
        self._fill(R0, self._nominal(Rref), Rref)
        return self._problem()

    def step(self, angles, reference) -> MPCStep:
        """One control sample.

        Args:
            angles: measured (estimated) ZYX angles. Shape (3,) [rad].
            reference: reference angles at ``t, t + dt, ..., t + N dt``. Shape (N + 1, 3) [rad].
        Returns:
            :class:`MPCStep`. Never raises on finite input of the right shape; solver failures
            come back as a fallback status.
        """
        t0 = time.perf_counter()
        a, r = check_step_input(angles, reference, self.horizon)
        r, clipped = self._clip(r)
        R0 = _rotation_from_angles_unchecked(a[None])[0]
        Rref = _rotation_from_angles_unchecked(r)
        wbar = self._nominal(Rref)
        Rbar, Jbar = self._fill(R0, wbar, Rref)
        St = self._S
        h = self._handle
        try:
            h.update(q=St.q, b=St.b, l=St.l, u=St.u, A=St.A, C=St.C)
            x0 = np.concatenate((np.zeros(3 * self.horizon), wbar.ravel()))
            h.warm_start(x=x0)
            sol = h.solve()
        except Exception as exc:  # noqa: BLE001 - a per-sample call must not raise
            return self._fallback(Rbar[0], Jbar[0], f"error: {exc}", 0, time.perf_counter() - t0, 0.0, clipped)
        if not sol.found or sol.x is None or not np.all(np.isfinite(sol.x)):
            return self._fallback(Rbar[0], Jbar[0], str(sol.status), int(sol.iterations or 0),
                                  time.perf_counter() - t0, float(sol.solve_time or 0.0), clipped)
        x = sol.x
        plan = St.omega(x).copy()
        Rp = St.predicted_rotations(x, Rbar)
        predicted = _angles_from_rotation_unchecked(Rp)
        omega = plan[0].copy()
        self._plan, self._omega_prev = plan, omega
        status = MPCStatus.SOLVED if str(sol.status) == "solved" else MPCStatus.SOLVED_INACCURATE
        return MPCStep(omega, Jbar[0] @ omega, status, str(sol.status), predicted, plan,
                       time.perf_counter() - t0, float(sol.solve_time), int(sol.iterations), clipped)

    # --------------------------------------------------------------- internal
    def _clip(self, r: np.ndarray) -> tuple[np.ndarray, bool]:
        lim = self.settings.theta_max
        if self.clip_reference and np.any(np.abs(r) > lim):
            return np.clip(r, -lim, lim), True
        return r, False

    def _nominal(self, Rref: np.ndarray) -> np.ndarray:
        """Nominal omega (N, 3): previous plan shifted, else the reference's angular velocity."""
        if self._plan is not None:
            p = self._plan
            w = np.empty((self.horizon, 3))
            m = min(len(p) - 1, self.horizon)
            w[:m] = p[1 : m + 1]
            w[m:] = p[-1]
            return w
        return log_batch(Rref[1:] @ np.swapaxes(Rref[:-1], 1, 2)) / self.dt

    def _fill(self, R0, wbar, Rref):
        s = self.settings
        Rbar, _, _, Jbar = self._S.fill(R0, wbar, Rref, s.dt, self._rate_lo, self._rate_hi, s.stroke, s.theta_max,
                                        s.dw, self._omega_prev, self.robot)
        return Rbar, Jbar

    def _problem(self):
        St = self._S
        return QuadraticProgram(St.P, St.q.copy(), A=St.A.copy(), b=St.b.copy(), C=St.C.copy(), l=St.l.copy(),
                                u=St.u.copy())

    def _fallback(self, R0, J0, solver_status, iterations, elapsed, qp_time, clipped) -> MPCStep:
        """Shifted previous plan scaled into the leg-rate bounds, else zero (the plan is used up)."""
        N = self.horizon
        status = MPCStatus.FALLBACK_ZERO
        omega = np.zeros(3)
        if self._plan is not None and len(self._plan) > 1:
            plan = self._plan[1:]
            cand = plan[0]
            ld = J0 @ cand
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(ld > 0, ld / self._rate_hi, np.where(ld < 0, ld / self._rate_lo, 0.0))
            scale = max(1.0, float(np.nanmax(ratio)))
            if np.isfinite(scale):
                omega = cand / scale
                status = MPCStatus.FALLBACK_PREVIOUS_PLAN
            self._plan = plan
        else:
            self._plan = None
        self._omega_prev = omega
        pw = np.zeros((N, 3))
        pw[: 0 if self._plan is None else min(N, len(self._plan))] = (
            self._plan[:N] if self._plan is not None else 0.0)
        pred = np.tile(_angles_from_rotation_unchecked(R0[None])[0], (N + 1, 1))
        return MPCStep(omega, J0 @ omega, status, solver_status, pred, pw, elapsed, qp_time, iterations, clipped)


def build_mpc_qp(robot, angles, reference, **kwargs):
    """The tracking QP for one sample, as a :class:`shoulder_opt.qp.QuadraticProgram`.

    Same arguments as :class:`TrackingMPC` (``kwargs``) plus the measured ``angles`` (3,) [rad]
    and the ``reference`` (N+1, 3) [rad]; linearised along the reference (first-call nominal).
    Variables ``x = (d_1..d_N, omega_0..omega_{N-1})``; see :mod:`shoulder_opt.mpc.formulation`.
    """
    return TrackingMPC(robot, **kwargs).build_qp(angles, reference)
