"""Problem description of the QP layer.

A :class:`QuadraticProgram` is::

    minimise    1/2 x^T P x + q^T x
    subject to  A x  = b            (n_eq equality rows)
                l <= C x <= u       (n_in two-sided inequality rows)
                lb <= x <= ub       (box bounds on the n variables)

Matrices may be dense ``numpy`` arrays or ``scipy.sparse`` matrices; they are kept in the form
given (sparse ones are converted to canonical CSC). ``+-inf`` entries are allowed in ``l``, ``u``,
``lb`` and ``ub``; every other entry must be finite.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np
import scipy.sparse as sp

from shoulder_opt._validation import real_array
from shoulder_opt.errors import ProblemError

#: A dense 2-D array or a scipy.sparse matrix/array.
Matrix: TypeAlias = np.ndarray | sp.spmatrix | sp.sparray

#: Relative tolerance of the symmetry check on ``P``.
SYMMETRY_RTOL = 1e-9


def _shape_str(value: Any) -> str:
    shape = getattr(value, "shape", None)
    return str(shape) if shape is not None else f"(scalar {type(value).__name__})"


def _as_matrix(name: str, value: Any) -> Matrix:
    """Dense float64 2-D array (copied, read-only) or canonical float64 CSC matrix (copied; its
    ``data``, ``indices`` and ``indptr`` read-only)."""
    if sp.issparse(value):
        if value.dtype.kind not in "iuf":
            raise ProblemError(f"{name} must be a real matrix, got a sparse matrix of dtype {value.dtype}")
        mat = sp.csc_matrix(value, dtype=np.float64, copy=True)
        mat.sum_duplicates()
        mat.sort_indices()
        if not np.isfinite(mat.data).all():
            raise ProblemError(f"{name} (sparse, shape {mat.shape}) has non-finite entries")
        for arr in (mat.data, mat.indices, mat.indptr):  # the problem is a value, like its dense arrays
            arr.setflags(write=False)
        return mat
    arr = np.array(real_array(value, name, "(m, n)", "1", ProblemError), copy=True)
    if arr.ndim != 2:
        raise ProblemError(f"{name} must be 2-D, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ProblemError(f"{name} (shape {arr.shape}) has non-finite entries")
    arr.setflags(write=False)
    return arr


def _as_vector(name: str, value: Any, size: int, allow_inf: bool) -> np.ndarray:
    """Float64 1-D array of length ``size`` (copied, read-only); NaN never allowed."""
    arr = np.array(real_array(value, name, f"({size},)", "1", ProblemError), copy=True)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)
    if arr.shape != (size,):
        raise ProblemError(f"{name} must have shape ({size},), got shape {arr.shape}")
    if allow_inf:
        if np.isnan(arr).any():
            raise ProblemError(f"{name} (shape {arr.shape}) has NaN entries")
    elif not np.isfinite(arr).all():
        raise ProblemError(f"{name} (shape {arr.shape}) has non-finite entries")
    arr.setflags(write=False)
    return arr


def _check_infinite_sides(lo_name: str, up_name: str, lo: np.ndarray, up: np.ndarray) -> None:
    """A lower bound of +inf or an upper bound of -inf can never be met (-inf / +inf: no bound)."""
    bad = np.flatnonzero((lo == np.inf) | (up == -np.inf))
    if bad.size:
        raise ProblemError(
            f"{lo_name} = +inf or {up_name} = -inf (no x satisfies it; use -inf / +inf for 'no bound') "
            f"at {bad[:5].tolist()}"
        )


def _check_symmetric(P: Matrix) -> None:
    scale = max(1.0, float(abs(P).max()) if P.shape[0] else 1.0)
    if sp.issparse(P):
        diff = abs(P - P.T)
        asym = float(diff.max()) if diff.nnz else 0.0
    else:
        asym = float(np.abs(P - P.T).max()) if P.size else 0.0
    if asym > SYMMETRY_RTOL * scale:
        raise ProblemError(f"P (shape {P.shape}) is not symmetric: max |P - P^T| = {asym:.3g}")


@dataclass(frozen=True, eq=False)
class QuadraticProgram:
    """Convex QP ``min 1/2 x'Px + q'x  s.t.  Ax = b,  l <= Cx <= u,  lb <= x <= ub``.

    Parameters
    ----------
    P : (n, n) symmetric positive semidefinite matrix, dense or sparse.
    q : (n,) linear cost.
    A, b : (n_eq, n) matrix and (n_eq,) right-hand side of the equalities; both or neither.
    C : (n_in, n) inequality matrix; ``l``/``u`` (n_in,) default to ``-inf``/``+inf``.
    lb, ub : (n,) box bounds; a missing side defaults to ``-inf``/``+inf``.

    Validation happens on construction and raises :class:`~shoulder_opt.errors.ProblemError`
    naming the offending field and its shape. Vectors and dense matrices are stored as read-only
    float64 copies, sparse matrices as canonical CSC copies whose ``data``, ``indices`` and
    ``indptr`` are read-only (copies and pickles are built anew, read-only again).
    Convexity (P >= 0) is *not* checked: that is left to the solvers.
    """

    P: Matrix
    q: np.ndarray
    A: Matrix | None = None
    b: np.ndarray | None = None
    C: Matrix | None = None
    l: np.ndarray | None = None
    u: np.ndarray | None = None
    lb: np.ndarray | None = None
    ub: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.P is None:
            raise ProblemError("P is required (use a zero matrix for an LP)")
        P = _as_matrix("P", self.P)
        if P.shape[0] != P.shape[1]:
            raise ProblemError(f"P must be square, got shape {P.shape}")
        n = P.shape[0]
        if n == 0:  # one backend aborts the interpreter on it (casadi:qpoases), others raise or call it solved
            raise ProblemError("the problem has no variables (P is 0 x 0): there is nothing to solve")
        _check_symmetric(P)
        q = _as_vector("q", self.q, n, allow_inf=False)
        fields = {"P": P, "q": q}

        if (self.A is None) != (self.b is None):
            missing = "b" if self.b is None else "A"
            raise ProblemError(f"A and b go together: {missing} is missing")
        if self.A is not None:
            A = _as_matrix("A", self.A)
            if A.shape[1] != n:
                raise ProblemError(f"A must have {n} columns, got shape {A.shape}")
            fields["A"] = A
            fields["b"] = _as_vector("b", self.b, A.shape[0], allow_inf=False)

        if self.C is None:
            for name in ("l", "u"):
                if getattr(self, name) is not None:
                    raise ProblemError(f"{name} (shape {_shape_str(getattr(self, name))}) given without C")
        else:
            C = _as_matrix("C", self.C)
            if C.shape[1] != n:
                raise ProblemError(f"C must have {n} columns, got shape {C.shape}")
            m = C.shape[0]
            l = self.l if self.l is not None else np.full(m, -np.inf)
            u = self.u if self.u is not None else np.full(m, np.inf)
            fields.update(C=C, l=_as_vector("l", l, m, True), u=_as_vector("u", u, m, True))
            bad = np.flatnonzero(fields["l"] > fields["u"])
            if bad.size:
                raise ProblemError(f"l > u (shape ({m},)) at rows {bad[:5].tolist()}" + ("..." if bad.size > 5 else ""))
            _check_infinite_sides("l", "u", fields["l"], fields["u"])

        if self.lb is not None or self.ub is not None:
            lb = self.lb if self.lb is not None else np.full(n, -np.inf)
            ub = self.ub if self.ub is not None else np.full(n, np.inf)
            fields.update(lb=_as_vector("lb", lb, n, True), ub=_as_vector("ub", ub, n, True))
            bad = np.flatnonzero(fields["lb"] > fields["ub"])
            if bad.size:
                raise ProblemError(
                    f"lb > ub (shape ({n},)) at indices {bad[:5].tolist()}" + ("..." if bad.size > 5 else "")
                )
            _check_infinite_sides("lb", "ub", fields["lb"], fields["ub"])
        for key, value in fields.items():
            object.__setattr__(self, key, value)

    @property
    def n(self) -> int:
        """Number of variables."""
        return int(self.P.shape[0])

    @property
    def n_eq(self) -> int:
        """Number of equality rows (rows of A)."""
        return 0 if self.A is None else int(self.A.shape[0])

    @property
    def n_in(self) -> int:
        """Number of two-sided inequality rows (rows of C)."""
        return 0 if self.C is None else int(self.C.shape[0])

    @property
    def is_sparse(self) -> bool:
        """True when P is a scipy.sparse matrix."""
        return sp.issparse(self.P)

    def objective(self, x: Any) -> float:
        """Objective ``1/2 x'Px + q'x`` at ``x`` (n,)."""
        x = real_array(x, "x", f"({self.n},)", "1", ProblemError).reshape(-1)
        if x.shape != (self.n,) or not np.all(np.isfinite(x)):
            raise ProblemError(f"x must be {self.n} finite values, got shape {x.shape}")
        return float(0.5 * x @ (self.P @ x) + self.q @ x)

    def __reduce__(self) -> tuple[type[QuadraticProgram], tuple[Any, ...]]:
        # a pickled numpy array comes back writable: rebuild (validated, read-only)
        return QuadraticProgram, tuple(getattr(self, f.name) for f in dataclasses.fields(self))

    def replace(self, **changes: Any) -> QuadraticProgram:
        """Copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_sparse(self) -> QuadraticProgram:
        """Same problem with all matrices as CSC."""
        return self.replace(**{k: sp.csc_matrix(M) for k, M in self._matrices().items() if not sp.issparse(M)})

    def to_dense(self) -> QuadraticProgram:
        """Same problem with all matrices as dense arrays."""
        return self.replace(**{k: M.toarray() for k, M in self._matrices().items() if not isinstance(M, np.ndarray)})

    def _matrices(self) -> dict[str, Matrix]:
        return {k: M for k, M in (("P", self.P), ("A", self.A), ("C", self.C)) if M is not None}

    def __repr__(self) -> str:
        kind = "sparse" if self.is_sparse else "dense"
        box = self.lb is not None
        return f"QuadraticProgram(n={self.n}, n_eq={self.n_eq}, n_in={self.n_in}, box={box}, {kind})"
