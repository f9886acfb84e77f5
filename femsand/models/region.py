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
from scipy.spatial import cKDTree

__all__ = ["ActiveRegion", "Region", "grow", "region_of"]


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


class ActiveRegion:
    """The active region of the steps of a run: its seed and halo, carried from step to
    step, and the certificate of a step solved on it.

    Parameters
    ----------
    p, t : ndarray
        Mesh nodes (2, N) and triangles (3, T).
    volumes : ndarray (N,)
        Nodal areas (the lumped mass).
    kmin : float
        The smallest ``k``.
    mesh_size : float
        The mesh size (the first growth of a region with an empty halo).
    share : float
        Largest share of the free nodes a region may hold; beyond it the step is solved
        on the whole mesh.
    """

    #: Certificate failures after which a step is solved on the whole mesh.
    max_retries = 3

    def __init__(self, p, t, volumes, kmin: float, mesh_size: float, share: float):
        self.p, self.t, self.volumes = p, t, volumes
        self.kmin, self.mesh_size, self.share = float(kmin), float(mesh_size), float(share)
        self.reset()

    def reset(self) -> None:
        """Forget the seed (no flux yet) and the learnt halo."""
        self.seed = np.zeros(self.p.shape[1], dtype=bool)
        self.halo = 1.0

    def delta(self, seed: np.ndarray, volume: float) -> float:
        """The dilation of the module notes for the seed ``seed`` and the step's
        volume ``volume``, times the learnt halo."""
        if not (volume > 0 and seed.any()):
            return 0.0
        area = float(self.volumes[seed].sum())
        d = min(
            1.25 * np.cbrt(3.0 * volume / (np.pi * self.kmin)), 1.5 * volume / (self.kmin * area)
        )
        return d * self.halo

    def fits(self, mask: np.ndarray, held: np.ndarray) -> bool:
        """Whether ``mask`` holds at most :attr:`share` of the free nodes."""
        return bool(np.count_nonzero(mask & ~held) <= self.share * np.count_nonzero(~held))

    def first(self, load: np.ndarray, volume: float, held: np.ndarray, always=None):
        """The region of a step, ``(mask, delta)``: the seed (the nodes that carried flux
        in the last step and the nodes the step loads) dilated (by at most the band of
        :meth:`grown` where nothing carried flux yet), with the nodes ``always``; None
        when it would not fit (the whole mesh is solved)."""
        seed = self.seed | (load > 0)
        delta = self.delta(seed, volume)
        if not self.seed.any():  # no flux yet: sand lands on bare ground, along the seed
            delta = min(delta, self._band(seed, volume))
        mask = grow(self.p, self.t, seed, delta) if seed.any() else seed.copy()
        if always is not None:
            mask |= always
        return (mask, delta) if self.fits(mask, held) else None

    def grown(self, mask: np.ndarray, delta: float, held: np.ndarray, add=None, volume=0.0):
        """The region after a failed certificate (``add`` None: grown from itself by
        four times the distance), or with the nodes ``add`` that it must hold (where
        routed sand lands), each grown by the width of a band along them, of triangular
        section at slope ``k``, that holds the step's ``volume``,
        :math:`\\sqrt{2 V h / (k_{min} |S|)}` (``h`` the mesh size, ``|S|`` their area;
        at most ``delta``); None when it would not fit."""
        if add is None:
            delta = 4.0 * delta if delta > 0 else 4.0 * self.mesh_size
            mask = grow(self.p, self.t, mask, delta)
        else:
            mask = mask | grow(self.p, self.t, add, min(delta, self._band(add, volume)))
        return (mask, delta) if self.fits(mask, held) else None

    def _band(self, nodes: np.ndarray, volume: float) -> float:
        """The width of a band along ``nodes`` of triangular section at slope ``k`` that
        holds ``volume``, times the learnt halo."""
        area = float(self.volumes[nodes].sum())
        if not area > 0:
            return 0.0
        return np.sqrt(2.0 * volume * self.mesh_size / (self.kmin * area)) * self.halo

    @staticmethod
    def certified(reaction: np.ndarray, cut: np.ndarray, scale: float, admissible: bool):
        """The certificate of a step on a region: every triangle admissible and no
        reaction on the cut beyond 1e-8 of the step's volume scale."""
        leak = float(np.abs(reaction[cut]).sum())
        return admissible and leak <= 1e-8 * max(scale, 1e-300)

    def learn(self, lam: np.ndarray, load: np.ndarray, retries: int, held: np.ndarray) -> None:
        """After a step: its seed for the next step (the nodes of the triangles that
        carried flux, and the loaded nodes), and the halo (grown by the retries it
        needed, halved back towards 1 after a step whose first region held)."""
        self.halo = min(64.0, self.halo * 4.0**retries) if retries else max(1.0, self.halo / 2)
        act = np.hypot(lam[:, 0], lam[:, 1])
        seed = load > 0
        if act.size and act.max() > 0:
            seed[self.t[:, act > 1e-8 * act.max()].ravel()] = True
        self.seed = seed & ~held

    def memory(self) -> dict:
        """What a checkpoint keeps."""
        return {"region_seed": self.seed, "region_halo": np.array(self.halo)}

    def restore(self, memory: dict) -> None:
        """Take back what :meth:`memory` gave (missing entries: a fresh start)."""
        seed = memory.get("region_seed")
        self.seed = (
            np.zeros(self.p.shape[1], dtype=bool) if seed is None else np.asarray(seed, bool)
        )
        self.halo = float(memory.get("region_halo", 1.0))
