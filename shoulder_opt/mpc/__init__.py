"""Trajectory-tracking MPC for the shoulder: QP-based real-time iteration and CasADi NMPC."""

from shoulder_opt.mpc._common import DEFAULT_LEG_RATE_LIMIT, leg_rate_bounds
from shoulder_opt.mpc.nmpc import NonlinearMPC
from shoulder_opt.mpc.qp_mpc import FORMULATIONS, TrackingMPC, build_mpc_qp
from shoulder_opt.mpc.result import MPCStatus, MPCStep

__all__ = ["TrackingMPC", "FORMULATIONS", "NonlinearMPC", "build_mpc_qp", "MPCStep", "MPCStatus", "leg_rate_bounds", "DEFAULT_LEG_RATE_LIMIT"]
