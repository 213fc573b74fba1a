"""The convexity test of the QP layer (``contract.is_convex``) against numpy's eigenvalues.

``P`` counts as positive semidefinite when ``P + delta I`` is positive definite,
``delta = 1e-9 max|P_ij|``: the reference here is ``eigvalsh(P).min() >= -delta``, on matrices
whose smallest eigenvalue is far from that boundary (or exactly 0). Both implementations (the dense
Cholesky and the sparse LDL' inertia, used above ``CONVEXITY_DENSE_MAX`` for sparse input) are
checked at every size, dense and sparse input. Regression (review 19): for n > 600 only the
2x2-minor conditions were tested, so an indefinite P passed and ProxQP returned a saddle point as
``solved``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from shoulder_opt.qp import QPStatus, QuadraticProgram, available_solvers, make_solver, solve
from shoulder_opt.qp.contract import (
    CONVEXITY_DENSE_MAX,
    CONVEXITY_RTOL,
    convexity_shift,
    is_convex,
    shifted_positive_definite_dense,
    shifted_positive_definite_sparse,
)
from shoulder_opt.qp.testsets import load_maros_meszaros

MM_DIR = Path("/work/shared/qp_testsets/maros_meszaros")
#: every 2x2 minor >= 0, eigenvalues -0.8, 1.9, 1.9: the minor conditions cannot see it
HIDDEN = np.array([[1.0, -0.9, -0.9], [-0.9, 1.0, -0.9], [-0.9, -0.9, 1.0]])
SIZES = (3, 40, CONVEXITY_DENSE_MAX - 1, CONVEXITY_DENSE_MAX, CONVEXITY_DENSE_MAX + 1, 1500)


def _reference(P) -> bool:
    dense = P.toarray() if sp.issparse(P) else np.asarray(P)
    lam = np.linalg.eigvalsh(dense).min()
    return bool(lam >= -CONVEXITY_RTOL * np.abs(dense).max())


def _permuted(blocks: list[np.ndarray], n: int, rng: np.random.Generator) -> sp.csc_matrix:
    """Block diagonal of ``blocks`` padded with the identity to n, symmetrically permuted."""
    size = sum(b.shape[0] for b in blocks)
    P = sp.block_diag([*blocks, sp.identity(n - size)] if n > size else blocks, format="csc")
    perm = rng.permutation(n)
    return sp.csc_matrix(P[perm][:, perm])


def _both_paths(P) -> tuple[bool, bool]:
    delta = convexity_shift(P)
    return shifted_positive_definite_dense(P, delta), shifted_positive_definite_sparse(sp.csc_matrix(P), delta)


def _rank_deficient_psd(n: int, rng: np.random.Generator) -> np.ndarray:
    """``Q diag(lam) Q'`` with a third of ``lam`` exactly 0, the rest in [0.1, 10]."""
    Q = np.linalg.qr(rng.normal(size=(n, n)))[0]
    lam = rng.uniform(0.1, 10.0, n)
    lam[: n // 3 + 1] = 0.0
    return 0.5 * ((Q * lam) @ Q.T + ((Q * lam) @ Q.T).T)


@pytest.mark.parametrize("n", SIZES)
def test_hidden_negative_eigenvalue_is_found_at_every_size(n):
    rng = np.random.default_rng(n)
    blocks = [HIDDEN, 2.0 * HIDDEN + 1.7 * np.eye(3)] if n >= 6 else [HIDDEN]  # the second: eigenvalue 0.1
    P = _permuted(blocks, n, rng)
    assert not _reference(P)
    for form in (P, P.toarray()):
        assert not is_convex(form)
        assert _both_paths(form) == (False, False)


def _permuted_psd_blocks(n: int, rng: np.random.Generator) -> sp.csc_matrix:
    ones = np.ones((3, 3))  # rank 1
    blocks = [ones, np.zeros((2, 2)), np.array([[4.0, 2.0], [2.0, 1.0]])]  # rank 1, 0, 1: singular
    return _permuted(blocks, n, rng)


@pytest.mark.parametrize("n", SIZES)
def test_singular_psd_stays_convex(n):
    rng = np.random.default_rng(100 + n)
    cases = [_rank_deficient_psd(min(n, CONVEXITY_DENSE_MAX + 100), rng)]
    if n >= 7:
        cases.append(_permuted_psd_blocks(n, rng))
    for P in cases:
        assert _reference(P)
        assert np.linalg.eigvalsh(P.toarray() if sp.issparse(P) else P).min() < 1e-12  # singular indeed
        for form in (P, sp.csc_matrix(P)) if not sp.issparse(P) else (P, P.toarray()):
            assert is_convex(form)
            assert _both_paths(form) == (True, True)


@pytest.mark.parametrize("seed", range(6))
def test_random_spectra_agree_with_eigvalsh(seed):
    """Random ``Q diag(lam) Q'`` (dense) and random sparse sums ``M'M - c I`` across the threshold."""
    rng = np.random.default_rng(seed)
    n = int(rng.choice([5, 60, 300]))
    Q = np.linalg.qr(rng.normal(size=(n, n)))[0]
    lam = rng.uniform(0.0, 5.0, n)
    lam[rng.integers(n)] = rng.choice([-1e-3, -1e-6, 0.0, 1e-6]) * 5.0  # negative: far below -delta
    P = (Q * lam) @ Q.T
    P = 0.5 * (P + P.T)
    assert is_convex(P) is _reference(P) is bool(lam.min() >= 0.0)
    assert _both_paths(P) == (_reference(P),) * 2
    m = int(rng.choice([200, CONVEXITY_DENSE_MAX + 100, 900]))
    M = sp.random(m, m, density=2.0 / m, random_state=rng, format="csc")
    G = (M.T @ M).tocsc()
    lam_min = np.linalg.eigvalsh(G.toarray()).min()
    for shift in (0.0, 1e-4, -1e-4):  # G - c I with c well away from lam_min +- delta
        c = lam_min + shift * max(1.0, float(abs(G).max()))
        S = sp.csc_matrix(G - c * sp.identity(m))
        assert is_convex(S) is _reference(S), (m, shift)
        assert _both_paths(S) == (_reference(S),) * 2, (m, shift)


def test_the_tolerance_is_delta_on_both_paths():
    """Just inside and just outside ``-delta`` (a factor 10 either side): the same answer both ways."""
    for n in (50, CONVEXITY_DENSE_MAX + 50):
        rng = np.random.default_rng(n)
        diag = rng.uniform(1.0, 3.0, n)
        diag[0] = 4.0  # max|P| = 4
        for factor, convex in ((0.1, True), (10.0, False)):
            d = diag.copy()
            d[7] = -factor * CONVEXITY_RTOL * 4.0
            P = _permuted([np.diag(d)], n, rng)
            assert _reference(P) is convex
            assert is_convex(P) is convex and is_convex(P.toarray()) is convex
            assert _both_paths(P) == (convex, convex)


def test_sparse_path_zero_pivots():
    """A zero pivot (off-diagonal pivoting) or a zero column is not positive definite."""
    swap = sp.csc_matrix(np.array([[0.0, 1.0], [1.0, 0.0]]))  # eigenvalues +-1
    singular = sp.csc_matrix(np.array([[0.0, 0.0], [0.0, 1.0]]))
    for P in (swap, singular):
        assert not shifted_positive_definite_sparse(P, 0.0)
        assert np.linalg.eigvalsh(P.toarray()).min() <= 0.0
    assert shifted_positive_definite_sparse(singular, 1e-9)
    assert not shifted_positive_definite_sparse(swap, 1e-9)


def test_zero_and_empty_P_are_convex():
    assert is_convex(np.zeros((0, 0))) and is_convex(np.zeros((4, 4)))
    assert is_convex(sp.csc_matrix((CONVEXITY_DENSE_MAX + 5, CONVEXITY_DENSE_MAX + 5)))


@pytest.mark.skipif(not MM_DIR.is_dir(), reason="Maros-Meszaros test set not installed")
def test_maros_meszaros_problems_are_convex_on_both_paths():
    files = sorted(MM_DIR.glob("*.mat"))
    assert files
    for path in files:
        P = load_maros_meszaros(path)[0].P
        assert is_convex(P), path.name
        assert _both_paths(P) == (True, True), path.name


def _large_indefinite_qp(n_extra: int) -> QuadraticProgram:
    """The reviewer's case: blockdiag(HIDDEN, I), box +-10."""
    P = sp.block_diag([HIDDEN, sp.identity(n_extra)], format="csc")
    n = P.shape[0]
    q = np.zeros(n)
    q[:3] = [0.1, -0.2, 0.05]
    return QuadraticProgram(P, q, lb=-10 * np.ones(n), ub=10 * np.ones(n))


@pytest.mark.parametrize("solver", [s for s in ("proxqp_sparse", "osqp", "casadi:qpoases") if s in available_solvers()])
def test_large_indefinite_qp_is_non_convex_not_solved(solver):
    """Regression: n = 601, proxqp_sparse said solved at a saddle (objective -0.013; a corner -120.5)."""
    qp = _large_indefinite_qp(CONVEXITY_DENSE_MAX - 2)
    assert qp.n == CONVEXITY_DENSE_MAX + 1
    sol = solve(qp, solver)
    assert sol.status is QPStatus.NON_CONVEX and not sol.found and sol.x is None


def test_handle_update_to_large_indefinite_P():
    if "proxqp_sparse" not in available_solvers():
        pytest.skip("proxqp_sparse not installed")
    qp = _large_indefinite_qp(CONVEXITY_DENSE_MAX + 10)
    convex = sp.block_diag([HIDDEN + np.eye(3), sp.identity(CONVEXITY_DENSE_MAX + 10)], format="csc")  # same pattern
    h = make_solver(QuadraticProgram(convex, qp.q, lb=qp.lb, ub=qp.ub), "proxqp_sparse")
    assert h.solve().status is QPStatus.SOLVED
    h.update(P=qp.P)
    assert h.solve().status is QPStatus.NON_CONVEX
