"""QP-based trajectory-tracking MPC over the kinematic model (real-time iteration).

One QP per sample, linearised along the previous plan shifted by one sample (the reference's
angular velocity at the first call or after a reset), solved through a persistent
:func:`shoulder_opt.qp.make_solver` handle: set up once, then only ``update`` with new values
on the same sparsity pattern, warm started at the nominal plan.

Stroke and workspace limits are soft (exact L1 penalty plus a small quadratic term, one slack
per sample and kind); leg-rate bounds and the omega-change bound are hard: see
:mod:`shoulder_opt.mpc.formulation` for the reasoning.

Two forms of the same QP (``formulation``): ``"sparse"`` (multiple shooting, states and inputs
as variables, constant ``P``; :mod:`shoulder_opt.mpc.formulation`) and ``"condensed"``
(inputs only, dense ``P`` and ``C``; :mod:`shoulder_opt.mpc.condensed`). Which wins depends
on the backend: sparse for OSQP / ProxQP sparse / the qpsolvers sparse solvers, condensed for
the dense active-set and dense interior solvers (numbers in
``benchmarks/results/control_loop.md``).
"""

from __future__ import annotations

import time

import numpy as np

from shoulder_opt import _numba
from shoulder_opt.errors import ControlError, QPError
from shoulder_opt.mpc._common import MPCSettings, check_step_input, make_settings
from shoulder_opt.mpc.condensed import CondensedMPCStructure
from shoulder_opt.mpc.formulation import Linearisation, SparseMPCStructure, predicted_rotations
from shoulder_opt.mpc.result import MPCStatus, MPCStep
from shoulder_opt.mpc.so3 import angles_batch, log_batch
from shoulder_opt.qp import QuadraticProgram, make_solver
from shoulder_opt import so3

__all__ = ["TrackingMPC", "build_mpc_qp", "FORMULATIONS"]

FORMULATIONS = ("sparse", "condensed")

#: default solver settings per backend name (tight enough that constraint violations stay ~1e-6).
#: OSQP, tuned for the warm-started real-time iteration (primal: the nominal plan, duals: the
#: last solution shifted by one sample, see ``TrackingMPC._solve``), measured on closed loops
#: (figure-eight, cone, book, minimum-jerk; with and without a stuck leg; numbers in
#: ``benchmarks/results/control_loop.md``):
#:
#: - ``alpha=1.2`` (over-relaxation, OSQP default 1.6): from a start this close to the optimum
#:   the default over-relaxation overshoots; figure-eight at N = 20: ~7 iterations to 1e-6
#:   instead of ~24 (alpha 1.0: also 7, but longer tails on the book trajectory);
#: - ``check_termination=4`` (default 25): with ~8 iterations per solve, checking every 25 would
#:   run 25; a check costs about 1.5 iterations;
#: - ``scaling=3`` (Ruiz passes, default 10): OSQP redoes the equilibration at every matrix
#:   update, ~5 us per pass of its ~70 us update. Median iterations with 3 / 10 passes:
#:   figure-eight 8 / 12, cone 8 / 12, minimum-jerk 4 / 4, book trajectory (on the workspace
#:   boundary) 24 / 12 (p99 180 / 164); 0 passes: 2.5x the iterations.
#:
#: Without the shifted duals these settings need ~32 iterations on the figure-eight (the
#: default settings: 50, as OSQP checks termination every 25).
_KERNELS = "shoulder_opt.mpc._jit"


def _mpc_kernels():
    """The compiled linearisation kernel module, or None (see :mod:`shoulder_opt._numba`)."""
    return _numba.load(_KERNELS)


#: label of a fallback-solver solve in ``MPCStep.solver_status``
FALLBACK_LABEL = "fallback solver"
_DEFAULT_SETTINGS = {"osqp": {"eps_abs": 1e-6, "eps_rel": 1e-6, "max_iter": 4000, "scaling": 3, "alpha": 1.2,
                              "check_termination": 4},
                     "proxqp": {"eps_abs": 1e-7}, "proxqp_sparse": {"eps_abs": 1e-7}}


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
        formulation: ``"sparse"`` or ``"condensed"`` (same QP, see the module docstring).
        constraint_penalty: L1 weights of the soft limits ``(stroke [1/m], workspace [1/rad])``;
            the quadratic weights are ``constraint_penalty_quadratic`` ([1/m^2], [1/rad^2]).
        solver_settings: passed to ``make_solver`` (defaults: tight tolerances for OSQP/ProxQP).
        soft_constraints: re-solve with soft stroke / workspace limits when the hard QP is
            infeasible or fails (status ``SOLVED_SOFT``); False: fall back at once.
        record_qps: keep every QP solved by :meth:`step`, in order, in :attr:`recorded_qps`
            (:class:`~shoulder_opt.qp.QuadraticProgram`, one sparsity pattern per controller).
        fallback_solver: a second QP backend (its own persistent handle) that re-solves the same
            QP whenever ``solver`` does not find a solution (iteration limit, inaccurate, or an
            infeasibility it reports), before the soft re-solve and the fallbacks. E.g.
            ``"qpsolvers:daqp"`` behind ``"osqp"``: OSQP is fastest on the usual samples, an
            active-set solver finishes the rare ill-conditioned ones (saturated, asymmetric rate
            bounds) in a few dozen iterations. ``MPCStep.solver`` says which one produced the
            command. Default None.
        fallback_solver_settings: settings of the fallback solver (default: as for ``solver``).
        compiled: linearise with the numba kernel (``True``: required; ``False``: numpy;
            ``None``, the default: if numba is installed). Same QP to rounding, ~10x faster
            linearisation; compiled when the first controller is built (then cached on disk).

    Raises:
        ControlError: a bad argument or an unavailable solver.
    """

    def __init__(self, robot, horizon: int = 20, dt: float = 0.01, solver: str = "osqp", leg_rate_limit=None,
                 actuators=None, tracking_weight=1e3, terminal_weight=None, input_weight=1e-3,
                 input_change_weight=1e-1, max_angular_acceleration=50.0, workspace_margin=1e-3,
                 stroke_margin=1e-4, leg_rate_margin=0.02, clip_reference: bool = True, formulation: str = "sparse",
                 solver_settings: dict | None = None, constraint_penalty=(1e4, 1e3),
                 constraint_penalty_quadratic=(1e4, 1e2), soft_constraints: bool = True,
                 record_qps: bool = False, fallback_solver: str | None = None,
                 fallback_solver_settings: dict | None = None, compiled: bool | None = None) -> None:
        self.settings: MPCSettings = make_settings(
            robot, horizon, dt, leg_rate_limit, actuators, tracking_weight, terminal_weight, input_weight,
            input_change_weight, max_angular_acceleration, workspace_margin, stroke_margin,
            leg_rate_margin)
        if formulation not in FORMULATIONS:
            raise ControlError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
        penalty = []
        for name, val in (("constraint_penalty", constraint_penalty),
                          ("constraint_penalty_quadratic", constraint_penalty_quadratic)):
            v = np.asarray(val, dtype=float) if not isinstance(val, str) else np.array([np.nan])
            if v.shape != (2,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ControlError(f"{name} must be two positive finite weights (stroke, workspace), got {val!r}")
            penalty += list(v)
        if not isinstance(solver, str):
            raise ControlError(f"solver must be a QP backend name (str), got {solver!r}")
        if solver_settings is not None and not isinstance(solver_settings, dict):
            raise ControlError(f"solver_settings must be a dict, got {type(solver_settings).__name__}")
        self.robot = robot
        if compiled is not None and not isinstance(compiled, bool):
            raise ControlError(f"compiled must be True, False or None, got {compiled!r}")
        self._kernels = None if compiled is False else _mpc_kernels()
        if compiled and self._kernels is None:
            raise ControlError(f"compiled=True but the MPC kernel is unavailable: {_numba.unavailable_reason.get(_KERNELS)}")
        self.horizon, self.dt = self.settings.horizon, self.settings.dt
        self.solver_name = solver
        self.clip_reference = bool(clip_reference)
        self.formulation = formulation
        s = self.settings
        structure = SparseMPCStructure if formulation == "sparse" else CondensedMPCStructure
        self._S = structure(s.horizon, s.Q, s.Q_terminal, s.R, s.S)
        self._Ssoft = structure(s.horizon, s.Q, s.Q_terminal, s.R, s.S, tuple(penalty)) if soft_constraints else None
        self._rate_lo, self._rate_hi = s.rate_lo.copy(), s.rate_hi.copy()
        self.failed_legs: dict[int, str] = {}
        self.record_qps = bool(record_qps)
        self.soft_constraints = bool(soft_constraints)
        #: the QPs solved by :meth:`step` when ``record_qps`` is set (in order)
        self.recorded_qps: list[QuadraticProgram] = []
        #: the soft-limit QPs solved after a failed hard QP (their own, larger, pattern)
        self.recorded_soft_qps: list[QuadraticProgram] = []
        self.reset()
        # set the pattern up once at the home pose (values change at every step, pattern never)
        lin = self._linearise(np.eye(3), np.zeros((s.horizon, 3)), np.broadcast_to(np.eye(3), (s.horizon + 1, 3, 3)))
        opts = dict(_DEFAULT_SETTINGS.get(solver, {}))
        opts.update(solver_settings or {})
        try:
            self._handle = make_solver(self._problem(), solver=solver, **opts)
            self._handle_soft = None
            if self._Ssoft is not None:
                self._fill(self._Ssoft, lin)
                self._handle_soft = make_solver(self._problem(self._Ssoft), solver=solver, **opts)
        except (QPError, TypeError, ValueError) as exc:
            raise ControlError(f"cannot set up QP solver {solver!r}: {exc}") from exc
        self.fallback_solver = fallback_solver
        self._handle_fb = self._handle_soft_fb = None
        if fallback_solver is not None:
            if not isinstance(fallback_solver, str):
                raise ControlError(f"fallback_solver must be a QP backend name (str) or None, got {fallback_solver!r}")
            if fallback_solver_settings is not None and not isinstance(fallback_solver_settings, dict):
                raise ControlError(f"fallback_solver_settings must be a dict, got {type(fallback_solver_settings).__name__}")
            fb_opts = dict(_DEFAULT_SETTINGS.get(fallback_solver, {}))
            fb_opts.update(fallback_solver_settings or {})
            try:
                self._fill(self._S, lin)
                self._handle_fb = make_solver(self._problem(), solver=fallback_solver, **fb_opts)
                if self._Ssoft is not None:
                    self._fill(self._Ssoft, lin)
                    self._handle_soft_fb = make_solver(self._problem(self._Ssoft), solver=fallback_solver, **fb_opts)
            except (QPError, TypeError, ValueError) as exc:
                raise ControlError(f"cannot set up fallback QP solver {fallback_solver!r}: {exc}") from exc

    # ------------------------------------------------------------------ public
    @property
    def leg_rate_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Current per-leg bounds ``(lo, hi)`` [m/s] (after :meth:`set_leg_failure`)."""
        return self._rate_lo.copy(), self._rate_hi.copy()

    def reset(self) -> None:
        """Forget the previous plan and command (the next step linearises along the reference)."""
        self._plan: np.ndarray | None = None
        self._omega_prev = np.zeros(3)
        self._duals: list = [None, None]  # last (y, z) of the hard and the soft QP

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
        R0 = so3.rotations_batch(a[None])[0]
        Rref = so3.rotations_batch(r)
        self._linearise(R0, self._nominal(Rref), Rref)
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
        Rall = so3.rotations_batch(np.concatenate((a[None], r)))  # pose and reference at once
        Rref = Rall[1:]
        lin = self._linearise(Rall[0], self._nominal(Rref), Rref)
        St = self._S
        soft = False
        tried = []  # (label, solution) of every solve, in order
        try:
            sol = self._solve_with_fallback(St, self._handle, self._handle_fb, lin, self.recorded_qps, 0, "", tried)
            if not sol.found and self._Ssoft is not None:
                St, soft = self._Ssoft, True
                self._fill(St, lin)
                sol = self._solve_with_fallback(St, self._handle_soft, self._handle_soft_fb, lin,
                                                self.recorded_soft_qps, 1, "soft", tried)
        except Exception as exc:  # noqa: BLE001 - a per-sample call must not raise
            return self._fallback(lin.R[0], lin.J[0], f"error: {type(exc).__name__}: {exc}", 0,
                                  time.perf_counter() - t0, 0.0, clipped)
        x = sol.x
        if len(tried) == 1:
            sol_status, iterations, qp_time = str(sol.status), int(sol.iterations or 0), float(sol.solve_time or 0.0)
        else:  # report every solve
            sol_status = "; ".join(f"{label}: {t.status}" if label else str(t.status) for label, t in tried)
            iterations = sum(max(0, int(t.iterations or 0)) for _, t in tried)
            qp_time = sum(float(t.solve_time or 0.0) for _, t in tried)
        if not sol.found or x is None:  # found: x is finite (checked by the QP layer)
            return self._fallback(lin.R[0], lin.J[0], sol_status, iterations, time.perf_counter() - t0, qp_time,
                                  clipped)
        used = self.fallback_solver if tried[-1][0].endswith(FALLBACK_LABEL) else self.solver_name
        plan = St.omega(x).copy()
        predicted = _Prediction(St.deviations(x, lin).copy(), lin.R, lin.theta[0])
        omega = plan[0].copy()
        self._plan, self._omega_prev = plan, omega
        if soft:
            status = MPCStatus.SOLVED_SOFT
        else:
            status = MPCStatus.SOLVED if str(sol.status) == "solved" else MPCStatus.SOLVED_INACCURATE
        slack = np.maximum(St.slacks(x).max(axis=0), 0.0) if soft else (0.0, 0.0)
        return MPCStep(omega, lin.J[0] @ omega, status, sol_status, predicted, plan, time.perf_counter() - t0,
                       qp_time, iterations, clipped, (float(slack[0]), float(slack[1])), used)

    # --------------------------------------------------------------- internal
    def _clip(self, r: np.ndarray) -> tuple[np.ndarray, bool]:
        lim = self.settings.theta_max
        if self.clip_reference and (r.max() > lim or r.min() < -lim):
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

    def _linearise(self, R0, wbar, Rref) -> Linearisation:
        lin = Linearisation(R0, wbar, Rref, self.settings.dt, self.robot, self._kernels)
        self._fill(self._S, lin)
        return lin

    def _fill(self, St, lin: Linearisation) -> None:
        s = self.settings
        St.fill(lin, self._rate_lo, self._rate_hi, s.stroke, s.theta_max, s.dw, self._omega_prev)

    def _solve_with_fallback(self, St, h, h_fb, lin: Linearisation, record: list, which: int, label: str,
                             tried: list):
        """Solve with ``h``; if that finds nothing and there is a fallback handle, the same QP with it."""
        sol = self._solve(St, h, lin, record, which)
        tried.append((label, sol))
        if not sol.found and h_fb is not None:
            sol = self._solve(St, h_fb, lin, [], which)
            tried.append((f"{label} {FALLBACK_LABEL}".strip(), sol))
        return sol

    def _solve(self, St, h, lin: Linearisation, record: list, which: int):
        """Update handle ``h`` with the values in ``St``, warm start, solve. ``which``: 0 hard, 1 soft."""
        upd = {"q": St.q, "l": St.l, "u": St.u}
        for key in St.matrices:
            upd[key] = getattr(St, key)
        if St.n_eq:
            upd["b"] = St.b
        h.update(**upd)
        if self.record_qps:
            record.append(h.problem)
        # primal: the nominal plan; duals: the last solution's, advanced by one sample (as the
        # nominal is the last plan shifted); zeros after a failure (the solver's own duals are
        # then an infeasibility certificate, not a multiplier estimate) or a reset
        prev = self._duals[which]
        if prev is None:
            y, z = (np.zeros(St.n_eq) if St.n_eq else None), np.zeros(St.rows.n_in)
        else:
            y, z = St.shift_duals(*prev)
        h.warm_start(x=St.start(lin), y=y, z=z)
        sol = h.solve()
        ok = sol.found and sol.z is not None and (sol.y is not None or not St.n_eq)
        self._duals[which] = (sol.y, sol.z) if ok else None
        return sol

    def _problem(self, St=None) -> QuadraticProgram:
        St = St or self._S
        cp = (lambda M: None if M is None else M.copy())
        return QuadraticProgram(cp(St.P), St.q.copy(), A=cp(St.A), b=cp(St.b), C=cp(St.C), l=St.l.copy(),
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
        pred = np.tile(so3.angles_batch(R0[None])[0], (N + 1, 1))
        return MPCStep(omega, J0 @ omega, status, solver_status, pred, pw, elapsed, qp_time, iterations, clipped)


class _Prediction:
    """Predicted ZYX angles ``angles(expm([d_k]x) Rbar_k)``, k = 0..N, evaluated when called
    (:attr:`MPCStep.predicted` calls it on first access). ``d`` (N, 3) [rad], ``Rbar`` (N+1, 3, 3),
    ``theta0`` (3,) [rad] the measured pose's angles."""

    __slots__ = ("d", "Rbar", "theta0")

    def __init__(self, d: np.ndarray, Rbar: np.ndarray, theta0: np.ndarray) -> None:
        self.d, self.Rbar, self.theta0 = d, Rbar, theta0

    def __call__(self) -> np.ndarray:
        out = np.empty((len(self.Rbar), 3))
        out[0] = self.theta0
        out[1:] = angles_batch(predicted_rotations(self.d, self.Rbar)[1:])
        return out


def build_mpc_qp(robot, angles, reference, **kwargs):
    """The tracking QP for one sample, as a :class:`shoulder_opt.qp.QuadraticProgram`.

    Same arguments as :class:`TrackingMPC` (``kwargs``) plus the measured ``angles`` (3,) [rad]
    and the ``reference`` (N+1, 3) [rad]; linearised along the reference (first-call nominal).
    Variables (sparse) ``x = (d_1..d_N, omega_0..omega_{N-1}, s^l_1..s^l_N, s^w_1..s^w_N)``,
    (condensed) ``x = (omega_0..omega_{N-1}, s^l, s^w)``; see :mod:`shoulder_opt.mpc.formulation`.
    """
    return TrackingMPC(robot, **kwargs).build_qp(angles, reference)
