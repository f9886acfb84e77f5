"""3D pictures with pyvista (off screen): the warped surface coloured by a field, and
GIF / MP4 animations of a series."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from femsand.errors import InputError
from femsand.viz.snapshots import Snapshot, load_snapshot
from femsand.viz.style import _STYLE, COLOR_BY, _pyvista

__all__ = ["plot_surface"]


# ---------------------------------------------------------------------- 3D rendering
def _check_color_by(color_by: str) -> None:
    if color_by not in COLOR_BY:
        raise InputError(
            f"unknown color_by {color_by!r}; choose one of " + ", ".join(repr(c) for c in COLOR_BY)
        )


def _check_window(window_size) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in window_size)
    except (TypeError, ValueError):
        raise InputError(f"window_size must be (width, height), got {window_size!r}") from None
    if w < 16 or h < 16:
        raise InputError(f"window_size must be at least 16 x 16 pixels, got {window_size!r}")
    return w, h


def _warp_factor(warp, snaps: Sequence[Snapshot]) -> float:
    """``warp`` as a number; ``"auto"`` makes the relief 40 % of the domain size."""
    if isinstance(warp, str):
        if warp != "auto":
            raise InputError(f"warp must be a positive number or 'auto', got {warp!r}")
        relief = max(float(np.ptp(s.h)) for s in snaps)
        size = max(float(np.ptp(snaps[0].points, axis=0).max()), 1e-300)
        return 0.4 * size / relief if relief > 0 else 1.0
    w = float(warp)
    if not (np.isfinite(w) and w > 0):
        raise InputError(f"warp must be a positive number, got {warp!r}")
    return w


def _clim(values: Sequence[np.ndarray]) -> tuple[float, float]:
    lo = min(float(np.nanmin(v)) for v in values)
    hi = max(float(np.nanmax(v)) for v in values)
    if not hi - lo > 1e-12 * max(1.0, abs(hi)):
        hi = lo + (abs(lo) if lo else 1.0)
    if abs(lo) < 1e-9 * (hi - lo):  # round-off below a zero floor: start the bar at 0
        lo = 0.0
    return lo, hi


def _boundary_edges(t: np.ndarray) -> np.ndarray:
    e = np.sort(np.concatenate((t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]])), axis=1)
    u, count = np.unique(e, axis=0, return_counts=True)
    return u[count == 1]


def _lines(pv, pts: np.ndarray, edges: np.ndarray):
    cells = np.hstack((np.full((len(edges), 1), 2), edges)).ravel()
    return pv.PolyData(pts, lines=cells)


def _time_text(snap: Snapshot) -> str:
    return "" if snap.time is None else f"t = {snap.time:.4g}"


def _default_title(color_by: str, snap: Snapshot, where: str = "point") -> str:
    tt = _time_text(snap)
    return f"sand pile: {_label(color_by, where)}" + (f",   {tt}" if tt else "")


def _label(name: str, where: str = "point", tex: bool = False) -> str:
    """Scalar-bar title (``tex=False``) or matplotlib label of a field."""
    if name == "m" and where == "cell":  # the variational model's m = |q| / k
        return "$m = |q| / k$" if tex else "m = flux / k"
    if name == "m":  # nodal: the BCRE model's rolling layer
        return "rolling layer $m$" if tex else "rolling layer m"
    return _STYLE[name][1 if tex else 0]


def _robust_clim(
    name: str, values: Sequence[np.ndarray]
) -> tuple[tuple[float, float], float | None]:
    """Colour range of a field over one or several states, and the true maximum when
    the range is cut.

    Flux-like fields of point sources are singular at the source: their range is cut at
    the 99th percentile when the maximum is more than twice that, so that the flow on
    the slopes stays visible (values above are drawn in the top colour).
    """
    lo, hi = _clim(values)
    if name in ("flux", "m"):
        allv = np.concatenate([np.ravel(v) for v in values])
        p99 = float(np.nanpercentile(allv, 99))
        if p99 > lo and hi > 2.0 * p99:
            return (lo, p99), hi
    return (lo, hi), None


def _view_direction(az: float, el: float) -> np.ndarray:
    a, e = np.radians(az), np.radians(el)
    return np.array([np.cos(e) * np.sin(a), -np.cos(e) * np.cos(a), np.sin(e)])


class _Scene:
    """An off-screen pyvista plotter showing one pile surface at a time.

    The camera is set once, from ``fit_points`` (points that must be in view), so a
    series of states rendered with one scene shares the camera.
    """

    #: fraction of the window the pile may use: x from, x to, y from, y to
    #: (the scalar bar is on the right, the title at the top, a note at the bottom)
    BOX = (0.02, 0.83, 0.07, 0.88)

    def __init__(
        self,
        pv,
        color_by: str,
        warp: float,
        window_size,
        show_edges: bool,
        clim: tuple[float, float],
        fit_points: np.ndarray,
        camera,
        where: str,
        cmax: float | None = None,
        wall_top: float | None = None,
        azimuth: float = -35.0,
    ):
        self.pv, self.color_by, self.warp = pv, color_by, warp
        self.show_edges, self.clim, self.where, self.cmax = show_edges, clim, where, cmax
        self.wall_top = wall_top
        self.size = window_size
        w, h = window_size
        self.plotter = pv.Plotter(off_screen=True, window_size=(w, h))
        self.plotter.set_background("white")
        self.font = max(8, int(round(h / 56)))
        self.azimuth = azimuth
        self._set_camera(camera, np.asarray(fit_points, float))

    # ------------------------------------------------------------------ camera
    def _set_camera(self, camera, pts: np.ndarray) -> None:
        pl = self.plotter
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        c, size = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo)) or 1.0
        up = (0.0, 0.0, 1.0)
        if camera is None or (isinstance(camera, str) and camera == "oblique"):
            d = _view_direction(self.azimuth, 32.0)
        elif isinstance(camera, str) and camera == "top":
            d, up = np.array([0.0, 0.0, 1.0]), (0.0, 1.0, 0.0)
            pl.enable_parallel_projection()  # a map: no perspective
        elif isinstance(camera, str):
            raise InputError(
                f"unknown camera {camera!r}; use None or 'oblique', 'top', "
                "(azimuth, elevation) in degrees, or a pyvista camera position"
            )
        elif np.ndim(camera) == 1 and len(camera) == 2:
            d = _view_direction(*(float(v) for v in camera))
        else:
            try:
                pl.camera_position = camera
            except Exception as exc:  # noqa: BLE001
                raise InputError(
                    f"camera {camera!r} is not a pyvista camera position "
                    "[position, focal_point, view_up]"
                ) from exc
            return
        pl.camera_position = [tuple(c + 3.0 * size * d), tuple(c), up]
        pl.reset_camera(bounds=(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]))
        self._fit(pts)

    def _fit(self, pts: np.ndarray, rounds: int = 4) -> None:
        """Pan and zoom so that ``pts`` fill :attr:`BOX` of the window."""
        ren, cam = self.plotter.renderer, self.plotter.camera
        W, H = self.size
        x0, x1, y0, y1 = self.BOX
        target = np.array([0.5 * (x0 + x1) * W, 0.5 * (y0 + y1) * H])
        if len(pts) > 4000:
            pts = pts[np.linspace(0, len(pts) - 1, 4000).astype(int)]

        def display(p):
            ren.SetWorldPoint(*p, 1.0)
            ren.WorldToDisplay()
            return np.array(ren.GetDisplayPoint())

        def world(x, y, z):
            ren.SetDisplayPoint(x, y, z)
            ren.DisplayToWorld()
            w = np.array(ren.GetWorldPoint())
            return w[:3] / w[3]

        for _ in range(rounds):
            ren.ResetCameraClippingRange()
            dp = np.array([display(p) for p in pts])[:, :2]
            lo, hi = dp.min(axis=0), dp.max(axis=0)
            fz = display(cam.focal_point)[2]
            mid = 0.5 * (lo + hi)
            shift = world(target[0], target[1], fz) - world(mid[0], mid[1], fz)
            cam.position = tuple(np.array(cam.position) - shift)
            cam.focal_point = tuple(np.array(cam.focal_point) - shift)
            ext = np.maximum(hi - lo, 1.0)
            zoom = min((x1 - x0) * W / ext[0], (y1 - y0) * H / ext[1])
            cam.zoom(float(np.clip(zoom, 0.2, 5.0)))
        ren.ResetCameraClippingRange()

    # ------------------------------------------------------------------ drawing
    def draw(self, snap: Snapshot, title: str | None, info: str | None = None) -> None:
        pv, pl = self.pv, self.plotter
        values, where = snap.field(self.color_by)
        label, cmap = _label(self.color_by, where), _STYLE[self.color_by][2]
        pts = np.column_stack((snap.points, snap.h * self.warp))
        faces = np.hstack((np.full((len(snap.triangles), 1), 3), snap.triangles)).ravel()
        surf = pv.PolyData(pts, faces)
        (surf.cell_data if where == "cell" else surf.point_data)[label] = values
        bar = dict(
            title=label + "\n",
            vertical=True,
            n_labels=5,
            fmt="%.3g",
            color="black",
            position_x=0.86,
            position_y=0.2,
            width=0.035,
            height=0.6,
            title_font_size=int(self.font * 1.05),
            label_font_size=self.font,
            bold=False,
            font_family="arial",
        )
        pl.add_mesh(
            surf,
            scalars=label,
            cmap=cmap,
            clim=self.clim,
            name="pile",
            render=False,
            preference=where,
            smooth_shading=True,
            show_edges=self.show_edges,
            edge_color="#404040",
            line_width=0.5,
            ambient=0.2,
            diffuse=0.8,
            specular=0.0,
            scalar_bar_args=bar,
        )
        self._draw_boundary(snap)
        if title:
            # VTK text is about 1.05 font sizes per character wide: shrink long titles
            size = min(self.font * 1.1, 0.92 * self.size[0] / (1.05 * max(len(title), 1)))
            pl.add_text(
                title,
                position="upper_edge",
                font_size=max(6, int(size)),
                color="black",
                name="title",
                render=False,
            )
        if self.cmax is not None:
            info = (info + "\n" if info else "") + (
                f"colour range cut at the 99th percentile (max {self.cmax:.3g})"
            )
        if info:
            pl.add_text(
                info,
                position="lower_left",
                font_size=int(self.font * 0.75),
                color="#606060",
                name="info",
                render=False,
            )

    def _draw_boundary(self, snap: Snapshot) -> None:
        """Outline of the domain at the support; walls as translucent grey panels."""
        pv, pl = self.pv, self.plotter
        edges = _boundary_edges(snap.triangles)
        if not len(edges):
            return
        base = snap.point_data.get("support")
        base = np.zeros(len(snap.points)) if base is None else np.asarray(base, float)
        extent = float(np.ptp(snap.points, axis=0).max()) or 1.0
        pts = np.column_stack((snap.points, base * self.warp + 2e-3 * extent))
        wall = np.zeros(len(edges), bool)
        tags = snap.point_data.get("boundary")
        if tags is not None:
            wall = (np.asarray(tags).astype(int)[edges] == 2).any(axis=1)
        pl.add_mesh(
            _lines(pv, pts, edges[~wall]) if (~wall).any() else pv.PolyData(),
            color="#202020",
            line_width=2,
            name="outline",
            render=False,
        )
        if not wall.any():
            pl.remove_actor(["walls", "walltop"], render=False)
            return
        top = self.wall_top if self.wall_top is not None else float(np.max(snap.h)) * self.warp
        top = max(top, float(pts[:, 2].max()) + 0.08 * extent)
        we = edges[wall]
        n = len(pts)
        up = pts.copy()
        up[:, 2] = top
        quads = np.column_stack(
            (np.full(len(we), 4), we[:, 0], we[:, 1], we[:, 1] + n, we[:, 0] + n)
        ).ravel()
        pl.add_mesh(
            pv.PolyData(np.vstack((pts, up)), quads),
            color="#8d99a6",
            opacity=0.28,
            name="walls",
            lighting=False,
            render=False,
        )
        pl.add_mesh(
            _lines(pv, np.vstack((pts, up)), np.vstack((we, we + n))),
            color="#5d6875",
            line_width=1.5,
            name="walltop",
            render=False,
        )

    def image(self, png=None) -> np.ndarray:
        kw = {"filename": str(png)} if png is not None else {}
        self.plotter.render()  # actors are added with render=False
        return self.plotter.screenshot(return_img=True, **kw)

    def close(self) -> None:
        self.plotter.close()


def _fit_points(snaps: Sequence[Snapshot], warp: float) -> np.ndarray:
    """Points that must be in view: the surfaces, the support outline, wall tops."""
    out = []
    for s in snaps:
        out.append(np.column_stack((s.points, s.h * warp)))
        if "support" in s.point_data:
            out.append(np.column_stack((s.points, np.asarray(s.point_data["support"]) * warp)))
    pts = np.vstack(out)
    tags = snaps[-1].point_data.get("boundary")
    if tags is not None and (np.asarray(tags) == 2).any():
        extent = float(np.ptp(snaps[-1].points, axis=0).max()) or 1.0
        top = max(float(pts[:, 2].max()), float(pts[:, 2].min()) + 0.08 * extent)
        w = np.asarray(tags) == 2
        pts = np.vstack((pts, np.column_stack((snaps[-1].points[w], np.full(w.sum(), top)))))
    return pts


def _default_azimuth(snap: Snapshot) -> float:
    """Azimuth (degrees) of the default view: 35 degrees off the open side of a domain
    with walls (so walls stand behind the pile), -35 degrees for open or closed domains."""
    tags = snap.point_data.get("boundary")
    if tags is None:
        return -35.0
    tags = np.asarray(tags).astype(int)
    if not ((tags == 1).any() and (tags == 2).any()):
        return -35.0
    edges = _boundary_edges(snap.triangles)
    mid = snap.points[edges].mean(axis=1)
    ln = np.linalg.norm(snap.points[edges[:, 0]] - snap.points[edges[:, 1]], axis=1)
    wall = (tags[edges] == 2).any(axis=1)
    center = (mid * ln[:, None]).sum(axis=0) / ln.sum()
    v = (mid[~wall] * ln[~wall, None]).sum(axis=0) / ln[~wall].sum() - center
    if np.hypot(*v) < 1e-9 * (np.ptp(snap.points, axis=0).max() or 1.0):
        return -35.0
    # the camera sits at (sin a, -cos a) from the centre: put it on the side of v
    return float(np.degrees(np.arctan2(v[0], -v[1]))) - 35.0


def _info_line(snap: Snapshot, warp: float) -> str:
    s = f"{len(snap.triangles)} triangles, {len(snap.points)} nodes"
    return s + ("" if warp == 1 else f"; vertical scale x {warp:.3g}")


def plot_surface(
    source,
    png=None,
    *,
    color_by: str = "h",
    warp: float | str = 1.0,
    time_index: int = -1,
    window_size=(1200, 900),
    show_edges: bool = False,
    camera=None,
    title: str | None = None,
    clim=None,
):
    """Render the pile as a warped 3D surface ``z = warp * h`` coloured by a field.

    Rendered off screen with pyvista: an oblique view, a scalar bar titled with the
    field, the time in the title, the domain outline at the support and walls drawn as
    translucent panels.

    Parameters
    ----------
    source : result object, str or path
        A result (``.domain.mesh`` and ``.h``; ``.h0``, ``.flux``, ``.m`` if present), a
        ``.pvd`` collection or a ``.vtu`` step.
    png : str or path, optional
        Where to write the picture.  Without it the image is returned as an array.
    color_by : {"h", "thickness", "flux", "m", "slope"}
        Field shown in colour.  ``flux`` is ``|q|``; ``flux``, ``m`` (when stored per
        triangle) and ``slope`` are drawn as cell data, the others as point data.
    warp : float or "auto"
        Vertical scale of the surface (``"auto"``: relief 40 % of the domain size).
    time_index : int
        Step of a series (``-1``: the last).
    window_size : (int, int)
        Picture size in pixels.
    show_edges : bool
        Draw the mesh edges.
    camera : None, "oblique", "top", (azimuth, elevation) or camera position, optional
        Default: an oblique view from 32 deg above the support, 35 deg round from the
        front (from the open side of a domain with walls, so that the walls stand
        behind the pile), zoomed to fit the pile.  A pair of angles in degrees,
        ``"top"`` (a map, parallel projection), or a pyvista
        ``[position, focal_point, view_up]``.
    title : str, optional
        Title (default: the field and the time).  ``""`` for none.
    clim : (float, float), optional
        Colour range.  Default: the range of the field, except that flux and ``m``
        (singular at point sources) are cut at their 99th percentile when their
        maximum is more than twice that; the picture then says so.

    Returns
    -------
    pathlib.Path or ndarray
        The PNG path if ``png`` is given, else the image (height, width, 3) of uint8.

    Raises
    ------
    InputError
        (a ``ValueError``) for an unknown ``color_by``, a field the source lacks or bad
        arguments.
    FileNotFoundError
        If ``source`` is a path that does not exist.
    ImportError
        If pyvista is not installed.

    Examples
    --------
    A small picture of a cone, as an array and as a PNG file:

    >>> import tempfile
    >>> from pathlib import Path
    >>> import femsand as fs
    >>> res = fs.VariationalModel(fs.Domain.disk(1.0, h=0.25), k=1.0,
    ...                           source=fs.PointSource((0, 0), 1.0)).run(0.2, 0.1)
    >>> image = fs.plot_surface(res, color_by="flux", window_size=(160, 120))
    >>> image.shape, image.dtype.name, bool(image.std() > 0)
    ((120, 160, 3), 'uint8', True)
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     png = fs.plot_surface(res, Path(tmp) / "cone.png", window_size=(160, 120))
    ...     print(png.name, png.stat().st_size > 0)
    cone.png True
    >>> fs.plot_surface(res, color_by="colour")
    Traceback (most recent call last):
    ...
    femsand.errors.InputError: unknown color_by 'colour'; choose one of 'h', ...
    """
    _check_color_by(color_by)
    window_size = _check_window(window_size)
    snap = load_snapshot(source, time_index)
    values, where = snap.field(color_by)
    warp = _warp_factor(warp, [snap])
    pv = _pyvista("plot_surface")
    cmax = None
    if clim is None:
        clim, cmax = _robust_clim(color_by, [values])
    else:
        clim = (float(clim[0]), float(clim[1]))
    scene = _Scene(
        pv,
        color_by,
        warp,
        window_size,
        show_edges,
        clim,
        _fit_points([snap], warp),
        camera,
        where,
        cmax=cmax,
        azimuth=_default_azimuth(snap),
    )
    try:
        scene.draw(
            snap,
            _default_title(color_by, snap, where) if title is None else title,
            _info_line(snap, warp),
        )
        if png is not None:
            png = Path(png)
            png.parent.mkdir(parents=True, exist_ok=True)
            scene.image(png)
            return png
        return scene.image()
    finally:
        scene.close()
