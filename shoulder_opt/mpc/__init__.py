"""Trajectory-tracking MPC for the shoulder: QP-based real-time iteration and CasADi NMPC.

:class:`TrackingProblem` describes what is optimised; :class:`TrackingMPC` (QP) and
:class:`NonlinearMPC` (NLP) solve it per sample; :func:`build_mpc_qp` returns the QP of one sample.
"""

from shoulder_opt.mpc.nmpc import NonlinearMPC
from shoulder_opt.mpc.problem import MPCSettings, TrackingProblem, leg_rate_bounds
from shoulder_opt.mpc.qp_mpc import FORMULATIONS, TrackingMPC, build_mpc_qp
from shoulder_opt.mpc.result import MPCStatus, MPCStep, QPAttempt

__all__ = [
    "FORMULATIONS",
    "MPCSettings",
    "MPCStatus",
    "MPCStep",
    "NonlinearMPC",
    "QPAttempt",
    "TrackingMPC",
    "TrackingProblem",
    "build_mpc_qp",
    "leg_rate_bounds",
]
