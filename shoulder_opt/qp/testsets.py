"""Loader for the Maros-Meszaros ``.mat`` test problems (qpbenchmark / OSQP benchmark format).

Each file holds ``P, q, r, A, l, u, n, m`` for ``min 0.5 x'Px + q'x + r  s.t.  l <= A x <= u``
with infinite bounds stored as ``+-1e20`` (or ``inf``). :func:`load_maros_meszaros` maps
``|v| >= 1e20`` to ``inf`` and splits the rows into this layer's form: rows with ``l == u``
become equalities ``A x = b``; single-entry rows ``x_j`` (coefficient 1, first such row of
variable ``j``) become bounds ``lb/ub``; the rest stay two-sided rows of ``C``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Dict, Tuple, Union

import numpy as np
import scipy.io
import scipy.sparse as sp

from shoulder_opt.errors import ProblemError
from shoulder_opt.qp.problem import QuadraticProgram

#: magnitude from which a stored bound means "infinite"
MM_INFINITY = 1e20


def load_maros_meszaros(path: Union[str, Path], split: bool = True
                        ) -> Tuple[QuadraticProgram, float]:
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
    if not split:
        return QuadraticProgram(P, q, C=A.tocsc(), l=l, u=u), r
    is_eq = l == u
    counts = np.diff(A.indptr)
    lb, ub = np.full(n, -np.inf), np.full(n, np.inf)
    box = np.zeros(A.shape[0], dtype=bool)
    seen = np.zeros(n, dtype=bool)
    for i in np.flatnonzero((counts == 1) & ~is_eq):
        j = A.indices[A.indptr[i]]
        if A.data[A.indptr[i]] == 1.0 and not seen[j]:
            seen[j] = True
            box[i] = True
            lb[j], ub[j] = l[i], u[i]
    ineq = ~is_eq & ~box
    kwargs: Dict[str, object] = {}
    if is_eq.any():
        kwargs.update(A=A[is_eq].tocsc(), b=l[is_eq])
    if ineq.any():
        kwargs.update(C=A[ineq].tocsc(), l=l[ineq], u=u[ineq])
    if box.any():
        kwargs.update(lb=lb, ub=ub)
    return QuadraticProgram(P, q, **kwargs), r


def reference_objectives(directory: Union[str, Path]) -> Dict[str, dict]:
    """``reference_objectives.json`` of a test-set directory (name -> {n, m, objective})."""
    with open(Path(directory) / "reference_objectives.json", encoding="utf-8") as fh:
        return json.load(fh)
