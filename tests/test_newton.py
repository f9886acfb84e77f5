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
