"""Radial profiles of axisymmetric piles and their tails (the BCRE model's curved foot)."""

from __future__ import annotations

import numpy as np

from femsand.mesh.domain import Domain

__all__ = ["radial_profile", "radial_l2_error", "tail_length"]


def radial_profile(domain: Domain, u: np.ndarray, r: np.ndarray, center=(0.0, 0.0)) -> np.ndarray:
    """Azimuthal mean of the P1 field ``u`` at radii ``r`` (exact P1 evaluation on rays
    spread over the angles the domain covers)."""
    from femsand.mesh.p1 import locate_points

    r = np.asarray(r, dtype=float)
    p = domain.mesh.p
    ang = np.arctan2(p[1] - center[1], p[0] - center[0])
    lo, hi = ang.min(), ang.max()
    th = lo + (hi - lo) * (np.arange(16) + 0.5) / 16
    pts = np.column_stack(
        (
            (center[0] + np.outer(r, np.cos(th))).ravel(),
            (center[1] + np.outer(r, np.sin(th))).ravel(),
        )
    )
    tri, bary = locate_points(domain.mesh, pts)
    vals = np.where(tri >= 0, (u[domain.mesh.t[:, np.maximum(tri, 0)]].T * bary).sum(1), np.nan)
    return np.nanmean(vals.reshape(r.size, th.size), axis=1)


def radial_l2_error(
    domain: Domain, u: np.ndarray, r_ref: np.ndarray, u_ref: np.ndarray, center=(0.0, 0.0)
) -> float:
    r"""Relative :math:`L^2(\Omega)` distance of the nodal field ``u`` to the radial
    profile ``u_ref(r_ref)``: :math:`\|u - I u_{ref}\|_M / \|I u_{ref}\|_M`, with
    ``I`` the P1 interpolation and ``M`` the consistent mass matrix."""
    from femsand.mesh.p1 import p1_space

    M = p1_space(domain.mesh).M
    p = domain.mesh.p
    ref = np.interp(np.hypot(p[0] - center[0], p[1] - center[1]), r_ref, u_ref)
    e = u - ref
    return float(np.sqrt(e @ (M @ e) / (ref @ (M @ ref))))


def tail_length(
    r: np.ndarray, h: np.ndarray, level: float = 1e-3, band: tuple[float, float] = (0.3, 0.7)
) -> tuple[float, float, float]:
    """Tail of a pile profile: the front minus the foot of the straight flank.

    Parameters
    ----------
    r, h : ndarray
        A radial profile (``r`` increasing), e.g. from :func:`radial_profile`.
    level : float
        The front is where ``h`` falls below ``level`` times the apex height.
    band : (float, float)
        The straight flank is fitted (least squares, a line in ``r``) where
        ``band[0] H < h < band[1] H``; its zero is the foot.

    Returns
    -------
    tail, front, foot : float
    """
    r, h = np.asarray(r, dtype=float), np.asarray(h, dtype=float)
    H = float(np.nanmax(h))
    sel = (h > band[0] * H) & (h < band[1] * H)
    slope, icpt = np.polyfit(r[sel], h[sel], 1)
    foot = -icpt / slope
    above = np.nonzero(h > level * H)[0]
    i = above[-1]
    if i + 1 < r.size:  # interpolate the crossing
        front = r[i] + (h[i] - level * H) / (h[i] - h[i + 1]) * (r[i + 1] - r[i])
    else:
        front = r[i]
    return float(front - foot), float(front), float(foot)
