"""Elevation grids (femsand.mesh.grid): ESRI ASCII in, a mesh of the valid cell centres
with the raster as its support out; bad files refused with the reason."""

import numpy as np
import pytest

import femsand as fs
from femsand.io.bundled import bundled_mesh
from femsand.mesh.grid import grid_mesh, read_esri_ascii
from femsand.mesh.p1 import p1_space


def _write(path, rows, nodata="-9999", corner=("xllcorner", 100.0), extra=""):
    body = "\n".join(" ".join(str(v) for v in r) for r in rows)
    path.write_text(
        f"ncols {len(rows[0])}\nnrows {len(rows)}\n{corner[0]} {corner[1]}\n"
        f"yllcorner 200.0\ncellsize 2.0\nNODATA_value {nodata}\n{extra}{body}\n"
    )
    return path


def test_a_plane_grid_is_meshed_at_its_cell_centres_with_its_exact_slope(tmp_path):
    # z = 3 + 0.25 x - 0.5 y at the cell centres: every triangle has that gradient
    nr, nc = 4, 5
    xc = 100.0 + (np.arange(nc) + 0.5) * 2.0
    yc = 200.0 + (nr - 1 - np.arange(nr) + 0.5) * 2.0
    z = 3 + 0.25 * xc[None, :] - 0.5 * yc[:, None]
    dom, h0 = fs.grid_domain(_write(tmp_path / "p.asc", z.tolist()))
    assert dom.nnodes == nr * nc and dom.ntriangles == 2 * (nr - 1) * (nc - 1)
    assert dom.area == pytest.approx((nr - 1) * (nc - 1) * 4.0)
    S = p1_space(dom.mesh)
    np.testing.assert_allclose(S.gradient(h0), np.tile([0.25, -0.5], (dom.ntriangles, 1)))
    x, y = dom.mesh.p
    np.testing.assert_allclose(h0, 3 + 0.25 * x - 0.5 * y)
    assert dom.open_nodes.size == 2 * (nr + nc) - 4  # the whole edge of the data


def test_nodata_cells_are_left_out_and_never_an_elevation(tmp_path):
    rows = [[1, 1, 1, -9999], [1, 1, 1, 1], [1, 1, 1, 1]]
    g = read_esri_ascii(_write(tmp_path / "n.asc", rows))
    assert np.isnan(g.z[0, 3]) and np.isfinite(g.z).sum() == 11
    mesh, h0 = grid_mesh(g)
    # the corner cell's only square is left out with it; the other 11 centres stay
    assert mesh.p.shape[1] == 11 and np.all(h0 == 1.0)
    assert mesh.t.shape[1] == 2 * (3 + 2)


def test_a_centre_header_is_the_same_grid(tmp_path):
    rows = [[1, 2], [3, 4]]
    a = read_esri_ascii(_write(tmp_path / "a.asc", rows))
    b = read_esri_ascii(_write(tmp_path / "b.asc", rows, corner=("xllcenter", 101.0)))
    assert a.x0 == b.x0 == 100.0 and np.array_equal(a.z, b.z)


@pytest.mark.parametrize(
    "text, match",
    [
        ("ncols 2\nnrows 2\n1 2 3 4\n", "lacks the header entries"),
        ("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize -1\n1 2 3 4\n", "cell size"),
        ("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3\n", "holds 3 values"),
        ("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 x 4\n", "not a number"),
    ],
)
def test_bad_grids_are_refused_with_the_reason(tmp_path, text, match):
    p = tmp_path / "bad.asc"
    p.write_text(text)
    with pytest.raises(fs.InputError, match=match):
        read_esri_ascii(p)


def test_unreadable_and_empty_grids_are_refused(tmp_path):
    with pytest.raises(fs.InputError, match="cannot read"):
        read_esri_ascii(tmp_path / "missing.asc")
    lone = _write(tmp_path / "lone.asc", [[1, -9999], [-9999, 1]])
    with pytest.raises(fs.InputError, match="no square of four cells"):
        fs.grid_domain(lone)


def test_the_bundled_gully_is_real_ground_above_1600_m():
    dom, h0 = fs.grid_domain(bundled_mesh("west_bijou_gully"))
    assert (dom.nnodes, dom.ntriangles) == (1086, 1928)
    assert 1680 < h0.min() < h0.max() < 1726
    x, y = dom.mesh.p
    assert 559705 < x.min() < x.max() < 559705 + 43 * 3
    slope = fs.diagnostics.slope(p1_space(dom.mesh), h0)
    assert 0.85 < slope.max() < 0.9
