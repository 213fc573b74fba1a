"""Force allocation for the actuator-redundant Hydraulic Shoulder (``tau = J^T f``, 4 legs, 3 DOF).

An :class:`AllocationSpec` describes the problem (objective, actuators, requirements);
``ForceAllocator(robot, spec, solver)`` solves it every control sample, on the exact closed-form
path (``solver="nullspace"``, :mod:`shoulder_opt.allocation.exact`) or through the QP layer;
:func:`build_allocation_qp` gives the QP of one sample to inspect.
"""

from shoulder_opt.allocation.allocator import ForceAllocator
from shoulder_opt.allocation.qp_path import build_allocation_qp
from shoulder_opt.allocation.result import (
    STATUSES,
    AllocationResult,
    AllocationStatus,
    BatchAllocationResult,
)
from shoulder_opt.allocation.spec import DEFAULT_PRELOAD, AllocationSpec, Objective

__all__ = [
    "DEFAULT_PRELOAD",
    "STATUSES",
    "AllocationResult",
    "AllocationSpec",
    "AllocationStatus",
    "BatchAllocationResult",
    "ForceAllocator",
    "Objective",
    "build_allocation_qp",
]
