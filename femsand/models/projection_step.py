r"""One implicit step of the variational model, on any support: passes of the projection
with a set of held nodes, until the step's conditions hold.

Each pass solves the projection of :mod:`femsand.models.variational` with some nodes
*held* at the support: the open boundary and the *bare* nodes of
:mod:`femsand.models.steep` (steep faces, and nodes a pile's contact line would draw
below the support).  The reaction of a held node,

.. math::  \rho_i = \ell_i - [M (h^{n+1} - h^n)]_i - [G^T A \lambda]_i ,

is the volume it takes in during the step (``ell`` the step's load).  It does not stay
there:

* on the open boundary a positive reaction is the outflow;
* on a bare node it runs down the support to the first node that is not bare
  (:meth:`femsand.models.steep.SteepSupport.route`) and loads it;
* a negative reaction is sand the node gives without having it (a triangle's constant
  flux drawing on a held corner): it is taken back from the nodes that flux delivered
  it to (:func:`debits`).

Both transfers change the load of the next pass; the passes go on until the transfers
they imply are those they were solved with (to :attr:`ProjectionStep.transfer_tol` of
the step's volume scale) and the bare set no longer changes.  Then no sand is created
or lost beyond the solver's residual: the volume measured from the surface matches the
inflow minus the outflow.  A node that would end below the support becomes bare; a
bare node a pile reaches is covered (at most :attr:`ProjectionStep.max_covers` times in
a step).  A covered node that would then sink is *loose* instead: free, with the
triangles where it is no thicker than it sank by relaxed as a bare node's (the contact
line of a pile, which P1 cannot place inside a triangle); a bare node that a pile still
reaches when it may not be covered again is loose with all its triangles relaxed.  A
step whose passes do not settle within :attr:`ProjectionStep.max_passes` raises
:class:`Unsettled` (the model retries it shorter); one whose measured balance, slopes
or thickness fail the final checks raises :class:`~femsand.errors.ConvergenceError`.

The passes are solved on the active region of the step when the model's
``region="auto"`` allows (:class:`femsand.models.region.ActiveRegion`), with every bare
node in it, and certified on the whole mesh.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from femsand.analysis import diagnostics
from femsand.errors import ConvergenceError
from femsand.models.node_set import node_set_blocks
from femsand.models.region import ActiveRegion
from femsand.models.steep import SteepSupport, reached, spilled
from femsand.solvers.projection import ProjectionProblem, ProjectionSolution

__all__ = ["Anderson", "ProjectionStep", "StepResult", "Unsettled", "debits"]


class Unsettled(ConvergenceError):
    """The passes of a step did not settle: a shorter step moves the contact lines
    less and may."""


def debits(space, deficit: np.ndarray, lam: np.ndarray) -> np.ndarray:
    r"""Where the sand that nodes gave without having it went: the volume to take back
    from every node, shape (N,).

    The multiplier moves :math:`c_{T,i} = A_T \nabla\phi_i \cdot \lambda_T` out of node
    ``i`` through triangle ``T`` (a negative ``c`` is a delivery).  The ``deficit`` of a
    node is shared by the triangles that drew on it in proportion to what they drew, and
    each triangle's share by the nodes it delivered to, in proportion to what they
    received.  A deficit with no triangle drawing on it is not placed (the sum of the
    result is then less than that of ``deficit``).
    """
    t = space.mesh.t
    c = space.area[:, None] * np.einsum("tld,td->tl", space.dphi, lam)  # (T, 3)
    out = np.clip(c, 0.0, None)
    drawn = np.bincount(t.T.ravel(), weights=out.ravel(), minlength=space.nnodes)
    share = np.divide(deficit, drawn, out=np.zeros_like(deficit), where=drawn > 0)
    sent = (share[t.T] * out).sum(axis=1)  # (T,) deficit each triangle passes on
    gain = np.clip(-c, 0.0, None)
    total = gain.sum(axis=1)
    w = np.divide(sent, total, out=np.zeros_like(sent), where=total > 0)[:, None] * gain
    return np.bincount(t.T.ravel(), weights=w.ravel(), minlength=space.nnodes)


class Anderson:
    """Anderson acceleration of a fixed point ``x = g(x)`` (type II, a window of
    ``depth`` past iterates): the next iterate mixes the last ones so that the linearised
    residual is least in the L2 sense.

    Examples
    --------
    A linear contraction with rate 0.9 converges in a few steps instead of hundreds:

    >>> import numpy as np
    >>> A = np.diag([0.9, 0.5, -0.3]); c = np.ones(3)
    >>> acc, x = Anderson(depth=3), np.zeros(3)
    >>> for _ in range(6):
    ...     x = acc.next(x, A @ x + c)
    >>> bool(np.allclose(x, np.linalg.solve(np.eye(3) - A, c)))
    True
    """

    def __init__(self, depth: int = 5):
        self.depth = depth
        self.reset()

    def reset(self) -> None:
        """Forget the past iterates (the map changed)."""
        self.xs: list[np.ndarray] = []
        self.fs: list[np.ndarray] = []

    def next(self, x: np.ndarray, gx: np.ndarray) -> np.ndarray:
        """The next iterate after ``x`` whose image is ``gx``."""
        f = gx - x
        self.xs.append(x.copy())
        self.fs.append(f)
        if len(self.xs) > self.depth + 1:
            self.xs.pop(0)
            self.fs.pop(0)
        if len(self.xs) == 1:
            return gx
        dF = np.column_stack([self.fs[i + 1] - self.fs[i] for i in range(len(self.fs) - 1)])
        dX = np.column_stack([self.xs[i + 1] - self.xs[i] for i in range(len(self.xs) - 1)])
        gamma = np.linalg.lstsq(dF, f, rcond=None)[0]
        return x + f - (dX + dF) @ gamma


@dataclass
class StepResult:
    """What :meth:`ProjectionStep.step` returns.

    Attributes
    ----------
    h : ndarray (N,)
        The surface at the end of the step.
    lam : ndarray (T, 2)
        The step's multiplier (``q = -lam / dt``), the routed flux of the bare faces
        included.
    outflow : ndarray (N,)
        Volume that left through each open-boundary node (``>= 0``).
    solution : ProjectionSolution
        The last pass's solution (its ``state`` starts the next step); ``iterations``
        and ``linear_solves`` count every pass.
    record : dict
        ``passes``, ``region_fraction``, ``region_retries``, ``balance`` (the
        measured volume change minus inflow plus outflow) and ``min_outflow`` (the
        smallest outflow of an open node: the solver's noise where negative).
    """

    h: np.ndarray
    lam: np.ndarray
    outflow: np.ndarray
    solution: ProjectionSolution
    record: dict = field(default_factory=dict)


class ProjectionStep:
    """The step of :class:`~femsand.models.variational.VariationalModel`: its passes,
    bare set, transfers, active region, and what it carries from step to step.

    Parameters
    ----------
    model : VariationalModel
        The model whose step it is: its space, mass matrix, support and solver
        (``model._solve_pass``).
    """

    #: Passes a step may take before it fails.
    max_passes = 40
    #: How often a node may be covered in one step (it may become bare again after each:
    #: the bare set cannot cycle for ever).
    max_covers = 2
    #: The passes settle when the transfers they imply differ from those they were
    #: solved with by at most this share of the step's volume scale (its inflow and the
    #: sand lying on the support; L1), and what of that would stay in the pile by at
    #: most 1e-7 of the pile's volume.  The multiplier, and with it the reactions of
    #: held nodes, is known only to the solver's accuracy, so this cannot be much
    #: tighter; what is left leaves through the open boundary or thickens (thins) the
    #: pile by that share without another solve, so that no sand is lost.
    transfer_tol = 1e-6
    #: A free node below its support by more than this share of the height scale
    #: becomes bare (or loose); above it (the solver's own error) it is put on the
    #: support, the volume taken from the pile by the same share everywhere.
    below_tol = 1e-8
    #: A measured balance beyond this share of the step's volume scale (or ten times
    #: the solver's tolerance, if larger: the residual it leaves on the free rows) is
    #: an error.
    balance_tol = 1e-9
    #: How far a pass whose held set changed starts inside the cones from the last
    #: pass's surface and multiplier (:func:`femsand.solvers.ipm.shifted_start`; chosen
    #: on the pit and the hill of ``benchmarks/bench_steep.py``).
    pass_shift = 0.1
    #: A held node's reaction below minus this share of the step's volume scale (or 100
    #: times the solver's tolerance, if larger) is sand it gave without having it; above,
    #: the solver's noise in the multiplier (an outflow per node is never below it).
    deficit_tol = 1e-9

    #: Called after every pass with a dict of its figures (``pass``, ``iterations``,
    #: ``bare``, ``loose``, ``covered``, ``new_bare``, ``new_loose``, ``contact``,
    #: ``new_contact``, ``spilled``, ``deepest``, ``mismatch``, ``scale``, ``deficit``,
    #: ``absorbed``), or None.
    trace = None

    def __init__(self, model) -> None:
        self.model = model
        self.space = model.space
        self.volumes = model._volumes
        self.region: ActiveRegion | None = None
        self.lam_prev: np.ndarray | None = None
        self.bare: np.ndarray | None = None
        self.loose: np.ndarray | None = None
        self.contact_tris: np.ndarray | None = None  # the last step's contact triangles
        self.spill: np.ndarray | None = None  # the flux part of the last absorbed volumes
        self._cache: dict = {}

    # ------------------------------------------------------------------ configuration
    def configure(self, k: np.ndarray, open_mask: np.ndarray, support: SteepSupport) -> None:
        """Take the admissible set of a configuration: ``k``, the open nodes and the
        support's faces (:class:`~femsand.models.steep.SteepSupport`)."""
        m, S = self.model, self.space
        self.k, self.open, self.support = k, open_mask, support
        self._cache = {}
        n = S.nnodes
        kn = np.full(n, np.inf)
        np.minimum.at(kn, S.mesh.t.ravel(), np.tile(k, 3))
        self.k_node = kn
        # a new configuration keeps the bare and loose nodes that may still be
        kept = self.bare is not None and self.bare.shape == (n,)
        self.bare = (self.bare if kept else support.faces) & support.eligible
        self.loose = (
            (self.loose if kept else np.zeros(n, dtype=bool)) & support.eligible & ~self.bare
        )
        self.region = None
        if m.region == "auto":
            share = 0.75 if support.steep.any() else 0.5
            self.region = ActiveRegion(
                S.mesh.p, S.mesh.t, self.volumes, float(k.min()), m.domain.mesh_size, share
            )
        self.fresh = True  # a new admissible set: the next step on the whole mesh
        # the open boundary's facets as a graph
        e = m.domain.mesh.facets[:, m.domain.open_facets]
        A = sp.csr_matrix(
            (np.ones(2 * e.shape[1]), (np.r_[e[0], e[1]], np.r_[e[1], e[0]])), shape=(n, n)
        )
        self._boundary_adjacency = A

    def begin_run(self) -> None:
        """Forget what an earlier run left: the steep faces are bare."""
        self.lam_prev = self.spill = None
        self.fresh = False  # the run starts from the support, admissible
        if self.region is not None:
            self.region.reset()
        self.bare = self.support.faces.copy()
        self.loose, self.contact_tris = np.zeros_like(self.bare), None

    def memory(self) -> dict:
        """What a checkpoint keeps so that a resumed run repeats the uninterrupted one."""
        mem = {} if self.region is None else self.region.memory()
        if self.lam_prev is not None:
            mem["region_lam"] = self.lam_prev
        mem["bare"] = self.bare
        mem["loose"] = self.loose
        if self.spill is not None:
            mem["spill"] = self.spill
        return mem

    def restore(self, memory: dict) -> None:
        """Take back what :meth:`memory` gave a checkpoint."""
        if self.region is not None:
            self.region.restore(memory)
        lam = memory.get("region_lam")
        self.lam_prev = None if lam is None else np.asarray(lam, dtype=float)
        bare = memory.get("bare")
        if bare is not None:
            self.bare = np.asarray(bare, dtype=bool) & self.support.eligible
        loose = memory.get("loose")
        if loose is not None:
            assert self.bare is not None  # configure() set it
            self.loose = np.asarray(loose, dtype=bool) & self.support.eligible & ~self.bare
        spill = memory.get("spill")
        self.spill = None if spill is None else np.asarray(spill, dtype=float)

    # ------------------------------------------------------------------ problems
    def bounds(
        self, bare: np.ndarray, contact: np.ndarray | None = None, tris: np.ndarray | None = None
    ) -> np.ndarray:
        """The slope bound of the triangles ``tris`` (all for None): ``k``, or
        :attr:`SteepSupport.relaxed` on a triangle with a node in ``bare``, on a
        ``contact`` triangle (:meth:`contact`) and on a steep one with an open node."""
        sel = slice(None) if tris is None else tris
        t = self.space.mesh.t[:, sel]
        ss = self.support
        relaxed = bare[t].any(axis=0) | (ss.steep[sel] & self.open[t].any(axis=0))
        if contact is not None:
            relaxed |= contact[sel]
        return np.where(relaxed, ss.relaxed[sel], self.k[sel])

    def contact(self, loose, bare, h, thin) -> np.ndarray:
        """The triangles that a pile's contact line crosses at a ``loose`` node in the
        surface ``h`` (its thickness at most ``thin``, per node) and that no ``bare``
        node relaxes already, shape (T,) of bool."""
        t = self.space.mesh.t
        at = loose & (h - self.model.h0 <= thin)
        return at[t].any(axis=0) & ~bare[t].any(axis=0)

    def _problem(self, bare, contact, region):
        """The projection with the open and ``bare`` nodes at ``h0`` on the region (its
        other nodes held at their old height), bounded by :meth:`bounds`: ``(problem,
        f, held_nodes, tris, MfD, GxD, GyD)``, the problem without its ``b`` and ``c``.
        The last one is kept, so that the passes and steps with the same sets reuse it
        (and the solver its factorisation)."""
        key = bare.tobytes() + contact.tobytes() + (b"" if region is None else region.tobytes())
        if self._cache.get("key") == key:
            return self._cache["value"]
        S, m = self.space, self.model
        held = self.open | bare
        free_mask = ~held if region is None else ~held & region
        f = np.flatnonzero(free_mask)
        tris = S.triangles_at(f)
        nodes = np.unique(S.mesh.t[:, tris].ravel())
        held_nodes = nodes[~free_mask[nodes]]
        volumes = self.volumes if m.mass == "lumped" else None
        Mff, MfD, Gx, Gy, GxD, GyD = node_set_blocks(S, m.M, f, held_nodes, tris, volumes)
        problem = ProjectionProblem(
            M=Mff,
            b=np.zeros(f.size),
            Gx=Gx,
            Gy=Gy,
            c=np.zeros((tris.size, 2)),
            area=S.area[tris],
            k=self.bounds(bare, contact, tris),
            coords=S.mesh.p[:, f].T,
        )
        value = (problem, f, held_nodes, tris, MfD, GxD, GyD)
        self._cache.update(key=key, value=value)
        return value

    @staticmethod
    def _at(built, h, h_held, load) -> ProjectionProblem:
        """The problem of ``built`` for a step from ``h`` with its held nodes at
        ``h_held`` and the load ``load``."""
        problem, f, held, _, MfD, GxD, GyD = built
        b = problem.M @ h[f] + MfD @ (h[held] - h_held) + load[f]
        return dataclasses.replace(problem, b=b, c=np.column_stack((GxD @ h_held, GyD @ h_held)))

    def _known(self, nodes, base, h):
        """What the nodes ``nodes`` take in before any flux: their source and the sand
        they hold (zero elsewhere, never negative)."""
        v = base + self.volumes * (h - self.model.h0)
        return np.where(nodes, np.clip(v, 0.0, None), 0.0)

    def _split(self, rho, bare, scale):
        """The reactions as ``(absorbed, deficit)``: the reactions of the open nodes
        shared along the open boundary (:meth:`_along_boundary`); a reaction more
        negative than :attr:`deficit_tol` of the volume scale that is left (a bare node,
        or an open one whose part of the boundary let nothing out) is a deficit, taken
        back where its flux went; above that it is the solver's noise and stays with the
        node, signed (a bare node routes it, an open node reports it as its outflow)."""
        rho = np.where(self.open, self._along_boundary(np.where(self.open, rho, 0.0)), rho)
        drain = (bare | self.open) & (rho < -self._drain_tol(scale))
        return np.where(drain, 0.0, rho), np.where(drain, -rho, 0.0)

    def _drain_tol(self, scale):
        """The reaction below minus which a held node gives sand it does not have."""
        return max(self.deficit_tol, 100 * self.model.tol) * scale

    def _along_boundary(self, out):
        """The outflow of the open nodes with what some of them took in (P1's constant
        flux on a triangle with a corner on the open boundary can draw on it) taken from
        the nearest nodes along the open boundary that let sand out: the same total, no
        node negative where its part of the boundary let out more than it took in."""
        from scipy.sparse.csgraph import dijkstra

        out = out.copy()
        # every round a negative node takes from its nearest node that let sand out:
        # that node is then empty or the negative one settled
        for _ in range(int(self.open.sum()) + 1):
            neg = np.flatnonzero(self.open & (out < 0))
            pos = self.open & (out > 0)
            if neg.size == 0 or not pos.any():
                break
            dist = dijkstra(self._boundary_adjacency, unweighted=True, indices=neg)
            dist[:, ~pos] = np.inf
            near = np.argmin(dist, axis=1)
            found = np.isfinite(dist[np.arange(neg.size), near])
            if not found.any():
                break
            neg, near = neg[found], near[found]
            short = -out[neg]
            asked = np.bincount(near, weights=short, minlength=out.size)
            give = np.divide(np.minimum(asked, out), asked, out=np.zeros_like(out), where=asked > 0)
            out -= asked * give
            np.add.at(out, neg, short * give[near])
        return out

    def _strip(self, fresh, bare, loose, covers, base, h, thin):
        """The steep nodes ``fresh`` made bare: they hold no sand until a pile reaches
        them (counted with the covers, so that the bare set cannot cycle).  Returns the
        new ``(bare, loose, contact, transfer)``, the transfers from the source and sand
        of the bare nodes."""
        covers += fresh
        bare, loose = bare | fresh, loose & ~fresh
        contact = self.contact(loose, bare, h, thin)
        transfer = self._transfers(bare, self._known(bare, base, h), None, None)
        return bare, loose, contact, transfer

    def _rest(self, bare, rest):
        """Where the transfers ``rest`` that a settled pass implies beyond those it was
        solved with go: ``(leaves, kept)``, what leaves at each open node (its positive
        part there, after the routing of the bare nodes') and the volume that stays."""
        rest = np.where(bare, 0.0, rest) + self.support.route(bare, rest)[0]
        leaves = np.where(self.open, np.clip(rest, 0.0, None), 0.0)
        return leaves, float(rest.sum() - leaves.sum())

    def _transfers(self, bare, absorbed, deficit, lam, delivered=None):
        """The loads a pass implies: the ``absorbed`` volumes of the bare nodes routed
        down the support (``delivered``, if the caller routed them already), minus the
        ``deficit`` of held nodes taken back where their flux ``lam`` delivered it
        (:func:`debits`)."""
        out = self.support.route(bare, absorbed)[0] if delivered is None else delivered.copy()
        if deficit is not None and deficit.any():
            out -= debits(self.space, deficit, lam)
        return out

    # ------------------------------------------------------------------ the step
    def step(self, h: np.ndarray, F: np.ndarray, dt: float, warm: dict | None) -> StepResult:
        """One implicit step from ``h`` under the nodal load rate ``F`` (see the module
        notes)."""
        m, S, M = self.model, self.space, self.model.M
        n, h0, ss = S.nnodes, m.h0, self.support
        base = dt * F
        vol = float(np.abs(base).sum())
        scale_h = max(float(np.ptp(h0)), float(np.max(h - h0)), 1e-300)
        eps = 1e-6 * scale_h  # thickness below which a node counts as bare
        # the volume scale of the step: what comes in and what lies there to move
        scale = vol + float(self.volumes @ np.clip(h - h0, 0.0, None))
        covers = np.zeros(n, dtype=np.int64)  # how often each node was covered
        loosened = np.zeros(n, dtype=bool)  # the nodes that were loose in the step
        thin = np.full(n, eps)  # a loose node thinner than this is on the contact line
        bare = self.bare & (h - h0 <= eps)
        loose = self.loose & (h - h0 <= eps) & ~bare
        contact = self.contact(loose, bare, h, thin)
        # what the bare nodes take in: their source and sand, and the flux the last
        # step's piles spilled onto them, routed
        known = self._known(bare, base, h)
        if self.spill is not None:
            known = np.where(bare, np.clip(known + self.spill, 0.0, None), 0.0)
        transfer = self._transfers(bare, known, None, None)
        reg = None
        if self.region is not None and not self.fresh:
            if not (self.region.seed.any() or (base > 0).any() or bare.any()):
                return self._stationary(h)
            reg = self.region.first(
                np.where(bare, 0.0, base + transfer), vol, self.open | bare, bare | loose
            )
        self.fresh = False
        retries = iters = solves = 0
        prev = None  # (problem, h, lam, state) of the last pass
        accel = Anderson()
        changed, last_mismatch = 0, np.inf
        seen, cycling = set(), False  # the sets of the passes, and whether they recur
        for npass in range(1, self.max_passes + 1):
            held = self.open | bare
            load = base + transfer
            if reg is not None:
                # the region must hold every node the step loads, and every held node
                add = (((load != 0) & ~held) | bare | loose) & ~reg[0]
                if add.any():
                    assert self.region is not None  # reg came from it
                    reg = self.region.grown(reg[0], reg[1], held, add=add, volume=vol)
            while True:
                mask, reg_delta = (None, 0.0) if reg is None else reg
                built = self._problem(bare, contact, mask)
                problem, f, held_nodes, tris = built[:4]
                h_held = np.where(held[held_nodes], h0[held_nodes], h[held_nodes])
                problem = self._at(built, h, h_held, load)
                try:
                    sol = self._solve(problem, built, h, warm, prev, held, mask)
                except ConvergenceError as exc:
                    iters += exc.iterations or 0
                    if reg is not None:  # the region's cut may be at fault: whole mesh
                        reg, retries = None, retries + 1
                        continue
                    # no admissible surface: a cover joins held nodes more than k apart
                    fresh = ~held & ss.faces
                    if not fresh.any():
                        raise ConvergenceError(
                            f"{exc} (pass {npass}: the sand cover of the steep support "
                            "admits no surface)",
                            residual=exc.residual,
                            iterations=iters,
                        ) from exc
                    bare, loose, contact, transfer = self._strip(
                        fresh, bare, loose, covers, base, h, thin
                    )
                    held = self.open | bare
                    load, prev, warm = base + transfer, None, None
                    continue
                iters += sol.iterations
                solves += sol.linear_solves
                h_try = h.copy()
                h_try[held] = h0[held]
                h_try[f] = sol.x
                lam = np.zeros((S.area.size, 2))
                lam[tris] = sol.lam
                reaction = (
                    M @ (h_try - h)
                    - load
                    + S.Gx.T @ (S.area * lam[:, 0])
                    + S.Gy.T @ (S.area * lam[:, 1])
                )
                bound = self.bounds(bare, contact)
                if reg is None:
                    break
                ok = diagnostics.max_slope_ratio(S, h_try, bound) <= 1.0 + 1e-7
                moved = vol + float(np.abs(M @ (h_try - h)).sum())
                if ActiveRegion.certified(reaction, ~reg[0] & ~held, moved, ok):
                    break
                retries += 1
                reg = None
                if retries < ActiveRegion.max_retries:
                    # mask came from the region's reg, which was not None
                    assert self.region is not None and mask is not None
                    reg = self.region.grown(mask, reg_delta, held)
            warm = None  # only the first pass starts from the last step
            prev = (built, h_try, lam, sol.state)
            rho = np.where(held, -reaction, 0.0)
            absorbed, deficit = self._split(rho, bare, scale)
            delivered, carried, through = ss.route(bare, absorbed)
            implied = self._transfers(bare, absorbed, deficit, lam, delivered)
            mismatch = float(np.abs(implied - transfer).sum())
            # the bare set: nodes that would end below the support become bare, bare
            # nodes a pile reaches are covered; a covered node that would sink is
            # *loose* for the step: free, its triangles relaxed as a bare node's while
            # it is no thicker than it sank by when they were not (P1's error at the
            # contact line); a loose node that sinks with all its triangles relaxed is
            # bare
            scale_h = max(scale_h, float(np.max(h_try - h0)))
            sink = ~held & ss.eligible & (h_try - h0 < -self.below_tol * scale_h)
            can = covers < self.max_covers
            cover = reached(ss, self.k_node, bare & can, h_try, h0, eps)
            # a bare node with no lower neighbour that sand reaches cannot pass it on
            stuck = np.where(bare & ~ss.routable, through, 0.0)
            cover |= can & (stuck > self.deficit_tol * scale)
            covers += cover
            # a bare node a pile still reaches when it may not be covered again is a
            # pocket: loose (once), its triangles relaxed whatever its thickness
            pocket = reached(ss, self.k_node, bare & ~can & ~loosened, h_try, h0, eps)
            loosened |= pocket
            spill = spilled(ss, self.k_node, held, ~held & ss.routable & ~sink, h_try, h0)
            loosen = sink & ~loose & (covers > 0) & ~loosened
            loosened |= loosen
            t = S.mesh.t
            tight = np.zeros(n, dtype=bool)
            tight[t[:, bound < ss.relaxed].ravel()] = True  # relaxing would loosen them
            drop = sink & ((~loose & ~loosen) | (loose & ~tight))
            new_bare = (bare & ~cover & ~pocket) | drop | spill
            new_loose = (loose | loosen | pocket) & ~new_bare
            thin = np.where(new_loose & sink, np.maximum(thin, h0 - h_try), thin)
            thin[pocket] = np.inf
            new_contact = self.contact(new_loose, new_bare, h_try, thin)
            if cycling:  # the contact triangles only grow
                new_contact |= contact & ~new_bare[t].any(axis=0)
            key = new_bare.tobytes() + new_contact.tobytes()
            cycling |= key in seen
            seen.add(key)
            if self.trace is not None:
                self.trace(
                    {
                        "pass": npass,
                        "iterations": sol.iterations,
                        "bare": int(bare.sum()),
                        "loose": int(loose.sum()),
                        "covered": int(cover.sum()),
                        "new_bare": int((new_bare & ~bare).sum()),
                        "new_loose": int((new_loose & ~loose).sum()),
                        "contact": int(contact.sum()),
                        "new_contact": int((new_contact != contact).sum()),
                        "spilled": int(spill.sum()),
                        "deepest": float(np.min(h_try - h0, initial=0.0, where=~held)),
                        "mismatch": mismatch,
                        "scale": scale,
                        "deficit": float(deficit.sum()),
                        "absorbed": float(absorbed[bare].sum()),
                    }
                )
            if (
                np.array_equal(new_bare, bare)
                and np.array_equal(new_contact, contact)
                and not sink.any()
            ):
                total = abs(self._rest(bare, implied - transfer)[1])
                pile = float(self.volumes @ np.where(held, 0.0, np.clip(h_try - h0, 0.0, None)))
                lost = float(np.abs(stuck).sum())
                if (
                    mismatch + lost <= self.transfer_tol * scale
                    and total + lost <= 1e-7 * pile + 1e-12 * scale
                ):
                    break
                if mismatch > last_mismatch:  # the extrapolation overshot: start again
                    accel.reset()
                last_mismatch = mismatch
                transfer = accel.next(transfer, implied)
                continue
            accel.reset()
            last_mismatch = np.inf
            changed = int(
                np.count_nonzero(new_bare != bare) + np.count_nonzero(new_contact != contact)
            )
            # other held sets: the transfers from this pass's reactions where nodes stay
            # bare, and from the source and sand of the nodes that just became bare (the
            # deficits of a pass whose nodes dug are not those of the next one)
            fresh = new_bare & ~bare
            est = np.where(new_bare & bare, absorbed, self._known(fresh, base, h))
            transfer = self._transfers(new_bare, est, None, None)
            bare, loose, contact = new_bare, new_loose, new_contact
        else:
            raise Unsettled(
                f"the passes of the step did not settle in {self.max_passes}: the "
                f"transfers they imply differ by {mismatch:.3e} of a volume scale of "
                f"{scale:.3e}, {changed} bare nodes and contact triangles still change",
                residual=mismatch / max(scale, 1e-300),
                iterations=iters,
            )
        spill = np.where(bare, absorbed - self._known(bare, base, h), 0.0)
        info = dict(
            passes=npass,
            retries=retries,
            iters=iters,
            solves=solves,
            load=load,
            spill=spill,
            scale=scale,
            residual=implied - transfer,
            absorbed=absorbed,
            loose=loose,
            contact=contact,
            stuck=float(stuck.sum()),
        )
        return self._finish(h, h_try, lam, rho, carried, base, dt, sol, bare, reg, info)

    def _solve(self, problem, built, h, warm, prev, held, mask):
        """A pass's projection: the first from the last step's state (or the old surface
        and multiplier where the unknowns differ), a pass of the same problem from the
        last pass's state (only the load changed, and from the solver's own start if
        that fails), another from the last pass's surface and multiplier."""
        f, tris = built[1], built[3]
        m = self.model
        if problem.n == 0:  # every node held: nothing to solve
            return ProjectionSolution(
                x=np.zeros(0), lam=np.zeros((problem.ntri, 2)), iterations=0, linear_solves=0
            )
        if prev is None:
            if m._nested is not None and mask is None and not (held & ~self.open).any():
                try:
                    return m._solve_nested(problem, warm, h)
                except ConvergenceError:
                    pass  # the run's own warm start below
            start = None if self.lam_prev is None else (self.lam_prev[tris], 0.1)
            return m._solve_pass(problem, warm, f, h, start)
        p_built, p_h, p_lam, p_state = prev
        if p_built is built:
            try:
                return m._solve_pass(problem, p_state, f, h, None)
            except ConvergenceError as exc:
                spent = exc.iterations or 0
            sol = m._solve_pass(problem, None, f, h, None)
            sol.iterations += spent
            return sol
        return m._solve_pass(problem, None, f, h, (p_lam[tris], self.pass_shift), surface=p_h)

    def _spread(self, h, volume, held):
        """``h`` with ``volume`` added to (or taken from) its pile on the free nodes by
        the same share of the thickness everywhere (at nodes without sand as they are,
        where there is no pile)."""
        if volume == 0.0:
            return h
        h0 = self.model.h0
        u = np.where(held, 0.0, np.clip(h - h0, 0.0, None))
        pile = float(self.volumes @ u)
        if pile > abs(volume):
            return h + u * (volume / pile)
        free = ~held
        return h + np.where(free, volume / float(self.volumes[free].sum()), 0.0)

    def _stationary(self, h):
        """A step in which nothing loads and nothing moved: the old (admissible) surface
        is its answer."""
        zero = np.zeros((self.space.area.size, 2))
        sol = ProjectionSolution(
            x=np.zeros(0), lam=zero, iterations=0, linear_solves=0, residuals={}, state={}
        )
        record = dict(passes=0, region_fraction=0.0, region_retries=0, balance=0.0, min_outflow=0.0)
        return StepResult(h.copy(), zero, np.zeros_like(h), sol, record)

    def _finish(self, h, h_new, lam, rho, carried, base, dt, sol, bare, reg, info):
        """The settled pass as the step's answer: the solver's round-off below the
        support put on it conservatively, the checks, the outflow, the flux and what the
        next step needs."""
        m, S = self.model, self.space
        h0 = m.h0
        held = self.open | bare
        # the transfers the last pass implies beyond those it was solved with (at most
        # transfer_tol of the volume scale): what reaches the open boundary leaves, the
        # rest (and what the open boundary would give) thickens or thins the pile by
        # the same share everywhere (no slope moves by more than that share of its own)
        leaves, kept = self._rest(bare, info["residual"])
        kept += info["stuck"]  # what bare nodes with no lower neighbour could not pass on
        h_new = self._spread(h_new, kept, held)
        u = h_new - h0
        thin = ~held & (u < 0)
        if thin.any():
            # the solver's error below the support (at most below_tol of the height
            # scale): those nodes on it, the volume taken from the pile as above
            lift = float(self.volumes[thin] @ -u[thin])
            h_new = self._spread(np.where(thin, h0, h_new), -lift, held)
        out = np.zeros_like(h)
        out[self.open] = (info["absorbed"] + leaves)[self.open]
        inflow = float(base.sum())
        change = float(self.volumes @ (h_new - h))
        balance = change - inflow + float(out.sum())
        scale = max(float(self.volumes @ np.abs(h_new - h0)), float(np.abs(base).sum()))
        floor = 64 * np.finfo(float).eps * float(self.volumes @ (np.abs(h_new) + np.abs(h)))
        if not abs(balance) <= max(self.balance_tol, 10 * m.tol) * scale + floor:
            raise ConvergenceError(
                f"the step's measured volume balance misses by {balance:.3e} of a volume "
                f"of {scale:.3e} (volume change {change:.6e}, inflow {inflow:.6e}, outflow "
                f"{out.sum():.6e})",
                residual=abs(balance) / max(scale, 1e-300),
                iterations=info["iters"],
            )
        scale_h = max(float(np.ptp(h0)), float(np.max(h_new - h0)), 1e-300)
        if np.min(h_new - h0) < -1e-12 * scale_h:
            raise ConvergenceError(
                f"the step's surface lies {-np.min(h_new - h0):.3e} below the support",
                iterations=info["iters"],
            )
        ratio = diagnostics.max_slope_ratio(S, h_new, self.bounds(bare, info["contact"]))
        if not ratio <= 1.0 + 1e-6:
            raise ConvergenceError(
                f"the {m.solver} solver reported success but a triangle is steeper than "
                f"its bound (max |grad h| / bound = {ratio:.6g})",
                residual=float(ratio - 1.0),
                iterations=info["iters"],
            )
        lam_total = lam if carried is None else lam - dt * self.support.flux(carried, dt)
        if self.region is not None:
            self.region.learn(lam, info["load"], info["retries"], self.open)
        self.lam_prev, self.bare, self.spill = lam, bare, info["spill"]
        self.loose, self.contact_tris = info["loose"], info["contact"]
        fraction = 1.0
        if reg is not None:
            fraction = np.count_nonzero(reg[0] & ~held) / max(np.count_nonzero(~held), 1)
        sol.iterations, sol.linear_solves = info["iters"], info["solves"]
        record = dict(
            passes=info["passes"],
            region_fraction=fraction,
            region_retries=info["retries"],
            balance=balance,
            min_outflow=float(out[self.open].min()) if self.open.any() else 0.0,
        )
        return StepResult(h_new, lam_total, out, sol, record)
