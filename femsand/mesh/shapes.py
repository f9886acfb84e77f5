"""Built-in unstructured meshes generated with gmsh (disk, rectangle)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from skfem import MeshTri

if TYPE_CHECKING:  # femsand.mesh.domain imports this module
    from femsand.mesh.domain import Domain

__all__ = ["disk_mesh", "rectangle_mesh", "quarter_disk_mesh", "quarter_disk"]


def _generate(build, h: float | None) -> MeshTri:
    """Run gmsh on the geometry made by ``build(gmsh)`` and return a MeshTri with the
    named boundary groups that ``build`` returned as ``{name: [curve tags]}``.

    ``h`` sets a uniform size; with ``h=None`` the sizes are whatever ``build`` set up
    (e.g. a background size field)."""
    import gmsh

    owner = not gmsh.isInitialized()
    if owner:
        gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("femsand")
        curves = build(gmsh)
        gmsh.model.occ.synchronize()
        if h is not None:
            gmsh.option.setNumber("Mesh.MeshSizeMax", h)
            gmsh.option.setNumber("Mesh.MeshSizeMin", 0.5 * h)
        gmsh.option.setNumber("Mesh.Algorithm", 6)
        gmsh.model.mesh.generate(2)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
        index[tags.astype(np.int64)] = np.arange(tags.size)
        p = coords.reshape(-1, 3)[:, :2].T.copy()
        etypes, _, enodes = gmsh.model.mesh.getElements(2)
        tri = [index[n.astype(np.int64)].reshape(-1, 3) for et, n in zip(etypes, enodes) if et == 2]
        t = np.vstack(tri).T
        lines = {}
        for name, tags_ in curves.items():
            segs = []
            for c in tags_:
                ets, _, ens = gmsh.model.mesh.getElements(1, c)
                segs += [
                    index[n.astype(np.int64)].reshape(-1, 2) for et, n in zip(ets, ens) if et == 1
                ]
            lines[name] = np.vstack(segs)
    finally:
        gmsh.model.remove()
        if owner:
            gmsh.finalize()
    # drop nodes not used by triangles (gmsh's geometry points are used anyway)
    used = np.unique(t)
    remap = np.full(p.shape[1], -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    mesh = MeshTri(np.ascontiguousarray(p[:, used]), np.ascontiguousarray(remap[t]))
    return mesh.with_boundaries(_facets_of_lines(mesh, {k: remap[v] for k, v in lines.items()}))


def _facets_of_lines(mesh: MeshTri, lines: dict) -> dict:
    """Map node-pair segments to facet indices of ``mesh``."""
    f = np.sort(mesh.facets, axis=0)
    n = mesh.p.shape[1]
    key = f[0].astype(np.int64) * n + f[1]
    order = np.argsort(key)
    out = {}
    for name, seg in lines.items():
        s = np.sort(seg, axis=1)
        k = s[:, 0] * n + s[:, 1]
        pos = np.searchsorted(key[order], k)
        out[name] = np.sort(order[pos])
    return out


def disk_mesh(radius: float, h: float, center=(0.0, 0.0), points=()) -> MeshTri:
    """Unstructured triangle mesh of a disk, boundary group ``"circle"``; the interior
    ``points`` are nodes of the mesh (e.g. the apex of a support)."""

    def build(gmsh):
        surf = gmsh.model.occ.addDisk(center[0], center[1], 0.0, radius, radius)
        tags = [gmsh.model.occ.addPoint(float(x), float(y), 0.0) for x, y in points]
        gmsh.model.occ.synchronize()
        if tags:
            gmsh.model.mesh.embed(0, tags, 2, surf)
        return {"circle": [c for _, c in gmsh.model.getEntities(1)]}

    return _generate(build, h)


def rectangle_mesh(lower, upper, h: float) -> MeshTri:
    """Unstructured triangle mesh of a rectangle, groups left/right/bottom/top."""
    (x0, y0), (x1, y1) = lower, upper

    def build(gmsh):
        occ = gmsh.model.occ
        p = [
            occ.addPoint(x0, y0, 0),
            occ.addPoint(x1, y0, 0),
            occ.addPoint(x1, y1, 0),
            occ.addPoint(x0, y1, 0),
        ]
        c = [
            occ.addLine(p[0], p[1]),
            occ.addLine(p[1], p[2]),
            occ.addLine(p[2], p[3]),
            occ.addLine(p[3], p[0]),
        ]
        occ.addPlaneSurface([occ.addCurveLoop(c)])
        return {"bottom": [c[0]], "right": [c[1]], "top": [c[2]], "left": [c[3]]}

    return _generate(build, h)


def quarter_disk_mesh(
    radius: float, h: float, h_center: float, r_center: float, r_pile: float, h_outer: float
) -> MeshTri:
    """Graded mesh of the quarter disc ``x, y >= 0, r <= radius``: groups ``"open"``
    (the arc) and ``"wall"`` (the two straight edges); sizes as in
    :func:`quarter_disk`."""

    def build(gmsh):
        occ = gmsh.model.occ
        o, a, b = occ.addPoint(0, 0, 0), occ.addPoint(radius, 0, 0), occ.addPoint(0, radius, 0)
        bottom, arc, left = occ.addLine(o, a), occ.addCircleArc(a, o, b), occ.addLine(b, o)
        occ.addPlaneSurface([occ.addCurveLoop([bottom, arc, left])])
        occ.synchronize()
        fld = gmsh.model.mesh.field
        dist = fld.add("Distance")
        fld.setNumbers(dist, "PointsList", [o])
        inner = fld.add("Threshold")
        fld.setNumber(inner, "InField", dist)
        fld.setNumber(inner, "SizeMin", h_center)
        fld.setNumber(inner, "SizeMax", h)
        fld.setNumber(inner, "DistMin", r_center)
        fld.setNumber(inner, "DistMax", r_center + 4.0 * max(h - h_center, 0.0) + 1e-9)
        outer = fld.add("Threshold")
        fld.setNumber(outer, "InField", dist)
        fld.setNumber(outer, "SizeMin", h)
        fld.setNumber(outer, "SizeMax", h_outer)
        fld.setNumber(outer, "DistMin", min(r_pile, radius))
        fld.setNumber(outer, "DistMax", radius + 1e-9)
        both = fld.add("Min")
        fld.setNumbers(both, "FieldsList", [inner, outer] if h_outer >= h else [inner])
        fld.setAsBackgroundMesh(both)
        for opt in (
            "Mesh.MeshSizeFromPoints",
            "Mesh.MeshSizeFromCurvature",
            "Mesh.MeshSizeExtendFromBoundary",
        ):
            gmsh.option.setNumber(opt, 0)
        return {"open": [arc], "wall": [bottom, left]}

    mesh = _generate(build, None)
    p = mesh.p.copy()
    p[np.abs(p) < 1e-14 * radius] = 0.0  # exact symmetry planes
    return MeshTri(p, mesh.t, _boundaries=dict(mesh.boundaries))


def quarter_disk(
    radius: float = 1.5,
    h: float = 0.03,
    *,
    h_center: float | None = None,
    r_center: float = 0.1,
    r_pile: float | None = None,
    h_outer: float | None = None,
) -> Domain:
    r"""Graded unstructured mesh of the quarter disc :math:`x, y \ge 0, r \le R` (gmsh).

    The straight edges ``x = 0`` and ``y = 0`` are walls (boundary group ``"wall"``), the
    arc is open (group ``"open"``).  For a problem symmetric in ``x`` and ``y`` (a source
    and support symmetric about both axes) this is exactly the full disc, four times
    cheaper: the symmetry planes carry no flux.  A source centred at the origin keeps
    only its quarter inside the domain, so e.g. ``DiskSource((0, 0), a, rate=Q)`` feeds
    ``Q / 4`` here, which is a pile of the full-disc rate ``Q``.

    Parameters
    ----------
    radius : float
        Disc radius ``R``.
    h : float
        Mesh size in the pile region ``r_center < r < r_pile``.
    h_center : float, optional
        Size at the origin, within ``r_center`` (default ``h / 3``), growing linearly to
        ``h`` over the next ``4 (h - h_center)`` in ``r``.
    r_pile : float, optional
        Radius beyond which the size grows linearly to ``h_outer`` at ``R``
        (default: ``R``, no coarsening).
    h_outer : float, optional
        Size at the arc (default ``h``).
    """
    from femsand.inputs.fields import real_parameter
    from femsand.mesh.domain import Domain

    for name, v in (("radius", radius), ("h", h), ("r_center", r_center)):
        real_parameter(v, name, positive=True)
    hc = h / 3.0 if h_center is None else real_parameter(h_center, "h_center", positive=True)
    rp = radius if r_pile is None else real_parameter(r_pile, "r_pile", positive=True)
    ho = h if h_outer is None else real_parameter(h_outer, "h_outer", positive=True)
    mesh = quarter_disk_mesh(radius, h, hc, r_center, rp, ho)
    return Domain(mesh, open="open", wall="wall")
