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

__all__ = [
    "Source",
    "SourceSum",
    "TimeWindow",
    "MovingSource",
    "PointSource",
    "DiskSource",
    "UniformSource",
    "FunctionSource",
    "NoSource",
    "SourceLike",
    "as_source",
    "dirac_load",
]


class Source:
    r"""Base class: a non-negative source intensity ``w(x, y, t)``.

    A subclass implements :meth:`load`, the P1 load vector
    :math:`F_i(t) = \int_\Omega w(\cdot, t)\,\phi_i\,dx`, and sets :attr:`steady` to
    False when it depends on time.  The models call :meth:`step_load`, the mean load
    over a time step.  Sources add up with ``+`` (a :class:`SourceSum`) and are
    switched on for a time interval only with :meth:`between` (a :class:`TimeWindow`).

    Examples
    --------
    The total load of a point source plus a uniform rain is the point rate plus the
    intensity times the area:

    >>> import numpy as np
    >>> import femsand as fs
    >>> from femsand.mesh.p1 import p1_space
    >>> dom = fs.Domain.disk(1.0, h=0.25)
    >>> space = p1_space(dom.mesh)
    >>> source = fs.PointSource((0.0, 0.0), rate=1.0) + fs.UniformSource(0.5)
    >>> bool(np.isclose(source.load(space, 0.0).sum(), 1.0 + 0.5 * dom.area))
    True
    """

    #: True when the load does not depend on time (it is then computed once).
    steady: bool = True

    def load(self, space: P1Space, t: float) -> np.ndarray:
        """Nodal load vector ``F_i = int w(., t) phi_i dx``, shape (N,).

        Parameters
        ----------
        space : P1Space
            The P1 space of the mesh (:func:`femsand.mesh.p1.p1_space`).
        t : float
            Time.

        Returns
        -------
        ndarray, shape (N,)
            Its sum is the volume delivered per unit time inside the domain.
        """
        raise NotImplementedError

    def step_load(self, space: P1Space, t0: float, t1: float) -> np.ndarray:
        r"""Mean load over a time step, :math:`\frac{1}{t_1 - t_0}\int_{t_0}^{t_1} F(t)\,dt`.

        The default is the midpoint rule (exact for steady sources); time windows and
        moving sources integrate exactly or with sub-samples along the step.

        Parameters
        ----------
        space : P1Space
            The P1 space of the mesh.
        t0, t1 : float
            Start and end of the step (``t1 > t0``).

        Returns
        -------
        ndarray, shape (N,)
            ``(t1 - t0) * step_load(...)`` is the load delivered during the step.
        """
        return self.load(space, 0.5 * (t0 + t1))

    def between(self, start: float = 0.0, stop: float = np.inf) -> TimeWindow:
        """This source switched on for ``start <= t < stop`` only.

        Parameters
        ----------
        start, stop : float
            The window, ``0 <= start < stop`` (``stop`` may be ``inf``).

        Returns
        -------
        TimeWindow

        Raises
        ------
        InputError
            If ``start < 0`` or ``stop <= start``.
        """
        return TimeWindow(self, start, stop)

    def __add__(self, other: Source) -> SourceSum:
        return SourceSum([self, as_source(other)])

    __radd__ = __add__


class SourceSum(Source):
    """Sum of several sources; ``a + b`` of two sources makes one.

    Nested sums are flattened; the sum is steady when every part is.

    Parameters
    ----------
    parts : list of Source
        The sources added.

    Examples
    --------
    >>> import numpy as np
    >>> import femsand as fs
    >>> from femsand.mesh.p1 import p1_space
    >>> space = p1_space(fs.Domain.disk(1.0, h=0.25).mesh)
    >>> two = fs.SourceSum([fs.PointSource((0.0, 0.0), 1.0), fs.PointSource((0.5, 0.0), 2.0)])
    >>> three = two + fs.PointSource((-0.5, 0.0), 4.0)
    >>> len(three.parts), three.steady
    (3, True)
    >>> float(np.round(three.load(space, 0.0).sum(), 12))
    7.0
    """

    def __init__(self, parts: list[Source]):
        flat: list[Source] = []
        for p in parts:
            flat.extend(p.parts if isinstance(p, SourceSum) else [p])
        self.parts: list[Source] = flat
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
    ``source.between(start, stop)`` makes one.

    Parameters
    ----------
    source : Source or anything :func:`as_source` takes
        The source switched on and off.
    start, stop : float
        The window ``start <= t < stop``, ``0 <= start < stop`` (``stop`` may be ``inf``).

    Raises
    ------
    InputError
        For ``start < 0``, ``stop <= start`` or NaN.

    Examples
    --------
    A source of rate 2 switched off at ``t = 0.25``: a step from 0 to 1 receives a
    quarter of what it would without the window.

    >>> import numpy as np
    >>> import femsand as fs
    >>> from femsand.mesh.p1 import p1_space
    >>> space = p1_space(fs.Domain.disk(1.0, h=0.25).mesh)
    >>> pour = fs.PointSource((0.0, 0.0), rate=2.0).between(0.0, 0.25)
    >>> float(np.round(pour.step_load(space, 0.0, 1.0).sum(), 12))
    0.5
    >>> bool(pour.load(space, 0.5).any())
    False
    >>> fs.TimeWindow(pour, start=1.0, stop=0.5)
    Traceback (most recent call last):
    ...
    femsand.errors.InputError: time window needs 0 <= start < stop, got start=1.0, stop=0.5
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
    mode : {"stop", "bounce"}
        What the source does at the end of the path.
    substeps : int, optional
        Positions averaged over a step (default: two per mesh size travelled, at
        least 1 and at most 200).

    Raises
    ------
    InputError
        For a path of fewer than two finite points or of zero length, a negative or
        non-finite speed, rate or radius, or an unknown ``mode``.

    Examples
    --------
    A stacker moving along ``y = 0`` at speed 0.5 from ``x = -0.5`` to ``x = 0.5``:

    >>> import numpy as np
    >>> import femsand as fs
    >>> from femsand.mesh.p1 import p1_space
    >>> stacker = fs.MovingSource([(-0.5, 0.0), (0.5, 0.0)], speed=0.5, rate=2.0)
    >>> stacker.position([0.0, 1.0, 3.0]).tolist()
    [[-0.5, 0.0], [0.0, 0.0], [0.5, 0.0]]
    >>> space = p1_space(fs.Domain.disk(1.0, h=0.25).mesh)
    >>> float(np.round(stacker.step_load(space, 0.0, 1.0).sum(), 12))
    2.0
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
        """Position(s) of the source at time(s) ``t``, shape (..., 2).

        Parameters
        ----------
        t : float or array of float
            Time(s).

        Returns
        -------
        ndarray, shape ``np.shape(t) + (2,)``
        """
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
        Where the material is poured; it must lie in the domain.
    rate : float
        Volume per unit time, ``>= 0``.

    Raises
    ------
    InputError
        For a centre that is not two finite numbers or a negative or non-finite rate;
        :meth:`load` raises it for a centre outside the domain.

    Examples
    --------
    The load is the rate times the hat functions at the centre, so it sums to the rate
    and sits on the three nodes of the triangle containing the centre:

    >>> import numpy as np
    >>> import femsand as fs
    >>> from femsand.mesh.p1 import p1_space
    >>> space = p1_space(fs.Domain.disk(1.0, h=0.25).mesh)
    >>> F = fs.PointSource((0.1, 0.2), rate=2.0).load(space, 0.0)
    >>> float(np.round(F.sum(), 12)), int(np.count_nonzero(F))
    (2.0, 3)
    >>> fs.PointSource((3.0, 0.0)).load(space, 0.0)
    Traceback (most recent call last):
    ...
    femsand.errors.InputError: PointSource at (3, 0) lies outside the domain
    """

    def __init__(self, center: tuple[float, float], rate: float = 1.0):
        self.center = _point(center, "PointSource center")
        self.rate = _rate(rate, "PointSource rate")

    def load(self, space: P1Space, t: float) -> np.ndarray:
        return dirac_load(space, self.center[None, :], np.array([self.rate]), "PointSource")

    def __repr__(self) -> str:
        return f"PointSource(center={tuple(self.center.tolist())}, rate={self.rate})"


class DiskSource(Source):
    r"""A uniform source of total rate ``rate`` on the disc ``|x - center| < radius``.

    The intensity is ``w = rate / (pi radius^2)`` inside the disc.  Its load is
    integrated with a polar Gauss rule on the disc itself (exact total rate for any
    mesh size, even for a disc smaller than a triangle).  Parts of the disc outside
    the domain are lost; a disc entirely outside is an error.

    Parameters
    ----------
    center : (float, float)
        Centre of the disc.
    radius : float
        Radius, ``> 0``.
    rate : float
        Volume per unit time, ``>= 0``.

    Raises
    ------
    InputError
        For a bad centre, a radius that is not positive and finite, or a negative
        rate; :meth:`load` raises it for a disc entirely outside the domain.

    Examples
    --------
    A disc much smaller than the triangles still delivers exactly its rate, and a disc
    centred on a straight edge of the domain delivers half of it:

    >>> import numpy as np
    >>> import femsand as fs
    >>> from femsand.mesh.p1 import p1_space
    >>> disc = p1_space(fs.Domain.disk(1.0, h=0.25).mesh)
    >>> float(np.round(fs.DiskSource((0.0, 0.0), 0.01, rate=2.0).load(disc, 0.0).sum(), 12))
    2.0
    >>> square = p1_space(fs.Domain.rectangle((0, 0), (1, 1), h=0.25).mesh)
    >>> float(np.round(fs.DiskSource((0.5, 0.0), 0.1, rate=1.0).load(square, 0.0).sum(), 12))
    0.5
    """

    def __init__(self, center: tuple[float, float], radius: float, rate: float = 1.0):
        self.center = _point(center, "DiskSource center")
        if not np.isfinite(radius) or radius <= 0:
            raise InputError(f"DiskSource radius must be positive and finite, got {radius!r}")
        self.radius = float(radius)
        self.rate = _rate(rate, "DiskSource rate")

    def quadrature(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """Points (P, 2) and weights (P,) of a rule on the disc, summing to 1.

        Gauss-Legendre in ``r**2`` and uniform in angle, with about two radial points
        per mesh size ``h`` (between 3 and 40).

        Parameters
        ----------
        h : float
            Mesh size the rule has to resolve.

        Returns
        -------
        points : ndarray, shape (P, 2)
        weights : ndarray, shape (P,)
        """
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
        c = tuple(self.center.tolist())
        return f"DiskSource(center={c}, radius={self.radius}, rate={self.rate})"


class UniformSource(Source):
    """A spatially uniform source of intensity ``intensity`` (volume / area / time).

    Its load is the lumped mass: ``F_i = intensity * int phi_i dx``.

    Parameters
    ----------
    intensity : float
        ``>= 0``.

    Raises
    ------
    InputError
        For a negative or non-finite intensity.

    Examples
    --------
    >>> import numpy as np
    >>> import femsand as fs
    >>> from femsand.mesh.p1 import p1_space
    >>> dom = fs.Domain.rectangle((0, 0), (2, 1), h=0.25)
    >>> F = fs.UniformSource(0.5).load(p1_space(dom.mesh), 0.0)
    >>> float(np.round(F.sum(), 12))
    1.0
    """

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

    Parameters
    ----------
    func : callable
        ``func(x, y, t)`` with arrays ``x``, ``y`` of quadrature points and a float
        ``t``; returns the intensity (an array, or a number for a uniform value).

    Raises
    ------
    InputError
        If ``func`` is not callable.

    Examples
    --------
    ``w = x y + t`` on the unit square integrates to ``1/4 + t`` (the rule is exact
    for it):

    >>> import numpy as np
    >>> import femsand as fs
    >>> from femsand.mesh.p1 import p1_space
    >>> space = p1_space(fs.Domain.rectangle((0, 0), (1, 1), h=0.25).mesh)
    >>> rain = fs.FunctionSource(lambda x, y, t: x * y + t)
    >>> float(np.round(rain.load(space, 1.0).sum(), 12))
    1.25
    >>> fs.FunctionSource(lambda x, y, t: x - 0.5).load(space, 2.0)
    Traceback (most recent call last):
    ...
    femsand.errors.InputError: source function is negative (min ...) at t=2; sources must be >= 0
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
    """No material added (what ``source=None`` means).

    Examples
    --------
    >>> import femsand as fs
    >>> from femsand.mesh.p1 import p1_space
    >>> space = p1_space(fs.Domain.disk(1.0, h=0.25).mesh)
    >>> bool(fs.NoSource().load(space, 0.0).any())
    False
    """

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

    Parameters
    ----------
    obj : Source, callable, number, list or tuple of these, or None

    Returns
    -------
    Source

    Raises
    ------
    InputError
        For anything else (a string, a boolean, ...).

    Examples
    --------
    >>> import femsand as fs
    >>> from femsand.inputs.sources import as_source
    >>> as_source(0.5), as_source(None)
    (UniformSource(0.5), NoSource())
    >>> as_source([fs.PointSource((0, 0), 1.0), 0.1])
    PointSource(center=(0.0, 0.0), rate=1.0) + UniformSource(0.1)
    >>> as_source("sand")
    Traceback (most recent call last):
    ...
    femsand.errors.InputError: cannot use 'sand' as a source: ...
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
    r"""Load of weighted Dirac masses: :math:`F_i = \sum_j c_j \phi_i(x_j)`.

    Parameters
    ----------
    space : P1Space
    pts : ndarray, shape (P, 2)
        Positions ``x_j``.
    weights : ndarray, shape (P,)
        Masses ``c_j``.
    what : str
        Name of the source, for the error message.
    allow_outside : bool
        Drop masses outside the mesh (else they are an error); all of them outside is
        always an error.

    Returns
    -------
    ndarray, shape (N,)

    Raises
    ------
    InputError
        For a mass outside the domain (see ``allow_outside``).

    Examples
    --------
    >>> import numpy as np
    >>> import femsand as fs
    >>> from femsand.mesh.p1 import p1_space
    >>> from femsand.inputs.sources import dirac_load
    >>> space = p1_space(fs.Domain.disk(1.0, h=0.25).mesh)
    >>> F = dirac_load(space, np.array([[0.0, 0.0], [2.0, 0.0]]), np.array([1.0, 3.0]),
    ...                "two masses", allow_outside=True)
    >>> float(np.round(F.sum(), 12))
    1.0
    """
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
