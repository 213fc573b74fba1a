"""The plan of a step checked at its own poses (MPCStep.plan_check), re-linearisation (SQP
iterations, TrackingProblem.relinearisations), what ``ok`` guarantees; the NMPC's check, fatrop.

Every check is recomputed here independently of the package: the plan rolled out with scipy's
rotations (``reference_mpc.rollout``), the leg lengths of eq. (12) (``helpers.reference_lengths_R``),
the Jacobian by central differences of those lengths (``helpers.fd_jacobian``) and the ZYX angles
from scipy (``reference_mpc.zyx_angles``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import fd_jacobian, reference_lengths_R, zyx_matrix
from reference_mpc import rollout, zyx_angles

from shoulder_opt.errors import ControlError
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.mpc import MPCStatus, NonlinearMPC, TrackingMPC, TrackingProblem
from shoulder_opt.trajectories import FigureEightTrajectory

ROBOT = HydraulicShoulder()

#: the reviewer's case: a 10-sample plan from a pose inside the box towards a far (clipped)
#: reference; real-time iteration linearises along the reference's (zero) motion
POSE = np.array([-0.20364194678994332, 0.39422368767402366, -0.42729051950582897])
TARGET = np.array([-0.5042815768345628, -0.412955246164584, 0.3713281333918148])
#: accuracy of the independent recomputation (central differences with h = 1e-6 of lengths
#: ~0.3 m: ~1e-10 m/rad in J, times |omega| <= a few rad/s) [m/s, m, rad]
RECOMPUTE_TOL = 1e-8


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"relinearisations": -1}, "relinearisations"),
        ({"relinearisations": 2.0}, "relinearisations"),
        ({"relinearisations": True}, "relinearisations"),
        ({"relinearisations": 101}, "relinearisations"),
        ({"plan_tolerance": 0.0}, "plan_tolerance"),
        ({"plan_tolerance": float("nan")}, "plan_tolerance"),
        ({"plan_tolerance": "1e-4"}, "plan_tolerance"),
    ],
)
def test_bad_problem(kwargs, match):
    with pytest.raises(ControlError, match=match):
        TrackingProblem(**kwargs)


def excess_of(R0, plan, dt, lo, hi, stroke, theta_max):
    """Per-sample excess of ``plan`` (N, 3) over the limits at its exact rollout from ``R0``:
    leg rates (k = 0..N-1), strokes and workspace (k = 1..N), largest over the legs / axes."""
    R = rollout(R0, plan, dt)
    N = len(plan)
    ld = np.array([fd_jacobian(R[k]) @ plan[k] for k in range(N)])
    rate = np.max(np.maximum(ld - hi, lo - ld), axis=1)
    L = np.array([reference_lengths_R(R[k]) for k in range(1, N + 1)])
    st = np.max(np.maximum(stroke[0] - L, L - stroke[1]), axis=1)
    th = np.array([zyx_angles(R[k]) for k in range(1, N + 1)])
    ws = np.max(np.abs(th), axis=1) - theta_max
    return rate, st, ws


def assert_check_is_recomputed(step, mpc, a):
    """``step.plan_check`` equals the independent recomputation (values and samples)."""
    s = mpc.settings
    lo, hi = mpc.leg_rate_bounds
    rate, st, ws = excess_of(zyx_matrix(a), np.asarray(step.predicted_omega), s.dt, lo, hi, s.stroke, s.theta_max)
    pc = step.plan_check
    for got, k_got, ref, k0 in (
        (pc.rate, pc.rate_k, rate, 0),
        (pc.stroke, pc.stroke_k, st, 1),
        (pc.workspace, pc.workspace_k, ws, 1),
    ):
        assert got == pytest.approx(max(ref.max(), 0.0), abs=RECOMPUTE_TOL)
        if ref.max() > RECOMPUTE_TOL:  # where, unless two samples tie within the recomputation's accuracy
            assert ref[k_got - k0] >= ref.max() - RECOMPUTE_TOL
        elif ref.max() < -RECOMPUTE_TOL:
            assert k_got is None
    assert pc.command_rate == pytest.approx(max(rate[0], 0.0), abs=RECOMPUTE_TOL)
    return rate, st, ws


def test_rti_plan_excess_is_reported_exactly():
    """The reviewer's case: 'solved' while the plan asks far more than the leg-rate bound at the
    end of the horizon; the excess and its sample are in plan_check, the command is exact."""
    N = 10
    mpc = TrackingMPC(ROBOT, TrackingProblem(horizon=N))
    st = mpc.step(POSE, np.tile(TARGET, (N + 1, 1)))
    assert st.status == MPCStatus.SOLVED and st.relinearisations == 0
    rate, _, _ = assert_check_is_recomputed(st, mpc, POSE)
    # the scenario: far beyond the tolerance at a late sample, within the bound at the command
    assert st.plan_check.rate > 100 * mpc.problem.plan_tolerance and st.plan_check.rate_k >= N // 2
    assert rate[0] <= 1e-6 and st.plan_check.command_rate <= 1e-6
    # the physical bound (before the margin) is exceeded too: not an artefact of the margin
    k = st.plan_check.rate_k
    ld = fd_jacobian(rollout(zyx_matrix(POSE), st.predicted_omega, 0.01)[k]) @ st.predicted_omega[k]
    assert np.max(ld - mpc.settings.rate_limit_hi) > 0 or np.max(mpc.settings.rate_limit_lo - ld) > 0


def test_relinearisation_brings_the_plan_within_the_limits():
    N = 10
    problem = TrackingProblem(horizon=N, relinearisations=5)
    mpc = TrackingMPC(ROBOT, problem)
    st = mpc.step(POSE, np.tile(TARGET, (N + 1, 1)))
    assert st.status.ok and 1 <= st.relinearisations <= 5
    rate, stroke, ws = assert_check_is_recomputed(st, mpc, POSE)
    tol = problem.plan_tolerance
    assert rate.max() <= tol and stroke.max() <= tol and ws.max() <= tol
    assert st.plan_check.within(tol)
    # one QP per linearisation, in order; the last one is the command's
    assert [t.linearisation for t in st.attempts] == list(range(st.relinearisations + 1))
    # converged: the QP's own (linear) prediction is the rollout of its plan
    R = rollout(zyx_matrix(POSE), st.predicted_omega, problem.dt)
    pred = np.array([zyx_angles(Rk) for Rk in R])
    np.testing.assert_allclose(st.predicted, pred, atol=1e-4)
    # the leg rates at the linear prediction (the reviewer's way) are within the bounds too
    lo, hi = mpc.leg_rate_bounds
    for k in range(N):
        ld = fd_jacobian(zyx_matrix(st.predicted[k])) @ st.predicted_omega[k]
        assert np.max(np.maximum(ld - hi, lo - ld)) <= tol


def test_smooth_tracking_is_not_relinearised():
    """Along a smooth reference the shifted plan is a good nominal: the check finds nothing and no
    QP is solved twice (the re-linearisation costs only where it matters)."""
    traj = FigureEightTrajectory(np.radians(20), 4.0)
    N, dt = 10, 0.01
    mpc = TrackingMPC(ROBOT, TrackingProblem(horizon=N, relinearisations=3))
    a = traj.angles(0.0).copy()
    steps = []
    for k in range(40):
        st = mpc.step(a, traj.horizon(k * dt, dt, N))
        steps.append(st)
        a = zyx_angles(rollout(zyx_matrix(a), [st.omega], dt)[1])
    assert all(s.status.ok for s in steps)
    assert sum(s.relinearisations for s in steps[5:]) == 0
    assert all(s.plan_check.within(mpc.problem.plan_tolerance) for s in steps[5:])


@pytest.mark.parametrize("failure", [None, (0, "stuck"), (2, "limp")])
@pytest.mark.parametrize("seed", [0, 1])
def test_sampled_jumps(seed, failure):
    """Sampled poses and set-point jumps (some outside the workspace, so soft solves too), a
    closed loop on the exact kinematics: every ok step's plan_check is the independent
    recomputation; its command keeps the bounds; with re-linearisation a plan is within the
    tolerance unless the budget ran out or a re-linearised QP was not solved (then the last
    solved plan is kept and reported)."""
    rng = np.random.default_rng([seed, 0 if failure is None else failure[0] + 1])
    N, dt = 8, 0.01
    rti = TrackingMPC(ROBOT, TrackingProblem(horizon=N, dt=dt))
    sqp = TrackingMPC(ROBOT, TrackingProblem(horizon=N, dt=dt, relinearisations=4))
    for m in (rti, sqp):
        if failure is not None:
            m.set_leg_failure(*failure)
    a = rng.uniform(-0.4, 0.4, 3)
    worst = {"rti": 0.0, "sqp": 0.0}
    checked = 0
    for it in range(30):
        if it % 10 == 0:
            target = rng.uniform(-0.7, 0.7, 3)
        ref = np.tile(target, (N + 1, 1))
        for name, m in (("rti", rti), ("sqp", sqp)):
            st = m.step(a, ref)
            if name == "rti":
                command = st.omega  # the plant follows the real-time iteration, fallbacks included
            if not st.status.ok:
                assert st.plan_check is None
                continue
            rate, stroke, ws = assert_check_is_recomputed(st, m, a)
            checked += 1
            assert rate[0] <= 1e-6  # the command, exact
            worst[name] = max(worst[name], rate.max())
            tol = m.problem.plan_tolerance
            if name == "sqp":
                stopped = st.relinearisations == m.problem.relinearisations or st.attempts[-1].status != "solved"
                # a soft plan may exceed the stroke / workspace by its planned slack
                sl, sw = st.max_slack
                within = rate.max() <= tol and stroke.max() <= sl + tol and ws.max() <= sw + tol
                assert within or stopped, (it, st.plan_check, st.attempts)
        a = zyx_angles(rollout(zyx_matrix(a), [command], dt)[1])
    assert checked > 40
    assert worst["sqp"] <= worst["rti"]


def test_command_beyond_the_qp_residual_is_not_ok(monkeypatch):
    """A 'solved' QP whose command breaks the leg-rate bounds at the measured pose (here: the
    solution's omega_0 doubled behind the controller's back) is rejected, not ok."""
    N = 6
    mpc = TrackingMPC(ROBOT, TrackingProblem(horizon=N))
    ref = np.tile(TARGET, (N + 1, 1))
    first = mpc.step(POSE, ref)
    assert first.status.ok
    handle = mpc._handle
    solve = handle.solve

    def tampered():
        sol = solve()
        x = np.array(sol.x)
        x[3 * N : 3 * N + 3] *= 10.0  # omega_0 of the sparse form
        return dataclasses.replace(sol, x=x)

    monkeypatch.setattr(handle, "solve", tampered)
    st = mpc.step(POSE, ref)
    assert not st.status.ok and st.plan_check is None and "rejected" in st.message
    lo, hi = mpc.leg_rate_bounds
    ld = fd_jacobian(zyx_matrix(POSE)) @ st.omega
    assert np.all(ld <= hi + 1e-9) and np.all(ld >= lo - 1e-9)


# ------------------------------------------------------------------------------ the NMPC
def test_nmpc_plan_is_checked():
    """The NMPC's plan at its rollout: within the limits to the NLP's tolerance (a second method,
    exact where the QP linearises)."""
    N = 10
    mpc = NonlinearMPC(ROBOT, TrackingProblem(horizon=N))
    st = mpc.step(POSE, np.tile(TARGET, (N + 1, 1)))
    assert st.status.ok
    rate, stroke, ws = assert_check_is_recomputed(st, mpc, POSE)
    assert max(rate.max(), stroke.max(), ws.max()) <= 1e-6


def test_nmpc_warm_start_after_a_fallback_does_not_raise():
    """After a fallback the previous plan is shorter than the horizon: the next warm start pads
    it (it raised inside step before)."""
    N = 5
    mpc = NonlinearMPC(ROBOT, TrackingProblem(horizon=N, leg_rate_limit=0.3))
    ref = np.tile(np.radians([20.0, 0.0, 0.0]), (N + 1, 1))
    for _ in range(3):
        st = mpc.step(np.zeros(3), ref)
    assert st.status.ok and np.max(np.abs(st.omega)) > mpc.settings.dw
    for leg in range(4):  # every leg stuck: only omega = 0, out of reach of the change bound
        mpc.set_leg_failure(leg, "stuck")
    statuses = [mpc.step(np.zeros(3), ref).status for _ in range(3)]
    assert statuses[0] == MPCStatus.FALLBACK_PREVIOUS_PLAN and not any(s.ok for s in statuses)


def test_fatrop_solves_and_agrees_with_ipopt():
    """fatrop on the stage-wise NLP: every step converges and its plan is ipopt's to 1e-5 rad/s
    (both solve the same NLP to tol = 1e-8; measured: 5e-15 rad/s)."""
    traj = FigureEightTrajectory(np.radians(20), 3.0)
    N, dt = 8, 0.01
    problem = TrackingProblem(horizon=N, dt=dt)
    ip, fa = NonlinearMPC(ROBOT, problem), NonlinearMPC(ROBOT, problem, solver="fatrop")
    a = traj.angles(0.2) + np.radians([3.0, -2.0, 1.0])
    for k in range(6):
        ref = traj.horizon(0.2 + k * dt, dt, N)
        si, sf = ip.step(a, ref), fa.step(a, ref)
        assert si.status == MPCStatus.SOLVED and sf.status == MPCStatus.SOLVED, sf.message
        assert sf.solver == "fatrop"
        np.testing.assert_allclose(sf.predicted_omega, si.predicted_omega, atol=1e-5)
        assert_check_is_recomputed(sf, fa, a)
        a = zyx_angles(rollout(zyx_matrix(a), [si.omega], dt)[1])


def test_fatrop_options_are_checked_at_construction():
    with pytest.raises(ControlError, match="cannot set up NLP solver 'fatrop'"):
        NonlinearMPC(ROBOT, TrackingProblem(horizon=2), solver="fatrop", solver_settings={"bogus_opt": 1})
