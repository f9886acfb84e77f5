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
