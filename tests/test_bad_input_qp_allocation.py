"""Allocation and robot API findings of the third review, each against an independent check: the
statuses against the torque error computed here, the canonical solver names against the
registry, immutability by trying to write."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from shoulder_opt import HydraulicShoulder, ShoulderGeometry, qp
from shoulder_opt.allocation import AllocationSpec, AllocationStatus, ForceAllocator, build_allocation_qp
from shoulder_opt.errors import AllocationError, InputError, ProblemError
from shoulder_opt.qp.registry import resolve

ROBOT = HydraulicShoulder()
ANGLES = np.array([0.1, -0.05, 0.2])


@pytest.mark.parametrize("solver", ["nullspace", "qpsolvers:daqp"])
def test_previous_forces_partly_nan_are_refused(solver):
    """One NaN entry dropped the step bound on every leg (steps of 483 N under max_step 10 N)."""
    spec = AllocationSpec(max_step=10.0, continuity=1.0)
    fa = ForceAllocator(ROBOT, spec, solver=solver)
    with pytest.raises(AllocationError, match=r"previous must be finite, or all NaN"):
        fa.solve(ANGLES, [5.0, -3.0, 2.0], previous=[np.nan, 0.0, 0.0, 0.0])
    assert fa.solve(ANGLES, [5.0, -3.0, 2.0], previous=[np.nan] * 4).status.torque_produced
    res = fa.solve(ANGLES, [5.0, -3.0, 2.0], previous=np.zeros(4))
    steps = np.abs(np.asarray(res.forces))
    assert res.status is AllocationStatus.RATE_LIMITED or steps.max() <= 10.0 + 1e-6


def test_constraint_rows_zero_means_none_and_other_types_are_refused():
    assert AllocationSpec(constraints=(np.zeros((0, 4)), [], [])).constraints is None
    fa = ForceAllocator(ROBOT, AllocationSpec(constraints=(np.zeros((0, 4)), [], [])), solver="osqp")
    assert fa.solve(ANGLES, [5.0, -3.0, 2.0]).status is AllocationStatus.OPTIMAL  # was solver_failed always
    for bad, what in (
        ((np.eye(4) * 1j, np.zeros(4), np.ones(4)), "complex"),
        ((np.eye(4), ["a"] * 4, np.ones(4)), "text"),
        ((np.eye(4, dtype=bool), np.zeros(4), np.ones(4)), "boolean"),
    ):
        with pytest.raises(AllocationError, match=what):
            AllocationSpec(constraints=bad)


def test_a_soft_torque_that_is_missed_is_not_called_produced():
    """torque_weight makes the torque soft; a weighted optimum that misses it (here by 1e6 N m)
    said optimal and torque_produced."""
    tau = np.array([1e6, 0.0, 0.0])
    res = ForceAllocator(ROBOT, AllocationSpec(torque_weight=1e-6), solver="qpsolvers:daqp").solve(ANGLES, tau)
    J = ROBOT.jacobian(ANGLES)
    error = np.linalg.norm(J.T @ np.asarray(res.forces) - tau)
    assert error > 1e3 and res.status is AllocationStatus.INFEASIBLE and not res.status.torque_produced
    tau = np.array([5.0, -3.0, 2.0])  # reachable, a weight that dominates the force norm: produced
    res = ForceAllocator(ROBOT, AllocationSpec(torque_weight=1e9), solver="qpsolvers:daqp").solve(ANGLES, tau)
    assert np.linalg.norm(J.T @ np.asarray(res.forces) - tau) <= 1e-5 * (1 + np.linalg.norm(tau))
    assert res.status is AllocationStatus.OPTIMAL


@pytest.mark.parametrize("name", ["daqp", "OSQP", "qpsolvers:daqp"])
def test_solver_aliases_are_accepted_under_the_registry_name(name):
    res = ForceAllocator(ROBOT, solver=name).solve(ANGLES, [5.0, -3.0, 2.0])
    assert res.solver == resolve(name)[0] and res.status is AllocationStatus.OPTIMAL


def test_robot_and_batch_results_cannot_be_changed_afterwards():
    robot = HydraulicShoulder()
    with pytest.raises(InputError, match="immutable"):
        robot.geometry = ShoulderGeometry(lb=0.25)
    np.testing.assert_allclose(robot.inverse_kinematics(ANGLES), ROBOT.inverse_kinematics(ANGLES), rtol=0, atol=0)
    batch = ForceAllocator(ROBOT).solve_batch(np.tile(ANGLES, (3, 1)), np.tile([5.0, -3.0, 2.0], (3, 1)))
    for name in ("near_singular", "forces", "status"):
        with pytest.raises(ValueError, match="read-only"):
            getattr(batch, name)[0] = 0


def test_osqp_relaxed_case_gives_the_exact_paths_answer():
    """With OSQP this preload-infeasible sample was solver_failed: its least-squares stage stopped
    at a 1e-8 duality gap with an exact x, and at the largest preload the last stage's feasible set
    is a point OSQP does not reach in 4000 iterations. Now as the exact path: status and forces."""
    spec = AllocationSpec(objective="preload", preload=300.0)
    q, tau = np.array([-0.378, 0.2028, 0.0305]), np.array([-168.1, -101.2, -69.6])
    want = ForceAllocator(ROBOT, spec).solve(q, tau)
    got = ForceAllocator(ROBOT, spec, solver="osqp").solve(q, tau)
    assert want.status is AllocationStatus.PRELOAD_INFEASIBLE and got.status is want.status
    np.testing.assert_allclose(got.forces, want.forces, atol=0.5)  # N, of forces up to 3.4 kN


@pytest.mark.parametrize("solver", ["osqp", "qpsolvers:daqp"])
def test_warm_started_sequence_relaxes_as_the_exact_path(solver):
    """A warm-started sequence of random poses and torques, preload 200 N: OSQP's least-squares
    stage ran out of iterations on 86 of the 111 preload-infeasible samples (solver_failed; a new
    handle, 6 of 72), its handle's warm start and adapted rho coming from another pose. Now the
    torque is checked only when no relaxation stage proves it reachable, and a stage that runs out
    of iterations is retried once from a new handle: every status is the exact path's."""
    spec = AllocationSpec(objective="preload", preload=200.0)
    exact, path = ForceAllocator(ROBOT, spec), ForceAllocator(ROBOT, spec, solver=solver)
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(120):
        q, tau = rng.uniform(-0.45, 0.45, 3), rng.normal(0.0, 80.0, 3)
        want, got = exact.solve(q, tau), path.solve(q, tau)
        assert got.status is want.status, (q, tau)
        np.testing.assert_allclose(got.forces, want.forces, atol=0.5)  # N, of forces up to 3.4 kN
        np.testing.assert_allclose(ROBOT.jacobian(q).T @ got.forces, ROBOT.jacobian(q).T @ want.forces, atol=1e-4)
        seen.add(want.status)
    assert {AllocationStatus.PRELOAD_INFEASIBLE, AllocationStatus.INFEASIBLE, AllocationStatus.OPTIMAL} <= seen


@pytest.mark.parametrize("solver", ["osqp", "qpsolvers:daqp"])
def test_largest_smallest_force_near_a_face_is_the_lp_optimum(solver):
    """Near the face theta_z = +30 deg (n = [0.764, 0.00085, 0.645, 0.00089]) the preload stage's
    tie-break 1e-6/2 f'Wf bought a 2.5 kN smaller norm with 2.8 N of the largest smallest force:
    -892.26 N where scipy's linprog (HiGHS) finds -889.46 N. A correctness review's case."""
    from scipy.optimize import linprog

    spec = AllocationSpec(objective="preload", preload=400.0)
    q, tau = np.array([-0.2169, -0.0725, 0.5226]), np.array([-48.5183, -36.3642, -55.0635])
    J, lo, hi = ROBOT.jacobian(q), spec.lower, spec.upper
    lp = linprog(
        np.r_[np.zeros(4), -1.0],
        A_ub=np.c_[-np.eye(4), np.ones(4)],
        b_ub=np.zeros(4),
        A_eq=np.c_[J.T, np.zeros(3)],
        b_eq=tau,
        bounds=[*zip(lo, hi, strict=True), (None, None)],
        method="highs",
    )
    got = ForceAllocator(ROBOT, spec, solver=solver).solve(q, tau)
    assert lp.status == 0 and got.status is AllocationStatus.PRELOAD_INFEASIBLE
    assert abs(got.forces.min() - lp.x[4]) < 0.05  # N (the level is set 3.4 mN inside the optimum)
    np.testing.assert_allclose(J.T @ got.forces, tau, atol=1e-5)


@pytest.mark.parametrize("value", [True, "1e-3"])
def test_tolerances_are_numbers_not_flags_or_text(value):
    """eps_abs=True was a tolerance of 1; "1e-3" was accepted as one of 1e-3 (and raised a raw
    TypeError inside the allocator)."""
    problem = qp.QuadraticProgram(P=np.eye(2), q=np.ones(2))
    with pytest.raises(ProblemError, match="eps_abs must be a number"):
        qp.solve(problem, "osqp", eps_abs=value)
    with pytest.raises(AllocationError, match="solver_settings: eps_abs must be a number"):
        ForceAllocator(ROBOT, solver="osqp", solver_settings={"eps_abs": value})


@pytest.mark.parametrize(("solver", "setting"), [("qpsolvers:daqp", "time_limit"), ("qpsolvers:quadprog", "max_iter")])
def test_a_limit_the_backend_would_ignore_is_refused(solver, setting):
    pytest.importorskip(solver.split(":")[1])
    assert setting not in resolve(solver)[1].supported
    with pytest.raises(AllocationError, match=f"solver_settings \\['{setting}'\\]"):
        ForceAllocator(ROBOT, solver=solver, solver_settings={setting: 1})
    ForceAllocator(ROBOT, solver=solver)  # the allocator's own defaults still go quietly


# ------------------------------------------------------------------ found by a review (session 15)
_QP = qp.QuadraticProgram(np.eye(2), np.ones(2), C=np.ones((1, 2)), l=[-1.0], u=[1.0])


@pytest.mark.parametrize(
    "solver", [s for s in ("osqp", "proxqp_sparse", "qpsolvers:daqp") if s in qp.available_solvers()]
)
@pytest.mark.parametrize(
    ("update", "match"),
    [
        (
            {"C": sp.csc_matrix(np.array([[1 + 5j, 1.0]]))},
            "C: must be a real matrix, got a sparse matrix of dtype complex",
        ),
        ({"C": np.array([[1 + 5j, 1.0]])}, "C: matrix must be a real numeric array .* complex values"),
        ({"P": np.eye(2, dtype=bool)}, "P: matrix must be a real numeric array .* boolean values"),
        ({"P": sp.csc_matrix(np.eye(2, dtype=bool))}, "P: must be a real matrix, got a sparse matrix of dtype bool"),
        ({"C": [["1", "2"]]}, "C: matrix must be a real numeric array .* text values"),
    ],
)
def test_handle_update_refuses_what_the_problem_refuses(solver, update, match):
    """update(P=/A=/C=) cast complex (imaginary part dropped, a numpy warning only) and boolean
    matrices to float; QuadraticProgram refuses them. Refused now, and the handle's data unchanged."""
    h = qp.make_solver(_QP, solver)
    with pytest.raises(ProblemError, match=match):
        h.update(**update)
    np.testing.assert_array_equal(
        np.asarray(h.problem.P.todense() if sp.issparse(h.problem.P) else h.problem.P), np.eye(2)
    )
    assert h.solve().found


@pytest.mark.parametrize(
    ("J", "torque", "previous", "match"),
    [
        (np.ones((4, 3)), [100 + 50j, 0, 0], None, "torque must be a real numeric array .* complex"),
        (np.ones((4, 3), dtype=bool), [1.0, 2.0, 3.0], None, "J must be a real numeric array .* boolean"),
        (np.ones((4, 3)), ["1", "2", "3"], None, "torque must be a real numeric array .* text"),
        (np.ones((4, 3)), [1.0, 2.0, 3.0], [1.0, 2.0, 3.0], r"previous \(4,\) or None; got \(4, 3\), \(3,\), \(3,\)"),
    ],
)
def test_build_allocation_qp_refuses_what_the_allocator_refuses(J, torque, previous, match):
    """build_allocation_qp cast its inputs with np.array(..., float): a complex torque lost its
    imaginary part, boolean J and text torques were accepted."""
    with pytest.raises(AllocationError, match=match):
        build_allocation_qp(J, torque, AllocationSpec(), previous)


@pytest.mark.parametrize("residual", ["primal", "dual", "gap"])
def test_residual_helpers_check_their_arrays(residual):
    """primal_residual / dual_residual / duality_gap passed any array to the compiled kernel, which
    read a short one past its end (5e300 for an x of length 3 against n = 2000)."""
    from shoulder_opt.qp.solution import dual_residual, duality_gap, primal_residual

    n = 50
    prob = qp.QuadraticProgram(np.eye(n), np.ones(n), C=np.ones((1, n)), l=[-1.0], u=[1.0])
    call = {
        "primal": lambda x, z: primal_residual(prob, x),
        "dual": lambda x, z: dual_residual(prob, x, None, z, None),
        "gap": lambda x, z: duality_gap(prob, x, None, z, None),
    }[residual]
    for x, z, match in (
        (np.zeros(3), None, r"x must have shape \(50,\), got shape \(3,\)"),
        (np.zeros(n + 5), None, r"x must have shape \(50,\)"),
        (np.zeros(n, dtype=bool), None, "x must be a real numeric array .* boolean"),
        (np.zeros(n, dtype=complex), None, "x must be a real numeric array .* complex"),
        (np.zeros(n), np.zeros(7), r"z must have shape \(1,\), got shape \(7,\)"),
    ):
        if residual == "primal" and z is not None:
            continue
        with pytest.raises(ProblemError, match=match):
            call(x, z)
    x = np.full(n, 0.1)  # independent values: Cx = 5 > u = 1; Px + q + C'z = 1.1 + z
    expected = {"primal": 4.0, "dual": 1.6, "gap": abs(x @ x + np.ones(n) @ x + 1.0 * 0.5)}[residual]
    assert call(x, np.array([0.5])) == pytest.approx(expected)
