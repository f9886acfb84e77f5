"""The step of the variational model (femsand.models.projection_step): where the sand
of held nodes goes (debits, the sharing along the open boundary, the routing of the
bare nodes' reactions), the fixed-point acceleration of the passes, the slope bounds,
the volume put back on the pile, and what a configuration and a checkpoint keep."""

import numpy as np
import pytest
from scipy.sparse.csgraph import shortest_path

import femsand as fs
from femsand.models.projection_step import Anderson, debits

K = 1.0


def _hill(x, y):
    return 2.0 * np.maximum(0.4 - np.hypot(x, y), 0.0)


def _hill_model(h=0.1, **kw):
    dom = fs.Domain.disk(1.0, h=h, points=[(0.0, 0.0)])
    return fs.VariationalModel(dom, k=K, support=_hill, source=fs.PointSource((0, 0), 1.0), **kw)


# ---------------------------------------------------------------- debits


def _debits_by_definition(space, deficit, lam):
    """Triangle by triangle: c_Ti = A_T grad(phi_i) . lam_T leaves node i (a negative c
    arrives); a node's deficit is shared by the triangles that drew on it as they drew,
    and each triangle's share by the nodes it delivered to as they received."""
    t = space.mesh.t
    n, ntri = space.nnodes, t.shape[1]
    c = np.array(
        [[space.area[T] * space.dphi[T, i] @ lam[T] for i in range(3)] for T in range(ntri)]
    )
    drawn = np.zeros(n)
    for T in range(ntri):
        for i in range(3):
            drawn[t[i, T]] += max(c[T, i], 0.0)
    out = np.zeros(n)
    for T in range(ntri):
        sent = sum(
            deficit[t[i, T]] * max(c[T, i], 0.0) / drawn[t[i, T]]
            for i in range(3)
            if drawn[t[i, T]] > 0
        )
        gain = np.clip(-c[T], 0.0, None)
        if gain.sum() > 0:
            for i in range(3):
                out[t[i, T]] += sent * gain[i] / gain.sum()
    return out, drawn


def test_debits_follow_the_flux_that_delivered_the_sand():
    dom = fs.Domain.disk(1.0, h=0.25)
    space = fs.VariationalModel(dom).space
    rng = np.random.default_rng(1)
    for _ in range(3):
        lam = rng.normal(size=(space.area.size, 2))
        lam[rng.random(space.area.size) < 0.2] = 0.0  # triangles without flux
        deficit = np.where(rng.random(space.nnodes) < 0.4, rng.random(space.nnodes), 0.0)
        got = debits(space, deficit, lam)
        want, drawn = _debits_by_definition(space, deficit, lam)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
        # what a triangle draws it delivers (the hat gradients sum to zero): the debits
        # are the deficits that some triangle drew on
        assert got.sum() == pytest.approx(deficit[drawn > 0].sum(), rel=1e-12)
        assert np.all(got >= 0.0)


def test_a_deficit_no_triangle_drew_on_is_not_placed():
    dom = fs.Domain.disk(1.0, h=0.25)
    space = fs.VariationalModel(dom).space
    deficit = np.ones(space.nnodes)
    assert not debits(space, deficit, np.zeros((space.area.size, 2))).any()


# ---------------------------------------------------------------- Anderson


def test_anderson_solves_a_linear_fixed_point_in_a_few_iterates():
    # type II Anderson with a window as large as the dimension is exact on an affine map
    # after dimension + 1 iterates (GMRES); plain iteration of the same map is far off
    rng = np.random.default_rng(0)
    Q = np.linalg.qr(rng.normal(size=(4, 4)))[0]
    A = Q @ np.diag([0.95, 0.9, -0.5, 0.3]) @ Q.T
    c = rng.normal(size=4)
    exact = np.linalg.solve(np.eye(4) - A, c)
    acc, x, plain = Anderson(depth=4), np.zeros(4), np.zeros(4)
    for _ in range(6):
        x = acc.next(x, A @ x + c)
        plain = A @ plain + c
    np.testing.assert_allclose(x, exact, rtol=1e-9)
    assert np.abs(plain - exact).max() > 0.1 * np.abs(exact).max()


def test_anderson_keeps_a_window_of_depth_iterates_and_reset_forgets_them():
    rng = np.random.default_rng(2)
    A = 0.5 * np.diag(rng.uniform(-1, 1, 5))
    acc, x = Anderson(depth=2), np.ones(5)
    first = acc.next(x, A @ x + 1.0)
    np.testing.assert_array_equal(first, A @ x + 1.0)  # one iterate: the plain step
    x = first
    for step in range(6):
        x = acc.next(x, A @ x + 1.0)
        assert len(acc.xs) == len(acc.fs) == min(step + 2, 3)
    acc.reset()
    assert acc.xs == [] and acc.fs == []
    y = rng.normal(size=5)
    np.testing.assert_array_equal(acc.next(y, A @ y + 1.0), A @ y + 1.0)
    # the window is of the last iterates: the last one is x itself
    z = acc.next(A @ y + 1.0, A @ (A @ y + 1.0) + 1.0)
    np.testing.assert_array_equal(acc.xs[-1], A @ y + 1.0)
    assert np.all(np.isfinite(z))


def _anderson_by_definition(xs, gs, depth):
    """Type II Anderson in its constrained form: over the last depth + 1 iterates, the
    weights a (summing to 1) that make the combined residual sum a_i (g_i - x_i) least;
    the next iterate is sum a_i g_i."""
    X, G = np.array(xs[-(depth + 1) :]), np.array(gs[-(depth + 1) :])
    F = G - X
    m = F.shape[0]
    kkt = np.block([[2 * F @ F.T, np.ones((m, 1))], [np.ones((1, m)), np.zeros((1, 1))]])
    a = np.linalg.lstsq(kkt, np.r_[np.zeros(m), 1.0], rcond=None)[0][:m]
    return a @ G


def test_anderson_mixes_the_last_depth_plus_one_iterates():
    rng = np.random.default_rng(3)
    Q = np.linalg.qr(rng.normal(size=(6, 6)))[0]
    A = Q @ np.diag([0.9, 0.8, 0.6, -0.4, 0.3, 0.1]) @ Q.T
    c = rng.normal(size=6)

    def g(x):
        return A @ x + c

    for depth in (1, 2):
        acc, x, xs, gs = Anderson(depth=depth), rng.normal(size=6), [], []
        for _ in range(7):
            xs.append(x)
            gs.append(g(x))
            want = _anderson_by_definition(xs, gs, depth)
            x = acc.next(x, g(x))
            np.testing.assert_allclose(x, want, rtol=1e-8, atol=1e-10)


# ---------------------------------------------------------------- the open boundary


def _two_sided_bin():
    """A unit square open on its left and right sides (two parts of the open boundary),
    its stepper, the left side's nodes in order of y and its graph of open facets."""
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.2, open=["left", "right"])
    step = fs.VariationalModel(dom).stepper
    x, y = dom.mesh.p
    left = np.flatnonzero(np.isclose(x, 0.0))
    return dom, step, left[np.argsort(y[left])]


def test_open_nodes_that_took_sand_in_take_it_from_the_nearest_that_let_some_out():
    dom, step, left = _two_sided_bin()
    right = np.flatnonzero(np.isclose(dom.mesh.p[0], 1.0))
    m = left.size // 2
    out = np.zeros(dom.nnodes)
    out[left[m]] = -1.0
    out[left[m + 1]] = 0.4  # next to it, too little
    out[left[m - 3]] = 5.0  # three facets away: the rest
    out[right[2]] = 7.0  # the other side: not connected along the open boundary
    got = step._along_boundary(out)
    want = np.zeros(dom.nnodes)
    want[left[m - 3]], want[right[2]] = 4.4, 7.0
    np.testing.assert_allclose(got, want, atol=1e-15)
    # two nodes asking one that has less than they ask share it as they asked, then
    # take the rest from the next one
    out = np.zeros(dom.nnodes)
    out[left[m]], out[left[m - 1]], out[left[m + 1]], out[left[m + 4]] = 1.0, -1.5, -0.5, 10.0
    got = step._along_boundary(out)
    want = np.zeros(dom.nnodes)
    want[left[m + 4]] = 9.0
    np.testing.assert_allclose(got, want, atol=1e-15)
    assert got.sum() == pytest.approx(out.sum(), rel=1e-15)


def test_open_nodes_with_nothing_to_take_from_keep_their_intake():
    dom, step, left = _two_sided_bin()
    right = np.flatnonzero(np.isclose(dom.mesh.p[0], 1.0))
    out = np.zeros(dom.nnodes)
    out[left[2]] = -1.0
    out[right[3]] = 2.0  # on the other part of the open boundary
    np.testing.assert_array_equal(step._along_boundary(out), out)
    out[right[3]] = 0.0
    np.testing.assert_array_equal(step._along_boundary(out), out)


def test_graph_distance_along_the_open_boundary_decides_the_giver():
    # on a disk (one closed open boundary) with random intakes and outflows: the total is
    # kept and, when the outflows exceed the intakes, no node is left negative
    dom = fs.Domain.disk(1.0, h=0.1)
    step = fs.VariationalModel(dom).stepper
    rng = np.random.default_rng(4)
    bnd = dom.open_nodes
    for _ in range(5):
        out = np.zeros(dom.nnodes)
        out[bnd] = rng.normal(0.3, 1.0, bnd.size)
        got = step._along_boundary(out)
        assert got.sum() == pytest.approx(out.sum(), rel=1e-12)
        assert got.min() >= -1e-12
        assert not got[np.setdiff1d(np.arange(dom.nnodes), bnd)].any()
    # a single intake is paid by the nearest node that let sand out
    e = dom.mesh.facets[:, dom.open_facets]
    import scipy.sparse as sp

    A = sp.coo_matrix((np.ones(e.shape[1]), (e[0], e[1])), shape=(dom.nnodes,) * 2)
    dist = shortest_path(A, directed=False, unweighted=True, indices=bnd[0])
    out = np.zeros(dom.nnodes)
    out[bnd] = 1.0
    out[bnd[0]] = -0.5
    got = step._along_boundary(out)
    nearest = bnd[np.argsort(dist[bnd], kind="stable")[1:3]]  # the two at distance 1
    assert np.all(dist[nearest] == 1)
    assert got[bnd[0]] == 0.0 and got[nearest].sum() == pytest.approx(1.5)
    assert np.all(got[np.setdiff1d(bnd, np.r_[bnd[0], nearest])] == 1.0)


# ---------------------------------------------------------------- held nodes' reactions


def test_reactions_of_held_nodes_split_into_absorbed_sand_and_deficits():
    model = _hill_model()
    step = model.stepper
    n = model.space.nnodes
    bare = step.support.faces
    scale = 2.0
    tol = step._drain_tol(scale)
    assert tol == pytest.approx(max(step.deficit_tol, 100 * model.tol) * scale)
    b = np.flatnonzero(bare)[:4]
    free = np.flatnonzero(~bare & ~step.open)[0]
    rho = np.zeros(n)
    # absorbed, a deficit, the solver's noise, noise at exactly the tolerance
    rho[b] = [0.3, -3 * tol, -0.3 * tol, -tol]
    rho[free] = -3 * tol  # a free node is no held one
    absorbed, deficit = step._split(rho, bare, scale)
    want_a, want_d = rho.copy(), np.zeros(n)
    want_a[b[1]], want_d[b[1]] = 0.0, 3 * tol
    np.testing.assert_array_equal(absorbed, want_a)
    np.testing.assert_array_equal(deficit, want_d)
    # on the open boundary an intake is first taken from the outflow along it
    o = model.domain.open_nodes
    rho = np.zeros(n)
    rho[o[0]], rho[o[5]] = -1.0, 3.0
    absorbed, deficit = step._split(rho, bare, scale)
    assert not deficit.any() and absorbed.sum() == pytest.approx(2.0)
    assert absorbed[o[0]] == 0.0 and absorbed[o[5]] == pytest.approx(2.0)
    rho[o[5]] = 0.0  # nothing let out: the intake is a deficit
    absorbed, deficit = step._split(rho, bare, scale)
    assert deficit[o[0]] == 1.0 and not absorbed.any()


def test_what_bare_nodes_absorb_is_their_source_and_sand():
    model = _hill_model()
    step = model.stepper
    rng = np.random.default_rng(5)
    n = model.space.nnodes
    nodes = rng.random(n) < 0.5
    base = rng.uniform(-0.2, 1.0, n)
    h = model.h0 + rng.uniform(-0.1, 0.5, n)
    got = step._known(nodes, base, h)
    want = np.where(nodes, np.maximum(base + model._volumes * (h - model.h0), 0.0), 0.0)
    np.testing.assert_array_equal(got, want)


def test_a_settled_pass_keeps_what_does_not_reach_the_open_boundary():
    model = fs.VariationalModel(
        fs.Domain.disk(1.0, h=0.1), k=K, support=lambda x, y: 2.0 * (1.0 - np.hypot(x, y))
    )
    step = model.stepper
    rng = np.random.default_rng(6)
    n = model.space.nnodes
    bare = step.support.faces & (rng.random(n) < 0.5)
    rest = rng.normal(size=n)
    leaves, kept = step._rest(bare, rest)
    delivered = step.support.route(bare, rest)[0]
    on = np.where(bare, 0.0, rest) + delivered
    np.testing.assert_allclose(leaves, np.where(step.open, np.maximum(on, 0.0), 0.0))
    assert kept == pytest.approx(rest.sum() - leaves.sum(), rel=1e-12, abs=1e-12)
    assert leaves.sum() > 0 and (leaves[step.open] == 0).any()
    # the transfers of a pass: routed absorbed volume less the debits of the deficits
    lam = rng.normal(size=(model.space.area.size, 2))
    deficit = np.where(rng.random(n) < 0.2, 0.1, 0.0)
    got = step._transfers(bare, rest, deficit, lam)
    np.testing.assert_allclose(got, delivered - debits(model.space, deficit, lam))
    np.testing.assert_allclose(step._transfers(bare, rest, None, lam), delivered)
    np.testing.assert_allclose(step._transfers(bare, rest, 0 * deficit, lam), delivered)


def test_spread_changes_the_pile_volume_by_the_same_share_everywhere():
    # on a raised support (heights and thicknesses differ), nodes a little below it
    # count as bare ground
    dom = fs.Domain.disk(1.0, h=0.1)
    model = fs.VariationalModel(dom, k=K, support=lambda x, y: 1.0 + 0.3 * x)
    step = model.stepper
    V = model._volumes
    rng = np.random.default_rng(7)
    n = model.space.nnodes
    held = step.open | (rng.random(n) < 0.1)
    u = np.where(rng.random(n) < 0.6, rng.uniform(0, 0.3, n), 0.0)
    u[rng.random(n) < 0.1] = -1e-3
    h = model.h0 + u
    sand = np.where(held, 0.0, np.maximum(u, 0.0))
    pile = V @ sand
    for vol in (0.1 * pile, -0.2 * pile):
        got = step._spread(h, vol, held)
        assert V @ (got - h) == pytest.approx(vol, rel=1e-12)
        np.testing.assert_allclose(got - h, sand * vol / pile, atol=1e-15)
    # more than the pile: the same height on every free node
    got = step._spread(h, 2 * pile, held)
    np.testing.assert_allclose(got - h, np.where(held, 0.0, 2 * pile / V[~held].sum()))
    assert step._spread(h, 0.0, held) is h


# ---------------------------------------------------------------- bounds


def test_slope_bounds_relax_the_triangles_of_bare_nodes_contact_lines_and_open_steep_ones():
    model = fs.VariationalModel(
        fs.Domain.disk(1.0, h=0.15), k=K, support=lambda x, y: 1.5 * (1.0 - np.hypot(x, y))
    )
    step, S = model.stepper, model.space
    ss = step.support
    t = S.mesh.t
    rng = np.random.default_rng(8)
    n, ntri = S.nnodes, S.area.size
    bare = ss.eligible & (rng.random(n) < 0.1)
    contact = rng.random(ntri) < 0.1
    got = step.bounds(bare, contact)
    for T in range(ntri):
        relax = bare[t[:, T]].any() or contact[T] or (ss.steep[T] and step.open[t[:, T]].any())
        assert got[T] == (ss.relaxed[T] if relax else K)
    assert (got == K).any() and (got > K).any()
    tris = rng.choice(ntri, 20, replace=False)
    np.testing.assert_array_equal(step.bounds(bare, contact, tris), got[tris])
    np.testing.assert_array_equal(step.bounds(bare, None, tris), step.bounds(bare)[tris])
    # a loose node at most `thin` thick puts its triangles without a bare node in contact
    loose = ~bare & ss.eligible & (rng.random(n) < 0.2)
    h = model.h0 + rng.uniform(0, 0.02, n)
    thin = np.full(n, 0.01)
    edge = rng.random(n) < 0.3
    thin[edge] = (h - model.h0)[edge]  # exactly as thick as the contact line allows
    got = step.contact(loose, bare, h, thin)
    at = loose & (h - model.h0 <= thin)
    for T in range(ntri):
        assert got[T] == (at[t[:, T]].any() and not bare[t[:, T]].any())
    assert got.any()


# ---------------------------------------------------------------- configuration, memory


def test_a_configuration_keeps_the_bare_and_loose_nodes_that_may_still_be():
    model = _hill_model()
    step, S = model.stepper, model.space
    n = S.nnodes
    t = S.mesh.t
    np.testing.assert_array_equal(
        step.k_node, [model.k[np.any(t == i, axis=0)].min() for i in range(n)]
    )
    np.testing.assert_array_equal(step.bare, step.support.faces)
    assert not step.loose.any() and step.region is not None and step.fresh
    assert step.region.share == 0.75  # a steep support: larger regions
    # the region's halo is sized with the smallest k and the mesh size
    assert step.region.kmin == model.k.min() and step.region.mesh_size == model.domain.mesh_size
    rng = np.random.default_rng(9)
    step.bare = rng.random(n) < 0.3
    step.loose = rng.random(n) < 0.3
    bare, loose = step.bare.copy(), step.loose.copy()
    k = np.linspace(0.5, 1.5, S.area.size)
    step.configure(k, step.open, step.support)
    eligible = step.support.eligible
    np.testing.assert_array_equal(step.bare, bare & eligible)
    np.testing.assert_array_equal(step.loose, loose & eligible & ~(bare & eligible))
    want = np.full(n, np.inf)
    for T in range(S.area.size):
        want[t[:, T]] = np.minimum(want[t[:, T]], k[T])
    np.testing.assert_array_equal(step.k_node, want)
    # a gentle support takes regions of at most half the mesh, "whole" none
    dom = fs.Domain.disk(1.0, h=0.2)
    assert fs.VariationalModel(dom).stepper.region.share == 0.5
    assert fs.VariationalModel(dom, region="whole").stepper.region is None


def test_begin_run_and_a_checkpoints_memory_restore_the_bare_set():
    model = _hill_model()
    step = model.stepper
    n = model.space.nnodes
    rng = np.random.default_rng(10)
    bare, loose = rng.random(n) < 0.3, rng.random(n) < 0.3
    spill = rng.random(n)
    lam = rng.normal(size=(model.space.area.size, 2))
    step.bare, step.loose, step.spill, step.lam_prev = bare, loose, spill, lam
    mem = step.memory()
    assert mem["bare"] is bare and mem["loose"] is loose and mem["spill"] is spill
    np.testing.assert_array_equal(mem["region_lam"], lam)
    other = _hill_model().stepper
    other.restore({k: np.array(v) for k, v in mem.items()})
    eligible = other.support.eligible
    np.testing.assert_array_equal(other.bare, bare & eligible)
    np.testing.assert_array_equal(other.loose, loose & eligible & ~bare)
    np.testing.assert_array_equal(other.spill, spill)
    np.testing.assert_array_equal(other.lam_prev, lam)
    assert other.bare.dtype == bool and other.lam_prev.dtype == float
    # an earlier checkpoint without them keeps the run's own; begin_run forgets them
    before = other.bare.copy()
    other.restore({})
    np.testing.assert_array_equal(other.bare, before)
    assert other.lam_prev is None and other.spill is None
    other.fresh = True
    other.region.seed[:] = True
    other.begin_run()
    np.testing.assert_array_equal(other.bare, other.support.faces)
    assert other.bare is not other.support.faces and not other.loose.any()
    assert other.lam_prev is None and other.spill is None and other.contact_tris is None
    assert other.fresh is False and not other.region.seed.any()
    step.spill = step.lam_prev = None
    assert set(step.memory()) == {"region_seed", "region_halo", "bare", "loose"}
    whole = _hill_model(region="whole").stepper
    whole.begin_run()
    assert set(whole.memory()) == {"bare", "loose"}
    whole.restore({"bare": bare})
    np.testing.assert_array_equal(whole.bare, bare & whole.support.eligible)


def test_a_step_with_nothing_to_move_returns_the_old_surface():
    dom = fs.Domain.disk(1.0, h=0.2)
    model = fs.VariationalModel(dom, k=K, support=lambda x, y: 0.5 * x)
    model.begin_run()
    h = model.h0.copy()
    res = model.stepper.step(h, np.zeros(dom.nnodes), 0.1, None)
    np.testing.assert_array_equal(res.h, h)
    assert res.h is not h and not res.lam.any() and not res.outflow.any()
    assert res.outflow.shape == h.shape and res.lam.shape == (model.space.area.size, 2)
    assert res.record == dict(
        passes=0, region_fraction=0.0, region_retries=0, balance=0.0, min_outflow=0.0
    )
    sol = res.solution
    assert sol.x.size == 0 and sol.iterations == 0 and sol.linear_solves == 0
    assert sol.lam.shape == (model.space.area.size, 2) and not sol.lam.any()
    assert sol.residuals == {} and sol.state == {}
    F = np.zeros(dom.nnodes)
    F[0] = 1.0
    assert model.stepper.step(h, F, 0.1, None).record["passes"] >= 1


def test_stripped_steep_nodes_are_bare_and_route_their_source_and_sand():
    model = _hill_model()
    step, S = model.stepper, model.space
    n = S.nnodes
    rng = np.random.default_rng(11)
    faces = step.support.faces
    fresh = faces & (rng.random(n) < 0.5)
    bare = faces & ~fresh & (rng.random(n) < 0.5)
    loose = ~bare & step.support.eligible & (rng.random(n) < 0.3)
    covers = np.zeros(n, dtype=np.int64)
    base = rng.uniform(0, 0.1, n)
    h = model.h0 + rng.uniform(0, 0.01, n)
    thin = np.full(n, 0.005)
    new_bare, new_loose, contact, transfer = step._strip(fresh, bare, loose, covers, base, h, thin)
    np.testing.assert_array_equal(covers, fresh.astype(int))  # counted as covers
    np.testing.assert_array_equal(new_bare, bare | fresh)
    np.testing.assert_array_equal(new_loose, loose & ~fresh)
    np.testing.assert_array_equal(contact, step.contact(loose & ~fresh, bare | fresh, h, thin))
    known = step._known(bare | fresh, base, h)
    np.testing.assert_allclose(transfer, step.support.route(bare | fresh, known)[0])
    assert transfer.sum() == pytest.approx(known.sum(), rel=1e-12)  # all routable: kept


def test_a_pass_problem_holds_its_held_nodes_at_their_heights():
    # the free rows of the projection: M_ff x = M_ff h_f + M_fD (h_D - h_held) + load_f,
    # the held nodes' gradients on the triangles as c (consistent mass: M_fD is not 0)
    dom = fs.Domain.disk(1.0, h=0.2)
    model = fs.VariationalModel(dom, k=K, support=lambda x, y: 0.3 * x, mass="consistent")
    step, S = model.stepper, model.space
    n = S.nnodes
    rng = np.random.default_rng(12)
    bare = np.zeros(n, dtype=bool)
    contact = np.zeros(S.area.size, dtype=bool)
    built = step._problem(bare, contact, None)
    problem, f, held, tris = built[:4]
    h = model.h0 + rng.uniform(0, 0.2, n)
    h_held = model.h0[held] + rng.uniform(0, 0.1, held.size)
    load = rng.uniform(0, 1, n)
    got = step._at(built, h, h_held, load)
    M = model.M.tocsr()
    want_b = (M @ h)[f] - M[f][:, held] @ h_held + load[f]
    np.testing.assert_allclose(got.b, want_b, rtol=1e-12, atol=1e-15)
    want_c = np.column_stack((S.Gx[tris][:, held] @ h_held, S.Gy[tris][:, held] @ h_held))
    np.testing.assert_allclose(got.c, want_c, rtol=1e-12, atol=1e-15)
    assert np.abs(M[f][:, held]).sum() > 0


def test_a_new_model_has_its_steep_faces_bare_and_nothing_else_to_remember():
    model = _hill_model()
    step = model.stepper
    assert set(step.memory()) == {"region_seed", "region_halo", "bare", "loose"}
    np.testing.assert_array_equal(model.bare, step.support.faces)
    t = model.space.mesh.t
    np.testing.assert_array_equal(model.covered(), ~step.support.faces[t].any(axis=0))


# ---------------------------------------------------------------- the settled pass


def _settled_pass():
    """A pass of a step on a raised gentle slope, made by hand: a small pile, a point
    load, the transfers the pass left over (some reaching the open boundary), the volume
    of bare nodes that had no way on, an outflow, and a sandless free node the solver put
    a little below the support; the surface given so that only those are missing."""
    dom = fs.Domain.disk(1.0, h=0.2, points=[(0.0, 0.0)])
    model = fs.VariationalModel(dom, k=K, support=lambda x, y: 1.0 + 0.3 * x, region="whole")
    step, S = model.stepper, model.space
    n, V, h0 = S.nnodes, model._volumes, model.h0
    r = np.hypot(*dom.mesh.p)
    u = 0.5 * np.maximum(0.5 - r, 0.0)
    h = h0 + u
    base = np.where(r == 0, 0.01, 0.0)
    o = dom.open_nodes
    residual = np.zeros(n)
    residual[[o[0], o[3]]] = 2e-7, -1e-7
    residual[np.flatnonzero(u > 0)[:3]] = 1e-7
    absorbed = np.zeros(n)
    absorbed[o[5]] = 4e-3
    absorbed[o[7]] = -1e-12  # the solver's noise on an open node
    bare = np.zeros(n, dtype=bool)
    leaves, kept = step._rest(bare, residual)
    stuck = 3e-8
    h_pass = h.copy()
    dry = np.flatnonzero((u == 0) & ~step.open)[0]
    h_pass[dry] = h0[dry] - 1e-13
    missing = base.sum() - absorbed[o].sum() - leaves.sum() - kept - stuck
    h_pass += u * (missing - V @ (h_pass - h)) / (V @ u)
    info = dict(
        residual=residual,
        stuck=stuck,
        absorbed=absorbed,
        contact=None,
        load=base,
        retries=0,
        spill=np.zeros(n),
        loose=np.zeros(n, dtype=bool),
        iters=3,
        solves=2,
        passes=1,
    )
    return model, h, h_pass, base, bare, info, leaves, kept + stuck, dry


def _finish(model, h, h_pass, base, bare, info):
    from femsand.solvers.projection import ProjectionSolution

    lam = np.zeros((model.space.area.size, 2))
    sol = ProjectionSolution(x=np.zeros(0), lam=lam, iterations=0, linear_solves=0)
    return model.stepper._finish(h, h_pass, lam, None, None, base, 0.1, sol, bare, None, info)


def test_a_settled_pass_puts_what_it_left_over_on_the_pile_and_balances():
    model, h, h_pass, base, bare, info, leaves, rest, dry = _settled_pass()
    step, V, h0 = model.stepper, model._volumes, model.h0
    res = _finish(model, h, h_pass, base, bare, info)
    # what left: the outflow of the pass and the leftovers that reached the open boundary
    np.testing.assert_allclose(res.outflow, np.where(step.open, info["absorbed"] + leaves, 0.0))
    # the rest thickens the pile by the same share everywhere, nothing below the support
    assert V @ (res.h - h_pass) == pytest.approx(rest, rel=1e-9)
    sand = (h_pass - h0 > 0) & ~step.open
    share = (res.h - h_pass)[sand] / (h_pass - h0)[sand]
    np.testing.assert_allclose(share, share[0], rtol=1e-6)
    assert res.h[dry] == h0[dry] and np.all(res.h >= h0)
    # measured: the volume change is the inflow minus the outflow
    change = V @ (res.h - h)
    assert res.record["balance"] == pytest.approx(change - base.sum() + res.outflow.sum())
    assert abs(res.record["balance"]) <= 1e-12 * base.sum()
    assert res.record == dict(
        passes=1,
        region_fraction=1.0,
        region_retries=0,
        balance=res.record["balance"],
        min_outflow=-1e-12,
    )
    assert res.solution.iterations == 3 and res.solution.linear_solves == 2
    assert step.bare is bare and step.contact_tris is None and step.spill is info["spill"]


def test_a_pass_that_misses_the_balance_lies_below_the_support_or_is_too_steep_fails():
    from femsand.errors import ConvergenceError

    model, h, h_pass, base, bare, info, *_ = _settled_pass()
    V, h0, o = model._volumes, model.h0, model.domain.open_nodes
    extra = h_pass + 1e-6 * base.sum() / V.sum()  # sand from nowhere
    with pytest.raises(ConvergenceError, match="volume balance misses") as err:
        _finish(model, h, extra, base, bare, info)
    # the error tells the share of the volume scale missed and the pass's iterations
    assert err.value.iterations == info["iters"]
    assert 1e-8 < err.value.residual < 1e-6
    low = h_pass.copy()
    low[o[1]] = h0[o[1]] - 1e-6  # an open node below its support, its volume on the apex
    apex = int(np.argmin(np.hypot(*model.domain.mesh.p)))
    low[apex] += 1e-6 * V[o[1]] / V[apex]
    with pytest.raises(ConvergenceError, match="lies 1.000e-06 below the support") as err:
        _finish(model, h, low, base, bare, info)
    assert err.value.iterations == info["iters"]
    steep = h_pass.copy()
    steep[apex] += 0.06  # a spike: its triangles steeper than k, less than 2 k
    free = ~model.stepper.open
    steep[free] -= (V @ (steep - h_pass)) / V[free].sum()  # the same volume
    with pytest.raises(ConvergenceError, match="steeper than its bound") as err:
        _finish(model, h, steep, base, bare, info)
    ratio = fs.diagnostics.max_slope_ratio(model.space, steep, model.k)
    assert 1.1 < ratio < 1.9
    assert err.value.iterations == info["iters"] and err.value.residual > 0.5 * (ratio - 1)


def test_a_closed_bin_lets_nothing_out():
    # walls only: no open node, no outflow, and the smallest outflow reported is 0
    box = fs.Domain.rectangle((0, 0), (1, 1), h=0.2, open=[], wall="all")
    model = fs.VariationalModel(box, k=K, source=fs.PointSource((0.5, 0.5), 1.0))
    res = model.run(t_end=0.2, dt=0.1)
    assert np.all(res.min_outflow == 0.0) and not np.abs(res.outflow).any()
    assert res.volume[-1] == pytest.approx(0.2, rel=1e-9)
