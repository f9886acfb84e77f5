import numpy as np
import pytest
import scipy.sparse as sp

import femsand as fs
from femsand.mesh.p1 import p1_space
from femsand.solvers.linalg import SPDSolver, flush_subnormals, subnormal_flushing_available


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


@pytest.mark.skipif(
    not subnormal_flushing_available(), reason="floating-point mode control only on x86-64 Linux"
)
def test_flush_subnormals_flushes_inside_and_restores_after():
    normal = np.array([1e-300])
    sub = normal * 1e-10  # 1e-310: subnormal
    assert sub[0] > 0.0
    with flush_subnormals():
        assert (normal * 1e-10)[0] == 0.0  # subnormal results flushed
        assert (sub * 1e10)[0] == 0.0  # subnormal inputs read as zero
        assert (normal * 10.0)[0] == 1e-299  # normal numbers untouched
    assert (normal * 1e-10)[0] > 0.0
    assert (sub * 1e10)[0] > 0.0


def test_flush_subnormals_restores_after_an_exception():
    with pytest.raises(RuntimeError):
        with flush_subnormals():
            raise RuntimeError("inside")
    assert (np.array([1e-300]) * 1e-10)[0] > 0.0
