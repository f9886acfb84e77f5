"""matplotlib plots: fields along a segment (profiles) and volume histories."""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from femsand.errors import InputError
from femsand.viz.snapshots import (
    Snapshot,
    _as_path,
    _is_result,
    _p1_integral,
    load_series,
    load_snapshot,
)
from femsand.viz.style import PROFILE_FIELDS, _import, _new_figure, _save_figure
from femsand.viz.surface import _label, _time_text

__all__ = ["plot_profile", "plot_history"]


# ---------------------------------------------------------------------- matplotlib
def _select_times(source, times, time_index: int) -> list[Snapshot]:
    """Snapshots for a profile: one step, a list of times (nearest steps) or all."""
    if times is None:
        return [load_snapshot(source, time_index)]
    if _is_result(source):
        out = getattr(source, "output", None)
        if not (out and Path(out).is_file()):
            raise InputError(
                "times=...: a result object holds only its final state; run "
                "with output=... or pass the .pvd"
            )
        source = out
    series = load_series(source)
    idx: range | list[int]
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
    return (
        any(p.kind == p.VAR_POSITIONAL for p in params)
        or len([p for p in pos if p.default is p.empty]) >= 3
    )


def plot_profile(
    source,
    start,
    end,
    png=None,
    *,
    n: int = 400,
    fields: Sequence[str] = ("h", "support"),
    exact: Callable | None = None,
    ax=None,
    times=None,
    time_index: int = -1,
    title: str | None = None,
):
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

    Examples
    --------
    The height along a diameter through the apex of a cone: 101 samples, none above
    the highest node (the P1 surface is linear between nodes):

    >>> import numpy as np
    >>> import matplotlib.pyplot as plt
    >>> import femsand as fs
    >>> res = fs.VariationalModel(fs.Domain.disk(1.0, h=0.25), k=1.0,
    ...                           source=fs.PointSource((0, 0), 1.0)).run(0.2, 0.1)
    >>> ax = fs.plot_profile(res, (-1, 0), (1, 0), n=101)
    >>> height = [line for line in ax.lines if line.get_label() == "height $h$"][0]
    >>> y = height.get_ydata()
    >>> len(y), bool(0 < np.nanmax(y) <= res.h.max())
    (101, True)
    >>> plt.close(ax.figure)
    >>> fs.plot_profile(res, (0, 0), (0, 0))
    Traceback (most recent call last):
    ...
    femsand.errors.InputError: start and end of the profile coincide
    """
    from femsand.mesh.p1 import locate_points

    fields = [fields] if isinstance(fields, str) else list(fields)
    for f in fields:
        if f not in PROFILE_FIELDS:
            raise InputError(
                f"unknown profile field {f!r}; choose from "
                + ", ".join(repr(c) for c in PROFILE_FIELDS)
            )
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
    many = len(snaps) > 5  # a colour bar of time instead of one legend entry each
    stamps = [s.time for s in snaps if s.time is not None]
    timed = multi and len(stamps) == len(snaps)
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
    label: str | None
    for snap, color in zip(snaps, colors):
        for f in nodal:
            if not multi:
                label = _label(f, tex=True)
            elif many or f != "h":
                label = (
                    _label(f, tex=True) + (" (colour: time)" if timed else "")
                    if snap is last
                    else None
                )
            else:
                label = _label(f, tex=True) + (
                    f", {_time_text(snap)}" if snap.time is not None else ""
                )
            ax.plot(
                dist,
                sample(snap, f),
                styles[f],
                lw=1.8,
                label=label,
                color=color if multi else single_colors[f],
            )
        if exact is not None:
            x, y = xy[:, 0], xy[:, 1]
            if _takes_time(exact):
                if snap.time is None:
                    raise InputError(
                        "exact(x, y, t) needs the time of the step, which this source does not have"
                    )
                ex = exact(x, y, snap.time)
            else:
                ex = exact(x, y) if snap is last else None
            if ex is not None:
                ax.plot(
                    dist,
                    np.broadcast_to(np.asarray(ex, float), dist.shape),
                    "--",
                    color="black",
                    lw=0.9,
                    label="exact" if snap is last else None,
                )
    ax.set_xlabel(f"distance along ({a[0]:.3g}, {a[1]:.3g}) → ({b[0]:.3g}, {b[1]:.3g})")
    ax.set_ylabel("height" if nodal or "support" in fields else "")
    ax.set_xlim(0.0, length)
    if "support" in fields and last._has("support"):
        ax.autoscale_view()
        ax.set_ylim(lo, ax.get_ylim()[1])  # the ground band starts at the frame
    ax.grid(True, alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if secondary:
        ax2 = ax.twinx() if (nodal or "support" in fields) else ax
        dashes = [":", (0, (5, 2, 1, 2)), (0, (1, 3))]
        for snap, color in zip(snaps, colors):
            for j, f in enumerate(secondary):
                where = snap.field(f)[1]
                ax2.plot(
                    dist,
                    sample(snap, f),
                    linestyle=dashes[j % 3],
                    lw=1.5,
                    color=color if multi else f"C{j + 2}",
                    label=_label(f, where, tex=True) + (" (right axis)" if ax2 is not ax else "")
                    if snap is last
                    else None,
                )
        ax2.set_ylabel(", ".join(_label(f, last.field(f)[1], tex=True) for f in secondary))
        if ax2 is not ax:
            h2, l2 = ax2.get_legend_handles_labels()
            handles, labels = handles + h2, labels + l2
    if handles:
        ax.legend(handles, labels, loc="best", fontsize="small", framealpha=0.85)
    if multi and many and norm is not None:
        # the curves use the colour map up to 0.92 (its last yellow is hard to see)
        sm = mpl.cm.ScalarMappable(
            norm=norm, cmap=mpl.colors.ListedColormap(cmap(np.linspace(0.0, 0.92, 256)))
        )
        fig.colorbar(
            sm, ax=[ax] if not secondary else [ax, ax2], label="time t", pad=0.02, fraction=0.05
        )
    if title is None:
        if multi:
            title = (
                (f"profiles at {len(snaps)} times, {_time_text(snaps[0])} to {_time_text(last)}")
                if timed
                else f"profiles of {len(snaps)} steps"
            )
        else:
            title = "profile" + (f" at {_time_text(last)}" if last.time is not None else "")
    if title:
        ax.set_title(title)
    if png is not None:
        return _save_figure(fig, png)
    return ax


def _history_of(source) -> dict:
    """times / volume / inflow / outflow (and the stored volume) of a result; of a series,
    its history CSV when it has one, else the volumes of its frames."""
    if hasattr(source, "times") and hasattr(source, "volume"):  # a RunResult or alike
        out = {"times": np.asarray(source.times, float), "volume": np.asarray(source.volume, float)}
        for k in ("inflow", "outflow"):
            if getattr(source, k, None) is not None:
                out[k] = np.asarray(getattr(source, k), float)
        # the BCRE model's rolling layer holds material too: stored = volume + lam int m
        stored = getattr(source, "stored_volume", None)
        if stored is not None and np.any(np.asarray(stored, float) != out["volume"]):
            out["stored"] = np.asarray(stored, float)
        return out
    path = _as_path(source)
    if path is None:
        raise InputError(f"cannot plot the history of a {type(source).__name__}")
    csv = path.with_suffix(".csv") if path.suffix == ".pvd" else path.parent / f"{path.name}.csv"
    if csv.is_file():
        table = np.genfromtxt(csv, delimiter=",", names=True)
        return {
            k: np.atleast_1d(table[c])
            for k, c in (
                ("times", "time"),
                ("volume", "volume"),
                ("inflow", "inflow"),
                ("outflow", "outflow"),
            )
        }
    series = load_series(source)
    times, volume = [], []
    for i, (t, load) in enumerate(series):
        snap = load()
        thick, _ = snap.field("thickness") if snap._has("thickness") else snap.field("h")
        times.append(i if t is None else t)
        volume.append(_p1_integral(snap.points, snap.triangles, thick))
    return {"times": np.asarray(times, float), "volume": np.asarray(volume), "from_series": True}


def plot_history(source, png=None, *, balance: bool = True, title: str | None = None):
    """Volume, cumulative inflow and outflow of a run against time.

    Parameters
    ----------
    source : result object, str or path
        A result with ``.times``, ``.volume`` and (optionally) ``.inflow``,
        ``.outflow``; or a ``.pvd`` series (or its folder), whose history CSV (written
        next to the PVD by every run) gives volume, inflow and outflow; without the CSV
        only the volume ``int (h - h0)`` of every frame can be computed.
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

    Raises
    ------
    InputError
        For a source without times and volumes.
    FileNotFoundError, ImportError
        For a missing file or missing matplotlib.

    Examples
    --------
    The volume curve is the result's volume; the lower panel holds the balance error:

    >>> import numpy as np
    >>> import matplotlib.pyplot as plt
    >>> import femsand as fs
    >>> res = fs.VariationalModel(fs.Domain.disk(1.0, h=0.25), k=1.0,
    ...                           source=fs.PointSource((0, 0), 1.0)).run(0.2, 0.1)
    >>> fig = fs.plot_history(res)
    >>> len(fig.axes)
    2
    >>> volume = fig.axes[0].lines[0]
    >>> bool(np.array_equal(volume.get_ydata(), res.volume))
    True
    >>> plt.close(fig)
    """
    hist = _history_of(source)
    mpl = _import("matplotlib", "plot_history")
    import matplotlib.ticker  # noqa: F401

    t, vol = hist["times"], hist["volume"]
    inflow, outflow = hist.get("inflow"), hist.get("outflow")
    lower = balance and inflow is not None
    fig, axes = _new_figure(
        png,
        (7.0, 5.2 if lower else 4.0),
        nrows=2 if lower else 1,
        sharex=True,
        **({"height_ratios": [3, 1]} if lower else {}),
    )
    ax = axes[0]
    ax.plot(t, vol, "-", color="C0", lw=2, label="volume  $\\int (h - h_0)$")
    if inflow is not None:
        ax.plot(t, inflow, "--", color="C2", lw=1.5, label="inflow (cumulative)")
    if outflow is not None:
        ax.plot(t, outflow, ":", color="C3", lw=1.8, label="outflow (cumulative)")
    stored = hist.get("stored", vol)
    if "stored" in hist:
        ax.plot(
            t,
            stored,
            "-",
            color="C1",
            lw=1.2,
            label="volume + $\\lambda \\int m$ (with rolling layer)",
        )
    if inflow is not None and outflow is not None:
        every = max(1, len(t) // 25)
        ax.plot(
            t[::every],
            (inflow - outflow)[::every],
            "o",
            mfc="none",
            color="C1" if "stored" in hist else "C0",
            ms=5,
            label="inflow - outflow",
        )
    ax.set_ylabel("volume")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize="small")
    if title is None:
        title = (
            "mass balance"
            if inflow is not None
            else "pile volume" + (" (from the VTK series)" if hist.get("from_series") else "")
        )
    ax.set_title(title)
    if lower:
        assert inflow is not None  # lower says so
        out = outflow if outflow is not None else np.zeros_like(vol)
        scale = np.maximum(np.maximum(np.abs(inflow), np.abs(stored)), 1e-300)
        err = np.abs(stored - (inflow - out)) / scale
        ok = (scale > 1e-300) & (err > 0)
        axb = axes[1]
        if ok.any():
            axb.semilogy(t[ok], err[ok], ".-", color="k", lw=1)
            lo, hi = np.log10(err[ok].min()), np.log10(err[ok].max())
            lo, hi = np.floor(lo), max(np.ceil(hi), np.floor(lo) + 1)
            axb.set_ylim(10.0**lo, 10.0**hi)  # whole decades: labelled major ticks
        else:
            axb.text(
                0.5,
                0.5,
                "exact to round-off",
                transform=axb.transAxes,
                ha="center",
                va="center",
                color="0.4",
            )
        axb.yaxis.set_minor_formatter(mpl.ticker.NullFormatter())
        axb.set_ylabel("balance error")
        axb.grid(True, alpha=0.3, which="both")
        axes[-1].set_xlabel("time t")
    else:
        ax.set_xlabel("time t" if not hist.get("from_series") or np.any(t % 1) else "step")
    if png is not None:
        return _save_figure(fig, png)
    return fig
