"""The small Maros-Meszaros subset in ``shared/qp_testsets/maros_meszaros/`` as a problem set.

Each ``.mat`` file holds ``P, q, r, A, l, u`` for ``min 1/2 x'Px + q'x + r s.t. l <= A x <= u``;
bounds of magnitude >= 1e20 mean infinity. The files are read where they are (never copied);
``reference_objectives.json`` gives the optimal objectives (including ``r``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import scipy.io
import scipy.sparse as sp

from shoulder_opt.bench.problemset import BenchProblem, ProblemSet
from shoulder_opt.errors import InputError
from shoulder_opt.qp import QuadraticProgram

ENV_VAR = "SHOULDER_OPT_MAROS_MESZAROS"


def default_directory() -> Path | None:
    """``$SHOULDER_OPT_MAROS_MESZAROS``, else ``../shared/qp_testsets/maros_meszaros`` beside the
    checkout or the working directory; None when none exists."""
    candidates = []
    if os.environ.get(ENV_VAR):
        candidates.append(Path(os.environ[ENV_VAR]))
    here = Path(__file__).resolve()
    candidates += [here.parents[3] / "shared" / "qp_testsets" / "maros_meszaros",
                   Path.cwd().parent / "shared" / "qp_testsets" / "maros_meszaros"]
    return next((c for c in candidates if (c / "reference_objectives.json").is_file()), None)


def load_maros_meszaros_problem(path) -> tuple[QuadraticProgram, float]:
    """One ``.mat`` file -> ``(QuadraticProgram, r)`` with ``r`` the constant objective offset."""
    m = scipy.io.loadmat(str(path))
    n = int(np.asarray(m["n"]).ravel()[0])
    P = sp.csc_matrix(m["P"], dtype=float)
    P = sp.csc_matrix((P + P.T) * 0.5)  # the files store P symmetric up to round-off
    q = np.asarray(m["q"], dtype=float).ravel()
    A = sp.csc_matrix(m["A"], dtype=float)
    l = np.asarray(m["l"], dtype=float).ravel()
    u = np.asarray(m["u"], dtype=float).ravel()
    l[l <= -1e20] = -np.inf
    u[u >= 1e20] = np.inf
    r = float(np.asarray(m.get("r", 0.0)).ravel()[0]) if "r" in m else 0.0
    if P.shape != (n, n) or A.shape[1] != n:
        raise InputError(f"{path}: inconsistent shapes P {P.shape}, A {A.shape}, n {n}")
    return QuadraticProgram(P, q, C=A, l=l, u=u), r


def load_maros_meszaros(directory=None) -> ProblemSet:
    """All problems with a reference objective, one sequence each (cold-start only)."""
    directory = Path(directory) if directory is not None else default_directory()
    if directory is None or not (directory / "reference_objectives.json").is_file():
        raise InputError(f"Maros-Meszaros test set not found (looked for reference_objectives.json); set ${ENV_VAR}")
    refs = json.loads((directory / "reference_objectives.json").read_text())
    problems = []
    for name in sorted(refs):
        path = directory / f"{name}.mat"
        if not path.is_file():
            continue
        qp, r = load_maros_meszaros_problem(path)
        problems.append(BenchProblem(name, name, 0, qp, {"objective_reference": refs[name]["objective"], "r": r}))
    return ProblemSet("maros_meszaros", tuple(problems),
                      "Small Maros-Meszaros subset (qpbenchmark's distribution), cold start: the external yardstick.",
                      "shoulder_opt.bench.maros", None)
