"""Tests of the conic backends :mod:`femsand.conic` (Clarabel reference and IPM)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import skfem

from femsand.conic import cholmod_available, solve_clarabel, solve_ipm
from femsand.errors import ConvergenceError
from femsand.projection import ProjectionProblem


# ---------------------------------------------------------------------------------------
# problem construction (independent of femsand.fem on purpose)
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
    prob = ProjectionProblem(M=M[free][:, free].tocsr(), b=b, Gx=Gx[:, free].tocsr(),
                             Gy=Gy[:, free].tocsr(), c=c, area=area,
                             k=np.full(mesh.nelements, float(k)))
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
    prob, _ = make_problem(mesh, np.zeros(N), point_load(mesh, (0.0, 0.0), 1.0),
                           np.zeros(N), 1.0, mesh.boundary_nodes())
    return prob


@pytest.fixture(scope="module")
def square_walls():
    """Refined unit square, walls only (no Dirichlet node), prior surface plus point load."""
    mesh = skfem.MeshTri.init_sqsymmetric().refined(4)
    N = mesh.nvertices
    x, y = mesh.p
    h_prev = 0.05 + 0.5 * np.maximum(0.0, 0.3 - np.hypot(x - 0.3, y - 0.3))  # slope 0.5 < k
    prob, _ = make_problem(mesh, h_prev, point_load(mesh, (0.25, 0.25), 0.03),
                           np.zeros(N), 1.0, np.array([], dtype=int))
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


def _check_kkt(prob, sol, stat_tol=1e-7):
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


@pytest.mark.parametrize("case", CASES)
def test_clarabel_kkt(case, request):
    prob = request.getfixturevalue(case)
    sol = solve_clarabel(prob)
    assert sol.residuals["status"] == "Solved"
    assert sol.linear_solves == sol.iterations > 0
    _check_kkt(prob, sol)


@pytest.fixture(scope="module")
def clarabel_refs(disk_open, square_walls, square_sloped):
    """Tight Clarabel references (at tol 1e-10 its x is only good to a few 1e-6)."""
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # AlmostSolved at 1e-12 is fine here
        return {name: solve_clarabel(prob, tol=1e-12) for name, prob in
                [("disk_open", disk_open), ("square_walls", square_walls),
                 ("square_sloped", square_sloped)]}


@pytest.mark.parametrize("case", CASES)
def test_ipm_agrees_with_clarabel(case, request, clarabel_refs):
    prob = request.getfixturevalue(case)
    ref = clarabel_refs[case]
    sol = solve_ipm(prob)
    assert sol.residuals["gap"] <= 1e-10
    assert sol.linear_solves >= sol.iterations > 0
    _check_kkt(prob, sol)
    xs = np.max(np.abs(ref.x))
    assert np.max(np.abs(sol.x - ref.x)) <= 1e-6 * xs
    # lam itself is not unique (about twice as many triangles as nodes); its nodal
    # divergence G^T A lam = b - M x is, and must agree to the accuracy of x
    div = prob.stationarity_residual(np.zeros(prob.n), sol.lam)
    div_ref = prob.stationarity_residual(np.zeros(prob.n), ref.lam)
    assert np.max(np.abs(div - div_ref)) <= 1e-6 * np.max(np.abs(div_ref))


def test_ipm_lam_agrees_with_clarabel(square_walls, clarabel_refs):
    """On this case both solvers reach the same multiplier to 1e-4 relative."""
    ref = clarabel_refs["square_walls"]
    sol = solve_ipm(square_walls)
    assert np.max(np.abs(sol.lam - ref.lam)) <= 1e-4 * np.max(np.abs(ref.lam))


def test_walls_conserve_volume(square_walls):
    """With walls only, G 1 = 0, so the step conserves volume: 1^T M x = 1^T b."""
    for solver in (solve_clarabel, solve_ipm):
        sol = solver(square_walls)
        ones = np.ones(square_walls.n)
        assert abs(ones @ (square_walls.M @ sol.x) - ones @ square_walls.b) <= 1e-8 * abs(
            ones @ square_walls.b)


def test_inactive_constraint_gives_plain_projection(square_walls):
    """A load too small to steepen anything: x = M^-1 b and lam = 0."""
    prob = ProjectionProblem(M=square_walls.M, b=square_walls.M @ np.full(square_walls.n, 0.2),
                             Gx=square_walls.Gx, Gy=square_walls.Gy, c=square_walls.c,
                             area=square_walls.area, k=square_walls.k)
    for solver in (solve_clarabel, solve_ipm):
        sol = solver(prob)
        assert np.max(np.abs(sol.x - 0.2)) <= 1e-6 * 0.2
        assert np.max(np.abs(sol.lam)) <= 1e-6


@pytest.mark.parametrize("solver", [solve_clarabel, solve_ipm])
def test_convergence_error_when_max_iter_too_small(disk_open, solver):
    with pytest.raises(ConvergenceError) as info:
        solver(disk_open, max_iter=2)
    assert info.value.iterations <= 2
    assert info.value.residual > 1e-10


def test_ipm_warm_start(disk_open):
    cold = solve_ipm(disk_open)
    warm = solve_ipm(disk_open, warm=cold, warm_start=True)
    assert np.max(np.abs(warm.x - cold.x)) <= 1e-6 * np.max(np.abs(cold.x))


def test_ipm_superlu_fallback_matches(disk_open, clarabel_refs):
    a = solve_ipm(disk_open, factorization="superlu")
    assert a.residuals["backend"] == "superlu"
    ref = clarabel_refs["disk_open"]
    assert np.max(np.abs(a.x - ref.x)) <= 1e-6 * np.max(np.abs(ref.x))


@pytest.mark.skipif(not cholmod_available(), reason="scikit-sparse not installed")
def test_ipm_uses_cholmod_when_available(disk_open):
    assert solve_ipm(disk_open).residuals["backend"] == "cholmod"


def test_ipm_reuses_pattern_on_same_mesh(disk_open):
    import pickle

    first = solve_ipm(disk_open)
    again = solve_ipm(disk_open, warm=first)
    assert again.state["cache"] is first.state["cache"]
    assert np.max(np.abs(again.x - first.x)) <= 1e-12 * np.max(np.abs(first.x))
    pickle.dumps(again.state)  # checkpointable: the numeric factor is dropped
    # a different problem on another mesh does not take the cache
    other = skfem.MeshTri.init_circle(3)
    N = other.nvertices
    prob, _ = make_problem(other, np.zeros(N), point_load(other, (0.0, 0.0), 0.1),
                           np.zeros(N), 1.0, other.boundary_nodes())
    sol = solve_ipm(prob, warm=first)
    assert sol.state["cache"] is not first.state["cache"]


def test_zero_load_gives_zero(disk_open):
    prob = ProjectionProblem(M=disk_open.M, b=np.zeros(disk_open.n), Gx=disk_open.Gx,
                             Gy=disk_open.Gy, c=disk_open.c, area=disk_open.area,
                             k=disk_open.k)
    for solver in (solve_clarabel, solve_ipm):
        sol = solver(prob)
        assert np.max(np.abs(sol.x)) <= 1e-8
        assert np.max(np.abs(sol.lam)) <= 1e-8
