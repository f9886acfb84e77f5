r"""Supports steeper than the angle of repose: the general model of Prigozhin.

Where the support is steeper than ``k`` the admissible set depends on the solution (a
quasi-variational inequality):

* the surface never lies below the support, :math:`h \ge h_0`;
* the slope is bounded by ``k`` only where sand lies, :math:`|\nabla h| \le k` where
  :math:`h > h_0`;
* on a bare steep face (:math:`h = h_0`, :math:`|\nabla h_0| > k`) grains run down
  without stopping, along the steepest descent of the support.

Discretisation (P1, one implicit step, :mod:`femsand.models.projection_step`). A node
that is not on the open boundary is *eligible*: it may be **bare**. A bare node is held
at ``h0``, and whatever reaches it during the step (its source, the sand it held, the
flux of its triangles) is its *absorbed* volume: it runs down the support's descending
edges (each lower neighbour gets a share in proportion to the P1 two-point flux of
:math:`-\nabla h_0` through the dual facet of the edge), through further bare nodes, to
the first node that is not bare, which receives it as a load of the same step
(:meth:`SteepSupport.route`). The nodes of the triangles steeper than ``k`` are bare at
the start of a run; elsewhere a node becomes bare when a step's answer would put it
below the support: P1's constant flux on a triangle that a pile's contact line crosses
draws on the triangle's bare corner, on any support that is not flat.

A triangle is bounded by ``k`` unless it has a bare node, or is steeper than ``k`` and
has a node on the open boundary: such a triangle holds the contact line of a pile on
the support, which P1 cannot resolve, and it is bounded by :math:`|\nabla h_0|_T + k`
(:attr:`SteepSupport.relaxed`), which the support meets with room to spare: a pile may
lean on it at any slope up to ``k`` of its own, and no multiplier appears where no sand
moves.  A pile above a bare node spills onto it once its thickness rises by ``k`` over
the triangle.

The bare set is found in every step, starting from the previous step's: a bare node a
pile reaches is covered (:func:`reached`), and so is a bare node without a lower
neighbour that sand reaches (it could not pass it on); a node that would lie below the
support becomes bare, and so does one that nothing supports from below
(:func:`spilled`).

The flux on a bare face is the routed volume: an edge ``i -> j`` that carries the
volume ``f`` during the step contributes :math:`f (x_j - x_i) / \tau` to
:math:`\int q\,dx` (volume times displacement per unit time), shared by the triangles
on the edge in proportion to their areas.  Elsewhere the flux is the multiplier of the
slope constraint, as in the convex model.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from femsand.mesh.p1 import P1Space

__all__ = ["SteepSupport", "reached", "spilled"]


class SteepSupport:
    """What the step needs to know about a support for its bare nodes: the steep
    triangles, the relaxed bounds and the routes that absorbed sand takes down the
    support (built on first use: a support with no steep triangle needs them only
    where a pile's contact line makes a node bare).

    Parameters
    ----------
    space : P1Space
    h0 : ndarray (N,)
        The support.
    k : ndarray (T,)
        Tangent of the angle of repose per triangle.
    open_mask : ndarray of bool (N,)
        Nodes of the open boundary.

    Attributes
    ----------
    steep : ndarray of bool (T,)
        Triangles with :math:`|\\nabla h_0| \\ge k` (relative margin 1e-6: a face at
        the critical slope holds no sand either unless a pile leans on it).
    relaxed : ndarray (T,)
        :math:`|\\nabla h_0| + k`: the slope bound of a triangle with a bare node (and
        of a steep one with an open node).
    eligible : ndarray of bool (N,)
        Nodes that may be bare: those not on the open boundary.
    routable : ndarray of bool (N,)
        Eligible nodes with a lower edge neighbour: sand they absorb runs on.  (A bare
        node without one, on a flat top, is only held where it would dig: what reaches
        it covers it.)
    faces : ndarray of bool (N,)
        Routable nodes of steep triangles: bare at the start of a run.
    edges : ndarray of int (2, E)
        Mesh edges (the facets of the mesh), ``length`` their lengths.
    """

    def __init__(self, space: P1Space, h0: np.ndarray, k: np.ndarray, open_mask: np.ndarray):
        from femsand.analysis.diagnostics import slope

        mesh = space.mesh
        self.space, self.h0, self.nnodes = space, h0, mesh.p.shape[1]
        s0 = slope(space, h0)
        self.steep = s0 >= k * (1.0 - 1e-6)
        self.relaxed = s0 + k
        self.edges = e = mesh.facets
        self.length = np.hypot(*(mesh.p[:, e[1]] - mesh.p[:, e[0]]))
        lower = np.zeros(self.nnodes, dtype=bool)
        drop = h0[e[0]] - h0[e[1]]
        lower[e[0][drop > 0]] = True
        lower[e[1][drop < 0]] = True
        self.eligible = ~open_mask
        self.routable = lower & ~open_mask
        steep_node = np.zeros(self.nnodes, dtype=bool)
        steep_node[mesh.t[:, self.steep].ravel()] = True
        self.faces = steep_node & self.routable

    @cached_property
    def _routing(self):
        """``(src, dst, share, edge, edge_weight, descent)``: the routes of every
        routable node (:func:`_routes`), the mesh edge of each, the sharing of an edge
        flux among its triangles and the nodes by decreasing support height."""
        space, n, edges = self.space, self.nnodes, self.edges
        src, dst, share = _routes(space, self.h0, self.routable)
        lo, hi = np.minimum(edges[0], edges[1]), np.maximum(edges[0], edges[1])
        keys = lo.astype(np.int64) * n + hi
        order = np.argsort(keys)
        rk = np.minimum(src, dst).astype(np.int64) * n + np.maximum(src, dst)
        eid = order[np.searchsorted(keys[order], rk)]
        f2t, area = space.mesh.f2t, space.area
        rows, cols = [], []
        for side in (0, 1):
            ok = f2t[side] >= 0
            rows.append(f2t[side][ok])
            cols.append(np.flatnonzero(ok))
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        tot = np.bincount(cols, weights=area[rows], minlength=edges.shape[1])
        W = sp.csr_matrix((1.0 / tot[cols], (rows, cols)), shape=(area.size, edges.shape[1]))
        return src, dst, share, eid, W, np.argsort(-self.h0, kind="stable")

    def route(self, bare: np.ndarray, absorbed: np.ndarray):
        """Run the absorbed volume of the bare nodes down the support.

        Solves :math:`x = a + P_{BB} x` for the throughput ``x`` of the bare nodes
        (``P`` the routing shares; every route descends, so with the bare nodes
        numbered by decreasing support height ``I - P_BB`` is unit lower triangular
        and the solve is one forward substitution), and returns the volume delivered
        to every node that is not bare, shape (N,), the volume carried by every route,
        shape (R,), and the throughput, shape (N,) (a bare node that is not routable
        passes nothing on).
        """
        n = self.nnodes
        a = np.where(bare, absorbed, 0.0)
        if not bare.any() or not np.any(a):
            return np.zeros(n), None, np.zeros(n)
        src, dst, share, _, _, descent = self._routing
        on = bare[src]
        src, dst, w = src[on], dst[on], share[on]
        carried = np.zeros(on.size)
        idx = descent[bare[descent]]
        pos = np.full(n, -1)
        pos[idx] = np.arange(idx.size)
        inner = bare[dst]
        strict = sp.csr_matrix(
            (-w[inner], (pos[dst[inner]], pos[src[inner]])), shape=(idx.size, idx.size)
        )
        x = spla.spsolve_triangular(strict, a[idx], lower=True, unit_diagonal=True)
        through = np.zeros(n)
        through[idx] = x
        flow = w * through[src]
        delivered = np.bincount(dst[~inner], weights=flow[~inner], minlength=n).astype(float)
        carried[np.flatnonzero(on)] = flow
        return delivered, carried, through

    def flux(self, carried: np.ndarray, dt: float) -> np.ndarray:
        """Per-triangle flux (T, 2) of the routed volumes ``carried`` over a step ``dt``."""
        src, dst, _, edge, W, _ = self._routing
        p = self.space.mesh.p
        d = p[:, dst] - p[:, src]  # displacement of every route
        mom = np.zeros((self.edges.shape[1], 2))
        np.add.at(mom, edge, (carried * d).T)
        return W @ mom / dt


def _routes(space: P1Space, h0: np.ndarray, start: np.ndarray):
    """Routes ``(src, dst, share)`` of the absorbed volume of the nodes ``start``.

    A node sends its sand to its lower edge neighbours in proportion to the two-point
    flux of the P1 stiffness (cotangent) weights, :math:`-K_{ij} (h_{0,i} - h_{0,j})`:
    the drop of the edge times the length of the dual facet over it divided by the edge
    length, which approximates the flux of :math:`-\nabla h_0` through the facet.  A
    point source on the apex of a cone thus spreads evenly in angle (within 8 % per
    octant on the tested meshes, against 25-40 % for shares by slope alone).  Edges with
    a non-positive weight (opposite angles summing to more than pi) fall back to their
    slope.
    """
    mesh = space.mesh
    p, e = mesh.p, mesh.facets
    n = p.shape[1]
    drop = h0[e[0]] - h0[e[1]]
    a = np.where(drop > 0, e[0], e[1])
    b = np.where(drop > 0, e[1], e[0])
    A = sp.diags(space.area)
    K = (space.Gx.T @ A @ space.Gx + space.Gy.T @ A @ space.Gy).tocsr()
    kij = -np.asarray(K[e[0], e[1]]).ravel()
    length = np.hypot(*(p[:, e[1]] - p[:, e[0]]))
    w = np.where(kij > 0, kij, 1e-3 / length) * np.abs(drop)
    use = (drop != 0) & start[a]
    src, dst, w = a[use], b[use], w[use]
    total = np.bincount(src, weights=w, minlength=n)
    return src, dst, w / total[src]


def reached(
    ss: SteepSupport, k_node: np.ndarray, bare: np.ndarray, h: np.ndarray, h0: np.ndarray, eps
) -> np.ndarray:
    r"""The bare nodes a pile reaches in the surface ``h``: they are covered.

    A bare node next to a node ``j`` with sand (thickness above ``eps``) that lies no
    higher on the support is reached when ``h_j`` stands above its support: a pile
    climbs a face from below or from the side; sand above a bare node runs over it.
    Beyond, up the support, the pile's level is carried over bare nodes as
    :math:`e_i = \max_j (e_j - k L_{ij})` (a surface descending at the critical slope,
    which under-estimates a pile that rises towards a face), and a bare node with
    :math:`e_i > h_{0,i} + \varepsilon` is reached too.  ``k_node`` is the smallest ``k``
    of the triangles at each node.
    """
    near = np.flatnonzero(bare[ss.edges[0]] | bare[ss.edges[1]])
    a, b = ss.edges[:, near]
    L = ss.length[near]
    sanded = ~bare & (h - h0 > eps)
    level = np.full(h.size, -np.inf)
    for i, j in ((a, b), (b, a)):
        near = bare[i] & sanded[j] & (h0[j] <= h0[i])
        np.maximum.at(level, i[near], h[j[near]])
    out = bare & (level > h0 + eps)
    # carry the level on over bare nodes, descending at the critical slope
    for _ in range(h.size):
        grew = False
        for i, j in ((a, b), (b, a)):
            go = bare[i] & out[j] & (h0[j] <= h0[i])
            cand = level[j[go]] - k_node[i[go]] * L[go]
            better = cand > level[i[go]]
            if better.any():
                np.maximum.at(level, i[go][better], cand[better])
                grew = True
        now = bare & (level > h0 + eps)
        if not grew:  # a level that grew may reach further even if the set did not
            return now
        out = now
    return out


def spilled(
    ss: SteepSupport,
    k_node: np.ndarray,
    held: np.ndarray,
    candidates: np.ndarray,
    h: np.ndarray,
    h0: np.ndarray,
) -> np.ndarray:
    r"""The nodes among ``candidates`` whose sand spills onto the held nodes below them:
    a node ``j`` none of whose lower neighbours on the support carries sand (all are
    held), and that stands higher than :math:`k L_{ij}` above the support of one of
    them, :math:`h_j - h_{0,i} > k L_{ij}`, holds sand that nothing supports from
    below: it would have to stand steeper than ``k`` over the edge (the triangle between
    them bounds the slope only by :attr:`SteepSupport.relaxed`).  Such a node becomes
    bare, and the test is carried on up the support from it (shape (N,) of bool).
    """
    e, L = ss.edges, ss.length
    held = held.copy()
    out = np.zeros(h.size, dtype=bool)
    for _ in range(h.size):
        supported = np.zeros(h.size, dtype=bool)
        over = np.zeros(h.size, dtype=bool)
        for i, j in ((e[0], e[1]), (e[1], e[0])):
            below = h0[i] < h0[j]
            supported[j[below & ~held[i]]] = True
            go = below & held[i] & candidates[j]
            over[j[go][h[j[go]] - h0[i[go]] > k_node[j[go]] * L[go] * (1.0 + 1e-9)]] = True
        new = over & ~supported & ~out
        if not new.any():
            return out
        out |= new
        held |= new
    return out
