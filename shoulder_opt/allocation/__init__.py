"""Force allocation for the actuator-redundant Hydraulic Shoulder (``tau = J^T f``, 4 legs, 3 DOF).

``ForceAllocator`` chooses the internal force (null space of ``J^T``) by an objective, within the
actuator bounds, on an exact closed-form path (``solver="nullspace"``) or through the QP layer.
"""

from shoulder_opt.allocation.allocator import ForceAllocator
from shoulder_opt.allocation.result import AllocationResult, AllocationStatus, BatchAllocationResult, Objective
from shoulder_opt.allocation.spec import DEFAULT_PRELOAD, AllocationSpec, make_spec

__all__ = [
    "ForceAllocator",
    "AllocationResult",
    "AllocationStatus",
    "BatchAllocationResult",
    "Objective",
    "AllocationSpec",
    "make_spec",
    "DEFAULT_PRELOAD",
    "build_allocation_qp",
]


def __getattr__(name):
    if name == "build_allocation_qp":
        from shoulder_opt.allocation.qp_path import build_allocation_qp

        return build_allocation_qp
    raise AttributeError(name)
