"""Coarse-to-fine starts of the interior point on nested meshes of the walled bin.

The walled bin of ``bench_conic.py`` (disc source at (0.6, 0.4), k = 0.8, open top, dt 0.1)
on a chain of nested meshes: a gmsh mesh of about 1k triangles (``--base-h``, twice the
4k mesh size of ``bench_conic.py``) refined uniformly 1, 2, 3, 4 times (4k, 16k, 65k,
262k).  At each size in ``--sizes`` the run is made on the whole mesh (package defaults,
warm starts between the steps) and the projection problems of the steps in ``--at`` are
solved again:

* ``cold``: from the cold start;
* ``n@L``: from the iterate of the Galerkin coarse problem (one level coarser,
  ``M_c = P^T M P``, ``b_c = P^T b``: the fine problem restricted to the coarse P1
  functions, :mod:`femsand.solvers.nested`) at relative gap and residuals ``L``, carried
  to the fine mesh (``x`` interpolated, ``s = h - A x``, ``z`` smoothed: coarse nodal
  means interpolated, ``prolong_iterate(dual="smooth")``) and passed as ``start``;
* ``r@L``: the same recursively: the coarsest (1k) problem from its cold start, each finer
  one from the coarser iterate at level ``L``.

For each start: fine iterations and the cost-weighted total ``sum over levels of
iterations x (level triangles / fine triangles)``, where a coarse level counts the
iterations up to the iterate handed on.  ``dres0``: the carried start's (the last L)
relative dual residual on the fine problem, smoothed ``z`` and ``z`` of the parent (the
run's warm start would take a stored iterate only below ``warm_kappa L = 3 L`` and a
shifted solution below ``warm_shift_max = 0.1``).  ``edge`` columns: where the cones
limiting the steps lie (as in ``bench_ipm_blocking.py``, records of fewer than 1 % of the
cones within a factor 2 of the limiting one): the largest median distance of the
blocking cones of a step from the converged edge of the flowing region, in fine mesh
sizes, how far the median blocking cone travels from the source during the solve and
the share of the blocking-cone records on that edge.

``--variants``: every step of the run solved in turn, each level's state kept between
the steps (:class:`femsand.solvers.nested.NestedSolver`, level 1e-2; :data:`VARIANTS`):

* ``r``: the recursive start above (coarsest cold, each finer level from the coarser
  iterate), the coarse levels stopped at the iterate they hand on;
* ``r0w``: the coarsest level from its own previous step; ``w``: every coarse level from
  its own previous step (after the first step only the finest coarse level is solved);
* ``rc``: ``r`` with the carried start made central (``theta=1``);
* ``rd``: the fine level from its own previous step where that is a stored iterate of
  level 3e-4 or below; ``ra``: also where that is the shifted previous solution or where
  the carried start's relative dual residual exceeds 0.5 (``fine="auto"``, the model's
  ``start="nested"``);
* ``rg``, ``rag``: ``r``, ``ra`` with 2 centrality correctors on the fine level;
  ``wg``: the run's warm start with them (its first step from the chain).

Printed per variant: fine iterations per step (mean, max, every step), the cost-weighted
total and the seconds of the variant's 20 solves; ``run``: the run's warm start as
captured.  ``--case disc``: the open disc of ``bench_conic.py`` instead (point source,
k = 1, 20 steps to t = pi 0.9^3 / 3).

1 BLAS thread.  Usage::

    python benchmarks/bench_ipm_nested.py                       # 16k, 65k
    python benchmarks/bench_ipm_nested.py --sizes 4k,16k --at 2,5 --steps 5
    python benchmarks/bench_ipm_nested.py --sizes 4k,16k,65k --at none --full 0 \
        --variants r,ra,rag --case disc
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if os.path.isdir(os.path.join(_REPO, "femsand")) and _REPO not in sys.path:
    sys.path.insert(0, _REPO)

from bench_conic import BASE_H, limit_threads  # noqa: E402
from bench_ipm_blocking import SOURCE, Blocking, capture, centroids, classify  # noqa: E402

LEVEL = {"1k": 0, "4k": 1, "16k": 2, "65k": 3, "262k": 4}
GAPS = (1e-2, 1e-3, 1e-4)


#: Starts of the fine problems of a whole run, each step in turn, with the levels' states
#: kept between the steps (:class:`femsand.solvers.nested.NestedSolver`, level 1e-2).
VARIANTS = {
    "r": dict(coarse="parent"),
    "rc": dict(coarse="parent", theta=1.0),
    "r0w": dict(coarse="coarsest"),
    "w": dict(coarse="warm"),
    "rg": dict(coarse="parent", centrality=2),
    "rd": dict(coarse="parent", fine="deep"),
    "rd1": dict(coarse="parent", fine="deep", deep=1e-3),
    "rgg": dict(coarse="parent", centrality=2, coarse_options=dict(centrality=2)),
    "rg3": dict(coarse="parent", centrality=3),
    "wg": dict(fine="warm", centrality=2),
    "ra": dict(fine="auto"),
    "rag": dict(fine="auto", centrality=2),
}


def case(name: str, base_h: float | None):
    """(coarsest domain, model keywords, dt) of the walled bin or the open disc."""
    import femsand as fs

    if name == "bin":
        h = 2 * BASE_H["bin"] if base_h is None else base_h
        base = fs.Domain.rectangle((0.0, 0.0), (2.0, 1.0), h=h, open="top")
        kw = dict(k=0.8, support=0.0, source=fs.DiskSource((0.6, 0.4), 0.1, 1.0))
        return base, kw, 0.1
    h = 2 * BASE_H["disc"] if base_h is None else base_h
    base = fs.Domain.disk(1.0, h=h)
    kw = dict(k=1.0, support=0.0, source=fs.PointSource((0.0, 0.0), 1.0))
    return base, kw, np.pi * 0.9**3 / 3 / 20


def chain(base_h: float | None, top: int, name: str = "bin"):
    """Models (whole mesh, package defaults) on the nested meshes 0..top and the maps
    between consecutive ones."""
    import femsand as fs
    from femsand.solvers.nested import nested_map

    base, kw, _ = case(name, base_h)
    models = [
        fs.VariationalModel(base.refined(i), solver="ipm", region="whole", **kw)
        for i in range(top + 1)
    ]
    maps = [None] + [
        nested_map(
            models[i - 1].domain.mesh,
            models[i].domain.mesh,
            models[i - 1].free,
            models[i].free,
            models[i - 1].h0,
        )
        for i in range(1, top + 1)
    ]
    return models, maps


def first_below(hist, level: float) -> int:
    """Iteration at which the solve first had gap and residuals below ``level``."""
    for i, r in enumerate(hist):
        if i > 0 and max(r) <= level:
            return i
    return len(hist) - 1


def edge_distance(problem, sol, records, hmesh) -> float:
    """Largest (over the records) median distance of the blocking cones from the
    converged edge of the flowing region, in mesh sizes."""
    from scipy.spatial import cKDTree

    if not records:
        return float("nan")
    _, edge = classify(problem, sol)
    c = centroids(problem)
    if not edge.any():
        return float("nan")
    tree = cKDTree(c[edge])
    return max(float(np.median(tree.query(c[r])[0])) for r in records) / hmesh


def edge_share(problem, sol, records) -> float:
    """Share of the blocking-cone records on the converged edge of the flowing region."""
    if not records:
        return float("nan")
    _, edge = classify(problem, sol)
    return float(edge[np.concatenate(records)].mean())


def travel(problem, records, hmesh) -> float:
    """How far the median blocking cone moves from the source during a solve, in mesh
    sizes (as in ``bench_ipm_blocking.py``)."""
    if not records:
        return float("nan")
    c = centroids(problem)
    dist = [np.median(np.hypot(*(c[r] - SOURCE).T)) for r in records]
    return (max(dist) - min(dist)) / hmesh


def solve(problem, **opts):
    from femsand.solvers.ipm import solve_ipm

    return solve_ipm(problem, **opts)


def coarse_chain(problem_f, models, maps, level: int) -> dict:
    """The Galerkin coarse problems of ``problem_f`` down to the coarsest mesh, by level."""
    from femsand.solvers.nested import coarse_problem

    probs = {level: problem_f}
    for lv in range(level, 0, -1):
        probs[lv - 1] = coarse_problem(probs[lv], models[lv - 1].problem, maps[lv])
    return probs


def recursive(probs: dict, maps, level: int, L: float):
    """The coarsest problem from its cold start, each finer one from the coarser iterate at
    level ``L``: (fine solution, cost-weighted iterations, blocking-cone records)."""
    from femsand.solvers.nested import prolong_iterate

    T = probs[level].ntri
    cost, prev = 0.0, None
    for lv in range(0, level + 1):
        p = probs[lv]
        if prev is None:
            s = solve(p, warm_levels=(L,))
        elif lv < level:
            s = solve(p, start=prolong_iterate(p, maps[lv], *prev), warm_levels=(L,))
        else:
            with Blocking() as blk:
                s = solve(p, start=prolong_iterate(p, maps[lv], *prev))
            return s, cost + s.iterations, blk.records
        # a coarse level counts its iterations up to the iterate it hands on
        cost += first_below(s.state["history"], L) * p.ntri / T
        prev = (s.state["warm_x"][0], s.state["warm_z"][0])


def nested_solves(problem_f, models, maps, level: int, hmesh: float):
    """Two-level and recursive starts of one fine problem: dict of results."""
    from femsand.errors import ConvergenceError
    from femsand.solvers.cones import ConeMap
    from femsand.solvers.nested import prolong_iterate

    out = {}
    T = problem_f.ntri
    probs = coarse_chain(problem_f, models, maps, level)
    st = solve(probs[level - 1], warm_levels=GAPS).state
    M, b = problem_f.M, problem_f.b
    cm = ConeMap(problem_f)
    for i, L in enumerate(st["warm_levels"]):
        xc, zc = st["warm_x"][i], st["warm_z"][i]
        xf, sf, zf = prolong_iterate(problem_f, maps[level], xc, zc)
        r = M @ xf - b
        nrm = max(np.linalg.norm(b), np.linalg.norm(M @ xf))
        zp = prolong_iterate(problem_f, maps[level], xc, zc, "parent")[2]
        with Blocking() as blk:
            try:
                sol = solve(problem_f, start=(xf, sf, zf))
            except ConvergenceError:  # printed as -1: not solved in 80 iterations
                sol = None
        nc = first_below(st["history"], L)
        if sol is None:
            out[("n", L)] = dict(fine=-1, cost=np.nan, dres0=np.nan, dres_p=np.nan)
            out[("n", L)].update(edge=np.nan, x=np.full(problem_f.n, np.nan))
            continue
        out[("n", L)] = dict(
            fine=sol.iterations,
            cost=sol.iterations + nc * probs[level - 1].ntri / T,
            dres0=np.linalg.norm(r + cm.transpose(zf)) / nrm,
            dres_p=np.linalg.norm(r + cm.transpose(zp)) / nrm,
            edge=edge_distance(problem_f, sol, blk.records, hmesh),
            x=sol.x,
        )
    for L in GAPS:
        sol, cost, records = recursive(probs, maps, level, L)
        out[("r", L)] = dict(
            fine=sol.iterations,
            cost=cost,
            edge=edge_distance(problem_f, sol, records, hmesh),
            travel=travel(problem_f, records, hmesh),
            share=edge_share(problem_f, sol, records),
            x=sol.x,
        )
    return out


def run_variants(problems, iters, models, maps, level: int, variants, t0: float) -> None:
    """Every step of the run solved in turn from each start of ``variants``
    (:data:`VARIANTS`): fine iterations and cost per step, mean and max."""
    from femsand.errors import ConvergenceError
    from femsand.solvers.nested import NestedSolver

    templates = [m.problem for m in models[:level]]
    fine = {"run": list(iters)}
    cost = {"run": [float(i) for i in iters]}
    for v in variants:
        ns = NestedSolver(templates, maps[1 : level + 1], **VARIANTS[v])
        fine[v], cost[v] = [], []
        tv = time.perf_counter()
        for p in problems:
            try:
                sol = ns.solve(p)
            except ConvergenceError as exc:  # printed as -1, and the variant stops
                print(f"{'':7s} {v:>4s}: step {len(fine[v]) + 1}: {exc}", flush=True)
                fine[v].append(-1)
                cost[v].append(np.nan)
                break
            fine[v].append(sol.iterations)
            cost[v].append(sol.residuals["nested_cost"])
        print(
            f"{'':7s} {v:>4s}: fine mean {np.mean(fine[v]):5.1f}, max {max(fine[v]):3d}; "
            f"cost mean {np.mean(cost[v]):5.1f}, max {max(cost[v]):5.1f} "
            f"(per step: {' '.join(map(str, fine[v]))}); {time.perf_counter() - tv:.0f} s",
            flush=True,
        )
    if "r" in fine and len(fine["r"]) == len(iters):
        best = np.minimum(fine["run"], fine["r"])
        print(
            f"{'':7s} the better of run and r at each step (known afterwards): mean "
            f"{best.mean():.1f}, max {best.max()}",
            flush=True,
        )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="16k,65k")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--at", default="2,5,10,15,20", help="steps (1-based) solved again")
    ap.add_argument("--gaps", default="1e-2,1e-3,1e-4", help="levels L of the starts")
    ap.add_argument("--case", default="bin", choices=("bin", "disc"))
    ap.add_argument(
        "--base-h", type=float, default=None, help="coarsest mesh size (twice bench_conic's)"
    )
    ap.add_argument(
        "--variants",
        default="",
        help=f"starts solved at every step of the run, in turn ({', '.join(VARIANTS)})",
    )
    ap.add_argument(
        "--full",
        type=float,
        default=1e-2,
        help="level of the recursive start solved at every step of the run (0: none)",
    )
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    limit_threads(args.threads)
    at = [] if args.at.lower() in ("", "none") else [int(a) for a in args.at.split(",")]
    variants = [v for v in args.variants.split(",") if v]
    for v in variants:
        if v not in VARIANTS:
            raise SystemExit(f"unknown variant {v!r}; choose from {', '.join(VARIANTS)}")
    global GAPS
    GAPS = tuple(float(g) for g in args.gaps.split(","))
    sizes = args.sizes.split(",")
    print(
        f"bench_ipm_nested: {' '.join(sys.argv)}; "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; load {os.getloadavg()[0]:.2f}"
    )
    models, maps = chain(args.base_h, max(LEVEL[s] for s in sizes), args.case)
    dt = case(args.case, args.base_h)[2]
    print(f"case: {args.case}, dt {dt:.4g}")
    print("meshes: " + ", ".join(f"{m.problem.ntri}" for m in models) + " triangles")
    gl = [f"{L:.0e}" for L in GAPS]
    hdr = (
        f"{'tri':>7s} {'step':>4s} {'cold':>4s} {'run':>4s} | "
        + " ".join(f"{'n@' + g:>8s}" for g in gl)
        + " | "
        + " ".join(f"{'r@' + g:>8s}" for g in gl)
        + " | "
        + " ".join(f"{'cost n@' + g:>12s}" for g in gl)
        + " "
        + " ".join(f"{'cost r@' + g:>12s}" for g in gl)
        + " | "
        + f"{'dres0 sm':>8s} {'parent':>6s}"
        + f" | {'edge cold':>9s} {'edge n':>6s} {'edge r':>6s} | {'trav cold':>9s} "
        f"{'trav r':>6s} | {'on edge cold':>12s} {'r':>5s} | {'dx':>7s} {'s':>6s}"
    )
    print(hdr)
    print("-" * len(hdr))
    for size in sizes:
        lv = LEVEL[size]
        t0 = time.perf_counter()
        model = models[lv]
        problems, iters = capture(model, max([args.steps, *at]), dt)
        hmesh = model.domain.mesh_size
        for step in at:
            p = problems[step - 1]
            with Blocking() as blk:
                # the cold start needs more than the default 80 iterations at 262k
                cold = solve(p, warm_start=False, max_iter=300)
            ec = edge_distance(p, cold, blk.records, hmesh)
            tc = travel(p, blk.records, hmesh)
            sc = edge_share(p, cold, blk.records)
            res = nested_solves(p, models, maps, lv, hmesh)
            dx = max(float(np.abs(r["x"] - cold.x).max()) for r in res.values()) / max(
                float(np.abs(cold.x).max()), 1e-300
            )
            n_edge = np.nanmax([res[("n", L)]["edge"] for L in GAPS])
            r_edge = np.nanmax([res[("r", L)]["edge"] for L in GAPS])
            print(
                f"{p.ntri:7d} {step:4d} {cold.iterations:4d} {iters[step - 1]:4d} | "
                + " ".join(f"{res[('n', L)]['fine']:8d}" for L in GAPS)
                + " | "
                + " ".join(f"{res[('r', L)]['fine']:8d}" for L in GAPS)
                + " | "
                + " ".join(f"{res[('n', L)]['cost']:12.1f}" for L in GAPS)
                + " "
                + " ".join(f"{res[('r', L)]['cost']:12.1f}" for L in GAPS)
                + " | "
                + f"{res[('n', GAPS[-1])]['dres0']:8.2f} {res[('n', GAPS[-1])]['dres_p']:6.2f}"
                + f" | {ec:9.1f} {n_edge:6.1f} {r_edge:6.1f} | {tc:9.1f} "
                f"{res[('r', GAPS[0])]['travel']:6.1f} | {sc:12.2f} "
                f"{res[('r', GAPS[0])]['share']:5.2f} | {dx:7.1e} "
                f"{time.perf_counter() - t0:6.1f}",
                flush=True,
            )
        line = (
            f"{'':7s} over the {len(iters)} steps: run (warm) mean {np.mean(iters):.1f}, "
            f"max {max(iters)}"
        )
        if args.full > 0:
            fine, cost = [], []
            for i, p in enumerate(problems):
                sol, c, _ = recursive(coarse_chain(p, models, maps, lv), maps, lv, args.full)
                fine.append(sol.iterations)
                cost.append(c)
                print(f"{'':7s} step {i + 1}: r@{args.full:.0e} fine {fine[-1]}", flush=True)
            line += (
                f"; r@{args.full:.0e} fine mean {np.mean(fine):.1f}, max {max(fine)}, "
                f"cost mean {np.mean(cost):.1f}, max {max(cost):.1f} "
                f"(per step: {' '.join(map(str, fine))})"
            )
        print(line + f"; {time.perf_counter() - t0:.0f} s", flush=True)
        if variants:
            run_variants(problems, iters, models, maps, lv, variants, t0)
    print(
        "cold / run: fine iterations from the cold start / in the run (warm start); n@L: "
        "fine iterations from the two-level nested start at level L (-1: not solved in 80); "
        "r@L: recursive (from the 1k mesh); cost: sum over levels of iterations x "
        "triangles / fine triangles; "
        "dres0 sm / parent: relative dual residual of the carried start (last L) with the "
        "smoothed z / the parent's z; edge: largest median distance "
        "of the blocking cones from the converged edge of the flowing region (mesh sizes; "
        "n, r: the largest over the levels L); trav: how far the median blocking cone moves from "
        "the source during the solve (mesh sizes; cold and r at the first L); on edge: share "
        "of the blocking-cone records on the converged edge of the flowing region (cold, r "
        "at the first L); dx: largest "
        "max-norm difference of the nested answers from the cold one, relative to max|x|"
    )


if __name__ == "__main__":
    main()
