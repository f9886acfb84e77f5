import numpy as np
import pytest

import femsand as fs
from femsand.mesh.p1 import p1_space


@pytest.fixture(scope="module")
def space():
    return p1_space(fs.Domain.rectangle((0, 0), (1, 1), h=0.1).mesh)


def test_point_source_is_a_dirac_load(space):
    F = fs.PointSource((0.37, 0.61), 2.5).load(space, 0.0)
    assert F.sum() == pytest.approx(2.5, rel=1e-14)
    assert np.count_nonzero(F) <= 3 and F.min() >= 0
    # F_i = Q phi_i(x0): the load reproduces x0 as the barycentre of its nodes
    p = space.mesh.p
    np.testing.assert_allclose(p @ F / 2.5, [0.37, 0.61], atol=1e-12)


def test_disk_source_total_and_centre(space):
    src = fs.DiskSource((0.5, 0.45), radius=0.2, rate=3.0)
    F = src.load(space, 0.0)
    assert F.sum() == pytest.approx(3.0, rel=1e-12)
    np.testing.assert_allclose(space.mesh.p @ F / 3.0, [0.5, 0.45], atol=1e-12)
    # the same source as a user function gives the same load up to quadrature error
    w = lambda x, y, t: np.where(np.hypot(x - 0.5, y - 0.45) < 0.2, 3.0 / (np.pi * 0.04), 0.0)
    G = fs.FunctionSource(w).load(space, 0.0)
    assert G.sum() == pytest.approx(3.0, rel=0.05)
    # a disc smaller than a triangle still delivers its whole rate
    assert fs.DiskSource((0.5, 0.5), 1e-3, 1.0).load(space, 0.0).sum() == pytest.approx(1.0)


def test_disk_partly_outside_loses_the_outside_part(space):
    F = fs.DiskSource((0.0, 0.5), radius=0.2, rate=1.0).load(space, 0.0)
    assert F.sum() == pytest.approx(0.5, abs=0.02)


def test_sums_callables_and_numbers(space):
    combo = fs.PointSource((0.5, 0.5), 1.0) + fs.UniformSource(2.0) + (lambda x, y, t: 0 * x + t)
    F = combo.load(space, 3.0)
    assert F.sum() == pytest.approx(1.0 + 2.0 + 3.0, rel=1e-12)
    assert not combo.steady
    assert fs.inputs.sources.as_source(0.5).load(space, 0).sum() == pytest.approx(0.5)
    assert fs.inputs.sources.as_source(None).load(space, 0).sum() == 0.0


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: fs.PointSource((0, 0), -1.0), "rate must be >= 0"),
        (lambda: fs.PointSource((0, np.nan), 1.0), "two finite coordinates"),
        (lambda: fs.DiskSource((0, 0), 0.0, 1.0), "radius must be positive"),
        (lambda: fs.UniformSource(np.inf), "finite"),
        (lambda: fs.inputs.sources.as_source("lots"), "cannot use 'lots' as a source"),
    ],
)
def test_bad_sources(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_negative_or_nan_function_source_names_the_time(space):
    with pytest.raises(fs.InputError, match=r"negative .* at t=0.5"):
        fs.FunctionSource(lambda x, y, t: x - 0.5).load(space, 0.5)
    with pytest.raises(fs.InputError, match="NaN"):
        fs.FunctionSource(lambda x, y, t: np.nan * x).load(space, 0.0)


# ---------------------------------------------------------------- exact values on a
# structured mesh: the unit square cut into 128 right triangles, nodes at multiples of 1/8


@pytest.fixture(scope="module")
def unit():
    from skfem import MeshTri

    return p1_space(MeshTri().refined(3))


def node(space, x, y):
    """Index of the node at (x, y)."""
    return int(np.argmin(np.hypot(space.mesh.p[0] - x, space.mesh.p[1] - y)))


def test_default_step_load_is_the_load_at_the_midpoint_of_the_step(unit):
    # w = t (linear in time): the mean over [1, 3] is w(2) = 2, the volume 2 * 2
    src = fs.FunctionSource(lambda x, y, t: 0 * x + t)
    F = src.step_load(unit, 1.0, 3.0)
    assert F.sum() == pytest.approx(2.0, rel=1e-13)
    np.testing.assert_allclose(F, src.load(unit, 2.0), rtol=1e-13)


def test_function_source_uses_a_fourth_order_rule(unit):
    # w = x^3: sum_i F_i x_i = int x^3 * x = 1/5 needs degree 4, sum F = int x^3 = 1/4
    F = fs.FunctionSource(lambda x, y, t: x**3).load(unit, 0.0)
    assert unit.mesh.p[0] @ F == pytest.approx(0.2, rel=1e-13)
    assert F.sum() == pytest.approx(0.25, rel=1e-13)


def test_defaults_rate_one_and_window_from_zero(unit):
    path = [(0.25, 0.5), (0.75, 0.5)]
    assert fs.PointSource((0.5, 0.5)).load(unit, 0.0).sum() == pytest.approx(1.0)
    assert fs.DiskSource((0.5, 0.5), 0.1).load(unit, 0.0).sum() == pytest.approx(1.0)
    assert fs.MovingSource(path, speed=0.0).load(unit, 0.0).sum() == pytest.approx(1.0)
    point = fs.PointSource((0.5, 0.5), 3.0)
    # between() and TimeWindow(source) are on from t = 0 on, for ever
    for win in (point.between(), fs.TimeWindow(point), point.between(stop=1.0)):
        assert win.load(unit, 0.0).sum() == pytest.approx(3.0)
        assert win.load(unit, 0.5).sum() == pytest.approx(3.0)
    assert point.between().load(unit, 1e9).sum() == pytest.approx(3.0)


def test_sum_flattens_adds_loads_and_step_loads(unit):
    a = fs.PointSource((0.5, 0.5), 1.0)
    b = fs.PointSource((0.25, 0.25), 2.0)
    c = fs.UniformSource(0.5)
    three = (a + b) + c
    assert [type(p) for p in three.parts] == [fs.PointSource, fs.PointSource, fs.UniformSource]
    assert three.steady is True
    assert repr(three) == (
        "PointSource(center=(0.5, 0.5), rate=1.0) + PointSource(center=(0.25, 0.25), rate=2.0)"
        " + UniformSource(0.5)"
    )
    # a step over [0, 1] with b on for the first quarter only: b delivers 2 * 1/4
    mixed = fs.SourceSum([a, b.between(0.0, 0.25)])
    assert mixed.steady is False
    F = mixed.step_load(unit, 0.0, 1.0)
    assert F[node(unit, 0.5, 0.5)] == pytest.approx(1.0, rel=1e-13)
    assert F[node(unit, 0.25, 0.25)] == pytest.approx(0.5, rel=1e-13)
    assert F.sum() == pytest.approx(1.5, rel=1e-13)
    # the same step shifted to [0.5, 1.5]: b is off
    assert mixed.step_load(unit, 0.5, 1.5).sum() == pytest.approx(1.0, rel=1e-13)
    # an empty sum is a zero load of the right shape
    empty = fs.SourceSum([])
    for G in (empty.load(unit, 0.0), empty.step_load(unit, 0.0, 1.0)):
        assert G.shape == (unit.nnodes,) and not G.any()


def test_time_window_is_closed_at_start_and_open_at_stop(unit):
    win = fs.PointSource((0.5, 0.5), 2.0).between(0.25, 0.75)
    assert win.steady is False
    on = [win.load(unit, t).sum() for t in (0.2, 0.25, 0.5, 0.75, 0.8)]
    assert on == [0.0, pytest.approx(2.0), pytest.approx(2.0), 0.0, 0.0]
    assert win.load(unit, 0.0).shape == (unit.nnodes,)
    # the volume over a step is the rate times the time the step spends in the window
    assert 0.5 * win.step_load(unit, 0.0, 0.5).sum() == pytest.approx(2.0 * 0.25, rel=1e-13)
    assert 2.0 * win.step_load(unit, 0.0, 2.0).sum() == pytest.approx(2.0 * 0.5, rel=1e-13)
    # a step that ends where the window opens gets nothing (and no 0/0 from a nested window)
    nested = fs.PointSource((0.5, 0.5), 2.0).between(0.0, 5.0).between(1.0, 2.0)
    G = nested.step_load(unit, 0.0, 1.0)
    assert G.shape == (unit.nnodes,) and not G.any()
    assert repr(win) == "PointSource(center=(0.5, 0.5), rate=2.0).between(0.25, 0.75)"


def test_time_window_bounds():
    src = fs.UniformSource(1.0)
    assert fs.TimeWindow(src, 0.0, 1e-9).start == 0.0  # start = 0 is allowed
    for start, stop in ((-1.0, 1.0), (1.0, 1.0), (1.0, 0.5), (np.inf, np.inf), (0.0, np.nan)):
        with pytest.raises(fs.InputError, match="time window needs 0 <= start < stop"):
            fs.TimeWindow(src, start, stop)


# ---------------------------------------------------------------- moving sources

#: an L-shaped path of length 3: 2 along y = 0, then 1 up x = 2
ELL = [(0.0, 0.0), (2.0, 0.0), (2.0, 1.0)]


def test_moving_source_stops_at_the_end_of_the_path():
    src = fs.MovingSource(ELL, speed=1.0, start=0.5)
    t = [0.0, 0.5, 1.5, 2.5, 3.0, 3.5, 10.0]
    expect = [[0, 0], [0, 0], [1, 0], [2, 0], [2, 0.5], [2, 1], [2, 1]]
    np.testing.assert_allclose(src.position(t), expect, atol=1e-14)


def test_moving_source_bounces_back_along_the_path():
    src = fs.MovingSource(ELL, speed=1.0, start=0.5, mode="bounce")
    # arc length s = t - 0.5, folded with period 6: forth for 0 <= s <= 3, back for 3..6
    t = [1.5, 3.5, 4.5, 5.0, 6.0, 6.5, 7.0, 9.0, 9.5]
    expect = [[1, 0], [2, 1], [2, 0], [1.5, 0], [0.5, 0], [0, 0], [0.5, 0], [2, 0.5], [2, 1]]
    np.testing.assert_allclose(src.position(t), expect, atol=1e-14)


def test_position_shapes():
    src = fs.MovingSource(ELL, speed=2.0)
    assert src.position(0.75).tolist() == [1.5, 0.0]
    assert src.position(np.zeros((2, 3))).shape == (2, 3, 2)
    stopped = fs.MovingSource(ELL, speed=0.0)
    np.testing.assert_array_equal(stopped.position([0.0, 5.0]), [[0.0, 0.0], [0.0, 0.0]])


def test_short_path_and_float_coordinates():
    src = fs.MovingSource([(0, 0), (0, 1), (1, 1)], speed=0.5, rate=2)
    assert repr(src) == (
        "MovingSource(path=[[0.0, 0.0], [0.0, 1.0], [1.0, 1.0]], speed=0.5, rate=2.0, radius=0.0)"
    )
    np.testing.assert_allclose(src.position(3.0), [0.5, 1.0])
    short = fs.MovingSource([(0.1, 0.1), (0.4, 0.5)], speed=1.0)  # length 0.5
    np.testing.assert_allclose(short.position([0.25, 1.0]), [[0.25, 0.3], [0.4, 0.5]])


def _moving(**kw):
    # along y = 1/2 from x = 0.1 to 0.9, leaving at t = 1; at t = 1.5 it is at x = 1/2
    args = dict(path=[(0.1, 0.5), (0.9, 0.5)], speed=0.8, rate=2.0, start=1.0)
    args.update(kw)
    return fs.MovingSource(**args)


def test_moving_source_step_load_averages_over_the_step(unit):
    # from t = 1.25 to 1.75 the source runs from x = 0.3 to x = 0.7
    F = _moving().step_load(unit, 1.25, 1.75)
    assert F.sum() == pytest.approx(2.0, rel=1e-13)
    # the centroid of the load is the mean position x = 1/2 (P1 reproduces x)
    np.testing.assert_allclose(unit.mesh.p @ F / 2.0, [0.5, 0.5], atol=1e-13)
    # ... and the load is spread along the stretch travelled, symmetrically
    left, right = F[node(unit, 0.375, 0.5)], F[node(unit, 0.625, 0.5)]
    assert left > 0.2 and right == pytest.approx(left, rel=1e-12)
    assert F[node(unit, 0.125, 0.5)] == 0.0 and F[node(unit, 0.875, 0.5)] == 0.0
    # the load at a single time sits at one node
    assert np.count_nonzero(_moving().load(unit, 1.5)) == 1


def test_moving_source_step_load_is_additive_in_time(unit):
    one = _moving(substeps=1)
    np.testing.assert_allclose(one.step_load(unit, 1.25, 1.75), one.load(unit, 1.5), atol=1e-15)
    two = _moving(substeps=2).step_load(unit, 1.0, 2.0)
    halves = one.step_load(unit, 1.0, 1.5) + one.step_load(unit, 1.5, 2.0)
    np.testing.assert_allclose(two, 0.5 * halves, atol=1e-15)
    assert not np.allclose(two, one.step_load(unit, 1.0, 2.0))


def _auto_substeps(space, speed, dt):
    # the documented default: two positions per mesh size travelled, between 1 and 200
    h = float(np.sqrt(space.area.mean()))
    return int(np.clip(np.ceil(2 * speed * dt / h), 1, 200))


@pytest.mark.parametrize(
    "kw, t0, t1",
    [
        (dict(), 1.25, 1.75),  # ten positions
        (dict(path=[(0.499, 0.5), (0.9, 0.5)], speed=0.01), 1.05, 1.15),  # one, on a node
        (dict(speed=1000.0, mode="bounce"), 1.0, 2.0),  # capped at 200
    ],
)
def test_moving_source_default_substeps(unit, kw, t0, t1):
    auto = _moving(**kw)
    n = _auto_substeps(unit, auto.speed, t1 - t0)
    F = auto.step_load(unit, t0, t1)
    np.testing.assert_allclose(F, _moving(**kw, substeps=n).step_load(unit, t0, t1), atol=1e-15)
    # the neighbouring counts give other loads, so the count above is the one used
    for m in (n - 1, n + 1):
        if m >= 1:
            G = _moving(**kw, substeps=m).step_load(unit, t0, t1)
            assert np.abs(F - G).max() > 1e-9


def test_stationary_source_step_load_is_a_point_load(unit):
    src = fs.MovingSource([(0.3, 0.6), (0.8, 0.6)], speed=0.0, rate=1.5)
    F = src.step_load(unit, 0.0, 1.0)
    np.testing.assert_allclose(F, fs.PointSource((0.3, 0.6), 1.5).load(unit, 0.0), atol=1e-15)


def test_moving_disc_is_a_disc_source_at_its_position(unit):
    disc = fs.MovingSource([(0.5, 0.5), (0.6, 0.5)], speed=0.0, rate=3.0, radius=0.2)
    ref = fs.DiskSource((0.5, 0.5), 0.2, 3.0).load(unit, 0.0)
    np.testing.assert_allclose(disc.load(unit, 0.0), ref, atol=1e-14)
    np.testing.assert_allclose(disc.step_load(unit, 0.0, 1.0), ref, atol=1e-14)
    # a disc running along the left edge x = 0 pours half of its rate outside
    edge = fs.MovingSource([(0.0, 0.3), (0.0, 0.7)], speed=0.4, rate=3.0, radius=0.1)
    assert edge.step_load(unit, 0.0, 1.0).sum() == pytest.approx(1.5, rel=1e-12)
    assert edge.load(unit, 0.5).sum() == pytest.approx(1.5, rel=1e-12)
    G = edge.step_load(unit, 0.0, 1.0)
    np.testing.assert_allclose(unit.mesh.p[1] @ G / G.sum(), 0.5, atol=1e-3)


def test_moving_point_source_leaving_the_domain_is_an_error(unit):
    src = fs.MovingSource([(0.5, 0.5), (1.5, 0.5)], speed=1.0)
    assert src.step_load(unit, 0.0, 0.4).sum() == pytest.approx(1.0)
    with pytest.raises(fs.InputError, match=r"^MovingSource at \(1\.\d+, 0\.5\) lies outside"):
        src.step_load(unit, 0.0, 1.0)
    with pytest.raises(fs.InputError, match=r"^MovingSource at \(1\.5, 0\.5\) lies outside"):
        src.load(unit, 3.0)


def test_moving_disc_entirely_outside_is_an_error(unit):
    src = fs.MovingSource([(3.0, 0.5), (4.0, 0.5)], speed=1.0, radius=0.1)
    with pytest.raises(fs.InputError, match=r"^MovingSource at \(\d\.\d+, 0\.\d+\) lies outside"):
        src.step_load(unit, 0.0, 1.0)


def test_time_window_passes_the_time_on(unit):
    win = fs.FunctionSource(lambda x, y, t: 0 * x + t).between(0.25, 1.0)
    assert win.load(unit, 0.5).sum() == pytest.approx(0.5, rel=1e-13)


def test_moving_source_with_a_time_window_delivers_rate_times_time_on(unit):
    src = _moving().between(1.1, 1.4)
    assert 1.0 * src.step_load(unit, 1.0, 2.0).sum() == pytest.approx(2.0 * 0.3, rel=1e-13)


# ---------------------------------------------------------------- discs and points


def _exact_disc_mean(a, b, R):
    """Mean of x^a y^b over the disc of radius R centred at 0."""
    from math import gamma, pi

    if a % 2 or b % 2:
        return 0.0
    i, j = a // 2, b // 2
    return (
        R ** (a + b) * 2 * gamma(i + 0.5) * gamma(j + 0.5) / (gamma(i + j + 1) * pi * (a + b + 2))
    )


def test_disc_rule_is_exact_up_to_degree_ten():
    c, R = np.array([0.3, -0.2]), 0.01
    pts, w = fs.DiskSource(tuple(c), R).quadrature(1.0)  # the coarsest rule
    assert w.sum() == pytest.approx(1.0, rel=1e-14)
    assert np.hypot(*(pts - c).T).max() < R
    u, v = ((pts - c) / R).T
    for a in range(11):
        for b in range(11 - a):
            assert w @ (u**a * v**b) == pytest.approx(_exact_disc_mean(a, b, 1.0), abs=1e-13)


@pytest.mark.parametrize("R, h, rings", [(0.01, 1.0, 3), (1.0, 0.1, 20), (1.0, 0.001, 40)])
def test_disc_rule_has_two_rings_per_mesh_size_between_3_and_40(R, h, rings):
    pts, w = fs.DiskSource((0.0, 0.0), R).quadrature(h)
    r = np.unique(np.round(np.hypot(*pts.T) / R, 10))
    assert r.size == rings
    # one Gauss weight per ring, the same number of angles on each ring (multiple of 4:
    # the rule is symmetric under quarter turns)
    assert pts.shape[0] % (4 * rings) == 0 and w.shape == (pts.shape[0],)


def test_point_source_in_the_first_triangle(unit):
    # masses in triangle 0 are inside the domain
    c = unit.mesh.p[:, unit.mesh.t[:, 0]].mean(axis=1)
    F = fs.PointSource(tuple(c), 3.0).load(unit, 0.0)
    np.testing.assert_allclose(F[unit.mesh.t[:, 0]], [1.0, 1.0, 1.0], rtol=1e-12)


def test_zero_rate_is_allowed(unit):
    assert not fs.PointSource((0.5, 0.5), 0.0).load(unit, 0.0).any()
    assert not fs.UniformSource(0).load(unit, 0.0).any()


def test_dirac_load_outside_masses(unit):
    from femsand.inputs.sources import dirac_load

    pts = np.array([[0.5, 0.5], [2.0, 0.0], [3.0, 0.0]])
    with pytest.raises(fs.InputError, match=r"^two masses at \(2, 0\) lies outside the domain$"):
        dirac_load(unit, pts, np.ones(3), "two masses")
    F = dirac_load(unit, pts, np.array([1.0, 2.0, 3.0]), "two masses", allow_outside=True)
    assert F.sum() == pytest.approx(1.0) and F[node(unit, 0.5, 0.5)] == pytest.approx(1.0)
    with pytest.raises(fs.InputError, match=r"^x at \(2, 0\) lies outside the domain$"):
        dirac_load(unit, pts[1:], np.ones(2), "x", allow_outside=True)


def test_as_source_conversions(unit):
    from femsand.inputs.sources import as_source

    assert repr(as_source([])) == "NoSource()" and repr(as_source(())) == "NoSource()"
    both = as_source([fs.PointSource((0.5, 0.5), 1.0), 0.25])
    assert isinstance(both, fs.SourceSum) and len(both.parts) == 2
    assert both.load(unit, 0.0).sum() == pytest.approx(1.25)
    assert as_source((2,)).load(unit, 0.0).sum() == pytest.approx(2.0)


def test_reprs():
    import functools

    def rain(x, y, t):
        return 0 * x + 1.0

    half = functools.partial(lambda x, y, t, c: c + 0 * x, c=0.5)
    assert repr(fs.FunctionSource(rain)) == "FunctionSource('rain')"
    assert repr(fs.FunctionSource(half)) == f"FunctionSource({half!r})"
    assert repr(fs.NoSource()) == "NoSource()"
    assert repr(fs.DiskSource((0.5, 0.25), 0.1, 2)) == (
        "DiskSource(center=(0.5, 0.25), radius=0.1, rate=2.0)"
    )


PATH = [(0.0, 0.0), (1.0, 0.0)]


@pytest.mark.parametrize(
    "make, message",
    [
        (
            lambda: fs.TimeWindow(1.0, 1.0, 0.5),
            "time window needs 0 <= start < stop, got start=1.0, stop=0.5",
        ),
        (
            lambda: fs.MovingSource([(0, 0)], 1.0),
            "MovingSource path must be two or more finite (x, y) points, got [(0, 0)]",
        ),
        (
            lambda: fs.MovingSource([(0, 0, 0), (1, 0, 0)], 1.0),
            "MovingSource path must be two or more finite (x, y) points, "
            "got [(0, 0, 0), (1, 0, 0)]",
        ),
        (
            lambda: fs.MovingSource([0, 1, 2], 1.0),
            "MovingSource path must be two or more finite (x, y) points, got [0, 1, 2]",
        ),
        (
            lambda: fs.MovingSource([(0, 0), (None, 1)], 1.0),
            "MovingSource path must be two or more finite (x, y) points, got [(0, 0), (None, 1)]",
        ),
        (lambda: fs.MovingSource([(1, 1), (1, 1)], 1.0), "MovingSource path has zero length"),
        (
            lambda: fs.MovingSource(PATH, -1.0),
            "MovingSource speed must be >= 0 and finite, got -1.0",
        ),
        (
            lambda: fs.MovingSource(PATH, np.inf),
            "MovingSource speed must be >= 0 and finite, got inf",
        ),
        (
            lambda: fs.MovingSource(PATH, 1.0, mode="loop"),
            "MovingSource mode must be 'stop' or 'bounce', got 'loop'",
        ),
        (
            lambda: fs.MovingSource(PATH, 1.0, radius=-0.1),
            "MovingSource radius must be >= 0, got -0.1",
        ),
        (
            lambda: fs.MovingSource(PATH, 1.0, radius=np.nan),
            "MovingSource radius must be >= 0, got nan",
        ),
        (
            lambda: fs.MovingSource(PATH, 1.0, rate=-1),
            "MovingSource rate must be >= 0 (sources only add material), got -1",
        ),
        (
            lambda: fs.PointSource((0, np.nan)),
            "PointSource center must be two finite coordinates (x, y), got (0, nan)",
        ),
        (
            lambda: fs.PointSource((None, 0.5)),
            "PointSource center must be two finite coordinates (x, y), got (None, 0.5)",
        ),
        (
            lambda: fs.PointSource((0, 0), -2),
            "PointSource rate must be >= 0 (sources only add material), got -2",
        ),
        (
            lambda: fs.DiskSource((0, 0, 0), 1.0),
            "DiskSource center must be two finite coordinates (x, y), got (0, 0, 0)",
        ),
        (
            lambda: fs.DiskSource((0, 0), np.inf),
            "DiskSource radius must be positive and finite, got inf",
        ),
        (
            lambda: fs.DiskSource((0, 0), 1.0, rate="lots"),
            "DiskSource rate must be a number, got 'lots'",
        ),
        (
            lambda: fs.UniformSource(-1),
            "UniformSource intensity must be >= 0 (sources only add material), got -1",
        ),
        (lambda: fs.UniformSource(np.inf), "UniformSource intensity must be finite, got inf"),
        (lambda: fs.UniformSource(None), "UniformSource intensity must be a number, got None"),
        (lambda: fs.FunctionSource(3), "a source function must be callable as w(x, y, t), got 3"),
        (
            lambda: fs.inputs.sources.as_source("sand"),
            "cannot use 'sand' as a source: give a Source, a callable w(x, y, t), "
            "a number (uniform intensity), a list of these, or None",
        ),
        (
            lambda: fs.inputs.sources.as_source(True),
            "cannot use True as a source: give a Source, a callable w(x, y, t), "
            "a number (uniform intensity), a list of these, or None",
        ),
    ],
)
def test_error_messages(make, message):
    with pytest.raises(fs.InputError) as info:
        make()
    assert str(info.value) == message


def test_load_outside_the_domain_names_the_source(unit):
    with pytest.raises(fs.InputError) as info:
        fs.PointSource((3.0, 0.0)).load(unit, 0.0)
    assert str(info.value) == "PointSource at (3, 0) lies outside the domain"
    with pytest.raises(fs.InputError, match=r"^DiskSource at \(5\.\d+, 5\.\d+\) lies outside"):
        fs.DiskSource((5.0, 5.0), 0.1).load(unit, 0.0)
