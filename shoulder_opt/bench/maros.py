"""The small Maros-Meszaros subset in ``shared/qp_testsets/maros_meszaros/`` as a problem set.

The files are read where they are (never copied) by :mod:`shoulder_opt.qp.testsets`;
``reference_objectives.json`` gives the optimal objectives (including the constant ``r``).
"""

from __future__ import annotations

import os
from pathlib import Path

from shoulder_opt.bench.problemset import BenchProblem, ProblemSet
from shoulder_opt.errors import InputError
from shoulder_opt.qp.testsets import load_maros_meszaros as load_problem
from shoulder_opt.qp.testsets import reference_objectives

ENV_VAR = "SHOULDER_OPT_MAROS_MESZAROS"


def default_directory() -> Path | None:
    """``$SHOULDER_OPT_MAROS_MESZAROS``, else ``shared/qp_testsets/maros_meszaros`` beside the
    checkout (or beside one of its parents, for a git worktree) or beside the working directory;
    None when none exists. InputError when the variable is set to a folder without the set (it
    fell through to another set silently)."""
    candidates = []
    if os.environ.get(ENV_VAR):
        named = Path(os.environ[ENV_VAR])
        if not (named / "reference_objectives.json").is_file():
            raise InputError(
                f"${ENV_VAR} is {str(named)!r}, which holds no Maros-Meszaros set (no reference_objectives.json); "
                "point it at the set's folder or unset it"
            )
        return named
    sub = Path("shared") / "qp_testsets" / "maros_meszaros"
    here = Path(__file__).resolve()
    candidates += [parent / sub for parent in here.parents[2:]]
    candidates.append(Path.cwd().parent / sub)
    return next((c for c in candidates if (c / "reference_objectives.json").is_file()), None)


def load_maros_meszaros(directory: str | Path | None = None) -> ProblemSet:
    """All problems with a reference objective, one sequence each (cold-start only)."""
    directory = Path(directory) if directory is not None else default_directory()
    if directory is None or not (directory / "reference_objectives.json").is_file():
        raise InputError(f"Maros-Meszaros test set not found (looked for reference_objectives.json); set ${ENV_VAR}")
    refs = reference_objectives(directory)
    problems = []
    for name in sorted(refs):
        path = directory / f"{name}.mat"
        if not path.is_file():
            continue
        qp, r = load_problem(path)  # equality rows -> A x = b, single-variable rows -> bounds
        problems.append(BenchProblem(name, name, 0, qp, {"objective_reference": refs[name]["objective"], "r": r}))
    return ProblemSet(
        "maros_meszaros",
        tuple(problems),
        "Small Maros-Meszaros subset (qpbenchmark's distribution), cold start: the external yardstick.",
        "shoulder_opt.bench.maros",
        None,
    )
