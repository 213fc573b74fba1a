"""Closed-loop runs, checked with the library's kinematics independently of the controller."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import fd_jacobian

from shoulder_opt import so3
from shoulder_opt.actuators import HydraulicCylinder
from shoulder_opt.dynamics import PlatformDynamics
from shoulder_opt.errors import ControlError
from shoulder_opt.estimation import OrientationEstimator
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.mpc import MPCStatus, NonlinearMPC, TrackingMPC, TrackingProblem
from shoulder_opt.simulation import (
    ClosedFormEstimator,
    ClosedLoopSimulation,
    LegFailure,
    SensorFault,
    ShoulderPlant,
    make_scenario,
)
from shoulder_opt.trajectories import (
    ConeTrajectory,
    FigureEightTrajectory,
    MinimumJerkTrajectory,
    SampledTrajectory,
    book_trajectory,
)

ROBOT = HydraulicShoulder()
G = ROBOT.geometry
#: stated bound on the tracking error after 0.5 s, exact sensors [deg]; references touching the
#: 30 deg boundary (book trajectory) are held 1e-3 rad (0.057 deg) inside by the workspace margin
TRACKING_BOUND_DEG = 0.1


def _check_physics(res, mpc, rate_tol=1e-6):
    """Lengths from IK of the recorded true angles, leg rates as their differences over each sample."""
    l = ROBOT.inverse_kinematics(res.angles)
    assert np.all(l >= G.stroke_min - 1e-9) and np.all(l <= G.stroke_max + 1e-9)
    assert np.all(np.abs(res.angles) <= G.workspace_limit + 1e-9)
    rates = np.diff(l, axis=0) / mpc.dt  # mean rate over each sample
    lo, hi = mpc.settings.rate_limit_lo, mpc.settings.rate_limit_hi
    healthy = np.ones(rates.shape, bool)
    if res.failure is not None:
        healthy[res.times[:-1] >= res.failure.time - 1e-9, res.failure.leg] = False
    assert np.all((rates <= hi + rate_tol) | ~healthy) and np.all((rates >= lo - rate_tol) | ~healthy)


def _csv_trajectory():
    t = np.linspace(0, 2, 21)
    q = np.stack((0.3 * np.sin(np.pi * t), 0.2 * np.sin(2 * np.pi * t), 0.1 * (1 - np.cos(np.pi * t))), -1)
    return SampledTrajectory(t, q)


@pytest.mark.parametrize(
    "traj",
    [
        FigureEightTrajectory(math.radians(20), 4.0),
        ConeTrajectory(math.radians(20), 3.0, ramp=0.3),
        book_trajectory(),
        MinimumJerkTrajectory([0, 0, 0], np.radians([25, -25, 20]), 1.0),
        _csv_trajectory(),
    ],
    ids=["figure8", "cone", "book", "min_jerk", "csv"],
)
def test_closed_loop_each_trajectory(traj):
    mpc = TrackingMPC(ROBOT)
    res = ClosedLoopSimulation(ROBOT, traj, mpc, estimator="closed_form", allocator=None, dynamics=None).run(1.5)
    _check_physics(res, mpc)
    assert all(s is MPCStatus.SOLVED for s in res.status)
    s = res.summary(settle_time=0.5)
    assert s["max_error_deg"] < TRACKING_BOUND_DEG
    # the recorded lengths are the plant's: they agree with IK of the recorded angles
    np.testing.assert_allclose(res.lengths, ROBOT.inverse_kinematics(res.angles), atol=1e-12)
    assert not res.angles.flags.writeable and not res.lengths.flags.writeable


@pytest.fixture(scope="module")
def nmpc_run():
    traj = FigureEightTrajectory(math.radians(40), 3.0, workspace_limit=None)  # constraints active
    ctl = NonlinearMPC(ROBOT, TrackingProblem(horizon=10))
    res = ClosedLoopSimulation(ROBOT, traj, ctl, estimator="truth", allocator=None, dynamics=None).run(0.8)
    _check_physics(res, ctl)
    return traj, res


@pytest.mark.xdist_group("nmpc_run")  # one process: the ipopt run of the fixture (12 s here) once
@pytest.mark.parametrize("solver", ["daqp", "clarabel"])
def test_qp_mpc_matches_nonlinear_mpc(nmpc_run, solver):
    """Same run, same model and constraints (real actuator rate bounds, saturated): the QP MPC
    (one linearisation per sample) tracks like the ipopt NMPC."""
    traj, nlp = nmpc_run
    ctl = TrackingMPC(ROBOT, TrackingProblem(horizon=10), solver=solver)
    qp = ClosedLoopSimulation(ROBOT, traj, ctl, estimator="truth", allocator=None, dynamics=None).run(0.8)
    _check_physics(qp, ctl)
    assert all(s is MPCStatus.SOLVED for s in qp.status)
    assert np.degrees(np.max(np.abs(qp.tracking_error - nlp.tracking_error))) < 0.05
    assert qp.summary()["rms_error_deg"] == pytest.approx(nlp.summary()["rms_error_deg"], abs=0.02)


def test_osqp_on_saturated_rates_stays_safe(nmpc_run):
    """Known OSQP limit: with the saturated, asymmetric rate bounds of this run a few hard QPs need
    over 16 000 ADMM iterations even at 1e-4 (active-set and interior-point solvers: a few dozen).
    The controller must then fall back or go soft, say so, and keep every constraint."""
    traj, nlp = nmpc_run
    ctl = TrackingMPC(ROBOT, TrackingProblem(horizon=10), solver="osqp")
    qp = ClosedLoopSimulation(ROBOT, traj, ctl, estimator="truth", allocator=None, dynamics=None).run(0.8)
    _check_physics(qp, ctl)
    assert set(qp.status) <= set(MPCStatus)
    assert qp.summary()["rms_error_deg"] == pytest.approx(nlp.summary()["rms_error_deg"], abs=0.05)


def test_fallback_solver_removes_the_osqp_limit(nmpc_run):
    """The same run with OSQP capped at 400 iterations and daqp as the fallback solver: every
    sample solved (no soft solve, no fallback), tracking as the NMPC."""
    pytest.importorskip("daqp")
    traj, nlp = nmpc_run
    ctl = TrackingMPC(
        ROBOT,
        TrackingProblem(horizon=10),
        solver="osqp",
        solver_settings={"max_iter": 400},
        fallback_solver="qpsolvers:daqp",
    )
    qp = ClosedLoopSimulation(ROBOT, traj, ctl, estimator="truth", allocator=None, dynamics=None).run(0.8)
    _check_physics(qp, ctl)
    assert all(s is MPCStatus.SOLVED for s in qp.status)
    used = qp.components["step_solvers"]
    assert 0 < used.count("qpsolvers:daqp") < len(used) // 2  # rare, but needed here
    assert np.degrees(np.max(np.abs(qp.tracking_error - nlp.tracking_error))) < 0.05
    assert "fallback solver qpsolvers:daqp on" in qp.format_summary()


def test_a_dropped_length_channel_keeps_the_loop_on_track():
    """One sensor reads NaN from 1 s on: the per-sample estimator goes on from the three other legs
    (status ``dropout``); before, it returned its last pose as ``invalid_input`` and the loop ran
    blind (79 deg RMS after the dropout on this run)."""
    traj = FigureEightTrajectory(math.radians(20), 4.0)
    runs = {}
    for fault in (None, SensorFault("dropout", 1, time=1.0)):
        sim = ClosedLoopSimulation(ROBOT, traj, TrackingMPC(ROBOT), noise=1e-4, estimator="lsq", sensor_fault=fault)
        runs[fault is None] = res = sim.run(2.0)
    after = res.times >= 1.0
    assert set(np.asarray(res.estimator_status)[after]) == {"dropout"}
    rms = {k: float(np.sqrt(np.mean(np.degrees(r.tracking_error[after]) ** 2))) for k, r in runs.items()}
    assert rms[False] < 0.5 and rms[False] < 3.0 * rms[True]
    assert np.degrees(res.estimate_error[after]).max() < 1.0


def test_sensor_noise_scenario():
    res = make_scenario("noise", noise=2e-5, allocator=None, dynamics=None, estimator="closed_form").run(1.5)
    _check_physics(res, res_mpc := TrackingMPC(ROBOT), rate_tol=1e-6)
    assert res.summary()["rms_error_deg"] < 0.1
    assert np.std(res.measured_lengths - res.lengths) == pytest.approx(2e-5, rel=0.15)
    del res_mpc


def test_reference_outside_workspace_is_clipped():
    res = make_scenario("outside_workspace", allocator=None, dynamics=None, estimator="truth").run(1.5)
    _check_physics(res, TrackingMPC(ROBOT))
    assert res.reference_clipped.sum() > 50
    assert np.max(np.abs(res.reference)) > math.radians(35)
    assert all(s.ok for s in res.status)
    # it rides the boundary: it gets within 0.1 deg of the 30 deg limit
    assert np.max(np.abs(res.angles)) > G.workspace_limit - math.radians(0.1)


def test_limp_leg_keeps_tracking_with_three_legs():
    res = make_scenario("leg_failure", failure_mode="limp", allocator=None, dynamics=None, estimator="truth").run(1.6)
    _check_physics(res, TrackingMPC(ROBOT))
    assert res.summary()["max_error_deg"] < TRACKING_BOUND_DEG


@pytest.mark.parametrize("solver", ["osqp", "piqp"])
def test_stuck_leg_is_locked_and_the_platform_stays_in_workspace(solver):
    """Stuck leg near the boundary: the stuck leg does not move and the platform stays inside the
    workspace box (IK / angles of the true plant), the healthy legs within their rate bounds. PIQP
    solves every hard QP; OSQP needs more than its 4000 iterations on a few of them (max_iter on
    the hard and the soft QP: the shifted-plan fallback, still inside)."""
    f = LegFailure(2, "stuck", 0.5, detection_delay=0.0)
    mpc = TrackingMPC(ROBOT, solver=solver)
    res = ClosedLoopSimulation(
        ROBOT,
        FigureEightTrajectory(math.radians(20), 4.0),
        mpc,
        estimator="truth",
        allocator=None,
        dynamics=None,
        failure=f,
    ).run(1.5)
    if solver == "piqp":
        assert all(s.ok for s in res.status)
    _check_physics(res, mpc)
    l = ROBOT.inverse_kinematics(res.angles)
    after = res.times >= 0.5
    # the stuck leg does not move: its length from the recorded poses (IK) stays the locked one
    # (the explicit sub-steps drifted by O(h^2) each, 24.5 um over 2.5 s, before the plant put the
    # leg back at its length after every sub-step), and its realised rate is zero
    assert np.ptp(l[after, 2]) < 1e-12
    assert np.abs(res.leg_rates[after, 2]).max() < 1e-12


@pytest.mark.parametrize("mode", ["limp", "stuck"])
def test_a_failed_leg_leaves_the_allocator_when_the_controller_is_told(mode):
    """The closed loop told the MPC of a failed leg but not the allocator: a limp leg was still
    allocated 100-141 N (the preload) to the end of the run. Now the allocator drops the leg when
    the controller is told; until then it has four legs; the three others produce the torque
    (the three-leg forces are unique: the exact allocator's with that leg removed, independently
    at the recorded estimates); the simulation's own allocator is not changed by the run."""
    f = LegFailure(2, mode, 0.3, detection_delay=0.05)
    sim = ClosedLoopSimulation(
        ROBOT, FigureEightTrajectory(math.radians(20), 4.0), TrackingMPC(ROBOT), noise=0.0, failure=f
    )
    own = sim.allocator
    res = sim.run(0.6)
    F, t = np.asarray(res.forces), res.times
    told = t >= 0.35 - 1e-12
    assert np.all(F[told, 2] == 0.0)
    assert np.all(F[(t >= 0.3) & ~told, 2] >= 100.0)  # the preload, before the controller knows
    # the torque the loop asked for, from the record: tau_k = torque(estimate_k, omega_k, domega / dt)
    dt, W, Q = t[1] - t[0], res.omega, res.estimated_angles
    dyn = PlatformDynamics()
    for k in np.flatnonzero(told):
        tau = dyn.torque(Q[k], W[k], (W[k] - W[k - 1]) / dt)
        J3 = ROBOT.jacobian(Q[k])[[0, 1, 3]]
        np.testing.assert_allclose(F[k, [0, 1, 3]], np.linalg.solve(J3.T, tau), rtol=1e-8, atol=1e-6)
    assert sim.allocator is own and own.spec.failed == ()


def test_plant_least_squares_and_lag():
    q0 = np.radians([10.0, 5.0, -8.0])
    p = ShoulderPlant(ROBOT, q0, substeps=1)
    J = ROBOT.jacobian(q0)
    w = np.array([0.2, -0.1, 0.3])
    p.advance(J @ w + ROBOT.null_vector(q0) * 0.05, 0.01)  # a null-space (J^T) component is not realisable
    np.testing.assert_allclose(p.omega, w, atol=1e-12)
    lag = ShoulderPlant(ROBOT, q0, actuator_lag=0.02, substeps=10)
    lag.advance(np.ones(4) * 0.1, 0.02)
    np.testing.assert_allclose(lag.leg_rates, 0.1 * (1 - math.exp(-1)), rtol=1e-12)
    with pytest.raises(ControlError, match="actuator_lag"):
        ShoulderPlant(ROBOT, q0, actuator_lag=-1)
    with pytest.raises(ControlError, match="failure mode"):
        p.fail_leg(0, "gone")
    state = (p.R.copy(), p.omega.copy())
    cases = [([np.nan] * 4, 0.01, "finite"), ([0.1] * 3, 0.01, "shape"), ([0.1] * 4, "x", "dt")]
    cases += [([0.1] * 4, -1.0, "dt must be a time step > 0"), ([0.1] * 4, float("nan"), "dt")]
    for cmd, dt, match in cases:
        with pytest.raises(ControlError, match=match):
            p.advance(cmd, dt)
    assert np.array_equal(p.R, state[0]) and np.array_equal(p.omega, state[1])  # refused before any change


def test_bad_simulation_arguments():
    mpc = TrackingMPC(ROBOT, TrackingProblem(horizon=5))
    tr = book_trajectory()
    with pytest.raises(ControlError, match="noise"):
        ClosedLoopSimulation(ROBOT, tr, mpc, noise=-1)
    with pytest.raises(ControlError, match="estimator"):
        ClosedLoopSimulation(ROBOT, tr, mpc, estimator="magic")
    with pytest.raises(ControlError, match="duration"):
        ClosedLoopSimulation(ROBOT, tr, mpc, allocator=None, dynamics=None).run(0.0)
    with pytest.raises(ControlError, match="LegFailure.mode"):
        LegFailure(0, "gone", 1.0)
    with pytest.raises(ControlError, match="initial must be finite"):
        ClosedFormEstimator(ROBOT, initial=[np.nan] * 3)
    with pytest.raises(ControlError, match="lengths"):
        ClosedFormEstimator(ROBOT).update(["a"] * 4)
    for make in (lambda: LegFailure(0, "limp", "1"), lambda: LegFailure(0, "limp", 1.0, "now")):
        with pytest.raises(ControlError, match="must be a real number"):
            make()
    for kw in ({"duration": "x"}, {"size": "5 mm"}, {"spike_probability": "p"}, {"time": True}):
        with pytest.raises(ControlError, match="must be a real number"):
            SensorFault("bias", 0, **kw)
    with pytest.raises(ControlError, match="scenario"):
        make_scenario("nope")
    with pytest.raises(ControlError, match="estimator must be an object with update"):
        ClosedLoopSimulation(ROBOT, tr, mpc, estimator=None, allocator=None, dynamics=None)
    with pytest.raises(ControlError, match="trajectory must have angles"):
        ClosedLoopSimulation(ROBOT, "figure8", mpc)
    with pytest.raises(ControlError, match="controller must have step"):
        ClosedLoopSimulation(ROBOT, tr, "osqp")
    # the scenario's own options: refused where they would do nothing, honoured everywhere else
    with pytest.raises(ControlError, match="failure_mode is an option of the 'leg_failure' scenario"):
        make_scenario("nominal", failure_mode="stuck")
    with pytest.raises(ControlError, match="sensor_fault is an option of the 'sensor_fault' scenario"):
        make_scenario("noise", sensor_fault="drift")
    assert make_scenario("nominal").noise == 0.0 and make_scenario("noise").noise == 2e-5
    assert make_scenario("sensor_fault").noise == 1e-4 and make_scenario("sensor_fault", noise=1e-3).noise == 1e-3
    assert make_scenario("nominal", noise=3e-5).noise == 3e-5


def test_auto_components_and_a_broken_allocator_hook():
    """'auto' uses the real OrientationEstimator; an allocator that refuses (a ShoulderOptError) is
    recorded as unavailable and the run goes on (the MPC result is unaffected); a programming error
    in a user hook (here a wrong signature) is not swallowed."""

    class RefusingDynamics:
        def torque(self, angles, omega, alpha):
            raise ControlError("no mass properties for this payload")

    class BadDynamics:
        def torque(self, angles, omega):  # wrong signature on purpose
            return np.zeros(3)

    class Alloc:
        def solve(self, angles, torque, previous=None):
            raise AssertionError("not reached")

    traj = FigureEightTrajectory(math.radians(20), 4.0)
    sim = ClosedLoopSimulation(
        ROBOT,
        traj,
        TrackingMPC(ROBOT, TrackingProblem(horizon=10)),
        noise=1e-5,
        allocator=Alloc(),
        dynamics=RefusingDynamics(),
    )
    assert isinstance(sim.estimator, OrientationEstimator)
    res = sim.run(0.6)
    assert res.forces is None and res.components["allocator"].startswith("allocation unavailable: ControlError")
    assert res.components["estimator"] == "OrientationEstimator"
    _check_physics(res, sim.controller)
    assert res.summary(settle_time=0.3)["rms_error_deg"] < 0.1
    bad = ClosedLoopSimulation(
        ROBOT, traj, TrackingMPC(ROBOT, TrackingProblem(horizon=10)), allocator=Alloc(), dynamics=BadDynamics()
    )
    with pytest.raises(TypeError):
        bad.run(0.05)


def test_closed_loop_with_the_real_allocator():
    """'auto' allocation: forces within the hydraulic bounds, pushing with the preload wherever it is
    feasible, and producing the torque the dynamics ask for (checked with a finite-difference
    Jacobian, independent of the allocator)."""
    traj = FigureEightTrajectory(math.radians(20), 4.0)
    sim = ClosedLoopSimulation(ROBOT, traj, TrackingMPC(ROBOT, TrackingProblem(horizon=10)), noise=1e-5)
    res = sim.run(0.5)
    assert res.components["allocator"] == "ForceAllocator" and res.forces.shape == (len(res.times), 4)
    cyl = HydraulicCylinder()
    assert np.all(res.forces <= cyl.max_push_force + 1e-6) and np.all(res.forces >= -cyl.max_pull_force - 1e-6)
    statuses = res.components["allocation_status"]
    ok = [i for i, s in enumerate(statuses) if s == "optimal"]
    assert len(ok) > 0.9 * len(statuses)
    dyn, dt = PlatformDynamics(), res.times[1] - res.times[0]
    for k in ok[1::7]:
        est = res.estimated_angles[k]
        tau = dyn.torque(est, res.omega[k], (res.omega[k] - res.omega[k - 1]) / dt)
        J = fd_jacobian(so3.rotation_from_angles(est))
        np.testing.assert_allclose(J.T @ res.forces[k], tau, atol=1e-5 * (1 + np.abs(res.forces[k]).sum()))
        assert res.forces[k].min() >= 100.0 - 1e-6  # the default preload


@pytest.mark.parametrize("missing", [(0,), (1,), (2,), (3,), (1, 2)])
def test_closed_form_estimator_leaves_a_missing_reading_out(missing):
    """A dropped-out length (NaN) or an infinite one: with three readings left, the pose solves the
    three legs' IK (checked against the true pose, away from their singular face); with two, the
    estimate is held. Before, numpy's LinAlgError escaped from the lstsq on a NaN reading."""
    q = np.radians([10.0, -5.0, 8.0])
    est = ClosedFormEstimator(ROBOT, q + 0.02)
    est.update(ROBOT.inverse_kinematics(q + 0.01))
    before = np.array(est.update(ROBOT.inverse_kinematics(q + 0.005)).angles)
    lengths = ROBOT.inverse_kinematics(q)
    lengths[list(missing)] = np.nan if len(missing) == 1 else [np.nan, np.inf]
    out = est.update(lengths)
    if len(missing) == 1:
        assert out.method == "gauss_newton"
        np.testing.assert_allclose(out.angles, q, atol=1e-9)
        read = np.isfinite(lengths)
        np.testing.assert_allclose(ROBOT.inverse_kinematics(out.angles)[read], lengths[read], atol=1e-12)
    else:
        assert out.method == "hold" and math.isnan(out.residual)
        np.testing.assert_array_equal(out.angles, before)


def test_closed_loop_with_a_dropout_and_the_closed_form_estimator_runs():
    """The reviewer's whole-loop case: a dropout of leg 1 from 0.2 s under ``estimator="closed_form"``
    runs to the end, tracking on three legs from the dropout on within the exact-sensor bound (the
    reference stays away from their singular face)."""
    mpc = TrackingMPC(ROBOT, TrackingProblem(horizon=10))
    sim = ClosedLoopSimulation(
        ROBOT,
        FigureEightTrajectory(math.radians(20.0), 4.0),
        mpc,
        estimator="closed_form",
        sensor_fault=SensorFault("dropout", 1, time=0.2),
        allocator=None,
        dynamics=None,
    )
    res = sim.run(0.6)
    after = res.times >= 0.2
    assert np.all(np.isfinite(res.estimated_angles))
    assert np.degrees(res.tracking_error[after]).max() < TRACKING_BOUND_DEG


def test_a_simulation_runs_once():
    """A second run() would start from the first one's end (plant pose, failed leg, controller and
    estimator state): it is refused, and a new simulation of the same set-up gives the first run again."""
    ref = FigureEightTrajectory(math.radians(20.0), 4.0)

    def make():
        mpc = TrackingMPC(ROBOT, TrackingProblem(horizon=10))
        return ClosedLoopSimulation(
            ROBOT, ref, mpc, failure=LegFailure(2, "stuck", 0.1), allocator=None, dynamics=None, seed=3
        )

    sim = make()
    first = sim.run(0.3)
    with pytest.raises(ControlError, match="has run"):
        sim.run(0.3)
    np.testing.assert_array_equal(make().run(0.3).angles, first.angles)


def test_summary_of_a_run_shorter_than_the_settling_time_says_so():
    """The summary's window is the samples after settle_time; a shorter run is summarised whole and
    says so (settle_time_s 0; the text does not claim 'after 0.5 s')."""
    mpc = TrackingMPC(ROBOT, TrackingProblem(horizon=5))
    res = ClosedLoopSimulation(ROBOT, book_trajectory(), mpc, allocator=None, dynamics=None).run(0.2)
    s = res.summary()
    assert s["settle_time_s"] == 0.0
    assert s["rms_error_deg"] == pytest.approx(float(np.sqrt(np.mean(np.degrees(res.tracking_error) ** 2))))
    text = res.format_summary()
    assert "tracking error: RMS" in text and "after 0.5 s" not in text
    assert res.json_summary()["settle_time_s"] == 0.0
    # the JSON's margins carry their units; the stroke margin recomputed from the recorded lengths
    margins = res.json_summary()["margins"]
    assert set(margins) == {"stroke_m", "leg_rate_m_per_s", "workspace_rad"}
    lengths = ROBOT.inverse_kinematics(res.angles)
    expected = np.min(np.minimum(lengths - G.stroke_min, G.stroke_max - lengths))
    assert margins["stroke_m"] == pytest.approx(expected, abs=1e-9)


def test_sample_count_never_runs_past_the_duration():
    """floor(duration / dt) samples, as the physical loop: round() gave 4 samples (0.04 s) for
    0.035 s (half to even) and one whole sample for a duration shorter than dt."""
    mpc = TrackingMPC(ROBOT, TrackingProblem(horizon=5, dt=0.01))

    def run(duration):
        return ClosedLoopSimulation(ROBOT, book_trajectory(), mpc, allocator=None, dynamics=None).run(duration)

    for duration, samples in ((0.035, 3), (0.03, 3), (0.0299999, 2), (1.0, 100)):
        assert len(run(duration).times) == samples
    with pytest.raises(ControlError, match="at least one sample"):
        run(0.005)


def test_a_loop_without_a_pose_estimate_stands_still():
    """A length bias from the first sample leaves the filter unstarted (its four lengths disagree:
    no pose to start from, angles NaN). The loop then commands zero rates (``invalid_input``, the
    allocator skipped) instead of raising in the MPC, and the platform does not move: its lengths
    stay the true start lengths."""
    robot = HydraulicShoulder()
    traj = FigureEightTrajectory(math.radians(20.0), 4.0, workspace_limit=math.pi / 6)
    sim = ClosedLoopSimulation(
        robot, traj, TrackingMPC(robot), noise=1e-4, estimator="filter", dynamics="auto",
        sensor_fault=SensorFault("bias", 1, 5e-3, 0.0), seed=0,
    )  # fmt: skip
    res = sim.run(0.1)
    assert not np.isfinite(res.estimated_angles).any()
    assert set(res.status) == {MPCStatus.INVALID_INPUT}
    np.testing.assert_array_equal(res.commanded_leg_rates, 0.0)
    np.testing.assert_allclose(
        res.lengths, np.broadcast_to(robot.inverse_kinematics(traj.angles(0.0)), res.lengths.shape), atol=1e-12
    )
