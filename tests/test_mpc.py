"""TrackingMPC: bad input, fallbacks, statuses, model consistency against the exact kinematics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shoulder_opt import so3
from shoulder_opt.errors import ControlError
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.mpc import (
    MPCStatus,
    NonlinearMPC,
    TrackingMPC,
    TrackingProblem,
    build_mpc_qp,
)
from shoulder_opt.qp import QPStatus, solve
from shoulder_opt.trajectories import FigureEightTrajectory

ROBOT = HydraulicShoulder()
TRAJ = FigureEightTrajectory(math.radians(20), 3.0)
MAX_ITER, INFEASIBLE = QPStatus.MAX_ITER, QPStatus.PRIMAL_INFEASIBLE


def P(**kwargs) -> TrackingProblem:
    return TrackingProblem(**kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"horizon": 0}, "horizon"),
        ({"horizon": 2.5}, "horizon"),
        ({"dt": -0.01}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"tracking_weight": -1.0}, "tracking_weight"),
        ({"tracking_weight": 0.0}, "tracking_weight"),
        ({"input_weight": [1, 2]}, "input_weight"),
        ({"input_weight": 0.0, "input_change_weight": 0.0}, "positive definite"),
        ({"leg_rate_limit": -0.1}, "leg_rate_limit"),
        ({"leg_rate_limit": [0.1, 0.2]}, "leg_rate_limit"),
        ({"max_angular_acceleration": 0.0}, "max_angular_acceleration"),
        ({"workspace_margin": -1e-3}, "workspace_margin"),
        ({"leg_rate_margin": 1.5}, "leg_rate_margin"),
        ({"constraint_penalty": (1.0, -1.0)}, "constraint_penalty"),
        ({"constraint_penalty_quadratic": 3.0}, "constraint_penalty_quadratic"),
        ({"actuators": [object()] * 4}, "velocity_bounds"),
        ({"soft_constraints": "False"}, "soft_constraints must be True or False"),  # a string is not a flag
        ({"clip_reference": 1}, "clip_reference must be True or False"),
        ({"constraint_penalty": object()}, "constraint_penalty"),
        ({"leg_rate_limit": "abc"}, "leg_rate_limit"),
    ],
)
def test_bad_problem(kwargs, match):
    with pytest.raises(ControlError, match=match):
        TrackingProblem(**kwargs)


def test_problem_is_frozen_and_normalised():
    p = TrackingProblem(tracking_weight=2.0, leg_rate_limit=0.3, input_weight=[1, 2, 3])
    assert p.tracking_weight == (2.0, 2.0, 2.0) and p.input_weight == (1.0, 2.0, 3.0)
    assert p.leg_rate_limit == (0.3,) * 4 and p == TrackingProblem(
        tracking_weight=[2, 2, 2], leg_rate_limit=[0.3] * 4, input_weight=(1, 2, 3)
    )
    with pytest.raises(AttributeError):
        p.horizon = 3  # type: ignore[misc]
    lo, hi = TrackingMPC(ROBOT, P(horizon=3, leg_rate_limit=0.3, leg_rate_margin=0.1)).leg_rate_bounds
    np.testing.assert_allclose(hi, 0.27) and np.testing.assert_allclose(lo, -0.27)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"problem": P(workspace_margin=1.0)}, "workspace_margin"),  # larger than the robot's 30 deg box
        ({"problem": P(stroke_margin=1.0)}, "stroke_margin"),
        ({"problem": {"horizon": 5}}, "TrackingProblem"),
        ({"formulation": "dense"}, "formulation"),
        ({"solver": "no-such-solver"}, "solver"),
        ({"solver": 3}, "solver"),
        ({"solver_settings": 3}, "solver_settings"),
        ({"fallback_solver": "no-such-solver"}, "fallback QP solver"),
        ({"fallback_solver": 3}, "fallback_solver"),
        ({"fallback_solver": "osqp", "fallback_solver_settings": 5}, "fallback_solver_settings"),
    ],
)
def test_bad_construction_arguments(kwargs, match):
    kwargs.setdefault("problem", P(horizon=3))
    with pytest.raises(ControlError, match=match):
        TrackingMPC(ROBOT, **kwargs)


def test_bad_robot():
    with pytest.raises(ControlError, match="HydraulicShoulder"):
        TrackingMPC("robot")


def test_bad_step_input():
    mpc = TrackingMPC(ROBOT, P(horizon=5))
    ref = np.zeros((6, 3))
    with pytest.raises(ControlError, match=r"angles must have shape \(3,\)"):
        mpc.step(np.zeros(2), ref)
    with pytest.raises(ControlError, match=r"\(6, 3\)"):
        mpc.step(np.zeros(3), np.zeros((5, 3)))
    with pytest.raises(ControlError, match="finite"):
        mpc.step([0.0, np.nan, 0.0], ref)
    with pytest.raises(ControlError, match="numeric"):
        mpc.step("abc", ref)
    with pytest.raises(ControlError, match="leg"):
        mpc.set_leg_failure(4, "stuck")
    with pytest.raises(ControlError, match="mode"):
        mpc.set_leg_failure(0, "broken")


def test_command_is_consistent_and_within_bounds():
    mpc = TrackingMPC(ROBOT, P(horizon=10))
    lo, hi = mpc.leg_rate_bounds
    q = np.radians([10.0, -5.0, 8.0])
    s = mpc.step(q, TRAJ.horizon(0.4, 0.01, 10))
    assert s.status == MPCStatus.SOLVED
    np.testing.assert_allclose(s.leg_rates, ROBOT.jacobian(q) @ s.omega, atol=1e-12)
    assert np.all(s.leg_rates <= hi + 1e-6) and np.all(s.leg_rates >= lo - 1e-6)
    np.testing.assert_allclose(s.predicted[0], q, atol=1e-12)
    assert s.predicted.shape == (11, 3) and s.predicted_omega.shape == (10, 3)
    assert s.solve_time > 0 and s.iterations > 0


def test_prediction_matches_exact_rollout():
    """The QP's linear prediction against rolling the planned omegas through expm (scipy)."""
    mpc = TrackingMPC(ROBOT, P(horizon=15))
    q = TRAJ.angles(0.2) + np.radians([1.0, -1.0, 0.5])  # start off the reference
    worst = []
    for k in range(4):
        s = mpc.step(q, TRAJ.horizon(0.2 + 0.01 * k, 0.01, 15))
        R = so3.rotation_from_angles(q)
        err = 0.0
        for j in range(15):
            R = so3.exp(s.predicted_omega[j] * 0.01) @ R
            err = max(err, np.linalg.norm(so3.log(R @ so3.rotation_from_angles(s.predicted[j + 1]).T)))
        worst.append(err)
        q = so3.angles_from_rotation(so3.exp(s.omega * 0.01) @ so3.rotation_from_angles(q))
    # first call linearised along the reference, 1.7 deg away: second-order error (~(0.03 rad)^2 / 4)
    assert worst[0] < 5e-4
    # then along the previous plan (real-time iteration): the error vanishes as the plan settles
    assert worst[1] < 1e-6 and worst[3] < 1e-7


def test_max_iter_one_falls_back():
    mpc = TrackingMPC(ROBOT, P(horizon=10), solver_settings={"max_iter": 1})
    s = mpc.step(np.radians([5.0, 0, 0]), TRAJ.horizon(0.0, 0.01, 10))
    assert s.status == MPCStatus.FALLBACK_ZERO and not s.status.ok
    assert (s.qp_status, s.soft_qp_status) == (MAX_ITER, MAX_ITER)  # hard QP, then the soft one
    assert [(t.soft, t.solver, t.status, t.iterations) for t in s.attempts] == [
        (False, "osqp", MAX_ITER, 1),
        (True, "osqp", MAX_ITER, 1),
    ]
    assert s.iterations == 2 and s.solver == "" and s.message == ""
    np.testing.assert_array_equal(s.omega, 0.0)
    hard_only = TrackingMPC(ROBOT, P(horizon=10, soft_constraints=False), solver_settings={"max_iter": 1})
    s = hard_only.step(np.radians([5.0, 0, 0]), TRAJ.horizon(0.0, 0.01, 10))
    assert s.status == MPCStatus.FALLBACK_ZERO and (s.qp_status, s.soft_qp_status) == (MAX_ITER, None)


def test_fallback_solver_solves_what_the_solver_does_not():
    """OSQP limited to one iteration cannot solve; the fallback re-solves the same QP, and its
    command equals that of a controller running the fallback solver alone."""
    pytest.importorskip("daqp")
    q, ref = np.radians([5.0, 0, 0]), TRAJ.horizon(0.0, 0.01, 10)
    mpc = TrackingMPC(ROBOT, P(horizon=10), solver_settings={"max_iter": 1}, fallback_solver="qpsolvers:daqp")
    s = mpc.step(q, ref)
    assert s.status == MPCStatus.SOLVED and s.solver == "qpsolvers:daqp"
    assert (s.qp_status, s.soft_qp_status) == (QPStatus.SOLVED, None)
    assert [(t.solver, t.status) for t in s.attempts] == [("osqp", MAX_ITER), ("qpsolvers:daqp", QPStatus.SOLVED)]
    alone = TrackingMPC(ROBOT, P(horizon=10), solver="qpsolvers:daqp").step(q, ref)
    assert alone.solver == "qpsolvers:daqp"
    np.testing.assert_allclose(s.omega, alone.omega, atol=1e-7)
    # a normal sample is the solver's own
    s = TrackingMPC(ROBOT, P(horizon=10), fallback_solver="qpsolvers:daqp").step(q, ref)
    assert s.status == MPCStatus.SOLVED and s.solver == "osqp" and s.qp_status == QPStatus.SOLVED
    assert len(s.attempts) == 1


def test_fallback_solver_failing_too_goes_soft_then_falls_back():
    mpc = TrackingMPC(
        ROBOT,
        P(horizon=10),
        solver_settings={"max_iter": 1},
        fallback_solver="osqp",
        fallback_solver_settings={"max_iter": 1},
    )
    s = mpc.step(np.radians([5.0, 0, 0]), TRAJ.horizon(0.0, 0.01, 10))
    assert s.status == MPCStatus.FALLBACK_ZERO and s.solver == ""
    assert [(t.soft, t.status) for t in s.attempts] == [(False, MAX_ITER)] * 2 + [(True, MAX_ITER)] * 2
    assert (s.qp_status, s.soft_qp_status) == (MAX_ITER, MAX_ITER)
    assert s.iterations == 4


def test_infeasible_qp_uses_previous_plan_then_stops():
    mpc = TrackingMPC(ROBOT, P(horizon=10))
    q = np.zeros(3)
    for k in range(20):  # get moving
        s = mpc.step(q, TRAJ.horizon(0.01 * k, 0.01, 10))
        q = so3.angles_from_rotation(so3.exp(s.omega * 0.01) @ so3.rotation_from_angles(q))
    assert np.linalg.norm(s.omega) > 0.3
    for leg in range(4):  # every leg locked: J omega = 0 forces omega = 0, beyond the omega-change bound
        mpc.set_leg_failure(leg, "stuck")
    s = mpc.step(q, TRAJ.horizon(0.2, 0.01, 10))
    assert s.status in (MPCStatus.FALLBACK_PREVIOUS_PLAN, MPCStatus.FALLBACK_ZERO)
    assert s.qp_status in (INFEASIBLE, MAX_ITER, QPStatus.SOLVED_INACCURATE)
    assert s.soft_qp_status in (INFEASIBLE, MAX_ITER, QPStatus.SOLVED_INACCURATE)
    np.testing.assert_allclose(s.leg_rates, 0.0, atol=1e-12)  # scaled into the [0, 0] bounds
    for leg in range(4):
        mpc.set_leg_failure(leg, None)
    np.testing.assert_allclose(mpc.leg_rate_bounds[1], mpc.settings.rate_hi)


def test_state_outside_workspace_does_not_raise():
    mpc = TrackingMPC(ROBOT, P(horizon=10))
    q = np.radians([33.0, -31.0, 0.0])
    s = mpc.step(q, np.tile(np.radians([40.0, 0, 0]), (11, 1)))
    assert s.reference_clipped
    assert s.status.ok
    # it moves back towards the workspace on the x axis (theta_x decreases)
    assert s.predicted[-1, 0] < q[0]


def test_build_mpc_qp_structure():
    prob = build_mpc_qp(ROBOT, np.zeros(3), np.zeros((11, 3)), P(horizon=10))
    assert prob.P.shape == (60, 60)
    assert prob.A.shape == (30, 60) and prob.C.shape == (140, 60)
    # at rest on the reference the optimum is x = 0: q = 0 and b = 0
    np.testing.assert_allclose(prob.q, 0.0, atol=1e-12)
    np.testing.assert_allclose(prob.b, 0.0, atol=1e-12)


BACKENDS = ["osqp", "proxqp", "proxqp_sparse", "qpsolvers:piqp", "clarabel", "daqp", "casadi:qpoases"]


def _rollout(mpc, q, t0, steps):
    """Closed loop on the exact model (scipy expm); every command checked against the library's
    Jacobian and the bounds, every pose against the workspace / stroke (IK)."""
    lo, hi = mpc.leg_rate_bounds
    g = ROBOT.geometry
    out = []
    for k in range(steps):
        s = mpc.step(q, TRAJ.horizon(t0 + 0.01 * k, 0.01, mpc.horizon))
        assert s.status.ok, s.attempts
        J = ROBOT.jacobian(q)
        np.testing.assert_allclose(s.leg_rates, J @ s.omega, atol=1e-12)
        assert np.all(J @ s.omega <= hi + 1e-5) and np.all(J @ s.omega >= lo - 1e-5)
        q = so3.angles_from_rotation(so3.exp(s.omega * 0.01) @ so3.rotation_from_angles(q))
        l = ROBOT.inverse_kinematics(q)
        assert np.all(l >= g.stroke_min - 1e-7) and np.all(l <= g.stroke_max + 1e-7)
        assert np.all(np.abs(q) <= g.workspace_limit + 1e-7)
        out.append(s.omega)
    return np.array(out), q


Q0_BOUNDARY = np.radians([28.0, -5.0, 3.0])


@pytest.fixture(scope="module")
def osqp_sparse_rollout():
    return _rollout(TrackingMPC(ROBOT, P(horizon=8)), Q0_BOUNDARY, 0.3, 6)[0]


@pytest.mark.parametrize("formulation", ["sparse", "condensed"])
@pytest.mark.parametrize("solver", BACKENDS)
def test_every_backend_closed_loop(solver, formulation, osqp_sparse_rollout):
    """Short closed loop near the workspace boundary with each backend and form; all agree with OSQP
    on the sparse form (a second, independent solver and form)."""
    mpc = TrackingMPC(ROBOT, P(horizon=8), solver=solver, formulation=formulation)
    w, _ = _rollout(mpc, Q0_BOUNDARY, 0.3, 6)
    np.testing.assert_allclose(w, osqp_sparse_rollout, atol=2e-3)


@pytest.mark.parametrize("solver", ["osqp", "proxqp_sparse", "daqp"])
def test_solver_failure_returns_safe_command(solver):
    mpc = TrackingMPC(ROBOT, P(horizon=6), solver=solver, solver_settings={"max_iter": 1})
    s = mpc.step(np.radians([5.0, 0, 0]), TRAJ.horizon(0.0, 0.01, 6))
    assert not s.status.ok and s.status == MPCStatus.FALLBACK_ZERO
    assert s.qp_status in (MAX_ITER, INFEASIBLE, QPStatus.ERROR) and s.soft_qp_status in (
        MAX_ITER,
        INFEASIBLE,
        QPStatus.ERROR,
    )
    np.testing.assert_array_equal(s.omega, 0.0)


def test_condensed_qp_equals_sparse_qp():
    """The two forms are the same QP: the sparse optimum's omegas minimise the condensed QP
    (KKT of the condensed problem at the sparse solution, independent solver: clarabel)."""
    q = np.radians([10.0, -5.0, 8.0])
    ref = TRAJ.horizon(0.4, 0.01, 12)
    ps = build_mpc_qp(ROBOT, q, ref, P(horizon=12))
    pc = build_mpc_qp(ROBOT, q, ref, P(horizon=12), formulation="condensed")
    assert pc.A is None and pc.P.shape == (36, 36) and isinstance(pc.P, np.ndarray)
    xs = solve(ps, "daqp").x  # two exact active-set solvers, one per form
    xc = solve(pc, "quadprog").x
    np.testing.assert_allclose(xc, xs[36:72], atol=1e-6)
    # the states of the sparse optimum follow the linear dynamics that the condensed form eliminated
    np.testing.assert_allclose(ps.A @ xs, ps.b, atol=1e-8)


def test_soft_limits_only_when_the_hard_qp_is_infeasible():
    """Start 0.3 deg outside the workspace: the hard QP is infeasible (the omega-change bound
    cannot bring it back in one sample), the soft QP moves back in, slack reported."""
    q = np.radians([30.3, 0.0, 0.0])
    ref = np.tile(np.radians([40.0, 0, 0]), (11, 1))
    mpc = TrackingMPC(ROBOT, P(horizon=10))
    s = mpc.step(q, ref)
    assert s.status == MPCStatus.SOLVED_SOFT and s.qp_status == INFEASIBLE and s.soft_qp_status == QPStatus.SOLVED
    assert s.max_slack[1] > 0  # the plan violates the workspace limit
    assert s.predicted[-1, 0] < q[0]  # and heads back in
    hard = TrackingMPC(ROBOT, P(horizon=10, soft_constraints=False)).step(q, ref)
    assert not hard.status.ok
    inside = mpc.step(np.radians([20.0, 0, 0]), ref)  # feasible: the hard solution, no slack
    assert inside.status == MPCStatus.SOLVED and inside.max_slack == (0.0, 0.0) and inside.soft_qp_status is None


@pytest.mark.parametrize("formulation", ["sparse", "condensed"])
def test_recorded_qps_are_the_solved_ones(formulation):
    for N in (1, 5):
        mpc = TrackingMPC(ROBOT, P(horizon=N), record_qps=True, formulation=formulation)
        q = np.radians([5.0, 2.0, -3.0])
        steps = []
        for k in range(4):
            s = mpc.step(q, TRAJ.horizon(0.01 * k, 0.01, N))
            steps.append(s)
            q = so3.angles_from_rotation(so3.exp(s.omega * 0.01) @ so3.rotation_from_angles(q))
        qps = mpc.recorded_qps
        assert len(qps) == 4 and not mpc.recorded_soft_qps
        pats = {(p.n, p.n_eq, p.n_in) for p in qps}
        assert len(pats) == 1
        for p, s in zip(qps, steps, strict=True):  # re-solving each recorded QP (other solver) gives the command
            x = solve(p, "clarabel").x
            w0 = x[3 * N : 3 * N + 3] if formulation == "sparse" else x[:3]
            np.testing.assert_allclose(w0, s.omega, atol=1e-4)


def test_step_results_do_not_alias_the_controller():
    """Returned arrays are read-only copies: the next step (which reuses the controller's buffers)
    leaves an earlier result unchanged."""
    mpc = TrackingMPC(ROBOT, P(horizon=6))
    q = np.radians([5.0, 2.0, -3.0])
    s0 = mpc.step(q, TRAJ.horizon(0.0, 0.01, 6))
    kept = {k: np.array(getattr(s0, k)) for k in ("omega", "leg_rates", "predicted_omega")}
    for name in kept:
        assert not getattr(s0, name).flags.writeable
    with pytest.raises(ValueError):
        s0.omega[0] = 1.0
    for k in range(1, 4):
        mpc.step(q, TRAJ.horizon(0.01 * k, 0.01, 6))
    pred = s0.predicted  # computed after the later steps, from this sample's plan
    assert not pred.flags.writeable
    for name, value in kept.items():
        np.testing.assert_array_equal(getattr(s0, name), value)
    np.testing.assert_allclose(pred[0], q, atol=1e-12)
    fresh = TrackingMPC(ROBOT, P(horizon=6)).step(q, TRAJ.horizon(0.0, 0.01, 6))  # same sample, no later steps
    np.testing.assert_array_equal(pred, fresh.predicted)
    with pytest.raises(AttributeError):
        s0.status = MPCStatus.FALLBACK_ZERO  # type: ignore[misc]


@pytest.mark.parametrize("formulation", ["sparse", "condensed"])
def test_build_mpc_qp_is_the_first_qp_of_a_controller(formulation):
    """The public builder and a fresh controller's ``build_qp`` (the QP its first step solves) agree;
    ``soft=True`` gives the soft-limit QP (two slack blocks more)."""
    q, ref, N = np.radians([10.0, -5.0, 8.0]), TRAJ.horizon(0.4, 0.01, 7), 7
    a = build_mpc_qp(ROBOT, q, ref, P(horizon=N), formulation=formulation)
    b = TrackingMPC(ROBOT, P(horizon=N), formulation=formulation).build_qp(q, ref)
    for name in ("P", "q", "A", "b", "C", "l", "u"):
        x, y = getattr(a, name), getattr(b, name)
        if x is None:
            assert y is None
            continue
        x, y = (m.toarray() if hasattr(m, "toarray") else m for m in (x, y))
        np.testing.assert_array_equal(x, y, err_msg=name)
    soft = build_mpc_qp(ROBOT, q, ref, P(horizon=N), formulation=formulation, soft=True)
    assert soft.n == a.n + 2 * N


def test_nonlinear_mpc_takes_the_same_problem():
    with pytest.raises(ControlError, match="solver must be 'ipopt' or 'fatrop'"):
        NonlinearMPC(ROBOT, P(horizon=2), solver="osqp")
    with pytest.raises(ControlError, match="solver_settings must be a dict"):
        NonlinearMPC(ROBOT, P(horizon=2), solver_settings=3)
    with pytest.raises(ControlError, match="give fallback_solver too"):
        TrackingMPC(ROBOT, P(horizon=2), fallback_solver_settings={"max_iter": 10})
    with pytest.raises(ControlError, match="TrackingProblem"):
        NonlinearMPC(ROBOT, {"horizon": 2})
    for bad in ({"bogus_opt": 1}, {"max_iter": "many"}):  # Ipopt would reject them inside the first step
        with pytest.raises(ControlError, match="cannot set up NLP solver 'ipopt'"):
            NonlinearMPC(ROBOT, P(horizon=2), solver_settings=bad)
    problem = P(horizon=3, leg_rate_limit=0.2)
    nmpc = NonlinearMPC(ROBOT, problem, solver_settings={"max_iter": 50})
    assert nmpc.problem is problem and nmpc.horizon == 3
    q = np.radians([5.0, 2.0, -3.0])
    s = nmpc.step(q, TRAJ.horizon(0.0, 0.01, 3))
    assert s.status.ok and s.qp_status is None and s.message == "Solve_Succeeded"
    assert np.all(np.abs(s.leg_rates) <= 0.2 * (1 - problem.leg_rate_margin) + 1e-7)
    np.testing.assert_allclose(s.leg_rates, ROBOT.jacobian(q) @ s.omega, atol=1e-12)
    # from rest, the omega-change bound max_angular_acceleration * dt holds (the QP MPC's too)
    qp = TrackingMPC(ROBOT, problem).step(q, TRAJ.horizon(0.0, 0.01, 3))
    for step in (s, qp):
        assert np.all(np.abs(step.omega) <= problem.max_angular_acceleration * problem.dt + 1e-6)
