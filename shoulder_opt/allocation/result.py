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


#: layout of the result buffer (shared with the compiled kernels)
_F, _ERR, _N, _DM = slice(0, 4), slice(4, 7), slice(7, 11), slice(11, 15)
_LAM, _MARGIN, _MINF, _LEN = 15, 16, 17, 19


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

    Immutable (attributes cannot be rebound). The arrays are views of one float64 buffer that
    the exact path fills in a single call (that is what keeps a control-rate call cheap);
    copy them before modifying in place.
    """

    __slots__ = ("_buf", "status", "near_singular", "solve_time", "solver", "iterations")

    def __init__(self, forces, status, internal_force, torque_error, margin, min_force, null_vector,
                 minor_determinants, near_singular, solve_time, solver, iterations=0) -> None:
        buf = np.empty(_LEN)
        buf[_F], buf[_ERR], buf[_N], buf[_DM] = forces, torque_error, null_vector, minor_determinants
        buf[_LAM], buf[_MARGIN], buf[_MINF], buf[18] = internal_force, margin, min_force, np.nan
        _init(self, buf, AllocationStatus(status), bool(near_singular), float(solve_time), str(solver), int(iterations))

    @classmethod
    def _from_buffer(cls, buf, status, near_singular, solve_time, solver, iterations=0):
        """Internal: wrap a filled buffer (OUT_LEN float64) without copying or checks."""
        self = _new(cls)
        _init(self, buf, status, near_singular, solve_time, solver, iterations)
        return self

    def __setattr__(self, name, value):
        raise AttributeError(f"AllocationResult is immutable: cannot set {name!r}")

    def __delattr__(self, name):
        raise AttributeError(f"AllocationResult is immutable: cannot delete {name!r}")

    def __reduce__(self):
        return (AllocationResult._from_buffer,
                (self._buf.copy(), self.status, self.near_singular, self.solve_time, self.solver, self.iterations))

    def __repr__(self) -> str:
        return (f"AllocationResult(status={self.status.value!r}, forces={np.array2string(self.forces, precision=3)}, "
                f"internal_force={self.internal_force:.6g}, margin={self.margin:.6g}, solver={self.solver!r})")

    @property
    def forces(self) -> np.ndarray:
        return self._buf[_F]

    @property
    def torque_error(self) -> np.ndarray:
        return self._buf[_ERR]

    @property
    def null_vector(self) -> np.ndarray:
        return self._buf[_N]

    @property
    def minor_determinants(self) -> np.ndarray:
        return self._buf[_DM]

    @property
    def internal_force(self) -> float:
        return float(self._buf[_LAM])

    @property
    def margin(self) -> float:
        return float(self._buf[_MARGIN])

    @property
    def min_force(self) -> float:
        return float(self._buf[_MINF])

    @property
    def ok(self) -> bool:
        """True for ``optimal``."""
        return self.status is AllocationStatus.OPTIMAL

    @property
    def torque_produced(self) -> bool:
        """True unless the torque could not be produced (``infeasible`` / ``solver_failed``)."""
        return self.status not in (AllocationStatus.INFEASIBLE, AllocationStatus.SOLVER_FAILED)


# slot setters that bypass the immutability guard (construction only)
_new = object.__new__
_set_buf = AllocationResult._buf.__set__
_set_status = AllocationResult.status.__set__
_set_near = AllocationResult.near_singular.__set__
_set_time = AllocationResult.solve_time.__set__
_set_solver = AllocationResult.solver.__set__
_set_iterations = AllocationResult.iterations.__set__


def _init(self, buf, status, near_singular, solve_time, solver, iterations) -> None:
    _set_buf(self, buf)
    _set_status(self, status)
    _set_near(self, near_singular)
    _set_time(self, solve_time)
    _set_solver(self, solver)
    _set_iterations(self, iterations)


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
