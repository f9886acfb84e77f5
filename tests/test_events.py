"""Events and the configurations they lead to (femsand.run.events)."""

import numpy as np
import pytest
from skfem import MeshTri

import femsand as fs
from femsand.errors import BoundaryError, InputError
from femsand.inputs.sources import NoSource, UniformSource
from femsand.mesh.p1 import p1_space
from femsand.run.events import KEEP, Configuration, event_configurations


@pytest.fixture(scope="module")
def box():
    """The unit square (32 triangles, 4 facets a side) open at the bottom, walled
    elsewhere, with k = 1 and a point source."""
    dom = fs.Domain(MeshTri().refined(2).with_defaults(), open="bottom")
    space = p1_space(dom.mesh)
    k = np.ones(dom.ntriangles)
    return Configuration(dom, k, fs.PointSource((0.5, 0.5), 1.0)), space


def lengths(dom):
    """Lengths of the open and the wall part."""
    return (
        float(dom.facet_lengths(dom.open_facets).sum()),
        float(dom.facet_lengths(dom.wall_facets).sum()),
    )


@pytest.mark.parametrize("time", [0.0, -1.0, np.nan, np.inf, "1.0", None])
def test_event_time_must_be_positive_and_finite(time):
    with pytest.raises(InputError) as info:
        fs.Event(time)
    assert str(info.value) == f"event time must be a positive finite number, got {time!r}"


def test_event_time_accepts_small_and_numpy_numbers():
    assert fs.Event(1e-12).time == 1e-12
    assert fs.Event(np.float64(0.5)).time == 0.5
    assert fs.Event(2).k is KEEP and fs.Event(2).source is KEEP


def test_no_events_and_an_event_that_changes_nothing(box):
    initial, space = box
    assert event_configurations(initial, [], space) == []
    [(ev, cfg)] = event_configurations(initial, [fs.Event(0.5)], space)
    assert ev.time == 0.5
    assert cfg.domain is initial.domain and cfg.k is initial.k and cfg.source is initial.source


def test_events_are_applied_in_time_order_and_build_on_each_other(box):
    initial, space = box
    late = fs.Event(0.75, k=0.5)
    early = fs.Event(0.25, open=["bottom", "top"])
    last = fs.Event(1.5, source=None)
    out = event_configurations(initial, [late, last, early], space)
    assert [ev for ev, _ in out] == [early, late, last]
    (_, c1), (_, c2), (_, c3) = out
    # 0.25: the top wall is removed (the rest of the boundary stays wall)
    assert lengths(c1.domain) == (2.0, 2.0)
    np.testing.assert_array_equal(c1.k, initial.k)
    assert c1.source is initial.source
    # 0.75: k drops, the boundary of 0.25 is kept
    assert c2.domain is c1.domain
    np.testing.assert_array_equal(c2.k, np.full(initial.domain.ntriangles, 0.5))
    assert c2.source is initial.source
    # 1.5: the source is switched off, the rest kept
    assert isinstance(c3.source, NoSource)
    assert c3.domain is c1.domain and c3.k is c2.k
    # the initial configuration itself is unchanged
    assert lengths(initial.domain) == (1.0, 3.0)


def test_boundary_events(box):
    initial, space = box

    def after(**kw):
        [(_, cfg)] = event_configurations(initial, [fs.Event(1.0, **kw)], space)
        return cfg.domain

    # a wall only: the rest of the boundary is open
    only_wall = after(wall="left")
    assert lengths(only_wall) == (3.0, 1.0)
    np.testing.assert_array_equal(only_wall.wall_facets, np.sort(initial.domain.groups["left"]))
    # open only: the rest is wall
    assert lengths(after(open="all")) == (4.0, 0.0)
    assert lengths(after(open=["left", "right"])) == (2.0, 2.0)
    # both
    closed = after(open=[], wall="all")
    assert lengths(closed) == (0.0, 4.0) and closed.open_nodes.size == 0
    assert lengths(after(open="top", wall=["left", "right", "bottom"])) == (1.0, 3.0)
    with pytest.raises(BoundaryError, match="neither the open nor the wall"):
        after(open="top", wall="left")


def test_k_and_source_events(box):
    initial, space = box
    [(_, cfg)] = event_configurations(
        initial, [fs.Event(0.5, k=lambda x, y: 0.5 + x, source=2.0)], space
    )
    x = space.mesh.p[0][space.mesh.t].mean(axis=0)
    np.testing.assert_allclose(cfg.k, 0.5 + x, rtol=1e-14)
    assert isinstance(cfg.source, UniformSource) and cfg.source.intensity == 2.0
    assert cfg.domain is initial.domain
    with pytest.raises(InputError) as info:
        event_configurations(initial, [fs.Event(0.5, k=-1.0)], space)
    assert str(info.value) == "k of the event at t=0.5 must be > 0 everywhere (min -1)"
    with pytest.raises(InputError, match="cannot use 'lots' as a source"):
        event_configurations(initial, [fs.Event(0.5, source="lots")], space)


def test_check_sees_every_new_configuration_and_names_the_event(box):
    initial, space = box
    seen = []
    events = [fs.Event(0.3, k=0.5), fs.Event(0.125, source=None)]
    out = event_configurations(initial, events, space, check=lambda c, w: seen.append((c, w)))
    assert [w for _, w in seen] == [" after the event at t=0.125", " after the event at t=0.3"]
    assert [c for c, _ in seen] == [c for _, c in out]
    assert isinstance(seen[0][0], Configuration)

    def refuse(cfg, when):
        if cfg.k.min() < 0.75:
            raise InputError("support too steep" + when)

    with pytest.raises(InputError, match="^support too steep after the event at t=0.3$"):
        event_configurations(initial, events, space, check=refuse)


def test_objects_that_are_not_events_are_refused_before_any_event_is_applied(box):
    initial, space = box
    with pytest.raises(InputError) as info:
        event_configurations(initial, [fs.Event(0.5, open="spout"), 42], space)
    assert str(info.value) == "events must be femsand.Event objects, got 42"
    with pytest.raises(InputError, match="^events must be femsand.Event objects, got 'x'$"):
        event_configurations(initial, ["x"], space)
