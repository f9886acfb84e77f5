"""What ``femsand render RUN.pvd --png out.png [--gif out.gif]`` calls."""

from __future__ import annotations

from pathlib import Path

from femsand.errors import InputError
from femsand.viz.animation import animate
from femsand.viz.snapshots import _as_path
from femsand.viz.surface import _check_color_by, plot_surface

__all__ = ["render"]


# ---------------------------------------------------------------------- command line
def render(
    source,
    png=None,
    *,
    gif=None,
    color_by: str = "h",
    time_index: int = -1,
    warp: float | str = 1.0,
    fps: float = 8,
) -> list[Path]:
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
        written.append(plot_surface(path, png, color_by=color_by, time_index=time_index, warp=warp))
    if gif is not None:
        written.append(animate(path, gif, color_by=color_by, fps=fps, warp=warp))
    return written
