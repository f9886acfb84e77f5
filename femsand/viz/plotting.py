r"""Pictures of sand-pile surfaces: 3D renderings, profiles, histories and animations.

Every function takes a *source*, which may be

* a result object: anything with ``.domain.mesh`` (an ``skfem.MeshTri``, or ``.mesh``
  directly) and nodal heights ``.h``; ``.h0`` (support), ``.flux`` and ``.m`` (per
  triangle or per node), ``.times``, ``.volume``, ``.inflow``, ``.outflow`` and
  ``.output`` (path of the PVD series written by the run) are used when present.  A
  :class:`femsand.VariationalResult` and :class:`femsand.models.bcre.BCREResult` qualify;
* the path of a ``.pvd`` collection written by ``run(..., output=...)`` (or of the
  series folder next to it), whose steps are picked by ``time_index`` or ``times``;
* the path of one ``.vtu`` step (its time is looked up in the PVD next to its folder).

3D pictures are rendered off screen with pyvista (VTK); profiles and histories are drawn
with matplotlib; animations are written with imageio.  These are the optional extra
``pip install 'femsand[plot]'`` and are imported only when a function needs them.

Functions
---------
plot_surface
    Oblique 3D view of the warped surface ``z = warp * h`` coloured by a field.
plot_profile
    Fields along a segment, by linear interpolation on the P1 mesh.
plot_history
    Volume, inflow and outflow against time.
animate
    Every step of a PVD series rendered into a GIF (or MP4).
render
    What ``femsand render RUN.pvd --png out.png [--gif out.gif]`` calls.

Examples
--------
>>> import femsand as fs
>>> from femsand.viz import plotting
>>> model = fs.VariationalModel(fs.Domain.disk(1.0, h=0.1),
...                             source=fs.PointSource((0, 0), 1.0))
>>> res = model.run(0.3, 0.1, output="out/cone")                  # doctest: +SKIP
>>> plotting.plot_surface(res, "out/cone.png", color_by="flux")   # doctest: +SKIP
>>> plotting.plot_history(res, "out/history.png")                 # doctest: +SKIP
>>> plotting.plot_profile("out/cone.pvd", (-1, 0), (1, 0), "out/profile.png",
...                       times="all", exact=fs.analytic.cone)      # doctest: +SKIP
>>> plotting.animate("out/cone.pvd", "out/cone.gif")              # doctest: +SKIP
"""

from __future__ import annotations

import inspect
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from femsand.errors import InputError

__all__ = ["COLOR_BY", "PROFILE_FIELDS", "plot_surface", "plot_profile", "plot_history",
           "animate", "render", "load_snapshot", "load_series", "Snapshot"]

#: Fields a 3D picture can be coloured by.
COLOR_BY = ("h", "thickness", "flux", "m", "slope")

#: Fields a profile can show.
PROFILE_FIELDS = ("h", "support", "thickness", "flux", "m", "slope")

#: Scalar-bar title (VTK text: no "|", which VTK takes for a column separator), axis
#: label (matplotlib) and colour map of every field.  Magnitudes that vanish on most of
#: the pile (flux, m, slope) get colour maps that are light at zero, so that shading
#: stays visible.
_STYLE = {
    "h": ("height h", "height $h$", "viridis"),
    "thickness": ("thickness h - h0", "thickness $h - h_0$", "cividis"),
    "support": ("support h0", "support $h_0$", "gray"),
    "flux": ("flux magnitude", "flux $|q|$", "YlOrRd"),
    "m": ("m", "$m$", "PuRd"),
    "slope": ("slope", "slope $|\\nabla h|$", "YlGnBu"),
}

_EXTRA = "pip install 'femsand[plot]'"


# ---------------------------------------------------------------------- optional imports
def _import(module: str, what: str):
    """Import an optional plotting dependency or raise an ImportError naming the extra."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        name = module.split(".")[0]
        raise ImportError(f"{what} needs the optional package {name!r}, which is not "
                          f"installed: {_EXTRA} (or pip install {name})") from exc


def _pyvista(what: str):
    """pyvista, set up for off-screen rendering."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                 or os.environ.get("WAYLAND_DISPLAY")):
        # headless: VTK >= 9.4 wheels fall back from X to EGL by themselves, after a
        # "bad X server connection" warning; ask for EGL directly (never overrides a choice)
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    pv = _import("pyvista", what)
    pv.OFF_SCREEN = True
    return pv


def _new_figure(png, figsize, nrows=1, **kw):
    """A matplotlib figure: a bare Figure (no pyplot state) when saving to a file,
    a pyplot figure when the caller wants to show it."""
    _import("matplotlib", "plotting")
    if png is not None:
        from matplotlib.figure import Figure
        fig = Figure(figsize=figsize, layout="constrained")
        axes = fig.subplots(nrows, 1, squeeze=False, **kw)[:, 0]
    else:
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(nrows, 1, figsize=figsize, squeeze=False,
                                 layout="constrained", **kw)
        axes = axes[:, 0]
    return fig, axes


def _save_figure(fig, png) -> Path:
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=150)
    return png


# ---------------------------------------------------------------------- data access
@dataclass
class Snapshot:
    """One state of a pile on a triangle mesh, whatever it was read from.

    Attributes
    ----------
    points : ndarray (N, 2)
        Node coordinates.
    triangles : ndarray (T, 3)
        Node indices of every triangle.
    point_data, cell_data : dict of str -> ndarray
        Nodal (N, ...) and per-triangle (T, ...) arrays (``h``, ``support``, ``flux``...).
    time : float or None
        Time of the state, if known.
    name : str
        Where it came from (for messages and titles).
    """

    points: np.ndarray
    triangles: np.ndarray
    point_data: dict = field(default_factory=dict)
    cell_data: dict = field(default_factory=dict)
    time: float | None = None
    name: str = "result"

    @property
    def h(self) -> np.ndarray:
        """Nodal heights."""
        return self.field("h")[0]

    def field(self, name: str) -> tuple[np.ndarray, str]:
        """Values of a field and where they live.

        Parameters
        ----------
        name : {"h", "support", "thickness", "flux", "m", "slope"}
            ``flux`` is the magnitude ``|q|``; ``thickness`` and ``slope`` are computed
            from ``h`` (and ``support``) when they were not stored.

        Returns
        -------
        values : ndarray (N,) or (T,)
        location : {"point", "cell"}

        Raises
        ------
        InputError
            If the source holds no such field.
        """
        found = self._lookup(name)
        if found is not None:
            return found
        known = ", ".join(repr(f) for f in PROFILE_FIELDS)
        if name not in PROFILE_FIELDS:
            raise InputError(f"unknown field {name!r}; choose one of {known}")
        have = ", ".join(repr(f) for f in self.available()) or "none"
        raise InputError(f"field {name!r} is not available in {self.name} (available: {have})")

    def available(self) -> list[str]:
        """Names of the fields :meth:`field` can return."""
        return [f for f in PROFILE_FIELDS if self._lookup(f) is not None]

    def _has(self, name: str) -> bool:
        return self._lookup(name) is not None

    def _lookup(self, name: str) -> tuple[np.ndarray, str] | None:
        pd, cd = self.point_data, self.cell_data
        if name in ("h", "support") and name in pd:
            return np.asarray(pd[name], dtype=float), "point"
        if name == "thickness":
            if "thickness" in pd:
                return np.asarray(pd["thickness"], dtype=float), "point"
            if "h" in pd and "support" in pd:
                return np.asarray(pd["h"], float) - np.asarray(pd["support"], float), "point"
        if name in ("flux", "m"):
            for data, where in ((cd, "cell"), (pd, "point")):
                if data.get(name) is not None:
                    v = np.asarray(data[name], dtype=float)
                    if v.ndim == 2:
                        v = np.linalg.norm(v, axis=1)
                    elif name == "flux":
                        v = np.abs(v)
                    return v, where
        if name == "slope":
            if "slope" in cd:
                return np.asarray(cd["slope"], dtype=float), "cell"
            if "h" in pd:
                return _p1_slope(self.points, self.triangles, np.asarray(pd["h"], float)), "cell"
        return None


def _p1_slope(p: np.ndarray, t: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``|grad h|`` of the P1 interpolant on every triangle."""
    a, b, c = (p[t[:, i]] for i in range(3))
    d1, d2 = b - a, c - a
    det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    e1, e2 = h[t[:, 1]] - h[t[:, 0]], h[t[:, 2]] - h[t[:, 0]]
    gx = (e1 * d2[:, 1] - e2 * d1[:, 1]) / det
    gy = (e2 * d1[:, 0] - e1 * d2[:, 0]) / det
    return np.hypot(gx, gy)


def _p1_integral(p: np.ndarray, t: np.ndarray, f: np.ndarray) -> float:
    """Integral of the P1 interpolant of nodal values ``f``."""
    a, b, c = (p[t[:, i]] for i in range(3))
    area = 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                        - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    return float((area * f[t].mean(axis=1)).sum())


def _is_result(obj) -> bool:
    return hasattr(obj, "h") and (hasattr(obj, "domain") or hasattr(obj, "mesh"))


def _mesh_of(obj):
    dom = getattr(obj, "domain", None)
    mesh = getattr(dom, "mesh", None) if dom is not None else None
    if mesh is None:
        mesh = getattr(obj, "mesh", None)
    if mesh is None:
        raise InputError(f"{type(obj).__name__} has no mesh: expected .domain.mesh "
                         "(a femsand.Domain) or .mesh")
    return mesh


def _from_result(res) -> Snapshot:
    mesh = _mesh_of(res)
    p, t = np.asarray(mesh.p, float).T, np.asarray(mesh.t).T
    n, nt = len(p), len(t)
    h = np.asarray(res.h, dtype=float)
    if h.shape != (n,):
        raise InputError(f"result.h has shape {h.shape}, expected ({n},) nodal heights")
    pd: dict[str, Any] = {"h": h}
    h0 = getattr(res, "h0", None)
    if h0 is not None:
        pd["support"] = np.broadcast_to(np.asarray(h0, dtype=float), (n,))
    elif getattr(res, "thickness", None) is not None:
        pd["thickness"] = np.asarray(res.thickness, dtype=float)
    cd: dict[str, Any] = {}
    for name in ("flux", "m"):
        v = getattr(res, name, None)
        if v is None:
            continue
        v = np.asarray(v, dtype=float)
        if len(v) == nt and nt != n:
            cd[name] = v
        elif len(v) == n:
            pd[name] = v
        else:
            cd[name] = v
    dom = getattr(res, "domain", None)
    tags = getattr(dom, "boundary_tags", None)
    if callable(tags):
        pd["boundary"] = np.asarray(tags())
    times = getattr(res, "times", None)
    if times is not None and len(times):
        time = float(np.asarray(times)[-1])
    else:
        time = getattr(res, "t", None)
    return Snapshot(p, t, pd, cd, None if time is None else float(time),
                    name=type(res).__name__)


def _read_vtu(path: Path, time: float | None = None) -> Snapshot:
    import meshio

    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    mesh = meshio.read(path)
    blocks = [i for i, c in enumerate(mesh.cells) if c.type == "triangle"]
    if not blocks:
        raise InputError(f"{path} holds no triangles")
    i = blocks[0]
    t = np.asarray(mesh.cells[i].data)
    cd = {k: np.asarray(v[i]) for k, v in mesh.cell_data.items()}
    pd = {k: np.asarray(v) for k, v in mesh.point_data.items()}
    if "h" not in pd:
        raise InputError(f"{path} has no point data 'h' (it has {sorted(pd) or 'none'})")
    return Snapshot(np.asarray(mesh.points[:, :2], float), t, pd, cd, time, name=path.name)


def _series_entries(path: Path) -> list[tuple[float, Path]]:
    from femsand.io.vtk import read_pvd

    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    try:
        entries = read_pvd(path)
    except Exception as exc:  # noqa: BLE001 -- any parse error: not a PVD
        raise InputError(f"{path} is not a readable PVD collection: {exc}") from exc
    if not entries:
        raise InputError(f"{path} lists no data sets")
    return entries


def _vtu_time(path: Path) -> float | None:
    """Time of a step ``PREFIX/step_NNNNN.vtu`` listed in ``PREFIX.pvd``, if any."""
    pvd = path.parent.with_suffix(".pvd")
    if not pvd.is_file():
        return None
    try:
        from femsand.io.vtk import read_pvd
        for t, f in read_pvd(pvd):
            if Path(f).resolve() == path.resolve():
                return t
    except Exception:  # noqa: BLE001 -- the time is a nicety
        return None
    return None


def _as_path(source) -> Path | None:
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        if not path.exists():
            raise FileNotFoundError(f"no such file: {path}")
        if path.is_dir():
            pvd = path.with_suffix(".pvd")
            if not pvd.is_file():
                raise FileNotFoundError(f"{path} is a folder and there is no series "
                                        f"collection {pvd} next to it")
            path = pvd
        return path
    return None


def _pick(n: int, time_index: int) -> int:
    if not isinstance(time_index, (int, np.integer)) or isinstance(time_index, bool):
        raise InputError(f"time_index must be an integer, got {time_index!r}")
    if not -n <= time_index < n:
        raise InputError(f"time_index {time_index} out of range for a series of {n} steps")
    return int(time_index) % n


def load_series(source) -> list[tuple[float, Callable[[], Snapshot]]]:
    """The steps of a series, as ``(time, load)`` pairs (``load()`` reads the step).

    Parameters
    ----------
    source : str, path, or result object
        A ``.pvd`` collection, the series folder next to it, a ``.vtu`` file (a series
        of one step) or a result object (its final state, or the PVD of ``.output``
        when it exists).
    """
    path = _as_path(source)
    if path is None:
        if not _is_result(source):
            raise InputError(f"cannot plot a {type(source).__name__}: expected a result "
                             "object (.domain and .h), a .pvd or a .vtu path")
        out = getattr(source, "output", None)
        if out and Path(out).is_file():
            return load_series(out)
        snap = _from_result(source)
        return [(snap.time, lambda: snap)]
    if path.suffix.lower() == ".pvd":
        return [(t, (lambda f=f, t=t: _read_vtu(Path(f), t))) for t, f in _series_entries(path)]
    return [(_vtu_time(path), lambda: _read_vtu(path, _vtu_time(path)))]


def load_snapshot(source, time_index: int = -1) -> Snapshot:
    """Read one state from a result object, a ``.pvd`` (step ``time_index``) or a ``.vtu``.

    Parameters
    ----------
    source : result object, str or path
        See the module documentation.
    time_index : int
        Step of a series (Python indexing: ``-1`` is the last).  A result object holds
        only its final state; other steps are read from its PVD (``.output``).

    Returns
    -------
    Snapshot

    Raises
    ------
    FileNotFoundError
        If a path (or a VTU listed in the PVD) does not exist.
    InputError
        For an object that is no result, or ``time_index`` out of range.
    """
    if _is_result(source) and time_index in (-1, None):
        return _from_result(source)
    if _is_result(source):
        out = getattr(source, "output", None)
        if not (out and Path(out).is_file()):
            n = len(getattr(source, "times", [0]))
            if n and _pick(n, time_index) == n - 1:
                return _from_result(source)
            raise InputError(f"time_index={time_index}: a result object holds only its final "
                             "state; run with output=... to keep the others, or pass the .pvd")
        source = out
    series = load_series(source)
    return series[_pick(len(series), time_index)][1]()


# ---------------------------------------------------------------------- 3D rendering
def _check_color_by(color_by: str) -> None:
    if color_by not in COLOR_BY:
        raise InputError(f"unknown color_by {color_by!r}; choose one of "
                         + ", ".join(repr(c) for c in COLOR_BY))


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


def _robust_clim(name: str, values: Sequence[np.ndarray]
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

    def __init__(self, pv, color_by: str, warp: float, window_size, show_edges: bool,
                 clim: tuple[float, float], fit_points: np.ndarray, camera, where: str,
                 cmax: float | None = None, wall_top: float | None = None,
                 azimuth: float = -35.0):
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
            raise InputError(f"unknown camera {camera!r}; use None or 'oblique', 'top', "
                             "(azimuth, elevation) in degrees, or a pyvista camera position")
        elif np.ndim(camera) == 1 and len(camera) == 2:
            d = _view_direction(*(float(v) for v in camera))
        else:
            try:
                pl.camera_position = camera
            except Exception as exc:  # noqa: BLE001
                raise InputError(f"camera {camera!r} is not a pyvista camera position "
                                 "[position, focal_point, view_up]") from exc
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
            shift = world(*target, fz) - world(*(0.5 * (lo + hi)), fz)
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
        bar = dict(title=label + "\n", vertical=True, n_labels=5, fmt="%.3g", color="black",
                   position_x=0.86, position_y=0.2, width=0.035, height=0.6,
                   title_font_size=int(self.font * 1.05), label_font_size=self.font,
                   bold=False, font_family="arial")
        pl.add_mesh(surf, scalars=label, cmap=cmap, clim=self.clim, name="pile", render=False,
                    preference=where, smooth_shading=True,
                    show_edges=self.show_edges, edge_color="#404040", line_width=0.5,
                    ambient=0.2, diffuse=0.8, specular=0.0, scalar_bar_args=bar)
        self._draw_boundary(snap)
        if title:
            # VTK text is about 1.05 font sizes per character wide: shrink long titles
            size = min(self.font * 1.1, 0.92 * self.size[0] / (1.05 * max(len(title), 1)))
            pl.add_text(title, position="upper_edge", font_size=max(6, int(size)),
                        color="black", name="title", render=False)
        if self.cmax is not None:
            info = (info + "\n" if info else "") + (
                f"colour range cut at the 99th percentile (max {self.cmax:.3g})")
        if info:
            pl.add_text(info, position="lower_left", font_size=int(self.font * 0.75),
                        color="#606060", name="info", render=False)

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
        pl.add_mesh(_lines(pv, pts, edges[~wall]) if (~wall).any() else pv.PolyData(),
                    color="#202020", line_width=2, name="outline", render=False)
        if not wall.any():
            pl.remove_actor(["walls", "walltop"], render=False)
            return
        top = self.wall_top if self.wall_top is not None else float(np.max(snap.h)) * self.warp
        top = max(top, float(pts[:, 2].max()) + 0.08 * extent)
        we = edges[wall]
        n = len(pts)
        up = pts.copy()
        up[:, 2] = top
        quads = np.column_stack((np.full(len(we), 4), we[:, 0], we[:, 1],
                                 we[:, 1] + n, we[:, 0] + n)).ravel()
        pl.add_mesh(pv.PolyData(np.vstack((pts, up)), quads), color="#8d99a6", opacity=0.28,
                    name="walls", lighting=False, render=False)
        pl.add_mesh(_lines(pv, np.vstack((pts, up)), np.vstack((we, we + n))),
                    color="#5d6875", line_width=1.5, name="walltop", render=False)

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


def plot_surface(source, png=None, *, color_by: str = "h", warp: float | str = 1.0,
                 time_index: int = -1, window_size=(1200, 900), show_edges: bool = False,
                 camera=None, title: str | None = None, clim=None):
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
    scene = _Scene(pv, color_by, warp, window_size, show_edges, clim,
                   _fit_points([snap], warp), camera, where, cmax=cmax,
                   azimuth=_default_azimuth(snap))
    try:
        scene.draw(snap, _default_title(color_by, snap, where) if title is None else title,
                   _info_line(snap, warp))
        if png is not None:
            png = Path(png)
            png.parent.mkdir(parents=True, exist_ok=True)
            scene.image(png)
            return png
        return scene.image()
    finally:
        scene.close()


def animate(pvd, gif_path, *, color_by: str = "h", fps: float = 8, warp: float | str = 1.0,
            window_size=(960, 720), camera=None, title: str | None = None,
            show_edges: bool = False, every: int = 1):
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
    scene = _Scene(pv, color_by, warp, window_size, show_edges, clim, fit, camera, where,
                   cmax=cmax, wall_top=float(fit[:, 2].max()),
                   azimuth=_default_azimuth(snaps[-1]))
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
        iio.imwrite(gif_path, _gif_palette(frames), plugin="pillow",
                    duration=1000.0 / float(fps), loop=0)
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
    out = [np.asarray(Image.fromarray(f).quantize(palette=palette,
                                                  dither=Image.Dither.FLOYDSTEINBERG)
                      .convert("RGB")) for f in frames]
    return np.stack(out)


# ---------------------------------------------------------------------- matplotlib
def _select_times(source, times, time_index: int) -> list[Snapshot]:
    """Snapshots for a profile: one step, a list of times (nearest steps) or all."""
    if times is None:
        return [load_snapshot(source, time_index)]
    if _is_result(source):
        out = getattr(source, "output", None)
        if not (out and Path(out).is_file()):
            raise InputError("times=...: a result object holds only its final state; run "
                             "with output=... or pass the .pvd")
        source = out
    series = load_series(source)
    if isinstance(times, str):
        if times != "all":
            raise InputError(f"times must be 'all' or a sequence of times, got {times!r}")
        idx = range(len(series))
    else:
        stamps = np.array([np.nan if t is None else t for t, _ in series], dtype=float)
        want = np.atleast_1d(np.asarray(times, dtype=float))
        if np.isnan(stamps).all():
            raise InputError("the series has no times; use time_index")
        idx = []
        for w in want:
            i = int(np.nanargmin(np.abs(stamps - w)))
            if i not in idx:
                idx.append(i)
    return [series[i][1]() for i in idx]


def _takes_time(fn: Callable) -> bool:
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return False
    pos = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return any(p.kind == p.VAR_POSITIONAL for p in params) or \
        len([p for p in pos if p.default is p.empty]) >= 3


def plot_profile(source, start, end, png=None, *, n: int = 400,
                 fields: Sequence[str] = ("h", "support"), exact: Callable | None = None,
                 ax=None, times=None, time_index: int = -1, title: str | None = None):
    """Fields along the segment ``start -> end``, interpolated on the P1 mesh.

    Nodal fields are interpolated linearly (barycentric weights in the triangle
    containing each sample, :func:`femsand.mesh.p1.locate_points`); per-triangle fields
    (``flux``, ``m`` of the variational model, ``slope``) are piecewise constant and
    drawn against a second axis on the right.  Samples outside the mesh are gaps.

    Parameters
    ----------
    source : result object, str or path
        See the module documentation.
    start, end : (float, float)
        End points of the segment.
    png : str or path, optional
        Where to write the figure.
    n : int
        Number of samples along the segment.
    fields : sequence of str
        Any of ``"h", "support", "thickness", "flux", "m", "slope"``.  The support is
        drawn as a shaded ground (and skipped if the source has none).
    exact : callable, optional
        Exact solution ``exact(x, y)``, or ``exact(x, y, t)`` (three required
        positional arguments, e.g. :func:`femsand.analysis.analytic.cone`), drawn dashed.
    ax : matplotlib Axes, optional
        Draw into these axes instead of a new figure.
    times : "all" or sequence of float, optional
        For a series (a ``.pvd``, or a result with ``.output``): one curve per step,
        the steps nearest to these times, or every step.  Default: the single step
        ``time_index``.
    time_index : int
        Step shown when ``times`` is None.
    title : str, optional
        Axes title (default: the segment and the time).

    Returns
    -------
    pathlib.Path or matplotlib.axes.Axes
        The PNG path if ``png`` is given, else the axes drawn into.

    Raises
    ------
    InputError
        For unknown or unavailable fields, ``n < 2`` or a segment of length zero.
    FileNotFoundError, ImportError
        For a missing file or missing matplotlib.
    """
    from femsand.mesh.p1 import locate_points

    fields = [fields] if isinstance(fields, str) else list(fields)
    for f in fields:
        if f not in PROFILE_FIELDS:
            raise InputError(f"unknown profile field {f!r}; choose from "
                             + ", ".join(repr(c) for c in PROFILE_FIELDS))
    if int(n) < 2:
        raise InputError(f"n must be at least 2, got {n!r}")
    a, b = np.asarray(start, float).reshape(2), np.asarray(end, float).reshape(2)
    length = float(np.hypot(*(b - a)))
    if not length > 0:
        raise InputError("start and end of the profile coincide")
    if exact is not None and not callable(exact):
        raise InputError("exact must be a callable exact(x, y) or exact(x, y, t)")
    snaps = _select_times(source, times, time_index)
    _import("matplotlib", "plot_profile")

    s = np.linspace(0.0, 1.0, int(n))
    xy = a + s[:, None] * (b - a)
    dist = s * length

    class _Mesh:  # locate_points needs .p (2, N) and .t (3, T)
        def __init__(self, snap):
            self.p, self.t = snap.points.T, snap.triangles.T

    located: dict = {}

    def sample(snap: Snapshot, name: str) -> np.ndarray:
        key = (snap.points.shape, snap.triangles.shape)
        if key not in located or not np.array_equal(located[key][0], snap.points):
            located[key] = (snap.points, *locate_points(_Mesh(snap), xy))
        _, tri, bary = located[key]
        vals, where = snap.field(name)
        out = np.full(len(xy), np.nan)
        ok = tri >= 0
        if where == "cell":
            out[ok] = vals[tri[ok]]
        else:
            out[ok] = (vals[snap.triangles[tri[ok]]] * bary[ok]).sum(axis=1)
        return out

    if png is not None and ax is None:
        fig, (ax,) = _new_figure(png, (7.5, 4.2))
    elif ax is None:
        fig, (ax,) = _new_figure(None, (7.5, 4.2))
    else:
        fig = ax.figure
    import matplotlib as mpl

    multi = len(snaps) > 1
    many = len(snaps) > 5          # a colour bar of time instead of one legend entry each
    stamps = [s.time for s in snaps]
    timed = multi and all(t is not None for t in stamps)
    cmap = mpl.colormaps["viridis"]
    if timed and stamps[-1] > stamps[0]:
        norm = mpl.colors.Normalize(stamps[0], stamps[-1])
        colors = [cmap(0.92 * norm(t)) for t in stamps]
    else:
        norm = None
        colors = [cmap(0.92 * i / max(len(snaps) - 1, 1)) for i in range(len(snaps))]
    last = snaps[-1]
    nodal = [f for f in fields if f in ("h", "thickness")]
    secondary = [f for f in fields if f in ("flux", "m", "slope")]
    if "support" in fields and last._has("support"):
        sup = sample(last, "support")
        top = max((np.nanmax(sample(s, "h")) for s in snaps), default=np.nanmax(sup))
        lo = np.nanmin(sup) - 0.06 * max(top - np.nanmin(sup), 1e-12)
        ax.fill_between(dist, lo, sup, color="#d9c9a3", lw=0, label=_label("support", tex=True))
        ax.plot(dist, sup, color="#8a7652", lw=1.0)
    styles = {"h": "-", "thickness": "-."}
    single_colors = {"h": "C0", "thickness": "C1"}
    for snap, color in zip(snaps, colors):
        for f in nodal:
            if not multi:
                label = _label(f, tex=True)
            elif many or f != "h":
                label = (_label(f, tex=True) + (" (colour: time)" if timed else "")
                         if snap is last else None)
            else:
                label = _label(f, tex=True) + (f", {_time_text(snap)}" if snap.time is not None
                                               else "")
            ax.plot(dist, sample(snap, f), styles[f], lw=1.8, label=label,
                    color=color if multi else single_colors[f])
        if exact is not None:
            x, y = xy[:, 0], xy[:, 1]
            if _takes_time(exact):
                if snap.time is None:
                    raise InputError("exact(x, y, t) needs the time of the step, which "
                                     "this source does not have")
                ex = exact(x, y, snap.time)
            else:
                ex = exact(x, y) if snap is last else None
            if ex is not None:
                ax.plot(dist, np.broadcast_to(np.asarray(ex, float), dist.shape), "--",
                        color="black", lw=0.9, label="exact" if snap is last else None)
    ax.set_xlabel(f"distance along ({a[0]:.3g}, {a[1]:.3g}) → ({b[0]:.3g}, {b[1]:.3g})")
    ax.set_ylabel("height" if nodal or "support" in fields else "")
    ax.set_xlim(0.0, length)
    if "support" in fields and last._has("support"):
        ax.autoscale_view()
        ax.set_ylim(lo, ax.get_ylim()[1])   # the ground band starts at the frame
    ax.grid(True, alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if secondary:
        ax2 = ax.twinx() if (nodal or "support" in fields) else ax
        dashes = [":", (0, (5, 2, 1, 2)), (0, (1, 3))]
        for snap, color in zip(snaps, colors):
            for j, f in enumerate(secondary):
                where = snap.field(f)[1]
                ax2.plot(dist, sample(snap, f), linestyle=dashes[j % 3], lw=1.5,
                         color=color if multi else f"C{j + 2}",
                         label=_label(f, where, tex=True) + (" (right axis)" if ax2 is not ax
                                                           else "") if snap is last else None)
        ax2.set_ylabel(", ".join(_label(f, last.field(f)[1], tex=True) for f in secondary))
        if ax2 is not ax:
            h2, l2 = ax2.get_legend_handles_labels()
            handles, labels = handles + h2, labels + l2
    if handles:
        ax.legend(handles, labels, loc="best", fontsize="small", framealpha=0.85)
    if multi and many and norm is not None:
        # the curves use the colour map up to 0.92 (its last yellow is hard to see)
        sm = mpl.cm.ScalarMappable(norm=norm, cmap=mpl.colors.ListedColormap(
            cmap(np.linspace(0.0, 0.92, 256))))
        fig.colorbar(sm, ax=[ax] if not secondary else [ax, ax2], label="time t",
                     pad=0.02, fraction=0.05)
    if title is None:
        if multi:
            title = (f"profiles at {len(snaps)} times, {_time_text(snaps[0])} to "
                     f"{_time_text(last)}") if timed else f"profiles of {len(snaps)} steps"
        else:
            title = "profile" + (f" at {_time_text(last)}" if last.time is not None else "")
    if title:
        ax.set_title(title)
    if png is not None:
        return _save_figure(fig, png)
    return ax


def _history_of(source) -> dict:
    """times / volume / inflow / outflow of a result, or volumes read from a series."""
    if _is_result(source) or (hasattr(source, "times") and hasattr(source, "volume")):
        if (getattr(source, "volume", None) is not None
                and getattr(source, "times", None) is not None):
            out = {"times": np.asarray(source.times, float),
                   "volume": np.asarray(source.volume, float)}
            for k in ("inflow", "outflow"):
                v = getattr(source, k, None)
                if v is not None:
                    out[k] = np.asarray(v, float)
            # BCRE: material in transit, lam * int m, is part of the balance
            rolling, lam = getattr(source, "rolling_volume", None), getattr(source, "lam", None)
            if rolling is not None and lam is not None:
                out["stored"] = out["volume"] + float(lam) * np.asarray(rolling, float)
            return out
        if getattr(source, "output", None) and Path(source.output).is_file():
            return _history_of(source.output)
        raise InputError(f"{type(source).__name__} has no .times/.volume and no PVD output")
    if _as_path(source) is None:
        raise InputError(f"cannot plot the history of a {type(source).__name__}")
    series = load_series(source)
    times, volume = [], []
    for i, (t, load) in enumerate(series):
        snap = load()
        thick, _ = snap.field("thickness") if snap._has("thickness") else snap.field("h")
        times.append(i if t is None else t)
        volume.append(_p1_integral(snap.points, snap.triangles, thick))
    return {"times": np.asarray(times, float), "volume": np.asarray(volume),
            "from_series": True}


def plot_history(source, png=None, *, balance: bool = True, title: str | None = None):
    """Volume, cumulative inflow and outflow of a run against time.

    Parameters
    ----------
    source : result object, str or path
        A result with ``.times``, ``.volume`` and (optionally) ``.inflow``,
        ``.outflow``; or a ``.pvd`` series (or its folder), from which only the volume
        ``int (h - h0)`` of every step can be computed (inflow and outflow are not
        stored in VTK files).
    png : str or path, optional
        Where to write the figure.
    balance : bool
        Add a lower panel with the relative mass-balance error
        ``|stored - (inflow - outflow)| / max(inflow, stored)`` (when inflow is known),
        where ``stored`` is the volume, plus ``lam * rolling_volume`` for a BCRE result
        (whose rolling layer carries material too; it is drawn as a curve of its own).
    title : str, optional
        Figure title.

    Returns
    -------
    pathlib.Path or matplotlib.figure.Figure
        The PNG path if ``png`` is given, else the figure.
    """
    hist = _history_of(source)
    mpl = _import("matplotlib", "plot_history")
    import matplotlib.ticker  # noqa: F401
    t, vol = hist["times"], hist["volume"]
    inflow, outflow = hist.get("inflow"), hist.get("outflow")
    lower = balance and inflow is not None
    fig, axes = _new_figure(png, (7.0, 5.2 if lower else 4.0), nrows=2 if lower else 1,
                            sharex=True, **({"height_ratios": [3, 1]} if lower else {}))
    ax = axes[0]
    ax.plot(t, vol, "-", color="C0", lw=2, label="volume  $\\int (h - h_0)$")
    if inflow is not None:
        ax.plot(t, inflow, "--", color="C2", lw=1.5, label="inflow (cumulative)")
    if outflow is not None:
        ax.plot(t, outflow, ":", color="C3", lw=1.8, label="outflow (cumulative)")
    stored = hist.get("stored", vol)
    if "stored" in hist:
        ax.plot(t, stored, "-", color="C1", lw=1.2,
                label="volume + $\\lambda \\int m$ (with rolling layer)")
    if inflow is not None and outflow is not None:
        every = max(1, len(t) // 25)
        ax.plot(t[::every], (inflow - outflow)[::every], "o", mfc="none",
                color="C1" if "stored" in hist else "C0", ms=5, label="inflow - outflow")
    ax.set_ylabel("volume")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize="small")
    if title is None:
        title = "mass balance" if inflow is not None else \
            "pile volume" + (" (from the VTK series)" if hist.get("from_series") else "")
    ax.set_title(title)
    if lower:
        out = outflow if outflow is not None else np.zeros_like(vol)
        scale = np.maximum(np.maximum(np.abs(inflow), np.abs(stored)), 1e-300)
        err = np.abs(stored - (inflow - out)) / scale
        ok = (scale > 1e-300) & (err > 0)
        axb = axes[1]
        if ok.any():
            axb.semilogy(t[ok], err[ok], ".-", color="k", lw=1)
            lo, hi = np.log10(err[ok].min()), np.log10(err[ok].max())
            lo, hi = np.floor(lo), max(np.ceil(hi), np.floor(lo) + 1)
            axb.set_ylim(10.0 ** lo, 10.0 ** hi)  # whole decades: labelled major ticks
        else:
            axb.text(0.5, 0.5, "exact to round-off", transform=axb.transAxes,
                     ha="center", va="center", color="0.4")
        axb.yaxis.set_minor_formatter(mpl.ticker.NullFormatter())
        axb.set_ylabel("balance error")
        axb.grid(True, alpha=0.3, which="both")
        axes[-1].set_xlabel("time t")
    else:
        ax.set_xlabel("time t" if not hist.get("from_series") or np.any(t % 1) else "step")
    if png is not None:
        return _save_figure(fig, png)
    return fig


# ---------------------------------------------------------------------- command line
def render(source, png=None, *, gif=None, color_by: str = "h", time_index: int = -1,
           warp: float | str = 1.0, fps: float = 8) -> list[Path]:
    """What ``femsand render RUN.pvd --png out.png [--gif out.gif] [--color-by F]`` does.

    Parameters
    ----------
    source : str or path
        A ``.pvd`` series (or its folder) or one ``.vtu`` step.
    png : str or path, optional
        3D picture of step ``time_index`` (see :func:`plot_surface`).
    gif : str or path, optional
        Animation of every step (see :func:`animate`; needs a ``.pvd``).
    color_by : {"h", "thickness", "flux", "m", "slope"}
        Field shown in colour.
    time_index : int
        Step of the PNG (``-1``: the last).
    warp : float or "auto"
        Vertical scale.
    fps : float
        Frames per second of the animation.

    Returns
    -------
    list of pathlib.Path
        The files written.

    Raises
    ------
    InputError
        (a ``ValueError`` and a :class:`femsand.FemsandError`) for bad arguments, e.g.
        neither ``png`` nor ``gif``, an unknown ``color_by`` or ``gif`` with a VTU.
    FileNotFoundError
        If ``source`` does not exist.
    ImportError
        If the plotting extra is not installed.
    """
    _check_color_by(color_by)
    if png is None and gif is None:
        raise InputError("nothing to do: give a PNG and/or a GIF to write")
    path = _as_path(source)
    if path is None:
        raise InputError(f"render needs a .pvd or .vtu path, got {type(source).__name__}")
    if gif is not None and path.suffix.lower() != ".pvd":
        raise InputError(f"an animation needs a .pvd series, got {path}")
    written = []
    if png is not None:
        written.append(plot_surface(path, png, color_by=color_by, time_index=time_index,
                                    warp=warp))
    if gif is not None:
        written.append(animate(path, gif, color_by=color_by, fps=fps, warp=warp))
    return written
