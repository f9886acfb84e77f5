"""Observed orders of convergence under uniform refinement (the expected orders and why)."""

import numpy as np
import pytest

import femsand as fs
from femsand import analytic
from femsand.analysis.refinement import refinement_study
from femsand.cli import main
from femsand.io.bundled import bundled_mesh


def _roof(x, y, t):
    return analytic.table(1.0 - np.maximum(np.abs(x), np.abs(y)), t, 1.0)


@pytest.mark.parametrize("t_end", [0.5, 2.0], ids=["filling", "steady"])
def test_open_table_roof_orders(t_end, tmp_path):
    # min(w t, k d) is Lipschitz with kinks (ridges, plateau edge) that the mesh does
    # not follow: the error is O(h) in a band of width O(h) around them, so the
    # expected orders are 1 in Linf, 1.5 in L2 and 2 in L1.
    dom = fs.Domain.rectangle((-1, -1), (1, 1), h=0.125)
    tab = refinement_study(
        lambda d: fs.VariationalModel(d, k=1.0, source=1.0),
        dom,
        levels=3,
        t_end=t_end,
        dt=t_end / 2,
        exact=_roof,
    )
    o = {n: tab.orders(n)[-1] for n in ("L1", "L2", "Linf")}
    assert o["L1"] > 1.7 and 1.2 < o["L2"] < 2.0 and 0.8 < o["Linf"] < 1.3, o
    assert np.all(np.diff(tab.errors["Linf"]) < 0)
    assert tab.to_csv(tmp_path / "t.csv").read_text().count("\n") == 4
    assert tab.plot(tmp_path / "t.png").stat().st_size > 10_000
    assert "fitted orders" in str(tab)
    for r in tab.results:  # mass balance at round-off on every level
        assert r.balance_error.max() < 1e-8


def test_cone_orders():
    # the cone has kinks at the apex (where the Dirac load sits) and at the foot: the
    # nodal error is O(h) there, and first order is expected in every norm
    dom = fs.Domain.disk(1.0, h=0.2)
    tab = refinement_study(
        lambda d: fs.VariationalModel(d, k=1.0, source=fs.PointSource((0, 0), 1.0)),
        dom,
        levels=3,
        t_end=0.5,
        dt=0.25,
        exact=lambda x, y, t: analytic.cone(x, y, t),
    )
    for n in ("L1", "L2", "Linf"):
        assert tab.fitted_order(n) > 0.8, (n, tab.fitted_order(n))
    assert np.all(np.diff(tab.errors["L2"]) < 0)


def test_self_convergence_against_finest_level():
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.2, open="bottom")
    tab = refinement_study(
        lambda d: fs.VariationalModel(d, k=1.0, source=fs.DiskSource((0.5, 0.6), 0.2, 1.0)),
        dom,
        levels=3,
        t_end=0.3,
        dt=0.1,
        norms=("L2",),
    )
    e = tab.errors["L2"]
    assert np.isnan(e[-1]) and e[0] > e[1] > 0
    assert tab.reference == "finest level"


def test_bad_study_parameters():
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.5)
    with pytest.raises(fs.InputError, match="levels"):
        refinement_study(lambda d: None, dom, levels=1, t_end=1.0, dt=0.1)
    with pytest.raises(fs.InputError, match="unknown norm"):
        refinement_study(lambda d: None, dom, levels=2, t_end=1.0, dt=0.1, norms=("H1",))


def test_open_distance_walls_hold_material():
    dom = fs.Domain.from_file(bundled_mesh("bin"))  # open side y = 1
    x, y = dom.mesh.p
    np.testing.assert_allclose(analytic.open_distance(dom, x, y), 1.0 - y, atol=1e-12)


def test_converge_cli(tmp_path, capsys):
    case = tmp_path / "c.toml"
    case.write_text(
        '[mesh]\nshape = "rectangle"\nlower = [0, 0]\nupper = [1, 1]\nh = 0.25\n'
        'open = "all"\n[model]\nk = 1.0\n[[sources]]\ntype = "uniform"\n'
        "intensity = 1.0\n[time]\nt_end = 0.4\ndt = 0.2\n"
    )
    assert main(["converge", str(case), "--levels", "3", "--out", str(tmp_path), "--quiet"]) == 0
    assert "fitted orders" in capsys.readouterr().out
    assert (tmp_path / "c_convergence.csv").is_file() and (tmp_path / "c_convergence.png").is_file()


def test_bcre_self_convergence_at_fixed_nu():
    # upwinded transport and the upwind exchange are first order in h, so the error
    # against the finest level should fall at least linearly (finest-level references
    # overestimate the order a little: 1.4 measured with levels=3 here)
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.2, wall=["left", "bottom"])
    tab = refinement_study(
        lambda d: fs.BCREModel(d, k=1.0, nu=0.2, lam=0.02, source=fs.DiskSource((0, 0), 0.15, 0.5)),
        dom,
        levels=3,
        t_end=0.3,
        dt=0.01,
    )
    e = tab.errors["L2"]
    assert e[0] > e[1] > 0
    assert 0.8 < tab.orders("L2")[0] < 2.5, tab.orders("L2")
    for r in tab.results:
        assert r.balance_error.max() < 1e-8 and r.min_m.min() >= -1e-12


def test_disc_flux_converges_in_the_mean():
    # steady roof on an open disc table: q = (w / 2) r radially.  The flux per triangle
    # is not unique (one multiplier per triangle, one balance per node), so the test
    # measures ring means of q.r over fixed rings; they converge at first order, the
    # order of the P1 surface itself.
    edges = np.linspace(0.1, 0.9, 9)
    dom = fs.Domain.disk(1.0, h=0.2).refined()
    hs, errs = [], []
    for _ in range(3):
        res = fs.VariationalModel(dom, k=1.0, source=1.0).run(t_end=1.5, dt=0.5)
        means = fs.diagnostics.ring_mean_radial_flux(fs.mesh.p1.p1_space(dom.mesh), res.flux, edges)
        # exact ring means (area weight r dr) of the analytic flux
        rr = np.linspace(edges[:-1], edges[1:], 2001)
        q = analytic.disc_table_flux(rr, 1.5, 1.0)
        exact = np.trapezoid(q * rr, rr, axis=0) / np.trapezoid(rr, rr, axis=0)
        np.testing.assert_allclose(
            exact,
            (edges[1:] ** 3 - edges[:-1] ** 3) / (3 * (edges[1:] ** 2 - edges[:-1] ** 2)),
            rtol=1e-6,
        )
        errs.append(np.abs(means - exact).mean())
        hs.append(dom.mesh_size)
        dom = dom.refined()
    assert errs[0] > errs[1] > errs[2]
    order = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert order > 0.8, (errs, order)
