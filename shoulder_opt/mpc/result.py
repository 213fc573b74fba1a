"""Result of one MPC sample: :class:`MPCStep`, its :class:`MPCStatus`, the :class:`QPAttempt` s and
the :class:`PlanCheck` of the plan."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from shoulder_opt._validation import read_only
from shoulder_opt.qp import QPStatus
from shoulder_opt.status import StatusEnum

__all__ = ["MPCStatus", "MPCStep", "PlanCheck", "QPAttempt"]


class MPCStatus(StatusEnum, ok=("solved", "solved_inaccurate", "solved_soft")):
    """Outcome of :meth:`TrackingMPC.step` (and :meth:`NonlinearMPC.step`).

    ``SOLVED`` / ``SOLVED_INACCURATE``: the command is the QP (NLP) solution.
    ``SOLVED_SOFT``: the hard QP was infeasible (or failed); the command solves the QP with soft
    stroke / workspace limits (``MPCStep.max_slack`` says by how much the plan violates them).
    ``FALLBACK_PREVIOUS_PLAN``: the solver failed (see ``MPCStep.qp_status``,
    ``soft_qp_status``); the command is the previous plan shifted by one sample, scaled into the
    leg-rate bounds at the measured pose.
    ``FALLBACK_ZERO``: the solver failed and no usable previous plan was left: zero rates (stop).
    ``INVALID_INPUT``: finite angles or reference no pose can have (beyond
    :data:`~shoulder_opt.mpc.problem.MAX_ANGLE`); nothing was solved, zero rates.
    ``.ok``: the command comes from a solution (not a fallback) and has been checked: its leg rates
    ``J(R_0) omega_0`` at the measured pose are within the current leg-rate bounds to the QP's
    primal residual (the QP layer's accuracy contract; for the NMPC: to
    ``TrackingProblem.plan_tolerance``); a solution failing that check is a fallback. ``.ok``
    says nothing about the plan beyond ``k = 0``: the QP MPC linearises the later rows along a
    nominal plan, and the excess of the plan over the limits at its own poses is in
    :attr:`MPCStep.plan_check`.
    """

    SOLVED = "solved"
    SOLVED_INACCURATE = "solved_inaccurate"
    SOLVED_SOFT = "solved_soft"
    FALLBACK_PREVIOUS_PLAN = "fallback_previous_plan"
    FALLBACK_ZERO = "fallback_zero"
    INVALID_INPUT = "invalid_input"


@dataclass(frozen=True)
class QPAttempt:
    """One QP solve of a sample: ``soft`` (False: the hard-limit QP), the ``solver`` name, its
    :class:`~shoulder_opt.qp.QPStatus`, ``iterations``, ``solve_time`` [s] and ``linearisation``
    (0: linearised along the nominal plan; ``i >= 1``: the ``i``-th re-linearisation along the
    plan of the solve before, see ``TrackingProblem.relinearisations``)."""

    soft: bool
    solver: str
    status: QPStatus
    iterations: int
    solve_time: float
    linearisation: int = 0


@dataclass(frozen=True)
class PlanCheck:
    """The plan of a solved sample checked at its own poses.

    The poses are the exact rollout of the planned angular velocities from the measured pose,
    ``R_0`` = measured, ``R_{k+1} = exp([omega_k dt]x) R_k`` (what the plant would do if it followed
    the plan); the limits are the ones the controller imposes (after the margins and the leg
    failures: ``MPCSettings.rate_lo/rate_hi`` or ``leg_rate_bounds``, ``stroke``, ``theta_max``).
    Every excess is ``max(violation, 0)``: 0.0 when the plan keeps that limit everywhere; the
    ``*_k`` fields say where the largest one is (None when there is none).

    Attributes:
        rate: largest excess of the leg rates ``J(R_k) omega_k`` over the leg-rate bounds,
            k = 0..N-1 [m/s].
        rate_k: its sample k.
        stroke: largest excess of the leg lengths at ``R_k`` over the stroke, k = 1..N [m].
        stroke_k: its sample k.
        workspace: largest excess of ``|theta(R_k)|`` (ZYX angles) over ``theta_max``, k = 1..N [rad].
        workspace_k: its sample k.
        command_rate: the excess at k = 0, the command itself [m/s] (exact in the QP: the rate rows
            of k = 0 use the measured pose; a step is ``ok`` only when this is within the solver's
            primal residual).
    """

    rate: float
    rate_k: int | None
    stroke: float
    stroke_k: int | None
    workspace: float
    workspace_k: int | None
    command_rate: float

    def within(self, tolerance: float) -> bool:
        """True when every excess is at most ``tolerance`` [m/s for rates, m for strokes, rad for angles]."""
        return self.rate <= tolerance and self.stroke <= tolerance and self.workspace <= tolerance


@dataclass(frozen=True)
class MPCStep:
    """One MPC sample. Arrays are read-only copies (never the controller's state).

    Attributes:
        omega: commanded platform angular velocity, base frame. Shape (3,) [rad/s].
        leg_rates: commanded leg rates ``J(R) omega`` at the measured pose. Shape (4,) [m/s].
        status: :class:`MPCStatus`.
        qp_status: status of the hard-limit QP (after the controller's ``fallback_solver``, if it
            re-solved it); None for the NMPC or when no QP was solved (an exception, see ``message``).
        soft_qp_status: status of the soft-limit re-solve, None when there was none.
        attempts: every QP solve of the sample, in order (:class:`QPAttempt`).
        predicted: predicted ZYX angles, k = 0..N (k = 0 is the measured pose). Shape (N+1, 3) [rad]
            (computed on first access: ``prediction`` is the array or a zero-argument callable).
        predicted_omega: planned angular velocities, k = 0..N-1. Shape (N, 3) [rad/s].
        solve_time: wall time of the whole ``step`` call [s].
        qp_time: time inside the solver(s) [s].
        iterations: solver iterations, summed over the attempts (0 for a fallback without solve).
        reference_clipped: True if the reference left the workspace and was clipped into it.
        max_slack: largest planned violation of the soft limits over the horizon,
            ``(stroke [m], workspace [rad])`` (zeros unless ``status`` is ``SOLVED_SOFT``).
        solver: the solver whose solution is the command (the controller's ``solver`` or its
            ``fallback_solver``; ``""`` for a fallback without solution).
        message: the NLP solver's return status (NMPC), or the exception a solve raised, or why
            a solution was rejected; else ``""``.
        plan_check: the :class:`PlanCheck` of ``predicted_omega`` at its own poses (every solved
            step; None for a fallback or invalid input).
        relinearisations: re-linearisations done this sample (QP MPC, see
            ``TrackingProblem.relinearisations``; 0 for the NMPC).
    """

    omega: np.ndarray
    leg_rates: np.ndarray
    status: MPCStatus
    prediction: np.ndarray | Callable[[], np.ndarray] = field(repr=False)
    predicted_omega: np.ndarray
    solve_time: float
    qp_time: float
    iterations: int
    qp_status: QPStatus | None = None
    soft_qp_status: QPStatus | None = None
    attempts: tuple[QPAttempt, ...] = ()
    reference_clipped: bool = False
    max_slack: tuple[float, float] = (0.0, 0.0)
    solver: str = ""
    message: str = ""
    plan_check: PlanCheck | None = None
    relinearisations: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "omega", read_only(self.omega))
        object.__setattr__(self, "leg_rates", read_only(self.leg_rates))
        object.__setattr__(self, "predicted_omega", read_only(self.predicted_omega))
        if not callable(self.prediction):
            object.__setattr__(self, "prediction", read_only(self.prediction))

    @cached_property
    def predicted(self) -> np.ndarray:
        """Predicted ZYX angles, k = 0..N. Shape (N+1, 3) [rad] (read-only, computed on first access)."""
        p = self.prediction
        return read_only(p()) if callable(p) else p


def invalid_input_step(horizon: int, elapsed: float) -> MPCStep:
    """The step of angles no pose can have (beyond ``MAX_ANGLE``): ``invalid_input``, nothing
    solved, zero command, NaN prediction. ``elapsed`` [s]: the call's wall time so far."""
    return MPCStep(
        np.zeros(3),
        np.zeros(4),
        MPCStatus.INVALID_INPUT,
        np.full((horizon + 1, 3), np.nan),
        np.zeros((horizon, 3)),
        elapsed,
        0.0,
        0,
        message="angles or reference beyond +-MAX_ANGLE rad: not a pose",
    )
