"""Value types of force allocation: objectives, statuses, results."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np


class Objective(str, Enum):
    """How the internal force (the redundancy) is chosen.

    * ``min_norm``: minimum weighted 2-norm ``f^T W f`` (no internal force beyond what the bounds force);
    * ``preload``: every working actuator pushes with at least ``preload`` N, minimum norm among those;
    * ``max_margin``: maximise ``min_i min(f_i - lower_i, upper_i - f_i)`` (distance to the bounds);
    * ``min_max``: minimise ``max_i |f_i|``.
    """

    MIN_NORM = "min_norm"
    PRELOAD = "preload"
    MAX_MARGIN = "max_margin"
    MIN_MAX = "min_max"


class AllocationStatus(str, Enum):
    """Outcome of one allocation, most severe last.

    * ``optimal``: torque produced exactly, every requirement met, objective optimal;
    * ``preload_infeasible``: the required preload is impossible at this pose/torque; the forces
      achieve the largest possible minimum force instead (bounds and torque still exact);
    * ``rate_limited``: the force-step bound against ``previous`` cannot be met; the smallest
      achievable largest step is used instead (bounds and torque still exact);
    * ``infeasible``: no admissible forces produce the torque; the forces minimise the torque
      error ``|J^T f - tau|`` within the bounds (see ``torque_error``);
    * ``solver_failed``: (QP path only) the QP backend failed; forces are NaN.
    """

    OPTIMAL = "optimal"
    PRELOAD_INFEASIBLE = "preload_infeasible"
    RATE_LIMITED = "rate_limited"
    INFEASIBLE = "infeasible"
    SOLVER_FAILED = "solver_failed"


@dataclass(frozen=True)
class AllocationResult:
    """One allocation.

    Attributes:
        forces: actuator forces ``f`` (push positive). Shape (4,) [N].
        status: :class:`AllocationStatus`.
        internal_force: ``lambda = n . f``, the component along the unit null vector ``n`` [N].
        torque_error: ``J^T f - tau``. Shape (3,) [N m].
        margin: smallest distance of a working actuator's force to its bounds [N] (>= 0).
        min_force: smallest force of a working actuator [N] (the preload achieved).
        null_vector: unit ``n`` with ``J^T n = 0``, ``sum(n) > 0``. Shape (4,) [1].
        minor_determinants: ``DM_i = det(J without row i)``. Shape (4,) [m^3/rad^3].
        near_singular: with a failed actuator, True if the remaining three-leg structure is near
            singular (inverse condition number of its 3x3 Jacobian below the allocator's
            ``singular_tol``); always False with four working legs.
        solve_time: wall time of the call [s].
        solver: ``"nullspace"`` or the QP backend's name.
        iterations: QP iterations (0 on the exact path).
    """

    forces: np.ndarray
    status: AllocationStatus
    internal_force: float
    torque_error: np.ndarray
    margin: float
    min_force: float
    null_vector: np.ndarray
    minor_determinants: np.ndarray
    near_singular: bool
    solve_time: float
    solver: str
    iterations: int = 0

    @property
    def ok(self) -> bool:
        """True for ``optimal``."""
        return self.status is AllocationStatus.OPTIMAL

    @property
    def torque_produced(self) -> bool:
        """True unless the torque could not be produced (``infeasible`` / ``solver_failed``)."""
        return self.status not in (AllocationStatus.INFEASIBLE, AllocationStatus.SOLVER_FAILED)


@dataclass(frozen=True)
class BatchAllocationResult:
    """Allocations over N samples (see :class:`AllocationResult` for the meaning of each field).

    Attributes:
        forces: Shape (N, 4) [N].
        status: Shape (N,) str array of :class:`AllocationStatus` values (``== "optimal"`` works).
        internal_force: Shape (N,) [N].
        torque_error: Shape (N, 3) [N m].
        margin: Shape (N,) [N].
        min_force: Shape (N,) [N].
        null_vectors: Shape (N, 4).
        solve_time: wall time of the whole batch [s].
    """

    forces: np.ndarray
    status: np.ndarray
    internal_force: np.ndarray
    torque_error: np.ndarray
    margin: np.ndarray
    min_force: np.ndarray
    null_vectors: np.ndarray
    solve_time: float

    def __len__(self) -> int:
        return self.forces.shape[0]

    @property
    def all_optimal(self) -> bool:
        """True if every sample is ``optimal``."""
        return bool(np.all(self.status == AllocationStatus.OPTIMAL.value))
