"""Built-in unstructured meshes generated with gmsh (disk, rectangle, quarter disc); the
:class:`~femsand.mesh.domain.Domain` classmethods wrap them."""

from __future__ import annotations

import numpy as np
from skfem import MeshTri

__all__ = ["disk_mesh", "rectangle_mesh", "quarter_disk_mesh"]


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
