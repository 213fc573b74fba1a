"""What the two tracking controllers share (:class:`~shoulder_opt.mpc.TrackingMPC` and
:class:`~shoulder_opt.mpc.NonlinearMPC`): the problem and its resolved settings, the leg-rate
bounds after leg failures, the previous plan and command, the checks of a step's input and the
admissible fallback command when a solve fails."""

from __future__ import annotations

from typing import NoReturn, SupportsIndex

import numpy as np

from shoulder_opt.errors import ControlError
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.mpc.linearisation import Linearisation, linearise, plan_excess
from shoulder_opt.mpc.problem import (
    MPCSettings,
    TrackingProblem,
    apply_leg_failure,
    check_step_input,
    fallback_command,
    plausible_step_input,
    resolve,
)
from shoulder_opt.mpc.result import MPCStatus, MPCStep, PlanCheck, invalid_input_step

__all__ = ["MPCController", "PlanExcess"]


class PlanExcess:
    """The excess of a plan over the controller's limits, per sample, at the plan's own poses.

    ``lin``: the :class:`~shoulder_opt.mpc.linearisation.Linearisation` along the plan (its ``R``
    is the exact rollout from the measured pose; ``J``, ``lengths``, ``theta`` at those poses);
    ``values`` (3, N): the leg rates [m/s] at k = 0..N-1, the strokes [m] and the workspace [rad]
    at k = 1..N, largest violation over the legs / axes (:func:`~shoulder_opt.mpc.linearisation.plan_excess`),
    negative when within. :meth:`summary` is the :class:`PlanCheck`.
    """

    def __init__(
        self, lin: Linearisation, plan: np.ndarray, rate_lo: np.ndarray, rate_hi: np.ndarray, settings: MPCSettings
    ) -> None:
        self.lin = lin
        lmin, lmax = settings.stroke
        self.values = plan_excess(lin.J, lin.lengths, lin.theta, plan, rate_lo, rate_hi, lmin, lmax, settings.theta_max)

    @property
    def command_rate(self) -> float:
        """The excess of the command (k = 0) over the leg-rate bounds [m/s] (negative: within)."""
        return float(self.values[0, 0])

    def summary(self) -> PlanCheck:
        """The largest excess of each kind and where (see :class:`PlanCheck`)."""
        v = self.values
        i = v.argmax(axis=1)
        e = [float(v[kind, i[kind]]) for kind in range(3)]
        k = [int(i[kind]) + (kind > 0) if e[kind] > 0 else None for kind in range(3)]
        return PlanCheck(
            rate=max(e[0], 0.0),
            rate_k=k[0],
            stroke=max(e[1], 0.0),
            stroke_k=k[1],
            workspace=max(e[2], 0.0),
            workspace_k=k[2],
            command_rate=max(self.command_rate, 0.0),
        )

    def beyond(self, tolerance: float, slack: np.ndarray | None = None) -> bool:
        """True when the plan exceeds a limit by more than ``tolerance`` [m/s, m, rad]; ``slack``
        (N, 2) [m, rad]: the soft QP's planned stroke / workspace violation, which is allowed."""
        v = self.values if slack is None else self.values - np.vstack((np.zeros(len(slack)), slack.T))
        return bool(v.max() > tolerance)


class MPCController:
    """Base of the tracking controllers (not used on its own).

    Args:
        robot: :class:`~shoulder_opt.kinematics.HydraulicShoulder`.
        problem: the :class:`~shoulder_opt.mpc.TrackingProblem`; None: ``TrackingProblem()``.
    Raises:
        ControlError: a bad problem.
    """

    def __init__(self, robot: HydraulicShoulder, problem: TrackingProblem | None) -> None:
        self.problem = TrackingProblem() if problem is None else problem
        self.settings: MPCSettings = resolve(robot, self.problem)
        self.robot = robot
        self.horizon, self.dt = self.settings.horizon, self.settings.dt
        self._moving = np.ascontiguousarray(robot.moving_points, dtype=np.float64)
        self._base = np.ascontiguousarray(robot.base_points, dtype=np.float64)
        self._rate_lo, self._rate_hi = self.settings.rate_lo.copy(), self.settings.rate_hi.copy()
        #: failed legs (0..3) and their mode, as set by :meth:`set_leg_failure`
        self.failed_legs: dict[int, str] = {}
        self._plan: np.ndarray | None = None
        self._omega_prev = np.zeros(3)

    @property
    def leg_rate_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Current per-leg bounds ``(lo, hi)`` [m/s] (after :meth:`set_leg_failure`). Copies, shape (4,) each."""
        return self._rate_lo.copy(), self._rate_hi.copy()

    def reset(self) -> None:
        """Forget the previous plan and command."""
        self._plan = None
        self._omega_prev = np.zeros(3)

    def set_leg_failure(self, leg: int, mode: str | None) -> None:
        """Tell the controller that leg ``leg`` (0..3) failed.

        ``mode="stuck"``: the leg is locked, its rate bound becomes ``[0, 0]`` (the platform can
        only move in the 2-D set of omega with ``J_i omega = 0``). ``mode="limp"``: the leg is
        passive (valve open / removed), its rate bound is dropped. ``mode=None`` restores it.
        Raises ControlError on a bad leg or mode.
        """
        apply_leg_failure(self.settings, self._rate_lo, self._rate_hi, self.failed_legs, leg, mode)

    def _step_input(self, angles: object, reference: object) -> tuple[np.ndarray, np.ndarray, bool] | None:
        """``(angles (3,), reference (N+1, 3) clipped into the workspace if the problem says so,
        clipped)``; None for angles no pose can have. Raises ControlError on bad shapes or non-finite input."""
        a, r = check_step_input(angles, reference, self.horizon)
        if not plausible_step_input(a, r):
            return None
        lim = self.settings.theta_max
        if self.problem.clip_reference and (r.max() > lim or r.min() < -lim):
            return a, np.clip(r, -lim, lim), True
        return a, r, False

    def _plan_excess(self, R0: np.ndarray, plan: np.ndarray, Rref: np.ndarray) -> PlanExcess:
        """The :class:`PlanExcess` of ``plan`` (N, 3) [rad/s] from the measured pose ``R0`` (3, 3)
        (``Rref`` (N+1, 3, 3): the reference, for the linearisation along the plan)."""
        lin = linearise(R0, plan, Rref, self.dt, self._moving, self._base)
        return PlanExcess(lin, plan, self._rate_lo, self._rate_hi, self.settings)

    def _invalid(self, elapsed: float) -> MPCStep:
        """``invalid_input`` (see :func:`invalid_input_step`); the previous command is forgotten."""
        self._omega_prev = np.zeros(3)
        return invalid_input_step(self.horizon, elapsed)

    def _fallback_command(self, J0: np.ndarray) -> tuple[np.ndarray, MPCStatus, np.ndarray]:
        """After a failed solve: ``(omega (3,) [rad/s], status, remaining plan (N, 3) [rad/s])``.

        The previous plan shifted by one sample, its first command made admissible at the measured
        pose's Jacobian ``J0`` (4, 3) (no stuck leg moves, within the leg-rate bounds:
        :func:`~shoulder_opt.mpc.problem.fallback_command`); zero when nothing usable is left.
        The plan is consumed by one sample and the command becomes the previous one."""
        status, omega = MPCStatus.FALLBACK_ZERO, np.zeros(3)
        if self._plan is not None and len(self._plan) > 1:
            self._plan = self._plan[1:]
            cand = fallback_command(J0, self._plan[0], self._rate_lo, self._rate_hi)
            if cand is not None:
                omega, status = cand, MPCStatus.FALLBACK_PREVIOUS_PLAN
        else:
            self._plan = None
        self._omega_prev = omega
        remaining = np.zeros((self.horizon, 3))
        if self._plan is not None:
            remaining[: min(self.horizon, len(self._plan))] = self._plan[: self.horizon]
        return omega, status, remaining

    def __copy__(self) -> NoReturn:
        self.__reduce_ex__(2)

    def __deepcopy__(self, memo: dict) -> NoReturn:
        self.__reduce_ex__(2)

    def __reduce_ex__(self, protocol: SupportsIndex) -> NoReturn:
        raise ControlError(
            f"a {type(self).__name__} holds persistent solver handles (native solver state) and cannot be "
            "copied or pickled; build another one from the same robot, problem and solver settings"
        )
