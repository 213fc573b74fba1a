"""Allocation at a rank-deficient Jacobian, against scipy references (HiGHS LPs, SLSQP, lsq_linear).

Regression (review 19): with four working legs and J of rank 2 the exact path returned the bounded
least-squares forces as they were and judged the preload and the step bound on them: a preload of
120 N was called infeasible (118.2 N) where an LP reaches 133.3 N, ``min_max`` was "optimal" at
209.1 N where the optimum is 200 N, and a step bound of 5 N was "rate_limited" at 36 N where 0 is
possible. The forces that produce a torque then form a set of two or more dimensions, which the
exact path's one-dimensional closed form does not cover: it now says ``singular`` (not ok, torque
produced, bounds met, nothing else applied) or ``infeasible``; the QP path solves these samples
(checked here with daqp against the LP / QP references).
"""

from __future__ import annotations

import numpy as np
import pytest
import reference_allocation
from scipy.optimize import linprog, lsq_linear

from shoulder_opt.allocation import AllocationSpec, AllocationStatus, ForceAllocator
from shoulder_opt.qp import available_solvers

SPEC = AllocationSpec()
LO, HI = SPEC.lower, SPEC.upper
E4, O4 = np.eye(4), np.ones((4, 1))
QP_SOLVER = "qpsolvers:daqp"
#: the reviewer's rank-2 Jacobian and torque
J_REVIEW = np.array([[0.1, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.05, 0.05, 0.0]])
TAU_REVIEW = np.array([50.0, 20.0, 0.0])


def _lp(c, J, tau, lo, hi, A_ub=None, b_ub=None, t_bounds=(None, None)):
    """HiGHS over (f, t): min c'(f, t) s.t. J^T f = tau, lo <= f <= hi, A_ub (f, t) <= b_ub."""
    res = linprog(
        c,
        A_ub=A_ub,
        b_ub=b_ub,
        A_eq=np.c_[J.T, np.zeros(3)],
        b_eq=tau,
        bounds=[*zip(lo, hi, strict=True), t_bounds],
        method="highs",
    )
    return res.x if res.status == 0 else None


def feasible(J, tau, lo=LO, hi=HI) -> bool:
    return _lp(np.zeros(5), J, tau, lo, hi) is not None


def largest_min_force(J, tau, work=(0, 1, 2, 3), lo=LO, hi=HI) -> float:
    """max_f min_{i in work} f_i (LP)."""
    rows = np.c_[-E4, O4][list(work)]
    x = _lp(np.r_[np.zeros(4), -1.0], J, tau, lo, hi, rows, np.zeros(len(work)))
    return float(x[4])


def smallest_largest_step(J, tau, prev) -> float:
    """min_f max_i |f_i - prev_i| (LP)."""
    x = _lp(np.r_[np.zeros(4), 1.0], J, tau, LO, HI, np.block([[E4, -O4], [-E4, -O4]]), np.r_[prev, -prev], (0, None))
    return float(x[4])


def rank_deficient_jacobian(rng: np.random.Generator, rank: int) -> np.ndarray:
    """A (4, 3) J of the given rank, entries of the robot's order (0.1 m/rad)."""
    return 0.1 * rng.normal(size=(4, rank)) @ rng.normal(size=(rank, 3)) / np.sqrt(rank)


def independent_rows(J: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(J U_r, U_r' tau)``: ``J^T f = tau`` as rank-many independent equations (``U_r`` the range
    of J^T; tau in it), for the SLSQP reference, which cannot take dependent equality rows."""
    U, sv, _ = np.linalg.svd(J.T)
    Ur = U[:, : int(np.sum(sv > 1e-12 * sv[0]))]
    return J @ Ur, Ur.T @ tau


def unreachable_direction(J: np.ndarray) -> np.ndarray:
    """Unit torque direction no forces produce (orthogonal to the range of J^T)."""
    return np.linalg.svd(J)[2][-1]


def samples(seed: int, n: int = 12):
    """(J, tau, feasible) with rank 1 and 2 J: torques of forces inside the bounds, of forces
    beyond them, and with a component no forces produce."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        J = rank_deficient_jacobian(rng, 1 + k % 2)
        kind = k % 3
        f0 = rng.uniform(LO, HI) if kind == 0 else rng.uniform(LO, HI) * rng.uniform(1.0, 4.0)
        tau = J.T @ f0
        if kind == 2:
            tau = tau + rng.uniform(1.0, 50.0) * unreachable_direction(J)
        out.append((J, tau, feasible(J, tau)))
    return out


def _check_singular_or_infeasible(res, J, tau, is_feasible, lo=LO, hi=HI, work=(0, 1, 2, 3)):
    f = res.forces
    w = list(work)
    assert np.all(f[w] >= lo[w] - 1e-9) and np.all(f[w] <= hi[w] + 1e-9)
    np.testing.assert_allclose(res.torque_error, J.T @ f - tau, atol=1e-9 * (1 + np.abs(tau).max()))
    assert not res.ok
    if is_feasible:
        assert res.status is AllocationStatus.SINGULAR and res.torque_produced
        assert np.abs(J.T @ f - tau).max() <= 1e-6 * (1 + np.abs(tau).max())
    else:
        assert res.status is AllocationStatus.INFEASIBLE and not res.torque_produced
        rhs = tau - J.T @ np.where(np.isin(range(4), w), 0.0, f)  # what the working legs must make
        ref = lsq_linear(J[w].T, rhs, bounds=(lo[w], hi[w]), method="trf")  # (BVLS in the allocator)
        best = np.linalg.norm(J[w].T @ ref.x - rhs)
        assert np.linalg.norm(res.torque_error) == pytest.approx(best, rel=1e-5, abs=1e-7 * (1 + np.abs(tau).max()))


def test_review_cases_are_singular_not_optimal_or_relaxed():
    assert feasible(J_REVIEW, TAU_REVIEW)
    assert largest_min_force(J_REVIEW, TAU_REVIEW) == pytest.approx(400.0 / 3.0)
    prev = _lp(np.zeros(5), J_REVIEW, TAU_REVIEW, LO, HI)[:4]  # admissible: step 0 possible
    assert smallest_largest_step(J_REVIEW, TAU_REVIEW, prev) == pytest.approx(0.0, abs=1e-9)
    for spec, previous in (
        (AllocationSpec(objective="preload", preload=120.0), None),
        (AllocationSpec(objective="min_max"), None),
        (AllocationSpec(max_step=5.0), prev),
    ):
        res = ForceAllocator(spec=spec).solve_jacobian(J_REVIEW, TAU_REVIEW, previous=previous)
        _check_singular_or_infeasible(res, J_REVIEW, TAU_REVIEW, True)
        assert np.all(np.isnan(res.null_vector))


@pytest.mark.parametrize("objective", ["min_norm", "preload", "max_margin", "min_max"])
def test_exact_path_at_sampled_rank_deficient_J(objective):
    rng = np.random.default_rng(7)
    spec = AllocationSpec(objective=objective, preload=100.0 if objective == "preload" else None, max_step=50.0)
    al = ForceAllocator(spec=spec)
    cases = samples(11)
    assert {c[2] for c in cases} == {True, False}
    for J, tau, is_feasible in cases:
        prev = rng.uniform(LO, HI) if rng.random() < 0.5 else None
        _check_singular_or_infeasible(al.solve_jacobian(J, tau, previous=prev), J, tau, is_feasible)
    batch = al.solve_batch_jacobian(np.stack([c[0] for c in cases]), np.stack([c[1] for c in cases]))
    for i, (J, tau, _) in enumerate(cases):
        one = al.solve_jacobian(J, tau)
        assert batch.statuses[i] is one.status
        np.testing.assert_array_equal(batch.forces[i], one.forces)


def test_three_working_legs_with_a_rank_deficient_structure():
    """Leg 3 failed, the other three rows of J of rank 2 (J itself of rank 3): the same statuses."""
    rng = np.random.default_rng(3)
    work, seen = (0, 1, 2), set()
    for k in range(12):
        J = np.vstack([rank_deficient_jacobian(rng, 2)[:3], 0.1 * rng.normal(size=(1, 3))])
        assert np.linalg.matrix_rank(J) == 3 and np.linalg.matrix_rank(J[:3]) == 2
        locked = float(rng.uniform(-300, 300))
        f0 = rng.uniform(LO, HI) * (1.0 if k % 2 == 0 else 3.0)
        f0[3] = locked
        tau = J.T @ f0
        lo, hi = LO.copy(), HI.copy()
        lo[3] = hi[3] = locked
        res = ForceAllocator(spec=AllocationSpec(objective="preload", preload=50.0, failed={3: locked})).solve_jacobian(
            J, tau
        )
        assert res.forces[3] == locked
        _check_singular_or_infeasible(res, J, tau, feasible(J, tau, lo, hi), lo, hi, work)
        seen.add(res.status)
    assert seen == {AllocationStatus.SINGULAR, AllocationStatus.INFEASIBLE}


@pytest.mark.skipif(QP_SOLVER not in available_solvers(), reason="daqp not installed")
def test_qp_path_solves_rank_deficient_samples_like_the_references():
    """What the docs point to: the QP path, against the LP / QP references on the feasible samples."""
    rng = np.random.default_rng(5)
    cases = [c for c in samples(21, 18) if c[2]]
    assert len(cases) >= 6
    seen = set()
    for J, tau, _ in cases:
        Jr, tau_r = independent_rows(J, tau)
        ref = reference_allocation.min_norm(Jr, tau_r, LO, HI)
        got = ForceAllocator(solver=QP_SOLVER).solve_jacobian(J, tau)
        assert got.status is AllocationStatus.OPTIMAL
        assert got.forces @ got.forces == pytest.approx(ref @ ref, rel=1e-6, abs=1e-3)
        got = ForceAllocator(spec=AllocationSpec(objective="min_max"), solver=QP_SOLVER).solve_jacobian(J, tau)
        assert got.status is AllocationStatus.OPTIMAL
        assert np.abs(got.forces).max() == pytest.approx(reference_allocation.min_max_value(J, tau, LO, HI), abs=1e-3)
        got = ForceAllocator(spec=AllocationSpec(objective="max_margin"), solver=QP_SOLVER).solve_jacobian(J, tau)
        assert got.status is AllocationStatus.OPTIMAL
        assert got.margin == pytest.approx(reference_allocation.max_margin_value(J, tau, LO, HI), abs=1e-3)
        level = largest_min_force(J, tau)
        for preload in (level - 20.0, level + 20.0):
            if preload < 0:
                continue
            got = ForceAllocator(spec=AllocationSpec(objective="preload", preload=preload), solver=QP_SOLVER)
            res = got.solve_jacobian(J, tau)
            seen.add(res.status)
            np.testing.assert_allclose(J.T @ res.forces, tau, atol=1e-6 * (1 + np.abs(tau).max()))
            if preload < level:
                assert res.status is AllocationStatus.OPTIMAL and res.min_force >= preload - 1e-6
                ref = reference_allocation.min_norm(Jr, tau_r, LO, HI, preload=preload)
                assert res.forces @ res.forces == pytest.approx(ref @ ref, rel=1e-6, abs=1e-3)
            else:
                assert res.status is AllocationStatus.PRELOAD_INFEASIBLE
                assert res.min_force == pytest.approx(level, abs=1e-2)
        prev = rng.uniform(LO, HI)
        d = smallest_largest_step(J, tau, prev)
        for step in (d + 20.0, max(d - 20.0, 1.0)):
            res = ForceAllocator(spec=AllocationSpec(max_step=step), solver=QP_SOLVER).solve_jacobian(J, tau, prev)
            largest = np.abs(res.forces - prev).max()
            seen.add(res.status)
            if step > d:
                assert res.status is AllocationStatus.OPTIMAL and largest <= step + 1e-6
            elif step < d:
                assert res.status is AllocationStatus.RATE_LIMITED and largest == pytest.approx(d, abs=1e-2)
    assert seen == {AllocationStatus.OPTIMAL, AllocationStatus.PRELOAD_INFEASIBLE, AllocationStatus.RATE_LIMITED}


def test_two_working_legs_rank_one_is_singular_rank_two_is_determined():
    rng = np.random.default_rng(9)
    locked = {2: 150.0, 3: -80.0}
    lo, hi = LO.copy(), HI.copy()
    for leg, force in locked.items():
        lo[leg] = hi[leg] = force
    al = ForceAllocator(spec=AllocationSpec(objective="preload", preload=10.0, failed=locked))
    for parallel in (True, False):
        J = 0.1 * rng.normal(size=(4, 3))
        if parallel:
            J[1] = -0.7 * J[0]
        f0 = np.r_[rng.uniform(200.0, 1000.0, 2), locked[2], locked[3]]
        tau = J.T @ f0
        assert feasible(J, tau, lo, hi)
        res = al.solve_jacobian(J, tau)
        if parallel:
            _check_singular_or_infeasible(res, J, tau, True, lo, hi, (0, 1))
        else:  # J^T restricted to legs 0, 1 has full column rank: f0 is the only solution
            assert res.status is AllocationStatus.OPTIMAL
            np.testing.assert_allclose(res.forces, f0, rtol=1e-9)
