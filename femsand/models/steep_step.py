"""One step of the general model on a support steeper than ``k``: the projection with
the bare nodes held at ``h0``, the sand they absorb routed down the support, iterated on
the bare set (the routing, the covered set and its update are in
:mod:`femsand.models.steep`).

The functions take the :class:`~femsand.models.variational.VariationalModel` whose step
they compute and use its space, mass matrix, configuration and the state it carries
between steps (``_bare``, ``_absorbed``, ``_transit``, ``_kind_cache``).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from femsand.analysis import diagnostics
from femsand.errors import ConvergenceError
from femsand.models.steep import cover_update
from femsand.solvers.projection import ProjectionProblem

__all__ = ["step_steep", "kind_problem", "relaxed", "squeeze", "thickness_eps"]


def kind_problem(model, bare: np.ndarray):
    """The projection of a bare set: free nodes, held nodes (open boundary and bare,
    both at ``h0``), the triangles with a free node and their bounds (``k`` on the
    covered ones, ``max(k, |grad h0|)`` where a node is bare or an edge between two
    held nodes is steeper than ``k``).  The last one is
    kept, so that consecutive steps with the same bare set reuse its factorisation."""
    key = bare.tobytes()
    hit = model._kind_cache.get("key")
    if hit == key:
        return model._kind_cache["value"]
    S, M, mesh = model.space, model.M, model.space.mesh
    held_mask = model._open_mask | bare
    f = np.flatnonzero(~held_mask)
    tris = np.flatnonzero((~held_mask)[mesh.t].any(axis=0))
    nodes = np.unique(mesh.t[:, tris].ravel())
    held = nodes[held_mask[nodes]]
    has_bare = relaxed(model, bare)
    kk = np.where(has_bare, model.steep.bound, model.k)
    Mf = M[f]
    Gx, Gy = S.Gx[tris], S.Gy[tris]
    hD = model.h0[held]
    problem = ProjectionProblem(
        M=Mf[:, f].tocsr(),
        b=np.zeros(f.size),
        Gx=Gx[:, f].tocsr(),
        Gy=Gy[:, f].tocsr(),
        c=np.column_stack((Gx[:, held] @ hD, Gy[:, held] @ hD)),
        area=S.area[tris],
        k=kk[tris],
        coords=S.mesh.p[:, f].T,
    )
    value = (problem, f, held, tris, Mf[:, held].tocsr(), ~has_bare)
    model._kind_cache = {"key": key, "value": value}
    return value


def relaxed(model, bare: np.ndarray) -> np.ndarray:
    """Triangles bounded by ``max(k, |grad h0|)`` instead of ``k``: those with a bare
    node, and those with an edge between two held nodes (bare or on the open
    boundary) steeper than ``k``, which no bound ``k`` could meet."""
    mesh, h0 = model.space.mesh, model.h0
    p, t = mesh.p, mesh.t
    held = model._open_mask | bare
    out = bare[t].any(axis=0)
    for a, b in ((0, 1), (1, 2), (2, 0)):
        ia, ib = t[a], t[b]
        rise = np.abs(h0[ia] - h0[ib])
        run = np.hypot(*(p[:, ia] - p[:, ib]))
        out |= held[ia] & held[ib] & (rise > model.k * run)
    return out


def squeeze(model, bare: np.ndarray, frozen: np.ndarray) -> np.ndarray:
    """``bare`` with the eligible nodes all of whose triangles are bounded by
    ``max(k, |grad h0|)`` made bare too (and ``frozen`` for the step): such a node
    can hold no sand on a slope (its admissible heights shrink to ``h0`` within the
    bound's slack, which an interior point cannot resolve), so it passes sand on."""
    t = model.space.mesh.t
    loose = relaxed(model, bare)
    some = np.zeros(bare.size, dtype=bool)
    some[t[:, ~loose].ravel()] = True
    squeezed = model.steep.eligible & ~bare & ~some
    frozen |= squeezed
    return bare | squeezed


def thickness_eps(model, h: np.ndarray) -> float:
    """Thickness below which a node counts as bare: far above the solvers' error
    in ``h`` (about 1e-6 of its range at the default tolerances), far below a
    mesh cell's worth of sand on the tested meshes."""
    scale = max(float(np.ptp(model.h0)), float(np.max(h - model.h0)), 1e-300)
    return 1e-6 * scale


def step_steep(model, h, F, dt, warm):
    """One step of the general model (supports steeper than ``k``): the projection
    with the bare nodes held at ``h0`` and their absorbed volume routed down the
    support, iterated on the bare set (:mod:`femsand.models.steep`)."""
    S, M, ss, n = model.space, model.M, model.steep, model.space.nnodes
    d = h - model.h0
    eps = thickness_eps(model, h)
    bare = model._bare.copy()
    bare &= d <= eps
    frozen = np.zeros(n, dtype=bool)
    bare = squeeze(model, bare, frozen)
    # first guess of the absorbed volume: the source and the sand on bare nodes,
    # plus what the slopes pushed into them in the previous step
    direct = dt * F + M @ (h - np.where(bare, model.h0, h))
    carry = model._transit  # sand still running down bare faces from the last step
    absorbed = np.where(bare, direct + model._absorbed + carry, 0.0)
    warm = dict(warm or {})
    seen = {bare.tobytes()}
    iters = solves = 0
    vol_scale = float(dt * np.abs(F).sum())
    sol, mismatch, scale = None, np.inf, np.inf
    for npass in range(1, model.max_cover_passes + 1):
        delivered, carried, _ = ss.route(bare, absorbed)
        load = np.where(bare, 0.0, dt * F + carry) + delivered  # volumes of the step
        problem, f, held, tris, MfD, covered = kind_problem(model, bare)
        b = M[f] @ h + load[f] - MfD @ model.h0[held]
        problem = dataclasses.replace(problem, b=b)
        if warm.get("x") is None or np.shape(warm["x"]) != (f.size,):
            warm["x"] = np.maximum(h[f], model.h0[f])
        try:
            sol = model._solve(problem, warm)
        except ConvergenceError as exc:
            # no admissible surface: the nodes without sand that are not bare yet are
            # the suspects (a cover reaching too far); hold them bare and try again
            fresh = ss.eligible & ~bare & (d <= eps)
            if fresh.any():
                frozen |= fresh
                bare = bare | fresh
                absorbed = np.where(fresh, direct + carry, absorbed)
                seen.add(bare.tobytes())
                warm = {"x": None}
                continue
            raise ConvergenceError(
                f"{exc} (pass {npass} of the bare set of the steep support: a sand "
                f"cover that joins held nodes steeper than k apart admits no surface)",
                residual=exc.residual,
                iterations=exc.iterations,
            ) from exc
        iters += sol.iterations
        solves += sol.linear_solves
        warm = dict(sol.state)
        solved = bare  # the bare set of this pass's surface
        h_new = model.h0.copy()
        h_new[f] = sol.x
        lam = np.zeros((S.area.size, 2))
        lam[tris] = sol.lam
        # reaction of every row: zero on the free ones, minus the absorbed volume on
        # the bare ones, minus the outflow on the open boundary
        reaction = (
            M @ (h_new - h)
            - np.where(bare, dt * F, load)
            + S.Gx.T @ (S.area * lam[:, 0])
            + S.Gy.T @ (S.area * lam[:, 1])
        )
        got = np.where(bare, -reaction, 0.0)
        scale = vol_scale + float(np.abs(got).sum()) + float(np.abs(M @ (h_new - h)).sum())
        transit = np.where(bare, got + carry - absorbed, 0.0)
        mismatch = float(np.abs(transit).sum())
        new_bare = cover_update(
            ss, model._k_node, bare, frozen, h_new, model.h0, eps, got, 1e-6 * scale
        )
        new_bare = squeeze(model, new_bare, frozen)
        same = np.array_equal(new_bare, bare)
        # the solvers' own noise in the reactions sets a floor (relative to the
        # volume under the surface): a step that moves nothing stops at once
        floor = 1e-10 * float(model._volumes @ np.abs(h_new))
        if same and mismatch <= model.transit_tol * scale + floor:
            break
        if not same:
            key = new_bare.tobytes()
            if key in seen:
                warnings.warn(
                    f"the bare set of a steep support cycles after {npass} passes "
                    f"(absorbed-volume mismatch {mismatch:.2e} of {scale:.2e}); the "
                    f"last pass is kept",
                    RuntimeWarning,
                    stacklevel=4,
                )
                break
            seen.add(key)
        # only sand runs down: a bare node the slopes draw sand from (a negative
        # absorbed volume, within the non-uniqueness of the reactions) routes none
        absorbed = np.where(new_bare, np.maximum(got + carry, 0.0), 0.0)
        if not same:
            # the source and the sand of the nodes that just became bare
            absorbed = np.where(new_bare & ~bare, direct + carry, absorbed)
        bare = new_bare
    else:
        if sol is None:
            raise ConvergenceError(
                f"no pass of the bare set of the steep support found an admissible "
                f"surface in {model.max_cover_passes} passes",
                iterations=iters,
            )
        warnings.warn(
            f"the bare set of a steep support did not settle in {model.max_cover_passes} "
            f"passes (absorbed-volume mismatch {mismatch:.2e} of {scale:.2e}); the "
            f"last pass is kept",
            RuntimeWarning,
            stacklevel=4,
        )
    ratio = diagnostics.max_slope_ratio(S, h_new, np.where(covered, model.k, np.inf))
    if not ratio <= 1.0 + 1e-3:
        raise ConvergenceError(
            f"the {model.solver} solver reported success but a covered triangle is "
            f"steeper than k (max |grad h| / k = {ratio:.6g})",
            residual=float(ratio - 1.0),
            iterations=iters,
        )
    bare = solved
    model._bare = bare
    model._absorbed = np.where(bare, got - direct, 0.0)
    model._transit = transit
    out = np.zeros_like(h)
    d_open = model.fixed
    out[d_open] = -reaction[d_open]
    flux_routed = ss.flux(S.mesh.p, carried, dt)
    lam_total = lam - dt * flux_routed  # q = -lam / dt
    drift = float((M @ (h_new - h)).sum() - dt * F.sum() + out.sum())
    sol.iterations, sol.linear_solves = iters, solves
    sol.lam = lam_total
    sol.residuals.update(
        volume_drift=drift,
        region_fraction=1.0,
        region_retries=0,
        cover_passes=npass,
        absorbed_mismatch=mismatch,
    )
    return h_new, lam_total, out, sol
