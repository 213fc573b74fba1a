"""Common settings on every backend; user errors vs solver failures at setup."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from qp_cases import CANNOT_MEET, rand_pd, reference, solvers

from shoulder_opt.errors import SolverError
from shoulder_opt.qp import (
    QPStatus,
    QuadraticProgram,
    SolverSetupError,
    make_solver,
    solve,
)
from shoulder_opt.qp.backends.base import LIMIT_SETTINGS
from shoulder_opt.qp.registry import DEFAULT_TIME_LIMIT, resolve, translate_settings

#: a valid value of each common setting (loose enough that every solver still converges)
COMMON = {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iter": 10_000, "time_limit": 10.0, "verbose": False}


def _small() -> QuadraticProgram:
    """Strictly convex, equality + two-sided rows + box, feasible around x0."""
    rng = np.random.default_rng(12)
    n = 5
    x0 = rng.uniform(-0.3, 0.3, n)
    A = np.ones((1, n))
    C = rng.standard_normal((3, n))
    return QuadraticProgram(
        rand_pd(rng, n),
        rng.standard_normal(n),
        A=A,
        b=A @ x0,
        C=C,
        l=C @ x0 - 0.2,
        u=C @ x0 + 0.2,
        lb=x0 - 0.5,
        ub=x0 + 0.5,
    )


def _hard() -> QuadraticProgram:
    """A QP no solver finishes in one iteration (many active constraints)."""
    rng = np.random.default_rng(0)
    n, m = 8, 6
    M = rng.standard_normal((n, n))
    return QuadraticProgram(
        M @ M.T + np.eye(n),
        10 * rng.standard_normal(n),
        C=rng.standard_normal((m, n)),
        l=-np.ones(m),
        u=np.ones(m),
        lb=-0.3 * np.ones(n),
        ub=0.3 * np.ones(n),
    )


@pytest.mark.parametrize("setting", list(COMMON) + ["verbose_true"])
@pytest.mark.parametrize("solver", solvers())
def test_every_common_setting_on_every_backend(solver, setting):
    """Regression (casadi:osqp + time_limit raised at setup): each common setting is either
    translated to a name the solver accepts or dropped with a RuntimeWarning, and the solve
    succeeds (checked against the independent reference)."""
    key, val = ("verbose", True) if setting == "verbose_true" else (setting, COMMON[setting])
    prob = _small()
    _, backend = resolve(solver)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sol = solve(prob, solver, **{key: val})
    dropped = [w for w in caught if issubclass(w.category, RuntimeWarning) and "does not support" in str(w.message)]
    # the contract tolerances go to every backend; only unsupported limits are dropped
    assert bool(dropped) is (key in LIMIT_SETTINGS and key not in backend.supported), [str(w.message) for w in caught]
    if solver in CANNOT_MEET and not sol.found:
        assert sol.status is QPStatus.SOLVED_INACCURATE and sol.x is not None, sol.status
        return
    assert sol.found and sol.status is QPStatus.SOLVED, (sol.status, sol.info)
    x_ref, _ = reference(prob)
    np.testing.assert_allclose(sol.x, x_ref, atol=1e-2)  # default accuracy of the loosest
    assert sol.primal_residual <= 1e-2


@pytest.mark.parametrize("solver", solvers())
def test_max_iter_is_honoured(solver):
    """The translated iteration limit reaches the solver: one iteration cannot solve _hard."""
    _, backend = resolve(solver)
    if "max_iter" not in backend.supported:
        pytest.skip(f"{solver} has no iteration limit")
    ref = solve(_hard(), solver)
    assert ref.found, ref.status
    sol = solve(_hard(), solver, max_iter=1)
    assert not sol.found and sol.x is None
    # qpsolvers only reports found=False (no status): error; the others say max_iter
    expected = {QPStatus.MAX_ITER, QPStatus.ERROR} if solver.startswith("qpsolvers:") else {QPStatus.MAX_ITER}
    assert sol.status in expected, (sol.status, sol.info)


#: qpsolvers wrappers that silently ignore unknown keyword arguments
_IGNORES_UNKNOWN = {"qpsolvers:highs", "qpsolvers:piqp"}


@pytest.mark.parametrize("solver", solvers())
def test_unknown_passthrough_setting_is_a_user_error(solver):
    if resolve(solver)[0] in _IGNORES_UNKNOWN:
        pytest.skip("the qpsolvers wrapper ignores unknown keyword arguments")
    prob = _small()
    for call in (solve, make_solver):
        with pytest.raises(SolverError, match="not_a_setting") as info:
            call(prob, solver, not_a_setting=3)
        assert not isinstance(info.value, SolverSetupError)


def _nonconvex() -> QuadraticProgram:
    """Valid data (box-bounded, so bounded below) with an indefinite P: OSQP refuses to set up."""
    return QuadraticProgram(
        np.diag([1.0, -1.0]), np.zeros(2), C=np.ones((1, 2)), l=[-1.0], u=[1.0], lb=-np.ones(2), ub=np.ones(2)
    )


def test_setup_failure_on_valid_data_is_a_status():
    """osqp rejects a non-convex P at setup: solve() returns status=error (never raises), with
    the reason in info; make_solver raises SolverSetupError (a SolverError)."""
    for settings in ({}, {"eps_abs": 1e-6, "polishing": True}):  # accepted settings either way
        sol = solve(_nonconvex(), "osqp", **settings)
        assert sol.status == QPStatus.NON_CONVEX and not sol.found and sol.x is None
        assert isinstance(sol.info, SolverSetupError) and "NONCVX" in str(sol.info)
        assert sol.solver == "osqp" and sol.primal_residual == np.inf
        with pytest.raises(SolverSetupError, match="NONCVX"):
            make_solver(_nonconvex(), "osqp", **settings)


@pytest.mark.parametrize("solver", solvers())
def test_solve_never_raises_on_valid_nonconvex_data(solver):
    """Whatever a backend makes of an indefinite P, solve() answers with a status."""
    sol = solve(_nonconvex(), solver)
    assert isinstance(sol.status, QPStatus)
    if sol.found:  # a KKT point is all a convex solver can promise here
        assert sol.primal_residual <= 1e-3


@pytest.mark.parametrize("solver", solvers())
def test_default_time_limit_reaches_every_solver_that_has_one(solver):
    """Bounded worst case: without a caller's ``time_limit`` the layer sends DEFAULT_TIME_LIMIT to
    every backend that supports one (translated to the solver's own name), and the caller's value
    wins; a backend without one gets none."""
    _, backend = resolve(solver)
    default = translate_settings(solver, backend, {})[0]
    given = translate_settings(solver, backend, {"time_limit": 0.5})[0] if "time_limit" in backend.supported else {}
    if "time_limit" not in backend.supported:
        assert not [k for k in _leaves(default) if "time" in k.lower()], default
        return
    d, g = _leaves(default), _leaves(given)
    changed = {k: (d.get(k), g.get(k)) for k in set(d) | set(g) if d.get(k) != g.get(k)}
    assert changed, f"{solver}: time_limit does not reach the translated settings"
    assert set(changed.values()) == {(DEFAULT_TIME_LIMIT, 0.5)}, changed
    sol = solve(_small(), solver)  # the default limit leaves an ordinary solve alone
    if solver in CANNOT_MEET:  # casadi:proxqp: solved by ProxQP, its duality gap misses the contract
        assert sol.status is QPStatus.SOLVED_INACCURATE and sol.x is not None, sol.status
    else:
        assert sol.found, sol.status


def _leaves(settings: dict, prefix: str = "") -> dict:
    """Nested settings dicts flattened to ``{"outer.inner": value}``."""
    out: dict = {}
    for key, value in settings.items():
        if isinstance(value, dict):
            out.update(_leaves(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out
