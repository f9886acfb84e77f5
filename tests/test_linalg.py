import numpy as np
import pytest
import scipy.sparse as sp

import femsand as fs
from femsand.fem import p1_space
from femsand.linalg import SPDSolver


@pytest.fixture(scope="module")
def spd():
    S = p1_space(fs.Domain.disk(1.0, h=0.08).mesh)
    return (S.M + 0.1 * S.K).tocsr()


@pytest.mark.parametrize("method", ["direct", "amg"])
def test_spd_solver_reaches_its_tolerance(spd, method):
    rng = np.random.default_rng(0)
    x_true = rng.standard_normal(spd.shape[0])
    b = spd @ x_true
    solver = SPDSolver(spd, method=method, rtol=1e-10)
    x = solver.solve(b)
    assert np.linalg.norm(b - spd @ x) <= 1e-9 * np.linalg.norm(b)
    np.testing.assert_allclose(x, x_true, rtol=1e-6, atol=1e-8)
    if method == "amg":
        assert solver.krylov_iterations > 0


def test_cg_that_cannot_converge_raises_with_residual(spd):
    solver = SPDSolver(spd, method="amg", rtol=1e-14, maxiter=1)
    with pytest.raises(fs.ConvergenceError, match="relative residual") as err:
        solver.solve(np.ones(spd.shape[0]))
    assert err.value.residual > 1e-13


def test_unknown_method():
    with pytest.raises(ValueError, match="method must be"):
        SPDSolver(sp.eye(3), method="magic")
