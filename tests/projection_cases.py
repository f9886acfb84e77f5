"""Small projection problems built independently of femsand.mesh.p1, and their KKT check.

Shared by the tests of every projection backend (fixtures re-exported by conftest.py).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
import skfem

from femsand.solvers.clarabel import solve_clarabel
from femsand.solvers.projection import ProjectionProblem

# ---------------------------------------------------------------------------------------
# problem construction (independent of femsand.mesh.p1 on purpose)
# ---------------------------------------------------------------------------------------


def p1_gradients(mesh):
    """Per-triangle gradients of the P1 hat functions, as (T, N) matrices, and areas."""
    p, t = mesh.p, mesh.t
    x0, y0 = p[0, t[0]], p[1, t[0]]
    x1, y1 = p[0, t[1]], p[1, t[1]]
    x2, y2 = p[0, t[2]], p[1, t[2]]
    det = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    gx = np.stack([y1 - y2, y2 - y0, y0 - y1]) / det
    gy = np.stack([x2 - x1, x0 - x2, x1 - x0]) / det
    T, N = t.shape[1], p.shape[1]
    rows = np.tile(np.arange(T), 3)
    Gx = sp.csr_matrix((gx.ravel(), (rows, t.ravel())), shape=(T, N))
    Gy = sp.csr_matrix((gy.ravel(), (rows, t.ravel())), shape=(T, N))
    return Gx, Gy, 0.5 * np.abs(det)


def mass_matrix(mesh):
    @skfem.BilinearForm
    def mass(u, v, w):
        return u * v

    return mass.assemble(skfem.Basis(mesh, skfem.ElementTriP1())).tocsr()


def make_problem(mesh, h_prev, F, h0, k, dirichlet):
    """One implicit Euler step: b = M h_prev + F, Dirichlet nodes eliminated with h = h0."""
    N = mesh.nvertices
    M = mass_matrix(mesh)
    Gx, Gy, area = p1_gradients(mesh)
    free = np.setdiff1d(np.arange(N), dirichlet)
    hD = np.zeros(N)
    hD[dirichlet] = h0[dirichlet]
    b = (M @ h_prev + F - M @ hD)[free]
    c = np.column_stack((Gx @ hD, Gy @ hD))
    prob = ProjectionProblem(
        M=M[free][:, free].tocsr(),
        b=b,
        Gx=Gx[:, free].tocsr(),
        Gy=Gy[:, free].tocsr(),
        c=c,
        area=area,
        k=np.full(mesh.nelements, float(k)),
    )
    return prob, free


def point_load(mesh, x0, amount):
    F = np.zeros(mesh.nvertices)
    F[np.argmin(np.sum((mesh.p - np.asarray(x0)[:, None]) ** 2, axis=0))] = amount
    return F


@pytest.fixture(scope="module")
def disk_open():
    """Unit-disk-like mesh scaled by 2, all boundary open (h0 = 0), point source."""
    mesh = skfem.MeshTri.init_circle(4).scaled(2.0)
    N = mesh.nvertices
    prob, _ = make_problem(
        mesh,
        np.zeros(N),
        point_load(mesh, (0.0, 0.0), 1.0),
        np.zeros(N),
        1.0,
        mesh.boundary_nodes(),
    )
    return prob


@pytest.fixture(scope="module")
def square_walls():
    """Refined unit square, walls only (no Dirichlet node), prior surface plus point load."""
    mesh = skfem.MeshTri.init_sqsymmetric().refined(4)
    N = mesh.nvertices
    x, y = mesh.p
    h_prev = 0.05 + 0.5 * np.maximum(0.0, 0.3 - np.hypot(x - 0.3, y - 0.3))  # slope 0.5 < k
    prob, _ = make_problem(
        mesh,
        h_prev,
        point_load(mesh, (0.25, 0.25), 0.03),
        np.zeros(N),
        1.0,
        np.array([], dtype=int),
    )
    return prob


@pytest.fixture(scope="module")
def square_sloped():
    """Refined square on a sloped support h0 (|grad h0| = 0.5 < k = 0.8), left side open."""
    mesh = skfem.MeshTri.init_sqsymmetric().refined(4)
    x, y = mesh.p
    h0 = 0.3 * x + 0.4 * y
    dirichlet = np.flatnonzero(np.isclose(x, 0.0))
    prob, _ = make_problem(mesh, h0, point_load(mesh, (0.6, 0.5), 0.05), h0, 0.8, dirichlet)
    return prob


CASES = ["disk_open", "square_walls", "square_sloped"]


def check_kkt(prob, sol, stat_tol=1e-7):
    r = prob.stationarity_residual(sol.x, sol.lam)
    assert np.linalg.norm(r) <= stat_tol * max(np.linalg.norm(prob.b), 1e-300)
    g = prob.gradients(sol.x)
    assert np.all(np.hypot(g[:, 0], g[:, 1]) <= prob.k * (1 + 1e-6))
    # multiplier points along the gradient and vanishes off the active set
    mu = np.hypot(sol.lam[:, 0], sol.lam[:, 1])
    gn = np.hypot(g[:, 0], g[:, 1])
    scale = mu.max()
    assert scale > 0
    inactive = gn < prob.k * (1 - 1e-3)
    assert np.all(mu[inactive] <= 1e-4 * scale)
    active = mu > 1e-3 * scale
    cosang = np.einsum("ij,ij->i", sol.lam[active], g[active]) / (mu[active] * gn[active])
    assert np.all(cosang > 1 - 1e-4)


@pytest.fixture(scope="module")
def clarabel_refs(disk_open, square_walls, square_sloped):
    """Tight Clarabel references (at tol 1e-10 its x is only good to a few 1e-6)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # AlmostSolved at 1e-12 is fine here
        return {
            name: solve_clarabel(prob, tol=1e-12)
            for name, prob in [
                ("disk_open", disk_open),
                ("square_walls", square_walls),
                ("square_sloped", square_sloped),
            ]
        }
