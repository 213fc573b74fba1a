"""Regression tests: every reproducer of issue 16 (hardening of the public entry points).

Each test asserts the contract against something independent: the inverse kinematics of a result,
``J^T f`` against the torque and the force bounds, the layer's own QP residuals recomputed here,
the leg-rate bounds, or simply that the package's own error (with a message) comes back.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import pickle
import time
import warnings

import numpy as np
import pytest

from shoulder_opt import HydraulicShoulder
from shoulder_opt.allocation import ForceAllocator
from shoulder_opt.cli import main
from shoulder_opt.errors import ControlError, GeometryError, ProblemError, ShoulderOptError, SolverError
from shoulder_opt.estimation import EstimatorSettings, OrientationEstimator
from shoulder_opt.geometry import ShoulderGeometry
from shoulder_opt.mpc import NonlinearMPC, TrackingMPC, TrackingProblem
from shoulder_opt.mpc.problem import fallback_command
from shoulder_opt.qp import QPStatus, QuadraticProgram, available_solvers, make_solver, solve
from shoulder_opt.qp.backends.proxqp_backend import (
    FIRST_SHARE,
    MIN_FIRST_RUN,
    SAFETY,
    chunk_limits,
    solve_in_runs,
)

ROBOT = HydraulicShoulder()
POSE = np.radians([10.0, -5.0, 20.0])
SOLVERS = available_solvers()


@pytest.fixture(scope="module")
def allocator() -> ForceAllocator:
    return ForceAllocator(ROBOT)


# ------------------------------------------------------------------------- kinematics
def test_fk_of_overflowing_lengths_is_an_error_not_nan():
    with pytest.raises(ShoulderOptError, match="branch"):
        ROBOT.forward_kinematics([1e300] * 4)


def test_fk_of_tiny_geometry_is_ik_consistent_or_an_error():
    # a 1e-300 m geometry is refused now (its Jacobian underflowed to 0); the smallest one allowed
    with pytest.raises(GeometryError, match=r"lb must be a length in \[1e-06, 1000\]"):
        ShoulderGeometry(lb=1e-300, ld=1e-300)
    robot = HydraulicShoulder(ShoulderGeometry(lb=1e-6, ld=1e-6))
    l = robot.inverse_kinematics([0.1, 0.05, 0.2])
    try:
        fk = robot.forward_kinematics(l)
    except ShoulderOptError as exc:
        assert str(exc)
        return
    assert np.all(np.isfinite(fk.angles))
    np.testing.assert_allclose(robot.inverse_kinematics(fk.angles), l, atol=1e-9)


# ------------------------------------------------------------------------- estimator
@pytest.mark.parametrize("corruption", ["leg3+0.2", "leg3+1e10", "omega1e16"])
def test_estimator_recovers_from_a_corrupted_sample_and_never_reports_the_mirror(corruption):
    est = OrientationEstimator(ROBOT)
    l = ROBOT.inverse_kinematics(POSE)
    assert est.update(l).status == "ok"
    if corruption == "omega1e16":
        est.update(l, omega=[1e16, 0.0, 0.0], dt=0.01)
    else:
        bad = l.copy()
        bad[2] += 0.2 if corruption == "leg3+0.2" else 1e10
        est.update(bad)
    for _ in range(3):  # every clean sample after it: right, or not "ok"
        e = est.update(l)
        if e.valid:
            np.testing.assert_allclose(ROBOT.inverse_kinematics(e.angles), l, atol=1e-9)
            assert ROBOT.in_workspace(e.angles)
    assert e.status == "ok"  # recovered at the clean samples
    np.testing.assert_allclose(e.angles, POSE, atol=1e-8)


def test_estimator_is_never_ok_outside_the_workspace():
    est = OrientationEstimator(ROBOT)
    outside = np.radians([45.0, 0.0, 0.0])
    e = est.update(ROBOT.inverse_kinematics(outside))
    assert not e.valid and e.status == "outside_workspace"
    np.testing.assert_allclose(ROBOT.inverse_kinematics(e.angles), ROBOT.inverse_kinematics(outside), atol=1e-9)


def test_estimator_first_sample_in_stroke_returns_a_status():
    e = OrientationEstimator(ROBOT).update([0.3886, 0.1689, 0.1645, 0.3457])
    if e.valid:
        assert e.residual <= 1e-3
        np.testing.assert_allclose(
            ROBOT.inverse_kinematics(e.angles), [0.3886, 0.1689, 0.1645, 0.3457], atol=2 * e.residual + 1e-12
        )


@pytest.mark.parametrize("omega", [[1e300, 1e300, 1e300], [1e16, -1e16, 3.0]])
def test_estimator_huge_omega_gives_a_status(omega):
    est = OrientationEstimator(ROBOT)
    l = ROBOT.inverse_kinematics(POSE)
    est.update(l)
    e = est.update(l, omega=omega, dt=1.0)
    assert e.status in ("ok", "not_converged", "fault_detected", "outside_workspace")
    if e.valid:
        np.testing.assert_allclose(e.angles, POSE, atol=1e-8)


def test_estimator_copy_does_not_share_state():
    est = OrientationEstimator(ROBOT)
    est.update(ROBOT.inverse_kinematics(POSE))
    twin = copy.copy(est)
    twin.update(ROBOT.inverse_kinematics(np.zeros(3)))
    np.testing.assert_allclose(est.angles, POSE, atol=1e-9)
    np.testing.assert_allclose(twin.angles, 0.0, atol=1e-9)
    again = pickle.loads(pickle.dumps(est))
    np.testing.assert_allclose(again.update(ROBOT.inverse_kinematics(POSE)).angles, POSE, atol=1e-9)


def test_estimate_arrays_do_not_alias_the_estimator():
    est = OrientationEstimator(ROBOT)
    e = est.update(ROBOT.inverse_kinematics(POSE))
    with pytest.raises(ValueError):
        e.angles[0] = 1.0
    a = est.angles
    a[0] = 1.0
    np.testing.assert_allclose(est.angles, POSE, atol=1e-9)


# ------------------------------------------------------------------------- allocation
def test_allocation_of_a_huge_torque_is_infeasible_with_admissible_forces(allocator):
    tau = np.array([1e308, 1e308, 1e308])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing may leak from inside the least squares
        r = allocator.solve(POSE, tau)
        b = allocator.solve_batch(np.array([POSE, POSE]), np.array([tau, [1.0, -0.5, 0.2]]))
    lo, hi = allocator.bounds.lower, allocator.bounds.upper
    for forces, status in ((r.forces, r.status), (b.forces[0], b.statuses[0])):
        assert status == "infeasible"
        assert np.all(np.isfinite(forces)) and np.all(forces >= lo - 1e-6) and np.all(forces <= hi + 1e-6)
    J = ROBOT.jacobian(POSE)
    assert b.statuses[1] == "optimal"
    np.testing.assert_allclose(J.T @ b.forces[1], [1.0, -0.5, 0.2], atol=1e-9)


def test_allocation_accepts_read_only_broadcast_and_strided_arrays(allocator):
    q = np.broadcast_to(POSE, (5, 3))
    tau = np.ones((5, 6))[:, ::2]
    b = allocator.solve_batch(q, tau)
    ref = allocator.solve_batch(np.array(q), np.array(tau))
    np.testing.assert_array_equal(b.forces, ref.forces)
    J = ROBOT.jacobian(POSE)
    np.testing.assert_allclose(np.einsum("ij,ni->nj", J, b.forces), tau, atol=1e-9)
    ro = POSE.copy()
    ro.flags.writeable = False
    assert allocator.solve(ro, np.ones(3)).status == "optimal"


def test_kinematics_accepts_read_only_and_broadcast_arrays():
    l = ROBOT.inverse_kinematics(POSE)
    L = np.broadcast_to(l, (3, 4))
    np.testing.assert_allclose(ROBOT.forward_kinematics_batch(L).angles, np.tile(POSE, (3, 1)), atol=1e-9)
    np.testing.assert_allclose(ROBOT.forward_kinematics_lsq(L).angles, np.tile(POSE, (3, 1)), atol=1e-9)
    np.testing.assert_allclose(ROBOT.inverse_kinematics(np.broadcast_to(POSE, (2, 3))), [l, l])


# ------------------------------------------------------------------------- complex / non-numeric input
def _spoil(base, kind: str):
    base = np.asarray(base, dtype=float)
    if kind == "complex":
        return base + 1e-3j
    if kind == "text":
        return base.astype(str)
    return base != 0.0  # booleans


@pytest.mark.parametrize("kind", ["complex", "text", "bool"])
def test_complex_text_and_bool_input_is_rejected_everywhere(allocator, kind):
    l = ROBOT.inverse_kinematics(POSE)
    mpc = TrackingMPC(ROBOT, TrackingProblem(horizon=5, dt=0.01))
    calls = {
        "ik": lambda: ROBOT.inverse_kinematics(_spoil(POSE, kind)),
        "jacobian": lambda: ROBOT.jacobian(_spoil(POSE, kind)),
        "fk": lambda: ROBOT.forward_kinematics(_spoil(l, kind)),
        "fk_lsq": lambda: ROBOT.forward_kinematics_lsq(_spoil(l, kind)),
        "estimator": lambda: OrientationEstimator(ROBOT).update(_spoil(l, kind)),
        "allocator": lambda: allocator.solve(POSE, _spoil([1.0, 0.5, 0.2], kind)),
        "allocator_batch": lambda: allocator.solve_batch(_spoil([POSE], kind), [[1.0, 0.0, 0.0]]),
        "mpc": lambda: mpc.step(_spoil(POSE, kind), np.zeros((6, 3))),
        "qp": lambda: QuadraticProgram(np.eye(3), _spoil([1.0, 2.0, 3.0], kind)),
    }
    for call in calls.values():
        with pytest.raises(ShoulderOptError, match="real"):
            call()


# ------------------------------------------------------------------------- QP layer
def _primal_violation(qp: QuadraticProgram, x: np.ndarray) -> float:
    v = 0.0
    if qp.C is not None:
        cx = np.asarray(qp.C @ x).ravel()
        v = max(v, float(np.max(np.maximum(qp.l - cx, 0.0), initial=0.0)))
        v = max(v, float(np.max(np.maximum(cx - qp.u, 0.0), initial=0.0)))
    if qp.lb is not None:
        v = max(v, float(np.max(np.maximum(qp.lb - x, 0.0), initial=0.0)), float(np.max(np.maximum(x - qp.ub, 0.0))))
    return v


def test_qp_bound_on_the_wrong_infinite_side_is_a_problem_error():
    with pytest.raises(ProblemError, match="inf"):
        QuadraticProgram(np.eye(2), np.ones(2), C=np.eye(2), l=[np.inf, -1.0], u=[np.inf, 1.0])
    with pytest.raises(ProblemError, match="inf"):
        QuadraticProgram(np.eye(2), np.ones(2), lb=[-np.inf, -1.0], ub=[-np.inf, 1.0])
    h = make_solver(QuadraticProgram(np.eye(2), np.ones(2), C=np.eye(2), l=-np.ones(2), u=np.ones(2)), "osqp")
    with pytest.raises(ProblemError, match="inf"):
        h.update(l=[np.inf, -1.0], u=[np.inf, 1.0])
    assert h.solve().found  # the handle is untouched


@pytest.mark.parametrize("solver", SOLVERS)
def test_qp_infinite_bounds_found_means_feasible(solver):
    qp = QuadraticProgram(
        np.eye(2),
        np.array([1.0, -3.0]),
        A=np.ones((1, 2)),
        b=[0.5],
        C=np.eye(2),
        l=[-np.inf, -np.inf],
        u=[np.inf, 0.2],
        lb=[-np.inf, -5.0],
        ub=[np.inf, np.inf],
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sol = solve(qp, solver)
    if sol.found:
        assert _primal_violation(qp, sol.x) <= 1e-5
        assert abs(sol.x.sum() - 0.5) <= 1e-5


@pytest.mark.parametrize("solver", ["casadi:qpoases", "osqp", "qpsolvers:piqp"])
def test_qp_unbounded_handle_is_not_found(solver):
    if solver not in SOLVERS:
        pytest.skip(f"{solver} not installed")
    h = make_solver(QuadraticProgram(np.diag([1.0, 0.0]), np.ones(2), C=np.eye(2), l=-np.ones(2), u=np.ones(2)), solver)
    assert h.solve().found
    h.update(l=[-1.0, -np.inf])
    assert not h.solve().found


@pytest.mark.parametrize("solver", ["proxqp", "qpsolvers:piqp", "casadi:qrqp", "casadi:qpoases"])
def test_qp_non_convex_is_not_found(solver):
    if solver not in SOLVERS:
        pytest.skip(f"{solver} not installed")
    sol = solve(QuadraticProgram(np.diag([1.0, -1.0]), np.ones(2), C=np.eye(2), l=-np.ones(2), u=np.ones(2)), solver)
    assert sol.status == "non_convex" and not sol.found


@pytest.mark.parametrize("solver", ["osqp", "casadi:qrqp", "proxqp_sparse", "qpsolvers:osqp"])
@pytest.mark.parametrize("bad", [np.nan, 1e300, np.inf])
def test_qp_warm_start_rejects_poison_and_the_handle_keeps_working(solver, bad):
    if solver not in SOLVERS:
        pytest.skip(f"{solver} not installed")
    qp = QuadraticProgram(np.eye(2), np.ones(2), C=np.eye(2), l=-np.ones(2) * 0.5, u=np.ones(2))
    h = make_solver(qp, solver)
    with pytest.raises(ProblemError, match="warm start"):
        h.warm_start(x=[bad, 0.0])
    with pytest.raises(ProblemError):
        h.warm_start(x=[0.0, 0.0], z=[0.0, 1j])
    t0 = time.perf_counter()
    sol = h.solve()
    assert time.perf_counter() - t0 < 5.0
    assert sol.found
    np.testing.assert_allclose(sol.x, [-0.5, -0.5], atol=1e-5)  # the minimiser: both at the lower bound


@pytest.mark.parametrize("solver", SOLVERS)
def test_qp_handles_refuse_pickle_and_copy_with_the_package_error(solver):
    qp = QuadraticProgram(np.eye(2), np.ones(2), C=np.eye(2), l=-np.ones(2), u=np.ones(2))
    h = make_solver(qp, solver)
    for f in (pickle.dumps, copy.copy, copy.deepcopy):
        with pytest.raises(SolverError, match="cannot be pickled"):
            f(h)
    again = pickle.loads(pickle.dumps(h.problem))
    np.testing.assert_array_equal(again.q, qp.q)


def _huge_q() -> QuadraticProgram:
    """Valid (finite) data ProxQP cannot solve: every outer iteration runs all max_iter_in = 1500
    inner steps (the long fuzz run's hang: a handle's q rescaled to 1e200 by update)."""
    return QuadraticProgram(np.eye(2), np.array([1.0, 1e200]), C=np.array([[1.0, 1.0]]), l=[-1.0], u=[np.inf])


@pytest.mark.parametrize("solver", ["proxqp", "proxqp_sparse"])
def test_proxqp_on_data_it_cannot_solve_returns_a_status_within_its_time_limit(solver):
    """At a5638f0 ProxQP had no time limit (``time_limit`` dropped with a warning) and this solve
    ran to 10,000 x 1500 inner steps: about 3 min (dense) and 7 min (sparse)."""
    t0 = time.perf_counter()
    sol = solve(_huge_q(), solver, time_limit=0.3)
    elapsed = time.perf_counter() - t0
    assert sol.status in (QPStatus.TIME_LIMIT, QPStatus.MAX_ITER) and not sol.found and sol.x is None
    assert elapsed < 0.3 + 5.0  # a hang check (minutes before), not a timing


@pytest.mark.parametrize("solver", ["proxqp", "proxqp_sparse"])
def test_proxqp_handle_recovers_after_data_it_cannot_solve(solver):
    """The long fuzz run's case: a handle warm started, then ``q`` rescaled to 1e200 by update (16
    minutes in solve at a5638f0). The solve ends at its time limit; once q is sane again the handle
    solves it (before: every later solve continued from the 1e200 iterate and failed)."""
    qp = QuadraticProgram(np.eye(2), np.ones(2), C=np.array([[1.0, 1.0]]), l=[-1.0], u=[np.inf])
    h = make_solver(qp, solver, time_limit=0.3)
    assert h.solve().found
    h.warm_start(x=np.zeros(2))
    h.update(q=_huge_q().q)
    t0 = time.perf_counter()
    sol = h.solve()
    assert sol.status in (QPStatus.TIME_LIMIT, QPStatus.MAX_ITER) and not sol.found
    assert time.perf_counter() - t0 < 0.3 + 5.0  # a hang check
    h.update(q=np.ones(2))
    again = h.solve()
    assert again.found
    np.testing.assert_allclose(again.x, [-0.5, -0.5], atol=1e-6)  # x1 + x2 >= -1 active, x1 = x2


def test_proxqp_dense_random_qp_of_the_fuzz_suite_is_bounded():
    """Found by the fuzz suite (seed 0): feasible box-bounded QP with a free direction in P on
    which ProxQP dense ran 30-45 s to max_iter at a5638f0 (10,000 outer iterations, 2-3.7 million
    inner steps after its penalties were reset)."""
    P = np.zeros((5, 5))
    P[1:, 1:] = [
        [37.20560398362856, 0.11924271614843858, -1.6848703522751773, -9.038064308152071],
        [0.11924271614843858, 16.09138079792196, 6.793964501709694, -19.48677992613565],
        [-1.6848703522751773, 6.793964501709694, 9.77832197053794, -8.011249809475384],
        [-9.038064308152071, -19.48677992613565, -8.011249809475384, 29.136916411475806],
    ]
    q = np.array([-25.745701363844397, -23.83705950912663, 21.005328865325524, -30.221194969665575, -4.283086043519866])
    C = np.array(
        [
            [-0.06858728165875905, 0.5384274514894217, -0.14476894025103568, 0.9413723542601138, 0.05698031583039284],
            [0.36092822839291605, 0.2704975640684486, -1.681812093457548, -1.0449724507216644, -0.3494770106720497],
            [-1.2275549440198759, -1.3892841046192579, 0.33458712523377776, 0.03745914903655454, 1.0493336033463772],
            [2.566875201672387, -1.4273725749975428, -0.426598631339498, -0.7522558908299657, -0.6829937690856845],
            [0.7555412131025679, -1.580586406486541, 1.8077403972853496, 1.5517595442557643, -2.7349045744516474],
        ]
    )
    l = [2.1808798327804801e-03, 2.0242350133704683, -6.0694471535572738, -4.3595648294629985e-01, -0.45933411817411524]
    u = [1.841084169009529, 3.090789957991267, np.inf, 2.5904502708157766, -0.1559377095487024]
    lb = [-0.21694197771652257, -np.inf, -0.07169303434917496, -1.8522380105243421, -0.08690568878775129]
    ub = [0.9452488950116097, np.inf, np.inf, 0.9238311773357892, 2.9833721856275357]
    qp = QuadraticProgram(P, q, C=C, l=l, u=u, lb=lb, ub=ub)
    t0 = time.perf_counter()
    sol = solve(qp, "proxqp", time_limit=1.0)
    assert time.perf_counter() - t0 < 1.0 + 5.0  # a hang check
    ref = solve(qp, "qpsolvers:clarabel") if "qpsolvers:clarabel" in SOLVERS else None
    if sol.found:  # whatever ProxQP returns must be what an independent solver finds
        assert ref is not None and ref.found
        np.testing.assert_allclose(sol.objective, ref.objective, rtol=1e-4, atol=1e-6)
    else:
        assert sol.status in (QPStatus.TIME_LIMIT, QPStatus.MAX_ITER, QPStatus.SOLVED_INACCURATE), sol.status


@pytest.mark.parametrize("budget", [0, 1, 2, 3, 9, 10, 11, 200, 1999, 20_000, 10**7])
@pytest.mark.parametrize("outer_left", [1, 5, 1000, 10_000])
@pytest.mark.parametrize("inner_max", [1, 2, 50, 1500])
def test_proxqp_chunk_never_exceeds_its_budget(budget, outer_left, inner_max):
    """A chunk's worst case, max_iter x max_iter_in inner steps, stays within its budget (or is the
    least chunk, one outer iteration of one Newton step, when the budget is below that)."""
    k, i = chunk_limits(budget, outer_left, inner_max)
    assert 1 <= k <= outer_left and 1 <= i <= inner_max
    assert k * i <= max(budget, 2)


ONE_SHOT_PROXQP = [s for s in ("casadi:proxqp", "qpsolvers:proxqp") if s in SOLVERS]


def _fuzz_qp_372() -> QuadraticProgram:
    """The long fuzz run's case class (seed 0, QP layer, call 4839: a handle whose q was rescaled to
    ~1e248 by update): valid data on which every ProxQP outer iteration runs all 1500 inner steps.
    At 2043387 casadi:proxqp ran over 60 s on it (the fuzz run: 144-284 s), qpsolvers:proxqp likewise
    (20 outer iterations 0.25 s, 10,000 by default): neither route had a time limit."""
    P = [
        [3.0689964525339626, -0.5651901231484102, 6.841062940062943],
        [-0.5651901231484102, 14.835883389581742, 1.1285964198583087],
        [6.841062940062943, 1.1285964198583087, 18.070405547049354],
    ]
    q = [-4.2943638709572386e247, 1.1981133865170983e246, -1.2715782813122175e248]
    A = [[0.05514671225266811, 0.48924422418195346, -0.2166874942487918]]
    C = [[-0.2290186861235338, 1.2353833203943827, -0.7251851307323306]]
    return QuadraticProgram(
        np.array(P),
        np.array(q),
        A=np.array(A),
        b=[0.7200394522283824],
        C=np.array(C),
        l=[1.0599745722189573],
        u=[2.059974572218957],
    )


@pytest.mark.parametrize("solver", ONE_SHOT_PROXQP)
def test_one_shot_proxqp_routes_end_at_their_time_limit(solver):
    """casadi:proxqp and qpsolvers:proxqp forward max_iter only: the layer runs them in runs of
    growing max_iter whose worst case fits the time left. The fuzz case returns time_limit (the
    limit, not the caller's max_iter of 10,000, stopped it), with no x."""
    h = make_solver(_fuzz_qp_372(), solver, time_limit=0.5)
    t0 = time.perf_counter()
    sol = h.solve()
    elapsed = time.perf_counter() - t0
    assert sol.status is QPStatus.TIME_LIMIT and not sol.found and sol.x is None, sol.status
    assert elapsed < 2 * 0.5 + 1.0  # a hang check (minutes before), not a timing
    again = solve(_fuzz_qp_372(), solver, time_limit=0.5, max_iter=3)  # the caller's limit first
    assert again.status is QPStatus.MAX_ITER and again.x is None


@pytest.mark.parametrize("solver", ONE_SHOT_PROXQP)
def test_one_shot_proxqp_time_limit_leaves_an_ordinary_solve_alone(solver):
    """A solve that needs a few outer iterations ends within the first run (at least MIN_FIRST_RUN
    outer iterations, whatever the limit): the answer of an independent solver (Clarabel), with the
    default limit and with one far below that run's worst case."""
    rng = np.random.default_rng(5)
    n = 6
    M = rng.normal(size=(n, n))
    C = rng.normal(size=(4, n))
    qp = QuadraticProgram(
        M @ M.T + np.eye(n), rng.normal(size=n), C=C, l=-np.ones(4), u=np.ones(4), lb=-np.ones(n), ub=np.ones(n)
    )
    ref = solve(qp, "qpsolvers:clarabel", eps_abs=1e-9, eps_rel=1e-9)
    assert ref.found
    for sol in (solve(qp, solver), solve(qp, solver, time_limit=0.01)):
        assert sol.x is not None and sol.status in (QPStatus.SOLVED, QPStatus.SOLVED_INACCURATE), sol.status
        np.testing.assert_allclose(sol.x, ref.x, atol=1e-4)  # casadi:proxqp: x ~1e-5 accurate (no gap test)


def test_solve_in_runs_grows_max_iter_within_its_worst_case():
    """The run schedule itself, with runs that return at once: the first run's worst case fits
    FIRST_SHARE of the limit (or is MIN_FIRST_RUN outer iterations, what every ordinary solve needs);
    each next one (the repeated run plus the new outer iterations, each at the worst-case
    outer_time) fits SAFETY of the time left; the caller's max_iter ends it."""
    limit, outer, ks = 100.0, 0.5, []

    def run(k):
        ks.append(k)
        return k, True

    out, timed_out, est = solve_in_runs(run, limit, 300, outer)
    assert ks[0] == int(FIRST_SHARE * limit / outer) > MIN_FIRST_RUN and ks[-1] == 300 and out == 300 and not timed_out
    assert all(b > a for a, b in zip(ks, ks[1:], strict=False))
    assert all((b - a) * outer <= SAFETY * limit for a, b in zip(ks, ks[1:], strict=False))
    assert est == outer  # runs far below their worst case leave the estimate alone
    ks.clear()
    out, timed_out, _ = solve_in_runs(run, limit, 10_000, 2 * limit)  # an outer iteration may exceed the limit
    assert ks == [MIN_FIRST_RUN] and timed_out  # the least first run, then the time limit
    ks.clear()
    out, timed_out, _ = solve_in_runs(run, limit, 10_000, math.inf)  # the probe failed: no estimate
    assert ks == [MIN_FIRST_RUN] and timed_out
    ks.clear()
    out, timed_out, _ = solve_in_runs(lambda k: (ks.append(k) or k, False), limit, 10_000, 2 * limit)
    assert ks == [MIN_FIRST_RUN] and not timed_out  # the solver stopped on its own: one run


# ------------------------------------------------------------------------- MPC
@pytest.fixture(scope="module")
def mpc() -> TrackingMPC:
    return TrackingMPC(ROBOT, TrackingProblem(horizon=8, dt=0.01))


def _reference(N: int = 8) -> np.ndarray:
    r = np.zeros((N + 1, 3))
    r[:, 0] = np.linspace(0.0, 0.05, N + 1)
    return r


def test_mpc_absurd_angles_are_rejected_before_any_solve(mpc):
    t0 = time.perf_counter()
    s = mpc.step(np.array([1e200, 0.0, 0.0]), _reference())
    assert time.perf_counter() - t0 < 0.5
    assert s.status == "invalid_input" and not s.status.ok and s.iterations == 0
    np.testing.assert_array_equal(s.omega, 0.0)
    s = mpc.step(np.zeros(3), _reference() * 1e200)
    assert s.status == "invalid_input"


def test_mpc_step_arrays_are_read_only_copies_and_the_step_pickles(mpc):
    mpc.reset()
    s = mpc.step(np.zeros(3), _reference())
    assert s.status.ok
    for arr in (s.omega, s.predicted_omega, s.leg_rates, s.predicted):
        with pytest.raises(ValueError):
            arr[...] = 0.0
    back = pickle.loads(pickle.dumps(s))
    np.testing.assert_array_equal(back.predicted, s.predicted)
    np.testing.assert_array_equal(back.omega, s.omega)


def test_mpc_controller_refuses_copy_and_pickle(mpc):
    nmpc = NonlinearMPC(ROBOT, TrackingProblem(horizon=3, dt=0.01))
    for controller in (mpc, nmpc):
        for f in (copy.copy, copy.deepcopy, pickle.dumps):
            with pytest.raises(ControlError, match=f"a {type(controller).__name__} .* cannot be copied"):
                f(controller)


def test_mpc_fallback_with_a_stuck_leg_from_a_failing_solver_does_not_move_it():
    m = TrackingMPC(ROBOT, TrackingProblem(horizon=8, dt=0.01), solver_settings={"max_iter": 1, "eps_abs": 1e-12})
    m.set_leg_failure(1, "stuck")
    s = m.step(np.zeros(3), _reference())
    assert not s.status.ok
    lo, hi = m.leg_rate_bounds
    assert abs(s.leg_rates[1]) <= 1e-12
    assert np.all(s.leg_rates <= hi + 1e-12) and np.all(s.leg_rates >= lo - 1e-12)


#: fuzz suite (seed 0): three MPC steps with leg 1 stuck at the workspace limit (angles, reference)
_STUCK_EPISODE = [
    (
        [-0.5710251518189563, -0.4667088346360171, -0.2707775503178862],
        [
            [-0.574142483917571, -0.4718907458074244, -0.28274658029836747],
            [-0.5846980035385184, -0.4598325938620033, -0.2947093338850392],
            [-0.5987434855321982, -0.4749113737093686, -0.27439229559485745],
            [-0.6006288679330254, -0.4643942850555255, -0.291465581427511],
            [-0.5945842225536303, -0.45574339288394833, -0.30099677208714226],
            [-0.5971626713756109, -0.4716364480346475, -0.3109118732557724],
            [-0.6023055899021605, -0.4774337016306748, -0.3061915120798456],
        ],
    ),
    (
        [-0.5671253651054201, -0.4641802462029635, -0.27697237631258215],
        [
            [-0.5702512599817853, -0.44992387664345607, -0.2908948634033681],
            [-0.5676623112766652, -0.43330841741456766, -0.28154790277792735],
            [-0.5882208288794033, -0.4212171584862808, -0.27192731497863754],
            [-0.5935691485347261, -0.4178779757342044, -0.26315069957018733],
            [-0.5868783985252267, -0.41997097825196733, -0.2527816960971849],
            [-0.5914804820440381, -0.4252299165509541, -0.2543347666872594],
            [-0.5922364500270952, -0.44010954202299524, -0.2629369904665093],
        ],
    ),
    (
        [-0.5565116446760535, -0.45820481763622156, -0.2856468299618225],
        [
            [-0.5590002853034266, -0.4712687886323206, -0.29098458870252986],
            [-0.5603693746027327, -0.47141929341155947, -0.29886337014883274],
            [-0.5602332134320643, -0.4805515686641621, -0.2963768937299207],
            [-0.5498103500509832, -0.47343725224998345, -0.30021230169214197],
            [-0.5369765259735138, -0.47086580714506515, -0.31834185694791517],
            [-0.5305223261402199, -0.4731996333088866, -0.31553634715682266],
            [-0.5312925883611889, -0.4712899126451914, -0.3151815740957551],
        ],
    ),
]


def test_mpc_proxqp_dense_with_a_stuck_leg_at_the_limit_returns_in_bounded_time():
    """Step 3 took 17-52 s at a5638f0 (the hard QP is infeasible; ProxQP ran max_iter=1000 outer
    iterations of up to 1500 inner steps each); now each step returns well within its bound,
    with the stuck leg still and the others within their rate bounds."""
    m = TrackingMPC(ROBOT, TrackingProblem(horizon=6, dt=0.01), solver="proxqp")
    m.set_leg_failure(1, "stuck")
    lo, hi = m.leg_rate_bounds
    for angles, ref in _STUCK_EPISODE:
        t0 = time.perf_counter()
        s = m.step(angles, np.array(ref))
        assert time.perf_counter() - t0 < 5.0  # a hang check (the fuzz suite's MPC bound)
        assert abs(s.leg_rates[1]) <= 1e-6
        assert np.all(s.leg_rates <= hi + 1e-6) and np.all(s.leg_rates >= lo - 1e-6)


def test_fallback_command_respects_stuck_legs_and_rate_bounds():
    rng = np.random.default_rng(0)
    lo0, hi0 = -0.3 * np.ones(4), 0.2 * np.ones(4)
    for k in range(300):
        angles = rng.uniform(-0.5, 0.5, 3)
        J = ROBOT.jacobian(angles)
        lo, hi = lo0.copy(), hi0.copy()
        stuck = k % 5
        if stuck < 4:
            lo[stuck] = hi[stuck] = 0.0
        if k % 7 == 0:
            lo[(stuck + 1) % 4], hi[(stuck + 1) % 4] = -np.inf, np.inf  # limp
        w = rng.normal(size=3) * 10.0 ** rng.uniform(-3, 3)
        cmd = fallback_command(J, w, lo, hi)
        if cmd is None:
            continue
        ld = J @ cmd
        assert np.all(ld <= hi + 1e-12) and np.all(ld >= lo - 1e-12)
        if stuck < 4:
            assert abs(ld[stuck]) <= 1e-12 * (1 + np.abs(w).max())


# ------------------------------------------------------------------------- tolerances / durations
@pytest.mark.parametrize("bad", ["abc", [1.0, 2.0], 1j, None, True])
def test_bad_scalar_settings_are_package_errors(bad):
    l = ROBOT.inverse_kinematics(POSE)
    with pytest.raises(ShoulderOptError):
        ROBOT.forward_kinematics(l, tol=bad)
    with pytest.raises(ShoulderOptError):
        OrientationEstimator(ROBOT, EstimatorSettings(prior_sigma=bad))


# ------------------------------------------------------------------------- pickling of value types
def test_value_types_pickle(allocator):
    l = ROBOT.inverse_kinematics(POSE)
    values = [
        ROBOT,
        ROBOT.geometry,
        ROBOT.forward_kinematics(l),
        ROBOT.forward_kinematics_lsq(l),
        OrientationEstimator(ROBOT).update(l),
        allocator.solve(POSE, [1.0, 0.0, 0.0]),
        allocator,
        TrackingProblem(horizon=5),
    ]
    for v in values:
        back = pickle.loads(pickle.dumps(v))
        assert type(back) is type(v)
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(values[2])).angles, values[2].angles)
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(values[5])).forces, values[5].forces)


# ------------------------------------------------------------------------- CLI
def _run_cli(argv):
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = main(argv)
        except SystemExit as exc:
            rc = exc.code
    return rc, err.getvalue()


@pytest.fixture(scope="module")
def cli_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    (d / "binary.csv").write_bytes(b"\xff\xfe\x00\x01binary")
    (d / "latin1.csv").write_bytes("t,caf\xe9\n".encode("latin-1"))
    (d / "existing").write_text("a file")
    return d


@pytest.mark.parametrize(
    "argv",
    [
        ["track", "--trajectory", "csv:{d}/missing.csv", "--duration", "0.02"],
        ["track", "--trajectory", "csv:{d}/binary.csv", "--duration", "0.02"],
        ["track", "--trajectory", "csv:{d}/latin1.csv", "--duration", "0.02"],
        ["track", "--duration", "0.02", "--out", "{d}/existing"],
        ["track", "--duration", "1e308"],
        ["track", "--dt", "1e-300", "--duration", "0.02"],
        ["track", "--seed", "-1", "--duration", "0.02"],
        ["bench", "--set", "fk", "--quick", "--out", "{d}/existing"],
        ["workspace", "--out", "{d}"],
        ["fk", "0.2", "0.2", "0.35", "0.35", "--noise", "1e-4", "--pose", "0", "0", "0", "--seed", "-1"],
        ["estimate", "--noise", "1e-4", "--pose", "10", "-5", "20", "--samples", "-3"],
        ["estimate", "--noise", "1e-4", "--pose", "10", "-5", "20", "--samples", "100000000000"],
        ["allocate", "--angles", "10", "-5", "20", "--torque", "1", "1", "1", "--bore", "1e308"],
        ["ik", "1e400", "0", "0"],
    ],
)
def test_cli_user_input_errors_are_one_line_exit_2(cli_files, argv):
    argv = [a.replace("{d}", str(cli_files)) for a in argv]
    rc, err = _run_cli(argv)
    assert rc == 2
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("shoulder-opt")
    assert "error" in err.strip().splitlines()[-1]


@pytest.mark.parametrize(
    "argv",
    [
        ["ik", "1e308", "0", "0"],
        ["jacobian", "1e308", "0", "0"],
        ["allocate", "--angles", "10", "-5", "20", "--torque", "1e308", "1e308", "1e308"],
    ],
)
def test_cli_huge_numbers_print_no_warnings(argv):
    rc, err = _run_cli(argv)
    assert rc in (0, 1)
    assert err == ""


def test_time_bound_of_a_sequence_of_estimator_calls():
    """A bad stretch of samples costs no more than a clean one (no call over its bound)."""
    est = OrientationEstimator(ROBOT)
    rng = np.random.default_rng(1)
    l = ROBOT.inverse_kinematics(POSE)
    worst = 0.0
    for k in range(300):
        sample = l + rng.normal(0, 1e-4, 4)
        if k % 10 == 3:
            sample[k % 4] += 10.0 ** rng.uniform(-3, 10)
        t0 = time.perf_counter()
        e = est.update(sample)
        worst = max(worst, time.perf_counter() - t0)
        if e.valid:
            assert ROBOT.in_workspace(e.angles, tol=0.05)
            assert math.isfinite(e.residual)
    assert worst < 0.5
