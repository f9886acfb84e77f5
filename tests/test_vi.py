"""The variational model against exact solutions, conservation laws and Clarabel."""

import numpy as np
import pytest

import femsand as fs
from femsand import analytic


def _check_admissible(res, slope_tol=1e-6, thick_tol=1e-9):
    assert res.max_slope_ratio.max() <= 1.0 + slope_tol
    assert res.min_thickness.min() >= -thick_tol


def test_growing_cone_apex_and_volume():
    # mesh h ~ 0.02; the cone foot (radius H = 0.78 at t = 0.5) stays inside the unit disk
    dom = fs.Domain.disk(1.0, h=0.02)
    Q, k, t_end = 1.0, 1.0, 0.5
    res = fs.VariationalModel(dom, k=k, source=fs.PointSource((0.0, 0.0), Q)).run(
        t_end=t_end, dt=0.125
    )
    H = analytic.cone_height(t_end, Q, k)
    assert abs(res.h.max() / H - 1.0) < 0.02
    np.testing.assert_allclose(res.volume, Q * res.times, rtol=1e-6, atol=1e-12)
    assert np.all(np.abs(res.outflow) < 1e-9)
    _check_admissible(res)
    # the multiplier is the flux.  Per triangle it is a "river network"; averaged over
    # rings it is the radial flux of the exact cone during the last step,
    # (Q - pi r^2 dH/dt) / (2 pi r), exact in time for the implicit step.
    from femsand.mesh.p1 import p1_space

    area = p1_space(dom.mesh).area
    x, y = dom.mesh.p[:, dom.mesh.t].mean(axis=1)
    r = np.hypot(x, y)
    radial = (res.flux[:, 0] * x + res.flux[:, 1] * y) / r
    dH = H - analytic.cone_height(t_end - 0.125, Q, k)
    for r1 in (0.1, 0.2, 0.3, 0.4, 0.5):
        ring = (r > r1) & (r < r1 + 0.1)
        mean = (radial[ring] * area[ring]).sum() / area[ring].sum()
        rm = r1 + 0.05
        exact = (Q - np.pi * rm**2 * dH / 0.125) / (2 * np.pi * rm)
        assert mean == pytest.approx(exact, rel=0.03)
    np.testing.assert_allclose(res.m * k, np.hypot(*res.flux.T))


def test_uniform_source_on_open_table_converges():
    errors = {}
    for h in (0.2, 0.1, 0.05):
        dom = fs.Domain.rectangle((-1, -1), (1, 1), h=h)
        x, y = dom.mesh.p
        d = 1.0 - np.maximum(np.abs(x), np.abs(y))
        model = fs.VariationalModel(dom, k=1.0, source=1.0)
        for t in (0.5, 2.0):  # filling (plateau at w t) and steady roof k d
            res = model.run(t_end=t, dt=t / 2)
            errors[h, t] = np.abs(res.h - analytic.table(d, t, 1.0)).max()
            _check_admissible(res)
            assert res.balance_error.max() < 1e-8
    for t in (0.5, 2.0):
        e = [errors[h, t] for h in (0.2, 0.1, 0.05)]
        assert e[0] > e[1] > e[2], e
        assert e[2] < 0.01
        assert np.log2(e[0] / e[2]) / 2 > 0.4  # observed order of the max error


def test_walls_hold_material_up_to_the_open_side():
    # a table open on one side only: the steady state is k * (distance to the open side)
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.1, open="bottom")
    res = fs.VariationalModel(dom, k=0.7, source=1.0).run(t_end=2.0, dt=0.5)
    np.testing.assert_allclose(res.h, 0.7 * dom.mesh.p[1], atol=1e-6)
    assert res.balance_error.max() < 1e-8
    _check_admissible(res)
    # with all walls but the bottom the material that left equals inflow - volume
    assert res.outflow[-1] == pytest.approx(2.0 - 0.35, rel=1e-6)


def test_closed_container_conserves_volume_exactly():
    dom = fs.Domain.rectangle((-0.5, -0.5), (0.5, 0.5), h=0.05, open=[], wall="all")
    res = fs.VariationalModel(dom, k=1.0, source=fs.PointSource((0.0, 0.0), 1.0)).run(
        t_end=1.0, dt=0.1
    )
    np.testing.assert_allclose(res.volume, res.inflow, rtol=1e-10, atol=1e-14)
    assert np.all(res.outflow == 0.0)
    # the balance is measured from the surface: the solver's dual residual bounds it
    assert np.abs(res.step_balance).max() < 1e-9 * 0.1
    _check_admissible(res)
    # floor covered at t = 1: h = c - k |x|, with c fixed by the volume
    x, y = dom.mesh.p
    r = np.hypot(x, y)
    from femsand.mesh.p1 import p1_space

    c0 = p1_space(dom.mesh).integrate(r) / dom.area
    exact = analytic.closed_container(x, y, 1.0, area=dom.area, c0=c0)
    assert np.abs(res.h - exact).max() < 0.04  # P1 cone: O(h) near the apex
    # the level c(t) with dc/dt = Q / |Omega|
    assert np.median(res.h + r) == pytest.approx(exact[0] + r[0], rel=5e-3)


def test_sloped_support_stays_below_and_above():
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.1)
    support = lambda x, y: 0.4 * x + 0.2 * y
    res = fs.VariationalModel(
        dom, k=1.0, support=support, source=fs.DiskSource((0.5, 0.5), 0.1, 1.0)
    ).run(t_end=0.2, dt=0.05)
    assert np.all(res.h >= res.h0 - 1e-9)
    _check_admissible(res)
    assert res.balance_error.max() < 1e-8


@pytest.mark.filterwarnings("ignore:Clarabel AlmostSolved")
@pytest.mark.parametrize("solver, tol", [("alg2", 1e-11), ("ipm", 1e-10), ("al", 1e-9)])
@pytest.mark.parametrize("case", ["open-point", "walls-disk", "support-mixed"])
def test_solvers_agree_with_clarabel(solver, tol, case):
    if case == "open-point":
        dom = fs.Domain.disk(1.0, h=0.15)
        kw = dict(k=1.0, source=fs.PointSource((0.1, 0.0), 1.0))
    elif case == "walls-disk":
        dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.15, open=[], wall="all")
        kw = dict(k=0.8, source=fs.DiskSource((0.3, 0.6), 0.2, 2.0))
    else:
        dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.15, open="left")
        kw = dict(
            k=1.2, support=lambda x, y: 0.3 * y, source=[fs.PointSource((0.6, 0.5), 1.0), 0.5]
        )
    # the reference: Clarabel at gap 1e-12 (its error in h behaves like sqrt(gap))
    ref = fs.VariationalModel(dom, solver="clarabel", tol=1e-12, **kw).run(t_end=0.2, dt=0.1)
    res = fs.VariationalModel(dom, solver=solver, tol=tol, **kw).run(t_end=0.2, dt=0.1)
    scale = np.abs(ref.h - ref.h0).max()
    assert np.abs(res.h - ref.h).max() <= 1e-6 * scale
    assert res.iterations.min() > 0 and res.linear_solves.min() > 0


def test_alg2_non_convergence_raises_with_residual(coarse_disk):
    model = fs.VariationalModel(
        coarse_disk,
        k=1.0,
        source=fs.PointSource((0, 0), 1.0),
        solver="alg2",
        solver_options=dict(max_iter=5),
    )
    with pytest.raises(fs.ConvergenceError, match="did not converge in 5 iterations") as err:
        model.run(t_end=0.1, dt=0.1)
    assert err.value.residual > 1e-8


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(k=0.0), "k .* must be > 0"),
        (dict(k=-1.0), "k .* must be > 0"),
        (dict(k=np.nan), "NaN"),
        (dict(support=np.nan), "support has .* NaN"),
        (dict(support=lambda x, y: np.where(x > 0, np.inf, 0.0)), "NaN or infinite"),
        (dict(source=fs.PointSource((5.0, 0.0), 1.0)), "outside the domain"),
        (dict(solver="newton"), "unknown solver"),
    ],
)
def test_bad_model_input(coarse_disk, kwargs, match):
    with pytest.raises(ValueError, match=match):
        fs.VariationalModel(coarse_disk, **{"k": 1.0, **kwargs}).run(t_end=0.1, dt=0.1)


@pytest.mark.parametrize("t_end, dt", [(1.0, 0.0), (1.0, -0.1), (0.0, 0.1), (np.nan, 0.1)])
def test_bad_times_write_nothing(coarse_disk, tmp_path, t_end, dt):
    model = fs.VariationalModel(coarse_disk, k=1.0, source=fs.PointSource((0, 0), 1.0))
    with pytest.raises(fs.InputError, match="must be a positive finite number"):
        model.run(t_end=t_end, dt=dt, output=str(tmp_path / "run"))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_thousand_steps_in_a_closed_box_conserve_volume():
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.25, open=[], wall="all")
    src = fs.MovingSource([(0.2, 0.2), (0.8, 0.7)], speed=0.5, rate=1.0, mode="bounce")
    res = fs.VariationalModel(dom, k=1.0, source=src).run(t_end=1.0, dt=1e-3)
    assert len(res.times) == 1001
    np.testing.assert_allclose(res.volume, res.inflow, rtol=1e-10, atol=1e-15)
    assert np.abs(res.step_balance).max() < 1e-9 * 1e-3
    _check_admissible(res)


def test_auto_solver_warns_once_when_only_superlu(monkeypatch):
    from femsand.models import variational as vi

    monkeypatch.setattr(vi, "cholmod_available", lambda: False)
    monkeypatch.setattr(vi, "_WARNED_NO_CHOLMOD", False)
    assert vi.auto_solver(1000) == "ipm"  # small: SuperLU is fast enough
    with pytest.warns(RuntimeWarning, match="pip install cvxopt"):
        assert vi.auto_solver(vi.SUPERLU_IPM_LIMIT + 1) == "clarabel"
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert vi.auto_solver(vi.SUPERLU_IPM_LIMIT + 1) == "clarabel"  # once only
    monkeypatch.setattr(vi, "cholmod_available", lambda: True)
    assert vi.auto_solver(10 * vi.SUPERLU_IPM_LIMIT) == "ipm"


def test_flux_through_the_open_boundary_converges_to_the_outflow():
    # steady roof on the open unit disc under w = 1: the integral of q.n over Gamma1
    # (the multiplier, per triangle) against the outflow from the reaction of the
    # Dirichlet rows, two independent numbers; measured 0.70, 0.23, 0.086, 0.029
    dom = fs.Domain.disk(1.0, h=0.2)
    errs = []
    for _ in range(4):
        res = fs.VariationalModel(dom, k=1.0, source=1.0).run(t_end=1.5, dt=0.5)
        rate = (res.outflow[-1] - res.outflow[-2]) / 0.5
        assert rate == pytest.approx(dom.area, rel=1e-8)  # full: out = in
        errs.append(abs(fs.diagnostics.open_boundary_flux(dom, res.flux) / rate - 1))
        dom = dom.refined()
    orders = np.log2(np.array(errs[:-1]) / errs[1:])
    assert np.all(orders > 1.0) and errs[-1] < 0.05
