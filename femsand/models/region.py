r"""The part of the mesh a step of the variational model can change: its active region.

On a yard most of the mesh is bare support, or a pile at rest, for most of a run.  A
step then solves the projection only on a region ``R`` of nodes, with every node
outside it kept at its old height :math:`h^n`, and certifies the answer on the whole
mesh.  The certificate is the Karush-Kuhn-Tucker system of the whole-mesh problem:

* outside ``R`` the old surface is stationary with zero multiplier, because no source
  loads those nodes and the old surface is admissible there;
* on the cut (the nodes of region triangles that are not in ``R``, held at
  :math:`h^n` by the sub-problem) the reaction
  :math:`r_i = [M (h^{n+1} - h^n)]_i - \tau F_i + [G^T A \lambda]_i` is the volume the
  sub-problem would push across the cut: it must vanish (no sand wanted to cross);
* every triangle is admissible (checked over the whole mesh).

The whole-mesh problem is strictly convex, so an answer that passes is *the* answer,
to solver tolerance.  Where the reaction on the cut does not vanish the region grows
and the step is solved again.

The region: the nodes the step's sources load and the nodes of the triangles that
carried flux in the previous step (the seed), dilated by
:math:`\delta = \min(1.25\,(3 V / (\pi k_{min}))^{1/3},\ 1.5 V / (k_{min} |S|))` plus
two layers of triangles.  The first is the radius of the cone that holds the step's
whole volume ``V`` (how far sand landing on bare ground can get), the second 1.5
times the advance of a pile front when ``V`` spreads over the seed's area ``|S|``
(a cone of area :math:`\pi R^2` grows by :math:`dR = V / (k \pi R^2)`).  Each retry
grows the region from itself with four times the distance; after three failed
certificates, or when the region would cover half of the mesh, the step is solved on
the whole mesh.  The factor by which the halo had to grow is carried to the next steps
(and halved back after each step whose first region held).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

__all__ = ["Region", "grow", "region_of"]


@dataclass
class Region:
    """A sub-problem of the projection step.

    Attributes
    ----------
    free : ndarray of int
        Nodes whose height the sub-problem solves for.
    tris : ndarray of int
        Triangles with at least one free node (all constrained by the sub-problem).
    held : ndarray of int
        Nodes of those triangles that are not free: real open-boundary nodes (at
        ``h0``) and the cut (at the old height).
    cut : ndarray of int
        The held nodes not on the open boundary.
    """

    free: np.ndarray
    tris: np.ndarray
    held: np.ndarray
    cut: np.ndarray


def _layers(t: np.ndarray, mask: np.ndarray, n: int) -> np.ndarray:
    """``mask`` grown by ``n`` layers of triangles (every node of a triangle that
    touches the set joins it)."""
    mask = mask.copy()
    for _ in range(n):
        touch = mask[t].any(axis=0)
        mask[t[:, touch].ravel()] = True
    return mask


def grow(p: np.ndarray, t: np.ndarray, seed: np.ndarray, delta: float) -> np.ndarray:
    """Nodes within distance ``delta`` of the seed nodes, plus two layers of triangles.

    Distances are measured to the seed set's rim (seed nodes with a neighbour outside
    it), so the tree stays small when the seed set is a large patch.
    """
    mask = seed.copy()
    if delta > 0 and seed.any() and not seed.all():
        rim_tri = seed[t].any(axis=0) & ~seed[t].all(axis=0)
        rim = np.unique(t[:, rim_tri].ravel())
        rim = rim[seed[rim]]
        if rim.size:
            out = np.flatnonzero(~seed)
            lo, hi = p[:, rim].min(axis=1) - delta, p[:, rim].max(axis=1) + delta
            box = np.all((p[:, out] >= lo[:, None]) & (p[:, out] <= hi[:, None]), axis=0)
            cand = out[box]
            if cand.size:
                d, _ = cKDTree(p[:, rim].T).query(p[:, cand].T, distance_upper_bound=delta)
                mask[cand[np.isfinite(d)]] = True
    return _layers(t, mask, 2)


def region_of(t: np.ndarray, mask: np.ndarray, open_mask: np.ndarray) -> Region:
    """The sub-problem of a node set: its free nodes (open-boundary nodes excluded),
    the triangles that touch them and the nodes those triangles hold fixed."""
    free_mask = mask & ~open_mask
    tris = np.flatnonzero(free_mask[t].any(axis=0))
    nodes = np.unique(t[:, tris].ravel())
    held = nodes[~free_mask[nodes]]
    return Region(free=np.flatnonzero(free_mask), tris=tris, held=held, cut=held[~open_mask[held]])


def restrict(G: sp.csr_matrix, tris: np.ndarray, cols: np.ndarray) -> sp.csr_matrix:
    """Rows ``tris`` and columns ``cols`` of a per-triangle operator (CSR)."""
    return G[tris][:, cols].tocsr()
