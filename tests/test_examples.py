"""Every example runs at small size and writes VTK and pictures that are not blank."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import femsand as fs
from femsand.analysis import analytic
from femsand.io.vtk import read_pvd
from femsand.mesh.p1 import p1_space

pytestmark = pytest.mark.slow

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
NAMES = [
    "cone_on_disk",
    "roof_table",
    "bin_walls",
    "lshape_table",
    "windrow",
    "avalanche",
    "outflow_parts",
    "hopper",
    "rock_face",
]


def _load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _not_blank(png):
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB"), dtype=float)
    return img.shape[0] > 200 and img.std() > 5 and len(np.unique(img.reshape(-1, 3), axis=0)) > 20


@pytest.mark.parametrize("name", NAMES)
def test_example_writes_vtk_and_pictures(name, tmp_path):
    res = _load(name).main(out=str(tmp_path), small=True)
    pvds = list(tmp_path.glob("*.pvd"))
    assert len(pvds) == 1 and len(read_pvd(pvds[0])) == len(res.times)
    pngs = list(tmp_path.glob("*.png"))
    assert pngs and all(_not_blank(p) for p in pngs), pngs
    assert res.balance_error.max() < 1e-8
    # the admissible set holds at every step
    assert res.max_slope_ratio.max() <= 1 + 1e-6 and res.min_thickness.min() >= -1e-9
    CHECKS[name](res)


def _roof(res, w: float, k: float):
    """A full open table: h = k d and outflow = w |Omega| t - k int d, d and its integral
    from the exact distance (P1 interpolant, independent of the solver)."""
    dom = res.domain
    x, y = dom.mesh.p
    d = analytic.open_distance(dom, x, y)
    S = p1_space(dom.mesh)
    assert np.abs(res.h - k * d).max() < 1.5 * dom.mesh_size
    exact_out = w * S.area.sum() * res.times[-1] - k * S.integrate(d)
    assert res.outflow[-1] == pytest.approx(exact_out, rel=0.02)


def _cone(res):
    # a point source Q = 1, k = 1 grows pi H^3 / 3 = t until the foot reaches r = 0.9
    H = analytic.cone_height(res.times[-1])
    assert res.h.max() == pytest.approx(H, rel=0.1)
    assert np.abs(res.outflow).max() < 1e-9 and res.volume[-1] == pytest.approx(res.times[-1])


def _below_roof(res, k):
    """Every admissible surface lies below the roof k d (d: distance to the open part)."""
    dom = res.domain
    x, y = dom.mesh.p
    assert np.all(res.h <= k * analytic.open_distance(dom, x, y) + 1e-9)


def _avalanche(res):
    # after every wall is removed the pile lies below the roof of the open bin
    x, y = res.domain.mesh.p
    d = analytic.open_distance(fs.Domain(res.domain.mesh, open="all"), x, y)
    assert np.all(res.h <= 0.8 * d + 1e-9)
    assert res.volume[-1] < 0.8 * res.volume[int(np.searchsorted(res.times, 1.6 - 1e-9))]


def _parts(res):
    # the source sits at distance 0.4 from the bottom edge, 0.6 from the left one and 1.4
    # from the right one: most material leaves over the bottom
    last = {k: v[-1] for k, v in res.outflow_by_part.items()}
    assert max(last, key=last.get) == "bottom" and last["bottom"] > last["left"] > last["right"]
    _below_roof(res, 1.0)


def _leans_on_steep_face(res, k):
    """Sand lies on triangles steeper than k (the pile leans on the steep support) with
    slope at most k there, and the support stays bare above it."""
    from femsand.analysis.diagnostics import slope

    S = p1_space(res.domain.mesh)
    t = res.domain.mesh.t
    steep = slope(S, res.h0) > 1.5 * k
    full = (res.thickness[t] > 1e-6).all(axis=0)
    assert (steep & full).any()
    assert slope(S, res.h)[steep & full].max() <= k * (1 + 1e-6)
    assert res.bare.any() and np.all(res.thickness[res.bare] == 0.0)


CHECKS = {
    "cone_on_disk": _cone,
    "roof_table": lambda r: _roof(r, 1.0, 1.0),
    "lshape_table": lambda r: _roof(r, 1.0, 1.0),
    "bin_walls": lambda r: _below_roof(r, 0.8),
    "windrow": lambda r: (
        _below_roof(r, 0.7),
        np.testing.assert_allclose(r.inflow[-1], 0.4 * r.times[-1], rtol=1e-9),
    ),
    "avalanche": _avalanche,
    "outflow_parts": _parts,
    "hopper": lambda r: (_leans_on_steep_face(r, 0.7), _cone_volume_kept(r)),
    "rock_face": lambda r: _leans_on_steep_face(r, 0.8),
}


def test_sweep_example_outflow_against_k(tmp_path):
    mod = _load("sweep_bin")
    tab = mod.main(out=str(tmp_path), small=True, workers=2)
    assert _not_blank(tmp_path / "sweep_bin.png")
    assert len(tab.done) == len(tab) == 3 and (tmp_path / "sweep_bin" / "sweep.csv").is_file()
    k, vol, out = tab.column("k"), tab.column("volume"), tab.column("outflow")
    assert np.allclose(vol + out, tab.column("inflow"), rtol=1e-9)
    assert np.all(tab.column("max_slope_ratio") <= 1 + 1e-6)
    # a steeper pile holds more and lets less spill, and lies below the roof k d
    assert np.all(np.diff(k) > 0) and np.all(np.diff(vol) > 0) and np.all(np.diff(out) < 0)
    dom = fs.Domain.from_file(mod.bundled_mesh("bin"))
    x, y = dom.mesh.p
    roof = p1_space(dom.mesh).integrate(analytic.open_distance(dom, x, y))
    assert np.all(vol <= k * roof + 1e-9)
    # the exact scaling h_k(t) = k h_1(t / k): slope 0.5 with half the step at half the
    # time is half the pile of slope 1, to round-off
    tab = fs.sweep(
        mod.bin_run,
        {"k": [0.5, 1.0], "dt": [0.125, 0.25], "t_end": [0.5, 1.0]},
        zip=True,
        workers=1,
        output=tmp_path / "scaled",
    )
    a, b = tab.rows
    assert a["steps"] == b["steps"] == 4
    for m in ("volume", "outflow", "max_height"):
        assert abs(a[m] / 0.5 - b[m]) <= 1e-12 * abs(b[m]), m
    assert a["outflow"] > 0.01  # both piles reached the open side: the scaling covers spilling


def _cone_volume_kept(res):
    # the hopper's rim is far above the pile: nothing leaves, and the volume measured
    # from the surface is all that was poured
    assert np.abs(res.outflow).max() < 1e-9
    assert res.volume[-1] == pytest.approx(res.times[-1], rel=1e-9)


def test_every_example_is_tested():
    # bcre_fig3 writes two series (one per nu) and is run by tests/test_bcre.py;
    # sweep_bin writes a sweep (one series per run)
    tested = NAMES + ["bcre_fig3", "sweep_bin"]
    assert sorted(tested) == sorted(p.stem for p in EXAMPLES.glob("*.py"))
