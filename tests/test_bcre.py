"""The modified BCRE model: axisymmetric reference, the nu -> 0 limit (the exact cone of the
variational model), conservation, positivity, slope bound, quasistationary limit, errors.

The growth runs use the quarter disc (walls on x = 0 and y = 0, open arc), which for a
source at the origin is exactly the full axisymmetric problem at a quarter of the cost.
"""

import importlib.util
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

import femsand as fs
from femsand.analysis.profiles import radial_l2_error, radial_profile, tail_length
from femsand.errors import ConvergenceError, InputError, SolverFallbackWarning
from femsand.models.bcre import BCREModel

DATA = Path(__file__).resolve().parent / "data" / "bcre_radial_reference.npz"
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
T_END = math.pi / 3  # the exact cone then has height H = 1 (Q = k = 1)
MESH_H = 0.045  # pile-region mesh size of the growth runs
_RUNS: dict = {}


@pytest.fixture(scope="module")
def reference():
    return np.load(DATA)


@pytest.fixture(scope="module")
def growth_domain():
    return fs.Domain.quarter_disk(
        1.5, MESH_H, h_center=MESH_H / 4, r_center=0.06, r_pile=1.35, h_outer=3 * MESH_H
    )


def growth(domain, nu):
    """Pile under a disc source (Q = 1, a = 0.05), lam = 0.1 nu, up to t = pi/3 (cached)."""
    if nu not in _RUNS:
        model = BCREModel(
            domain,
            k=1.0,
            nu=nu,
            lam=0.1 * nu,
            source=fs.DiskSource((0.0, 0.0), radius=0.05, rate=1.0),
        )
        _RUNS[nu] = model.run(t_end=T_END)
    return _RUNS[nu]


def cone_distance(domain, h):
    r = np.linspace(0.0, 2.0, 4001)
    return radial_l2_error(domain, h, r, fs.analytic.cone(r, 0 * r, T_END))


def profile_tail(domain, h):
    r = np.linspace(0.0, 1.45, 1451)
    return tail_length(r, radial_profile(domain, h, r))[0]


# ---------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("nu", [0.2, 0.01])
def test_profile_matches_axisymmetric_reference(growth_domain, reference, nu):
    res = growth(growth_domain, nu)
    err = radial_l2_error(growth_domain, res.h, reference[f"r_nu{nu}"], reference[f"h_nu{nu}"])
    # 0.0086 / 0.0073 at this mesh size; nu 5 % too large gives 0.0133 at nu = 0.2 (a
    # nu 5 % too small moves the profile the way the mesh error does: 0.0047)
    assert err < 0.011, f"relative L2 distance to the reference {err:.4f}"
    # the apex and the rolling layer at mid-flank agree too (m carries the O(h)
    # streamwise diffusion of the upwinding: about -6 % at this mesh size)
    r = np.array([0.3, 0.6])
    prof_m = radial_profile(growth_domain, res.m, r)
    ref_m = np.interp(r, reference[f"r_nu{nu}"], reference[f"m_nu{nu}"])
    np.testing.assert_allclose(prof_m, ref_m, rtol=0.12)
    assert res.h.max() == pytest.approx(reference[f"h_nu{nu}"][0], abs=0.02)
    # the adaptive integrator stays far below the paper's 1e5 steps
    assert res.accepted <= 300


def test_small_nu_tends_to_the_variational_cone(growth_domain):
    nus = (0.2, 0.05, 0.01)
    dist = [cone_distance(growth_domain, growth(growth_domain, nu).h) for nu in nus]
    tails = [profile_tail(growth_domain, growth(growth_domain, nu).h) for nu in nus]
    assert dist[0] > dist[1] > dist[2], dist
    assert dist[2] < 0.02, dist
    assert dist[0] > 0.1  # nu = 0.2 is visibly not a cone (reference: 0.126)
    assert tails[0] > tails[1] > tails[2], tails
    assert tails[0] > 0.15 and tails[2] < 0.08, tails


# ---------------------------------------------------------------------------- invariants
@pytest.mark.parametrize("nu", [0.2, 0.05, 0.01])
def test_balance_positivity_and_slope_bound_every_step(growth_domain, nu):
    res = growth(growth_domain, nu)
    assert res.balance_error.max() < 1e-8
    np.testing.assert_allclose(res.inflow, res.times / 4, rtol=1e-12)  # a quarter of Q = 1
    assert res.min_m.min() >= -1e-12
    assert np.isfinite(res.h).all() and np.isfinite(res.m).all()
    assert res.max_slope_ratio.max() <= 1.0 + 1e-3
    assert np.all(np.abs(res.outflow) < 1e-12)  # the pile never reaches the open arc
    assert res.iterations.shape == res.step_sizes.shape == (res.accepted,)
    assert np.all(res.linear_solves >= res.iterations)


def test_outflow_walls_support_and_diffusion_balance():
    # a bin open on the right only, sloped support, both diffusions: material leaves
    dom = fs.Domain.rectangle((0.0, 0.0), (1.0, 0.5), h=0.07, open="right")
    model = BCREModel(
        dom,
        k=1.0,
        nu=0.1,
        lam=0.01,
        eps_h=1e-3,
        eps_m=2e-3,
        support=lambda x, y: 0.3 * (1.0 - x),
        source=fs.DiskSource((0.6, 0.25), 0.1, 1.0),
    )
    res = model.run(t_end=0.6)
    assert res.outflow[-1] > 0.05 * res.inflow[-1]
    assert res.balance_error.max() < 1e-8
    assert res.min_m.min() >= -1e-12
    assert res.max_slope_ratio.max() <= 1.0 + 1e-3
    assert np.isfinite(res.h).all() and res.h.max() > res.h0.max()


def test_fixed_steps_land_on_the_grid_and_conserve():
    dom = fs.Domain.quarter_disk(1.0, 0.1, h_center=0.03, r_center=0.06)
    model = BCREModel(dom, nu=0.05, lam=0.005, source=fs.DiskSource((0, 0), 0.05, 1.0))
    res = model.run(t_end=0.1, dt=0.02)
    # every grid time is reached exactly; a step whose Newton iteration fails (here the
    # first one, from m = 0) is split, and the substeps are recorded
    grid = np.array([0, 0.02, 0.04, 0.06, 0.08, 0.1])
    assert np.isin(grid, res.times).all() and res.times[-1] == 0.1
    assert res.step_sizes.max() <= 0.02 * (1 + 1e-12)
    assert np.isnan(res.error_estimates).all()
    assert res.balance_error.max() < 1e-8
    assert res.volume[-1] + 0.005 * res.rolling_volume[-1] == pytest.approx(0.1 / 4, rel=1e-9)


# ---------------------------------------------------------------------------- lam = 0
def test_quasistationary_model_is_the_small_lambda_limit():
    dom = fs.Domain.quarter_disk(1.0, 0.07, h_center=0.02, r_center=0.06)
    src = fs.DiskSource((0.0, 0.0), 0.05, 1.0)
    runs = {
        lam: BCREModel(dom, nu=0.05, lam=lam, source=src).run(t_end=0.2)
        for lam in (0.0, 1e-4, 1e-2)
    }
    q, small, large = runs[0.0], runs[1e-4], runs[1e-2]
    assert q.rolling_volume[-1] > 0 and q.min_m.min() >= -1e-12
    assert q.balance_error.max() < 1e-8 and small.balance_error.max() < 1e-8
    from femsand.mesh.p1 import p1_space

    M = p1_space(dom.mesh).M

    def dist(a, b):
        e = a - b
        return math.sqrt(e @ M @ e / (b @ M @ b))

    assert dist(small.h, q.h) < 1e-3  # measured 1.3e-4
    assert dist(small.m, q.m) < 1e-3  # measured 1.3e-5
    assert dist(large.h, q.h) > dist(small.h, q.h)  # and lam = 1e-2 is farther away


# ---------------------------------------------------------------------------- linear solvers
def _small_growth(linear_solver, **kw):
    dom = fs.Domain.quarter_disk(1.0, 0.08, h_center=0.025, r_center=0.06)
    model = BCREModel(
        dom,
        nu=0.05,
        lam=0.005,
        source=fs.DiskSource((0, 0), 0.05, 1.0),
        linear_solver=linear_solver,
        **kw,
    )
    return model, model.run(t_end=0.3, dt=0.02)


@pytest.fixture(scope="module")
def direct_growth():
    return _small_growth("direct")


@pytest.mark.parametrize("solver", ["amg", "ilu"])
def test_krylov_solvers_match_the_direct_solver_to_the_newton_tolerance(direct_growth, solver):
    ref_model, ref = direct_growth
    with warnings.catch_warnings():
        warnings.simplefilter("error", SolverFallbackWarning)  # no fallback may hide here
        model, res = _small_growth(solver)
    assert model.linear_method == solver and ref_model.linear_method == "direct"
    assert model.profile["krylov_iterations"] > res.total_linear_solves
    assert model.profile["factorizations"] == 0 and model.profile["fallbacks"] == 0
    np.testing.assert_array_equal(res.times, ref.times)
    tol = 10 * ref_model.newton_tol  # Newton stops at newton_tol of max|h - h0|, max m
    assert np.abs(res.h - ref.h).max() <= tol * np.abs(ref.h - ref.h0).max()
    assert np.abs(res.m - ref.m).max() <= tol * np.abs(ref.m).max()
    np.testing.assert_allclose(res.volume, ref.volume, rtol=tol, atol=0)
    np.testing.assert_allclose(res.rolling_volume, ref.rolling_volume, rtol=tol, atol=1e-15)
    assert res.balance_error.max() < 1e-8  # the volume balance holds with inexact solves
    assert ref.volume[-1] > 0.05  # a real pile: 0.3 / 4 delivered


def test_nested_dissection_order_gives_the_colamd_run(direct_growth):
    ref_model, ref = direct_growth
    assert ref_model._solver.order is not None  # the default: nested dissection
    dom = fs.Domain.quarter_disk(1.0, 0.08, h_center=0.025, r_center=0.06)
    model = BCREModel(dom, nu=0.05, lam=0.005, source=fs.DiskSource((0, 0), 0.05, 1.0))
    model.nested_dissection = False
    res = model.run(t_end=0.3, dt=0.02)
    assert model._solver.order is None  # the run factorised with COLAMD
    assert res.total_iterations == ref.total_iterations
    assert np.abs(res.h - ref.h).max() <= 1e-10 * np.abs(ref.h - ref.h0).max()
    np.testing.assert_allclose(res.m, ref.m, rtol=0, atol=1e-10 * ref.m.max())


def test_reused_newton_matrices_give_the_full_newton_answer(direct_growth):
    """The simplified Newton iteration (matrices reused while that pays) and full Newton
    (a new matrix every iteration) stop within the Newton tolerance of each other, with
    far fewer factorisations."""
    ref_model, ref = direct_growth
    dom = fs.Domain.quarter_disk(1.0, 0.08, h_center=0.025, r_center=0.06)
    model = BCREModel(dom, nu=0.05, lam=0.005, source=fs.DiskSource((0, 0), 0.05, 1.0))
    model.reuse = False
    full = model.run(t_end=0.3, dt=0.02)
    assert full.total_factorizations == full.total_iterations
    assert ref.total_factorizations < 0.5 * full.total_factorizations
    tol = 10 * ref_model.newton_tol
    assert np.abs(full.h - ref.h).max() <= tol * np.abs(ref.h - ref.h0).max()
    assert np.abs(full.m - ref.m).max() <= tol * ref.m.max()
    assert full.balance_error.max() < 1e-9 and ref.balance_error.max() < 1e-9


def test_direct_profile_counts_every_factorisation(direct_growth):
    model, res = direct_growth
    p = model.profile
    assert p["factorizations"] == res.total_factorizations > 0
    parts = p["assembly"] + p["factor"] + p["solve"] + p["estimate"]
    assert 0 < parts <= p["total"] <= res.seconds
    assert p["precond"] == 0.0 and p["krylov_iterations"] == 0


def test_a_failing_krylov_solve_warns_and_falls_back_to_superlu(direct_growth):
    _, ref = direct_growth
    with pytest.warns(SolverFallbackWarning, match="relative residual .* solving with SuperLU"):
        model, res = _small_growth("ilu", krylov_maxiter=1, krylov_rtol=1e-14)
    assert model.profile["fallbacks"] > 0 and model.profile["factorizations"] > 0
    # the fallback solves exactly: the run is the direct one
    assert np.abs(res.h - ref.h).max() <= 1e-8 * np.abs(ref.h - ref.h0).max()


def test_auto_uses_the_direct_solver_on_small_meshes(coarse_disk):
    assert BCREModel(coarse_disk, source=1.0).linear_method == "direct"


# ---------------------------------------------------------------------------- numerics
def test_jacobian_matches_finite_differences():
    dom = fs.Domain.quarter_disk(1.0, 0.2, h_center=0.07, r_center=0.06)
    model = BCREModel(
        dom, nu=0.1, lam=0.01, eps_h=0.01, eps_m=0.02, source=fs.DiskSource((0, 0), 0.2, 1.0)
    )
    D = model.disc
    rng = np.random.default_rng(1)
    x, y = dom.mesh.p
    r = np.hypot(x, y)
    h = np.maximum(0.0, 0.8 - 0.9 * r) + 0.02 * rng.standard_normal(D.N)
    h[D.fixed] = 0.3 * rng.random(D.fixed.size)  # steep near the arc: outflow
    m = np.abs(rng.standard_normal(D.N))
    F, dt = model.load(0.1), 0.01
    hn, mn = 0.9 * h, 0.5 * m
    _check_jacobian(D, D.evaluate(h, m), h, m, hn, mn, dt, F)


def _check_jacobian(D, ev, h, m, hn, mn, dt, F, e=1e-7):
    """The assembled Newton matrix at (h, m) against central differences of the
    residual, column by column."""
    J = D.jacobian(dt, ev).toarray()
    x0 = np.concatenate((h, m))
    Jfd = np.empty_like(J)
    for j in range(x0.size):
        cols = []
        for sgn in (1, -1):
            xs = x0.copy()
            xs[j] += sgn * e
            evs = D.evaluate(xs[: D.N], xs[D.N :], jacobian=False)
            cols.append(D.residual(xs[: D.N], xs[D.N :], hn, mn, dt, F, evs)[0])
        Jfd[:, j] = (cols[0] - cols[1]) / (2 * e)
    assert np.abs(J - Jfd).max() < 1e-7 * np.abs(J).max()


def _partly_wet_state(D, dom, rng):
    """A pile on the inner part (h = 0 and m = 0 beyond), rolling grains inside r < 0.5
    and (if ``arc``) on a patch at the open arc, where they leave."""
    x, y = dom.mesh.p
    r = np.hypot(x, y)
    h = np.maximum(0.0, 0.6 - r) * (1.0 + 0.05 * rng.standard_normal(D.N))
    m = np.where(r < 0.5, np.abs(rng.standard_normal(D.N)), 0.0)
    return h, m, r, y


def _whole_mesh_reference(D, h, m, dt):
    """Reference of the exchange, transport and outflow terms and of the Newton matrix
    (dense): every triangle, every node, blocks summed by COO assembly."""
    N, t = D.N, D.t
    loc = D.local(h)
    Psi, sigma = D.upwind_psi(loc["q"])
    E = D.V * m * Psi / D.nu
    L, dLm = D.transport(loc["s"], None, m[t])
    Lm = np.bincount(t.ravel(), weights=np.einsum("tij,tj->ti", L, m[t]).ravel(), minlength=N)
    gn = -(loc["g"][D.bf_tri] * D.bf_n).sum(axis=1)
    bw = D.bf_half * np.maximum(gn, 0.0)
    B = np.bincount(D.bf_nodes.ravel(), weights=(bw[:, None] * m[D.bf_nodes]).ravel(), minlength=N)
    dEh = -((D.V * m / D.nu)[t] * sigma)[:, :, None] * loc["dq"]
    dBh = (D.bf_half * (gn > 0))[:, None, None] * m[D.bf_nodes][:, :, None] * -D.bf_dn[:, None, :]
    ri, ci = np.repeat(t, 3, axis=1).ravel(), np.tile(t, (1, 3)).ravel()
    n = np.arange(N)
    parts = [
        (ri, ci, -dt * dEh + dt * D.eps_h * D.area[:, None, None] * D.G),
        (N + ri, ci, dt * (dLm + dEh)),
        (N + ri, N + ci, dt * L),
        (n, n, D.V),
        (N + n, N + n, D.lam * D.V + dt * D.V * Psi / D.nu),
        (N + D.bf_nodes.ravel(), N + D.bf_nodes.ravel(), dt * np.repeat(bw, 2)),
        (n, N + n, -dt * D.V * Psi / D.nu),
        (
            N + np.repeat(D.bf_nodes, 3, axis=1).ravel(),
            np.tile(t[D.bf_tri], (1, 2)).ravel(),
            dt * dBh,
        ),
    ]
    rows, cols, vals = (np.concatenate([np.ravel(p[k]) for p in parts]) for k in range(3))
    J = sp.coo_matrix((vals, (rows, cols)), shape=(2 * N, 2 * N)).toarray()
    J[D.fixed] = 0.0
    J[D.fixed, D.fixed] = 1.0
    return dict(E=E, Lm=Lm, B=B), J


@pytest.mark.parametrize("eps", [(0.0, 0.0), (0.01, 0.02)])
def test_active_triangle_assembly_equals_the_whole_mesh_sums(eps):
    dom = fs.Domain.quarter_disk(1.0, 0.08, h_center=0.03, r_center=0.06)
    model = BCREModel(dom, nu=0.1, lam=0.01, eps_h=eps[0], eps_m=eps[1])
    D = model.disc
    rng = np.random.default_rng(3)
    h, m, r, y = _partly_wet_state(D, dom, rng)
    arc = (y < 0.25) & (r > 0.8)  # grains leaving through the open arc
    m[arc] = np.abs(rng.standard_normal(arc.sum()))
    h[arc] = 0.15  # above the open boundary: the grains flow out
    h[D.fixed] = 0.05 * rng.random(D.fixed.size)
    ref, J_ref = _whole_mesh_reference(D, h, m, 0.01)
    for jacobian in (False, True):
        ev = D.evaluate(h, m, jacobian=jacobian)
        for key in ("E", "Lm", "B"):
            scale = np.abs(ref[key]).max()
            assert scale > 0
            np.testing.assert_allclose(ev[key], ref[key], rtol=0, atol=1e-14 * scale)
    # the restriction is exercised: some triangles dry, some flat (L = 0 there)
    assert 0 < ev["act"].size < D.t.shape[0]
    assert eps[1] > 0 or 0 < ev["tri"].size < D.t.shape[0]
    J = D.jacobian(0.01, ev).toarray()
    assert np.abs(J - J_ref).max() <= 1e-14 * np.abs(J_ref).max()


def test_jacobian_matches_finite_differences_with_dry_and_flat_triangles():
    dom = fs.Domain.quarter_disk(1.0, 0.12, h_center=0.05, r_center=0.06)
    model = BCREModel(dom, nu=0.1, lam=0.01, eps_h=0.01, source=fs.DiskSource((0, 0), 0.2, 1.0))
    D = model.disc
    h, m, _, _ = _partly_wet_state(D, dom, np.random.default_rng(4))
    F, dt = model.load(0.1), 0.01
    hn, mn = 0.9 * h, 0.5 * m
    ev = D.evaluate(h, m)
    assert 0 < ev["act"].size < D.t.shape[0] and 0 < ev["tri"].size < D.t.shape[0]
    _check_jacobian(D, ev, h, m, hn, mn, dt, F)


def test_newton_matrix_ordering_pairs_h_and_m_of_a_node():
    D = BCREModel(fs.Domain.quarter_disk(1.0, 0.2, h_center=0.07, r_center=0.06)).disc
    order = D.ordering
    assert np.array_equal(np.sort(order), np.arange(2 * D.N))
    assert np.array_equal(order[1::2], order[0::2] + D.N)


def test_newton_failure_raises_convergence_error():
    dom = fs.Domain.quarter_disk(1.0, 0.2, h_center=0.07, r_center=0.06)
    model = BCREModel(
        dom,
        nu=0.01,
        lam=0.001,
        source=fs.DiskSource((0, 0), 0.05, 1.0),
        max_newton=1,
        newton_tol=1e-300,
    )
    with pytest.raises(ConvergenceError, match=r"from t = 0 .*dt = .*residual") as err:
        model.run(t_end=1.0)
    assert err.value.iterations == 1


def test_vtk_series_has_the_fields(tmp_path):
    import meshio

    from femsand.io.vtk import read_pvd

    dom = fs.Domain.quarter_disk(1.0, 0.15, h_center=0.05, r_center=0.06)
    res = BCREModel(dom, nu=0.1, lam=0.01, source=fs.DiskSource((0, 0), 0.05, 1.0)).run(
        t_end=0.05, dt=0.025, output=str(tmp_path / "bcre")
    )
    steps = read_pvd(res.output)
    assert [t for t, _ in steps] == pytest.approx(list(res.times))
    assert {0.0, 0.025, 0.05} <= set(np.round(res.times, 12))
    last = meshio.read(steps[-1][1])
    for name in ("h", "thickness", "m"):
        assert name in last.point_data
    assert "slope" in last.cell_data
    np.testing.assert_allclose(last.point_data["m"], res.m)


# ---------------------------------------------------------------------------- inputs
@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(nu=0.0), "nu must be > 0"),
        (dict(nu=-0.1), "nu must be > 0"),
        (dict(nu=np.nan), "nu must be finite"),
        (dict(lam=-1e-3), "lam must be >= 0"),
        (dict(lam=np.inf), "lam must be finite"),
        (dict(eps_h=-1.0), "eps_h must be >= 0"),
        (dict(eps_m=-1.0), "eps_m must be >= 0"),
        (dict(eps_m=np.nan), "eps_m must be finite"),
        (dict(k=0.0), "k .* must be > 0"),
        (dict(k=-1.0), "k .* must be > 0"),
        (dict(k=np.nan), "k .* must be finite"),
        (dict(nu="0.1"), "nu must be a real number"),
        (dict(support=np.nan), "support has .* NaN"),
        (dict(support=lambda x, y: 2.0 * x), "steeper than k"),
        (dict(source=fs.PointSource((5.0, 0.0), 1.0)), "outside the domain"),
        (dict(linear_solver="gmres"), "linear_solver must be one of 'auto', 'direct'"),
        (dict(linear_solver=None), "linear_solver must be one of"),
        (dict(krylov_rtol=0.0), "krylov_rtol must be > 0"),
        (dict(krylov_maxiter=0), "krylov_maxiter must be a positive integer"),
    ],
)
def test_bad_parameters_raise_clear_errors(coarse_disk, kwargs, match):
    with pytest.raises(InputError, match=match):
        BCREModel(coarse_disk, **{"source": fs.PointSource((0, 0), 1.0), **kwargs}).run(t_end=0.01)


@pytest.mark.parametrize("t_end, dt", [(0.0, None), (np.nan, None), (1.0, -0.1), (1.0, 0.0)])
def test_bad_times_raise(coarse_disk, t_end, dt):
    with pytest.raises(InputError, match="must be a positive finite number"):
        BCREModel(coarse_disk, source=1.0).run(t_end=t_end, dt=dt)


# ---------------------------------------------------------------------------- example
def test_fig3_example_writes_a_picture_and_vtk(tmp_path):
    pytest.importorskip("matplotlib")
    from PIL import Image

    spec = importlib.util.spec_from_file_location("bcre_fig3", EXAMPLES / "bcre_fig3.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    runs = mod.main(out=str(tmp_path), small=True)
    png = np.asarray(Image.open(tmp_path / "bcre_fig3.png").convert("L"), dtype=float)
    assert png.shape[0] > 300 and png.std() > 10  # not blank
    assert (tmp_path / "bcre_nu0p2.pvd").is_file() and (tmp_path / "bcre_nu0p01.pvd").is_file()
    assert all(len(r.snapshots) == 4 for r in runs.values())
