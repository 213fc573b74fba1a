"""Persistent solver handle: set up once, update values in place, solve warm started.

:class:`ParametricSolver` owns the bookkeeping shared by every backend: the fixed CSC sparsity
pattern of ``P``, ``A`` and ``C`` (chosen at setup), cheap shape/value checks in
:meth:`~ParametricSolver.update`, and a lazily materialised :class:`QuadraticProgram` snapshot
for the residuals of each :class:`~shoulder_opt.qp.solution.QPSolution`. Backends subclass it and
implement ``_setup``, ``_apply`` (push changed values into the solver), ``_solve`` and
``_warm_start``; ``_solve`` hands the solver's answer to :meth:`~ParametricSolver._finish`, which
checks it against the accuracy contract (:mod:`shoulder_opt.qp.contract`) with one compiled pass
over the handle's data. Convexity of ``P`` is tested at set-up and when ``update`` changes ``P``
(never per solve); a non-convex ``P`` makes ``solve`` return ``status=non_convex``.

Patterns: a sparse matrix keeps its stored entries (explicit zeros included; ``P``'s pattern is
symmetrised); a dense matrix reserves *every* entry. An update whose nonzeros fall outside the
pattern raises :class:`~shoulder_opt.errors.SolverError`. Arrays held by the handle are never
written in place (updates replace them), so earlier solutions keep valid problem data.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from shoulder_opt.errors import ProblemError, SolverError
from shoulder_opt.qp.contract import (
    Accuracy,
    is_convex,
    kkt_residuals,
    pack_structure,
    pack_vectors,
)
from shoulder_opt.qp.problem import SYMMETRY_RTOL, QuadraticProgram
from shoulder_opt.qp.solution import QPSolution, QPStatus, failed


class Pattern:
    """Fixed canonical CSC pattern (sorted, no duplicates) of an ``(m, n)`` matrix."""

    __slots__ = ("_T", "cols", "dense", "indices", "indptr", "keys", "nnz", "rows", "shape")

    def __init__(self, mat: Any, symmetric: bool = False) -> None:
        self.dense = not sp.issparse(mat)
        m, n = mat.shape
        if self.dense:
            mask = sp.csc_matrix(np.ones((m, n)))
        else:
            src = sp.csc_matrix(mat)
            mask = sp.csc_matrix((np.ones(src.nnz), src.indices, src.indptr), shape=(m, n))
            if symmetric:
                mask = sp.csc_matrix(mask + mask.T)
            mask.sort_indices()
        self.shape = (m, n)
        self.indices = mask.indices.astype(np.int64)
        self.indptr = mask.indptr.astype(np.int64)
        self.nnz = int(self.indices.size)
        self.cols = np.repeat(np.arange(n), np.diff(self.indptr))
        self.rows = self.indices
        self.keys = self.cols * m + self.rows
        self._T: np.ndarray | None = None

    def gather(self, mat: Any) -> np.ndarray:
        """Values of ``mat`` at the pattern positions (new float64 array of length ``nnz``)."""
        if sp.issparse(mat):
            return self._from_sparse(mat)
        arr = np.asarray(mat, dtype=np.float64)
        if arr.shape != self.shape:
            raise ProblemError(f"matrix must have shape {self.shape}, got shape {arr.shape}")
        if self.dense:  # every entry, column-major (the CSC order of a full pattern)
            return arr.T.flatten()
        vals = arr[self.rows, self.cols]
        if np.count_nonzero(arr) != np.count_nonzero(vals):
            raise SolverError(
                f"matrix (shape {arr.shape}) has nonzeros outside the sparsity pattern set up "
                f"({self.nnz} entries); build a new solver to change the pattern"
            )
        return vals

    def _from_sparse(self, mat: Any) -> np.ndarray:
        if mat.shape != self.shape:
            raise ProblemError(f"matrix must have shape {self.shape}, got shape {mat.shape}")
        csc = mat if mat.format == "csc" else mat.tocsc()
        if (csc.indptr.size == self.indptr.size and csc.indices.size == self.nnz
                and np.array_equal(csc.indptr, self.indptr)
                and np.array_equal(csc.indices, self.indices)):
            return np.array(csc.data, dtype=np.float64)
        csc = sp.csc_matrix(csc, dtype=np.float64, copy=True)
        csc.sum_duplicates()
        cols = np.repeat(np.arange(self.shape[1]), np.diff(csc.indptr))
        keys = cols * self.shape[0] + csc.indices
        pos = np.searchsorted(self.keys, keys)
        ok = pos < self.nnz
        ok[ok] = self.keys[pos[ok]] == keys[ok]
        if np.any(csc.data[~ok] != 0.0):
            raise SolverError(
                f"matrix (shape {mat.shape}) has nonzeros outside the sparsity pattern set up "
                f"({self.nnz} entries); build a new solver to change the pattern"
            )
        out = np.zeros(self.nnz)
        out[pos[ok]] = csc.data[ok]
        return out

    @property
    def transpose_perm(self) -> np.ndarray:
        """Permutation ``t`` with ``data[t]`` = data of the transpose (square symmetric pattern)."""
        if self._T is None:
            keys_t = self.rows * self.shape[0] + self.cols
            self._T = np.searchsorted(self.keys, keys_t)
        return self._T

    def matrix(self, data: np.ndarray) -> Any:
        """CSC matrix (or dense array for a dense pattern) with the given values."""
        if self.dense:  # data is column-major
            m, n = self.shape
            return np.ascontiguousarray(np.reshape(data, (n, m)).T)
        return sp.csc_matrix((data, self.indices, self.indptr), shape=self.shape)


class _Snapshot:
    """Lazily built :class:`QuadraticProgram` of the handle's data at solve time."""

    __slots__ = ("_prob", "mat", "pat", "vec")

    def __init__(self, vec: dict[str, Any], mat: dict[str, Any], pat: dict[str, Pattern]):
        self.vec, self.mat, self.pat, self._prob = vec, mat, pat, None

    def __call__(self) -> QuadraticProgram:
        if self._prob is None:
            fields = dict(self.vec)
            for key, pat in self.pat.items():
                fields[key] = pat.matrix(self.mat[key])
            self._prob = QuadraticProgram._trusted(**fields)
        return self._prob


_VECTORS = ("q", "b", "l", "u", "lb", "ub")
_F64 = np.dtype(np.float64)
_INF = float("inf")
_count_nonzero = np.count_nonzero
_NO_MATRICES: dict[str, np.ndarray] = {}
_EMPTY_F = np.zeros(0)
_EMPTY_I = np.zeros(0, dtype=np.int64)
_SOLVED = QPStatus.SOLVED
_INACCURATE = QPStatus.SOLVED_INACCURATE


class ParametricSolver:
    """Persistent QP solver handle (create it with :func:`shoulder_opt.qp.make_solver`).

    ``update`` changes vectors and matrix values (same sparsity pattern) in place; ``solve``
    warm starts from the previous primal/dual solution. ``problem`` is the current
    :class:`QuadraticProgram`.
    """

    #: backend name, e.g. ``"osqp"``
    solver: str = ""

    def __init__(self, problem: QuadraticProgram, settings: dict[str, Any],
                 name: str = "", accuracy: Accuracy | None = None) -> None:
        if not isinstance(problem, QuadraticProgram):
            raise ProblemError(f"problem must be a QuadraticProgram, got {type(problem).__name__}")
        if name:
            self.solver = name
        self.settings = dict(settings)
        #: the accuracy contract every solve is checked against
        self.accuracy = accuracy if accuracy is not None else Accuracy()
        self._convex = is_convex(problem.P)
        self._n, self._n_eq, self._n_in = problem.n, problem.n_eq, problem.n_in
        self._has_box = problem.lb is not None
        self._vec: dict[str, Any] = {k: getattr(problem, k) for k in _VECTORS}
        self._pat: dict[str, Pattern] = {"P": Pattern(problem.P, symmetric=True)}
        if problem.A is not None:
            self._pat["A"] = Pattern(problem.A)
        if problem.C is not None:
            self._pat["C"] = Pattern(problem.C)
        self._mat = {k: pat.gather(getattr(problem, k)) for k, pat in self._pat.items()}
        self._snap: _Snapshot | None = None
        self._dims, self._idx = pack_structure(
            self._n, self._n_eq, self._n_in, self._has_box,
            [(self._pat[k].indptr, self._pat[k].indices) if k in self._pat else None
             for k in ("P", "A", "C")])
        self._vals: np.ndarray | None = None  # packed matrix values / vectors of the check,
        self._vecs: np.ndarray | None = None  # rebuilt lazily after an update
        self._zeros = (np.zeros(self._n_eq), np.zeros(self._n_in + (self._n if self._has_box else 0)))
        self._setup()

    # -- public API -------------------------------------------------------------------------
    @property
    def problem(self) -> QuadraticProgram:
        """Current problem data (a new :class:`QuadraticProgram` after each update)."""
        return self._snapshot()()

    def update(self, q: Any = None, b: Any = None, l: Any = None, u: Any = None,
               lb: Any = None, ub: Any = None, P: Any = None, A: Any = None,
               C: Any = None) -> None:
        """Change problem data in place; ``None`` leaves a field unchanged.

        Vectors must keep their length; matrices (dense or sparse) must keep their shape and have
        no nonzero outside the pattern set up (:class:`SolverError` otherwise). ``P`` must stay
        symmetric. Raises :class:`ProblemError` on shape / value errors.
        """
        vec: dict[str, np.ndarray] = {}
        n, vecs = self._n, self._vec
        # each given vector: a float64 copy (one .copy() for a float64 ndarray of the right
        # shape, else the converting check of _vector), then one cheap value screen
        if q is not None:
            q = q.copy() if type(q) is np.ndarray and q.dtype is _F64 and q.shape == (n,) else self._vector("q", q, n)
            if not q.dot(q) < _INF and not np.isfinite(q).all():
                raise ProblemError(f"q (shape ({n},)) has non-finite entries")
            vec["q"] = q
        if b is not None:
            m = self._n_eq
            if m == 0:
                raise ProblemError("b given but the problem has no equality constraints")
            b = b.copy() if type(b) is np.ndarray and b.dtype is _F64 and b.shape == (m,) else self._vector("b", b, m)
            if not b.dot(b) < _INF and not np.isfinite(b).all():
                raise ProblemError(f"b (shape ({m},)) has non-finite entries")
            vec["b"] = b
        if l is not None or u is not None:
            m = self._n_in
            if m == 0:
                raise ProblemError("l/u given but the problem has no inequality rows C")
            if l is None:
                l = vecs["l"]
            else:
                l = vec["l"] = (l.copy() if type(l) is np.ndarray and l.dtype is _F64 and l.shape == (m,)
                                else self._vector("l", l, m))
            if u is None:
                u = vecs["u"]
            else:
                u = vec["u"] = (u.copy() if type(u) is np.ndarray and u.dtype is _F64 and u.shape == (m,)
                                else self._vector("u", u, m))
            if _count_nonzero(l <= u) != m:  # also catches NaN
                raise ProblemError(f"l <= u violated or NaN in l/u (shape ({m},))")
        if lb is not None or ub is not None:
            if not self._has_box:
                raise SolverError("lb/ub given but the solver was set up without box bounds; "
                                  "set up with lb/ub (+-inf) to update them")
            if lb is None:
                lb = vecs["lb"]
            else:
                lb = vec["lb"] = (lb.copy() if type(lb) is np.ndarray and lb.dtype is _F64 and lb.shape == (n,)
                                  else self._vector("lb", lb, n))
            if ub is None:
                ub = vecs["ub"]
            else:
                ub = vec["ub"] = (ub.copy() if type(ub) is np.ndarray and ub.dtype is _F64 and ub.shape == (n,)
                                  else self._vector("ub", ub, n))
            if _count_nonzero(lb <= ub) != n:  # also catches NaN
                raise ProblemError(f"lb <= ub violated or NaN in lb/ub (shape ({n},))")
        if P is None and A is None and C is None:  # vectors only (the MPC case)
            if vec:
                self._apply(vec, _NO_MATRICES)
                self._vec = {**vecs, **vec}  # replace, never mutate (see below)
                self._snap = self._vecs = None
            return
        mat: dict[str, np.ndarray] = {}
        for key, value in (() if P is None and A is None and C is None
                           else (("P", P), ("A", A), ("C", C))):
            if value is None:
                continue
            pat = self._pat.get(key)
            if pat is None:
                raise SolverError(f"{key} given but the solver was set up without {key}")
            try:
                data = pat.gather(value)
            except ProblemError as exc:
                raise ProblemError(f"{key}: {exc}") from None
            except SolverError as exc:
                raise SolverError(f"{key}: {exc}") from None
            if not np.isfinite(data).all():
                raise ProblemError(f"{key} (shape {pat.shape}) has non-finite entries")
            if key == "P":
                asym = np.abs(data - data[pat.transpose_perm])
                if asym.size and asym.max() > SYMMETRY_RTOL * max(1.0, np.abs(data).max()):
                    raise ProblemError(f"P (shape {pat.shape}) is not symmetric")
            mat[key] = data
        if not vec and not mat:
            return
        if "P" in mat:  # convexity: only when P changes (not on the vector-only hot path)
            self._convex = is_convex(self._pat["P"].matrix(mat["P"]))
        self._apply(vec, mat)
        # replace (never mutate) the dicts: snapshots of earlier solves keep the old ones
        if vec:
            self._vec = {**vecs, **vec}
            self._vecs = None
        if mat:
            self._mat = {**self._mat, **mat}
            self._vals = None
        self._snap = None

    def solve(self) -> QPSolution:
        """Solve, warm started from the previous solution (or an explicit :meth:`warm_start`).

        ``status=solved`` (``found``) only when the layer's residuals meet :attr:`accuracy`;
        ``solved_inaccurate`` keeps the solver's ``x`` and duals (best effort, not found).
        """
        if not self._convex:
            return failed(QPStatus.NON_CONVEX, self.solver, self._snapshot(),
                          info="P is not positive semidefinite")
        return self._solve()

    def warm_start(self, x: Any = None, y: Any = None, z: Any = None,
                   z_box: Any = None) -> None:
        """Set the starting point of the next :meth:`solve` (duals in this layer's convention)."""
        x = None if x is None else self._vector("x", x, self._n)
        y = None if y is None else self._vector("y", y, self._n_eq)
        z = None if z is None else self._vector("z", z, self._n_in)
        z_box = None if z_box is None else self._vector("z_box", z_box, self._n)
        self._warm_start(x, y, z, z_box)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(solver={self.solver!r}, n={self._n}, "
                f"n_eq={self._n_eq}, n_in={self._n_in})")

    # -- helpers for backends -----------------------------------------------------------------
    @staticmethod
    def _vector(name: str, value: Any, size: int) -> np.ndarray:
        """Float64 copy of a length-``size`` vector (fast path for float64 ndarrays)."""
        if type(value) is np.ndarray and value.dtype is _F64 and value.shape == (size,):
            return value.copy()
        arr = np.array(value, dtype=np.float64)
        if arr.shape != (size,):
            if arr.size == size and arr.ndim == 2:
                arr = arr.reshape(size)
            else:
                raise ProblemError(f"{name} must have shape ({size},), got shape {arr.shape}")
        return arr

    @staticmethod
    def _finite(vec: np.ndarray) -> bool:
        """True iff every entry is finite (a dot product as a fast screen)."""
        return bool(vec.dot(vec) < _INF) or bool(np.isfinite(vec).all())

    def _finish(self, x: np.ndarray | None, y: np.ndarray | None, z: np.ndarray | None,
                z_box: np.ndarray | None, status: QPStatus, iterations: int = -1,
                setup_time: float = 0.0, solve_time: float = 0.0, info: Any = None,
                zall: np.ndarray | None = None) -> QPSolution:
        """Solution of the solver's answer, checked against the contract (see :meth:`solve`).

        A claimed success (``solved`` / ``solved_inaccurate``) is verified: ``solved`` iff the
        residuals meet :attr:`accuracy`; a non-finite ``x`` (or duals) gives ``error``. Missing
        duals count as zeros (the dual residual then shows it). ``zall`` (optional): ``[z; z_box]``
        when the solver has them in one buffer already. Any other status gives no ``x``.
        """
        snap = self._snap or self._snapshot()
        if (status is not _SOLVED and status is not _INACCURATE) or x is None:
            return failed(status, self.solver, snap, iterations, setup_time, solve_time, info)
        if self._vecs is None:
            v = self._vec
            self._vecs = pack_vectors(self._n, v["q"], v["b"], v["l"], v["u"], v["lb"], v["ub"])
        if self._vals is None:
            self._vals = np.concatenate([self._mat[k] for k in ("P", "A", "C") if k in self._mat])
        if zall is None:
            if self._has_box:
                zall = np.concatenate((self._zeros[1][:self._n_in] if z is None else z,
                                       self._zeros[1][self._n_in:] if z_box is None else z_box))
            else:
                zall = self._zeros[1] if z is None else z
        out = np.empty(8)
        kkt_residuals(self._dims, self._idx, self._vals, self._vecs, x,
                      self._zeros[0] if y is None else y, zall, out)
        r_p, s_p, r_d, s_d, r_g, s_g, xpx, qx = out.tolist()
        if not (r_p < _INF and r_d < _INF and r_g < _INF):
            return failed(QPStatus.ERROR, self.solver, snap, iterations, setup_time, solve_time,
                          info)
        acc = self.accuracy
        met = (r_p <= acc.eps_abs + acc.eps_rel * s_p and r_d <= acc.eps_abs + acc.eps_rel * s_d
               and r_g <= acc.eps_gap_abs + acc.eps_gap_rel * s_g)
        return QPSolution(x, y, z, z_box, _SOLVED if met else _INACCURATE, iterations,
                          setup_time, solve_time, self.solver, info, r_p, r_d, r_g,
                          0.5 * xpx + qx, snap)

    def _snapshot(self) -> _Snapshot:
        if self._snap is None:
            self._snap = _Snapshot(self._vec, self._mat, self._pat)
        return self._snap

    # -- backend interface --------------------------------------------------------------------
    def _setup(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _apply(self, vec: dict[str, np.ndarray], mat: dict[str, np.ndarray]) -> None:
        """Push changed vectors / matrix data (pattern order) into the solver."""

    def _solve(self) -> QPSolution:  # pragma: no cover - abstract
        raise NotImplementedError

    def _warm_start(self, x: np.ndarray | None, y: np.ndarray | None,
                    z: np.ndarray | None, z_box: np.ndarray | None) -> None:
        """Default: ignore (backends override)."""


class RebuildSolver(ParametricSolver):
    """Fallback handle for one-shot backends: rebuild at each solve, warm start with ``x``.

    ``one_shot(problem, settings, initvals)`` returns the solver's raw answer
    ``(x, y, z, z_box, status, iterations, setup_time, solve_time, info)``, then checked by
    :meth:`_finish`.
    """

    def __init__(self, problem: QuadraticProgram, settings: dict[str, Any], name: str,
                 one_shot: Any, accuracy: Accuracy | None = None, post: Any = None) -> None:
        self._one_shot = one_shot
        self._post = post
        self._x0: np.ndarray | None = None
        super().__init__(problem, settings, name, accuracy)

    def _setup(self) -> None:
        pass

    def _solve(self) -> QPSolution:
        snap = self._snapshot()
        sol = self._finish(*self._one_shot(snap(), self.settings, self._x0))
        if self._post is not None:
            sol = self._post(sol)
        if sol.x is not None:
            self._x0 = sol.x
        return sol

    def _warm_start(self, x, y, z, z_box) -> None:
        if x is not None:
            self._x0 = x
