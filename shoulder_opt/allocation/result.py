"""Statuses and results of force allocation."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


class AllocationStatus(str, Enum):
    """Outcome of one allocation, most severe last (``code`` = position in this list).

    * ``optimal``: torque produced exactly, every requirement met, objective optimal;
    * ``preload_infeasible``: the required preload is impossible at this pose/torque; the forces
      achieve the largest possible minimum force instead (bounds and torque still exact);
    * ``rate_limited``: the force-step bound against ``previous`` cannot be met; the smallest
      achievable largest step is used instead (bounds and torque still exact);
    * ``singular`` (exact path): the working legs' rows of J are rank deficient (J of rank 2 or
      less with four working legs, or a singular structure of the remaining legs), so the forces
      that produce the torque are not unique and the exact path's one-dimensional closed form does
      not apply: the forces are the bounded least squares ones (torque produced, bounds met) but
      the objective, preload and step bound were **not** applied. The QP path solves such samples;
    * ``infeasible``: no admissible forces produce the torque; the forces minimise the torque
      error ``|J^T f - tau|`` within the bounds (see ``torque_error``; at a rank-deficient J, as
      for ``singular``, nothing else is applied to them); with a soft torque
      (``AllocationSpec.torque_weight``, QP path) also when the weighted optimum misses the torque
      by more than ``1e-5 (1 + |tau|)`` N m: the torque is then not produced either;
    * ``solver_failed``: the QP backend failed (QP path), or the bounded least squares gave nothing
      finite (exact path); forces are NaN.
    """

    OPTIMAL = "optimal"
    PRELOAD_INFEASIBLE = "preload_infeasible"
    RATE_LIMITED = "rate_limited"
    SINGULAR = "singular"
    INFEASIBLE = "infeasible"
    SOLVER_FAILED = "solver_failed"

    @property
    def ok(self) -> bool:
        """True for ``optimal``."""
        return self is AllocationStatus.OPTIMAL

    @property
    def torque_produced(self) -> bool:
        """True unless the torque could not be produced (``infeasible`` / ``solver_failed``)."""
        return self is not AllocationStatus.INFEASIBLE and self is not AllocationStatus.SOLVER_FAILED

    @property
    def code(self) -> int:
        """Small integer code (the position in the enum), as in :attr:`BatchAllocationResult.status`."""
        return STATUSES.index(self)


#: the statuses in code order: ``STATUSES[code]``
STATUSES: tuple[AllocationStatus, ...] = tuple(AllocationStatus)


def _view(lo: int, hi: int, doc: str) -> property:
    """A read-only property: ``data[lo:hi]``."""
    return property(lambda self: self.data[lo:hi], doc=doc)


def _number(index: int, kind: type, doc: str) -> property:
    """A read-only property: ``kind(data[index])`` (bool: nonzero)."""
    return property(lambda self: kind(self.data[index]), doc=doc)


@dataclass(frozen=True, slots=True, eq=False, init=False)
class AllocationResult:
    """One allocation (frozen; its arrays are read-only views of one buffer owned by the result).

    Stored fields:
        data: the allocation's numbers in one read-only float64 buffer (the layout of
            :mod:`shoulder_opt.allocation.exact`, then the wall time and the iterations as its
            last two entries); read them through the properties below.
        status: :class:`AllocationStatus`.
        solver: ``"nullspace"`` or the QP backend's name.

    Properties:
        solve_time: wall time of the call [s].
        iterations: QP iterations (0 on the exact path).
        forces: actuator forces ``f`` (push positive). Shape (4,) [N].
        torque_error: ``J^T f - tau``. Shape (3,) [N m].
        null_vector: unit ``n`` with ``J^T n = 0``, ``sum(n) > 0`` (NaN if J is rank deficient). Shape (4,) [1].
        minor_determinants: ``DM_i = det(J without row i)``. Shape (4,) [m^3/rad^3].
        internal_force: ``lambda = n . f``, the component along the unit null vector ``n`` [N].
        margin: smallest distance of a working actuator's force to its bounds [N] (>= 0).
        min_force: smallest force of a working actuator [N] (the preload achieved).
        near_singular: with three working legs, True if their 3x3 Jacobian's inverse condition
            number is below the spec's ``singular_tol``; always False with four working legs.

    Three stored fields rather than fourteen: the result is built once per control sample, and a
    frozen dataclass pays per stored field. The constructor sets the three slots through their
    descriptors (the generated frozen ``__init__`` goes through ``object.__setattr__`` per field:
    about 0.95 us against 0.5 us here); assignment after construction still raises
    ``FrozenInstanceError``.
    """

    data: np.ndarray = field(repr=False)
    status: AllocationStatus
    solver: str

    def __init__(self, data: np.ndarray, status: AllocationStatus, solver: str) -> None:
        _set_data(self, data)
        _set_status(self, status)
        _set_solver(self, solver)

    def __reduce__(self) -> tuple:
        # a pickled read-only array comes back writable: restore through a read-only copy
        return (_unpickled_result, (self.data, self.status, self.solver))

    def __repr__(self) -> str:
        return (
            f"AllocationResult(forces={self.forces.tolist()}, status={self.status.value!r}, "
            f"internal_force={self.internal_force:.6g}, margin={self.margin:.6g}, solver={self.solver!r})"
        )

    forces = _view(0, 4, "actuator forces f. Shape (4,) [N]")
    torque_error = _view(4, 7, "J^T f - tau. Shape (3,) [N m]")
    null_vector = _view(7, 11, "unit n with J^T n = 0. Shape (4,) [1]")
    minor_determinants = _view(11, 15, "DM_i = det(J without row i). Shape (4,) [m^3/rad^3]")
    internal_force = _number(15, float, "lambda = n . f [N]")
    margin = _number(16, float, "smallest distance of a working force to its bounds [N]")
    min_force = _number(17, float, "smallest working force [N]")
    near_singular = _number(18, bool, "the three working legs are near singular")
    solve_time = _number(-2, float, "wall time of the call [s]")
    iterations = _number(-1, int, "QP iterations (0 on the exact path)")

    @property
    def ok(self) -> bool:
        """True for ``optimal``."""
        return self.status is AllocationStatus.OPTIMAL

    @property
    def torque_produced(self) -> bool:
        """True unless the torque could not be produced (``infeasible`` / ``solver_failed``)."""
        return self.status.torque_produced


# the slots' descriptors (the class above is the one ``dataclass(slots=True)`` created)
_set_data, _set_status, _set_solver = (vars(AllocationResult)[name].__set__ for name in ("data", "status", "solver"))


def _unpickled_result(data: np.ndarray, status: AllocationStatus, solver: str) -> AllocationResult:
    data = np.array(data, dtype=np.float64)
    data.setflags(write=False)
    return AllocationResult(data, status, solver)


@dataclass(frozen=True)
class BatchAllocationResult:
    """Allocations over N samples (see :class:`AllocationResult` for the meaning of each field).

    Attributes:
        forces: Shape (N, 4) [N].
        status: Shape (N,) int8 codes of :class:`AllocationStatus` (``STATUSES[code]``; 0 = optimal).
        internal_force: Shape (N,) [N].
        torque_error: Shape (N, 3) [N m].
        margin: Shape (N,) [N].
        min_force: Shape (N,) [N].
        null_vectors: Shape (N, 4).
        minor_determinants: Shape (N, 4) [m^3/rad^3].
        near_singular: Shape (N,) bool.
        solve_time: wall time of the whole batch [s].
    """

    forces: np.ndarray
    status: np.ndarray
    internal_force: np.ndarray
    torque_error: np.ndarray
    margin: np.ndarray
    min_force: np.ndarray
    null_vectors: np.ndarray
    minor_determinants: np.ndarray
    near_singular: np.ndarray
    solve_time: float

    def __len__(self) -> int:
        return self.forces.shape[0]

    @property
    def statuses(self) -> tuple[AllocationStatus, ...]:
        """The status of each sample as :class:`AllocationStatus`. Length N."""
        return tuple(STATUSES[c] for c in self.status.tolist())

    @property
    def status_names(self) -> np.ndarray:
        """The status values as strings (``"optimal"``, ...). Shape (N,)."""
        return np.array([s.value for s in STATUSES])[self.status]

    @property
    def ok(self) -> np.ndarray:
        """True where the sample is ``optimal``. Shape (N,) bool."""
        return self.status == AllocationStatus.OPTIMAL.code

    @property
    def all_optimal(self) -> bool:
        """True if every sample is ``optimal``."""
        return bool(np.all(self.ok))
