"""Computational domains: a triangle mesh with its boundary split into open and wall parts.

``Gamma1`` (*open*) is where grains leave freely (``h = h0`` there); ``Gamma2`` (*wall*)
is impermeable (``m dh/dn = 0``).  Every boundary facet belongs to exactly one of them.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from skfem import MeshTri

from femsand.errors import BoundaryError, InputError, MeshError
from femsand.mesh.p1 import triangle_geometry

__all__ = ["BoundarySpec", "BoundaryPart", "Domain", "open_part_weights"]

#: What ``open=`` and ``wall=`` accept: ``"all"``, ``"rest"``, a boundary-group name or
#: names, a predicate ``f(x, y) -> bool`` on facet midpoints, or facet indices.
BoundarySpec = str | Iterable[str] | Callable | np.ndarray | None

_OPEN_KEY, _WALL_KEY = "femsand:open", "femsand:wall"


@dataclass(frozen=True)
class BoundaryPart:
    """One named group of boundary facets, with its total length.

    Attributes
    ----------
    name : str
        ``"open (Gamma1)"``, ``"wall (Gamma2)"`` or the name of a boundary group.
    facets : ndarray of int
        Facet indices (columns of ``mesh.facets``).
    length : float
        Total length of the facets.

    Examples
    --------
    >>> import femsand as fs
    >>> bin_ = fs.Domain.rectangle((0, 0), (2, 1), h=0.25, open="top")
    >>> [(part.name, round(part.length, 12)) for part in bin_.parts()[:2]]
    [('open (Gamma1)', 2.0), ('wall (Gamma2)', 4.0)]
    """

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

    Attributes
    ----------
    parent : Domain or None
        The domain this one was made from by one uniform refinement
        (:meth:`refined`; a chain for several), None for any other domain.  Each
        triangle of the parent is split into four of this mesh, so P1 functions on the
        parent are P1 functions here: the variational model's ``start="nested"``
        solves on the chain.

    Notes
    -----
    A node shared by an open and a wall facet is a Dirichlet node: the open part wins.

    Examples
    --------
    The unit square of scikit-fem refined twice, open at the top (``y = 1``) and walled
    elsewhere:

    >>> from skfem import MeshTri
    >>> import femsand as fs
    >>> dom = fs.Domain(MeshTri().refined(2), open=lambda x, y: y > 1 - 1e-9)
    >>> dom
    Domain(25 nodes, 32 triangles, 4 open / 12 wall facets)
    >>> dom.area
    1.0
    >>> [(part.name, part.length) for part in dom.parts()]
    [('open (Gamma1)', 1.0), ('wall (Gamma2)', 3.0)]

    Without ``open`` or ``wall`` the whole boundary is open; a name the mesh does
    not have is an error:

    >>> fs.Domain(MeshTri()).wall_facets.size
    0
    >>> fs.Domain(MeshTri(), wall="left")
    Traceback (most recent call last):
    ...
    femsand.errors.BoundaryError: unknown boundary group(s) ['left'] for the wall part; ...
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
        self.parent: Domain | None = None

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

        Returns
        -------
        Domain

        Raises
        ------
        MeshError
            If the file cannot be read or holds no 3-node triangles, or cells of
            other kinds (quadrilaterals, tetrahedra, quadratic triangles).
        BoundaryError
            As :class:`Domain`, e.g. for a group name the file does not have.

        Examples
        --------
        The bundled bin ``[0, 2] x [0, 1]``, open at the top:

        >>> import femsand as fs
        >>> bin_ = fs.Domain.from_file(fs.bundled_mesh("bin"))
        >>> bin_
        Domain(997 nodes, 1872 triangles, 40 open / 80 wall facets)
        >>> round(bin_.area, 12), sorted(bin_.groups)
        (2.0, ['open', 'wall'])
        """
        from skfem.io.meshio import from_meshio

        from femsand.mesh.reading import read_mesh_file

        path = Path(path)
        m = read_mesh_file(path)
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

        The boundary group is named ``"circle"``.

        Parameters
        ----------
        radius : float
            Radius, ``> 0``.
        h : float
            Mesh size (target edge length), ``> 0``.
        center : (float, float)
            Centre of the disk.
        open, wall : see :class:`Domain`
        points : sequence of (float, float)
            Points strictly inside the disk that become mesh nodes: the apex of a
            conical support, say, whose P1 interpolant is otherwise cut off inside a
            triangle.

        Returns
        -------
        Domain

        Raises
        ------
        InputError
            For a radius or mesh size that is not positive and finite, or a point
            not strictly inside the disk.

        Examples
        --------
        The mesh is an inscribed polygon, a little smaller than the disk; being a
        triangulation of a disk it satisfies Euler's formula ``V - E + T = 1``:

        >>> import numpy as np
        >>> import femsand as fs
        >>> dom = fs.Domain.disk(1.0, h=0.25)
        >>> bool(0.98 * np.pi < dom.area < np.pi)
        True
        >>> dom.nnodes - dom.mesh.facets.shape[1] + dom.ntriangles
        1
        >>> fs.Domain.disk(radius=-1.0)
        Traceback (most recent call last):
        ...
        femsand.errors.InputError: radius must be a positive finite number, got -1.0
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
    def quarter_disk(
        cls,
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

        Examples
        --------
        >>> import femsand as fs
        >>> dom = fs.Domain.quarter_disk(1.0, 0.2, h_center=0.07, r_center=0.06)
        >>> sorted(dom.groups), round(dom.area, 1)
        (['open', 'wall'], 0.8)
        """
        sizes = {"radius": radius, "h": h, "r_center": r_center}
        sizes.update(h_center=h / 3.0 if h_center is None else h_center)
        sizes.update(r_pile=radius if r_pile is None else r_pile)
        sizes.update(h_outer=h if h_outer is None else h_outer)
        for name, value in sizes.items():
            _check_size(value, name)
        from femsand.mesh.shapes import quarter_disk_mesh

        mesh = quarter_disk_mesh(
            radius, h, sizes["h_center"], r_center, sizes["r_pile"], sizes["h_outer"]
        )
        return cls(mesh, open="open", wall="wall")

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

        Parameters
        ----------
        lower, upper : (float, float)
            Lower left and upper right corners.
        h : float
            Mesh size (target edge length), ``> 0``.
        open, wall : see :class:`Domain`

        Returns
        -------
        Domain

        Raises
        ------
        InputError
            For an empty rectangle or a mesh size that is not positive and finite.

        Examples
        --------
        >>> import femsand as fs
        >>> bin_ = fs.Domain.rectangle((0, 0), (2, 1), h=0.25, open="top")
        >>> round(bin_.area, 12)
        2.0
        >>> float(bin_.facet_lengths(bin_.open_facets).sum())
        2.0
        """
        (x0, y0), (x1, y1) = lower, upper
        _check_size(x1 - x0, "rectangle width upper[0] - lower[0]")
        _check_size(y1 - y0, "rectangle height upper[1] - lower[1]")
        _check_size(h, "h")
        from femsand.mesh.shapes import rectangle_mesh

        return cls(rectangle_mesh((x0, y0), (x1, y1), h), open=open, wall=wall)

    # ------------------------------------------------------------------ derived data
    def refined(self, times: int = 1) -> Domain:
        """Uniformly refined copy (each triangle split in four); boundary parts are kept.

        Parameters
        ----------
        times : int
            Number of refinements, ``>= 0``.

        Returns
        -------
        Domain
            Its :attr:`parent` is the domain refined ``times - 1`` times (whose parent
            is the one refined ``times - 2`` times, ..., down to this one); with
            ``times=0`` a copy with this domain's parent.

        Raises
        ------
        InputError
            If ``times`` is not a non-negative integer.

        Examples
        --------
        >>> from skfem import MeshTri
        >>> import femsand as fs
        >>> dom = fs.Domain(MeshTri(), open=lambda x, y: y > 1 - 1e-9)
        >>> fine = dom.refined(2)
        >>> fine.ntriangles, fine.nnodes, fine.open_facets.size, fine.area
        (32, 25, 4, 1.0)
        >>> fine.parent.ntriangles, fine.parent.parent is dom
        (8, True)
        """
        if int(times) != times or times < 0:
            raise InputError(f"refined(times) needs a non-negative integer, got {times!r}")
        dom = self
        for _ in range(max(int(times), 1)):
            groups = dict(dom.groups)
            groups[_OPEN_KEY], groups[_WALL_KEY] = dom.open_facets, dom.wall_facets
            mesh = MeshTri(dom.mesh.p, dom.mesh.t, _boundaries=groups)
            if times:
                mesh = mesh.refined()
            child = Domain(mesh, open=_OPEN_KEY, wall=_WALL_KEY)
            child.parent = dom if times else self.parent
            dom = child
        return dom

    @property
    def open_nodes(self) -> np.ndarray:
        """Nodes on the open boundary (Dirichlet nodes, including open/wall corners).

        Examples
        --------
        >>> from skfem import MeshTri
        >>> import femsand as fs
        >>> dom = fs.Domain(MeshTri().refined(1), open=lambda x, y: y > 1 - 1e-9)
        >>> dom.mesh.p[:, dom.open_nodes].T.tolist()
        [[0.0, 1.0], [1.0, 1.0], [0.5, 1.0]]
        """
        return np.unique(self.mesh.facets[:, self.open_facets])

    @property
    def nnodes(self) -> int:
        """Number of mesh nodes (the P1 degrees of freedom of ``h``).

        Examples
        --------
        >>> from skfem import MeshTri
        >>> import femsand as fs
        >>> fs.Domain(MeshTri().refined(2)).nnodes
        25
        """
        return self.mesh.p.shape[1]

    @property
    def ntriangles(self) -> int:
        """Number of triangles.

        Examples
        --------
        >>> from skfem import MeshTri
        >>> import femsand as fs
        >>> fs.Domain(MeshTri().refined(2)).ntriangles
        32
        """
        return self.mesh.t.shape[1]

    @property
    def mesh_size(self) -> float:
        """Mean edge length.

        Examples
        --------
        The unit square cut by one diagonal: four edges of length 1 and one of
        length ``sqrt(2)``.

        >>> import numpy as np
        >>> from skfem import MeshTri
        >>> import femsand as fs
        >>> bool(np.isclose(fs.Domain(MeshTri()).mesh_size, (4 + np.sqrt(2)) / 5))
        True
        """
        p, e = self.mesh.p, self.mesh.facets
        return float(np.linalg.norm(p[:, e[0]] - p[:, e[1]], axis=0).mean())

    @property
    def area(self) -> float:
        """Area of the domain, the sum of the triangle areas.

        Examples
        --------
        >>> import femsand as fs
        >>> round(fs.Domain.rectangle((0, 0), (2, 1), h=0.25).area, 12)
        2.0
        """
        signed, _ = triangle_geometry(self.mesh.p, self.mesh.t)
        return float(np.abs(signed).sum())

    def facet_midpoints(self, facets: np.ndarray) -> np.ndarray:
        """Midpoints of the given facets, shape (2, F).

        Parameters
        ----------
        facets : array of int
            Facet indices (columns of ``mesh.facets``).

        Returns
        -------
        ndarray, shape (2, F)

        Examples
        --------
        >>> from skfem import MeshTri
        >>> import femsand as fs
        >>> dom = fs.Domain(MeshTri(), open=lambda x, y: y > 1 - 1e-9)
        >>> dom.facet_midpoints(dom.open_facets).T.tolist()
        [[0.5, 1.0]]
        """
        f = self.mesh.facets[:, facets]
        return 0.5 * (self.mesh.p[:, f[0]] + self.mesh.p[:, f[1]])

    def facet_lengths(self, facets: np.ndarray) -> np.ndarray:
        """Lengths of the given facets, shape (F,).

        Parameters
        ----------
        facets : array of int
            Facet indices (columns of ``mesh.facets``).

        Returns
        -------
        ndarray, shape (F,)

        Examples
        --------
        The open boundary of a disk is a polygon slightly shorter than the circle:

        >>> import numpy as np
        >>> import femsand as fs
        >>> dom = fs.Domain.disk(1.0, h=0.25)
        >>> bool(0.99 * 2 * np.pi < dom.facet_lengths(dom.open_facets).sum() < 2 * np.pi)
        True
        """
        f = self.mesh.facets[:, facets]
        return np.linalg.norm(self.mesh.p[:, f[0]] - self.mesh.p[:, f[1]], axis=0)

    def parts(self) -> list[BoundaryPart]:
        """The open part, the wall part and every named group of the mesh.

        Returns
        -------
        list of BoundaryPart

        Examples
        --------
        >>> import femsand as fs
        >>> bin_ = fs.Domain.rectangle((0, 0), (2, 1), h=0.25, open="top")
        >>> for part in bin_.parts():
        ...     print(f"{part.name:14s} length {part.length:.12g}")
        open (Gamma1)  length 2
        wall (Gamma2)  length 4
        bottom         length 2
        left           length 1
        right          length 1
        top            length 2
        """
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
        """Smallest interior angle of all triangles, in degrees.

        Examples
        --------
        >>> from skfem import MeshTri
        >>> import femsand as fs
        >>> round(fs.Domain(MeshTri()).smallest_angle(), 9)
        45.0
        """
        p, t = self.mesh.p, self.mesh.t
        angles = []
        for i in range(3):
            a = p[:, t[(i + 1) % 3]] - p[:, t[i]]
            b = p[:, t[(i + 2) % 3]] - p[:, t[i]]
            cosang = (a * b).sum(0) / (np.linalg.norm(a, axis=0) * np.linalg.norm(b, axis=0))
            angles.append(np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))))
        return float(np.min(angles))

    def boundary_tags(self) -> np.ndarray:
        """Per-node tag: 0 interior, 1 open boundary (Dirichlet), 2 wall only.

        Examples
        --------
        The corners of the open top belong to it:

        >>> import numpy as np
        >>> from skfem import MeshTri
        >>> import femsand as fs
        >>> dom = fs.Domain(MeshTri().refined(2), open=lambda x, y: y > 1 - 1e-9)
        >>> np.bincount(dom.boundary_tags()).tolist()
        [9, 5, 11]
        """
        tag = np.zeros(self.nnodes, dtype=np.int8)
        tag[np.unique(self.mesh.facets[:, self.wall_facets])] = 2
        tag[self.open_nodes] = 1
        return tag

    def summary(self) -> str:
        """Human-readable description (what ``femsand info`` prints).

        Examples
        --------
        >>> from skfem import MeshTri
        >>> import femsand as fs
        >>> print(fs.Domain(MeshTri().refined(2), wall=lambda x, y: x < 1e-9).summary())
        nodes: 25
        triangles: 32
        area: 1
        mean edge length: 0.2796
        smallest angle: 45.00 deg
        boundary parts:
          open (Gamma1)         12 facets   length 3
          wall (Gamma2)          4 facets   length 1
        """
        lines = [
            f"nodes: {self.nnodes}",
            f"triangles: {self.ntriangles}",
            f"area: {self.area:.6g}",
            f"mean edge length: {self.mesh_size:.4g}",
            f"smallest angle: {self.smallest_angle():.2f} deg",
            "boundary parts:",
        ]
        parts = self.parts()
        for i, part in enumerate(parts):
            if i == 2:
                lines.append("boundary groups of the mesh:")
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
        self,
        spec: str | Iterable[str] | Callable | np.ndarray,
        what: str,
        groups: dict,
        bfacets: np.ndarray,
        is_bnd: np.ndarray,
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
        raise InputError(f"{name} must be a positive finite number, got {value!r}")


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

    Parameters
    ----------
    domain : Domain

    Returns
    -------
    dict of str -> ndarray (N,)
        Weight of every node in every part; the weights add up to 1 on every open
        node and are 0 elsewhere.

    Examples
    --------
    A rectangle open on its left and right sides:

    >>> import femsand as fs
    >>> from femsand.mesh.domain import open_part_weights
    >>> dom = fs.Domain.rectangle((0, 0), (2, 1), h=0.25, open=["left", "right"])
    >>> weights = open_part_weights(dom)
    >>> sorted(weights)
    ['left', 'right']
    >>> bool(((weights["left"] + weights["right"])[dom.open_nodes] == 1.0).all())
    True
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
