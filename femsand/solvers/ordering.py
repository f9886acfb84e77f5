"""Fill-reducing orderings for the Cholesky factorisation of the Newton matrix.

CHOLMOD orders with AMD unless it was built with METIS (cvxopt's wheels are not).  On
the planar graphs of 2D meshes nested dissection does better: its fill is
:math:`O(n \\log n)` and its factorisation :math:`O(n^{3/2})`.  Measured on the P1
Newton matrix of the unit disc: numeric factorisation 0.72 s against 1.22 s with AMD at
537k nodes, 0.14 s against 0.18 s at 134k nodes.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["nested_dissection"]


def nested_dissection(xy: np.ndarray, graph: sp.spmatrix, leaf: int = 64) -> np.ndarray:
    """Geometric nested dissection of a mesh graph: a permutation of its nodes.

    Every part with more than ``leaf`` nodes is cut at the median of its longer
    coordinate extent; the nodes of the lower half that have a neighbour in the upper
    half form the separator, numbered after both halves (post-order of the dissection
    tree).  All parts of one level are cut at once, vectorised.

    Parameters
    ----------
    xy : ndarray (n, 2)
        Node coordinates.
    graph : sparse matrix (n, n)
        Adjacency pattern (any symmetric part suffices: it is symmetrised).
    leaf : int
        Parts of at most this many nodes are not cut further.

    Returns
    -------
    ndarray of int64 (n,)
        ``perm[i]`` is the node eliminated ``i``-th.
    """
    n = xy.shape[0]
    G = sp.coo_matrix(graph)
    keep = G.row != G.col
    rows = np.concatenate((G.row[keep], G.col[keep])).astype(np.int64)
    cols = np.concatenate((G.col[keep], G.row[keep])).astype(np.int64)
    part = np.ones(n, dtype=np.int64)  # dissection-tree node (heap numbering, root 1)
    open_ = np.ones(n, dtype=bool)  # not yet a separator or in a leaf
    while open_.any():
        idx = np.flatnonzero(open_)
        ids = part[idx]
        size = np.bincount(ids)
        small = size[ids] <= leaf
        open_[idx[small]] = False
        idx, ids = idx[~small], ids[~small]
        if idx.size == 0:
            break
        # the longer extent of each part's bounding box
        lo = np.full((size.size, 2), np.inf)
        hi = np.full((size.size, 2), -np.inf)
        for a in range(2):
            np.minimum.at(lo[:, a], ids, xy[idx, a])
            np.maximum.at(hi[:, a], ids, xy[idx, a])
        axis = np.argmax(hi - lo, axis=1)[ids]
        c = xy[idx, 0] * (axis == 0) + xy[idx, 1] * (axis == 1)
        # rank within the part along that coordinate: the upper half goes right
        order = np.lexsort((c, ids))
        start = np.zeros(size.size + 1, dtype=np.int64)
        np.cumsum(np.bincount(ids, minlength=size.size), out=start[1:])
        rank = np.empty(idx.size, dtype=np.int64)
        rank[order] = np.arange(idx.size) - start[ids[order]]
        right = rank >= (size[ids] // 2)
        part[idx] = 2 * ids + right
        # separator: lower-half nodes with a neighbour in the upper half of the same part
        side = np.full(n, -1, dtype=np.int8)
        side[idx] = right
        e = (side[rows] == 0) & (side[cols] == 1) & (part[rows] // 2 == part[cols] // 2)
        sep = np.unique(rows[e])
        part[sep] //= 2
        open_[sep] = False
    # post-order position of every tree node: a right turn at depth d skips the left
    # sibling's subtree (2^(D-d+1) - 1 nodes); the node itself follows its subtree
    depth = np.floor(np.log2(part)).astype(np.int64)
    D = int(depth.max())
    key = (np.left_shift(1, D - depth + 1) - 1) - 1
    for d in range(1, D + 1):
        has = depth >= d
        bit = np.right_shift(part[has], depth[has] - d) & 1
        key[has] += bit * ((1 << (D - d + 1)) - 1)
    return np.argsort(key, kind="stable")
