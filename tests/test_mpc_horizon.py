"""The horizon bounds: TrackingProblem's MAX_HORIZON, the condensed form's CONDENSED_MAX_HORIZON."""

from __future__ import annotations

import pytest

from shoulder_opt.errors import ControlError
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.mpc import TrackingMPC, TrackingProblem
from shoulder_opt.mpc.problem import MAX_HORIZON
from shoulder_opt.mpc.qp_mpc import CONDENSED_MAX_HORIZON

ROBOT = HydraulicShoulder()


@pytest.mark.parametrize("horizon", [MAX_HORIZON + 1, 100000])
def test_horizon_beyond_the_bound_is_refused(horizon):
    with pytest.raises(ControlError, match=rf"horizon must be an integer in 1\.\.{MAX_HORIZON} .*MAX_HORIZON"):
        TrackingProblem(horizon=horizon)


def test_horizon_bounds():
    assert TrackingProblem(horizon=MAX_HORIZON).horizon == MAX_HORIZON
    with pytest.raises(ControlError, match="formulation='condensed' takes a horizon of at most"):
        TrackingMPC(ROBOT, TrackingProblem(horizon=CONDENSED_MAX_HORIZON + 1), formulation="condensed")
