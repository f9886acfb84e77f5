"""The variational model on random ground: fractal and real-like terrains with slopes up
to 3k, plateaus and ramps ending at walls, pits, piles on piles, drops of k on steep
supports, offsets and units.  Every case must settle and keep what is measured from its
surface: the volume (the P1 integral of h - h0) is the inflow minus the outflow in every
step, h >= h0, the triangles bounded by k are at most k steep, no open node takes sand
in, and what left is no more than what came in and lay there."""

import os

import numpy as np
import pytest
import skfem
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

import femsand as fs

pytestmark = pytest.mark.slow

CASES = settings(
    max_examples=int(os.environ.get("FEMSAND_FUZZ_CASES", 90)),
    deadline=None,
    derandomize=True,
    suppress_health_check=list(HealthCheck),
    phases=[Phase.generate]
    + ([Phase.shrink] if os.environ.get("FEMSAND_FUZZ_SHRINK", "1") != "0" else []),
)

_MESHES: dict = {}


def _square(n: int, jitter: float, seed: int):
    """The unit square on an n x n grid, interior nodes jittered (cached)."""
    key = (n, round(jitter, 2), seed % 4)
    if key not in _MESHES:
        mesh = skfem.MeshTri.init_tensor(np.linspace(0, 1, n), np.linspace(0, 1, n))
        p = mesh.p.copy()
        inner = (p > 1e-9).all(axis=0) & (p < 1 - 1e-9).all(axis=0)
        rng = np.random.default_rng(key[2])
        p[:, inner] += jitter / (n - 1) * rng.uniform(-0.5, 0.5, (2, inner.sum()))
        _MESHES[key] = skfem.MeshTri(p, mesh.t)
    return _MESHES[key]


def _fractal(seed: int, beta: float):
    """A random smooth terrain: Fourier modes with amplitudes falling as f^-beta."""
    rng = np.random.default_rng(seed)
    modes = [(rng.integers(1, 6), rng.integers(-5, 6), rng.uniform(0, 2 * np.pi)) for _ in range(8)]
    amp = [rng.normal() / np.hypot(a, b) ** beta for a, b, _ in modes]

    def f(x, y):
        return sum(
            c * np.cos(2 * np.pi * (a * x + b * y) + ph) for c, (a, b, ph) in zip(amp, modes)
        )

    return f


def _scaled(f, space, slope):
    """``f`` scaled so that its steepest triangle has the slope ``slope``."""
    z = f(*space.mesh.p)
    s = fs.diagnostics.slope(space, z).max()
    return z * (slope / s if s > 0 else 0.0)


def _check(model, res, initial=0.0):
    """The invariants measured from the surface."""
    S = model.space
    volume = fs.diagnostics.volume(S, res.h - res.h0)
    scale = max(res.inflow[-1], abs(volume), initial, 1e-300)
    floor = 1e-13 * float(S.node_volumes() @ (np.abs(res.h) + np.abs(res.h0)))
    assert abs(volume - initial - (res.inflow[-1] - res.outflow[-1])) <= 1e-9 * scale + floor
    step_scale = np.maximum(np.maximum(res.volume[1:], np.diff(res.inflow)), initial)
    assert np.all(np.abs(res.step_balance) <= 1e-9 * step_scale + floor)
    height = max(np.ptp(res.h0), float(np.max(res.h - res.h0)), 1e-300)
    assert res.min_thickness.min() >= -1e-10 * height
    assert res.max_slope_ratio.max() <= 1.0 + 1e-6
    assert res.min_outflow.min() >= -1e-8 * scale
    assert res.outflow[-1] <= res.inflow[-1] + initial + 1e-9 * scale


def _source(rng_seed, center=None):
    rng = np.random.default_rng(rng_seed)
    c = tuple(rng.uniform(0.15, 0.85, 2)) if center is None else center
    return fs.PointSource(c, rate=float(rng.uniform(0.2, 2.0)))


@CASES
@given(
    seed=st.integers(0, 10**6),
    slope=st.floats(0.1, 3.0),
    beta=st.floats(0.5, 2.5),
    n=st.integers(7, 12),
    open_=st.sampled_from(["all", "left", "bottom", "top"]),
    dt=st.sampled_from([0.05, 0.1, 0.2]),
)
def test_fractal_terrains(seed, slope, beta, n, open_, dt):
    mesh = _square(n, 0.6, seed)
    dom = fs.Domain(mesh, open="all" if open_ == "all" else _side(open_))
    S = fs.VariationalModel(dom).space
    h0 = _scaled(_fractal(seed, beta), S, slope)
    model = fs.VariationalModel(dom, k=1.0, support=h0, source=_source(seed))
    _check(model, model.run(t_end=0.3, dt=dt))


def _side(name):
    return {
        "left": lambda x, y: x < 1e-9,
        "bottom": lambda x, y: y < 1e-9,
        "top": lambda x, y: y > 1 - 1e-9,
    }[name]


@CASES
@given(
    seed=st.integers(0, 10**6),
    ramp=st.floats(0.1, 3.0),
    level=st.floats(0.1, 0.9),
    k=st.floats(0.3, 1.5),
    walls=st.sampled_from(["right", "top", "right and top"]),
)
def test_plateaus_and_ramps_ending_at_walls(seed, ramp, level, k, walls):
    # a ramp rising to a plateau that ends at the walls; open on the low side
    mesh = _square(9, 0.5, seed)
    dom = fs.Domain(mesh, open=lambda x, y: x < 1e-9)

    def support(x, y):
        return ramp * np.minimum(x, level) + (0.2 * ramp * y if "top" in walls else 0.0)

    model = fs.VariationalModel(dom, k=k, support=support, source=_source(seed))
    _check(model, model.run(t_end=0.4, dt=0.1))


@CASES
@given(
    seed=st.integers(0, 10**6),
    slope=st.floats(1.05, 3.0),
    cx=st.floats(0.3, 0.7),
    cy=st.floats(0.3, 0.7),
    on_rim=st.booleans(),
)
def test_pits(seed, slope, cx, cy, on_rim):
    mesh = _square(10, 0.5, seed)
    dom = fs.Domain(mesh)

    def support(x, y):
        return slope * np.hypot(x - cx, y - cy)

    where = (cx + 0.25, cy) if on_rim else (cx, cy)
    model = fs.VariationalModel(dom, k=1.0, support=support, source=_source(seed, where))
    _check(model, model.run(t_end=0.3, dt=0.1))


@CASES
@given(
    seed=st.integers(0, 10**6),
    k1=st.floats(0.6, 1.2),
    drop=st.floats(0.0, 0.2),
    x2=st.floats(0.2, 0.8),
)
def test_a_pile_on_a_pile(seed, k1, drop, x2):
    mesh = _square(10, 0.5, seed)
    dom = fs.Domain(mesh)
    old = fs.VariationalModel(dom, k=k1, source=fs.PointSource((0.5, 0.5), 1.0))
    h1 = old.run(t_end=0.2, dt=0.1).h
    model = fs.VariationalModel(
        dom, k=k1 * (1 - drop), support=h1, source=fs.PointSource((x2, 0.5), 1.0)
    )
    _check(model, model.run(t_end=0.2, dt=0.05))


@CASES
@given(
    seed=st.integers(0, 10**6),
    slope=st.floats(0.2, 2.0),
    beta=st.floats(0.5, 2.0),
    k_after=st.floats(0.2, 1.0),
    t_event=st.sampled_from([0.1, 0.2]),
)
def test_drops_of_k_on_steep_supports(seed, slope, beta, k_after, t_event):
    mesh = _square(9, 0.5, seed)
    dom = fs.Domain(mesh, open=lambda x, y: (x < 1e-9) | (y < 1e-9))
    S = fs.VariationalModel(dom).space
    h0 = _scaled(_fractal(seed, beta), S, slope)
    model = fs.VariationalModel(dom, k=1.2, support=h0, source=_source(seed))
    res = model.run(t_end=0.3, dt=0.1, events=[fs.Event(t_event, k=k_after)])
    _check(model, res)


@CASES
@given(
    seed=st.integers(0, 10**6),
    slope=st.floats(0.3, 3.0),
    datum=st.sampled_from([100.0, 1700.0, 1e4]),
    unit=st.sampled_from([1e-3, 1.0, 1e3]),
    origin=st.sampled_from([(0.0, 0.0), (5e5, 4e6), (1e7, 1e7)]),
)
def test_offsets_and_units(seed, slope, datum, unit, origin):
    # a fractal yard at a datum, in a unit, at an origin: the invariants hold there too
    base = _square(9, 0.5, seed)
    L = 100.0 * unit  # a 100 m yard
    mesh = skfem.MeshTri(base.p * L + np.array(origin)[:, None] * unit, base.t)
    dom = fs.Domain(mesh)
    S = fs.VariationalModel(fs.Domain(base)).space
    h0 = datum * unit + L * _scaled(_fractal(seed, 1.5), S, slope)
    c = tuple(np.array(origin) * unit + 0.5 * L)
    model = fs.VariationalModel(dom, k=1.0, support=h0, source=fs.PointSource(c, 50.0 * unit**3))
    _check(model, model.run(t_end=3.0, dt=1.0))


FAMILIES = [
    test_fractal_terrains,
    test_plateaus_and_ramps_ending_at_walls,
    test_pits,
    test_a_pile_on_a_pile,
    test_drops_of_k_on_steep_supports,
    test_offsets_and_units,
]


def test_the_suite_runs_at_least_five_hundred_cases():
    assert len(FAMILIES) * CASES.max_examples >= 500


@pytest.mark.parametrize("k2", [1.0, 0.99, 0.95, 0.9])
def test_the_pile_on_a_pile_of_the_trust_report(k2):
    # a second pour with a smaller k onto the surface of an earlier pile (disc, h = 0.05)
    dom = fs.Domain.disk(radius=1.0, h=0.05)
    src = fs.PointSource((0, 0), rate=1.0)
    r1 = fs.VariationalModel(dom, k=1.0, support=0.0, source=src).run(t_end=0.5, dt=0.05)
    model = fs.VariationalModel(dom, k=k2, support=r1.h, source=fs.PointSource((0.3, 0), 1.0))
    res = model.run(t_end=0.3, dt=0.05)
    _check(model, res)
    assert 0.09 < res.volume[-1] < 0.125
