"""Diagnostics: volumes, mass balance, slope excess, error norms."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from femsand.mesh.p1 import P1Space

__all__ = [
    "volume",
    "slope",
    "max_slope_ratio",
    "balance_error",
    "error_norms",
    "ring_mean_radial_flux",
    "open_boundary_flux",
]


def volume(space: P1Space, thickness: np.ndarray) -> float:
    r"""Volume :math:`\int_\Omega (h - h_0)\,dx` of the P1 thickness field (exact).

    Examples
    --------
    >>> import numpy as np
    >>> from skfem import MeshTri
    >>> from femsand.mesh.p1 import p1_space
    >>> from femsand.analysis import diagnostics
    >>> space = p1_space(MeshTri().refined(2))
    >>> x, y = space.mesh.p
    >>> round(diagnostics.volume(space, x), 12)
    0.5
    """
    return space.integrate(thickness)


def slope(space: P1Space, h: np.ndarray) -> np.ndarray:
    """``|grad h|`` on every triangle, shape (T,).

    Examples
    --------
    >>> import numpy as np
    >>> from skfem import MeshTri
    >>> from femsand.mesh.p1 import p1_space
    >>> from femsand.analysis import diagnostics
    >>> space = p1_space(MeshTri().refined(2))
    >>> x, y = space.mesh.p
    >>> np.allclose(diagnostics.slope(space, 3 * x + 4 * y), 5.0)
    True
    """
    return space.slope(h)


def max_slope_ratio(space: P1Space, h: np.ndarray, k: np.ndarray) -> float:
    """``max_T |grad h|_T / k_T``: at most 1 for an admissible surface.

    Examples
    --------
    >>> import numpy as np
    >>> from skfem import MeshTri
    >>> from femsand.mesh.p1 import p1_space
    >>> from femsand.analysis import diagnostics
    >>> space = p1_space(MeshTri().refined(2))
    >>> x, y = space.mesh.p
    >>> k = np.full(space.mesh.t.shape[1], 10.0)
    >>> round(diagnostics.max_slope_ratio(space, 3 * x + 4 * y, k), 12)
    0.5
    """
    return float(np.max(slope(space, h) / k))


def balance_error(volume: ArrayLike, inflow: ArrayLike, outflow: ArrayLike) -> np.ndarray:
    """Relative mass-balance error ``|V - (I - O)| / max(I, V, tiny)`` at each time.

    Examples
    --------
    >>> from femsand.analysis.diagnostics import balance_error
    >>> balance_error([0.0, 0.5, 0.75], [0.0, 1.0, 2.0], [0.0, 0.5, 1.0]).tolist()
    [0.0, 0.0, 0.125]
    """
    volume, inflow, outflow = map(np.asarray, (volume, inflow, outflow))
    scale = np.maximum(np.maximum(np.abs(inflow), np.abs(volume)), 1e-300)
    return np.abs(volume - (inflow - outflow)) / scale


def error_norms(space: P1Space, u: np.ndarray, exact: np.ndarray) -> dict[str, float]:
    """L1, L2 (P1 mass-matrix) and max nodal norms of ``u - exact`` (nodal arrays).

    Examples
    --------
    A constant error 0.1 on the unit square has all three norms 0.1:

    >>> import numpy as np
    >>> from skfem import MeshTri
    >>> from femsand.mesh.p1 import p1_space
    >>> from femsand.analysis import diagnostics
    >>> space = p1_space(MeshTri().refined(2))
    >>> x, y = space.mesh.p
    >>> norms = diagnostics.error_norms(space, x + 0.1, x)
    >>> {name: round(value, 12) for name, value in norms.items()}
    {'L1': 0.1, 'L2': 0.1, 'Linf': 0.1}
    """
    e = u - exact
    return {
        "L1": space.integrate(np.abs(e)),
        "L2": float(np.sqrt(max(e @ (space.M @ e), 0.0))),
        "Linf": float(np.max(np.abs(e))),
    }


def ring_mean_radial_flux(
    space: P1Space, flux: np.ndarray, edges: np.ndarray, center=(0.0, 0.0)
) -> np.ndarray:
    r"""Area means of the radial flux :math:`q \cdot \hat r` over the rings
    ``edges[i] < r < edges[i+1]`` (triangles assigned by their centroid).

    The per-triangle flux of the variational model is not unique where a whole
    region is critical (one multiplier per triangle, one balance per node); its means
    over fixed regions converge, and this is the measure to compare with the exact
    flux of axisymmetric solutions.

    Examples
    --------
    A flux of unit length pointing away from the centre ``(0.5, 0.5)`` of the unit
    square:

    >>> import numpy as np
    >>> from skfem import MeshTri
    >>> from femsand.mesh.p1 import p1_space
    >>> from femsand.analysis import diagnostics
    >>> space = p1_space(MeshTri().refined(2))
    >>> x, y = space.mesh.p
    >>> c = space.mesh.p[:, space.mesh.t].mean(axis=1).T - 0.5
    >>> q = c / np.linalg.norm(c, axis=1)[:, None]
    >>> rings = diagnostics.ring_mean_radial_flux(space, q, np.array([0.0, 0.25, 0.5]),
    ...                                           center=(0.5, 0.5))
    >>> rings.round(12).tolist()
    [1.0, 1.0]
    """
    mesh = space.mesh
    x, y = mesh.p[:, mesh.t].mean(axis=1)
    dx, dy = x - center[0], y - center[1]
    r = np.hypot(dx, dy)
    qr = (flux[:, 0] * dx + flux[:, 1] * dy) / np.maximum(r, 1e-300)
    ring = np.searchsorted(edges, r) - 1
    ok = (ring >= 0) & (ring < len(edges) - 1)
    area = np.bincount(ring[ok], weights=space.area[ok], minlength=len(edges) - 1)
    total = np.bincount(ring[ok], weights=(space.area * qr)[ok], minlength=len(edges) - 1)
    return total / np.maximum(area, 1e-300)


def open_boundary_flux(domain, flux: np.ndarray) -> float:
    r"""Rate at which the per-triangle flux ``q`` leaves through the open boundary,
    :math:`\int_{\Gamma_1} q \cdot n \, ds` (``q`` of the triangle on each open facet).

    Independent of the reaction-based outflow the models record: the two agree as the
    mesh is refined (first order or better on the steady disc table).

    Examples
    --------
    A uniform flux ``q = (1, 0)`` through the unit square open on its right side
    only leaves at rate 1 (the length of that side):

    >>> import numpy as np
    >>> from skfem import MeshTri
    >>> import femsand as fs
    >>> from femsand.analysis.diagnostics import open_boundary_flux
    >>> dom = fs.Domain(MeshTri().refined(2), open=lambda x, y: x > 1 - 1e-9)
    >>> q = np.tile([1.0, 0.0], (dom.ntriangles, 1))
    >>> round(open_boundary_flux(dom, q), 12)
    1.0
    """
    mesh = domain.mesh
    f = domain.open_facets
    tri = mesh.f2t[0, f]
    a, b = mesh.facets[:, f]
    p = mesh.p
    d = p[:, b] - p[:, a]
    n = np.vstack((d[1], -d[0]))  # normal scaled by the facet length
    outward = ((0.5 * (p[:, a] + p[:, b]) - p[:, mesh.t[:, tri]].mean(axis=1)) * n).sum(0)
    n *= np.sign(outward)
    return float((np.asarray(flux)[tri] * n.T).sum())
