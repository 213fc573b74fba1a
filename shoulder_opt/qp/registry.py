"""Dispatch table of QP backends, name resolution and settings translation.

Names: ``osqp``, ``proxqp`` (ProxSuite dense), ``proxqp_sparse`` (native backends);
``qpsolvers:<name>`` for every solver qpsolvers finds installed; ``casadi:<plugin>`` for the
working CasADi conic plugins. A plain qpsolvers name (``daqp``, ``piqp``, ``clarabel``,
``quadprog``, ``highs``) is an alias of ``qpsolvers:<name>`` when no native backend has it.

Common settings: the accuracy contract ``eps_abs``, ``eps_rel``, ``eps_gap_abs``, ``eps_gap_rel``
(:mod:`shoulder_opt.qp.contract`; defaults ``1e-6, 1e-6, eps_abs, eps_rel``), and ``max_iter``,
``time_limit`` [s] (default :data:`~shoulder_opt.qp.backends.base.DEFAULT_TIME_LIMIT` = 10 s for
every solver that has one, ProxQP's enforced by the layer: a bounded worst case), ``verbose``.
The contract is translated fully to every solver's own
tolerances (docs/qp.md has the table) and checked by the layer after every solve, whatever the
solver can be told; a limit setting the solver does not support is dropped with a
:class:`RuntimeWarning`. Every other keyword passes through to the solver unchanged (and wins
over the translated value of the same name).

Setup failures are split into user errors and solver failures:

* user errors raise from both :func:`make_solver` and :func:`solve`: an unknown solver
  (:class:`SolverNotFound`), a malformed problem (:class:`ProblemError`), and a pass-through
  setting the solver rejects (unknown name or bad value: :class:`SolverError`). A setting
  counts as rejected when the solver also fails to set up a trivial 1-variable QP with the same
  settings. (qpsolvers' HiGHS and PIQP wrappers ignore unknown names silently.)
* a solver that fails to set up a valid problem with accepted settings (e.g. OSQP refusing a
  non-convex ``P``) is a solver failure: :func:`solve` returns ``status=error``, ``found=False``
  with the exception in ``info``; :func:`make_solver` (which has no handle to return) raises
  :class:`SolverSetupError`, a :class:`SolverError`.
"""

from __future__ import annotations

import importlib
import math
import time
import warnings
from typing import Any

import numpy as np

from shoulder_opt._validation import as_integer
from shoulder_opt.errors import ProblemError, QPError, SolverError, SolverNotFound
from shoulder_opt.qp.backends.base import COMMON_SETTINGS, DEFAULT_TIME_LIMIT, LIMIT_SETTINGS, Backend
from shoulder_opt.qp.contract import Accuracy, is_convex
from shoulder_opt.qp.parametric import ParametricSolver
from shoulder_opt.qp.problem import QuadraticProgram
from shoulder_opt.qp.solution import QPSolution, QPStatus, failed


class SolverSetupError(SolverError):
    """The solver failed to set up a valid problem with settings it accepts (a solver failure).

    :func:`solve` turns it into a ``status=error`` solution; ``solver`` is the backend name.
    """

    def __init__(self, message: str, solver: str = "") -> None:
        super().__init__(message)
        self.solver = solver


_MODULES = ("osqp_backend", "proxqp_backend", "qpsolvers_backend", "casadi_backend")

#: name -> extra that installs it (for the SolverNotFound message)
_EXTRAS = {name: "pip install shoulder_opt[solvers]" for name in ("daqp", "piqp", "clarabel", "quadprog", "highs")}
_EXTRAS.update(
    {
        "osqp": "pip install osqp",
        "proxqp": "pip install proxsuite",
        "proxqp_sparse": "pip install proxsuite",
        "casadi": "pip install casadi",
    }
)

_TABLE: dict[str, Backend] = {}
_ALIASES: dict[str, str] = {}
#: backend modules that failed to import, with the reason
IMPORT_ERRORS: dict[str, str] = {}


def _load() -> None:
    for module in _MODULES:
        try:
            mod = importlib.import_module(f"shoulder_opt.qp.backends.{module}")
        except Exception as exc:  # noqa: BLE001 - a broken solver install just drops out
            IMPORT_ERRORS[module] = f"{type(exc).__name__}: {exc}"
            continue
        _TABLE.update(mod.BACKENDS)
    for name in list(_TABLE):
        if name.startswith("qpsolvers:"):
            plain = name.split(":", 1)[1]
            if plain not in _TABLE:
                _ALIASES[plain] = name


_load()


def available_solvers() -> list[str]:
    """Names of the installed backends (qualified names; aliases are not repeated)."""
    return list(_TABLE)


def resolve(name: str) -> tuple[str, Backend]:
    """Canonical name and :class:`Backend` of ``name``; :class:`SolverNotFound` if unknown."""
    if not isinstance(name, str):
        raise SolverNotFound(f"solver name must be a string, got {type(name).__name__}")
    key = name.strip().lower()
    key = _ALIASES.get(key, key)
    backend = _TABLE.get(key)
    if backend is None:
        base = key.split(":", 1)[-1]
        hint = _EXTRAS.get(base) or _EXTRAS.get(key.split(":", 1)[0])
        extra = f"; to install it: {hint}" if hint else ""
        raise SolverNotFound(
            f"QP solver {name!r} is unknown or not installed{extra}. Installed: "
            f"{', '.join(available_solvers())} (aliases: {', '.join(sorted(_ALIASES))}). "
            f"Extra solvers daqp/piqp/clarabel/quadprog/highspy: "
            f"pip install shoulder_opt[solvers]"
        )
    return key, backend


def _check_limits(limits: dict[str, Any]) -> None:
    """``max_iter`` a positive integer, ``time_limit`` a positive finite number [s], ``verbose`` a bool."""
    it, tl, verbose = limits.get("max_iter"), limits.get("time_limit"), limits.get("verbose")
    if it is not None:
        as_integer(it, "max_iter", 1, error=ProblemError)
    if tl is not None:
        ok = not isinstance(tl, bool) and isinstance(tl, (int, float, np.integer, np.floating))
        if not (ok and math.isfinite(tl) and tl > 0):
            raise ProblemError(f"time_limit must be a positive finite number [s], got {tl!r}")
    if verbose is not None and not isinstance(verbose, (bool, np.bool_)):
        raise ProblemError(f"verbose must be True or False, got {verbose!r}")


def translate_settings(name: str, backend: Backend, settings: dict[str, Any]) -> tuple[dict[str, Any], Accuracy]:
    """Solver-specific settings and the :class:`Accuracy` contract of common + pass-through keywords."""
    accuracy = Accuracy.from_settings(settings)
    limits = {k: v for k, v in settings.items() if k in LIMIT_SETTINGS and v is not None}
    _check_limits(limits)
    dropped = [k for k in limits if k not in backend.supported]
    if dropped:
        warnings.warn(
            f"QP solver {name!r} does not support setting(s) {dropped}; ignored", RuntimeWarning, stacklevel=3
        )
    common: dict[str, Any] = {
        "eps_abs": accuracy.eps_abs,
        "eps_rel": accuracy.eps_rel,
        "eps_gap_abs": accuracy.eps_gap_abs,
        "eps_gap_rel": accuracy.eps_gap_rel,
    }
    common.update({k: v for k, v in limits.items() if k in backend.supported})
    if "time_limit" in backend.supported and "time_limit" not in common:
        common["time_limit"] = DEFAULT_TIME_LIMIT
    out = backend.translate(common)
    for key, value in settings.items():
        if key not in COMMON_SETTINGS:
            if isinstance(value, dict) and isinstance(out.get(key), dict):
                out[key] = {**out[key], **value}
            else:
                out[key] = value
    return out, accuracy


def make_solver(problem: QuadraticProgram, solver: str = "osqp", **settings: Any) -> ParametricSolver:
    """Persistent handle on ``problem`` (see :class:`ParametricSolver`).

    Every solve of the handle is checked against the accuracy contract of ``settings``.
    Raises :class:`SolverNotFound` for an unknown solver, :class:`ProblemError` for a malformed
    problem and :class:`SolverError` when the solver rejects the problem or the settings.
    """
    name, backend = resolve(solver)
    if not isinstance(problem, QuadraticProgram):
        raise ProblemError(f"problem must be a QuadraticProgram, got {type(problem).__name__}")
    translated, accuracy = translate_settings(name, backend, settings)
    try:
        return backend.make(problem, translated, name, accuracy)
    except QPError:
        raise
    except Exception as exc:
        reason = f"{type(exc).__name__}: {exc}"
        rejected = _settings_rejected(name, backend, translated, accuracy)
        if rejected is not None:
            raise SolverError(
                f"{name}: setting(s) {sorted(translated)} rejected (the solver also fails to set "
                f"up a trivial QP with them): {type(rejected).__name__}: {rejected}"
            ) from exc
        raise SolverSetupError(f"{name}: setup failed on this problem: {reason}", name) from exc


#: 1-variable QP with every constraint kind, to tell rejected settings from solver failures
_PROBE = QuadraticProgram(
    np.eye(1), np.zeros(1), C=np.eye(1), l=-np.ones(1), u=np.ones(1), lb=-np.ones(1), ub=np.ones(1)
)


def _settings_rejected(
    name: str, backend: Backend, translated: dict[str, Any], accuracy: Accuracy
) -> BaseException | None:
    """The exception the solver raises setting up :data:`_PROBE` with ``translated``, or None."""
    if not translated:
        return None
    try:
        backend.make(_PROBE, translated, name, accuracy)
    except Exception as exc:  # noqa: BLE001
        return exc
    return None


def solve(problem: QuadraticProgram, solver: str = "osqp", **settings: Any) -> QPSolution:
    """Solve ``problem`` once with ``solver``; solver failures come back as a status.

    Raises only on user errors (unknown solver, malformed problem, rejected setting; see the
    module docstring); a setup failure of the solver itself gives ``status=error`` with the
    exception in ``info``, a ``P`` that is not positive semidefinite ``status=non_convex``.
    ``setup_time`` of the returned solution includes the solver setup.
    """
    t0 = time.perf_counter()
    try:
        handle = make_solver(problem, solver, **settings)
    except SolverSetupError as exc:
        status = QPStatus.ERROR if is_convex(problem.P) else QPStatus.NON_CONVEX
        return failed(status, exc.solver, problem, setup_time=time.perf_counter() - t0, info=exc)
    return handle.solve()
