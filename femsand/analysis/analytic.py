r"""Exact solutions of the variational model, for tests and refinement studies.

All functions take numpy arrays of coordinates and return nodal heights above a flat
support ``h0 = 0`` (unless stated otherwise).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "cone_height",
    "cone",
    "cone_arrival_time",
    "table",
    "disc_table_flux",
    "disc_table_m",
    "closed_container",
    "distance_to_segments",
    "open_distance",
]


def cone_height(t: float, rate: float = 1.0, k: float = 1.0) -> float:
    r"""Apex height of the cone grown by a point source: :math:`\pi H^3 / (3k^2) = Q t`.

    The cone of slope ``k`` and height ``H`` holds the volume :math:`\pi H^3 / (3 k^2)`
    delivered by the source of rate ``Q`` until ``t``.

    Examples
    --------
    >>> import numpy as np
    >>> from femsand.analysis.analytic import cone_height
    >>> cone_height(1.0, rate=np.pi / 3)
    1.0
    >>> round(cone_height(8.0, rate=np.pi / 3), 12)
    2.0
    """
    return float(np.cbrt(3.0 * k**2 * rate * t / np.pi))


def cone(x, y, t: float, center=(0.0, 0.0), rate: float = 1.0, k: float = 1.0) -> np.ndarray:
    r"""Growing cone :math:`h = \max(0, H(t) - k|x - x_0|)` on a flat support
    (valid until the cone reaches the open boundary).

    ``H(t)`` is :func:`cone_height`.

    Examples
    --------
    >>> import numpy as np
    >>> from femsand.analysis.analytic import cone
    >>> cone(np.array([0.0, 0.2, 2.0]), np.zeros(3), t=1.0, rate=np.pi / 3).tolist()
    [1.0, 0.8, 0.0]
    """
    r = np.hypot(np.asarray(x) - center[0], np.asarray(y) - center[1])
    return np.maximum(0.0, cone_height(t, rate, k) - k * r)


def cone_arrival_time(distance: float, rate: float = 1.0, k: float = 1.0) -> float:
    r"""Time :math:`t^* = \pi k d^3 / (3 Q)` at which the cone foot reaches distance ``d``.

    Examples
    --------
    The foot is at ``H / k``:

    >>> from femsand.analysis.analytic import cone_arrival_time, cone_height
    >>> round(cone_height(cone_arrival_time(0.5, k=2.0), k=2.0) / 2.0, 12)
    0.5
    """
    return float(np.pi * k * distance**3 / (3.0 * rate))


def table(distance, t: float, intensity: float, k: float = 1.0) -> np.ndarray:
    r"""Uniform source on an open flat table: :math:`h = \min(w t, k d)`, ``d`` the
    distance to the open boundary (inside the domain, walls respected).

    Examples
    --------
    >>> import numpy as np
    >>> from femsand.analysis.analytic import table
    >>> table(np.array([0.1, 0.5]), t=1.0, intensity=0.3).tolist()
    [0.1, 0.3]
    """
    return np.minimum(intensity * t, k * np.asarray(distance))


def disc_table_flux(
    r, t: float, intensity: float, radius: float = 1.0, k: float = 1.0
) -> np.ndarray:
    r"""Flux magnitude on an open disc table under a uniform source:
    :math:`|q| = (w/2)(r^2 - r_0^2)/r` for :math:`r > r_0 = R - w t / k`, else 0.

    Examples
    --------
    At the rim the flux carries off everything that falls on the critical ring
    :math:`r_0 < r < R`: :math:`|q| \, 2 \pi R = w \pi (R^2 - r_0^2)`.  With
    ``w = 1``, ``t = 0.5`` and ``R = k = 1``, :math:`r_0 = 0.5`:

    >>> import numpy as np
    >>> from femsand.analysis.analytic import disc_table_flux
    >>> disc_table_flux(np.array([0.25, 1.0]), t=0.5, intensity=1.0).tolist()
    [0.0, 0.375]
    """
    r = np.asarray(r, dtype=float)
    r0 = max(radius - intensity * t / k, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = 0.5 * intensity * (r**2 - r0**2) / r
    return np.where(r > r0, q, 0.0)


def closed_container(
    x,
    y,
    t: float,
    area: float,
    center=(0.0, 0.0),
    rate: float = 1.0,
    k: float = 1.0,
    c0: float = 0.0,
) -> np.ndarray:
    r"""Walls only, floor covered: :math:`h = c(t) - k|x - x_0|` with
    :math:`dc/dt = Q / |\Omega|` (``c0`` is ``c`` at ``t = 0``).

    Examples
    --------
    >>> import numpy as np
    >>> from femsand.analysis.analytic import closed_container
    >>> closed_container(np.array([0.0, 0.5]), np.zeros(2), t=1.0, area=2.0).tolist()
    [0.5, 0.0]
    """
    r = np.hypot(np.asarray(x) - center[0], np.asarray(y) - center[1])
    return c0 + rate * t / area - k * r


def distance_to_segments(x, y, a: np.ndarray, b: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Euclidean distance from points ``(x, y)`` to the nearest of the segments ``a[i]-b[i]``
    (``a``, ``b`` of shape (S, 2)), vectorised in chunks of points.

    Examples
    --------
    >>> import numpy as np
    >>> from femsand.analysis.analytic import distance_to_segments
    >>> a, b = np.array([[0.0, 0.0]]), np.array([[1.0, 0.0]])
    >>> distance_to_segments(np.array([0.5, 2.0]), np.array([1.0, 0.0]), a, b).tolist()
    [1.0, 1.0]
    """
    pts = np.column_stack((np.ravel(x), np.ravel(y)))
    d = np.empty(len(pts))
    ab = b - a
    L2 = np.maximum((ab**2).sum(axis=1), 1e-300)
    for i in range(0, len(pts), chunk):
        p = pts[i : i + chunk, None, :]
        s = np.clip(((p - a) * ab).sum(axis=2) / L2, 0.0, 1.0)
        q = a + s[..., None] * ab
        d[i : i + chunk] = np.sqrt(((p - q) ** 2).sum(axis=2)).min(axis=1)
    return d.reshape(np.shape(x))


def open_distance(domain, x, y) -> np.ndarray:
    """Distance from ``(x, y)`` to the open boundary ``Gamma1`` of a femsand ``Domain``.

    This is the ``d`` of the table solution :func:`table` (walls are not targets, so
    they hold material up).  It is the Euclidean distance to the open facets, which is
    the distance inside the domain whenever the nearest open point is visible from
    ``(x, y)`` (convex domains, and the bundled L-shape and bin).

    Examples
    --------
    In a bin open at the top ``y = 1`` the walls do not count:

    >>> import numpy as np
    >>> import femsand as fs
    >>> from femsand.analysis.analytic import open_distance
    >>> bin_ = fs.Domain.rectangle((0, 0), (2, 1), h=0.25, open="top")
    >>> open_distance(bin_, np.array([0.1, 1.0]), np.array([0.25, 0.9])).round(12).tolist()
    [0.75, 0.1]
    """
    f = domain.mesh.facets[:, domain.open_facets]
    p = domain.mesh.p
    return distance_to_segments(x, y, p[:, f[0]].T, p[:, f[1]].T)


def disc_table_m(r, t: float, intensity: float, radius: float = 1.0, k: float = 1.0):
    r"""``m = |q| / k`` of :func:`disc_table_flux` (the flux magnitude per unit slope).

    Examples
    --------
    With ``k = 2`` the critical ring starts at :math:`r_0 = 1 - 0.5 / 2 = 0.75`:

    >>> import numpy as np
    >>> from femsand.analysis.analytic import disc_table_m
    >>> disc_table_m(np.array([1.0]), t=0.5, intensity=1.0, k=2.0).tolist()
    [0.109375]
    """
    return disc_table_flux(r, t, intensity, radius, k) / k


def pit_height(t: float, slope: float, rate: float = 1.0, k: float = 1.0) -> float:
    r"""Apex height of the pile a point source of rate ``Q`` builds at the bottom of a
    conical pit :math:`h_0 = s r` steeper than ``k`` (``s > k``), with no outflow:
    :math:`h = \max(h_0, H - k r)` holds :math:`\pi H^3 / (3 (s + k)^2) = Q t`."""
    return float(np.cbrt(3.0 * (slope + k) ** 2 * rate * t / np.pi))


def pit(x, y, t: float, slope: float, center=(0.0, 0.0), rate: float = 1.0, k: float = 1.0):
    r"""Surface :math:`h = \max(s r, H(t) - k r)` of :func:`pit_height` (support
    included)."""
    r = np.hypot(np.asarray(x) - center[0], np.asarray(y) - center[1])
    return np.maximum(slope * r, pit_height(t, slope, rate, k) - k * r)


def _hill_volume(H: float, slope: float, radius: float, k: float) -> float:
    """Volume of ``max(h0, (H - k r)^+) - h0`` on the hill ``h0 = s (R0 - r)^+``."""
    s, R0 = slope, radius
    r1 = H / k
    rs = min(max((s * R0 - H) / (s - k), 0.0), R0)
    pile = 2 * np.pi * ((H * r1**2 / 2 - k * r1**3 / 3) - (H * rs**2 / 2 - k * rs**3 / 3))
    hill = 2 * np.pi * s * ((R0 * R0**2 / 2 - R0**3 / 3) - (R0 * rs**2 / 2 - rs**3 / 3))
    return float(pile - hill)


def hill_height(t: float, slope: float, radius: float, rate: float = 1.0, k: float = 1.0):
    r"""Height ``H`` of the pile :math:`h = \max(h_0, (H - k r)^+)` that a point source
    of rate ``Q`` on the apex of the steep conical hill :math:`h_0 = s (R_0 - r)^+`
    (``s > k``) has built at time ``t``: the grains run down the bare face and stop at
    its foot, where the pile leans on the face up to the radius
    :math:`r^* = (s R_0 - H) / (s - k)`.  ``H`` solves ``V(H) = Q t`` (valid while
    :math:`k R_0 \le H \le s R_0`: the pile has passed the foot and not buried the apex).
    """
    from scipy.optimize import brentq

    V = rate * t
    lo, hi = k * radius, slope * radius
    if not _hill_volume(lo, slope, radius, k) <= V <= _hill_volume(hi, slope, radius, k):
        raise ValueError("the pile is outside the range of this solution (k R0 <= H <= s R0)")
    return float(brentq(lambda H: _hill_volume(H, slope, radius, k) - V, lo, hi, xtol=1e-14))


def hill(x, y, t: float, slope: float, radius: float, center=(0.0, 0.0), rate=1.0, k=1.0):
    r"""Surface :math:`h = \max(h_0, (H(t) - k r)^+)` of :func:`hill_height` (support
    included)."""
    r = np.hypot(np.asarray(x) - center[0], np.asarray(y) - center[1])
    h0 = slope * np.maximum(radius - r, 0.0)
    return np.maximum(h0, np.maximum(hill_height(t, slope, radius, rate, k) - k * r, 0.0))
