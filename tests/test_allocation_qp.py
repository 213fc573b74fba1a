"""QP allocation path: agrees with the exact path for every installed backend; QP-only features."""

import numpy as np
import pytest

from shoulder_opt import qp
from shoulder_opt.allocation import (
    AllocationSpec,
    AllocationStatus,
    ForceAllocator,
    build_allocation_qp,
)
from shoulder_opt.errors import AllocationError
from shoulder_opt.kinematics.robot import HydraulicShoulder

ROBOT = HydraulicShoulder()
SOLVERS = [s for s in qp.available_solvers() if s not in ("proxqp",)]  # dense ProxQP: seconds per LP here
#: backends whose LP / infeasibility answers are unreliable at eps 1e-9 within max_iter (ADMM) or wrong (HiGHS)
WEAK = {
    "osqp",
    "qpsolvers:osqp",
    "casadi:osqp",
    "proxqp_sparse",
    "qpsolvers:proxqp",
    "casadi:proxqp",
    "qpsolvers:highs",
    "casadi:highs",
    "highs",
}
#: (backend, objective) pairs whose QP answer on CASES differs from the exact path today (the LPs of
#: min_max / max_margin, P ~ 0, not converged to 1e-9 within max_iter); every other pair agrees.
#: A backend that starts or stops agreeing fails the test below: update this table then.
DIFFERS = {
    ("proxqp_sparse", "max_margin"),
    ("qpsolvers:proxqp", "max_margin"),
    ("casadi:proxqp", "max_margin"),
    ("qpsolvers:highs", "max_margin"),
    ("casadi:highs", "max_margin"),
    ("osqp", "min_max"),
    ("proxqp_sparse", "min_max"),
    ("qpsolvers:osqp", "min_max"),
    ("qpsolvers:proxqp", "min_max"),
    ("casadi:osqp", "min_max"),
    ("casadi:proxqp", "min_max"),
    # HiGHS's QP dual residual stalls near 1e-7: it cannot meet the allocation's 1e-9 contract
    # (docs/qp.md), so the layer reports solved_inaccurate on every objective
    ("qpsolvers:highs", "min_norm"),
    ("casadi:highs", "min_norm"),
    ("qpsolvers:highs", "preload"),
    ("casadi:highs", "preload"),
    ("qpsolvers:highs", "min_max"),
    ("casadi:highs", "min_max"),
}
OBJECTIVES = ["min_norm", "preload", "max_margin", "min_max"]
rng = np.random.default_rng(11)
CASES = [(rng.uniform(-0.45, 0.45, 3), rng.normal(0, 15, 3)) for _ in range(6)]


#: the one-shot ProxQP routes run a solve that fails (max_iter on these LPs) in runs of growing
#: max_iter up to their time limit (docs/qp.md): 1 s per QP keeps this file fast, same statuses
ONE_SHOT_LIMIT = {"qpsolvers:proxqp": {"time_limit": 1.0}, "casadi:proxqp": {"time_limit": 1.0}}


def make(solver="nullspace", **spec):
    """An allocator for the problem ``AllocationSpec(**spec)``."""
    return ForceAllocator(spec=AllocationSpec(**spec), solver=solver, solver_settings=ONE_SHOT_LIMIT.get(solver))


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("obj", OBJECTIVES)
def test_qp_equals_exact_on_feasible_samples(solver, obj):
    ex = make(objective=obj, preload=100.0)
    qa = make(solver, objective=obj, preload=100.0)
    agrees = True
    for q, tau in CASES:
        a = ex.solve(q, tau)
        if a.status is not AllocationStatus.OPTIMAL:
            continue
        b = qa.solve(q, tau)
        if b.status is AllocationStatus.OPTIMAL:
            assert np.all(b.forces >= qa.bounds.lower) and np.all(b.forces <= qa.bounds.upper)
            np.testing.assert_allclose(J_T(q) @ b.forces, tau, atol=1e-4)
        agrees &= b.status is AllocationStatus.OPTIMAL and bool(np.allclose(b.forces, a.forces, rtol=0, atol=5e-3))
    assert agrees is ((solver, obj) not in DIFFERS), f"{solver} / {obj}: the table DIFFERS is out of date"


def J_T(q):
    return ROBOT.jacobian(q).T


@pytest.mark.parametrize("solver", [s for s in SOLVERS if s not in WEAK])
def test_qp_relaxations_match_exact(solver):
    q = np.radians([0.0, 30.0, 30.0])
    J = ROBOT.jacobian(q)
    for f_target, expect in (
        ([500.0, -200.0, 500.0, 300.0], AllocationStatus.PRELOAD_INFEASIBLE),
        ([500.0, -3000.0, 500.0, 300.0], AllocationStatus.INFEASIBLE),
    ):
        tau = J.T @ np.array(f_target)
        a = make(objective="preload", preload=100.0).solve(q, tau)
        b = make(objective="preload", preload=100.0, solver=solver).solve(q, tau)
        assert a.status is expect and b.status is expect
        np.testing.assert_allclose(b.forces, a.forces, atol=1e-2)
    # continuity + step bound along a short trajectory
    ex = make(objective="min_norm", continuity=1.0, max_step=20.0)
    qa = make(objective="min_norm", continuity=1.0, max_step=20.0, solver=solver)
    pa = pb = None
    for k in range(15):
        qk = np.radians([10.0 * np.sin(k / 3), 5.0, 0.0])
        tau = np.array([10.0 * np.cos(k / 2), 5.0, -3.0])
        pa, pb = ex.solve(qk, tau, previous=pa), qa.solve(qk, tau, previous=pb)
        assert pa.status == pb.status
        np.testing.assert_allclose(pb.forces, pa.forces, atol=1e-2)


@pytest.mark.parametrize("solver", ["qpsolvers:daqp", "osqp"])
def test_failed_actuator_on_qp_path(solver):
    if solver not in qp.available_solvers():
        pytest.skip(f"{solver} not installed")
    q, tau = np.radians([10.0, -5.0, 15.0]), np.array([5.0, -4.0, 3.0])
    a = make(failed={2: 150.0}).solve(q, tau)
    b = make(failed={2: 150.0}, solver=solver).solve(q, tau)
    assert b.forces[2] == 150.0 and a.status is b.status is AllocationStatus.OPTIMAL
    np.testing.assert_allclose(b.forces, a.forces, atol=1e-3)


def test_extra_constraints_and_soft_torque():
    q, tau = np.radians([5.0, 10.0, -5.0]), np.array([10.0, -5.0, 2.0])
    J = ROBOT.jacobian(q)
    base = make(solver="qpsolvers:daqp").solve(q, tau)
    # extra constraint: leg 1 and leg 3 forces sum to at least 1500 N
    C, l, u = np.array([[1.0, 0.0, 1.0, 0.0]]), np.array([1500.0]), np.array([np.inf])
    res = make(solver="qpsolvers:daqp", constraints=(C, l, u)).solve(q, tau)
    assert res.status is AllocationStatus.OPTIMAL
    assert res.forces[0] + res.forces[2] >= 1500.0 - 1e-6 and base.forces[0] + base.forces[2] < 1500.0
    np.testing.assert_allclose(J.T @ res.forces, tau, atol=1e-6)
    # soft torque: an unreachable torque is approached; it is not produced, and the status says so
    # (it said optimal, torque_produced, with the torque missed)
    big = np.array([900.0, 0.0, 0.0])
    soft = make(solver="qpsolvers:daqp", torque_weight=1e3).solve(q, big)
    stiff = make(solver="qpsolvers:daqp", torque_weight=1e7).solve(q, big)
    hard = make().solve(q, big)  # exact path: least torque error within the bounds
    assert hard.status is AllocationStatus.INFEASIBLE and soft.status is AllocationStatus.INFEASIBLE
    assert not soft.status.torque_produced and not stiff.status.torque_produced
    e_soft, e_stiff, e_hard = (np.linalg.norm(r.torque_error) for r in (soft, stiff, hard))
    assert e_hard - 1e-6 <= e_stiff < e_soft
    assert e_stiff == pytest.approx(e_hard, rel=1e-2)


def test_build_allocation_qp_is_the_problem_solved():
    q, tau = np.radians([5.0, -5.0, 10.0]), np.array([4.0, 2.0, -1.0])
    J = ROBOT.jacobian(q)
    prob = build_allocation_qp(J, tau, AllocationSpec(objective="min_max"))
    assert prob.n == 5 and prob.n_eq == 3 and prob.n_in == 8
    sol = qp.solve(prob, "qpsolvers:daqp", eps_abs=1e-10)
    ex = make(objective="min_max").solve(q, tau)
    np.testing.assert_allclose(sol.x[:4], ex.forces, atol=5e-3)
    assert sol.x[4] == pytest.approx(np.abs(ex.forces).max(), abs=5e-3)
    with pytest.raises(AllocationError):
        build_allocation_qp(J, tau, AllocationSpec(preload=1e5))
    with pytest.raises(AllocationError):
        make(solver="no_such_solver")
    with pytest.raises(AllocationError):
        make(solver="qpsolvers:daqp", constraints=(np.ones((1, 3)), [0], [1]))
