"""Maros-Meszaros subset against the reference objectives (problems nobody here wrote)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from shoulder_opt.qp import solve
from shoulder_opt.qp.testsets import load_maros_meszaros, reference_objectives


_SUB = Path("shared") / "qp_testsets" / "maros_meszaros"


def _directory():
    """``<repo>/../shared/...``, else ``$SHOULDER_OPT_MAROS_MESZAROS``, else the first
    ``shared/...`` found further up (a git worktree may sit one level deeper)."""
    repo = Path(__file__).resolve().parents[1]
    if (repo.parent / _SUB).is_dir():
        return repo.parent / _SUB
    env = os.environ.get("SHOULDER_OPT_MAROS_MESZAROS")
    if env and Path(env).is_dir():
        return Path(env)
    for parent in repo.parents[1:]:
        if (parent / _SUB).is_dir():
            return parent / _SUB
    return None


MM_DIR = _directory()
REFS = reference_objectives(MM_DIR) if MM_DIR is not None else {}
NAMES = sorted(REFS) if REFS else ["<missing>"]

#: high-accuracy settings per solver (common names plus solver-specific pass-through)
SETTINGS = {
    "osqp": dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=200_000, polishing=True),
    # tight infeasibility tolerances: at the default 1e-4 ProxQP sparse wrongly declares
    # QSHARE2B primal infeasible
    "proxqp": dict(eps_abs=1e-9, eps_rel=0.0, max_iter=100_000, check_duality_gap=True,
                   eps_primal_inf=1e-12, eps_dual_inf=1e-12),
    "proxqp_sparse": dict(eps_abs=1e-9, eps_rel=0.0, max_iter=100_000,
                          check_duality_gap=True, eps_primal_inf=1e-12, eps_dual_inf=1e-12),
    "clarabel": dict(eps_abs=1e-10, eps_rel=1e-10),
}

#: (solver, problem) pairs a solver genuinely cannot do to 1e-5 here, with the reason
HARD = {
    ("osqp", "QSCAGR7"): "OSQP hits max_iter (400k, eps 1e-7..1e-9, polished): badly scaled "
                         "(objective 2.7e7)",
    ("osqp", "QSHARE2B"): "OSQP hits max_iter (400k, eps 1e-7..1e-9, polished); known hard "
                          "for first-order methods",
}


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("solver", sorted(SETTINGS))
def test_reference_objective(solver, name):
    if MM_DIR is None:
        pytest.skip("Maros-Meszaros set not found (../shared/qp_testsets/maros_meszaros or "
                    "SHOULDER_OPT_MAROS_MESZAROS)")
    if (solver, name) in HARD:
        pytest.xfail(HARD[(solver, name)])
    prob, r = load_maros_meszaros(MM_DIR / f"{name}.mat")
    assert prob.n == REFS[name]["n"]
    assert prob.n_eq + prob.n_in + (prob.n if prob.lb is not None else 0) >= 0
    sol = solve(prob, solver, **SETTINGS[solver])
    assert sol.found, f"{solver} on {name}: {sol.status}"
    ref = REFS[name]["objective"]
    assert abs(sol.objective + r - ref) <= 1e-5 * max(1.0, abs(ref)), (sol.objective + r, ref)
    assert sol.primal_residual <= 1e-5 * max(1.0, abs(ref))


@pytest.mark.parametrize("name", ["HS21", "QAFIRO"])
def test_unsplit_loader_gives_same_objective(name):
    if MM_DIR is None:
        pytest.skip("Maros-Meszaros set not found")
    split, r = load_maros_meszaros(MM_DIR / f"{name}.mat")
    whole, _ = load_maros_meszaros(MM_DIR / f"{name}.mat", split=False)
    a = solve(split, "clarabel", **SETTINGS["clarabel"])
    b = solve(whole, "clarabel", **SETTINGS["clarabel"])
    assert a.objective == pytest.approx(b.objective, rel=1e-7, abs=1e-7)
