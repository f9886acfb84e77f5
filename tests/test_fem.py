"""P1 operators against scikit-fem's own assembly and against exact integrals."""

import numpy as np
import pytest
from skfem import Basis, BilinearForm, ElementTriP1
from skfem.helpers import dot, grad

from femsand import Domain
from femsand.mesh.p1 import p1_space


@BilinearForm
def mass(u, v, _):
    return u * v


@BilinearForm
def laplace(u, v, _):
    return dot(grad(u), grad(v))


@pytest.fixture(scope="module")
def space():
    return p1_space(Domain.disk(1.0, h=0.15).mesh)


def test_mass_and_stiffness_equal_scikit_fem_assembly(space):
    basis = Basis(space.mesh, ElementTriP1())
    M, K = mass.assemble(basis), laplace.assemble(basis)
    assert abs(space.M - M).max() <= 1e-14 * abs(M).max()
    assert abs(space.K - K).max() <= 1e-13 * abs(K).max()


def test_stiffness_is_gradient_product_and_kills_constants(space):
    GtAG = space.Gx.T @ (space.area[:, None] * space.Gx.toarray()) + space.Gy.T @ (
        space.area[:, None] * space.Gy.toarray()
    )
    assert np.abs(space.K.toarray() - GtAG).max() <= 1e-12 * np.abs(GtAG).max()
    assert np.abs(space.K @ np.ones(space.nnodes)).max() <= 1e-12


def test_mass_integrates_linear_functions_exactly(space):
    x, y = space.mesh.p
    one = np.ones(space.nnodes)
    # int (1 + x)(2 - y) over the polygonal disc, from the exact P1 integral of the product
    u, v = 1.0 + x, 2.0 - y
    exact = float(
        np.sum(
            space.area
            * (
                u[space.mesh.t].sum(0) * v[space.mesh.t].sum(0)
                + (u[space.mesh.t] * v[space.mesh.t]).sum(0)
            )
            / 12.0
        )
    )
    assert abs(u @ space.M @ v - exact) <= 1e-12 * abs(exact)
    assert abs(one @ space.M @ one - space.area.sum()) <= 1e-12
    assert np.allclose(space.M @ one, space.node_volumes(), rtol=1e-12)
