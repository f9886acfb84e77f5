"""Newton-matrix solver: Krylov solves checked against SuperLU, residuals reached,
preconditioner reuse, pruning of stored zeros, the fallback warning, input errors."""

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from femsand.errors import InputError, SolverFallbackWarning
from femsand.solvers.krylov import (
    AUTO_KRYLOV_UNKNOWNS,
    NewtonSolver,
    PermutedLU,
    choose_linear_solver,
    factorize,
)


def upwind_system(n=40, shift=0.0):
    """A 2x2-block coupled system of two opposite 2D upwind transports (the structure of
    the BCRE Newton matrix) on an n x n grid, with explicitly stored zeros."""
    e = np.ones(n)
    D1 = sp.diags([-e[:-1], 1.0 + 0 * e], [-1, 0], shape=(n, n))
    eye = sp.identity(n)
    down = sp.kron(eye, D1) + sp.kron(D1, eye)  # flows towards +x, +y
    up = down.T
    M = 0.2 * sp.identity(n * n)
    A = sp.bmat(
        [[M + up + shift * sp.identity(n * n), -0.3 * sp.identity(n * n)], [0.1 * down, M + down]]
    ).tocsr()
    # store explicit zeros (as the BCRE pattern does wherever m = 0)
    A = A.tocoo()
    rng = np.random.default_rng(0)
    zr, zc = rng.integers(0, A.shape[0], (2, 4 * n))
    B = sp.csr_matrix(
        (np.concatenate((A.data, np.zeros(zr.size))), (np.r_[A.row, zr], np.r_[A.col, zc])),
        shape=A.shape,
    )
    assert (B.data == 0).any()
    return B


@pytest.mark.parametrize("method", ["ilu", "amg"])
def test_krylov_solve_reaches_its_residual_and_matches_superlu(method):
    A = upwind_system()
    b = np.random.default_rng(1).standard_normal(A.shape[0])
    s = NewtonSolver(method, rtol=1e-10)
    s.set_matrix(A)
    with warnings.catch_warnings():
        warnings.simplefilter("error", SolverFallbackWarning)
        x = s.solve(b)
    d = A.diagonal()
    assert np.linalg.norm((b - A @ x) / d) <= 1.01e-10 * np.linalg.norm(b / d)
    xd = spla.spsolve(A.tocsc(), b)
    np.testing.assert_allclose(x, xd, rtol=0, atol=1e-7 * np.abs(xd).max())
    assert s.stats["krylov_iterations"] > 0 and s.stats["fallbacks"] == 0
    assert s.stats["factorizations"] == 0


def test_preconditioner_is_reused_for_a_nearby_matrix_and_rebuilt_when_it_degrades():
    A = upwind_system()
    b = np.ones(A.shape[0])
    s = NewtonSolver("ilu", rtol=1e-10, drop_tol=1e-2)
    s.set_matrix(A)
    s.solve(b)
    n0 = s.last_iterations
    s.set_matrix(A * (1.0 + 1e-6))  # a Newton matrix one iteration later
    x = s.solve(b)
    assert s.stats["preconditioners"] == 1
    np.testing.assert_allclose(A * (1.0 + 1e-6) @ x, b, rtol=0, atol=1e-7)
    # a matrix far away: the old preconditioner needs many more iterations ...
    s.set_matrix(upwind_system(shift=3.0))
    s.solve(b)
    assert s.last_iterations > 2 * n0 + 2
    # ... so the next matrix gets a fresh one
    s.set_matrix(upwind_system(shift=3.0))
    s.solve(b)
    assert s.stats["preconditioners"] == 2
    assert s.last_iterations <= n0 + 2


def test_pruning_zeros_changes_nothing_but_the_pattern():
    A = upwind_system()
    b = np.arange(A.shape[0], dtype=float)
    s = NewtonSolver("direct")
    s.set_matrix(A)
    assert s.J.nnz < A.nnz and not (s.J.data == 0).any()
    np.testing.assert_allclose(s.solve(b), factorize(A).solve(b), rtol=1e-10)
    assert NewtonSolver("direct", prune=False) is not None


def test_failed_krylov_solve_warns_with_the_residual_and_falls_back():
    A = upwind_system()
    b = np.ones(A.shape[0])
    s = NewtonSolver("amg", rtol=1e-12, maxiter=1)
    s.set_matrix(A)
    with pytest.warns(SolverFallbackWarning, match=r"relative residual \d\.\d+e[-+]\d+ > rtol"):
        x = s.solve(b)
    np.testing.assert_allclose(A @ x, b, atol=1e-10)
    assert s.stats["fallbacks"] == 1 and s.stats["factorizations"] == 1


def test_superlu_in_a_given_order_solves_like_colamd():
    A = upwind_system()
    b = np.random.default_rng(2).standard_normal(A.shape[0])
    order = np.random.default_rng(3).permutation(A.shape[0])
    lu = factorize(A, order)
    assert isinstance(lu, PermutedLU)
    np.testing.assert_allclose(A @ lu.solve(b), b, rtol=0, atol=1e-11 * np.abs(b).max())
    s, ref = NewtonSolver("direct", order=order), NewtonSolver("direct")
    s.set_matrix(A)
    ref.set_matrix(A)
    np.testing.assert_allclose(s.solve(b), ref.solve(b), rtol=1e-10)
    with pytest.raises(RuntimeError):
        NewtonSolver("direct", order=np.array([1, 0])).set_matrix(
            sp.csr_matrix(np.array([[1.0, 2.0], [2.0, 4.0]]))
        )


def test_singular_matrix_raises_in_the_direct_solver():
    A = sp.csr_matrix(np.array([[1.0, 2.0], [2.0, 4.0]]))
    with pytest.raises(RuntimeError):
        NewtonSolver("direct").set_matrix(A)


def test_auto_choice_and_bad_values(monkeypatch):
    import femsand.solvers.krylov as krylov

    # no measured crossover: always SuperLU
    assert AUTO_KRYLOV_UNKNOWNS is None
    assert choose_linear_solver("auto", 10**8) == "direct"
    monkeypatch.setattr(krylov, "AUTO_KRYLOV_UNKNOWNS", 1000)
    assert choose_linear_solver("auto", 999) == "direct"
    assert choose_linear_solver("auto", 1000) == "ilu"
    assert choose_linear_solver("amg", 10) == "amg"
    for bad in ("cg", "", None, 3):
        with pytest.raises(InputError, match="linear_solver must be one of"):
            choose_linear_solver(bad, 10)
    with pytest.raises(InputError, match="method must be"):
        NewtonSolver("gmres")
    with pytest.raises(InputError, match="maxiter must be a positive integer"):
        NewtonSolver("ilu", maxiter=0)


def test_threshold_pivoting_in_a_given_order_still_pivots_small_diagonals():
    # a diagonal far below 0.01 of its column must be swapped out: without pivoting
    # (threshold 0) the elimination of this matrix divides by 1e-13
    rng = np.random.default_rng(4)
    n = 60
    A = sp.random(n, n, density=0.1, random_state=rng) + sp.diags(rng.uniform(1, 2, n))
    A = sp.lil_matrix(A)
    A[0, 0], A[0, 1], A[1, 0], A[1, 1] = 1e-13, 1.0, 1.0, 1.0
    A = sp.csr_matrix(A)
    b = rng.standard_normal(n)
    order = np.arange(n)
    for threshold, ok in ((0.01, True), (0.0, False)):
        x = PermutedLU(A, order, pivot_threshold=threshold).solve(b)
        res = np.linalg.norm(A @ x - b) / np.linalg.norm(b)
        assert (res < 1e-13) == ok, (threshold, res)
