"""Maros-Meszaros subset (problems nobody here wrote) against the reference objectives and
qpbenchmark's high-accuracy success rates.

The success rates are qpbenchmark's own results on these 25 problems (high accuracy: primal
residual, dual residual and duality gap below 1e-9): proxqp 92 %, piqp 96 %, daqp 92 %,
clarabel 92 %, osqp 80 %. At ``eps_abs=1e-9, eps_rel=0`` the layer's ``found`` is exactly that
test, so the rate of ``found`` must be within two problems of it. The sweep of the ProxQP routes
takes ~5 s each: it runs with ``SHOULDER_OPT_SLOW=1`` (the ``maros`` benchmark set runs it too).
"""

from __future__ import annotations

import os
import warnings

import pytest
from qp_cases import contract_met

from shoulder_opt.bench.maros import default_directory
from shoulder_opt.qp import QPStatus, solve
from shoulder_opt.qp.testsets import load_maros_meszaros, reference_objectives

MM_DIR = default_directory()
REFS = reference_objectives(MM_DIR) if MM_DIR is not None else {}
SLOW = os.environ.get("SHOULDER_OPT_SLOW") == "1"

#: qpbenchmark's high-accuracy success rate [%] on these 25 problems
QPBENCHMARK_RATE = {
    "proxqp": 92,
    "proxqp_sparse": 92,
    "qpsolvers:piqp": 96,
    "qpsolvers:daqp": 92,
    "qpsolvers:clarabel": 92,
    "osqp": 80,
}
SLOW_SOLVERS = {"proxqp", "proxqp_sparse"}
#: high accuracy as qpbenchmark asks it (the layer translates it to each solver)
HIGH = dict(eps_abs=1e-9, eps_rel=0.0)


def _need_set() -> None:
    if MM_DIR is None:
        pytest.skip(
            "Maros-Meszaros set not found (../shared/qp_testsets/maros_meszaros or SHOULDER_OPT_MAROS_MESZAROS)"
        )


@pytest.mark.parametrize("solver", sorted(QPBENCHMARK_RATE))
def test_high_accuracy_success_rate_matches_qpbenchmark(solver):
    _need_set()
    if solver in SLOW_SOLVERS and not SLOW:
        pytest.skip("slow sweep (~5 s): SHOULDER_OPT_SLOW=1")
    found = 0
    for name in sorted(REFS):
        prob, r = load_maros_meszaros(MM_DIR / f"{name}.mat")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = solve(prob, solver, **HIGH)
        # found is the contract, checked independently; a miss keeps x only as solved_inaccurate
        if sol.found:
            assert contract_met(prob, sol, 1e-9, 0.0), name
        assert (sol.x is not None) is (sol.status in (QPStatus.SOLVED, QPStatus.SOLVED_INACCURATE))
        if sol.found:
            ref = REFS[name]["objective"]
            assert abs(sol.objective + r - ref) <= 1e-5 * max(1.0, abs(ref)), (name, ref)
            found += 1
    tolerance = 2 * 100 / len(REFS)  # two problems
    assert abs(100 * found / len(REFS) - QPBENCHMARK_RATE[solver]) <= tolerance + 1e-9, found


@pytest.mark.parametrize("solver", ["proxqp", "proxqp_sparse"])
@pytest.mark.parametrize("name", ["QSHARE2B", "QSCAGR7"])
def test_proxqp_chunks_keep_proxsuites_answer(name, solver):
    """The layer runs ProxQP in chunks (its time limit, docs/qp.md); with 10 inner steps allowed
    per outer iteration ProxSuite ended these "solved" with duals of the wrong sign (1.8e2 off on
    QSHARE2B) and the contract reported solved_inaccurate. One uncut ProxSuite call solves both
    at the layer's default contract; the chunked handle must give the same (the reference
    objective, the contract checked here again)."""
    _need_set()
    prob, r = load_maros_meszaros(MM_DIR / f"{name}.mat")
    sol = solve(prob, solver, time_limit=10.0)
    assert sol.status is QPStatus.SOLVED, (sol.status, sol.dual_residual)
    assert contract_met(prob, sol, 1e-6, 1e-6)
    ref = REFS[name]["objective"]
    assert abs(sol.objective + r - ref) <= 1e-4 * max(1.0, abs(ref)), (sol.objective + r, ref)


@pytest.mark.parametrize("name", ["HS21", "QAFIRO", "DUALC1"])
def test_split_loader_matches_unsplit_and_reference(name):
    """qpbenchmark's split (last n rows = bounds, u - l < 1e-10 = equalities) describes the same
    problem as the file's rows kept whole: the same optimum, the reference objective."""
    _need_set()
    split, r = load_maros_meszaros(MM_DIR / f"{name}.mat")
    whole, _ = load_maros_meszaros(MM_DIR / f"{name}.mat", split=False)
    assert split.lb is not None and split.n_in + split.n_eq + split.n == whole.n_in
    a = solve(split, "clarabel", eps_abs=1e-9, eps_rel=1e-9)
    b = solve(whole, "clarabel", eps_abs=1e-9, eps_rel=1e-9)
    assert a.found and b.found
    ref = REFS[name]["objective"]
    assert a.objective + r == pytest.approx(ref, rel=1e-6, abs=1e-6)
    assert a.objective == pytest.approx(b.objective, rel=1e-7, abs=1e-7)
