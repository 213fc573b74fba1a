"""Result of one MPC sample."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any
from enum import Enum

import numpy as np


class MPCStatus(str, Enum):
    """Outcome of :meth:`TrackingMPC.step` (and :meth:`NonlinearMPC.step`).

    ``SOLVED`` / ``SOLVED_INACCURATE``: the command is the QP (NLP) solution.
    ``SOLVED_SOFT``: the hard QP was infeasible (or failed); the command solves the QP with soft
    stroke / workspace limits (``MPCStep.max_slack`` says by how much the plan violates them).
    ``FALLBACK_PREVIOUS_PLAN``: the solver failed (see ``MPCStep.solver_status``); the command is
    the previous plan shifted by one sample, scaled into the leg-rate bounds at the measured pose.
    ``FALLBACK_ZERO``: the solver failed and no usable previous plan was left: zero rates (stop).
    """

    SOLVED = "solved"
    SOLVED_INACCURATE = "solved_inaccurate"
    SOLVED_SOFT = "solved_soft"
    FALLBACK_PREVIOUS_PLAN = "fallback_previous_plan"
    FALLBACK_ZERO = "fallback_zero"

    def __str__(self) -> str:
        return self.value

    @property
    def ok(self) -> bool:
        """True when the command comes from a solution (not a fallback)."""
        return self in (MPCStatus.SOLVED, MPCStatus.SOLVED_INACCURATE, MPCStatus.SOLVED_SOFT)


@dataclass(frozen=True)
class MPCStep:
    """One MPC sample.

    Attributes:
        omega: commanded platform angular velocity, base frame. Shape (3,) [rad/s].
        leg_rates: commanded leg rates ``J(R) omega`` at the measured pose. Shape (4,) [m/s].
        status: :class:`MPCStatus`.
        solver_status: the QP/NLP solver's own status string (e.g. ``"solved"``, ``"max_iter"``).
        predicted: predicted ZYX angles, k = 0..N (k = 0 is the measured pose). Shape (N+1, 3) [rad].
            The constructor takes the array or a zero-argument callable returning it: the QP MPC
            passes a callable so that the prediction (an SO(3) exponential and an angle
            extraction per sample, ~25 us at N = 20) is only computed when read, once.
        predicted_omega: planned angular velocities, k = 0..N-1. Shape (N, 3) [rad/s].
        solve_time: wall time of the whole ``step`` call [s].
        qp_time: time inside the solver [s].
        iterations: solver iterations (0 for a fallback without solve).
        reference_clipped: True if the reference left the workspace and was clipped into it.
        max_slack: largest planned violation of the soft limits over the horizon,
            ``(stroke [m], workspace [rad])`` (zero up to solver tolerance when the hard-constrained
            QP is feasible; zeros for a fallback).
        solver: the solver whose solution is the command (the controller's ``solver`` or its
            ``fallback_solver``; ``""`` for a fallback without solution).
    """

    omega: np.ndarray
    leg_rates: np.ndarray
    status: MPCStatus
    solver_status: str
    _predicted: Any = field(repr=False)
    predicted_omega: np.ndarray
    solve_time: float
    qp_time: float
    iterations: int
    reference_clipped: bool = False
    max_slack: tuple = (0.0, 0.0)
    solver: str = ""

    @cached_property
    def predicted(self) -> np.ndarray:
        """Predicted ZYX angles, k = 0..N. Shape (N+1, 3) [rad] (computed on first access)."""
        p = self._predicted
        return p() if callable(p) else p
