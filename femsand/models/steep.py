r"""Supports steeper than the angle of repose: the general model of Prigozhin.

Where the support is steeper than ``k`` the admissible set depends on the solution (a
quasi-variational inequality):

* the surface never lies below the support, :math:`h \ge h_0`;
* the slope is bounded by ``k`` only where sand lies, :math:`|\nabla h| \le k` where
  :math:`h > h_0`;
* on a bare steep face (:math:`h = h_0`, :math:`|\nabla h_0| > k`) grains run down
  without stopping, along the steepest descent of the support.

Discretisation (P1, one implicit step).  A node is *steep* when one of its triangles
is steeper than ``k``.  A steep node that is not on the open boundary and has a lower
edge neighbour may be **bare**: its height is held at ``h0`` (the contact set of
:math:`h \ge h_0`) and whatever reaches it during the step -- its source, the sand it
held, the flux the slope constraints push into it -- is its *absorbed* volume
:math:`a_i = -r_i`, ``r`` the reaction of its row.  Sand does not stop on a bare node:
its absorbed volume runs down the support's descending edges (multiple flow
directions, each lower neighbour getting a share in proportion to the P1 two-point flux
of :math:`-\nabla h_0` through the dual facet of the edge), through further bare
nodes, until it reaches a node that is not bare, which receives it as a source of the
same step (an open-boundary node lets it out).  Holding bare nodes at ``h0`` keeps
thin layers off bare faces: a projection that only bounds their slope by
:math:`|\nabla h_0|` can lift a whole face by a constant, which keeps its slope.

**A triangle is covered when none of its nodes is bare**: the P1 surface on it then
carries sand at every node, so the sand is on the whole triangle and its slope is
bounded by ``k``.  A triangle with a bare node is bounded by
:math:`\max(k, |\nabla h_0|_T)`, which its support meets: the contact line of a pile
on a steep face runs through such triangles (the exact surface has a kink there that
P1 cannot resolve), and a bound ``k`` would force sand onto the bare node.
So is a triangle with an edge between two held nodes (bare or on the open boundary)
that is steeper than ``k``: no surface through them could meet ``k``.  Triangles whose
nodes are all held need no constraint.

The bare set is found by a fixed point in every step, starting from the previous
step's:

* a bare node becomes **covered** when a neighbour ``j`` with sand (thickness above
  ``eps``) stands higher than ``k L_ij`` above its support (the pile would spill onto
  it), or when sand reached it in the step and the neighbour stands less than
  ``k L_ij`` below its support (the arriving grains can rest on the pile below at a
  slope ``<= k``);
* a pass that would only cover nodes the pile reaches by a sliver (together holding
  less than :data:`femsand.models.steep_step.REACH_SLIVER` of the step's volume, their
  areas times the height of the pile's level above their support) leaves them bare:
  they are covered in a later step, when the pile has risen over them, instead of
  costing a pass for a volume far below the tolerance of the absorbed volumes;
* a node that is not bare and ends below its support by more than ``eps`` becomes
  bare, and stays bare for the rest of the step (so that no node flips back and forth);
* where a pass covered nodes, local solves on a few layers of triangles around them
  (the rest of the surface held) predict the nodes the covered ones let the pile reach
  in turn along its contact line, which would otherwise take a pass each
  (:func:`femsand.models.steep_step.predict_cover`); the next pass checks the
  prediction on the whole problem.  Before the first pass of a step the same local
  solves run around the pile's contact line (nodes with sand next to bare ones), the
  surface outside their patch taken at its height plus the previous step's rise
  (zero where the previous step began without sand), so that the first pass usually
  solves with the step's own bare set (a prediction that covers nothing there is not
  tried in the next step);
* the step is repeated while the bare set changes or the absorbed volumes differ from
  the ones routed at the start of the pass (both converge in one or two passes on the
  tested cases).  A bare set seen before in the same step is a cycle: it is reported
  with a warning and the last pass is kept; so is the pass limit.

The flux on a bare face is the routed volume: an edge ``i -> j`` that carries the
volume ``f`` during the step contributes :math:`f (x_j - x_i) / \tau` to
:math:`\int q\,dx` (volume times displacement per unit time), shared by the triangles
on the edge in proportion to their areas.  Elsewhere the flux is the multiplier of the
slope constraint, as in the convex model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from femsand.mesh.p1 import P1Space

__all__ = ["SteepSupport", "classify", "cover_update"]

#: Relative slack of the bound ``|grad h0|`` of a triangle with a bare node: the support
#: itself is then strictly inside its cones, so that an interior point does not return
#: a spurious multiplier (flux) on the many faces that are exactly at their bound with no
#: sand moving; the sand it lets a node hold (``BOUND_SLACK |grad h0| L``) stays far
#: below the thickness that counts as sand.
BOUND_SLACK = 1e-6


@dataclass
class SteepSupport:
    """What the general model needs to know about a support that is steeper than ``k``.

    Attributes
    ----------
    steep : ndarray of bool (T,)
        Triangles with :math:`|\\nabla h_0| > k` (relative margin 1e-9).
    bound : ndarray (T,)
        :math:`\\max(k, |\\nabla h_0|)`: the slope bound of a triangle with a bare node.
    eligible : ndarray of bool (N,)
        Nodes that may be bare: steep, not on the open boundary, with a lower neighbour.
    edges : ndarray of int (2, E)
        Mesh edges (the facets of the mesh), ``length`` their lengths.
    near : ndarray of int
        The edges with an eligible end (the only ones the bare-set update looks at).
    src, dst, share : ndarray (R,)
        Routing of absorbed volume: from ``src`` to the lower neighbour ``dst`` the
        fraction ``share`` (summing to 1 for every eligible node); ``edge`` the mesh
        edge of each route.
    edge_weight : sparse (T, E)
        ``1 / (sum of the areas of the triangles on the edge)`` for the triangles of
        every edge: how a routed edge flux is shared.
    descent : ndarray of int (N,)
        The nodes by decreasing support height: every route runs forward in it.
    """

    steep: np.ndarray
    bound: np.ndarray
    eligible: np.ndarray
    edges: np.ndarray
    length: np.ndarray
    near: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    share: np.ndarray
    edge: np.ndarray
    edge_weight: sp.csr_matrix
    nnodes: int
    descent: np.ndarray

    def route(self, bare: np.ndarray, absorbed: np.ndarray):
        """Run the absorbed volume of the bare nodes down the support.

        Solves :math:`x = a + P_{BB} x` for the throughput ``x`` of the bare nodes
        (``P`` the routing shares; every route descends, so with the bare nodes
        numbered by decreasing support height ``I - P_BB`` is unit lower triangular
        and the solve is one forward substitution), and returns the volume delivered
        to every node that is not bare, shape (N,), the volume carried by every
        route, shape (R,), and the throughput, shape (N,).
        """
        n = self.nnodes
        a = np.where(bare, absorbed, 0.0)
        on = bare[self.src]
        src, dst, w = self.src[on], self.dst[on], self.share[on]
        carried = np.zeros(self.src.size)
        if not bare.any() or not np.any(a):
            return np.zeros(n), carried, np.zeros(n)
        idx = self.descent[bare[self.descent]]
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
        delivered = np.bincount(dst[~inner], weights=flow[~inner], minlength=n)
        carried[np.flatnonzero(on)] = flow
        return delivered, carried, through

    def flux(self, p: np.ndarray, carried: np.ndarray, dt: float) -> np.ndarray:
        """Per-triangle flux (T, 2) of the routed volumes ``carried`` over a step ``dt``."""
        d = p[:, self.dst] - p[:, self.src]  # displacement of every route
        E = self.edges.shape[1]
        mom = np.zeros((E, 2))
        np.add.at(mom, self.edge, (carried * d).T)
        return self.edge_weight @ mom / dt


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


def classify(space: P1Space, h0: np.ndarray, k: np.ndarray, open_mask: np.ndarray):
    """The :class:`SteepSupport` of a support, or None when no triangle is steeper than
    ``k`` (then the model is the convex variational inequality)."""
    from femsand.analysis.diagnostics import slope

    mesh = space.mesh
    s0 = slope(space, h0)
    steep = s0 > k * (1.0 + 1e-9)
    if not steep.any():
        return None
    n = mesh.p.shape[1]
    t = mesh.t
    steep_node = np.zeros(n, dtype=bool)
    steep_node[t[:, steep].ravel()] = True
    edges = mesh.facets
    p = mesh.p
    length = np.hypot(*(p[:, edges[1]] - p[:, edges[0]]))
    src, dst, share = _routes(space, h0, steep_node & ~open_mask)
    eligible = np.zeros(n, dtype=bool)
    eligible[src] = True
    # the mesh edge of every route
    lo, hi = np.minimum(edges[0], edges[1]), np.maximum(edges[0], edges[1])
    keys = lo.astype(np.int64) * n + hi
    order = np.argsort(keys)
    rk = np.minimum(src, dst).astype(np.int64) * n + np.maximum(src, dst)
    eid = order[np.searchsorted(keys[order], rk)]
    # edge -> triangle sharing weights
    f2t = mesh.f2t
    area = space.area
    rows, cols = [], []
    for side in (0, 1):
        ok = f2t[side] >= 0
        rows.append(f2t[side][ok])
        cols.append(np.flatnonzero(ok))
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    tot = np.bincount(cols, weights=area[rows], minlength=edges.shape[1])
    W = sp.csr_matrix((1.0 / tot[cols], (rows, cols)), shape=(area.size, edges.shape[1]))
    return SteepSupport(
        steep=steep,
        bound=np.maximum(k, s0 * (1.0 + BOUND_SLACK)),
        eligible=eligible,
        edges=edges,
        length=length,
        near=np.flatnonzero(eligible[edges[0]] | eligible[edges[1]]),
        src=src,
        dst=dst,
        share=share,
        edge=eid,
        edge_weight=W,
        nnodes=n,
        descent=np.argsort(-h0, kind="stable"),
    )


def cover_update(
    ss: SteepSupport,
    k_node: np.ndarray,
    bare: np.ndarray,
    frozen: np.ndarray,
    h: np.ndarray,
    h0: np.ndarray,
    eps: float,
    absorbed: np.ndarray | None = None,
    eps_a: float = np.inf,
    level_out: np.ndarray | None = None,
) -> np.ndarray:
    r"""The bare set after a pass (see the module notes): bare nodes a pile reaches
    become covered, nodes left below the support become bare (``frozen`` marks the
    nodes that must stay bare for the rest of the step and is updated in place).

    A bare node next to a node ``j`` with sand that lies lower on the support is
    reached when ``h_j`` is above its support (a pile climbs a face from below; sand
    above a bare node runs over it).  Beyond, up the support, the pile's level is
    carried over bare nodes as :math:`e_i = \max_j (e_j - k L_{ij})` (a surface
    descending at the critical slope, which under-estimates a pile that rises
    towards a face), and a bare node with :math:`e_i > h_{0,i}` is reached too.
    ``k_node`` is the smallest ``k`` of the triangles at each node.  A node without
    sand next to a bare node whose ``absorbed`` volume is below ``-eps_a`` (the bare
    node has to feed it) becomes bare too.  ``level_out`` (shape (N,)), if given,
    receives the level ``e`` (``-inf`` where no pile reaches).
    """
    new = bare.copy()
    d = h - h0
    # every rule below looks along edges with a bare (so eligible) end
    a, b = ss.edges[:, ss.near]
    L = ss.length[ss.near]
    sanded = ~bare & (d > eps)
    level = np.full(h.size, -np.inf)
    for i, j in ((a, b), (b, a)):
        near = bare[i] & sanded[j] & (h0[j] <= h0[i])
        np.maximum.at(level, i[near], h[j[near]])
    reached = bare & (level > h0 + eps)
    # carry the level on over bare nodes, descending at the critical slope
    for _ in range(h.size):
        grew = False
        for i, j in ((a, b), (b, a)):
            go = bare[i] & reached[j] & (h0[j] <= h0[i])
            cand = level[j[go]] - k_node[i[go]] * L[go]
            better = cand > level[i[go]]
            if better.any():
                np.maximum.at(level, i[go][better], cand[better])
                grew = True
        now = bare & (level > h0 + eps)
        if not grew or np.array_equal(now, reached):
            reached = now
            break
        reached = now
    new &= ~(reached & ~frozen)
    if level_out is not None:
        level_out[:] = level
    # a node that is not bare but lies below its support (by 1e-3 eps: far above the
    # noise of the solvers here, 1e-14), or that a bare node has to
    # feed (a negative absorbed volume: the neighbour would dig into the support)
    sink = ss.eligible & ~bare & (d < -1e-3 * eps)
    if absorbed is not None:
        feeds = bare & (absorbed < -eps_a)
        for i, j in ((a, b), (b, a)):
            sink[j[feeds[i] & ~bare[j] & ss.eligible[j] & (d[j] <= eps)]] = True
    new |= sink
    frozen |= sink
    return new
