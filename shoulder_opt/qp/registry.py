"""Dispatch table of QP backends, name resolution and settings translation.

Names: ``osqp``, ``proxqp`` (ProxSuite dense), ``proxqp_sparse`` (native backends);
``qpsolvers:<name>`` for every solver qpsolvers finds installed; ``casadi:<plugin>`` for the
working CasADi conic plugins. A plain qpsolvers name (``daqp``, ``piqp``, ``clarabel``,
``quadprog``, ``highs``) is an alias of ``qpsolvers:<name>`` when no native backend has it.

Common settings (``eps_abs``, ``eps_rel``, ``max_iter``, ``time_limit`` [s], ``verbose``) are
translated to each solver's own names; a common setting the solver does not support is dropped
with a :class:`RuntimeWarning`. Every other keyword passes through to the solver unchanged.
"""

from __future__ import annotations

import importlib
import warnings
from typing import Any, Dict, List, Tuple

from shoulder_opt.errors import QPError, SolverError, SolverNotFound
from shoulder_opt.qp.backends.base import COMMON_SETTINGS, Backend
from shoulder_opt.qp.parametric import ParametricSolver
from shoulder_opt.qp.problem import QuadraticProgram
from shoulder_opt.qp.solution import QPSolution

_MODULES = ("osqp_backend", "proxqp_backend", "qpsolvers_backend", "casadi_backend")

#: name -> extra that installs it (for the SolverNotFound message)
_EXTRAS = {name: "pip install shoulder_opt[solvers]"
           for name in ("daqp", "piqp", "clarabel", "quadprog", "highs")}
_EXTRAS.update({"osqp": "pip install osqp", "proxqp": "pip install proxsuite",
                "proxqp_sparse": "pip install proxsuite", "casadi": "pip install casadi"})

_TABLE: Dict[str, Backend] = {}
_ALIASES: Dict[str, str] = {}
#: backend modules that failed to import, with the reason
IMPORT_ERRORS: Dict[str, str] = {}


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


def available_solvers() -> List[str]:
    """Names of the installed backends (qualified names; aliases are not repeated)."""
    return list(_TABLE)


def resolve(name: str) -> Tuple[str, Backend]:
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


def translate_settings(name: str, backend: Backend, settings: Dict[str, Any]) -> Dict[str, Any]:
    """Solver-specific settings from common + pass-through keywords."""
    common = {k: v for k, v in settings.items() if k in COMMON_SETTINGS and v is not None}
    dropped = [k for k in common if k not in backend.supported]
    if dropped:
        warnings.warn(f"QP solver {name!r} does not support setting(s) {dropped}; ignored",
                      RuntimeWarning, stacklevel=3)
    out = backend.translate({k: v for k, v in common.items() if k in backend.supported})
    for key, value in settings.items():
        if key not in COMMON_SETTINGS:
            if isinstance(value, dict) and isinstance(out.get(key), dict):
                out[key] = {**out[key], **value}
            else:
                out[key] = value
    return out


def make_solver(problem: QuadraticProgram, solver: str = "osqp",
                **settings: Any) -> ParametricSolver:
    """Persistent handle on ``problem`` (see :class:`ParametricSolver`).

    Raises :class:`SolverNotFound` for an unknown solver, :class:`ProblemError` for a malformed
    problem and :class:`SolverError` when the solver rejects the problem or the settings.
    """
    name, backend = resolve(solver)
    if not isinstance(problem, QuadraticProgram):
        from shoulder_opt.errors import ProblemError
        raise ProblemError(f"problem must be a QuadraticProgram, got {type(problem).__name__}")
    translated = translate_settings(name, backend, settings)
    try:
        return backend.make(problem, translated, name)
    except QPError:
        raise
    except Exception as exc:  # noqa: BLE001 - foreign setup errors become SolverError
        raise SolverError(f"{name}: setup failed: {type(exc).__name__}: {exc}") from exc


def solve(problem: QuadraticProgram, solver: str = "osqp", **settings: Any) -> QPSolution:
    """Solve ``problem`` once with ``solver``; failures come back as a status, not exceptions.

    ``setup_time`` of the returned solution includes the solver setup.
    """
    handle = make_solver(problem, solver, **settings)
    return handle.solve()
