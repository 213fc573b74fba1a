"""QP-based trajectory-tracking MPC over the kinematic model (real-time iteration).

One QP per sample (real-time iteration; optionally re-linearised along its own plan, see
``TrackingProblem.relinearisations``), linearised along the previous plan shifted by one sample
(the reference's angular velocity at the first call or after a reset), solved through a persistent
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

import functools
import time

import numpy as np

from shoulder_opt import so3
from shoulder_opt.errors import ControlError, QPError
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.mpc.condensed import CondensedMPCStructure
from shoulder_opt.mpc.controller import MPCController
from shoulder_opt.mpc.formulation import SparseMPCStructure
from shoulder_opt.mpc.linearisation import Linearisation, linearise, predicted_angles
from shoulder_opt.mpc.problem import MPCSettings, TrackingProblem, check_step_input, resolve
from shoulder_opt.mpc.result import MPCStatus, MPCStep, QPAttempt
from shoulder_opt.qp import QPStatus, QuadraticProgram, make_solver

__all__ = ["FORMULATIONS", "TrackingMPC", "build_mpc_qp"]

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
_DEFAULT_SETTINGS = {
    "osqp": {"eps_abs": 1e-6, "eps_rel": 1e-6, "max_iter": 4000, "scaling": 3, "alpha": 1.2, "check_termination": 4},
    # max_iter: ProxQP's default (10,000 outer iterations) let single steps run for 15-25 s on
    # infeasible sequences in the fuzz suite (docs/robustness.md); warm-started steps need a few.
    # time_limit: a step makes up to two attempts (hard limits, then soft); 1 s each, not the
    # layer's 10 s, so that no step exceeds a few seconds even where every inner loop runs full
    "proxqp": {"eps_abs": 1e-7, "max_iter": 1000, "time_limit": 1.0},
    "proxqp_sparse": {"eps_abs": 1e-7, "max_iter": 1000, "time_limit": 1.0},
}

Structure = SparseMPCStructure | CondensedMPCStructure

#: rounding allowed on top of the QP's primal residual when the command's leg rates are checked
#: at the measured pose [m/s] (the same J and omega, summed in another order: ~1e-16)
K0_ROUNDING = 1e-12


#: largest horizon of ``formulation="condensed"`` [samples]: its dense ``P`` (3N x 3N) and ``C``
#: (23N x 5N with the soft limits) change every sample, memory grows as N^2 and a dense solve as
#: N^3. Measured (2 shared cores, OSQP): N = 50: 0.25 GB, 0.3 s a step; N = 100: 0.5 GB, 1.2-1.7 s;
#: N = 200: 1.6 GB, 160 s to set up and 160 s a step, failed. The sparse form (linear in N, up to
#: :data:`~shoulder_opt.mpc.problem.MAX_HORIZON`) is the one for long horizons.
CONDENSED_MAX_HORIZON = 100


def _structure(s: MPCSettings, formulation: str, soft: bool) -> Structure:
    if formulation not in FORMULATIONS:
        raise ControlError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
    if formulation == "condensed" and s.horizon > CONDENSED_MAX_HORIZON:
        raise ControlError(
            f"formulation='condensed' takes a horizon of at most {CONDENSED_MAX_HORIZON} samples (dense matrices: "
            f"memory ~N^2, time ~N^3), got {s.horizon}; use formulation='sparse' for longer horizons"
        )
    cls = SparseMPCStructure if formulation == "sparse" else CondensedMPCStructure
    return cls(s, soft)


def _attempt_fields(
    attempts: list[QPAttempt],
) -> tuple[float, int, QPStatus | None, QPStatus | None, tuple[QPAttempt, ...]]:
    """The :class:`MPCStep` fields of the QP attempts: total solve time [s], total iterations,
    the last hard-QP and soft-QP statuses (None when not tried) and the attempts."""
    hard = [t.status for t in attempts if not t.soft]
    soft = [t.status for t in attempts if t.soft]
    return (
        sum(t.solve_time for t in attempts),
        sum(t.iterations for t in attempts),
        hard[-1] if hard else None,
        soft[-1] if soft else None,
        tuple(attempts),
    )


def _problem(St: Structure) -> QuadraticProgram:
    """A copy of the QP whose values ``St`` holds."""
    return QuadraticProgram(
        St.P.copy(),
        St.q.copy(),
        A=None if St.A is None else St.A.copy(),
        b=None if St.b is None else St.b.copy(),
        C=St.C.copy(),
        l=St.l.copy(),
        u=St.u.copy(),
    )


def _solver_options(solver: object, settings: object, what: str) -> dict:
    if not isinstance(solver, str):
        raise ControlError(f"{what} must be a QP backend name (str), got {solver!r}")
    if settings is not None and not isinstance(settings, dict):
        raise ControlError(f"{what}_settings must be a dict, got {type(settings).__name__}")
    opts = dict(_DEFAULT_SETTINGS.get(solver, {}))
    opts.update(settings or {})
    return opts


class TrackingMPC(MPCController):
    """Trajectory-tracking MPC: platform angular velocity as input, constraints in actuator space.

    Args:
        robot: :class:`~shoulder_opt.kinematics.HydraulicShoulder` (geometry, stroke, workspace).
        problem: the :class:`~shoulder_opt.mpc.TrackingProblem` (horizon, dt, weights, limits,
            margins, soft constraints); None: ``TrackingProblem()``.
        solver: QP backend name of :func:`shoulder_opt.qp.make_solver` (``"osqp"``, ``"proxqp"``, ...).
        solver_settings: passed to ``make_solver`` (defaults: tight tolerances for OSQP/ProxQP).
        formulation: ``"sparse"`` or ``"condensed"`` (same QP, see the module docstring; the
            condensed form takes a horizon of at most :data:`CONDENSED_MAX_HORIZON`).
        fallback_solver: a second QP backend (its own persistent handle) that re-solves the same
            QP whenever ``solver`` does not find a solution (iteration limit, inaccurate, or an
            infeasibility it reports), before the soft re-solve and the fallbacks. E.g.
            ``"qpsolvers:daqp"`` behind ``"osqp"``: OSQP is fastest on the usual samples, an
            active-set solver finishes the rare ill-conditioned ones (saturated, asymmetric rate
            bounds) in a few dozen iterations. ``MPCStep.solver`` says which one produced the
            command. Default None.
        fallback_solver_settings: settings of the fallback solver (default: as for ``solver``).
        record_qps: keep every QP solved by :meth:`step`, in order, in :attr:`recorded_qps`
            (:class:`~shoulder_opt.qp.QuadraticProgram`, one sparsity pattern per controller).

    What a step guarantees. Real-time iteration linearises every row along a nominal plan (the
    last plan shifted, the reference's motion after a reset); only the rows of k = 0 are exact
    (the measured pose). ``MPCStep.status.ok`` means: the command solves the QP to the QP layer's
    accuracy contract and its leg rates at the measured pose are within the leg-rate bounds to
    the QP's primal residual (checked). It does not mean the rest of the plan keeps the limits:
    after a start or a reference jump the plan can exceed them at later k (a 10-sample plan
    asked 0.68 m/s of a leg against 0.41 m/s at k = 9). ``MPCStep.plan_check`` reports the
    largest excess of the plan at its own poses (leg rates [m/s], strokes [m], workspace [rad]
    and where); ``TrackingProblem(relinearisations=...)`` re-linearises along the plan while it
    exceeds ``plan_tolerance`` (SQP iterations: that plan 0.28 -> 9e-3 -> 1.3e-4 -> 1.1e-5 m/s
    in three, 1.9x the step time; on smooth tracking nothing is re-linearised).

    The linearisation kernel is compiled (or loaded from numba's disk cache) here, not in a step.

    Raises:
        ControlError: a bad argument or an unavailable solver.
    """

    def __init__(
        self,
        robot: HydraulicShoulder,
        problem: TrackingProblem | None = None,
        solver: str = "osqp",
        solver_settings: dict | None = None,
        formulation: str = "sparse",
        fallback_solver: str | None = None,
        fallback_solver_settings: dict | None = None,
        record_qps: bool = False,
    ) -> None:
        super().__init__(robot, problem)
        s = self.settings
        self._S = _structure(s, formulation, soft=False)
        self._Ssoft = _structure(s, formulation, soft=True) if self.problem.soft_constraints else None
        opts = _solver_options(solver, solver_settings, "solver")
        if fallback_solver is None and fallback_solver_settings is not None:
            raise ControlError("fallback_solver_settings are the fallback solver's: give fallback_solver too")
        fb_opts = (
            None
            if fallback_solver is None
            else _solver_options(fallback_solver, fallback_solver_settings, "fallback_solver")
        )
        self.solver_name = solver
        self.fallback_solver = fallback_solver
        self.formulation = formulation
        self.record_qps = bool(record_qps)
        #: the QPs solved by :meth:`step` when ``record_qps`` is set (in order)
        self.recorded_qps: list[QuadraticProgram] = []
        #: the soft-limit QPs solved after a failed hard QP (their own, larger, pattern)
        self.recorded_soft_qps: list[QuadraticProgram] = []
        self.reset()
        # set the pattern up once at the home pose (values change at every step, pattern never);
        # this also compiles / loads the kernels with the argument types of `step`
        N = s.horizon
        lin = self._linearise(np.eye(3), np.zeros((N, 3)), np.repeat(np.eye(3)[None], N + 1, axis=0))
        predicted_angles(np.zeros((N, 3)), lin.R)
        self._plan_excess(lin.R[0], np.zeros((N, 3)), lin.R)  # the plan check's kernel
        so3.vectors_batch(
            so3.rotations_batch(np.zeros((N + 1, 3))), so3.ROTATION_VECTOR
        )  # the kernels of `_nominal` and `step`
        self._handle, self._handle_soft = self._handles(solver, opts, lin, "QP solver")
        self._handle_fb = self._handle_soft_fb = None
        if fallback_solver is not None:
            self._handle_fb, self._handle_soft_fb = self._handles(
                fallback_solver, fb_opts or {}, lin, "fallback QP solver"
            )

    def _handles(self, name: str, opts: dict, lin: Linearisation, what: str) -> tuple:
        """Persistent solver handles of the hard and (if used) the soft QP."""
        try:
            self._fill(self._S, lin)
            hard = make_solver(_problem(self._S), solver=name, **opts)
            soft = None
            if self._Ssoft is not None:
                self._fill(self._Ssoft, lin)
                soft = make_solver(_problem(self._Ssoft), solver=name, **opts)
        except (QPError, TypeError, ValueError) as exc:
            raise ControlError(f"cannot set up {what} {name!r}: {exc}") from exc
        return hard, soft

    # ------------------------------------------------------------------ public
    def reset(self) -> None:
        """Forget the previous plan and command (the next step linearises along the reference)."""
        super().reset()
        self._duals: list = [None, None]  # last (y, z) of the hard and the soft QP

    def build_qp(self, angles: object, reference: object) -> QuadraticProgram:
        """The hard-limit QP this controller would solve now at ``angles`` (3,) [rad] for
        ``reference`` (N+1, 3) [rad] (along its current nominal plan; no state change)."""
        a, r = check_step_input(angles, reference, self.horizon)
        lim = self.settings.theta_max
        if self.problem.clip_reference:
            r = np.clip(r, -lim, lim)
        Rall = so3.rotations_batch(np.concatenate((a[None], r)))
        self._linearise(Rall[0], self._nominal(Rall[1:]), Rall[1:])
        return _problem(self._S)

    def step(self, angles: object, reference: object) -> MPCStep:
        """One control sample.

        Linearises along the nominal plan, solves the QP (hard limits, then soft ones, see
        :class:`TrackingMPC`), checks the plan at its own poses (``MPCStep.plan_check``) and,
        while it exceeds a limit by more than ``problem.plan_tolerance``, re-linearises along it
        and re-solves, at most ``problem.relinearisations`` times. A solution whose command
        exceeds the leg-rate bounds at the measured pose by more than the QP's primal residual
        is rejected (a fallback status).

        Args:
            angles: measured (estimated) ZYX angles. Shape (3,) [rad].
            reference: reference angles at ``t, t + dt, ..., t + N dt``. Shape (N + 1, 3) [rad].
        Returns:
            :class:`MPCStep`. Never raises on finite input of the right shape; solver failures
            come back as a fallback status.
        """
        t0 = time.perf_counter()
        checked = self._step_input(angles, reference)
        if checked is None:
            return self._invalid(time.perf_counter() - t0)
        a, r, clipped = checked
        Rall = so3.rotations_batch(np.concatenate((a[None], r)))  # pose and reference at once
        R0, Rref = Rall[0], Rall[1:]
        lin = self._linearise(R0, self._nominal(Rref), Rref)
        St, which = self._S, 0
        attempts: list[QPAttempt] = []
        p = self.problem
        done = 0
        try:
            sol = self._solve_with_fallback(St, which, lin, attempts, 0)
            if not sol.found and self._Ssoft is not None:
                St, which = self._Ssoft, 1
                self._fill(St, lin)
                sol = self._solve_with_fallback(St, which, lin, attempts, 0)
            if not sol.found or sol.x is None:  # found: x is finite (checked by the QP layer)
                return self._fallback(lin, attempts, time.perf_counter() - t0, clipped)
            plan, d, slack = self._read(St, sol.x, lin)
            excess = self._plan_excess(R0, plan, Rref)
            while done < p.relinearisations and excess.beyond(p.plan_tolerance, slack):
                # SQP iteration: the QP linearised along the plan (its rollout is excess.lin),
                # warm started at it with this sample's duals
                done += 1
                lin_i = excess.lin
                self._fill(St, lin_i)
                duals = self._duals[which]
                sol_i = self._solve_with_fallback(St, which, lin_i, attempts, done, shift=False)
                if not sol_i.found or sol_i.x is None:
                    self._duals[which] = duals  # keep the last solution (and its duals)
                    break
                sol, lin = sol_i, lin_i
                plan, d, slack = self._read(St, sol.x, lin)
                excess = self._plan_excess(R0, plan, Rref)
        except Exception as exc:  # noqa: BLE001 - a per-sample call must not raise
            return self._fallback(lin, attempts, time.perf_counter() - t0, clipped, f"{type(exc).__name__}: {exc}")
        # the command is exact in the QP (the rate rows of k = 0 use the measured pose): its excess
        # can only be the QP's primal residual (plus rounding); anything more is not a solution
        if not excess.command_rate <= sol.primal_residual + K0_ROUNDING:
            self._duals = [None, None]
            return self._fallback(
                lin,
                attempts,
                time.perf_counter() - t0,
                clipped,
                f"solution rejected: the command's leg rates exceed their bounds by {excess.command_rate:.3g} m/s "
                f"at the measured pose (QP primal residual {sol.primal_residual:.3g})",
            )
        omega = plan[0].copy()
        self._plan, self._omega_prev = plan, omega
        if which:
            status = MPCStatus.SOLVED_SOFT
        else:
            status = MPCStatus.SOLVED if sol.status == QPStatus.SOLVED else MPCStatus.SOLVED_INACCURATE
        max_slack = np.maximum(slack.max(axis=0), 0.0) if slack is not None else (0.0, 0.0)
        return MPCStep(
            omega,
            lin.J[0] @ omega,
            status,
            functools.partial(predicted_angles, d, lin.R),
            plan,
            time.perf_counter() - t0,
            *_attempt_fields(attempts),
            clipped,
            (float(max_slack[0]), float(max_slack[1])),
            attempts[-1].solver,
            plan_check=excess.summary(),
            relinearisations=done,
        )

    # --------------------------------------------------------------- internal
    def _nominal(self, Rref: np.ndarray) -> np.ndarray:
        """Nominal omega (N, 3): previous plan shifted, else the reference's angular velocity."""
        if self._plan is not None:
            p = self._plan
            w = np.empty((self.horizon, 3))
            m = min(len(p) - 1, self.horizon)
            w[:m] = p[1 : m + 1]
            w[m:] = p[-1]
            return w
        return so3.increment_rates_batch(Rref, self.dt)

    def _linearise(self, R0: np.ndarray, wbar: np.ndarray, Rref: np.ndarray) -> Linearisation:
        lin = linearise(R0, wbar, Rref, self.settings.dt, self._moving, self._base)
        self._fill(self._S, lin)
        return lin

    def _fill(self, St: Structure, lin: Linearisation) -> None:
        St.fill(lin, (self._rate_lo, self._rate_hi, self._omega_prev))

    @staticmethod
    def _read(St: Structure, x: np.ndarray, lin: Linearisation) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Of the solution ``x`` of ``St`` (filled along ``lin``): the plan (N, 3) [rad/s], the
        deviations d_1..d_N (N, 3) [rad] and the slacks (N, 2) [m, rad] (None for the hard QP); copies."""
        slack = St.slacks(x).copy() if St.soft else None
        return St.omega(x).copy(), np.array(St.deviations(x, lin), dtype=np.float64), slack

    def _solve_with_fallback(
        self,
        St: Structure,
        which: int,
        lin: Linearisation,
        attempts: list[QPAttempt],
        linearisation: int,
        shift: bool = True,
    ):
        """Solve the QP in ``St`` (``which``: 0 hard, 1 soft) with the solver's handle; if that finds
        nothing and there is a fallback solver, the same QP with its handle. ``linearisation``: 0
        along the nominal plan, i >= 1 the i-th re-linearisation (duals not shifted: ``shift`` False)."""
        h, h_fb, record = (
            (self._handle, self._handle_fb, self.recorded_qps)
            if which == 0
            else (self._handle_soft, self._handle_soft_fb, self.recorded_soft_qps)
        )
        sol = self._solve(St, h, lin, record, which, shift)
        attempts.append(self._attempt(which, self.solver_name, sol, linearisation))
        if not sol.found and h_fb is not None:
            sol = self._solve(St, h_fb, lin, [], which, shift)
            attempts.append(self._attempt(which, self.fallback_solver or "", sol, linearisation))
        return sol

    @staticmethod
    def _attempt(which: int, solver: str, sol, linearisation: int) -> QPAttempt:
        return QPAttempt(
            bool(which),
            solver,
            QPStatus(sol.status),
            max(0, int(sol.iterations or 0)),
            float(sol.solve_time or 0.0),
            linearisation,
        )

    def _solve(self, St, h, lin: Linearisation, record: list, which: int, shift: bool = True):
        """Update handle ``h`` with the values in ``St``, warm start, solve. ``which``: 0 hard, 1 soft;
        ``shift``: the last duals advanced by one sample (a new sample), else as they are (the
        same sample re-linearised)."""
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
            y, z = St.shift_duals(*prev) if shift else prev
        h.warm_start(x=St.start(lin), y=y, z=z)
        sol = h.solve()
        ok = sol.found and sol.z is not None and (sol.y is not None or not St.n_eq)
        self._duals[which] = (sol.y, sol.z) if ok else None
        return sol

    def _fallback(
        self, lin: Linearisation, attempts: list[QPAttempt], elapsed: float, clipped: bool, message: str = ""
    ) -> MPCStep:
        """Shifted previous plan made admissible (no stuck leg moves, within the leg-rate bounds at the
        measured pose: :func:`~shoulder_opt.mpc.problem.fallback_command`), else zero (the plan is used up)."""
        omega, status, remaining = self._fallback_command(lin.J[0])
        return MPCStep(
            omega,
            lin.J[0] @ omega,
            status,
            np.tile(lin.theta[0], (self.horizon + 1, 1)),
            remaining,
            elapsed,
            *_attempt_fields(attempts),
            clipped,
            message=message,
        )


def build_mpc_qp(
    robot: HydraulicShoulder,
    angles: object,
    reference: object,
    problem: TrackingProblem | None = None,
    formulation: str = "sparse",
    soft: bool = False,
) -> QuadraticProgram:
    """The tracking QP of one sample, as a :class:`shoulder_opt.qp.QuadraticProgram`.

    ``angles`` (3,) [rad] the measured pose, ``reference`` (N+1, 3) [rad]; linearised along the
    reference (the nominal plan of a first call or after a reset), no previous command. ``soft``:
    the soft-limit QP (with slacks) instead of the hard one. Variables (sparse)
    ``x = (d_1..d_N, omega_0..omega_{N-1}[, s^l_1..s^l_N, s^w_1..s^w_N])``, (condensed)
    ``x = (omega_0..omega_{N-1}[, s^l, s^w])``; see :mod:`shoulder_opt.mpc.formulation`.
    No solver is set up.
    """
    problem = TrackingProblem() if problem is None else problem
    s = resolve(robot, problem)
    St = _structure(s, formulation, soft=bool(soft))
    a, r = check_step_input(angles, reference, s.horizon)
    if problem.clip_reference:
        r = np.clip(r, -s.theta_max, s.theta_max)
    Rall = so3.rotations_batch(np.concatenate((a[None], r)))
    Rref = Rall[1:]
    wbar = so3.increment_rates_batch(Rref, s.dt)
    lin = linearise(
        Rall[0],
        wbar,
        Rref,
        s.dt,
        np.ascontiguousarray(robot.moving_points, dtype=np.float64),
        np.ascontiguousarray(robot.base_points, dtype=np.float64),
    )
    St.fill(lin, (s.rate_lo, s.rate_hi, np.zeros(3)))
    return _problem(St)
