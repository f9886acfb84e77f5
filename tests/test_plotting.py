"""Pictures of femsand results: 3D surfaces, profiles, histories, animations."""

import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import femsand as fs
from femsand.io.vtk import read_pvd, write_vtu

pytest.importorskip("pyvista")
pytest.importorskip("matplotlib")
pytest.importorskip("imageio")

from femsand import viz as plotting  # noqa: E402

SMALL = (360, 270)  # window size of the 3D tests: enough for the checks, quick to render


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt

    plt.close("all")  # functions called without png= return pyplot figures


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A small cone run with a PVD series of 4 steps (t = 0, 0.1, 0.2, 0.3)."""
    out = tmp_path_factory.mktemp("plot") / "run"
    dom = fs.Domain.disk(1.0, h=0.15)
    model = fs.VariationalModel(dom, k=1.0, source=fs.PointSource((0, 0), 1.0))
    return model.run(t_end=0.3, dt=0.1, output=str(out))


@pytest.fixture(scope="module")
def bin_run(tmp_path_factory):
    """A bin (three walls, open top) with a pile against the bottom wall."""
    out = tmp_path_factory.mktemp("bin") / "bin"
    dom = fs.Domain.rectangle((0, 0), (2, 1), h=0.2, open="top")
    model = fs.VariationalModel(dom, k=1.0, source=fs.DiskSource((0.6, 0.3), 0.2, 2.0))
    return model.run(t_end=0.2, dt=0.1, output=str(out))


def read_image(path) -> np.ndarray:
    import imageio.v3 as iio

    return iio.imread(path)


def assert_picture(img_or_path, min_std=8.0, min_colors=16):
    """A written, non-blank picture: varied pixels and more than a few colours."""
    if isinstance(img_or_path, (str, Path)):
        path = Path(img_or_path)
        assert path.is_file() and path.stat().st_size > 1000, path
        img = read_image(path)
    else:
        img = img_or_path
    rgb = np.asarray(img)[..., :3]
    assert rgb.ndim == 3 and rgb.shape[0] > 50 and rgb.shape[1] > 50
    assert rgb.std() > min_std, f"blank picture (pixel std {rgb.std():.2f})"
    ncolors = len(np.unique(rgb.reshape(-1, 3), axis=0))
    assert ncolors > min_colors, f"only {ncolors} colours"
    return rgb


# ---------------------------------------------------------------------- plot_surface
@pytest.mark.parametrize("color_by", plotting.COLOR_BY)
def test_plot_surface_of_a_result_for_every_field(run, tmp_path, color_by):
    png = plotting.plot_surface(
        run, tmp_path / f"{color_by}.png", color_by=color_by, window_size=SMALL
    )
    assert png == tmp_path / f"{color_by}.png"
    assert assert_picture(png).shape[:2] == (SMALL[1], SMALL[0])


def test_plot_surface_reads_pvd_steps_and_vtu(run, tmp_path):
    steps = read_pvd(run.output)
    first = plotting.plot_surface(
        run.output, tmp_path / "first.png", time_index=0, window_size=SMALL, camera="top"
    )
    last = plotting.plot_surface(
        run.output,
        tmp_path / "last.png",
        color_by="flux",
        window_size=SMALL,
        show_edges=True,
        warp="auto",
    )
    vtu = plotting.plot_surface(
        steps[2][1],
        tmp_path / "vtu.png",
        color_by="slope",
        window_size=SMALL,
        camera=(20, 45),
        title="custom",
    )
    for png in (first, last, vtu):
        assert_picture(png)
    # the flat initial state and the grown pile are different pictures
    assert np.abs(read_image(first).astype(int) - read_image(last)).mean() > 1
    snap = plotting.load_snapshot(steps[2][1])
    assert snap.time == pytest.approx(steps[2][0])


def test_plot_surface_returns_the_image_without_png(run):
    img = plotting.plot_surface(run, color_by="m", window_size=SMALL)
    assert isinstance(img, np.ndarray) and img.dtype == np.uint8
    assert_picture(img)


def test_plot_surface_draws_walls_of_a_bin(bin_run, tmp_path):
    png = plotting.plot_surface(bin_run, tmp_path / "bin.png", window_size=SMALL)
    assert_picture(png)


def test_duck_typed_result_with_nodal_m_like_bcre(run, tmp_path):
    """Anything with .domain and .h works; m may be nodal; flux may be missing."""
    n = run.domain.nnodes
    res = SimpleNamespace(domain=run.domain, h=run.h, m=np.linspace(0, 1, n), t=0.3)
    assert_picture(plotting.plot_surface(res, tmp_path / "m.png", color_by="m", window_size=SMALL))
    snap = plotting.load_snapshot(res)
    assert snap.field("m")[1] == "point" and snap.time == 0.3
    assert snap.field("slope")[1] == "cell"  # computed from h
    with pytest.raises(ValueError, match="'flux' is not available"):
        plotting.plot_surface(res, tmp_path / "f.png", color_by="flux")
    # and a VTU with nodal h, thickness, m only (what the BCRE model writes)
    vtu = tmp_path / "bcre.vtu"
    write_vtu(
        vtu, run.domain.mesh.p, run.domain.mesh.t, {"h": run.h, "thickness": run.h, "m": res.m}, {}
    )
    assert_picture(
        plotting.plot_surface(vtu, tmp_path / "bcre.png", color_by="m", window_size=SMALL)
    )
    ax = plotting.plot_profile(vtu, (-1, 0), (1, 0), fields=("h", "support", "m"))
    assert len(ax.figure.axes) == 2  # m against the right axis; no support to draw


# ---------------------------------------------------------------------- matplotlib
def test_plot_profile_of_result_and_of_several_pvd_times(run, tmp_path):
    one = plotting.plot_profile(run, (-1, 0), (1, 0), tmp_path / "one.png", exact=fs.analytic.cone)
    assert_picture(one)
    many = plotting.plot_profile(
        run.output,
        (-1, -0.2),
        (1, 0.2),
        tmp_path / "many.png",
        times="all",
        exact=lambda x, y, t: fs.analytic.cone(x, y, t),
        fields=("h", "support", "slope"),
    )
    assert_picture(many)
    ax = plotting.plot_profile(run.output, (-1, 0), (1, 0), times=[0.1, 0.3], n=50)
    h_lines = [ln for ln in ax.get_lines() if ln.get_label().startswith("height")]
    assert len(h_lines) == 2
    # linear interpolation on the P1 mesh reproduces the nodal values at the apex
    ys = [ln.get_ydata() for ln in h_lines]
    assert np.nanmax(ys[1]) > np.nanmax(ys[0]) > 0
    assert np.nanmax(ys[1]) <= run.h.max() + 1e-12


def test_plot_profile_samples_outside_the_mesh_as_gaps(run):
    ax = plotting.plot_profile(run, (0, 0), (2, 0), n=41, fields="h")
    y = ax.get_lines()[0].get_ydata()
    assert np.isnan(y[-5:]).all() and np.isfinite(y[:15]).all()


def test_plot_history_of_result_and_of_pvd(run, tmp_path):
    assert_picture(plotting.plot_history(run, tmp_path / "hist.png"))
    assert_picture(plotting.plot_history(run.output, tmp_path / "hist_pvd.png"))
    fig = plotting.plot_history(run.output)
    vol = fig.axes[0].get_lines()[0].get_ydata()
    np.testing.assert_allclose(vol, run.volume, rtol=1e-9, atol=1e-12)


# ---------------------------------------------------------------------- animations, CLI
def test_animate_has_one_frame_per_step(run, tmp_path):
    gif = plotting.animate(
        run.output, tmp_path / "run.gif", color_by="thickness", fps=4, window_size=SMALL
    )
    import imageio.v3 as iio

    frames = iio.imread(gif, index=None)
    assert frames.shape[0] == len(read_pvd(run.output)) == 4
    for frame in frames[1:]:
        assert_picture(frame)


def test_animate_every_other_step_keeps_the_last(run, tmp_path):
    import imageio.v3 as iio

    gif = plotting.animate(run, tmp_path / "r.gif", every=2, window_size=SMALL)
    assert iio.imread(gif, index=None).shape[0] == 3  # steps 0, 2 and the last, 3


def test_history_of_a_bcre_like_result_counts_the_rolling_layer(run):
    res = SimpleNamespace(
        domain=run.domain,
        h=run.h,
        times=run.times,
        volume=run.volume - 0.5 * run.times,
        stored_volume=run.volume,
        inflow=run.inflow,
        outflow=run.outflow,
    )
    fig = plotting.plot_history(res)
    labels = [ln.get_label() for ln in fig.axes[0].get_lines()]
    assert any("rolling layer" in lb for lb in labels)
    err = fig.axes[1].get_lines()[0].get_ydata() if fig.axes[1].get_lines() else []
    assert np.all(np.asarray(err) < 1e-8)


def test_render_writes_png_and_gif(run, tmp_path):
    out = plotting.render(run.output, tmp_path / "r.png", gif=tmp_path / "r.gif", color_by="flux")
    assert out == [tmp_path / "r.png", tmp_path / "r.gif"]
    assert_picture(out[0])
    assert out[1].stat().st_size > 1000


# ---------------------------------------------------------------------- errors
def test_unknown_color_by_lists_the_choices(run, tmp_path):
    for call in (
        lambda: plotting.plot_surface(run, tmp_path / "x.png", color_by="height"),
        lambda: plotting.animate(run.output, tmp_path / "x.gif", color_by="q"),
        lambda: plotting.render(run.output, tmp_path / "x.png", color_by="q"),
    ):
        with pytest.raises(ValueError, match=r"unknown color_by .*'h', 'thickness', 'flux'"):
            call()
    with pytest.raises(ValueError, match="unknown profile field 'height'"):
        plotting.plot_profile(run, (0, 0), (1, 0), fields=("height",))
    assert not (tmp_path / "x.png").exists()


def test_missing_files_are_named(tmp_path):
    missing = tmp_path / "nope.pvd"
    for call in (
        lambda: plotting.plot_surface(missing, tmp_path / "x.png"),
        lambda: plotting.plot_profile(missing, (0, 0), (1, 0)),
        lambda: plotting.plot_history(missing),
        lambda: plotting.animate(missing, tmp_path / "x.gif"),
        lambda: plotting.render(missing, tmp_path / "x.png"),
    ):
        with pytest.raises(FileNotFoundError, match="nope.pvd"):
            call()


def test_bad_arguments(run, tmp_path):
    steps = read_pvd(run.output)
    with pytest.raises(ValueError, match="out of range"):
        plotting.plot_surface(run.output, time_index=10)
    with pytest.raises(ValueError, match="needs a .pvd"):
        plotting.animate(steps[0][1], tmp_path / "x.gif")
    with pytest.raises(ValueError, match="nothing to do"):
        plotting.render(run.output)
    with pytest.raises(ValueError, match="coincide"):
        plotting.plot_profile(run, (0, 0), (0, 0))
    with pytest.raises(ValueError, match="cannot plot"):
        plotting.plot_surface(42)


def test_missing_extra_names_it(run, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyvista", None)
    with pytest.raises(ImportError, match=r"pip install 'femsand\[plot\]'"):
        plotting.plot_surface(run)


def test_history_of_a_series_reads_its_csv(run):
    # the PVD alone has only the surfaces; the history CSV next to it has the flows
    fig = plotting.plot_history(run.output)
    lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    assert "inflow (cumulative)" in lines and "outflow (cumulative)" in lines
    np.testing.assert_allclose(lines["inflow (cumulative)"].get_ydata(), run.inflow)
