"""Shared look of femsand pictures: fields and their labels and colour maps, the
optional plotting imports (pyvista off screen, matplotlib) and figure helpers."""

from __future__ import annotations

import os
import sys
from pathlib import Path

__all__ = ["COLOR_BY", "PROFILE_FIELDS"]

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
        raise ImportError(
            f"{what} needs the optional package {name!r}, which is not "
            f"installed: {_EXTRA} (or pip install {name})"
        ) from exc


def _pyvista(what: str):
    """pyvista, set up for off-screen rendering."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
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

        fig, axes = plt.subplots(
            nrows, 1, figsize=figsize, squeeze=False, layout="constrained", **kw
        )
        axes = axes[:, 0]
    return fig, axes


def _save_figure(fig, png) -> Path:
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=150)
    return png
