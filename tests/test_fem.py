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


def test_gradient_blocks_are_the_sliced_gradient_operators(space):
    rng = np.random.default_rng(3)
    n, T = space.nnodes, space.area.size
    tris = np.sort(rng.choice(T, T // 3, replace=False))
    role = rng.integers(0, 3, n)  # free, held or neither, shuffled numbering
    free, held = (
        rng.permutation(np.flatnonzero(role == 0)),
        rng.permutation(np.flatnonzero(role == 1)),
    )
    got = space.gradient_blocks(tris, free, held)
    want = (
        space.Gx[tris][:, free],
        space.Gy[tris][:, free],
        space.Gx[tris][:, held],
        space.Gy[tris][:, held],
    )
    for g, w in zip(got, want):
        assert g.shape == w.shape and abs(g - w).max() == 0.0


def test_triangles_at_and_layers_match_the_whole_mesh_masks(space):
    rng = np.random.default_rng(5)
    t = space.mesh.t
    nodes = rng.choice(space.nnodes, 7, replace=False)
    mask = np.zeros(space.nnodes, dtype=bool)
    mask[nodes] = True
    assert np.array_equal(space.triangles_at(nodes), np.flatnonzero(mask[t].any(axis=0)))
    for n in (0, 1, 3):
        want = mask.copy()
        for _ in range(n):
            want[t[:, want[t].any(axis=0)].ravel()] = True
        assert np.array_equal(space.layers(nodes, n), np.flatnonzero(want))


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


def test_locate_points_inside_outside_and_on_the_boundary_like_a_brute_force_search():
    from femsand.mesh.p1 import locate_points

    mesh = Domain.quarter_disk(1.0, 0.1, h_center=0.02, r_center=0.1).mesh
    p, t = mesh.p, mesh.t
    rng = np.random.default_rng(5)
    # a disc around the corner (three quarters outside), a box around the mesh, nodes
    ang, rad = rng.uniform(0, 2 * np.pi, 400), 0.08 * np.sqrt(rng.random(400))
    xy = np.vstack(
        [
            np.column_stack((rad * np.cos(ang), rad * np.sin(ang))),
            rng.uniform(-0.2, 1.2, (300, 2)),
            p.T,
        ]
    )
    tri, bary = locate_points(mesh, xy)
    a, d1, d2 = p[:, t[0]], p[:, t[1]] - p[:, t[0]], p[:, t[2]] - p[:, t[0]]
    r = xy.T[:, :, None] - a[:, None, :]  # (2, P, T)
    det = d1[0] * d2[1] - d1[1] * d2[0]
    l1 = (r[0] * d2[1] - r[1] * d2[0]) / det
    l2 = (d1[0] * r[1] - d1[1] * r[0]) / det
    inside = (l1 >= -1e-12) & (l2 >= -1e-12) & (1 - l1 - l2 >= -1e-12)  # (P, T)
    assert np.array_equal(tri >= 0, inside.any(axis=1))
    assert 100 < (tri < 0).sum() < 600
    ok = tri >= 0
    assert inside[np.flatnonzero(ok), tri[ok]].all() and (bary[ok] >= -1e-12).all()
    np.testing.assert_allclose(
        np.einsum("pi,dpi->pd", bary[ok], p[:, t[:, tri[ok]].T]), xy[ok], atol=1e-14
    )
