"""Loader for the Maros-Meszaros ``.mat`` test problems (qpbenchmark / OSQP benchmark format).

Each file holds ``P, q, r, A, l, u, n, m`` for ``min 0.5 x'Px + q'x + r  s.t.  l <= A x <= u``
with infinite bounds stored as ``+-1e20`` (or ``inf``). The files come from ``sif2mat.m`` of
proxqp_benchmark, which writes ``A = [C; I]``: :func:`load_maros_meszaros` splits them as
qpbenchmark does. ``|v| >= 9e19`` means infinite; the last ``n`` rows (the identity) are the
bounds ``lb/ub``; of the other rows, those with ``u - l < 1e-10`` become equalities ``A x = u``
and the rest stay two-sided rows of ``C``. A file whose last ``n`` rows are not the identity
keeps every row in ``C``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import scipy.io
import scipy.sparse as sp

from shoulder_opt.errors import ProblemError
from shoulder_opt.qp.problem import Matrix, QuadraticProgram

#: magnitude from which a stored bound means "infinite" (qpbenchmark's threshold)
MM_INFINITY = 9e19
#: rows with ``u - l`` below this are equalities (qpbenchmark's threshold)
EQUALITY_GAP = 1e-10


def load_maros_meszaros(path: str | Path, split: bool = True) -> tuple[QuadraticProgram, float]:
    """Problem and constant objective term ``r`` of one ``.mat`` file.

    With ``split=False`` every row stays in ``C`` (``l <= C x <= u``).
    The reference objective of the file is ``problem.objective(x) + r``.
    """
    try:
        data = scipy.io.loadmat(str(path))
    except (OSError, ValueError) as exc:
        raise ProblemError(f"cannot read Maros-Meszaros file {path}: {exc}") from exc
    P = sp.csc_matrix(data["P"], dtype=np.float64)
    q = np.asarray(data["q"], dtype=np.float64).reshape(-1)
    r = float(np.asarray(data.get("r", 0.0)).reshape(-1)[0]) if "r" in data else 0.0
    A = sp.csr_matrix(data["A"], dtype=np.float64)
    l = np.asarray(data["l"], dtype=np.float64).reshape(-1)
    u = np.asarray(data["u"], dtype=np.float64).reshape(-1)
    l[l <= -MM_INFINITY] = -np.inf
    u[u >= MM_INFINITY] = np.inf
    n = P.shape[0]
    m = A.shape[0]
    box_rows = A[m - n :] if m >= n else None
    if not split or box_rows is None or (box_rows != sp.eye(n, format="csr")).nnz:
        return QuadraticProgram(P, q, C=A.tocsc(), l=l, u=u), r
    lb, ub = l[m - n :], u[m - n :]
    Cm, lc, uc = A[: m - n], l[: m - n], u[: m - n]
    is_eq = (uc - lc) < EQUALITY_GAP
    A_eq: Matrix | None = None
    b_eq: np.ndarray | None = None
    C_in: Matrix | None = None
    l_in: np.ndarray | None = None
    u_in: np.ndarray | None = None
    if is_eq.any():
        A_eq, b_eq = Cm[is_eq].tocsc(), uc[is_eq]
    if (~is_eq).any():
        C_in, l_in, u_in = Cm[~is_eq].tocsc(), lc[~is_eq], uc[~is_eq]
    return QuadraticProgram(P, q, A=A_eq, b=b_eq, C=C_in, l=l_in, u=u_in, lb=lb, ub=ub), r


def reference_objectives(directory: str | Path) -> dict[str, dict]:
    """``reference_objectives.json`` of a test-set directory (name -> {n, m, objective})."""
    with open(Path(directory) / "reference_objectives.json", encoding="utf-8") as fh:
        return json.load(fh)
