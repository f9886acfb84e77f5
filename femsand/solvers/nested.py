"""Nested meshes: the projection problem of a fine mesh restricted to its coarse parent,
and interior-point iterates carried from the coarse problem to the fine one.

A uniform refinement (:meth:`femsand.Domain.refined`) splits every triangle into four, so a
P1 function on the coarse mesh is a P1 function on the fine one (``u_f = P u_c``) and each
child triangle has its parent's gradient.  Restricted to that subspace, the fine problem
``min 1/2 x^T M x - b^T x`` over ``|g_T(x)| <= k_T`` is the *Galerkin coarse problem*
``M_c = P^T M P``, ``b_c = P^T (b - M p_0)`` with the coarse gradients: its constraints are
the fine ones, one per parent instead of four equal ones per parent.

An interior-point iterate ``(x, s, z)`` of the coarse problem maps to a strictly interior
fine point: ``x_f = P x_c + p_0``, ``s_f = h_f - A_f x_f`` (each child's cone vector is
``a_T (k_T, g_T)``, a quarter of its parent's) and ``z`` (the multiplier is a flux, not
area-weighted) either

* ``"parent"``: each child's that of its parent.  Then ``P^T A_f^T z_f = A_c^T z_c``, the
  restriction of the fine dual residual is the coarse one, and ``s_f^T z_f = s_c^T z_c``:
  the duality gap is kept, its mean per cone divided by four.  But the jumps of ``z``
  across the coarse edges leave at every new (mid-edge) node a dual residual of order
  ``h |[z]|`` against a load of order ``h^2``: on the walled bin the relative dual residual
  of the start was 4.6 at 4k and 8-10 at 16k triangles, and the fine solve stalled;
* ``"smooth"`` (default): the coarse ``z`` averaged to the coarse nodes (area-weighted),
  interpolated to the fine nodes and averaged to each fine triangle.  Each ``z_T`` is a
  convex combination of coarse cone vectors, so it stays in the interior of the cone; the
  relative dual residual of the start was 0.2-0.35 on the same problems.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from femsand.solvers.projection import ProjectionProblem, ProjectionSolution, warm_state

__all__ = [
    "NestedMap",
    "nested_map",
    "coarse_problem",
    "prolong_iterate",
    "galerkin_chain",
    "solve_nested",
    "centred",
    "NestedSolver",
]


@dataclass
class NestedMap:
    """How a fine mesh sits in its coarse parent (one uniform refinement).

    Attributes
    ----------
    parent : ndarray of int, shape (T_f,)
        Coarse triangle containing each fine triangle.
    P : scipy.sparse.csr_matrix, shape (N_f, N_c)
        Nodal interpolation of coarse P1 functions on the fine mesh.
    Pff : scipy.sparse.csr_matrix, shape (n_f, n_c)
        Its block from the coarse free nodes to the fine free nodes.
    p0 : ndarray, shape (n_f,)
        Fine free values of the coarse Dirichlet data (``P`` applied to the coarse
        fixed values).
    S : scipy.sparse.csr_matrix, shape (T_f, T_c)
        Smoothing of per-triangle coarse fields: area-weighted mean at the coarse nodes,
        interpolated to the fine nodes, mean over each fine triangle's nodes (non-negative
        weights summing to one).
    """

    parent: np.ndarray
    P: sp.csr_matrix
    Pff: sp.csr_matrix
    p0: np.ndarray
    S: sp.csr_matrix


def nested_map(coarse_mesh, fine_mesh, coarse_free, fine_free, coarse_fixed_values=None):
    """The :class:`NestedMap` of ``fine_mesh = coarse_mesh.refined()``.

    Parameters
    ----------
    coarse_mesh, fine_mesh : skfem.MeshTri
        The fine mesh must be one uniform refinement of the coarse one (scikit-fem's
        ordering: child ``j`` of coarse triangle ``i`` is fine triangle ``j T_c + i``;
        checked).
    coarse_free, fine_free : ndarray of int
        Free (non-Dirichlet) nodes of either mesh.
    coarse_fixed_values : ndarray, shape (N_c,), optional
        Nodal values whose fixed-node part is the Dirichlet data (zero if omitted).

    Returns
    -------
    NestedMap

    Raises
    ------
    ValueError
        If the fine mesh is not a uniform refinement of the coarse one in that ordering.
    """
    pc, tc = coarse_mesh.p, coarse_mesh.t
    pf, tf = fine_mesh.p, fine_mesh.t
    Tc, Tf = tc.shape[1], tf.shape[1]
    if Tf != 4 * Tc:
        raise ValueError(f"{Tf} fine triangles are not 4 x {Tc} coarse ones")
    parent = np.tile(np.arange(Tc), 4)
    # one fine triangle per fine node, and the node's barycentric coordinates in its parent
    tri_of = np.empty(pf.shape[1], dtype=np.int64)
    tri_of[tf.ravel()] = np.repeat(np.arange(Tf)[None, :], 3, axis=0).ravel()
    par = parent[tri_of]
    a, b, c = (pc[:, tc[i, par]] for i in range(3))
    d = pf - a
    e1, e2 = b - a, c - a
    det = e1[0] * e2[1] - e1[1] * e2[0]
    l1 = (d[0] * e2[1] - d[1] * e2[0]) / det
    l2 = (e1[0] * d[1] - e1[1] * d[0]) / det
    lam = np.vstack((1.0 - l1 - l2, l1, l2))
    if lam.min() < -1e-9 or lam.max() > 1 + 1e-9:
        raise ValueError("the fine mesh is not a uniform refinement of the coarse mesh")
    lam[np.abs(lam) < 1e-12] = 0.0
    rows = np.repeat(np.arange(pf.shape[1])[None, :], 3, axis=0)
    P = sp.csr_matrix(
        (lam.ravel(), (rows.ravel(), tc[:, par].ravel())), shape=(pf.shape[1], pc.shape[1])
    )
    P.eliminate_zeros()
    Pf = P[fine_free]
    Pff = Pf[:, coarse_free].tocsr()
    fixed_c = np.setdiff1d(np.arange(pc.shape[1]), coarse_free)
    if coarse_fixed_values is None or fixed_c.size == 0:
        p0 = np.zeros(len(fine_free))
    else:
        p0 = Pf[:, fixed_c] @ np.asarray(coarse_fixed_values, dtype=float)[fixed_c]
    # coarse triangles -> coarse nodes (area-weighted mean) -> fine nodes -> fine triangles
    Nc = pc.shape[1]
    area = 0.5 * np.abs(
        (pc[0, tc[1]] - pc[0, tc[0]]) * (pc[1, tc[2]] - pc[1, tc[0]])
        - (pc[0, tc[2]] - pc[0, tc[0]]) * (pc[1, tc[1]] - pc[1, tc[0]])
    )
    cols = np.repeat(np.arange(Tc)[None, :], 3, axis=0).ravel()
    node_avg = sp.csr_matrix((np.tile(area, 3), (tc.ravel(), cols)), shape=(Nc, Tc))
    node_avg = sp.diags(1.0 / np.asarray(node_avg.sum(axis=1)).ravel()) @ node_avg
    rows = np.repeat(np.arange(Tf)[None, :], 3, axis=0).ravel()
    tri_avg = sp.csr_matrix(
        (np.full(3 * Tf, 1.0 / 3.0), (rows, tf.ravel())), shape=(Tf, pf.shape[1])
    )
    S = (tri_avg @ P @ node_avg).tocsr()
    return NestedMap(parent=parent, P=P, Pff=Pff, p0=np.asarray(p0, dtype=float), S=S)


def coarse_problem(fine: ProjectionProblem, template: ProjectionProblem, nmap: NestedMap):
    """The Galerkin coarse problem of ``fine``: ``M_c = P^T M P``, ``b_c = P^T (b - M p_0)``,
    the gradient operators, ``c`` and areas of ``template`` (the coarse mesh's problem) and
    ``k`` the smallest of each parent's children.

    Returns
    -------
    ProjectionProblem
    """
    Pff = nmap.Pff
    Mc = (Pff.T @ fine.M @ Pff).tocsr()
    bc = Pff.T @ (fine.b - fine.M @ nmap.p0)
    kc = np.full(template.ntri, np.inf)
    np.minimum.at(kc, nmap.parent, fine.k)
    return dataclasses.replace(template, M=Mc, b=np.asarray(bc, dtype=float), k=kc)


def prolong_iterate(fine: ProjectionProblem, nmap: NestedMap, x, z, dual: str = "smooth"):
    """The fine interior-point start ``(x_f, s_f, z_f)`` of a coarse iterate ``(x, z)``
    (``z`` of shape (3, T_c)); ``s_f = h_f - A_f x_f`` and ``z_f`` of shape (3, T_f),
    ``dual`` ``"smooth"`` or ``"parent"`` (see the module notes)."""
    xf = nmap.Pff @ np.asarray(x, dtype=float) + nmap.p0
    g = fine.gradients(xf)
    sf = np.empty((3, fine.ntri))
    sf[0] = fine.area * fine.k
    sf[1] = fine.area * g[:, 0]
    sf[2] = fine.area * g[:, 1]
    z = np.asarray(z, dtype=float)
    if dual == "parent":
        zf = z[:, nmap.parent].copy()
    elif dual == "smooth":
        zf = np.vstack([nmap.S @ z[i] for i in range(3)])
    else:
        raise ValueError(f"dual must be 'smooth' or 'parent', got {dual!r}")
    return xf, sf, zf


def galerkin_chain(fine: ProjectionProblem, templates, maps) -> list:
    """The Galerkin coarse problems of ``fine`` on a chain of nested meshes.

    Parameters
    ----------
    fine : ProjectionProblem
        The problem on the finest mesh.
    templates : sequence of ProjectionProblem
        The problems of the coarser meshes, coarsest first (their operators, ``c``, areas
        and coordinates are used; ``M``, ``b`` and ``k`` are replaced).
    maps : sequence of NestedMap
        ``maps[i]`` maps mesh ``i`` to mesh ``i + 1`` (``len(templates)`` of them, the
        last one to the fine mesh).

    Returns
    -------
    list of ProjectionProblem
        Coarsest first, ``fine`` last.
    """
    if len(maps) != len(templates):
        raise ValueError("one map per coarse mesh is needed")
    chain = [fine]
    for tpl, nmap in zip(reversed(templates), reversed(maps)):
        chain.append(coarse_problem(chain[-1], tpl, nmap))
    return chain[::-1]


def solve_nested(problems, maps, *, level: float = 1e-2, dual: str = "smooth", **options):
    """Solve the last of a chain of nested problems by the interior point, each started
    from the coarser one's iterate.

    The coarsest problem starts cold; each iteration stores its first iterate with
    relative gap and residuals below ``level``, which :func:`prolong_iterate` carries to
    the next mesh as its start (the coarse solves are run to the end all the same; a
    production path would stop them there).

    Parameters
    ----------
    problems : sequence of ProjectionProblem
        Coarsest first (e.g. :func:`galerkin_chain`).
    maps : sequence of NestedMap
        ``maps[i]`` from mesh ``i`` to mesh ``i + 1``.
    level : float, optional
        Level of the iterate handed on.  On the walled bin 1e-2 was measured best
        (1e-1, 3e-2 and 1e-3 took 0-8 more fine iterations a step at 16k triangles).
    dual : {"smooth", "parent"}, optional
        How ``z`` is carried (:func:`prolong_iterate`).
    **options
        Passed to :func:`femsand.solvers.ipm.solve_ipm` on every level (``warm_levels``
        on the fine one only).

    Returns
    -------
    ProjectionSolution
        The fine solution; ``residuals["nested_iterations"]`` holds the iterations of
        every level up to the iterate it handed on (the fine one: all of them) and
        ``residuals["nested_cost"]`` their sum weighted by the level's triangles over the
        fine ones.
    """
    from femsand.solvers.ipm import solve_ipm

    problems = list(problems)
    if len(maps) != len(problems) - 1:
        raise ValueError("one map per pair of consecutive meshes is needed")
    opts = dict(options)
    opts.pop("start", None)
    fine_levels = opts.pop("warm_levels", None)
    start, its = None, []
    for i, p in enumerate(problems):
        last = i == len(problems) - 1
        if last:
            extra = {} if fine_levels is None else {"warm_levels": fine_levels}
        else:
            extra = {"warm_levels": (level,)}
        sol = solve_ipm(p, start=start, **extra, **opts)
        if last:
            its.append(sol.iterations)
            break
        st = sol.state
        hist = st["history"]
        its.append(next((j for j in range(1, len(hist)) if max(hist[j]) <= level), len(hist) - 1))
        start = prolong_iterate(problems[i + 1], maps[i], st["warm_x"][0], st["warm_z"][0], dual)
    T = problems[-1].ntri
    sol.residuals["nested_iterations"] = its
    sol.residuals["nested_cost"] = float(sum(n * p.ntri / T for n, p in zip(its, problems)))
    return sol


def centred(problem: ProjectionProblem, start, theta: float):
    """``start = (x, s, z)`` with ``z_0`` raised on every cone by one constant so that
    the relative gap is at least ``theta`` times the relative dual residual (``z_0``
    does not enter ``A^T z``: the residuals are unchanged, the cones more central)."""
    x, s, z = start
    if theta <= 0:
        return x, s, z
    Mx = problem.M @ x
    dres = _dual_residual(problem, start)
    denom = max(abs(float(x @ Mx)), abs(float(problem.b @ x)), 1e-300)
    gap = float(np.vdot(s, z))
    want = theta * dres * denom
    if gap < want:
        z = z.copy()
        z[0] += (want - gap) / float(s[0].sum())
    return x, s, z


class NestedSolver:
    """The projection problems of a run on the finest of nested meshes, each solved from
    the coarse levels' iterates, with every level's state kept between the steps.

    Each step's fine problem is restricted to the coarser meshes (:func:`galerkin_chain`);
    the coarse levels are solved up to their first iterate at relative gap and residuals
    ``level`` (``solve_ipm(stop_at=level)``: the iterates are those of a full solve), each
    handed on to the next finer one (:func:`prolong_iterate`, ``s`` pushed into the cones
    where the Dirichlet data make it leave them).  Measured on 20-step runs
    (benchmarks/bench_ipm_nested.py, nested meshes from 1k triangles, mean fine
    iterations per step at 4k / 16k / 65k / 262k triangles; the run's own warm start:
    walled bin 15.2 / 21.8 / 30.0 / 52.2, open disc 10.8 / 12.3 / 12.5):

    * ``coarse="parent"``, ``fine="parent"`` (as :func:`solve_nested`): bin 16.1 / 19.6 /
      20.4 / 25.7, disc 16.6 / 23.3 / 23.5 (the disc's point load leaves the carried
      start a relative dual residual of 0.8-0.9, against 0.2-0.35 on the bin);
    * ``coarse="warm"`` (every coarse level from its own previous step, so that only the
      finest coarse level is solved after the first step): bin 17.5 / 20.1 / 23.3;
      ``coarse="coarsest"``: 17.5 / 19.9 / 19.7;
    * ``theta=1`` (the carried start made central): bin 19.8 / 31.5 / 45.3;
    * ``fine="auto"``: bin 15.8 / 17.7 / 19.2 / 25.1, disc 10.8 / 12.3 / 12.5 (the warm
      start's).

    Parameters
    ----------
    templates : sequence of ProjectionProblem
        Problems of the coarser meshes, coarsest first (as :func:`galerkin_chain`).
    maps : sequence of NestedMap
        ``maps[i]`` from mesh ``i`` to mesh ``i + 1`` (the last one to the fine mesh).
    level : float, optional
        Level of the iterate a coarse level hands on (:func:`solve_nested`).
    coarse : {"parent", "coarsest", "warm"}, optional
        How the coarse levels start: ``"parent"``: the coarsest cold, each other one from
        the coarser iterate; ``"coarsest"``: the same, the coarsest from its own previous
        step (the run's warm start, :func:`~femsand.solvers.ipm.solve_ipm`'s
        ``warm_start="iterate"``); ``"warm"``: every coarse level from its own previous
        step.  A level started from its own previous step is solved to the end (its
        deeper iterates start its next step).
    fine : {"parent", "warm", "deep", "auto"}, optional
        How the fine level starts: ``"parent"``: from the coarse iterate; ``"warm"``: from
        its own previous step; ``"deep"``: from its own previous step where that start is
        a stored iterate of level ``deep`` or below, else from the coarse iterate;
        ``"auto"``: as ``"deep"``, and also from its own previous step where that is the
        previous solution shifted into the cones, or where the carried start's relative
        dual residual exceeds ``max_dres`` (then the chain is not solved again until the
        own start fails its tests).
    deep, max_dres : float, optional
        Thresholds of ``fine="deep"`` and ``"auto"``.
    theta : float, optional
        The carried starts are made central to ``theta`` (:func:`centred`; 0: as carried).
    coarse_options : dict, optional
        Passed to :func:`femsand.solvers.ipm.solve_ipm` on the coarse levels.
    free_nodes : sequence of ndarray of int, optional
        The free nodes of every level, coarsest first (node numbers of the fine mesh,
        whose first nodes are the coarse ones): needed to solve in a frame.
    **options
        Passed to :func:`femsand.solvers.ipm.solve_ipm` on the fine level.
    """

    def __init__(
        self,
        templates,
        maps,
        *,
        level=1e-2,
        coarse="parent",
        fine="parent",
        deep=3e-4,
        max_dres=0.5,
        theta=0.0,
        coarse_options=None,
        free_nodes=None,
        **options,
    ):
        if coarse not in ("parent", "coarsest", "warm") or fine not in (
            "parent",
            "warm",
            "deep",
            "auto",
        ):
            raise ValueError(f"unknown starts coarse={coarse!r}, fine={fine!r}")
        self.templates, self.maps = list(templates), list(maps)
        if len(self.maps) != len(self.templates):
            raise ValueError("one map per coarse mesh is needed")
        self.level, self.coarse, self.fine, self.theta = level, coarse, fine, theta
        self.deep, self.max_dres = deep, max_dres
        self.coarse_options = dict(coarse_options or {})
        self.free_nodes = None if free_nodes is None else [np.asarray(f) for f in free_nodes]
        self.options = options
        self.reset()

    def reset(self) -> None:
        """Forget the states of the previous steps."""
        self.states = [None] * (len(self.templates) + 1)
        self._carried_dres = 0.0

    def _own(self, i: int) -> bool:
        """Whether level ``i`` starts from its own previous step."""
        if self.states[i] is None:
            return False
        if i == len(self.templates):
            return self.fine == "warm"
        return self.coarse == "warm" or (self.coarse == "coarsest" and i == 0)

    def solve(
        self,
        problem: ProjectionProblem,
        warm=None,
        *,
        frame=None,
        reference: np.ndarray | None = None,
        **options,
    ) -> ProjectionSolution:
        """Solve the fine ``problem`` (the next step of the run).

        Parameters
        ----------
        problem : ProjectionProblem
            The fine problem (its ``M``, operators and ``k`` those of every step).
        warm : ProjectionSolution or dict, optional
            The fine level's previous state (default: the one this solver kept).
        frame : Frame, optional
            Solve every level for its increment over ``reference`` in this
            :class:`~femsand.solvers.frame.Frame` (the solver then needs ``free_nodes``).
        reference : ndarray (N,), optional
            The old surface at every node of the fine mesh (the coarse nodes are its
            first ones).
        **options
            Passed to :func:`femsand.solvers.ipm.solve_ipm` on the fine level, besides
            those given at construction.

        Returns
        -------
        ProjectionSolution
            As :func:`solve_nested` (``nested_iterations`` of the levels solved, coarsest
            first, and ``nested_cost``); ``residuals["nested_start"]`` is ``"warm"``
            where the fine level started from its own previous step, ``"nested"``
            otherwise.
        """
        from femsand.solvers.ipm import solve_ipm, warm_point

        opts = {**self.options, **options}
        nf = len(self.templates)
        templates, maps = self.templates, self.maps
        if frame is not None:
            if self.free_nodes is None:
                raise ValueError("a framed nested solve needs the free nodes of every level")
            refs = [np.asarray(reference, dtype=float)[fr] for fr in self.free_nodes]
            problem = frame.problem(problem, refs[-1])
            templates = [frame.problem(tp, r) for tp, r in zip(templates, refs[:-1])]
            # the increments of the Dirichlet nodes are zero
            maps = [dataclasses.replace(m, p0=np.zeros_like(m.p0)) for m in maps]

            def state_in(i, st):
                return frame.warm_in(st, refs[i]) if st else st

            def state_out(i, st):
                return frame.state_out(st, refs[i])

        else:

            def state_in(i, st):
                return st

            def state_out(i, st):
                return st

        if warm is not None:
            self.states[nf] = state_out(nf, state_in(nf, warm_state(warm)))
        fine_state = state_in(nf, self.states[nf])

        def finish(sol, **extra):
            self.states[nf] = state_out(nf, sol.state)
            sol.residuals.update(extra)
            if frame is not None:
                sol = frame.solution_out(sol, refs[-1])
            return sol

        if (
            self.fine in ("deep", "auto")
            and fine_state
            and opts.get("warm_start", "iterate") == "iterate"
        ):
            keys = ("warm_kappa", "warm_shift", "warm_shift_max")
            wp = warm_point(problem, fine_state, **{k: opts[k] for k in keys if k in opts})
            if wp is not None and (
                (wp[0] == "iterate" and wp[1] <= self.deep)
                or (
                    self.fine == "auto" and (wp[0] == "shift" or self._carried_dres > self.max_dres)
                )
            ):
                sol = solve_ipm(problem, **{**opts, "start": wp[2:], "warm": fine_state})
                return finish(
                    sol,
                    nested_iterations=[sol.iterations],
                    nested_cost=float(sol.iterations),
                    nested_start="warm",
                )
        chain = galerkin_chain(problem, templates, maps)
        lo = nf
        while lo > 0 and not self._own(lo):
            lo -= 1
        L = self.level
        start, its, cost = None, [], 0.0
        for i in range(lo, nf + 1):
            p = chain[i]
            if start is not None:
                start = _into_cones(p, start)
            if i == nf and start is not None and self.fine == "auto":
                self._carried_dres = _dual_residual(p, start)
                if self._carried_dres > self.max_dres:
                    start = None  # the fine level's own warm start (or the cold one)
            if start is not None and self.theta > 0:
                start = centred(p, start, self.theta)
            prev = state_in(i, self.states[i])
            if prev and start is None and i < nf and not self._own(i):
                prev = {"cache": prev.get("cache")}  # the pattern only: a cold start
            if i == nf:
                sol = solve_ipm(p, **{**opts, "start": start, "warm": prev})
                its.append(sol.iterations)
                cost += sol.iterations
                break
            extra: dict[str, Any]  # keyword arguments of solve_ipm
            if self.coarse == "warm" or (self.coarse == "coarsest" and i == 0):
                # solved to the end: its deeper iterates start its next step
                extra = dict(warm_levels=(L, 1e-3, 3e-4))
            else:
                # stopped at the iterate handed on (the first with gap and residuals <= L)
                extra = dict(warm_levels=(L,), stop_at=L)
            sol = solve_ipm(p, start=start, warm=prev, **extra, **self.coarse_options)
            st = sol.state
            self.states[i] = state_out(i, st)
            hist = st["history"]
            n = next((j for j in range(1, len(hist)) if max(hist[j]) <= L), len(hist) - 1)
            its.append(n)
            cost += n * p.ntri / problem.ntri
            if "warm_x" in st:
                xh, zh = st["warm_x"][0], st["warm_z"][0]
            else:  # started below the level: no iterate was stored
                xh, zh = st["x"], st["z"].T
            start = prolong_iterate(chain[i + 1], maps[i], xh, zh)
        how = "nested" if start is not None else "warm"
        return finish(sol, nested_iterations=its, nested_cost=float(cost), nested_start=how)


def _dual_residual(problem: ProjectionProblem, start) -> float:
    """Relative dual residual ``|M x - b + A^T z| / max(|b|, |M x|)`` of a start."""
    from femsand.solvers.cones import ConeMap

    x, _, z = start
    Mx = problem.M @ x
    r = Mx - problem.b + ConeMap(problem).transpose(z)
    scale = max(float(np.linalg.norm(problem.b)), float(np.linalg.norm(Mx)), 1e-300)
    return float(np.linalg.norm(r) / scale)


def _into_cones(problem: ProjectionProblem, start):
    """A carried start with ``s`` pushed into the cones where it is not strictly inside,
    as the cold start does (Dirichlet data that are not linear along the coarse edges
    give a child a slope its parent does not have); ``s = h - A x`` elsewhere."""
    x, s, z = start
    out = s[0] <= np.hypot(s[1], s[2])
    if out.any():
        s = s.copy()
        s[0, out] = np.hypot(s[1, out], s[2, out]) + 0.5 * problem.area[out] * problem.k[out]
    return x, s, z
