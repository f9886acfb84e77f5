"""The general model on supports steeper than k (femsand.models.steep): exact
axisymmetric solutions with observed convergence, conservation, the flux over bare
faces, the difference from the relaxed convex model, the fixed point's reports."""

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

import femsand as fs
from femsand import analytic
from femsand.mesh.p1 import p1_space
from femsand.models import steep, steep_step

S_PIT, S_HILL, R_HILL, K = 2.0, 2.0, 0.4, 1.0


def _pit(x, y):
    return S_PIT * np.hypot(x, y)


def _hill(x, y):
    return S_HILL * np.maximum(R_HILL - np.hypot(x, y), 0.0)


def _run(h, support, t_end, dt=0.05, **kw):
    dom = fs.Domain.disk(1.0, h=h, points=[(0.0, 0.0)])
    model = fs.VariationalModel(dom, k=K, support=support, source=fs.PointSource((0, 0), 1.0), **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no fixed point may fail to settle here
        res = model.run(t_end=t_end, dt=dt)
    return dom, model, res


def _check(res, model):
    # volume conserved, sand never below the support, covered triangles at most k
    assert res.balance_error.max() < 1e-8
    assert res.min_thickness.min() > -1e-9
    assert res.max_slope_ratio.max() <= 1.0 + 1e-6
    S = model.space
    covered = model.covered()
    ratio = fs.diagnostics.slope(S, res.h)[covered] / model.k[covered]
    assert ratio.max() <= 1.0 + 1e-6
    # and the support is steeper than k on the bare faces: the check is not empty
    assert (fs.diagnostics.slope(S, res.h0)[~covered] > 1.5 * K).any()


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
    # the convex model with the slope bound max(k, |grad h0|) is what the general model
    # would be without the bare set: sand stays on the apex of the hill
    dom, model, res = _run(0.05, _hill, 0.2)
    S = model.space
    relaxed_k = np.maximum(K, fs.diagnostics.slope(S, res.h0))
    relaxed = fs.VariationalModel(
        dom, k=relaxed_k, support=_hill, source=fs.PointSource((0, 0), 1.0)
    ).run(t_end=0.2, dt=0.05)
    assert relaxed.bare.size == dom.nnodes and not relaxed.bare.any()
    apex = int(np.argmin(np.hypot(*dom.mesh.p)))
    assert res.thickness[apex] == 0.0
    assert relaxed.thickness[apex] > 0.1
    x, y = dom.mesh.p
    exact = analytic.hill(x, y, 0.2, S_HILL, R_HILL, k=K) - res.h0
    assert _l2_rel(dom, res, exact) < 0.05
    assert _l2_rel(dom, relaxed, exact) > 0.3
    # both conserve volume: the difference is where the sand is
    assert relaxed.balance_error.max() < 1e-8
    assert relaxed.volume[-1] == pytest.approx(res.volume[-1], rel=1e-8)


def test_clarabel_gives_the_same_general_model():
    dom, model, res = _run(0.1, _hill, 0.1)
    _, _, ref = _run(0.1, _hill, 0.1, solver="clarabel")
    assert np.abs(res.h - ref.h).max() < 1e-4 * res.h.max()
    assert np.array_equal(res.bare, ref.bare)


def test_a_fixed_point_that_does_not_settle_is_reported():
    dom = fs.Domain.disk(1.0, h=0.1, points=[(0.0, 0.0)])
    model = fs.VariationalModel(dom, k=K, support=_pit, source=fs.PointSource((0, 0), 1.0))
    model.max_cover_passes = 1
    with pytest.warns(RuntimeWarning, match="did not settle in 1 passes"):
        res = model.run(t_end=0.1, dt=0.05)
    # the last pass is kept, and what it has not routed yet is in transit: the balance
    # of the stored volume still holds
    assert res.balance_error.max() < 1e-8


def test_supports_with_nan_or_inf_are_refused():
    dom = fs.Domain.disk(1.0, h=0.2)
    for bad in (np.nan, np.inf, lambda x, y: np.where(x > 0, np.inf, 0.0)):
        with pytest.raises(fs.InputError, match="NaN or infinite"):
            fs.VariationalModel(dom, support=bad)


def test_gentle_supports_take_the_convex_model():
    dom = fs.Domain.disk(1.0, h=0.2)
    model = fs.VariationalModel(dom, k=1.0, support=lambda x, y: 0.9 * x)
    assert model.steep is None
    assert steep.classify(model.space, model.h0, model.k, model._open_mask) is None
    model = fs.VariationalModel(dom, k=1.0, support=lambda x, y: 1.1 * x)
    assert model.steep is not None and model.steep.steep.all()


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
    return dom, steep.classify(S, _hill(*dom.mesh.p), np.full(S.area.size, K), open_mask)


def test_routing_conserves_and_descends():
    dom, ss = _hill_support(0.1)
    h0 = _hill(*dom.mesh.p)
    assert np.all(h0[ss.dst] < h0[ss.src])
    np.testing.assert_allclose(np.bincount(ss.src, ss.share, dom.nnodes)[ss.eligible], 1.0)
    a = np.where(ss.eligible, 1.0, 0.0)
    delivered, carried, through = ss.route(ss.eligible, a)
    assert delivered.sum() == pytest.approx(a.sum(), rel=1e-12)
    assert np.all(delivered[ss.eligible] == 0.0) and np.all(through >= a - 1e-12)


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
    assert rest.balance_error.max() < 1e-8


def test_an_event_that_makes_the_support_steep_takes_the_general_model():
    # lowering k below the support's slope (0.6) half way: the support becomes steep, the
    # run goes on with the general model
    # (open on the low side: a sand cover reaching open nodes steeper than k apart
    # would admit no surface at all, and the step would raise)
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.1, open="left")
    model = fs.VariationalModel(dom, k=1.0, support=lambda x, y: 0.6 * x, source=1.0)
    res = model.run(t_end=1.0, dt=0.25, events=[fs.Event(0.5, k=0.5)])
    # after the event no sand can rest on the support: whatever the source pours runs
    # off through the open side
    assert np.abs(res.thickness).max() < 1e-9
    assert model.steep is None  # back to the initial configuration after the run
    assert res.balance_error.max() < 1e-8
    assert res.max_slope_ratio.max() <= 1.0 + 1e-6
    assert res.min_thickness.min() > -1e-9
    assert res.cover_passes[2:].min() >= 1


def test_a_cover_that_admits_no_surface_raises():
    # a covered table open all round on a support steeper than the new k: its open sides
    # are 0.6 apart in height across a width 1, more than k = 0.5 allows
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.2)
    model = fs.VariationalModel(dom, k=1.0, support=lambda x, y: 0.6 * x, source=1.0)
    with pytest.raises(fs.ConvergenceError, match="admits no surface"):
        model.run(t_end=1.0, dt=0.25, events=[fs.Event(0.5, k=0.5)])


def test_passes_on_the_active_region_give_the_whole_mesh_answer():
    # the hill's flat ground beyond the pile is free but carries no sand: the passes
    # solve only for the pile and a halo, certified on the whole mesh
    # (a young pile: at t = 0.1 the region held 21% to 44% of the free nodes, measured)
    dom, model, auto = _run(0.05, _hill, 0.1, dt=0.02)
    _, _, whole = _run(0.05, _hill, 0.1, dt=0.02, region="whole")
    _, _, tight = _run(0.05, _hill, 0.1, dt=0.02, region="whole", tol=1e-11)
    # within 10x the whole-mesh solver's own spread (tol 1e-10 against 1e-11), or 10x
    # what the certificate lets through (a reaction on the cut up to 1e-8 of the
    # step's volumes: measured 8e-9 of the pile height here), or that reaction put on
    # the smallest node volume (a node at the pile's foot on the cut: 1.2e-7 measured
    # in a step of one pass, against 5.5e-7)
    spread = max(np.abs(whole.h - tight.h).max(), 1e-8 * whole.h.max())
    on_cut = 1e-8 * 2 * 0.02 / model._volumes.min()
    assert np.abs(auto.h - whole.h).max() <= max(10 * spread, on_cut)
    assert np.array_equal(auto.bare, whole.bare)
    np.testing.assert_array_equal(auto.cover_passes, whole.cover_passes)
    assert auto.region_fraction.max() < 0.5 and np.all(whole.region_fraction == 1.0)
    _check(auto, model)


def test_the_predicted_cover_saves_passes_and_keeps_the_answer():
    # the local solves around newly covered nodes predict the pile's climb along its
    # contact line; every step still ends on a fixed point of the bare-set update
    dom = fs.Domain.disk(1.0, h=0.05, points=[(0.0, 0.0)])
    x, y = dom.mesh.p
    exact = analytic.hill(x, y, 0.2, S_HILL, R_HILL) - _hill(x, y)
    runs = {}
    for layers in (1, 0):
        model = fs.VariationalModel(dom, k=K, support=_hill, source=fs.PointSource((0, 0), 1.0))
        model.cover_prediction = layers
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            runs[layers] = (model, model.run(t_end=0.2, dt=0.05))
        _check(runs[layers][1], model)
    pred, plain = runs[1][1], runs[0][1]
    # measured: 7 passes against 19 in the 4 steps, L2 errors 2.50 % and 2.55 %
    assert pred.cover_passes.sum() <= 0.6 * plain.cover_passes.sum()
    e_pred, e_plain = _l2_rel(dom, pred, exact), _l2_rel(dom, plain, exact)
    assert e_pred <= e_plain * (1 + 1e-2) and e_pred < 0.03


def test_the_cover_predicted_before_the_first_pass_saves_passes():
    # local solves around the contact line, the surface raised by the last step's rise,
    # give the first pass of a step the step's own covered set: after the first step
    # most steps need one pass, and the pile is as close to the exact one
    dom = fs.Domain.disk(1.0, h=0.05, points=[(0.0, 0.0)])
    x, y = dom.mesh.p
    exact = analytic.hill(x, y, 0.2, S_HILL, R_HILL) - _hill(x, y)
    runs = {}
    for pre in (True, False):
        model = fs.VariationalModel(dom, k=K, support=_hill, source=fs.PointSource((0, 0), 1.0))
        model.pre_predict = pre
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            runs[pre] = model.run(t_end=0.2, dt=0.02)
        _check(runs[pre], model)
    pre, post = runs[True], runs[False]
    # measured: 13 against 23 passes in 10 steps (one pass in each of the last seven),
    # L2 errors 2.520 % and 2.517 %
    assert pre.cover_passes.sum() <= 0.7 * post.cover_passes.sum()
    assert np.count_nonzero(pre.cover_passes == 1) >= 5
    e_pre, e_post = _l2_rel(dom, pre, exact), _l2_rel(dom, post, exact)
    assert e_pre <= e_post * (1 + 1e-2) and e_pre < 0.04


def test_routing_matches_a_direct_solve_on_any_bare_set():
    # the forward substitution in the order of decreasing support height against the
    # sparse LU solve of x = a + P_BB x, on random bare subsets
    dom, ss = _hill_support(0.1)
    rng = np.random.default_rng(7)
    for _ in range(3):
        bare = ss.eligible & (rng.random(dom.nnodes) < 0.7)
        a = np.where(bare, rng.random(dom.nnodes), 0.0)
        delivered, carried, through = ss.route(bare, a)
        idx = np.flatnonzero(bare)
        pos = np.full(dom.nnodes, -1)
        pos[idx] = np.arange(idx.size)
        inner = bare[ss.src] & bare[ss.dst]
        P = sp.csc_matrix(
            (ss.share[inner], (pos[ss.dst[inner]], pos[ss.src[inner]])), shape=(idx.size,) * 2
        )
        x = spla.spsolve((sp.identity(idx.size, format="csc") - P).tocsc(), a[idx])
        np.testing.assert_allclose(through[idx], x, rtol=1e-12, atol=1e-14)
        out = bare[ss.src] & ~bare[ss.dst]
        want = np.bincount(ss.dst[out], ss.share[out] * through[ss.src[out]], dom.nnodes)
        np.testing.assert_allclose(delivered, want, rtol=1e-12, atol=1e-14)
        assert delivered.sum() == pytest.approx(a.sum(), rel=1e-12)


def test_passes_stopped_at_the_discovery_level_give_the_same_answer(monkeypatch):
    # a pass expected to move the bare set stops at gap 1e-4 and is carried on to the
    # tolerance only if it does not: same bare sets and surfaces, fewer iterations
    dom, model, fast = _run(0.05, _hill, 0.2, dt=0.05)
    monkeypatch.setattr(steep_step, "DISCOVERY_LEVEL", 0.0)  # every pass to the tolerance
    _, _, full = _run(0.05, _hill, 0.2, dt=0.05)
    assert np.array_equal(fast.bare, full.bare)
    np.testing.assert_array_equal(fast.cover_passes, full.cover_passes)
    assert np.abs(fast.h - full.h).max() <= 1e-7 * full.h.max()
    assert fast.iterations.sum() < full.iterations.sum()
    _check(fast, model)


def test_a_sliver_the_pile_reaches_is_left_bare():
    dom = fs.Domain.disk(1.0, h=0.1, points=[(0.0, 0.0)])
    model = fs.VariationalModel(dom, k=K, support=_hill, source=fs.PointSource((0, 0), 1.0))
    bare = model.steep.eligible.copy()
    node = np.flatnonzero(bare)[0]
    new_bare = bare.copy()
    new_bare[node] = False  # the pile reaches one node
    level = np.full(dom.nnodes, -np.inf)
    scale = 1.0
    vol = model._volumes[node]
    for rise, left in ((0.5e-5 / vol, True), (2e-5 / vol, False)):
        level[node] = model.h0[node] + rise  # the sand it would hold: vol * rise
        got = steep_step._leave_slivers(model, bare, new_bare, level, scale)
        assert np.array_equal(got, bare if left else new_bare)
    sink = new_bare.copy()
    sink[np.flatnonzero(~bare & ~model._open_mask)[0]] = True  # a node uncovered too
    level[node] = model.h0[node] + 0.5e-5 / vol
    assert np.array_equal(steep_step._leave_slivers(model, bare, sink, level, scale), sink)


def test_the_first_step_on_a_bare_face_needs_no_region_retry():
    # the sand of the first step lands at the foot of the face, where no pile was: the
    # region is grown around the landing nodes by the width of a band of the step's
    # volume (without it one certificate failed here, and the next step solved for 64 %
    # of the free nodes)
    _, model, res = _run(0.03, _hill, 0.04, dt=0.02)
    assert res.region_retries.max() == 0
    assert res.region_fraction.max() < 0.4
    _check(res, model)
