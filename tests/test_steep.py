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
    _, model, res = _sloped_pile()
    assert not model.faces.steep.any() and (~model.covered()).any()
    _check(res, model)


def test_the_first_step_on_a_bare_face_needs_no_region_retry():
    _, model, res = _run(0.03, _hill, 0.04, dt=0.02)
    assert res.region_retries.max() == 0
    assert res.region_fraction.max() < 0.5
    _check(res, model)


# ---------------------------------------------------------------- the building blocks


def _jittered(n, seed, rough=True):
    """A jittered n x n grid on the unit square, a support below zero (so that heights
    and thicknesses differ in sign: random, or a parabola steep only on one side),
    random k per triangle, every third boundary node open: the space, support, k, open
    mask, SteepSupport and the smallest k at each node."""
    import skfem

    rng = np.random.default_rng(seed)
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 1, n), np.linspace(0, 1, n))
    p = mesh.p.copy()
    inner = (p > 1e-9).all(axis=0) & (p < 1 - 1e-9).all(axis=0)
    p[:, inner] += 0.3 / (n - 1) * rng.uniform(-0.5, 0.5, (2, inner.sum()))
    mesh = skfem.MeshTri(p, mesh.t)
    S = p1_space(mesh)
    # the rough support on levels 1/4 apart: neighbours at the same height
    h0 = -2.0 + (np.round(4 * rng.uniform(-1, 1, p.shape[1])) / 4 if rough else 1.5 * p[0] ** 2)
    k = rng.uniform(0.5, 2.0, S.area.size)
    open_mask = np.zeros(p.shape[1], dtype=bool)
    open_mask[np.flatnonzero(~inner)[::3]] = True
    k_node = np.full(p.shape[1], np.inf)
    np.minimum.at(k_node, mesh.t.ravel(), np.tile(k, 3))
    return rng, S, h0, k, open_mask, SteepSupport(S, h0, k, open_mask), k_node


def _neighbours(ss):
    nb = [[] for _ in range(ss.nnodes)]
    for (a, b), length in zip(ss.edges.T, ss.length):
        nb[a].append((b, length))
        nb[b].append((a, length))
    return nb


def _reached_by_definition(ss, k_node, bare, h, h0, eps, rounds=None):
    """The documented rule, node by node: the level of a bare node is the highest
    surface of a sanded neighbour no higher on the support, carried up over reached bare
    nodes as max(e_j - k_i L_ij); reached where it exceeds h0 + eps.  ``rounds`` limits
    the carry to that many synchronous rounds (None: to the fixed point)."""
    nb = _neighbours(ss)
    level = np.full(h.size, -np.inf)
    for i in np.flatnonzero(bare):
        for j, _ in nb[i]:
            if not bare[j] and h[j] - h0[j] > eps and h0[j] <= h0[i]:
                level[i] = max(level[i], h[j])
    done = 0
    while rounds is None or done < rounds:
        new = level.copy()
        for i in np.flatnonzero(bare):
            for j, length in nb[i]:
                if bare[j] and level[j] > h0[j] + eps and h0[j] <= h0[i]:
                    new[i] = max(new[i], level[j] - k_node[i] * length)
        done += 1
        if np.array_equal(new, level):
            break
        level = new
    return bare & (level > h0 + eps)


def test_the_supports_faces_are_those_of_their_definition():
    # steep where |grad h0| >= k (1 - 1e-6), relaxed bound |grad h0| + k, routable where
    # an edge neighbour lies strictly lower, faces the routable nodes of steep triangles
    for seed in range(3):
        _, S, h0, k, open_mask, ss, _ = _jittered(7, seed, rough=False)
        s0 = fs.diagnostics.slope(S, h0)
        np.testing.assert_array_equal(ss.steep, s0 >= k * (1 - 1e-6))
        np.testing.assert_allclose(ss.relaxed, s0 + k, rtol=1e-14)
        p = S.mesh.p
        np.testing.assert_allclose(
            ss.length, np.linalg.norm(p[:, ss.edges[0]] - p[:, ss.edges[1]], axis=0)
        )
        nb = _neighbours(ss)
        lower = np.array([any(h0[j] < h0[i] for j, _ in nb[i]) for i in range(h0.size)])
        np.testing.assert_array_equal(ss.eligible, ~open_mask)
        np.testing.assert_array_equal(ss.routable, lower & ~open_mask)
        on_steep = np.isin(np.arange(h0.size), S.mesh.t[:, ss.steep])
        np.testing.assert_array_equal(ss.faces, on_steep & lower & ~open_mask)
        assert ss.steep.any() and (~ss.steep).any() and (lower & ~on_steep).any()
    # a plane at exactly k is steep, one 1e-5 below k is not
    dom = fs.Domain.disk(1.0, h=0.2)
    S = p1_space(dom.mesh)
    k = np.full(S.area.size, 0.8)
    none = np.zeros(dom.nnodes, dtype=bool)
    x, y = dom.mesh.p
    assert SteepSupport(S, 0.8 * (0.6 * x + 0.8 * y), k, none).steep.all()
    assert not SteepSupport(S, 0.8 * (1 - 1e-5) * x, k, none).steep.any()


def test_route_shares_are_the_two_point_flux_of_the_support():
    # the share of an edge i -> j (h0_j < h0_i) is (cot a + cot b) / 2 (h0_i - h0_j),
    # a and b the angles opposite the edge, normalised over the lower edges of i; an
    # edge whose opposite angles sum to more than pi takes 1e-3 / L (h0_i - h0_j)
    import skfem

    for seed, jitter in ((0, 0.0), (1, 0.08), (2, 0.08)):
        # the regular grid (right angles: weight 0 on the diagonals) and jittered ones
        # (obtuse pairs); the support on levels 1/4 apart (flat edges, drops of 1)
        rng = np.random.default_rng(seed)
        mesh = skfem.MeshTri.init_tensor(np.linspace(0, 1, 6), np.linspace(0, 1, 6))
        p = mesh.p.copy()
        inner = (p > 1e-9).all(axis=0) & (p < 1 - 1e-9).all(axis=0)
        p[:, inner] += jitter * rng.uniform(-1, 1, (2, inner.sum()))
        mesh = skfem.MeshTri(p, mesh.t)
        S = p1_space(mesh)
        h0 = np.round(4 * rng.uniform(0, 2, p.shape[1])) / 4
        ss = SteepSupport(S, h0, np.ones(S.area.size), ~inner)
        weight = {}
        for tri in mesh.t.T:
            for c in range(3):
                i, j, o = tri[c], tri[(c + 1) % 3], tri[(c + 2) % 3]
                u, v = p[:, i] - p[:, o], p[:, j] - p[:, o]
                cot = (u @ v) / abs(u[0] * v[1] - u[1] * v[0])
                key = (min(i, j), max(i, j))
                weight[key] = weight.get(key, 0.0) + 0.5 * cot
        src, dst, share = ss._routing[:3]
        assert any(w <= 0 for w in weight.values())  # the fall-back is exercised
        drops = np.abs(np.diff(h0[ss.edges], axis=0))
        assert (drops == 0).any() and (drops == 1).any()
        raw = {}
        for i, j in zip(src, dst):
            w = weight[(min(i, j), max(i, j))]
            if w <= 0:
                w = 1e-3 / np.linalg.norm(p[:, i] - p[:, j])
            raw[(i, j)] = w * (h0[i] - h0[j])
        total = {}
        for (i, _), w in raw.items():
            total[i] = total.get(i, 0.0) + w
        want = [raw[(i, j)] / total[i] for i, j in zip(src, dst)]
        np.testing.assert_allclose(share, want, rtol=1e-10)
        # every descending edge of a routable node is a route, and only those
        routes = {(i, j) for i, j in zip(src, dst)}
        expect = set()
        for a, b in ss.edges.T:
            hi, lo = (a, b) if h0[a] > h0[b] else (b, a)
            if h0[a] != h0[b] and ss.routable[hi]:
                expect.add((hi, lo))
        assert routes == expect


def test_route_carries_the_throughput_of_each_bare_node_by_its_shares():
    dom, ss = _hill_support(0.1)
    src, dst, share = ss._routing[:3]
    bare = ss.faces.copy()
    a = np.where(bare, 1.0 + np.arange(dom.nnodes) % 3, 0.0)
    delivered, carried, through = ss.route(bare, a)
    np.testing.assert_allclose(carried, np.where(bare[src], share * through[src], 0.0))
    # what arrives at a bare node is what it passes on, less its own absorbed volume
    into = np.bincount(dst, carried, dom.nnodes)
    np.testing.assert_allclose((through - a)[bare], into[bare], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(delivered[~bare], into[~bare], rtol=1e-12, atol=1e-14)
    assert np.all(through[~bare] == 0.0)
    # nothing absorbed, or no bare node: nothing moves
    for b, v in ((bare, np.where(bare, 0.0, 1.0)), (np.zeros_like(bare), np.ones(dom.nnodes))):
        d, c, t = ss.route(b, v)
        assert c is None and not d.any() and not t.any() and d.shape == t.shape == (dom.nnodes,)


def test_flux_of_routed_volumes_is_their_momentum_shared_by_area():
    # a route carrying f from x_i to x_j during dt adds f (x_j - x_i) / dt to the
    # integral of q, on the triangles of its edge only, the same q on each of them (on a
    # support that descends along almost every edge: routes on every triangle)
    rng, S, h0, k, _, _, _ = _jittered(7, 3, rough=False)
    ss = SteepSupport(S, h0, k, np.zeros(h0.size, dtype=bool))
    src, dst = ss._routing[:2]
    p = S.mesh.p
    carried = rng.random(src.size)
    dt = 0.37
    q = ss.flux(carried, dt)
    want = (carried * (p[:, dst] - p[:, src])).sum(axis=1) / dt
    np.testing.assert_allclose(S.area @ q, want, rtol=1e-12)
    sides = {}  # the triangles on each edge
    for tri, nodes in enumerate(S.mesh.t.T):
        for c in range(3):
            sides.setdefault(frozenset((nodes[c], nodes[(c + 1) % 3])), []).append(tri)
    on_routes = {t for e in zip(src, dst) for t in sides[frozenset(e)]}
    assert on_routes == set(range(S.area.size))
    for r in range(src.size):
        one = np.zeros(src.size)
        one[r] = 2.0
        q = ss.flux(one, dt)
        tris = np.flatnonzero(np.abs(q).sum(axis=1) > 0)
        assert sorted(tris.tolist()) == sorted(sides[frozenset((src[r], dst[r]))])
        np.testing.assert_allclose(q[tris], np.tile(q[tris[0]], (tris.size, 1)), rtol=1e-12)
        np.testing.assert_allclose(
            S.area[tris] @ q[tris], 2.0 * (p[:, dst[r]] - p[:, src[r]]) / dt, rtol=1e-12
        )


def test_reached_bare_nodes_follow_their_definition():
    # the first ring exactly (no carry where k is infinite), and with the carry the
    # fixed point of the carry (a level that grew is carried on even where the reached
    # set did not change in that round)
    from femsand.models.steep import reached

    for seed in range(200):
        rng, S, h0, k, open_mask, ss, k_node = _jittered(7, seed)
        n = h0.size
        bare = ss.eligible & (rng.random(n) < 0.6)
        # thicknesses on levels 1/16 apart, eps one of them: the comparisons are exact
        h = np.where(bare, h0, h0 + np.clip(np.round(16 * rng.uniform(-0.1, 1.0, n)) / 16, 0, None))
        eps = 1 / 16
        direct = _reached_by_definition(ss, k_node, bare, h, h0, eps, rounds=0)
        got = reached(ss, np.full(n, np.inf), bare, h, h0, eps)
        np.testing.assert_array_equal(got, direct)
        got = reached(ss, k_node, bare, h, h0, eps)
        full = _reached_by_definition(ss, k_node, bare, h, h0, eps)
        np.testing.assert_array_equal(got, full, err_msg=f"seed {seed}")
        assert not (got & ~bare).any()


def test_reached_carries_a_pile_up_a_bare_chain_at_the_critical_slope():
    # a ramp of bare nodes above a pile of level H: the level falls by k per unit length
    # along the chain, and the nodes where it stays above the support by eps are reached
    import skfem

    from femsand.models.steep import reached

    x = np.linspace(0.0, 1.0, 11)
    mesh = skfem.MeshTri.init_tensor(x, np.array([0.0, 0.05]))
    S = p1_space(mesh)
    px, py = mesh.p
    s, kk, H, eps = 0.5, 0.2, 0.55, 1e-3
    h0 = s * px
    ss = SteepSupport(S, h0, np.full(S.area.size, kk), px == px.max())
    k_node = np.full(h0.size, kk)
    bare = (px > 0.25) & ss.eligible
    h = np.where(bare, h0, H)  # the pile's surface is flat below x = 0.3
    got = reached(ss, k_node, bare, h, h0, eps)
    x0 = x[x > 0.25].min()
    # first bare column: sand at the same height next to it (h0 <= h0 of the bare node)
    # along the bottom row, the level H - k (x - x0) from the first bare column on
    level = H - kk * (px - x0)
    want = bare & (level > h0 + eps)
    assert want.sum() >= 4 and (bare & ~want).any()
    np.testing.assert_array_equal(got, want)


def _spilled_by_definition(ss, k_node, held, candidates, h, h0):
    """The documented rule, node by node: a candidate all of whose lower neighbours are
    held (and that has one), standing more than k L above the support of one of them,
    spills and is held from then on; to the fixed point."""
    nb = _neighbours(ss)
    held, out = held.copy(), np.zeros(h.size, dtype=bool)
    grew = True
    while grew:
        grew = False
        for j in np.flatnonzero(candidates & ~out):
            lower = [(i, length) for i, length in nb[j] if h0[i] < h0[j]]
            if all(held[i] for i, _ in lower) and any(
                h[j] - h0[i] > k_node[j] * length * (1 + 1e-9) for i, length in lower
            ):
                out[j] = held[j] = grew = True
    return out


def test_spilled_nodes_follow_their_definition():
    from femsand.models.steep import spilled

    for seed in range(40):
        rng, S, h0, k, open_mask, ss, k_node = _jittered(7, seed)
        n = h0.size
        held = open_mask | (ss.eligible & (rng.random(n) < 0.5))
        h = np.where(held, h0, h0 + rng.uniform(0.0, 0.6, n))
        candidates = ~held & ss.routable & (rng.random(n) < 0.8)
        got = spilled(ss, k_node, held, candidates, h, h0)
        want = _spilled_by_definition(ss, k_node, held, candidates, h, h0)
        np.testing.assert_array_equal(got, want)
        assert not (got & ~candidates).any()


def test_a_node_at_the_critical_slope_over_a_held_neighbour_does_not_spill():
    # a ramp whose lowest column is held: the column above holds sand standing exactly
    # k L above it (supported by the relaxed triangle), and spills once it stands higher
    import skfem

    from femsand.models.steep import spilled

    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 1, 6), np.linspace(0, 1, 3))
    S = p1_space(mesh)
    x = mesh.p[0]
    h0 = 0.5 * x
    kk = 0.3
    ss = SteepSupport(S, h0, np.full(S.area.size, kk), np.zeros(x.size, dtype=bool))
    k_node = np.full(x.size, kk)
    held = x == 0.0
    col = np.isclose(x, 0.2)
    for above, spills in ((0.0, False), (1e-6, True)):
        h = h0.copy()
        h[col] = kk * 0.2 * (1.0 + above)  # k L over the held node on its row (h0 = 0)
        got = spilled(ss, k_node, held, col, h, h0)
        assert got[col].all() == spills and not got[~col].any()


# ---------------------------------------------------------------- the model's bare set


def _sloped_pile():
    """A pile on a gentle, wavy slope: no steep face, its contact line crosses
    triangles at loose nodes (relaxed as contact triangles at the end of the run)."""
    dom = fs.Domain.disk(1.0, h=0.05)
    model = fs.VariationalModel(
        dom,
        k=1.0,
        support=lambda x, y: 0.4 * x + 0.2 * np.sin(3 * y),
        source=fs.PointSource((0.2, 0.1), 1.0),
    )
    return dom, model, model.run(t_end=0.4, dt=0.05)


def test_covered_triangles_are_those_bounded_by_k_and_bare_is_a_copy():
    # on the hill (bare nodes) and on a wavy slope (contact triangles at loose nodes)
    for dom, model, res in (_run(0.1, _hill, 0.1), _sloped_pile()):
        S, step = model.space, model.stepper
        t = S.mesh.t
        bare = model.bare
        contact = step.contact_tris
        if contact is None:
            contact = np.zeros(t.shape[1], dtype=bool)
        open_ = np.isin(np.arange(dom.nnodes), dom.open_nodes)
        relaxed = bare[t].any(axis=0) | contact | (model.faces.steep & open_[t].any(axis=0))
        np.testing.assert_array_equal(model.covered(), ~relaxed)
        assert relaxed.any() and (~relaxed).any()
        np.testing.assert_array_equal(res.bare, bare)
        bare[:] = ~bare  # the model's own set is not changed through it
        assert np.array_equal(model.bare, ~bare) and model.bare is not model.stepper.bare
    assert contact.any()


def test_the_first_step_of_a_run_may_be_unsettled_as_often_as_any_other():
    from femsand.models.projection_step import Unsettled

    dom = fs.Domain.disk(1.0, h=0.1, points=[(0.0, 0.0)])
    model = fs.VariationalModel(dom, k=K, support=_pit, source=fs.PointSource((0, 0), 1.0))
    step, calls = model.step, []

    def first_unsettled(h, t, dt, warm=None):
        calls.append(t)
        if len(calls) <= model.max_unsettled_retries:
            raise Unsettled("the passes of the step did not settle", residual=1.0, iterations=1)
        return step(h, t, dt, warm)

    model.step = first_unsettled
    for _ in range(2):  # a second run starts the count again
        calls.clear()
        res = model.run(t_end=0.1, dt=0.05)
        assert res.rejected == model.max_unsettled_retries and res.times[-1] == pytest.approx(0.1)
    _check(res, model)


def test_steps_that_do_not_settle_now_and_then_do_not_add_up():
    # the first try of five steps is unsettled (more than the retries allowed in a row):
    # each is taken shorter, and the count of unsettled steps in a row starts again
    # after each step that settled
    from femsand.models.projection_step import Unsettled

    dom = fs.Domain.disk(1.0, h=0.1, points=[(0.0, 0.0)])
    model = fs.VariationalModel(dom, k=K, support=_pit, source=fs.PointSource((0, 0), 1.0))
    step, tried = model.step, set()

    def first_tries_unsettled(h, t, dt, warm=None):
        mark = round(t / 0.05, 6)
        if t > 0 and mark == int(mark) and mark not in tried:
            tried.add(mark)
            raise Unsettled("the passes of the step did not settle", residual=1.0, iterations=1)
        return step(h, t, dt, warm)

    model.step = first_tries_unsettled
    res = model.run(t_end=0.3, dt=0.05)
    assert len(tried) == 5 > model.max_unsettled_retries and res.rejected == 5
    assert res.times[-1] == pytest.approx(0.3)
    _check(res, model)


def test_a_checkpoint_keeps_the_bare_set_and_drops_earlier_versions_memory():
    _, model, _ = _run(0.1, _hill, 0.1)
    mem = model.solver_memory()
    assert {"bare", "loose", "region_seed", "region_halo"} <= set(mem)
    other = fs.VariationalModel(
        model.domain, k=K, support=_hill, source=fs.PointSource((0, 0), 1.0)
    )
    iterate = np.arange(3.0)  # an interior-point iterate kept for the warm start
    other.restore_solver_memory({**mem, "steep_bare": np.ones(3), "s": iterate})
    np.testing.assert_array_equal(other.bare, model.bare)
    assert set(other._warm) == {"s"} and other._warm["s"] is iterate
    keep = ("bare", "loose", "region_seed", "region_halo", "spill", "region_lam")
    other.restore_solver_memory({k: v for k, v in mem.items() if k in keep})
    assert other._warm is None


def test_a_pour_switched_on_and_off_inside_steps_is_counted_exactly():
    # a source of rate 2 on for 0.03 <= t < 0.13 over steps of 0.05: each step's inflow
    # is twice the part of the step inside the window, and the volume on the hill (its
    # apex bare) is what came in
    dom = fs.Domain.disk(1.0, h=0.1, points=[(0.0, 0.0)])
    pour = fs.PointSource((0.0, 0.0), 2.0).between(0.03, 0.13)
    model = fs.VariationalModel(dom, k=K, support=_hill, source=pour)
    res = model.run(t_end=0.2, dt=0.05)
    np.testing.assert_allclose(np.diff(res.inflow), [0.04, 0.1, 0.06, 0.0], rtol=1e-12, atol=1e-15)
    _check(res, model)
    assert res.bare.any()


def test_a_step_that_stays_unsettled_down_to_the_smallest_step_reports_its_residual():
    from femsand.models.projection_step import Unsettled

    dom = fs.Domain.disk(1.0, h=0.1, points=[(0.0, 0.0)])
    model = fs.VariationalModel(dom, k=K, support=_pit, source=fs.PointSource((0, 0), 1.0))
    model.max_unsettled_retries = 1000  # the smallest step comes first

    def never(h, t, dt, warm=None):
        raise Unsettled("the passes of the step did not settle", residual=0.25, iterations=7)

    model.step = never
    with pytest.raises(fs.ConvergenceError, match=r"residual 2\.500e-01 after 7 iterations"):
        model.run(t_end=0.1, dt=0.05)
