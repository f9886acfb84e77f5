"""The Newton matrix's fixed-pattern assembly and its factorisations."""

import numpy as np
import pytest
import scipy.sparse as sp
from projection_cases import mass_matrix, p1_gradients

from femsand.solvers.newton import CHOLMOD_BINDINGS, Factor, HAssembler, _binding_available
from femsand.solvers.projection import ProjectionProblem

BACKENDS = ["superlu", *CHOLMOD_BINDINGS]


@pytest.fixture(scope="module")
def problem():
    import skfem

    mesh = skfem.MeshTri.init_circle(3)
    Gx, Gy, area = p1_gradients(mesh)
    M = sp.diags(np.asarray(mass_matrix(mesh).sum(axis=1)).ravel())
    return ProjectionProblem(
        coords=mesh.p.T,
        M=M,
        b=np.ones(mesh.p.shape[1]),
        Gx=Gx,
        Gy=Gy,
        c=np.zeros((area.size, 2)),
        area=area,
        k=np.ones(area.size),
    )


def full_H(problem, b00, b01, b11):
    """M + sum_T G_T^T B_T G_T built independently with scipy products."""
    Gx, Gy, D = problem.Gx, problem.Gy, sp.diags
    return (
        problem.M
        + Gx.T @ D(b00) @ Gx
        + Gx.T @ D(b01) @ Gy
        + Gy.T @ D(b01) @ Gx
        + Gy.T @ D(b11) @ Gy
    ).toarray()


@pytest.mark.parametrize("backend", BACKENDS)
def test_factor_solves_the_assembled_matrix(problem, backend):
    if backend != "superlu" and not _binding_available(backend):
        pytest.skip(f"{backend} not installed")
    rng = np.random.default_rng(1)
    T = problem.ntri
    # random SPD 2x2 blocks spanning six orders of magnitude, as late IPM iterations do
    scale = 10.0 ** rng.uniform(-3, 3, T)
    a, c = rng.uniform(0.5, 2, T), rng.uniform(0.5, 2, T)
    bo = rng.uniform(-0.4, 0.4, T)
    b00, b01, b11 = scale * a, scale * bo, scale * c
    fac = Factor(backend)
    asm = HAssembler(problem, lower=fac.lower)
    Hfull = full_H(problem, b00, b01, b11)
    for shift in (0.0, 0.5):
        fac.factor(asm.assemble(b00, b01, b11), shift=shift)
        A = Hfull + shift * np.eye(problem.n)
        x_true = rng.standard_normal(problem.n)
        x = fac.solve(A @ x_true)
        assert np.linalg.norm(x - x_true) <= 1e-8 * np.linalg.norm(x_true)
        X_true = rng.standard_normal((problem.n, 3))
        X = fac.solve(A @ X_true)
        assert X.shape == (problem.n, 3)
        assert np.linalg.norm(X - X_true) <= 1e-8 * np.linalg.norm(X_true)


def test_nested_dissection_ordering_is_a_permutation_that_factorises(problem):
    import skfem

    from femsand.solvers.ordering import nested_dissection

    m = 20  # a 20 x 20 grid: the first cut is a column of 20 nodes
    grid = np.linspace(0.0, 1.0, m)
    mesh = skfem.MeshTri.init_tensor(grid, grid)
    Gx, Gy, area = p1_gradients(mesh)
    K = (Gx.T @ sp.diags(area) @ Gx + Gy.T @ sp.diags(area) @ Gy).tocsr()
    perm = nested_dissection(mesh.p.T, K, leaf=16)
    n = mesh.p.shape[1]
    assert np.array_equal(np.sort(perm), np.arange(n))
    # the last nodes eliminated are the first separator: a grid column, whose removal
    # splits the mesh in two
    from scipy.sparse.csgraph import connected_components

    top = perm[-m:]
    assert np.ptp(mesh.p[0, top]) < 1e-12
    keep = np.setdiff1d(np.arange(n), top)
    ncomp, _ = connected_components(K[keep][:, keep], directed=False)
    assert ncomp == 2
    # and CHOLMOD factorises with it: same solve as with AMD
    rng = np.random.default_rng(3)
    T = problem.ntri
    b00 = 10.0 ** rng.uniform(-2, 2, T)
    out = []
    for p in (None, nested_dissection(problem.coords, HAssembler(problem, True).H, leaf=8)):
        fac = Factor("cvxopt")
        fac.perm = p
        fac.factor(HAssembler(problem, lower=True).assemble(b00, 0.1 * b00, b00))
        out.append(fac.solve(np.ones(problem.n)))
    np.testing.assert_allclose(out[0], out[1], rtol=1e-9)


def test_factor_refuses_unknown_backend():
    with pytest.raises(ValueError, match="unknown factorisation backend 'mumps'"):
        Factor("mumps")


def test_factor_cholmod_reports_indefinite(problem):
    fac = Factor("cvxopt")
    asm = HAssembler(problem, lower=True)
    T = problem.ntri
    H = asm.assemble(-1e3 * np.ones(T), np.zeros(T), -1e3 * np.ones(T))
    with pytest.raises(np.linalg.LinAlgError, match="not positive definite"):
        fac.factor(H)
