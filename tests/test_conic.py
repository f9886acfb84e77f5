"""Tests of the conic backends :mod:`femsand.solvers.ipm` (Clarabel reference and IPM)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import skfem
from projection_cases import CASES, check_kkt, make_problem, point_load

from femsand.errors import ConvergenceError
from femsand.solvers.clarabel import solve_clarabel
from femsand.solvers.ipm import shifted_start, solve_ipm
from femsand.solvers.newton import CHOLMOD_BINDINGS, _binding_available
from femsand.solvers.projection import ProjectionProblem


@pytest.mark.parametrize("case", CASES)
def test_clarabel_kkt(case, request):
    prob = request.getfixturevalue(case)
    sol = solve_clarabel(prob)
    assert sol.residuals["status"] == "Solved"
    assert sol.linear_solves == sol.iterations > 0
    check_kkt(prob, sol)


def test_clarabel_settings_are_passed_on_and_checked(request, clarabel_refs):
    case = CASES[0]
    prob = request.getfixturevalue(case)
    fast = {"equilibrate_enable": False, "iterative_refinement_enable": False}
    sol = solve_clarabel(prob, tol=1e-8, settings=fast)
    check_kkt(prob, sol)
    ref = clarabel_refs[case]
    assert np.max(np.abs(sol.x - ref.x)) <= 1e-3 * np.max(np.abs(ref.x))
    with pytest.raises(ConvergenceError):  # the settings override the arguments
        solve_clarabel(prob, max_iter=50, settings={"max_iter": 2})
    with pytest.raises(ValueError, match="unknown Clarabel setting 'no_such'"):
        solve_clarabel(prob, settings={"no_such": 1})


@pytest.mark.parametrize("case", CASES)
def test_ipm_agrees_with_clarabel(case, request, clarabel_refs):
    prob = request.getfixturevalue(case)
    ref = clarabel_refs[case]
    sol = solve_ipm(prob)
    assert sol.residuals["gap"] <= 1e-10
    assert sol.linear_solves >= sol.iterations > 0
    check_kkt(prob, sol)
    xs = np.max(np.abs(ref.x))
    assert np.max(np.abs(sol.x - ref.x)) <= 1e-6 * xs
    # lam itself is not unique (about twice as many triangles as nodes); its nodal
    # divergence G^T A lam = b - M x is, and must agree to the accuracy of x
    div = prob.stationarity_residual(np.zeros(prob.n), sol.lam)
    div_ref = prob.stationarity_residual(np.zeros(prob.n), ref.lam)
    assert np.max(np.abs(div - div_ref)) <= 1e-6 * np.max(np.abs(div_ref))


@pytest.mark.parametrize("case", CASES)
def test_ipm_with_centrality_correctors_agrees_with_clarabel(case, request, clarabel_refs):
    prob = request.getfixturevalue(case)
    ref = clarabel_refs[case]
    sol = solve_ipm(prob, centrality=2)
    check_kkt(prob, sol)
    assert np.max(np.abs(sol.x - ref.x)) <= 1e-6 * np.max(np.abs(ref.x))
    # each corrector is one more solve with the iteration's factorisation
    assert sol.residuals["solves"] >= 2 * sol.linear_solves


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
            ones @ square_walls.b
        )


def test_inactive_constraint_gives_plain_projection(square_walls):
    """A load too small to steepen anything: x = M^-1 b and lam = 0."""
    prob = ProjectionProblem(
        M=square_walls.M,
        b=square_walls.M @ np.full(square_walls.n, 0.2),
        Gx=square_walls.Gx,
        Gy=square_walls.Gy,
        c=square_walls.c,
        area=square_walls.area,
        k=square_walls.k,
    )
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


def test_ipm_warm_start_from_a_stored_iterate(disk_open):
    # the default warm start: the most advanced stored iterate that fits the new step
    cold = solve_ipm(disk_open)  # nothing to start from: cold, and stores its iterates
    assert np.isnan(cold.residuals["warm_level"])
    assert list(cold.state["warm_levels"]) == [1e-2, 1e-3, 3e-4]
    same = solve_ipm(disk_open, warm=cold)  # the same problem: the deepest level fits
    assert same.residuals["warm_level"] == 3e-4
    assert same.iterations < cold.iterations
    assert np.max(np.abs(same.x - cold.x)) <= 1e-6 * np.max(np.abs(cold.x))
    # a step whose load changed by 20 %: neither a stored iterate nor the shifted solution
    # fits (dual residuals 0.17 > 2e-2 and > 0.1), the start is cold
    other = dataclasses.replace(disk_open, b=1.2 * disk_open.b)
    moved = solve_ipm(other, warm=cold)
    assert moved.residuals["warm_start"] == "cold" and np.isnan(moved.residuals["warm_level"])
    assert moved.iterations == solve_ipm(other, warm_start=False).iterations


def test_ipm_superlu_fallback_matches(disk_open, clarabel_refs):
    a = solve_ipm(disk_open, factorization="superlu")
    assert a.residuals["backend"] == "superlu"
    ref = clarabel_refs["disk_open"]
    assert np.max(np.abs(a.x - ref.x)) <= 1e-6 * np.max(np.abs(ref.x))


def test_ipm_takes_cholmod_from_the_declared_dependency(disk_open):
    # cvxopt is a dependency of femsand: a plain install gives the interior point CHOLMOD
    res = solve_ipm(disk_open).residuals
    assert (res["backend"], res["binding"]) == ("cholmod", "cvxopt")


@pytest.mark.parametrize("binding", CHOLMOD_BINDINGS)
def test_ipm_every_cholmod_binding_matches_clarabel(disk_open, clarabel_refs, binding):
    if not _binding_available(binding):
        pytest.skip(f"{binding} not installed")
    a = solve_ipm(disk_open, factorization=binding)
    assert a.residuals["binding"] == binding
    ref = clarabel_refs["disk_open"]
    assert np.max(np.abs(a.x - ref.x)) <= 1e-6 * np.max(np.abs(ref.x))


def test_ipm_reuses_pattern_on_same_mesh(disk_open):
    import pickle

    first = solve_ipm(disk_open)
    # the cold start (warm_start=False): the same iteration on the reused pattern
    again = solve_ipm(disk_open, warm=first, warm_start=False)
    assert again.state["cache"] is first.state["cache"]
    assert np.max(np.abs(again.x - first.x)) <= 1e-12 * np.max(np.abs(first.x))
    pickle.dumps(again.state)  # checkpointable: the numeric factor is dropped
    # a different problem on another mesh does not take the cache
    other = skfem.MeshTri.init_circle(3)
    N = other.nvertices
    prob, _ = make_problem(
        other,
        np.zeros(N),
        point_load(other, (0.0, 0.0), 0.1),
        np.zeros(N),
        1.0,
        other.boundary_nodes(),
    )
    sol = solve_ipm(prob, warm=first)
    assert sol.state["cache"] is not first.state["cache"]


def test_zero_load_gives_zero(disk_open):
    prob = ProjectionProblem(
        M=disk_open.M,
        b=np.zeros(disk_open.n),
        Gx=disk_open.Gx,
        Gy=disk_open.Gy,
        c=disk_open.c,
        area=disk_open.area,
        k=disk_open.k,
    )
    for solver in (solve_clarabel, solve_ipm):
        sol = solver(prob)
        assert np.max(np.abs(sol.x)) <= 1e-8
        assert np.max(np.abs(sol.lam)) <= 1e-8


def _interior_cones(rng, T):
    v = rng.standard_normal((3, T))
    v[0] = np.sqrt(v[1] ** 2 + v[2] ** 2) * (1.0 + rng.random(T)) + 1e-3
    return v


@pytest.mark.parametrize("block", [5, 64, 10**6])
def test_cone_algebra_identities_in_blocks(monkeypatch, block):
    """The Nesterov-Todd scaling and the Jordan algebra, evaluated block by block (and in
    one block), satisfy their defining identities cone by cone."""
    from femsand.solvers import cones

    monkeypatch.setattr(cones, "BLOCK", block)
    rng = np.random.default_rng(3)
    T = 203  # not a multiple of the blocks
    s, z, u = _interior_cones(rng, T), _interior_cones(rng, T), rng.standard_normal((3, T))
    W = cones.NTScaling(s, z)
    lam = W.lam
    np.testing.assert_allclose(W.winv(s), lam, rtol=1e-12, atol=1e-12)  # W z = W^-1 s
    np.testing.assert_allclose(W.winv(W.w(u)), u, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(W.winv2(u), W.winv(W.winv(u)), rtol=1e-11, atol=1e-12)
    jl = np.sqrt(lam[0] ** 2 - lam[1] ** 2 - lam[2] ** 2)
    np.testing.assert_allclose(W.lnrm, jl, rtol=1e-10)
    np.testing.assert_allclose(cones.jnorm(s) * cones.jnorm(z), jl**2, rtol=1e-10)
    np.testing.assert_allclose(
        cones.jdiv(lam, cones.jprod(lam, u), W.lnrm), u, rtol=1e-10, atol=1e-10
    )
    # the step length: lam + a d stays in every cone and touches the boundary of one
    d = rng.standard_normal((3, T))
    a = W.max_step(d)
    v = lam + a * d
    gap = v[0] - np.sqrt(v[1] ** 2 + v[2] ** 2)
    assert gap.min() >= -1e-12 * np.abs(v).max()
    assert np.abs(gap).min() <= 1e-9 * np.abs(v).max()
    v = lam + 1.01 * a * d
    assert (v[0] - np.sqrt(v[1] ** 2 + v[2] ** 2)).min() < 0


def test_ipm_answer_does_not_depend_on_the_blocks(monkeypatch, disk_open):
    from femsand.solvers import cones

    one = solve_ipm(disk_open)
    monkeypatch.setattr(cones, "BLOCK", 37)
    many = solve_ipm(disk_open)
    assert many.iterations == one.iterations
    np.testing.assert_allclose(many.x, one.x, rtol=0, atol=1e-12 * np.abs(one.x).max())


def test_shifted_start_is_interior_and_checks_its_shapes():
    import femsand as fs

    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.2, open="all")
    model = fs.VariationalModel(dom, k=1.0, source=fs.PointSource((0.5, 0.5), 1.0))
    problem = dataclasses.replace(model.problem, b=0.05 * model.load(0.0)[model.free])
    T = problem.ntri
    rng = np.random.default_rng(0)
    lam = rng.normal(size=(T, 2))
    x, s, z = shifted_start(problem, rng.normal(size=problem.n), lam)
    assert np.all(s[0] > np.hypot(s[1], s[2])) and np.all(z[0] > np.hypot(z[1], z[2]))
    np.testing.assert_array_equal(z[1:], -lam.T)  # the multiplier is kept
    sol = solve_ipm(problem, start=(x, s, z))
    assert sol.residuals["warm_start"] == "given" and sol.residuals["status"] == "solved"
    with pytest.raises(ValueError, match="shape"):
        shifted_start(problem, np.zeros(problem.n + 1), lam)
    # a load that is round-off next to the multiplier still gives an interior start
    tiny = dataclasses.replace(problem, b=1e-18 * problem.b)
    x, s, z = shifted_start(tiny, rng.normal(size=problem.n), 1e3 * lam)
    assert np.all(s[0] > np.hypot(s[1], s[2])) and np.all(z[0] > np.hypot(z[1], z[2]))
