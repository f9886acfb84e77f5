"""P1 building blocks on triangle meshes: element geometry, gradients, mass and stiffness.

All functions are vectorised over triangles; nothing here loops over nodes or elements.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree
from skfem import Basis, ElementTriP1, MeshTri

__all__ = ["P1Space", "triangle_geometry", "p1_space", "locate_points"]


@dataclass(frozen=True)
class P1Space:
    """Geometry and operators of the P1 space on one triangle mesh.

    The matrices and the scikit-fem basis are built on first use only: the variational
    model with the lumped mass needs neither ``M``, ``K`` nor ``basis``, which on a
    1M-triangle mesh saves about 0.5 GB.

    Attributes
    ----------
    mesh : skfem.MeshTri
    area : ndarray, shape (T,)
        Triangle areas.
    dphi : ndarray, shape (T, 3, 2)
        Gradient of the three hat functions on each triangle.
    Gx, Gy : scipy.sparse.csr_matrix, shape (T, N)
        ``(Gx @ u)[T]`` and ``(Gy @ u)[T]`` are the components of the (constant)
        gradient of the P1 function with nodal values ``u`` on triangle ``T``.

    Examples
    --------
    >>> import numpy as np
    >>> from skfem import MeshTri
    >>> from femsand.mesh.p1 import p1_space
    >>> space = p1_space(MeshTri().refined(2))
    >>> x, y = space.mesh.p
    >>> space.gradient(2 * x - y)[0].tolist()
    [2.0, -1.0]
    >>> round(space.integrate(x + y), 12), round(float(space.M.sum()), 12)
    (1.0, 1.0)
    """

    mesh: MeshTri
    area: np.ndarray
    dphi: np.ndarray
    Gx: sp.csr_matrix
    Gy: sp.csr_matrix

    @property
    def nnodes(self) -> int:
        """Number of nodes ``N`` (the P1 degrees of freedom)."""
        return self.mesh.p.shape[1]

    @cached_property
    def basis(self) -> Basis:
        """scikit-fem basis of the P1 element (for user forms and quadrature)."""
        return Basis(self.mesh, ElementTriP1())

    def _assemble(self, local: np.ndarray) -> sp.csr_matrix:
        t = self.mesh.t
        rows = np.repeat(t.T, 3, axis=1).ravel()
        cols = np.tile(t.T, (1, 3)).ravel()
        return sp.csr_matrix((local.ravel(), (rows, cols)), shape=(self.nnodes,) * 2)

    @cached_property
    def M(self) -> sp.csr_matrix:
        r"""Consistent mass matrix :math:`M_{ij} = \int_\Omega \phi_i \phi_j\,dx`,
        element by element ``area / 12 (1 + delta_ij)``."""
        local = (self.area / 12.0)[:, None, None] * (np.ones((3, 3)) + np.eye(3))
        return self._assemble(local)

    @cached_property
    def K(self) -> sp.csr_matrix:
        r"""Stiffness matrix :math:`K_{ij} = \int_\Omega \nabla\phi_i \cdot \nabla\phi_j\,dx`
        (``K = G^T A G``), element by element ``area dphi_i . dphi_j``."""
        local = self.area[:, None, None] * np.einsum("tid,tjd->tij", self.dphi, self.dphi)
        return self._assemble(local)

    @cached_property
    def node_triangles(self) -> sp.csr_matrix:
        """Incidence of the nodes (rows) and the triangles holding them (columns)."""
        t = self.mesh.t
        T = t.shape[1]
        ones = np.ones(3 * T, dtype=np.int8)
        return sp.csr_matrix((ones, (t.ravel(), np.tile(np.arange(T), 3))), shape=(self.nnodes, T))

    def triangles_at(self, nodes: np.ndarray) -> np.ndarray:
        """The triangles with a node in ``nodes`` (indices, sorted): the rows of
        :attr:`node_triangles` gathered without sparse slicing, so that the cost
        scales with the nodes asked for, not with the mesh."""
        A = self.node_triangles
        lo = A.indptr[nodes]
        cnt = A.indptr[nodes + 1] - lo
        start = np.repeat(lo - (np.cumsum(cnt) - cnt), cnt)
        return np.unique(A.indices[start + np.arange(start.size)])

    def layers(self, nodes: np.ndarray, n: int) -> np.ndarray:
        """``nodes`` and every node within ``n`` layers of triangles of them (sorted
        indices; each layer adds the nodes of the triangles that touch the set)."""
        out = np.unique(nodes)
        for _ in range(n):
            out = np.unique(self.mesh.t[:, self.triangles_at(out)])
        return out

    def gradient_blocks(
        self, tris: np.ndarray, free: np.ndarray, held: np.ndarray
    ) -> tuple[sp.csr_matrix, sp.csr_matrix, sp.csr_matrix, sp.csr_matrix]:
        """Rows ``tris`` of ``Gx`` and ``Gy`` split by columns into the nodes ``free``
        and the nodes ``held`` (numbered in the order given): ``(Gx_free, Gy_free,
        Gx_held, Gy_held)``, built from the hat-function gradients of the triangles
        (nodes of a triangle in neither set are left out).  The same matrices as
        ``Gx[tris][:, free]`` etc., without the sparse slicing, whose fixed cost
        dominates on small patches."""
        n = self.nnodes
        t = self.mesh.t[:, tris].T
        g = self.dphi[tris]
        out = []
        for nodes in (free, held):
            pos = np.full(n, -1, dtype=np.int64)
            pos[nodes] = np.arange(nodes.size)
            col = pos[t]
            keep = col >= 0
            indptr = np.zeros(tris.size + 1, dtype=np.int64)
            np.cumsum(keep.sum(axis=1), out=indptr[1:])
            idx = col[keep]
            shape = (tris.size, nodes.size)
            out.append([sp.csr_matrix((g[:, :, d][keep], idx, indptr), shape) for d in (0, 1)])
        (gxf, gyf), (gxh, gyh) = out
        return gxf, gyf, gxh, gyh

    def gradient(self, u: np.ndarray) -> np.ndarray:
        """Per-triangle gradient of the P1 function ``u``, shape (T, 2)."""
        return np.column_stack((self.Gx @ u, self.Gy @ u))

    def slope(self, u: np.ndarray) -> np.ndarray:
        """``|grad u|`` on every triangle, shape (T,)."""
        g = self.gradient(u)
        return np.hypot(g[:, 0], g[:, 1])

    def integrate(self, u: np.ndarray) -> float:
        r"""Exact integral :math:`\int_\Omega u\,dx` of a P1 function."""
        return float(self.area @ u[self.mesh.t].mean(axis=0))

    def node_volumes(self) -> np.ndarray:
        """Lumped mass: ``int phi_i dx`` for every node ``i``."""
        return np.bincount(
            self.mesh.t.ravel(), weights=np.tile(self.area / 3.0, 3), minlength=self.nnodes
        )


def triangle_geometry(p: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed areas and hat-function gradients of every triangle.

    Parameters
    ----------
    p : ndarray, shape (2, N)
        Node coordinates.
    t : ndarray, shape (3, T)
        Triangle connectivity.

    Returns
    -------
    signed_area : ndarray, shape (T,)
        Positive for counter-clockwise triangles.
    dphi : ndarray, shape (T, 3, 2)
        Gradients of the barycentric coordinates.
    """
    d1 = p[:, t[1]] - p[:, t[0]]
    d2 = p[:, t[2]] - p[:, t[0]]
    det = d1[0] * d2[1] - d1[1] * d2[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        g1 = np.column_stack((d2[1], -d2[0])) / det[:, None]
        g2 = np.column_stack((-d1[1], d1[0])) / det[:, None]
        dphi = np.stack((-(g1 + g2), g1, g2), axis=1)
    return 0.5 * det, dphi


def p1_space(mesh: MeshTri) -> P1Space:
    """The P1 geometry and gradient operators of ``mesh`` (see :class:`P1Space`)."""
    signed, dphi = triangle_geometry(mesh.p, mesh.t)
    area = np.abs(signed)
    ntri, nnode = mesh.t.shape[1], mesh.p.shape[1]
    rows = np.repeat(np.arange(ntri), 3)
    cols = mesh.t.T.ravel()
    Gx = sp.csr_matrix((dphi[:, :, 0].ravel(), (rows, cols)), shape=(ntri, nnode))
    Gy = sp.csr_matrix((dphi[:, :, 1].ravel(), (rows, cols)), shape=(ntri, nnode))
    return P1Space(mesh=mesh, area=area, dphi=dphi, Gx=Gx, Gy=Gy)


def locate_points(mesh: MeshTri, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Find the triangle containing each point and its barycentric coordinates.

    Parameters
    ----------
    mesh : skfem.MeshTri
    xy : ndarray, shape (P, 2)

    Returns
    -------
    tri : ndarray of int, shape (P,)
        Containing triangle, ``-1`` for points outside the mesh.
    bary : ndarray, shape (P, 3)
        Barycentric coordinates in ``tri`` (undefined where ``tri == -1``).
    """
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    p, t = mesh.p, mesh.t
    located = getattr(mesh, "_femsand_centroid_tree", None)
    if located is None:  # built once per mesh: moving sources locate every step
        c = p[:, t].mean(axis=1)  # (2, T) centroids
        # no point of a triangle is farther from its centroid than its farthest vertex
        reach = float(np.sqrt(((p[:, t] - c[:, None, :]) ** 2).sum(axis=0)).max())
        located = (cKDTree(c.T), reach)
        object.__setattr__(mesh, "_femsand_centroid_tree", located)
    tree, reach = located
    ntri = t.shape[1]
    tri = np.full(len(xy), -1, dtype=np.int64)
    bary = np.zeros((len(xy), 3))
    tol = 1e-12

    def barycentric(cand: np.ndarray, pts: np.ndarray) -> np.ndarray:
        a = np.moveaxis(p[:, t[0, cand]], 0, -1)
        d1 = np.moveaxis(p[:, t[1, cand]], 0, -1) - a
        d2 = np.moveaxis(p[:, t[2, cand]], 0, -1) - a
        r = pts - a
        det = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
        l1 = (r[..., 0] * d2[..., 1] - r[..., 1] * d2[..., 0]) / det
        l2 = (d1[..., 0] * r[..., 1] - d1[..., 1] * r[..., 0]) / det
        return np.stack((1.0 - l1 - l2, l1, l2), axis=-1)

    nnear = min(12, ntri)
    dist, cand = tree.query(xy, k=nnear)
    # the tree reports ntri for neighbours it could not find (distances overflowing to
    # inf far from the mesh); any real triangle then fails the inside test below
    cand = np.minimum(cand.reshape(len(xy), nnear), ntri - 1)
    lam = barycentric(cand.T, xy[None, :, :])  # (nnear, P, 3)
    inside = (lam >= -tol).all(axis=-1)
    found = inside.any(axis=0)
    first = inside.argmax(axis=0)
    idx = np.nonzero(found)[0]
    tri[idx] = cand[idx, first[idx]]
    bary[idx] = lam[first[idx], idx]
    # the rest (sliver neighbourhoods, points outside or on the boundary): every
    # triangle whose centroid is within ``reach`` of the point, the first one (lowest
    # index) containing it; in chunks of points to bound the candidate lists.  Points
    # farther than ``reach`` from every centroid are outside.
    near0 = np.reshape(dist, (len(xy), nnear))[:, 0]
    rest = np.nonzero(~found & (near0 <= reach * (1.0 + 1e-9)))[0]
    for chunk in np.array_split(rest, max(1, -(-rest.size // 256))):
        near = tree.query_ball_point(xy[chunk], r=reach * (1.0 + 1e-9) + 1e-300)
        count = np.fromiter((len(c) for c in near), dtype=np.int64, count=chunk.size)
        if not count.any():
            continue
        cand = np.concatenate([np.asarray(c, dtype=np.int64) for c in near])
        owner = np.repeat(np.arange(chunk.size), count)
        lam = barycentric(cand, xy[chunk][owner])  # (C, 3)
        ok = (lam >= -tol).all(axis=-1)
        best = np.full(chunk.size, ntri, dtype=np.int64)
        np.minimum.at(best, owner[ok], cand[ok])
        hit = best < ntri
        tri[chunk[hit]] = best[hit]
        sel = ok & (cand == best[owner])
        bary[chunk[owner[sel]]] = lam[sel]
    return tri, bary
