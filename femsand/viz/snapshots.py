"""What pictures are made from: a :class:`Snapshot` of a pile read from a run result,
a PVD series or one VTU file."""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from femsand.errors import InputError
from femsand.viz.style import PROFILE_FIELDS

__all__ = ["Snapshot", "load_series", "load_snapshot"]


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
    area = 0.5 * np.abs(
        (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    )
    return float((area * f[t].mean(axis=1)).sum())


def _is_result(obj) -> bool:
    return hasattr(obj, "h") and (hasattr(obj, "domain") or hasattr(obj, "mesh"))


def _mesh_of(obj):
    dom = getattr(obj, "domain", None)
    mesh = getattr(dom, "mesh", None) if dom is not None else None
    if mesh is None:
        mesh = getattr(obj, "mesh", None)
    if mesh is None:
        raise InputError(
            f"{type(obj).__name__} has no mesh: expected .domain.mesh (a femsand.Domain) or .mesh"
        )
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
    time: float | None
    if times is not None and len(times):
        time = float(np.asarray(times)[-1])
    else:
        time = getattr(res, "t", None)
    return Snapshot(p, t, pd, cd, None if time is None else float(time), name=type(res).__name__)


def _read_vtu(path: Path, time: float | None = None) -> Snapshot:
    import meshio

    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    import contextlib
    import io

    try:
        # meshio prints, and on some bad files exits, instead of raising
        said = io.StringIO()
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            mesh = meshio.read(path)
    except (Exception, SystemExit) as exc:  # noqa: BLE001 -- any kind on a bad file
        why = said.getvalue().strip() or str(exc) or type(exc).__name__
        why = why.removeprefix("Error: ")
        raise InputError(f"{path} is not a readable VTK file ({why})") from None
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
    parent = path.resolve().parent
    pvd = parent.with_suffix(".pvd")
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
                raise FileNotFoundError(
                    f"{path} is a folder and there is no series collection {pvd} next to it"
                )
            path = pvd
        return path
    return None


def _pick(n: int, time_index: int) -> int:
    if not isinstance(time_index, (int, np.integer)) or isinstance(time_index, bool):
        raise InputError(f"time_index must be an integer, got {time_index!r}")
    if not -n <= time_index < n:
        raise InputError(f"time_index {time_index} out of range for a series of {n} steps")
    return int(time_index) % n


def load_series(source) -> list[tuple[float | None, Callable[[], Snapshot]]]:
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
            raise InputError(
                f"cannot plot a {type(source).__name__}: expected a result "
                "object (.domain and .h), a .pvd or a .vtu path"
            )
        out = getattr(source, "output", None)
        if out and Path(out).is_file():
            return load_series(out)
        snap = _from_result(source)
        return [(snap.time, lambda: snap)]
    if path.suffix.lower() == ".pvd":
        return [(t, functools.partial(_read_vtu, Path(f), t)) for t, f in _series_entries(path)]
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
            raise InputError(
                f"time_index={time_index}: a result object holds only its final "
                "state; run with output=... to keep the others, or pass the .pvd"
            )
        source = out
    series = load_series(source)
    return series[_pick(len(series), time_index)][1]()
