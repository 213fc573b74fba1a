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
pattern raises :class:`~shoulder_opt.errors.SolverError`. Updated vectors are written into one
packed buffer (read by the check's kernel); each solution keeps a copy, so earlier solutions keep
their problem data.
"""

from __future__ import annotations

import math
from typing import Any, NoReturn, SupportsIndex

import numba
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from shoulder_opt._validation import real_array
from shoulder_opt.errors import ProblemError, SolverError
from shoulder_opt.qp.contract import (
    Accuracy,
    is_convex,
    kkt_residuals,
    pack_structure,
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
            if mat.dtype.kind not in "iuf":  # a complex part is never dropped, booleans are not numbers here
                raise ProblemError(f"must be a real matrix, got a sparse matrix of dtype {mat.dtype}")
            return self._from_sparse(mat)
        arr = real_array(mat, "matrix", self.shape, "1", ProblemError)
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
        if (
            csc.indptr.size == self.indptr.size
            and csc.indices.size == self.nnz
            and np.array_equal(csc.indptr, self.indptr)
            and np.array_equal(csc.indices, self.indices)
        ):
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
    """Lazily built :class:`QuadraticProgram` of the handle's data at solve time (a copy of the
    packed vectors; matrix values are replaced, never written, by updates)."""

    __slots__ = ("_prob", "mat", "pat", "slices", "vecs")

    def __init__(
        self, vecs: np.ndarray, slices: dict[str, slice], mat: dict[str, np.ndarray], pat: dict[str, Pattern]
    ) -> None:
        self.vecs, self.slices, self.mat, self.pat = vecs, slices, mat, pat
        self._prob: QuadraticProgram | None = None

    def __call__(self) -> QuadraticProgram:
        if self._prob is None:
            fields: dict[str, Any] = {k: self.vecs[sl] for k, sl in self.slices.items()}
            for key, pat in self.pat.items():
                fields[key] = pat.matrix(self.mat[key])
            self._prob = QuadraticProgram(**fields)
        return self._prob


_VECTORS = ("q", "b", "l", "u", "lb", "ub")
_INF = float("inf")
_SOLVED = QPStatus.SOLVED
_INACCURATE = QPStatus.SOLVED_INACCURATE


#: "not given" for :func:`store_vectors`
_NOT_GIVEN = np.zeros(0)
_STORE_ERRORS = {
    1: "q (shape ({n},)) has non-finite entries",
    2: "b (shape ({m_eq},)) has non-finite entries",
    3: "l <= u violated, NaN in l/u, l = +inf or u = -inf (shape ({m_in},))",
    4: "lb <= ub violated, NaN in lb/ub, lb = +inf or ub = -inf (shape ({n},))",
}


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _pair_ok(packed, lo, up, off, m):  # pragma: no cover - compiled
    """``lo <= up`` (no NaN, no ``lo = +inf`` or ``up = -inf``) for a bound pair at
    ``packed[off:off + 2m]``, the given sides new."""
    for i in range(m):
        lo_i = lo[i] if lo.size else packed[off + i]
        up_i = up[i] if up.size else packed[off + m + i]
        if not (lo_i <= up_i and lo_i < math.inf and up_i > -math.inf):
            return False
    return True


_VEC_IN = numba.types.Array(numba.float64, 1, "C", readonly=True)  # writable arrays convert to it


@numba.njit(
    numba.int64(numba.float64[::1], numba.int64[::1], *[_VEC_IN] * 6), cache=True, nogil=True, error_model="numpy"
)
def store_vectors(  # pragma: no cover - compiled
    packed: np.ndarray,
    dims: np.ndarray,
    q: np.ndarray,
    b: np.ndarray,
    l: np.ndarray,
    u: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
) -> int:
    """Check the given vectors (an empty array: not given), then write them into ``packed``.

    ``packed = [q; b; l; u; lb; ub]`` with ``dims = (n, m_eq, m_in, has_box)`` as in
    :func:`~shoulder_opt.qp.contract.kkt_residuals`; a side of a bound pair not given is the
    stored one. Returns 0, or the failed check: 1 non-finite ``q``, 2 non-finite ``b``,
    3 ``l <= u`` violated (or NaN), 4 ``lb <= ub`` violated (or NaN); nothing is written then.
    """
    n, m_eq, m_in = dims[0], dims[1], dims[2]
    ol = n + m_eq
    olb = ol + 2 * m_in
    for i in range(q.size):
        if not np.isfinite(q[i]):
            return 1
    for i in range(b.size):
        if not np.isfinite(b[i]):
            return 2
    if (l.size or u.size) and not _pair_ok(packed, l, u, ol, m_in):
        return 3
    if (lb.size or ub.size) and not _pair_ok(packed, lb, ub, olb, n):
        return 4
    packed[: q.size] = q
    packed[n : n + b.size] = b
    packed[ol : ol + l.size] = l
    packed[ol + m_in : ol + m_in + u.size] = u
    packed[olb : olb + lb.size] = lb
    packed[olb + n : olb + n + ub.size] = ub
    return 0


#: largest magnitude of a warm-start entry :meth:`ParametricSolver.warm_start` accepts
WARM_START_LIMIT = 1e15


def _nonempty(value: ArrayLike | None) -> bool:
    """True for a given vector with entries (None and empty arrays are not)."""
    return value is not None and np.size(value) > 0


class ParametricSolver:
    """Persistent QP solver handle (create it with :func:`shoulder_opt.qp.make_solver`).

    ``update`` changes vectors and matrix values (same sparsity pattern) in place; ``solve``
    warm starts from the previous primal/dual solution. ``problem`` is the current
    :class:`QuadraticProgram`.
    """

    #: backend name, e.g. ``"osqp"``
    solver: str = ""

    def __init__(
        self, problem: QuadraticProgram, settings: dict[str, Any], name: str = "", accuracy: Accuracy | None = None
    ) -> None:
        if not isinstance(problem, QuadraticProgram):
            raise ProblemError(f"problem must be a QuadraticProgram, got {type(problem).__name__}")
        if name:
            self.solver = name
        self.settings = dict(settings)
        #: the accuracy contract every solve is checked against
        self.accuracy = accuracy if accuracy is not None else Accuracy()
        self._convex = is_convex(problem.P)
        n, m_eq, m_in = self._n, self._n_eq, self._n_in = problem.n, problem.n_eq, problem.n_in
        self._has_box = problem.lb is not None
        # the vectors packed as the check's kernel reads them, [q; b; l; u; lb; ub], updated in
        # place; self._vec holds views of the present ones (None for absent ones)
        given = {k: getattr(problem, k) for k in _VECTORS if getattr(problem, k) is not None}
        self._packed = np.concatenate(list(given.values()))
        self._slices: dict[str, slice] = {}
        start = 0
        for key, value in given.items():
            self._slices[key] = slice(start, start + value.size)
            start += value.size
        self._sizes = {"q": n, "b": m_eq, "l": m_in, "u": m_in, "lb": n, "ub": n}
        self._vec: dict[str, Any] = {k: None for k in _VECTORS}
        self._vec.update({k: self._packed[sl] for k, sl in self._slices.items()})
        self._pat: dict[str, Pattern] = {"P": Pattern(problem.P, symmetric=True)}
        for key in ("A", "C"):
            if getattr(problem, key) is not None:
                self._pat[key] = Pattern(getattr(problem, key))
        self._mat = {k: pat.gather(getattr(problem, k)) for k, pat in self._pat.items()}
        self._vals = np.concatenate(list(self._mat.values()))  # packed like self._packed
        self._val_slices: dict[str, slice] = {}
        start = 0
        for key, pat in self._pat.items():
            self._val_slices[key] = slice(start, start + pat.nnz)
            start += pat.nnz
        self._snap: _Snapshot | None = None
        self._dims, self._idx = pack_structure(
            n,
            m_eq,
            m_in,
            self._has_box,
            [(self._pat[k].indptr, self._pat[k].indices) if k in self._pat else None for k in ("P", "A", "C")],
        )
        # work arrays of the check: residuals (8,) then A x, C x; zero duals; [z; z_box]
        self._work = np.empty(8 + m_eq + m_in)
        self._out = self._work[:8]
        self._y0 = np.zeros(m_eq)
        self._zall = np.zeros(m_in + (n if self._has_box else 0))
        # load (or compile) the check now, not inside the first solve of a control loop
        kkt_residuals(self._dims, self._idx, self._vals, self._packed, np.zeros(n), self._y0, self._zall, self._work)
        self._setup()

    # -- public API -------------------------------------------------------------------------
    @property
    def problem(self) -> QuadraticProgram:
        """Current problem data (a new :class:`QuadraticProgram` after each update)."""
        return self._snapshot()()

    def update(
        self,
        *,
        q: ArrayLike | None = None,
        b: ArrayLike | None = None,
        l: ArrayLike | None = None,
        u: ArrayLike | None = None,
        lb: ArrayLike | None = None,
        ub: ArrayLike | None = None,
        P: Any = None,
        A: Any = None,
        C: Any = None,
    ) -> None:
        """Change problem data in place (keyword arguments only, as OSQP's ``update``); ``None``
        leaves a field unchanged.

        Vectors must keep their length; matrices (dense or sparse) must keep their shape and have
        no nonzero outside the pattern set up (:class:`SolverError` otherwise). ``P`` must stay
        symmetric. Raises :class:`ProblemError` on shape / value errors (the data is unchanged then).
        """
        mat = {} if P is None and A is None and C is None else self._matrices(P, A, C)
        given = {k: v for k, v in (("q", q), ("b", b), ("l", l), ("u", u), ("lb", lb), ("ub", ub)) if v is not None}
        if given:
            if self._n_eq == 0 and "b" in given:
                raise ProblemError("b given but the problem has no equality constraints")
            if self._n_in == 0 and ("l" in given or "u" in given):
                raise ProblemError("l/u given but the problem has no inequality rows C")
            if not self._has_box and ("lb" in given or "ub" in given):
                raise SolverError(
                    "lb/ub given but the solver was set up without box bounds; set up with lb/ub (+-inf) to update them"
                )
            arrays = [_NOT_GIVEN if k not in given else self._vector(k, given[k], self._sizes[k]) for k in _VECTORS]
            code = store_vectors(self._packed, self._dims, *arrays)  # checks all, then writes
            if code:
                raise ProblemError(_STORE_ERRORS[code].format(n=self._n, m_eq=self._n_eq, m_in=self._n_in))
        elif not mat:
            return
        vec = {k: self._vec[k] for k in given}  # the backend sees the stored views
        if mat:
            if "P" in mat:  # convexity: only when P changes (not on the vector-only hot path)
                self._convex = is_convex(self._pat["P"].matrix(mat["P"]))
            for key, data in mat.items():
                self._vals[self._val_slices[key]] = data
            self._mat = {**self._mat, **mat}  # replaced, never mutated: earlier snapshots keep theirs
        self._apply(vec, mat)
        self._snap = None

    def solve(self) -> QPSolution:
        """Solve, warm started from the previous solution (or an explicit :meth:`warm_start`).

        ``status=solved`` (``found``) only when the layer's residuals meet :attr:`accuracy`;
        ``solved_inaccurate`` keeps the solver's ``x`` and duals (best effort, not found).
        """
        if not self._convex:
            return failed(QPStatus.NON_CONVEX, self.solver, self._snapshot(), info="P is not positive semidefinite")
        return self._solve()

    def warm_start(
        self,
        x: ArrayLike | None = None,
        y: ArrayLike | None = None,
        z: ArrayLike | None = None,
        z_box: ArrayLike | None = None,
    ) -> None:
        """Set the starting point of the next :meth:`solve` (duals in this layer's convention).

        Raises:
            ProblemError: a wrong shape, a non-real value, a non-finite entry or one larger in
                magnitude than :data:`WARM_START_LIMIT` (a start that would poison the handle).
        """
        sizes = {"x": self._n, "y": self._n_eq, "z": self._n_in, "z_box": self._n}
        given = {"x": x, "y": y, "z": z, "z_box": z_box}
        # a dual of a constraint the handle does not have would be dropped: refused like update's
        absent = [k for k, has in (("y", self._n_eq), ("z", self._n_in), ("z_box", self._has_box)) if not has]
        dropped = [k for k in absent if _nonempty(given[k])]  # an empty one: a solution's own
        if dropped:
            raise ProblemError(f"warm start {', '.join(dropped)} given but the problem has no such constraints")
        start = {k: None if v is None else self._vector(k, v, sizes[k]).copy() for k, v in given.items()}
        for k, v in start.items():
            if v is not None and not np.all(np.abs(v) <= WARM_START_LIMIT):
                bad = v[~(np.abs(v) <= WARM_START_LIMIT)][0]
                raise ProblemError(f"warm start {k} must be finite with |{k}_i| <= {WARM_START_LIMIT:g}, got {bad}")
        self._warm_start(start["x"], start["y"], start["z"], start["z_box"])

    def __reduce_ex__(self, protocol: SupportsIndex) -> NoReturn:
        raise SolverError(
            f"a {self.solver!r} solver handle holds the solver's native state and cannot be pickled or copied; "
            "pickle its problem (handle.problem, a QuadraticProgram) and call make_solver again"
        )

    def __copy__(self) -> NoReturn:
        self.__reduce_ex__(2)

    def __deepcopy__(self, memo: dict) -> NoReturn:
        self.__reduce_ex__(2)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(solver={self.solver!r}, n={self._n}, n_eq={self._n_eq}, n_in={self._n_in})"

    # -- validation of update ----------------------------------------------------------------
    @staticmethod
    def _vector(name: str, value: ArrayLike, size: int) -> np.ndarray:
        """``value`` as a contiguous float64 vector of shape ``(size,)`` (not copied when it is one)."""
        arr = real_array(value, name, (size,), "1", ProblemError)
        if arr.shape != (size,):
            if arr.ndim != 2 or arr.size != size:
                raise ProblemError(f"{name} must have shape ({size},), got shape {arr.shape}")
            arr = arr.reshape(size)
        return arr

    def _matrices(self, P: Any, A: Any, C: Any) -> dict[str, np.ndarray]:
        """Checked pattern values of the given matrices."""
        mat: dict[str, np.ndarray] = {}
        for key, value in (("P", P), ("A", A), ("C", C)):
            if value is None:
                continue
            pat = self._pat.get(key)
            if pat is None:
                raise SolverError(f"{key} given but the solver was set up without {key}")
            try:
                data = pat.gather(value)
            except (ProblemError, SolverError) as exc:
                raise type(exc)(f"{key}: {exc}") from None
            if not np.isfinite(data).all():
                raise ProblemError(f"{key} (shape {pat.shape}) has non-finite entries")
            if key == "P":
                asym = np.abs(data - data[pat.transpose_perm])
                if asym.size and asym.max() > SYMMETRY_RTOL * max(1.0, np.abs(data).max()):
                    raise ProblemError(f"P (shape {pat.shape}) is not symmetric")
            mat[key] = data
        return mat

    # -- helpers for backends -----------------------------------------------------------------
    def _finish(
        self,
        x: np.ndarray | None,
        y: np.ndarray | None,
        z: np.ndarray | None,
        z_box: np.ndarray | None,
        status: QPStatus,
        iterations: int = -1,
        setup_time: float = 0.0,
        solve_time: float = 0.0,
        info: Any = None,
        zall: np.ndarray | None = None,
    ) -> QPSolution:
        """Solution of the solver's answer, checked against the contract (see :meth:`solve`).

        A claimed success (``solved`` / ``solved_inaccurate``) is verified: ``solved`` iff the
        residuals meet :attr:`accuracy`; a non-finite ``x`` (or duals) gives ``error``. Missing
        duals count as zeros (the dual residual then shows it). ``zall`` (optional): ``[z; z_box]``
        when the solver has them in one buffer already. Any other status gives no ``x``.
        """
        snap = self._snap or self._snapshot()
        if (status is not _SOLVED and status is not _INACCURATE) or x is None:
            return failed(status, self.solver, snap, iterations, setup_time, solve_time, info)
        if zall is None:
            zall = self._zall
            zall[: self._n_in] = 0.0 if z is None else z
            if self._has_box:
                zall[self._n_in :] = 0.0 if z_box is None else z_box
        kkt_residuals(
            self._dims, self._idx, self._vals, self._packed, x, self._y0 if y is None else y, zall, self._work
        )
        r_p, s_p, r_d, s_d, r_g, s_g, xpx, qx = self._out.tolist()
        if not (r_p < _INF and r_d < _INF and r_g < _INF):
            return failed(QPStatus.ERROR, self.solver, snap, iterations, setup_time, solve_time, info)
        acc = self.accuracy
        met = (
            r_p <= acc.eps_abs + acc.eps_rel * s_p
            and r_d <= acc.eps_abs + acc.eps_rel * s_d
            and r_g <= acc.eps_gap_abs + acc.eps_gap_rel * s_g
        )
        return QPSolution(
            x,
            y,
            z,
            z_box,
            _SOLVED if met else _INACCURATE,
            iterations,
            setup_time,
            solve_time,
            self.solver,
            info,
            r_p,
            r_d,
            r_g,
            0.5 * xpx + qx,
            snap,
        )

    def _gather_index(self, *names: str) -> np.ndarray:
        """Positions in the packed vectors of the present vectors ``names``, one after the other
        (``np.take(self._packed, index)`` stacks them)."""
        return np.concatenate(
            [np.arange(self._slices[k].start, self._slices[k].stop) for k in names if k in self._slices]
            + [np.zeros(0, dtype=np.intp)]
        )

    def _snapshot(self) -> _Snapshot:
        if self._snap is None:
            self._snap = _Snapshot(self._packed.copy(), self._slices, self._mat, self._pat)
        return self._snap

    # -- backend interface --------------------------------------------------------------------
    def _setup(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _apply(self, vec: dict[str, np.ndarray], mat: dict[str, np.ndarray]) -> None:
        """Push changed vectors (views of the stored data) / matrix data (pattern order) into the solver."""

    def _solve(self) -> QPSolution:  # pragma: no cover - abstract
        raise NotImplementedError

    def _warm_start(
        self, x: np.ndarray | None, y: np.ndarray | None, z: np.ndarray | None, z_box: np.ndarray | None
    ) -> None:
        """Default: ignore (backends override)."""


class RebuildSolver(ParametricSolver):
    """Fallback handle for one-shot backends: rebuild at each solve, warm start with ``x``.

    ``one_shot(problem, settings, initvals)`` returns the solver's raw answer
    ``(x, y, z, z_box, status, iterations, setup_time, solve_time, info)``, then checked by
    :meth:`_finish`.
    """

    def __init__(
        self,
        problem: QuadraticProgram,
        settings: dict[str, Any],
        name: str,
        one_shot: Any,
        accuracy: Accuracy | None = None,
        post: Any = None,
    ) -> None:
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
            self._x0 = np.array(sol.x)  # writable: some solvers take the start as a writable buffer
        return sol

    def _warm_start(self, x, y, z, z_box) -> None:
        if x is not None:
            self._x0 = np.array(x)
