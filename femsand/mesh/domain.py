"""Computational domains: a triangle mesh with its boundary split into open and wall parts.

``Gamma1`` (*open*) is where grains leave freely (``h = h0`` there); ``Gamma2`` (*wall*)
is impermeable (``m dh/dn = 0``).  Every boundary facet belongs to exactly one of them.
"""

from __future__ import annotations

import contextlib
import io
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from skfem import MeshTri

from femsand.errors import BoundaryError, InputError, MeshError
from femsand.mesh.p1 import triangle_geometry

#: What ``open=`` and ``wall=`` accept: ``"all"``, ``"rest"``, a boundary-group name or
#: names, a predicate ``f(x, y) -> bool`` on facet midpoints, or facet indices.
BoundarySpec = str | Iterable[str] | Callable | np.ndarray | None

_OPEN_KEY, _WALL_KEY = "femsand:open", "femsand:wall"


@dataclass(frozen=True)
class BoundaryPart:
    """One named group of boundary facets, with its total length."""

    name: str
    facets: np.ndarray
    length: float


class Domain:
    """A triangle mesh whose boundary is split into an open part and a wall part.

    Parameters
    ----------
    mesh : skfem.MeshTri
        Linear triangle mesh.  Named boundary groups (``mesh.boundaries``) can be
        referred to by name in ``open`` and ``wall``.
    open, wall : str, list of str, callable, array of int, optional
        The open boundary ``Gamma1`` and the walls ``Gamma2``.  Each accepts a group
        name or names, ``"all"``, ``"rest"`` (every boundary facet not in the other
        part), a predicate ``f(x, y)`` evaluated on facet midpoints (arrays), or an
        array of boundary-facet indices.  If only one is given the other is
        ``"rest"``; if neither is given, the groups ``"open"`` / ``"wall"`` of the mesh
        are used when present, else the whole boundary is open.

    Raises
    ------
    MeshError
        If the mesh is not a valid linear triangle mesh.
    BoundaryError
        If a group name is unknown, or a boundary facet ends up in neither part or
        in both.

    Notes
    -----
    A node shared by an open and a wall facet is a Dirichlet node: the open part wins.
    """

    def __init__(self, mesh: MeshTri, open: BoundarySpec = None, wall: BoundarySpec = None):
        if not isinstance(mesh, MeshTri) or type(mesh).__name__ != "MeshTri1":
            raise MeshError(
                f"Domain needs a linear triangle mesh (skfem.MeshTri), got {type(mesh).__name__}"
            )
        _check_mesh(mesh)
        self.mesh: MeshTri = mesh
        groups = {k: np.asarray(v) for k, v in (mesh.boundaries or {}).items()}
        bfacets = mesh.boundary_facets()
        if open is None and wall is None:
            if "open" in groups or "wall" in groups:
                open, wall = (
                    ("open" if "open" in groups else "rest"),
                    ("wall" if "wall" in groups else "rest"),
                )
            else:
                open = "all"
        if open is None:
            open = "rest"
        if wall is None:
            wall = "rest"
        if _is_rest(open) and _is_rest(wall):
            raise BoundaryError("open and wall cannot both be 'rest'")
        is_bnd = np.zeros(mesh.facets.shape[1], dtype=bool)
        is_bnd[bfacets] = True
        if _is_rest(open):
            wall_f = self._resolve(wall, "wall", groups, bfacets, is_bnd)
            open_f = np.setdiff1d(bfacets, wall_f)
        elif _is_rest(wall):
            open_f = self._resolve(open, "open", groups, bfacets, is_bnd)
            wall_f = np.setdiff1d(bfacets, open_f)
        else:
            open_f = self._resolve(open, "open", groups, bfacets, is_bnd)
            wall_f = self._resolve(wall, "wall", groups, bfacets, is_bnd)
        both = np.intersect1d(open_f, wall_f)
        if both.size:
            x, y = self.facet_midpoints(both[:1])[:, 0]
            raise BoundaryError(
                f"{both.size} boundary facet(s) are in both the open and the wall part "
                f"(first at x={x:.6g}, y={y:.6g})"
            )
        neither = np.setdiff1d(bfacets, np.union1d(open_f, wall_f))
        if neither.size:
            x, y = self.facet_midpoints(neither[:1])[:, 0]
            raise BoundaryError(
                f"{neither.size} boundary facet(s) are in neither the open nor the wall part "
                f"(first at x={x:.6g}, y={y:.6g}); give open= or wall= as 'rest' to "
                "assign the remaining boundary"
            )
        self.open_facets: np.ndarray = open_f.astype(np.int64)
        self.wall_facets: np.ndarray = wall_f.astype(np.int64)
        self.groups: dict[str, np.ndarray] = {
            k: v for k, v in groups.items() if not k.startswith("femsand:")
        }

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_file(
        cls, path: str | os.PathLike, open: BoundarySpec = "open", wall: BoundarySpec = "wall"
    ) -> Domain:
        """Read a triangle mesh with named boundary groups (gmsh MSH 2.2 / 4.1, or any
        format meshio reads).

        Parameters
        ----------
        path : path-like
            Mesh file.  In gmsh files the boundary groups are named physical curves.
        open, wall : see :class:`Domain`
            Defaults: the groups named ``"open"`` and ``"wall"``.  If the file has no
            ``"wall"`` group and ``wall`` is left at its default, the rest of the
            boundary is taken as wall (an all-open mesh then loads as all open).
        """
        import meshio
        from skfem.io.meshio import from_meshio

        path = Path(path)
        if not path.is_file():
            raise MeshError(f"mesh file not found: {path}")
        try:
            with contextlib.redirect_stdout(io.StringIO()):  # meshio's gmsh reader prints
                m = meshio.read(path)
        except (Exception, SystemExit) as exc:  # meshio raises many types, even SystemExit
            raise MeshError(f"cannot read mesh file {path}: {exc}") from exc
        kinds = {c.type for c in m.cells}
        if "triangle" not in kinds:
            raise MeshError(
                f"{path} has no linear triangles (cell types found: {sorted(kinds)}); "
                "femsand needs a 2D mesh of 3-node triangles"
            )
        bad = kinds - {"triangle", "line", "vertex"}
        if bad:
            raise MeshError(
                f"{path} contains cells femsand cannot use: {sorted(bad)}; "
                "only 3-node triangles (and boundary lines) are supported"
            )
        try:
            mesh = from_meshio(m, force_meshio_type="triangle")
        except Exception as exc:
            raise MeshError(f"cannot convert {path} to a triangle mesh: {exc}") from exc
        groups = mesh.boundaries or {}
        if wall == "wall" and "wall" not in groups and open != "rest":
            wall = "rest"
        return cls(mesh, open=open, wall=wall)

    @classmethod
    def disk(
        cls,
        radius: float = 1.0,
        h: float = 0.05,
        center: tuple[float, float] = (0.0, 0.0),
        open: BoundarySpec = None,
        wall: BoundarySpec = None,
        points=(),
    ) -> Domain:
        """Unstructured mesh of a disk (generated with gmsh), whole boundary open unless
        ``open`` or ``wall`` says otherwise.

        The boundary group is named ``"circle"``.  ``points`` (pairs ``(x, y)`` strictly
        inside the disk) become nodes of the mesh: the apex of a conical support, say,
        whose P1 interpolant is otherwise cut off inside a triangle.
        """
        _check_size(radius, "radius")
        _check_size(h, "h")
        pts = np.asarray(points, dtype=float).reshape(-1, 2) if len(points) else np.zeros((0, 2))
        c = np.asarray(center, dtype=float)
        if not (np.isfinite(pts).all() and (np.hypot(*(pts - c).T) < radius).all()):
            raise InputError(f"points must lie strictly inside the disk, got {points!r}")
        from femsand.mesh.shapes import disk_mesh

        return cls(disk_mesh(radius, h, center, [tuple(q) for q in pts]), open=open, wall=wall)

    @classmethod
    def rectangle(
        cls,
        lower: tuple[float, float] = (0.0, 0.0),
        upper: tuple[float, float] = (1.0, 1.0),
        h: float = 0.05,
        open: BoundarySpec = None,
        wall: BoundarySpec = None,
    ) -> Domain:
        """Unstructured mesh of the rectangle ``lower``-``upper`` (generated with gmsh);
        whole boundary open unless ``open`` or ``wall`` says otherwise.

        The four sides are the boundary groups ``"left"``, ``"right"``, ``"bottom"``
        and ``"top"``, so e.g. ``open="top"`` gives a bin with three walls.
        """
        (x0, y0), (x1, y1) = lower, upper
        _check_size(x1 - x0, "rectangle width upper[0] - lower[0]")
        _check_size(y1 - y0, "rectangle height upper[1] - lower[1]")
        _check_size(h, "h")
        from femsand.mesh.shapes import rectangle_mesh

        return cls(rectangle_mesh((x0, y0), (x1, y1), h), open=open, wall=wall)

    # ------------------------------------------------------------------ derived data
    def refined(self, times: int = 1) -> Domain:
        """Uniformly refined copy (each triangle split in four); boundary parts are kept."""
        if int(times) != times or times < 0:
            raise ValueError(f"refined(times) needs a non-negative integer, got {times!r}")
        groups = dict(self.groups)
        groups[_OPEN_KEY], groups[_WALL_KEY] = self.open_facets, self.wall_facets
        mesh = MeshTri(self.mesh.p, self.mesh.t, _boundaries=groups)
        for _ in range(int(times)):
            mesh = mesh.refined()
        return Domain(mesh, open=_OPEN_KEY, wall=_WALL_KEY)

    @property
    def open_nodes(self) -> np.ndarray:
        """Nodes on the open boundary (Dirichlet nodes, including open/wall corners)."""
        return np.unique(self.mesh.facets[:, self.open_facets])

    @property
    def nnodes(self) -> int:
        return self.mesh.p.shape[1]

    @property
    def ntriangles(self) -> int:
        return self.mesh.t.shape[1]

    @property
    def mesh_size(self) -> float:
        """Mean edge length."""
        p, e = self.mesh.p, self.mesh.facets
        return float(np.linalg.norm(p[:, e[0]] - p[:, e[1]], axis=0).mean())

    @property
    def area(self) -> float:
        signed, _ = triangle_geometry(self.mesh.p, self.mesh.t)
        return float(np.abs(signed).sum())

    def facet_midpoints(self, facets: np.ndarray) -> np.ndarray:
        """Midpoints of the given facets, shape (2, F)."""
        f = self.mesh.facets[:, facets]
        return 0.5 * (self.mesh.p[:, f[0]] + self.mesh.p[:, f[1]])

    def facet_lengths(self, facets: np.ndarray) -> np.ndarray:
        f = self.mesh.facets[:, facets]
        return np.linalg.norm(self.mesh.p[:, f[0]] - self.mesh.p[:, f[1]], axis=0)

    def parts(self) -> list[BoundaryPart]:
        """The open part, the wall part and every named group of the mesh."""
        out = [
            BoundaryPart(
                "open (Gamma1)", self.open_facets, float(self.facet_lengths(self.open_facets).sum())
            ),
            BoundaryPart(
                "wall (Gamma2)", self.wall_facets, float(self.facet_lengths(self.wall_facets).sum())
            ),
        ]
        for name, f in sorted(self.groups.items()):
            out.append(BoundaryPart(name, f, float(self.facet_lengths(f).sum())))
        return out

    def smallest_angle(self) -> float:
        """Smallest interior angle of all triangles, in degrees."""
        p, t = self.mesh.p, self.mesh.t
        angles = []
        for i in range(3):
            a = p[:, t[(i + 1) % 3]] - p[:, t[i]]
            b = p[:, t[(i + 2) % 3]] - p[:, t[i]]
            cosang = (a * b).sum(0) / (np.linalg.norm(a, axis=0) * np.linalg.norm(b, axis=0))
            angles.append(np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))))
        return float(np.min(angles))

    def boundary_tags(self) -> np.ndarray:
        """Per-node tag: 0 interior, 1 open boundary (Dirichlet), 2 wall only."""
        tag = np.zeros(self.nnodes, dtype=np.int8)
        tag[np.unique(self.mesh.facets[:, self.wall_facets])] = 2
        tag[self.open_nodes] = 1
        return tag

    def summary(self) -> str:
        """Human-readable description (what ``femsand info`` prints)."""
        lines = [
            f"nodes: {self.nnodes}",
            f"triangles: {self.ntriangles}",
            f"area: {self.area:.6g}",
            f"mean edge length: {self.mesh_size:.4g}",
            f"smallest angle: {self.smallest_angle():.2f} deg",
            "boundary parts:",
        ]
        for part in self.parts():
            lines.append(
                f"  {part.name:<16s} {part.facets.size:7d} facets   length {part.length:.6g}"
            )
        return "\n".join(lines)

    def __repr__(self) -> str:
        return (
            f"Domain({self.nnodes} nodes, {self.ntriangles} triangles, "
            f"{self.open_facets.size} open / {self.wall_facets.size} wall facets)"
        )

    # ------------------------------------------------------------------ helpers
    def _resolve(
        self, spec: BoundarySpec, what: str, groups: dict, bfacets: np.ndarray, is_bnd: np.ndarray
    ) -> np.ndarray:
        if isinstance(spec, str):
            if spec == "all":
                return bfacets.copy()
            spec = [spec]
        if callable(spec):
            x, y = self.facet_midpoints(bfacets)
            mask = np.asarray(spec(x, y))
            if mask.shape != bfacets.shape:
                raise BoundaryError(
                    f"the {what} predicate must return one boolean per facet midpoint "
                    f"(shape {bfacets.shape}), got shape {mask.shape}"
                )
            return bfacets[mask.astype(bool)]
        spec = list(spec) if not isinstance(spec, np.ndarray) else spec
        if len(spec) and all(isinstance(s, str) for s in spec):
            missing = [s for s in spec if s not in groups]
            if missing:
                have = sorted(k for k in groups if not k.startswith("femsand:"))
                raise BoundaryError(
                    f"unknown boundary group(s) {missing} for the {what} part; the mesh has "
                    f"{have if have else 'no named boundary groups'}"
                    + ("" if have else " (gmsh physical groups must be named to be read)")
                )
            return np.unique(np.concatenate([np.asarray(groups[s]) for s in spec]))
        idx = np.asarray(spec)
        if idx.size == 0:
            return np.zeros(0, dtype=np.int64)
        if idx.dtype.kind not in "iu":
            raise BoundaryError(
                f"{what}= must be 'all', 'rest', group name(s), a predicate f(x, y) or an "
                f"integer array of facet indices; got an array of dtype {idx.dtype}"
            )
        if idx.min() < 0 or idx.max() >= is_bnd.size or not is_bnd[idx].all():
            raise BoundaryError(f"{what}= lists facet indices that are not boundary facets")
        return np.unique(idx)


def _is_rest(spec: BoundarySpec) -> bool:
    return isinstance(spec, str) and spec == "rest"


def _check_size(value: float, name: str) -> None:
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def _check_mesh(mesh: MeshTri) -> None:
    p, t = mesh.p, mesh.t
    if p.shape[0] != 2:
        raise MeshError(f"mesh nodes must be 2D, got {p.shape[0]} coordinates")
    if not np.isfinite(p).all():
        raise MeshError("mesh node coordinates contain NaN or inf")
    if t.shape[0] != 3 or t.shape[1] == 0:
        raise MeshError(f"mesh needs 3-node triangles, got connectivity of shape {t.shape}")
    if t.min() < 0 or t.max() >= p.shape[1]:
        raise MeshError(
            f"triangle connectivity refers to node {int(t.max())} but the mesh "
            f"has {p.shape[1]} nodes"
        )
    unused = p.shape[1] - np.unique(t).size
    if unused:
        raise MeshError(
            f"{unused} node(s) belong to no triangle; remove them "
            "(skfem: mesh.remove_unused_nodes())"
        )
    edges = np.sort(np.hstack((t[[0, 1]], t[[1, 2]], t[[2, 0]])), axis=0)
    _, count = np.unique(edges, axis=1, return_counts=True)
    if (count > 2).any():
        raise MeshError(
            f"{int((count > 2).sum())} edge(s) are shared by more than two "
            "triangles (non-manifold mesh)"
        )
    signed, _ = triangle_geometry(p, t)
    scale = max(np.ptp(p[0]), np.ptp(p[1])) ** 2
    bad = np.abs(signed) <= 1e-14 * scale
    if bad.any():
        i = int(np.nonzero(bad)[0][0])
        raise MeshError(f"{bad.sum()} degenerate (zero-area) triangle(s), first is triangle {i}")


def open_part_weights(domain: Domain) -> dict[str, np.ndarray]:
    """Per-node weights that split the open boundary into its named parts.

    Every named boundary group with facets in the open part is one part; open facets
    in no named group form the part ``"open"``.  A node shared by several parts is
    split equally between them, so the parts add up to the whole outflow.
    """
    mesh = domain.mesh
    n = mesh.p.shape[1]
    open_f = domain.open_facets
    parts: dict[str, np.ndarray] = {}
    covered = np.zeros(0, dtype=np.int64)
    for name, facets in sorted(domain.groups.items()):
        f = np.intersect1d(facets, open_f)
        if f.size:
            parts[name] = np.unique(mesh.facets[:, f])
            covered = np.union1d(covered, f)
    rest = np.setdiff1d(open_f, covered)
    if rest.size or not parts:
        parts["open"] = np.unique(mesh.facets[:, rest])
    count = np.zeros(n)
    for nodes in parts.values():
        count[nodes] += 1
    weights = {}
    for name, nodes in parts.items():
        w = np.zeros(n)
        w[nodes] = 1.0 / count[nodes]
        weights[name] = w
    return weights
