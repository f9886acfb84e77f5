"""Animations: every step of a PVD series rendered off screen into a GIF (or MP4)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from femsand.errors import InputError
from femsand.viz.snapshots import _as_path, _is_result, load_series
from femsand.viz.style import _import, _pyvista
from femsand.viz.surface import (
    _check_color_by,
    _check_window,
    _default_azimuth,
    _default_title,
    _fit_points,
    _info_line,
    _robust_clim,
    _Scene,
    _time_text,
    _warp_factor,
)

__all__ = ["animate"]


def animate(
    pvd,
    gif_path,
    *,
    color_by: str = "h",
    fps: float = 8,
    warp: float | str = 1.0,
    window_size=(960, 720),
    camera=None,
    title: str | None = None,
    show_edges: bool = False,
    every: int = 1,
):
    """Render every step of a PVD series into a GIF (or MP4).

    The camera and the colour range are fixed over the whole series, so the pile is
    seen growing; the title gives the time of each frame.

    Parameters
    ----------
    pvd : str, path or result object
        A ``.pvd`` collection (or its series folder), or a result whose ``.output`` is one.
    gif_path : str or path
        Output file; ``.gif`` is written with imageio (Pillow), ``.mp4`` needs
        ``imageio-ffmpeg``.
    color_by : {"h", "thickness", "flux", "m", "slope"}
        Field shown in colour (see :func:`plot_surface`).
    fps : float
        Frames per second.
    warp : float or "auto"
        Vertical scale (``"auto"`` is computed over the whole series).
    window_size : (int, int)
        Frame size in pixels.
    camera, show_edges
        As in :func:`plot_surface`.
    title : str, optional
        Title prefix of every frame (the time is appended).
    every : int
        Render every ``every``-th step only (the last one always), for long series
        such as the adaptive steps of the BCRE model.  Default: every step.

    Returns
    -------
    pathlib.Path
        ``gif_path``.

    Raises
    ------
    InputError, FileNotFoundError, ImportError
        As :func:`plot_surface`; also for a source that is not a series.

    Examples
    --------
    A run of two steps written to a temporary folder gives a GIF of three frames
    (``t = 0`` and the two steps):

    >>> import tempfile
    >>> from pathlib import Path
    >>> import imageio.v3 as iio
    >>> import femsand as fs
    >>> model = fs.VariationalModel(fs.Domain.disk(1.0, h=0.25), k=1.0,
    ...                             source=fs.PointSource((0, 0), 1.0))
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     res = model.run(0.2, 0.1, output=Path(tmp) / "cone")
    ...     gif = fs.animate(res, Path(tmp) / "cone.gif", window_size=(160, 120))
    ...     print(gif.name, iio.imread(gif, index=None).shape)
    cone.gif (3, 120, 160, 3)
    """
    _check_color_by(color_by)
    window_size = _check_window(window_size)
    if not (np.isfinite(float(fps)) and float(fps) > 0):
        raise InputError(f"fps must be positive, got {fps!r}")
    gif_path = Path(gif_path)
    if gif_path.suffix.lower() not in (".gif", ".mp4"):
        raise InputError(f"animation file must end in .gif or .mp4, got {gif_path}")
    if _as_path(pvd) is None and not (_is_result(pvd) and getattr(pvd, "output", None)):
        raise InputError("animate needs a .pvd series (or a result run with output=...)")
    if _is_result(pvd):
        pvd = pvd.output
    path = _as_path(pvd)
    assert path is not None  # a path, or a result's output path, as checked above
    if path.suffix.lower() != ".pvd":
        raise InputError(f"animate needs a .pvd series, got {path}")
    iio = _import("imageio.v3", "animate")
    if gif_path.suffix.lower() == ".mp4":
        _import("imageio_ffmpeg", "writing MP4 (pip install imageio-ffmpeg)")
    if not (isinstance(every, (int, np.integer)) and every >= 1):
        raise InputError(f"every must be a positive integer, got {every!r}")
    series = load_series(path)
    keep = sorted(set(range(0, len(series), int(every))) | {len(series) - 1})
    snaps = [series[i][1]() for i in keep]
    fields = [s.field(color_by) for s in snaps]
    warp = _warp_factor(warp, snaps)
    pv = _pyvista("animate")
    where = fields[-1][1]
    clim, cmax = _robust_clim(color_by, [v for v, _ in fields])
    fit = _fit_points(snaps, warp)
    scene = _Scene(
        pv,
        color_by,
        warp,
        window_size,
        show_edges,
        clim,
        fit,
        camera,
        where,
        cmax=cmax,
        wall_top=float(fit[:, 2].max()),
        azimuth=_default_azimuth(snaps[-1]),
    )
    frames = []
    try:
        for snap in snaps:
            if title is None:
                head = _default_title(color_by, snap, where)
            else:
                head = f"{title}   ({_time_text(snap)})" if snap.time is not None else title
            scene.draw(snap, head, _info_line(snap, warp))
            frames.append(scene.image())
    finally:
        scene.close()
    gif_path.parent.mkdir(parents=True, exist_ok=True)
    if gif_path.suffix.lower() == ".gif":
        iio.imwrite(
            gif_path, _gif_palette(frames), plugin="pillow", duration=1000.0 / float(fps), loop=0
        )
    else:
        iio.imwrite(gif_path, np.stack(frames), plugin="FFMPEG", fps=float(fps))
    return gif_path


def _gif_palette(frames: list[np.ndarray]) -> np.ndarray:
    """Frames reduced to one shared 255-colour palette, with Floyd-Steinberg dithering.

    GIF frames hold 256 colours; without this, each frame gets its own palette and
    smooth colour maps show bands that flicker from frame to frame.
    """
    try:
        from PIL import Image
    except ImportError:  # imageio without Pillow cannot write GIFs anyway
        return np.stack(frames)
    step = max(1, len(frames) // 6)
    sample = Image.fromarray(np.vstack(frames[::step] + [frames[-1]]))
    palette = sample.quantize(colors=255, method=Image.Quantize.MEDIANCUT)
    out = [
        np.asarray(
            Image.fromarray(f)
            .quantize(palette=palette, dither=Image.Dither.FLOYDSTEINBERG)
            .convert("RGB")
        )
        for f in frames
    ]
    return np.stack(out)
