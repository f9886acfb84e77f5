import numpy as np
import pytest

import femsand as fs
from femsand.io.vtk import read_pvd


def test_run_writes_a_pvd_series_paraview_can_open(tmp_path, coarse_disk):
    pv = pytest.importorskip("pyvista")
    model = fs.VariationalModel(coarse_disk, k=1.0, source=fs.PointSource((0, 0), 1.0))
    res = model.run(t_end=0.3, dt=0.1, output=str(tmp_path / "cone"))
    assert res.output == str(tmp_path / "cone.pvd")
    entries = read_pvd(tmp_path / "cone.pvd")
    np.testing.assert_allclose([t for t, _ in entries], res.times)
    assert all(p.is_file() for _, p in entries)
    assert not list(tmp_path.rglob("*.tmp"))
    last = pv.read(entries[-1][1])
    assert last.n_points == coarse_disk.nnodes and last.n_cells == coarse_disk.ntriangles
    np.testing.assert_allclose(last.point_data["h"], res.h)
    np.testing.assert_allclose(last.point_data["thickness"], res.h - res.h0)
    assert last.cell_data["flux"].shape == (coarse_disk.ntriangles, 3)
    np.testing.assert_allclose(last.cell_data["flux"][:, :2], res.flux)
    np.testing.assert_allclose(last.cell_data["m"], res.m)
    assert last.cell_data["slope"].max() <= 1 + 1e-6
    tags = last.point_data["boundary"]
    assert set(np.unique(tags)) == {0, 1}
    series = pv.get_reader(str(tmp_path / "cone.pvd"))
    assert len(series.time_values) == len(res.times)


def test_a_shorter_run_into_the_same_prefix_leaves_no_frame_of_the_longer_one(
    tmp_path, coarse_disk
):
    model = fs.VariationalModel(coarse_disk, k=1.0, source=fs.PointSource((0, 0), 1.0))
    model.run(t_end=0.5, dt=0.1, output=str(tmp_path / "cone"))
    mine = tmp_path / "cone" / "notes.txt"
    mine.write_text("a file of the user's")
    res = model.run(t_end=0.2, dt=0.1, output=str(tmp_path / "cone"))
    frames = sorted(p.name for p in (tmp_path / "cone").glob("*.vtu"))
    assert frames == [f"step_{i:05d}.vtu" for i in range(len(res.times))] and len(frames) == 3
    assert mine.is_file()  # only the series' own frames are removed
