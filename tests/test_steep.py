"""The general model on supports steeper than k (femsand.models.steep and
projection_step): exact axisymmetric solutions with observed convergence, measured
conservation, the flux over bare faces, the difference from the relaxed convex model,
piles on piles, real ground, steps that do not settle."""

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

import femsand as fs
from femsand import analytic
from femsand.mesh.p1 import p1_space
from femsand.models.steep import SteepSupport

S_PIT, S_HILL, R_HILL, K = 2.0, 2.0, 0.4, 1.0


def _pit(x, y):
    return S_PIT * np.hypot(x, y)


def _hill(x, y):
    return S_HILL * np.maximum(R_HILL - np.hypot(x, y), 0.0)


def _run(h, support, t_end, dt=0.05, **kw):
    dom = fs.Domain.disk(1.0, h=h, points=[(0.0, 0.0)])
    model = fs.VariationalModel(dom, k=K, support=support, source=fs.PointSource((0, 0), 1.0), **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = model.run(t_end=t_end, dt=dt)
    return dom, model, res


def _check(res, model):
    # volume measured from the surface conserved in every step, sand never below the
    # support, covered triangles at most k
    volume = fs.diagnostics.volume(model.space, res.h - res.h0)
    assert volume == pytest.approx(res.inflow[-1] - res.outflow[-1], rel=1e-9, abs=1e-12)
    scale = np.maximum(res.volume[1:], np.diff(res.inflow))
    assert np.all(np.abs(res.step_balance) <= 1e-9 * scale + 1e-15)
    assert res.min_thickness.min() >= -1e-10 * max(np.ptp(res.h0), 1.0)
    assert res.max_slope_ratio.max() <= 1.0 + 1e-6
    S = model.space
    covered = model.covered()
    ratio = fs.diagnostics.slope(S, res.h)[covered] / model.k[covered]
    assert ratio.max() <= 1.0 + 1e-6
    # and some triangles are not covered (bare faces, contact lines): not all checked
    assert (~covered).any()


def _l2_rel(dom, res, exact):
    S = p1_space(dom.mesh)
    e = fs.diagnostics.error_norms(S, res.thickness, exact)
    return e["L2"] / np.sqrt(exact @ (S.M @ exact))


@pytest.mark.parametrize(
    "case, support, t_end",
    [("pit", _pit, 0.5), ("hill", _hill, 0.2)],
)
def test_exact_axisymmetric_piles_converge(case, support, t_end):
    errors = []
    for h in (0.1, 0.05, 0.03):
        dom, model, res = _run(h, support, t_end)
        _check(res, model)
        x, y = dom.mesh.p
        if case == "pit":
            exact = analytic.pit(x, y, t_end, S_PIT, k=K) - res.h0
        else:
            exact = analytic.hill(x, y, t_end, S_HILL, R_HILL, k=K) - res.h0
        errors.append(_l2_rel(dom, res, exact))
        assert np.abs(res.outflow).max() < 1e-9  # the pile stays inside the disk
    assert errors[0] > errors[1] > errors[2], errors
    assert errors[2] < 0.05, errors
    order = np.log(errors[0] / errors[2]) / np.log(0.1 / 0.03)
    assert order > 0.6, (errors, order)


def test_grains_run_down_a_bare_face_and_its_flux_carries_them():
    dom, model, res = _run(0.05, _hill, 0.1, dt=0.1)
    S = model.space
    r = np.hypot(*dom.mesh.p)
    H = analytic.hill_height(0.1, S_HILL, R_HILL, k=K)
    r_star = (S_HILL * R_HILL - H) / (S_HILL - K)
    # the apex and the face above the pile hold nothing and are bare
    top = r < r_star - 0.1
    assert top.sum() > 5
    assert np.all(res.thickness[top] == 0.0) and res.bare[top].all()
    # everything the source pours passes the face outward: the ring means of the flux
    # are Q / (2 pi r) (exact in time on a face that stores nothing)
    edges = np.array([0.06, 0.1, 0.14])
    q = fs.diagnostics.ring_mean_radial_flux(S, res.flux, edges)
    mid = 0.5 * (edges[1:] + edges[:-1])
    np.testing.assert_allclose(q, 1.0 / (2 * np.pi * mid), rtol=0.05)
    np.testing.assert_allclose(res.m * K, np.hypot(*res.flux.T))


def test_an_untruncated_steep_cone_sheds_everything():
    dom, model, res = _run(0.05, lambda x, y: 2.0 * (1.0 - np.hypot(x, y)), 0.2)
    assert np.abs(res.thickness).max() < 1e-12
    assert res.outflow[-1] == pytest.approx(res.inflow[-1], rel=1e-10)
    assert res.balance_error.max() < 1e-10
    S = model.space
    edges = np.array([0.2, 0.4, 0.6, 0.8])
    q = fs.diagnostics.ring_mean_radial_flux(S, res.flux, edges)
    mid = 0.5 * (edges[1:] + edges[:-1])
    np.testing.assert_allclose(q, 1.0 / (2 * np.pi * mid), rtol=0.02)
    # the open boundary lets it out at the rate Q
    assert fs.diagnostics.open_boundary_flux(dom, res.flux) == pytest.approx(1.0, rel=0.02)


def test_the_relaxed_convex_model_keeps_sand_on_the_apex():
    # the convex model with the slope bound above |grad h0| is what the general model
    # would be without the bare set: sand stays on the apex of the hill
    dom, model, res = _run(0.05, _hill, 0.2)
    S = model.space
    relaxed_k = np.maximum(K, 1.001 * fs.diagnostics.slope(S, res.h0))
    relaxed = fs.VariationalModel(
        dom, k=relaxed_k, support=_hill, source=fs.PointSource((0, 0), 1.0)
    ).run(t_end=0.2, dt=0.05)
    assert not relaxed.bare.any()
    apex = int(np.argmin(np.hypot(*dom.mesh.p)))
    assert res.thickness[apex] == 0.0
    assert relaxed.thickness[apex] > 0.1
    x, y = dom.mesh.p
    exact = analytic.hill(x, y, 0.2, S_HILL, R_HILL, k=K) - res.h0
    assert _l2_rel(dom, res, exact) < 0.05
    assert _l2_rel(dom, relaxed, exact) > 0.3
    # both conserve volume: the difference is where the sand is
    assert relaxed.balance_error.max() < 1e-9
    assert relaxed.volume[-1] == pytest.approx(res.volume[-1], rel=1e-9)


def test_clarabel_gives_the_same_general_model():
    dom, model, res = _run(0.1, _hill, 0.1)
    _, _, ref = _run(0.1, _hill, 0.1, solver="clarabel")
    assert np.abs(res.h - ref.h).max() < 1e-4 * res.h.max()
    assert np.array_equal(res.bare, ref.bare)


def test_a_step_that_does_not_settle_is_retried_shorter():
    dom = fs.Domain.disk(1.0, h=0.1, points=[(0.0, 0.0)])
    model = fs.VariationalModel(dom, k=K, support=_pit, source=fs.PointSource((0, 0), 1.0))
    model.stepper.max_passes = 2
    res = model.run(t_end=0.1, dt=0.05)
    # the first step of 0.05 needs more than two passes: it was taken in shorter steps
    assert res.rejected >= 1 and res.times[1] < 0.05
    assert res.times[-1] == pytest.approx(0.1)
    _check(res, model)


def test_a_step_that_never_settles_raises_and_keeps_the_last_good_step(tmp_path):
    from femsand.models.projection_step import Unsettled

    dom = fs.Domain.disk(1.0, h=0.1, points=[(0.0, 0.0)])
    model = fs.VariationalModel(dom, k=K, support=_pit, source=fs.PointSource((0, 0), 1.0))
    step, calls = model.step, []

    def never_after_first(h, t, dt, warm=None):
        calls.append(t)
        if t > 0:
            raise Unsettled("the passes of the step did not settle", residual=1.0, iterations=1)
        return step(h, t, dt, warm)

    model.step = never_after_first
    ck = tmp_path / "ck.npz"
    with pytest.raises(fs.ConvergenceError, match="did not settle"):
        model.run(t_end=0.2, dt=0.05, checkpoint=str(ck))
    # one good step, then the second tried at halved lengths until the retries ran out
    assert calls.count(0.0) == 1 and len(calls) == 2 + model.max_unsettled_retries
    # nothing unsettled was kept: the checkpoint holds the state after the good step,
    # and the resumed run goes on from there with the step length it had reached
    del model.step
    res = model.run(t_end=0.2, dt=0.05, resume=str(ck))
    np.testing.assert_allclose(
        res.times[:3], [0.0, 0.05, 0.05 + 0.05 / 2**model.max_unsettled_retries]
    )
    assert res.times[-1] == pytest.approx(0.2)
    _check(res, model)


def test_supports_with_nan_or_inf_are_refused():
    dom = fs.Domain.disk(1.0, h=0.2)
    for bad in (np.nan, np.inf, lambda x, y: np.where(x > 0, np.inf, 0.0)):
        with pytest.raises(fs.InputError, match="NaN or infinite"):
            fs.VariationalModel(dom, support=bad)


def test_gentle_supports_have_no_bare_face():
    dom = fs.Domain.disk(1.0, h=0.2)
    model = fs.VariationalModel(dom, k=1.0, support=lambda x, y: 0.9 * x)
    assert not model.faces.steep.any() and not model.faces.faces.any()
    assert not model.bare.any() and model.covered().all()
    model = fs.VariationalModel(dom, k=1.0, support=lambda x, y: 1.1 * x)
    assert model.faces.steep.all() and model.bare.any()


def test_a_steep_support_refuses_the_consistent_mass():
    dom = fs.Domain.disk(1.0, h=0.2, points=[(0.0, 0.0)])
    with pytest.raises(fs.InputError, match="mass='lumped'"):
        fs.VariationalModel(dom, k=K, support=_hill, mass="consistent")
    # a support no steeper than k keeps it
    fs.VariationalModel(dom, k=K, support=lambda x, y: 0.5 * K * x, mass="consistent")


def _hill_support(h):
    """The disk of mesh size ``h`` and the SteepSupport of the hill on it."""
    dom = fs.Domain.disk(1.0, h=h, points=[(0.0, 0.0)])
    S = p1_space(dom.mesh)
    open_mask = np.zeros(dom.nnodes, dtype=bool)
    open_mask[dom.open_nodes] = True
    return dom, SteepSupport(S, _hill(*dom.mesh.p), np.full(S.area.size, K), open_mask)


def test_routing_conserves_and_descends():
    dom, ss = _hill_support(0.1)
    h0 = _hill(*dom.mesh.p)
    src, dst, share = ss._routing[:3]
    assert np.all(h0[dst] < h0[src])
    np.testing.assert_allclose(np.bincount(src, share, dom.nnodes)[ss.routable], 1.0)
    bare = ss.faces
    a = np.where(bare, 1.0, 0.0)
    delivered, carried, through = ss.route(bare, a)
    assert delivered.sum() == pytest.approx(a.sum(), rel=1e-12)
    assert np.all(delivered[bare] == 0.0) and np.all(through >= a - 1e-12)


def test_routing_matches_a_direct_solve_on_any_bare_set():
    # the forward substitution in the order of decreasing support height against the
    # sparse LU solve of x = a + P_BB x, on random bare subsets
    dom, ss = _hill_support(0.1)
    src, dst, share = ss._routing[:3]
    rng = np.random.default_rng(7)
    for _ in range(3):
        bare = ss.eligible & (rng.random(dom.nnodes) < 0.7)
        a = np.where(bare, rng.random(dom.nnodes), 0.0)
        delivered, carried, through = ss.route(bare, a)
        idx = np.flatnonzero(bare)
        pos = np.full(dom.nnodes, -1)
        pos[idx] = np.arange(idx.size)
        inner = bare[src] & bare[dst]
        P = sp.csc_matrix((share[inner], (pos[dst[inner]], pos[src[inner]])), shape=(idx.size,) * 2)
        x = spla.spsolve((sp.identity(idx.size, format="csc") - P).tocsc(), a[idx])
        np.testing.assert_allclose(through[idx], x, rtol=1e-12, atol=1e-14)
        out = bare[src] & ~bare[dst]
        want = np.bincount(dst[out], share[out] * through[src[out]], dom.nnodes)
        np.testing.assert_allclose(delivered, want, rtol=1e-12, atol=1e-14)
        stuck = bare & ~ss.routable  # no way on
        assert delivered.sum() == pytest.approx(a.sum() - through[stuck].sum(), rel=1e-12)


def test_resumed_steep_run_repeats_the_uninterrupted_one(tmp_path):
    dom = fs.Domain.disk(1.0, h=0.1, points=[(0.0, 0.0)])

    def model():
        return fs.VariationalModel(dom, k=K, support=_hill, source=fs.PointSource((0, 0), 1.0))

    full = model().run(t_end=0.2, dt=0.05)
    ck = tmp_path / "ck.npz"
    model().run(t_end=0.1, dt=0.05, checkpoint=str(ck))
    rest = model().run(t_end=0.2, dt=0.05, resume=str(ck))
    np.testing.assert_allclose(rest.h, full.h, rtol=0, atol=1e-12)
    assert np.array_equal(rest.bare, full.bare)
    assert rest.balance_error.max() < 1e-9


def test_an_event_that_makes_the_support_steep_takes_the_general_model():
    # lowering k below the support's slope (0.6) half way: the support becomes steep,
    # and no sand can rest on it: the pile and what the source pours run off
    for open_ in ("left", "all"):
        dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.1, open=open_)
        model = fs.VariationalModel(dom, k=1.0, support=lambda x, y: 0.6 * x, source=1.0)
        res = model.run(t_end=1.0, dt=0.25, events=[fs.Event(0.5, k=0.5)])
        assert res.volume[2] > 0.1  # a pile stood before the event
        assert np.abs(res.thickness).max() < 1e-9
        assert not model.faces.steep.any()  # back to the initial configuration
        assert res.balance_error.max() < 1e-9
        assert res.max_slope_ratio.max() <= 1.0 + 1e-6
        assert res.min_thickness.min() >= 0.0


def test_passes_on_the_active_region_give_the_whole_mesh_answer():
    # the hill's flat ground beyond the pile is free but carries no sand: the passes
    # solve only for the pile and a halo, certified on the whole mesh
    dom, model, auto = _run(0.05, _hill, 0.1, dt=0.02)
    _, _, whole = _run(0.05, _hill, 0.1, dt=0.02, region="whole")
    _, _, tight = _run(0.05, _hill, 0.1, dt=0.02, region="whole", tol=1e-11)
    # within 10x the whole-mesh solver's own spread (tol 1e-10 against 1e-11), or 10x
    # what the certificate lets through (a reaction on the cut up to 1e-8 of the
    # step's volumes) put on the smallest node volume
    spread = max(np.abs(whole.h - tight.h).max(), 1e-8 * whole.h.max())
    on_cut = 1e-8 * 2 * 0.02 / model._volumes.min()
    assert np.abs(auto.h - whole.h).max() <= max(10 * spread, on_cut)
    assert np.array_equal(auto.bare, whole.bare)
    assert auto.region_fraction.min() < 0.5 and np.all(whole.region_fraction == 1.0)
    _check(auto, model)


def _pile_on_pile(k2, h=0.05):
    dom = fs.Domain.disk(1.0, h=h)
    first = fs.VariationalModel(dom, k=1.0, source=fs.PointSource((0, 0), 1.0))
    old = first.run(t_end=0.5, dt=0.05).h
    model = fs.VariationalModel(dom, k=k2, support=old, source=fs.PointSource((0.3, 0), 1.0))
    return model, model.run(t_end=0.3, dt=0.05)


def test_a_pile_on_a_pile_conserves_and_tends_to_the_pile_of_the_same_k():
    # a second pour at k2 <= k1 onto the surface of the first pile: its faces are at or
    # just above the critical slope, bare until the new pile climbs them; the volume
    # measured from the surface is what came in minus what left at the rim
    volumes = {}
    for k2 in (1.0, 0.99, 0.9):
        model, res = _pile_on_pile(k2)
        _check(res, model)
        assert res.outflow[-1] > 0.1  # most of the sand runs off the old pile
        volumes[k2] = res.volume[-1]
    # the critical case is the convex model's answer on the same support at k = 1.001
    model = fs.VariationalModel(
        fs.Domain.disk(1.0, h=0.05), k=1.001, support=model.h0, source=fs.PointSource((0.3, 0), 1.0)
    )
    convex = model.run(t_end=0.3, dt=0.05)
    assert volumes[1.0] == pytest.approx(convex.volume[-1], rel=0.02)
    # a smaller k holds less on the same support
    assert volumes[1.0] > volumes[0.99] > volumes[0.9] > 0.05


def test_a_pile_on_a_sloped_support_holds_no_node_below_it():
    # P1's constant flux on a triangle the pile's contact line crosses would draw its
    # bare corner below the support (by 7.6e-4 here): such nodes are held bare
    dom = fs.Domain.disk(1.0, h=0.05)
    model = fs.VariationalModel(
        dom,
        k=1.0,
        support=lambda x, y: 0.4 * x + 0.2 * np.sin(3 * y),
        source=fs.PointSource((0.2, 0.1), 1.0),
    )
    res = model.run(t_end=0.4, dt=0.05)
    assert not model.faces.steep.any() and (~model.covered()).any()
    _check(res, model)


def test_the_first_step_on_a_bare_face_needs_no_region_retry():
    _, model, res = _run(0.03, _hill, 0.04, dt=0.02)
    assert res.region_retries.max() == 0
    assert res.region_fraction.max() < 0.5
    _check(res, model)
