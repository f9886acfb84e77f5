"""The answers of both models do not depend on the datum, the coordinate origin or the
length unit (femsand.solvers.frame for the projection step, increments for BCRE)."""

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from projection_cases import check_kkt
from skfem import MeshTri

import femsand as fs
from femsand.solvers.clarabel import solve_clarabel
from femsand.solvers.frame import Frame
from femsand.solvers.ipm import solve_ipm

# a 100 m yard, open at its left side, with a ridge: 5 m cells
_BASE = MeshTri.init_tensor(np.linspace(0.0, 100.0, 13), np.linspace(0.0, 100.0, 11))


def _support(x, y):
    return 0.15 * x + 4.0 * np.exp(-(((x - 60.0) / 20.0) ** 2))


def _vi_thickness(solver, datum=0.0, origin=(0.0, 0.0), unit=1.0):
    """Thickness after two steps of a point source on the yard with its heights raised
    by ``datum``, moved to ``origin`` and every length multiplied by ``unit`` (the
    thickness returned in the yard's own unit)."""
    p = _BASE.p * unit + np.asarray(origin, dtype=float)[:, None]
    dom = fs.Domain(MeshTri(p, _BASE.t), open=lambda x, y: x < origin[0] + 1e-6 * unit)
    ox, oy = origin

    def support(x, y):
        return datum + unit * _support((x - ox) / unit, (y - oy) / unit)

    src = fs.PointSource((ox + 40.0 * unit, oy + 55.0 * unit), rate=200.0 * unit**3)
    tol = {"alg2": 1e-12}.get(solver)
    model = fs.VariationalModel(dom, k=0.5, support=support, source=src, solver=solver, tol=tol)
    res = model.run(t_end=2.0, dt=1.0)
    return (res.h - res.h0) / unit, res


@pytest.fixture(scope="module")
def references():
    return {s: _vi_thickness(s)[0] for s in ("ipm", "clarabel", "al", "alg2")}


@settings(
    max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    solver=st.sampled_from(["ipm", "clarabel", "al", "alg2"]),
    datum=st.sampled_from([0.0, 100.0, 1700.0, 1e4]) | st.floats(-1e4, 1e4),
    origin=st.sampled_from([(0.0, 0.0), (559705.0, 4380220.0), (1e7, -1e7)]),
    unit=st.sampled_from([1e-3, 1.0, 1e3]),
)
def test_variational_thickness_ignores_datum_origin_and_unit(
    references, solver, datum, origin, unit
):
    origin = (origin[0] * unit, origin[1] * unit)  # the same place in every unit
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # Clarabel's AlmostSolved
        th, res = _vi_thickness(solver, datum * unit, origin, unit)
    ref = references[solver]
    assert np.abs(th - ref).max() <= 1e-8 * ref.max()
    assert res.balance_error.max() <= 1e-9


def test_framed_solve_is_the_solve_of_the_problem(disk_open):
    # the frame is an exact change of variables: KKT of the original problem
    x_ref = np.random.default_rng(0).uniform(0.0, 0.2, disk_open.n)
    frame = Frame(2.5)
    sol = frame.solve(solve_ipm, disk_open, x_ref)
    check_kkt(disk_open, sol)
    plain = solve_ipm(disk_open)
    assert np.abs(sol.x - plain.x).max() <= 1e-6 * np.abs(plain.x).max()
    # the framed problem is the original one moved by x_ref and scaled: same objective
    # differences, slopes unchanged
    framed = frame.problem(disk_open, x_ref)
    xi = (plain.x - x_ref) / frame.length
    np.testing.assert_allclose(framed.gradients(xi), disk_open.gradients(plain.x), atol=1e-12)
    with pytest.raises(ValueError, match="positive"):
        Frame(0.0)


def test_clarabel_accuracy_does_not_depend_on_the_frame(square_sloped):
    ref = solve_ipm(square_sloped, tol=3e-11).x
    scale = np.abs(ref).max()
    for length in (0.1, 1.0, 10.0):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            sol = Frame(length).solve(
                solve_clarabel, square_sloped, np.zeros(square_sloped.n), tol=1e-12
            )
        assert np.abs(sol.x - ref).max() <= 1e-6 * scale


def test_a_step_that_moves_nothing_is_solved_in_the_frame():
    # a full pile passing all its sand on: the increment is zero, the gap is measured
    # against the flux's work, not against the (vanishing) increment
    dom = fs.Domain.rectangle((-1, -1), (1, 1), h=0.2)
    model = fs.VariationalModel(dom, k=1.0, support=1700.0, source=1.0)
    res = model.run(t_end=4.0, dt=2.0)
    x, y = dom.mesh.p
    roof = 1.0 - np.maximum(np.abs(x), np.abs(y))
    assert np.abs(res.thickness - roof).max() < 0.05
    assert res.balance_error.max() <= 1e-9


def _bcre_thickness(datum=0.0, origin=(0.0, 0.0), unit=1.0):
    mesh = fs.Domain.disk(1.0, h=0.2).mesh
    dom = fs.Domain(MeshTri(mesh.p * unit + np.asarray(origin)[:, None], mesh.t))
    ox, oy = origin
    model = fs.BCREModel(
        dom,
        k=1.0,
        nu=0.05 * unit,  # a length
        lam=0.01 / unit,  # a time per length
        support=lambda x, y: datum + 0.1 * (x - ox),
        source=fs.PointSource((ox, oy), rate=unit**3),
    )
    res = model.run(t_end=0.03)
    return (res.h - res.h0) / unit, res


def test_bcre_thickness_ignores_datum_origin_and_unit():
    ref, base = _bcre_thickness()
    for datum, origin, unit in [
        (1700.0, (0.0, 0.0), 1.0),
        (0.0, (5e5, 4e6), 1.0),
        (0.0, (0.0, 0.0), 1e3),
        (1e4, (3e3, 0.0), 1e-3),
    ]:
        th, res = _bcre_thickness(datum * unit, (origin[0] * unit, origin[1] * unit), unit)
        assert res.accepted == base.accepted  # the same steps
        assert np.abs(th - ref).max() <= 1e-8 * ref.max()
        # (the first steps' volumes, 1e-12, are below what heights of 1e4 resolve)
        assert res.balance_error[-1] <= 1e-9


def _dem_thickness(datum, origin, unit):
    """Thickness after four steps of a pour on the bundled gully DEM (k = 0.5 below
    its steepest walls: the general model) with its heights moved by ``datum``, its
    coordinates moved to ``origin`` and every length multiplied by ``unit``."""
    dom0, ground = fs.grid_domain(fs.bundled_mesh("west_bijou_gully"))
    p = dom0.mesh.p - dom0.mesh.p.min(axis=1, keepdims=True)
    p = (p + np.asarray(origin, dtype=float)[:, None]) * unit
    dom = fs.Domain(MeshTri(p, dom0.mesh.t))
    src = fs.PointSource(tuple(p.mean(axis=1)), rate=50.0 * unit**3)
    model = fs.VariationalModel(dom, k=0.5, support=(ground + datum) * unit, source=src)
    res = model.run(t_end=4.0, dt=1.0)
    assert model.faces.steep.any() and res.passes.max() > 1  # the general model's path
    return (res.h - res.h0) / unit


@pytest.mark.parametrize(
    "datum, origin, unit",
    [
        (-1681.0, (0.0, 0.0), 1.0),
        (1e4, (0.0, 0.0), 1.0),
        (0.0, (1e7, 1e7), 1.0),
        (0.0, (559705.0, 4380220.0), 1e-3),
        (0.0, (559705.0, 4380220.0), 1e3),
    ],
)
def test_the_general_model_on_real_ground_ignores_datum_origin_and_unit(datum, origin, unit):
    ref = _dem_thickness(0.0, (559705.0, 4380220.0), 1.0)  # at the survey's UTM corner
    th = _dem_thickness(datum, origin, unit)
    assert np.abs(th - ref).max() <= 1e-8 * ref.max()
