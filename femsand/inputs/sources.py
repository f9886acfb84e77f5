r"""Sources of granular material, supports and repose slopes.

A source is an intensity :math:`w(x, y, t) \ge 0` (volume per unit area per unit time).
What the solvers need is its P1 load vector :math:`F_i(t) = \int_\Omega w\,\phi_i\,dx`;
every source class computes it with :meth:`Source.load`.  Sources add up with ``+``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from skfem import Basis, ElementTriP1, LinearForm

from femsand.errors import InputError
from femsand.mesh.p1 import P1Space, locate_points


class Source:
    """Base class: a non-negative source intensity ``w(x, y, t)``."""

    #: True when the load does not depend on time (it is then computed once).
    steady: bool = True

    def load(self, space: P1Space, t: float) -> np.ndarray:
        """Nodal load vector ``F_i = int w(., t) phi_i dx``, shape (N,)."""
        raise NotImplementedError

    def step_load(self, space: P1Space, t0: float, t1: float) -> np.ndarray:
        r"""Mean load over a time step, :math:`\frac{1}{t_1 - t_0}\int_{t_0}^{t_1} F(t)\,dt`.

        The default is the midpoint rule (exact for steady sources); time windows and
        moving sources integrate exactly or with sub-samples along the step.
        """
        return self.load(space, 0.5 * (t0 + t1))

    def between(self, start: float = 0.0, stop: float = np.inf) -> TimeWindow:
        """This source switched on for ``start <= t < stop`` only."""
        return TimeWindow(self, start, stop)

    def __add__(self, other: Source) -> SourceSum:
        return SourceSum([self, as_source(other)])

    __radd__ = __add__


class SourceSum(Source):
    """Sum of several sources."""

    def __init__(self, parts: list[Source]):
        flat: list[Source] = []
        for p in parts:
            flat.extend(p.parts if isinstance(p, SourceSum) else [p])
        self.parts = flat
        self.steady = all(p.steady for p in flat)

    def load(self, space: P1Space, t: float) -> np.ndarray:
        return sum((p.load(space, t) for p in self.parts), np.zeros(space.nnodes))

    def step_load(self, space: P1Space, t0: float, t1: float) -> np.ndarray:
        return sum((p.step_load(space, t0, t1) for p in self.parts), np.zeros(space.nnodes))

    def __repr__(self) -> str:
        return " + ".join(map(repr, self.parts))


class TimeWindow(Source):
    """A source switched on for ``start <= t < stop`` only.

    Its mean load over a step is the inner source's mean load over the part of the
    step inside the window, times the fraction of the step that part covers, so
    the inflow is exact when the window opens or closes inside a step.
    """

    steady = False

    def __init__(self, source: SourceLike, start: float = 0.0, stop: float = np.inf):
        self.source = as_source(source)
        start, stop = float(start), float(stop)
        if not (np.isfinite(start) and start >= 0) or np.isnan(stop) or stop <= start:
            raise InputError(f"time window needs 0 <= start < stop, got start={start}, stop={stop}")
        self.start, self.stop = start, stop

    def load(self, space: P1Space, t: float) -> np.ndarray:
        if self.start <= t < self.stop:
            return self.source.load(space, t)
        return np.zeros(space.nnodes)

    def step_load(self, space: P1Space, t0: float, t1: float) -> np.ndarray:
        a, b = max(t0, self.start), min(t1, self.stop)
        if b <= a:
            return np.zeros(space.nnodes)
        return (b - a) / (t1 - t0) * self.source.step_load(space, a, b)

    def __repr__(self) -> str:
        return f"{self.source!r}.between({self.start}, {self.stop})"


class MovingSource(Source):
    r"""A point or disc source travelling along a polyline at constant speed.

    A stacker building a windrow: the source starts at ``path[0]`` at time ``start``
    and moves along the polyline at ``speed``; at the end it stops there
    (``mode="stop"``) or turns back (``mode="bounce"``).  Over a step the load is the
    average of ``substeps`` positions spread over the step (and over the distance
    travelled), so the deposited volume is exact and the ridge is continuous.

    Parameters
    ----------
    path : sequence of (x, y)
        At least two points.
    speed : float
        Distance per unit time, ``>= 0``.
    rate : float
        Volume per unit time, ``>= 0``.
    radius : float
        0 for a point source, else the radius of a uniform disc source.
    start : float
        Time at which the source leaves ``path[0]`` (before it, it pours at
        ``path[0]``; use ``.between(start)`` to keep it off until then).
    """

    steady = False

    def __init__(
        self,
        path,
        speed: float,
        rate: float = 1.0,
        radius: float = 0.0,
        start: float = 0.0,
        mode: str = "stop",
        substeps: int | None = None,
    ):
        pts = np.asarray(path, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.isfinite(pts).all():
            raise InputError(
                f"MovingSource path must be two or more finite (x, y) points, got {path!r}"
            )
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if seg.sum() <= 0:
            raise InputError("MovingSource path has zero length")
        if not np.isfinite(speed) or speed < 0:
            raise InputError(f"MovingSource speed must be >= 0 and finite, got {speed!r}")
        if mode not in ("stop", "bounce"):
            raise InputError(f"MovingSource mode must be 'stop' or 'bounce', got {mode!r}")
        if not np.isfinite(radius) or radius < 0:
            raise InputError(f"MovingSource radius must be >= 0, got {radius!r}")
        self.path, self.speed, self.mode = pts, float(speed), mode
        self.rate = _rate(rate, "MovingSource rate")
        self.radius, self.start = float(radius), float(start)
        self.substeps = substeps
        self._arc = np.concatenate(([0.0], np.cumsum(seg)))

    def position(self, t) -> np.ndarray:
        """Position(s) of the source at time(s) ``t``, shape (..., 2)."""
        s = self.speed * np.maximum(np.asarray(t, dtype=float) - self.start, 0.0)
        L = self._arc[-1]
        if self.mode == "stop":
            s = np.minimum(s, L)
        else:
            s = np.mod(s, 2 * L)
            s = np.where(s > L, 2 * L - s, s)
        x = np.interp(s, self._arc, self.path[:, 0])
        y = np.interp(s, self._arc, self.path[:, 1])
        return np.stack((x, y), axis=-1)

    def _load_at(self, space: P1Space, centers: np.ndarray) -> np.ndarray:
        w = np.full(len(centers), self.rate / len(centers))
        if self.radius == 0.0:
            return dirac_load(space, centers, w, "MovingSource", allow_outside=False)
        disk = DiskSource((0.0, 0.0), self.radius, 1.0)
        pts, qw = disk.quadrature(float(np.sqrt(space.area.mean())))
        allp = (centers[:, None, :] + pts[None, :, :]).reshape(-1, 2)
        return dirac_load(
            space, allp, (w[:, None] * qw[None, :]).ravel(), "MovingSource", allow_outside=True
        )

    def load(self, space: P1Space, t: float) -> np.ndarray:
        return self._load_at(space, self.position(t)[None, :])

    def step_load(self, space: P1Space, t0: float, t1: float) -> np.ndarray:
        n = self.substeps
        if n is None:
            h = float(np.sqrt(space.area.mean()))
            n = int(np.clip(np.ceil(2 * self.speed * (t1 - t0) / h), 1, 200))
        ts = t0 + (np.arange(n) + 0.5) / n * (t1 - t0)
        return self._load_at(space, self.position(ts))

    def __repr__(self) -> str:
        return (
            f"MovingSource(path={self.path.tolist()}, speed={self.speed}, rate={self.rate}, "
            f"radius={self.radius})"
        )


class PointSource(Source):
    r"""A point (Dirac) source of total rate ``rate`` at ``center``.

    The load is exact for a Dirac measure: :math:`F_i = Q\,\phi_i(x_0)`.

    Parameters
    ----------
    center : (float, float)
    rate : float
        Volume per unit time, ``>= 0``.
    """

    def __init__(self, center: tuple[float, float], rate: float = 1.0):
        self.center = _point(center, "PointSource center")
        self.rate = _rate(rate, "PointSource rate")

    def load(self, space: P1Space, t: float) -> np.ndarray:
        return dirac_load(space, self.center[None, :], np.array([self.rate]), "PointSource")

    def __repr__(self) -> str:
        return f"PointSource(center={tuple(self.center)}, rate={self.rate})"


class DiskSource(Source):
    r"""A uniform source of total rate ``rate`` on the disc ``|x - center| < radius``.

    The intensity is ``w = rate / (pi radius^2)`` inside the disc.  Its load is
    integrated with a polar Gauss rule on the disc itself (exact total rate for any
    mesh size, even for a disc smaller than a triangle).  Parts of the disc outside
    the domain are lost; a disc entirely outside is an error.
    """

    def __init__(self, center: tuple[float, float], radius: float, rate: float = 1.0):
        self.center = _point(center, "DiskSource center")
        if not np.isfinite(radius) or radius <= 0:
            raise InputError(f"DiskSource radius must be positive and finite, got {radius!r}")
        self.radius = float(radius)
        self.rate = _rate(rate, "DiskSource rate")

    def quadrature(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """Points (P, 2) and weights (P,) of a rule on the disc, summing to 1."""
        nr = int(np.clip(np.ceil(2.0 * self.radius / h), 3, 40))
        nt = 4 * nr + 4
        # Gauss-Legendre in s = r^2 (uniform area density), uniform in angle
        s, ws = np.polynomial.legendre.leggauss(nr)
        r = self.radius * np.sqrt(0.5 * (s + 1.0))
        theta = 2.0 * np.pi * (np.arange(nt) + 0.5) / nt
        R, TH = np.meshgrid(r, theta, indexing="ij")
        pts = self.center + np.column_stack(((R * np.cos(TH)).ravel(), (R * np.sin(TH)).ravel()))
        w = np.repeat(0.5 * ws, nt) / nt
        return pts, w

    def load(self, space: P1Space, t: float) -> np.ndarray:
        h = float(np.sqrt(space.area.mean()))
        pts, w = self.quadrature(h)
        return dirac_load(space, pts, self.rate * w, "DiskSource", allow_outside=True)

    def __repr__(self) -> str:
        return f"DiskSource(center={tuple(self.center)}, radius={self.radius}, rate={self.rate})"


class UniformSource(Source):
    """A spatially uniform source of intensity ``intensity`` (volume / area / time)."""

    def __init__(self, intensity: float):
        self.intensity = _rate(intensity, "UniformSource intensity")

    def load(self, space: P1Space, t: float) -> np.ndarray:
        return self.intensity * space.node_volumes()

    def __repr__(self) -> str:
        return f"UniformSource({self.intensity})"


class FunctionSource(Source):
    """A source given by a user function ``w(x, y, t)`` of numpy arrays.

    It is integrated with a 4th-order rule on every triangle.  Negative or
    non-finite values raise :class:`~femsand.errors.InputError` naming the time.
    """

    steady = False

    def __init__(self, func: Callable):
        if not callable(func):
            raise InputError(f"a source function must be callable as w(x, y, t), got {func!r}")
        self.func = func
        self._basis: tuple = (None, None)

    def _quadrature_basis(self, space: P1Space) -> Basis:
        if self._basis[0] is not space:
            self._basis = (space, Basis(space.mesh, ElementTriP1(), intorder=4))
        return self._basis[1]

    def load(self, space: P1Space, t: float) -> np.ndarray:
        func = self.func

        @LinearForm
        def form(v, w):
            val = np.asarray(func(w.x[0], w.x[1], t), dtype=float) * np.ones_like(w.x[0])
            if not np.isfinite(val).all():
                raise InputError(f"source function returned NaN or inf at t={t:.6g}")
            if (val < 0).any():
                raise InputError(
                    f"source function is negative (min {val.min():.3g}) at t={t:.6g}; "
                    "sources must be >= 0"
                )
            return val * v

        return form.assemble(self._quadrature_basis(space))

    def __repr__(self) -> str:
        return f"FunctionSource({getattr(self.func, '__name__', self.func)!r})"


class NoSource(Source):
    """No material added."""

    def load(self, space: P1Space, t: float) -> np.ndarray:
        return np.zeros(space.nnodes)

    def __repr__(self) -> str:
        return "NoSource()"


SourceLike = Source | Callable | float | int | list | tuple | None


def as_source(obj: SourceLike) -> Source:
    """Turn what a user passes as ``source=`` into a :class:`Source`.

    A :class:`Source` is kept, a callable ``w(x, y, t)`` becomes a
    :class:`FunctionSource`, a number a :class:`UniformSource`, a list a sum, and
    ``None`` no source.
    """
    if obj is None:
        return NoSource()
    if isinstance(obj, Source):
        return obj
    if isinstance(obj, (list, tuple)):
        return SourceSum([as_source(o) for o in obj]) if obj else NoSource()
    if callable(obj):
        return FunctionSource(obj)
    if isinstance(obj, (int, float, np.floating, np.integer)) and not isinstance(obj, bool):
        return UniformSource(float(obj))
    raise InputError(
        f"cannot use {obj!r} as a source: give a Source, a callable w(x, y, t), "
        "a number (uniform intensity), a list of these, or None"
    )


def dirac_load(
    space: P1Space, pts: np.ndarray, weights: np.ndarray, what: str, allow_outside: bool = False
) -> np.ndarray:
    r"""Load of weighted Dirac masses: :math:`F_i = \sum_j c_j \phi_i(x_j)`."""
    tri, bary = locate_points(space.mesh, pts)
    outside = tri < 0
    if outside.all() or (outside.any() and not allow_outside):
        x, y = pts[np.argmax(outside)]
        raise InputError(f"{what} at ({x:.6g}, {y:.6g}) lies outside the domain")
    keep = ~outside
    nodes = space.mesh.t[:, tri[keep]].T
    vals = bary[keep] * weights[keep, None]
    return np.bincount(nodes.ravel(), weights=vals.ravel(), minlength=space.nnodes)


def _rate(rate: float, name: str) -> float:
    try:
        r = float(rate)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {rate!r}") from None
    if not np.isfinite(r):
        raise InputError(f"{name} must be finite, got {rate!r}")
    if r < 0:
        raise InputError(f"{name} must be >= 0 (sources only add material), got {rate!r}")
    return r


def _point(xy, name: str) -> np.ndarray:
    arr = np.asarray(xy, dtype=float)
    if arr.shape != (2,) or not np.isfinite(arr).all():
        raise InputError(f"{name} must be two finite coordinates (x, y), got {xy!r}")
    return arr
