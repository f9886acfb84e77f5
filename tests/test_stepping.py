"""Step sequences, avalanche events, time windows, moving sources, outflow per part."""

import numpy as np
import pytest

import femsand as fs
from femsand.run.schedule import time_grid, with_event_times


def test_time_grid_ends_exactly_at_t_end():
    t = time_grid(1.0, 0.3)
    np.testing.assert_allclose(t, [0, 0.3, 0.6, 0.9, 1.0])
    assert time_grid(1.0, 0.25)[-1] == 1.0 and len(time_grid(1.0, 0.25)) == 5
    assert len(with_event_times(time_grid(1.0, 0.25), [fs.Event(0.4)])) == 6


def test_removing_a_wall_triggers_an_avalanche():
    # filled against the walls (steady h = k y), then the top wall is removed: the pile
    # slides in one step to the roof k * min(y, 1 - y) and the lost volume leaves
    # through the new open side
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.05, open="bottom")
    k = 0.8
    model = fs.VariationalModel(dom, k=k, source=1.0)
    res = model.run(
        t_end=1.5, dt=0.25, events=[fs.Event(1.25, open=["bottom", "top"], source=None)]
    )
    i = int(np.argmin(np.abs(res.times - 1.25)))
    assert res.volume[i] == pytest.approx(k / 2, rel=1e-6)  # k y held by the walls
    y = dom.mesh.p[1]
    roof = k * np.minimum(y, 1 - y)
    assert np.abs(res.h - roof).max() < 0.05  # ridge rounding O(h)
    assert res.volume[-1] == pytest.approx(k / 4, rel=0.03)
    jump = res.outflow_by_part["top"][-1] - res.outflow_by_part["top"][i]
    assert jump == pytest.approx(res.volume[i] - res.volume[-1], rel=1e-5)
    parts = sum(v[-1] for v in res.outflow_by_part.values())
    assert parts == pytest.approx(res.outflow[-1], rel=1e-12)
    assert res.outflow_by_part["top"][i] == 0.0
    assert res.balance_error.max() < 1e-8
    assert res.max_slope_ratio.max() <= 1 + 1e-6
    # the run restores the model: a second run without events is the steady k y again
    again = model.run(t_end=1.5, dt=0.5)
    np.testing.assert_allclose(again.h, k * y, atol=1e-6)


def test_k_drop_event_conserves_mass_in_a_closed_box():
    dom = fs.Domain.rectangle((-0.5, -0.5), (0.5, 0.5), h=0.08, open=[], wall="all")
    res = fs.VariationalModel(dom, k=1.0, source=fs.PointSource((0, 0), 1.0)).run(
        t_end=0.4, dt=0.1, events=[fs.Event(0.2, k=0.5)]
    )
    np.testing.assert_allclose(res.volume, res.inflow, rtol=1e-10)
    assert res.max_slope_ratio.max() <= 1 + 1e-6  # against the k of each step
    assert (
        fs.diagnostics.max_slope_ratio(
            fs.mesh.p1.p1_space(dom.mesh), res.h, np.full(dom.ntriangles, 0.5)
        )
        <= 1 + 1e-6
    )


def test_time_window_delivers_exact_volume():
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.1, open=[], wall="all")
    src = fs.DiskSource((0.5, 0.5), 0.1, 2.0).between(0.05, 0.33)
    res = fs.VariationalModel(dom, k=1.0, source=src).run(t_end=0.5, dt=0.1)
    assert res.inflow[-1] == pytest.approx(2.0 * 0.28, rel=1e-12)
    np.testing.assert_allclose(res.volume, res.inflow, rtol=1e-10, atol=1e-15)


def test_moving_source_builds_a_windrow():
    dom = fs.Domain.rectangle((0, 0), (2, 1), h=0.05)
    src = fs.MovingSource([(0.4, 0.5), (1.6, 0.5)], speed=1.2, rate=0.3)
    res = fs.VariationalModel(dom, k=1.0, source=src).run(t_end=1.0, dt=0.1)
    x, y = dom.mesh.p
    assert res.inflow[-1] == pytest.approx(0.3, rel=1e-12)
    assert res.balance_error.max() < 1e-8
    # a ridge along the path: heights along y = 0.5 vary little between x = 0.6 and 1.4
    line = (np.abs(y - 0.5) < 0.03) & (x > 0.6) & (x < 1.4)
    assert res.h[line].min() > 0.5 * res.h[line].max()
    assert res.h.max() < 0.5


def test_bad_events_fail_before_computing(tmp_path):
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.2)
    model = fs.VariationalModel(dom, k=1.0, support=lambda x, y: 0.6 * x, source=1.0)
    with pytest.raises(fs.BoundaryError, match="unknown boundary group"):
        model.run(t_end=1.0, dt=0.25, events=[fs.Event(0.5, open="spout")])
    with pytest.raises(fs.InputError, match="event time"):
        fs.Event(-1.0)
