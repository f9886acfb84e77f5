"""What limits the interior point's steps on the walled bin, and why its iteration count
grows with the mesh.

The walled bin of ``bench_conic.py`` (disc source at (0.6, 0.4), open top) is run for
``--steps`` steps on the whole mesh at ``--sizes``; chosen steps (``--at``) are then
solved again from the cold start while every step-length computation records its
*blocking cones*: the triangles whose cone limits the step to within a factor 2 of
the step taken, where fewer than 1 % of the cones limit a step below 1.  Each
blocking cone is classified by the converged answer:

* ``flowing``: critical slope and flux above 1e-4 of the largest (strict complementarity);
* ``at rest``: critical slope, flux below that (nearly degenerate cones);
* ``below``: slope below k (the cone's constraint inactive).

and by whether it lies on the *edge of the flowing region* (a flowing triangle with an
at-rest neighbour through a node, or the other way round).  Printed per size and step:
iterations of the run (warm start) and cold, the share of the triangles in each class,
the share of the blocking-cone records on the edge of the flowing region, and the
distance the blocking cones travel from the source during the solve (in mesh sizes).

1 BLAS thread.  Usage::

    python benchmarks/bench_ipm_blocking.py                  # 4k, 16k, 65k
    python benchmarks/bench_ipm_blocking.py --sizes 4k,16k --at 5,15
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

from bench_conic import case_setup, limit_threads  # noqa: E402

SOURCE = np.array([0.6, 0.4])


def capture(model, steps: int, dt: float = 0.1):
    """Run ``model`` for ``steps`` steps of ``dt``: the projection problems of every
    step and the iterations of their (warm-started) interior-point solves."""
    from femsand.models import variational

    problems, iters = [], []
    solve = variational.BACKENDS["ipm"]

    def recording(problem, **opts):
        sol = solve(problem, **opts)
        problems.append(problem)
        iters.append(sol.iterations)
        return sol

    variational.BACKENDS["ipm"] = recording
    try:
        model.run(steps * dt, dt)
    finally:
        variational.BACKENDS["ipm"] = solve
    return problems, iters


def capture_run(size: str, steps: int):
    """The bin run on the whole mesh: (domain, problems of every step, warm iterations
    of every step)."""
    import femsand as fs

    dom, kw, _, dt = case_setup("bin", size)
    model = fs.VariationalModel(dom, solver="ipm", region="whole", **kw)
    problems, iters = capture(model, steps, dt)
    return dom, problems, iters


class Blocking:
    """While active, records at every step-length computation of the interior point
    the cones within a factor 2 of the limiting one, where fewer than 1 % of the cones
    limit a step below 1 (not the uniform end game); ``records`` is the list of their
    index arrays."""

    def __enter__(self):
        from femsand.solvers import cones

        self.records = []
        self._orig = cones.NTScaling.max_step
        orig, records = self._orig, self.records

        def recording(W, *ds):
            worst = W.step_ratios(ds) if ds else None
            if worst is not None and worst.max() > 1.0:
                blk = np.flatnonzero(worst >= 0.5 * worst.max())
                if blk.size <= 0.01 * worst.size:
                    records.append(blk)
            return orig(W, *ds)

        cones.NTScaling.max_step = recording
        return self

    def __exit__(self, *exc):
        from femsand.solvers import cones

        cones.NTScaling.max_step = self._orig


def blocking_solve(problem):
    """Cold solve recording the blocking cones (:class:`Blocking`); returns (solution,
    list of index arrays)."""
    from femsand.solvers.ipm import solve_ipm

    with Blocking() as blk:
        sol = solve_ipm(problem, warm_start=False)
    return sol, blk.records


def classify(problem, sol):
    """Class of every triangle (0 flowing, 1 at rest, 2 below k) and the edge of the
    flowing region (boolean per triangle)."""
    g = np.column_stack(
        (problem.Gx @ sol.x + problem.c[:, 0], problem.Gy @ sol.x + problem.c[:, 1])
    )
    slope = np.sqrt((g * g).sum(axis=1))
    flux = np.sqrt((sol.lam * sol.lam).sum(axis=1))
    critical = slope >= problem.k * (1 - 1e-4)
    flowing = critical & (flux > 1e-4 * flux.max())
    cls = np.where(flowing, 0, np.where(critical, 1, 2))
    # triangles sharing a free node with a triangle of the other kind (flowing / at rest)
    inc = (abs(problem.Gx) + abs(problem.Gy)).tocsr()
    inc.data[:] = 1.0
    near_flow = (inc.T @ flowing.astype(float)) > 0
    near_rest = (inc.T @ (cls == 1).astype(float)) > 0
    edge = ((cls == 1) & ((inc @ near_flow) > 0)) | (flowing & ((inc @ near_rest) > 0))
    return cls, edge


def centroids(problem):
    inc = (abs(problem.Gx) + abs(problem.Gy)).tocsr()
    inc.data[:] = 1.0
    cnt = np.asarray(inc.sum(axis=1)).ravel()
    xy = np.asarray(problem.coords)
    return np.column_stack((inc @ xy[:, 0], inc @ xy[:, 1])) / cnt[:, None]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="4k,16k,65k")
    ap.add_argument("--steps", type=int, default=15)
    ap.add_argument("--at", default="2,5,15", help="steps (1-based) solved again cold")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    limit_threads(args.threads)
    at = [int(a) for a in args.at.split(",")]
    print(f"bench_ipm_blocking: {' '.join(sys.argv)}; load {os.getloadavg()[0]:.2f}")
    hdr = (
        f"{'tri':>7s} {'step':>4s} {'it run':>6s} {'it cold':>7s} | {'flowing':>7s} "
        f"{'at rest':>7s} {'below':>7s} | {'records':>7s} {'on edge':>7s} "
        f"{'edge share':>10s} {'edge tri':>8s} | {'travel':>6s} {'s':>6s}"
    )
    print(hdr)
    print("-" * len(hdr))
    for size in args.sizes.split(","):
        t0 = time.perf_counter()
        dom, problems, iters = capture_run(size, max(max(at), 1))
        hmesh = dom.mesh_size
        for step in at:
            problem = problems[step - 1]
            sol, records = blocking_solve(problem)
            cls, edge = classify(problem, sol)
            allrec = np.concatenate(records) if records else np.zeros(0, int)
            share = np.bincount(cls, minlength=3) / cls.size
            on_edge = float(edge[allrec].mean()) if allrec.size else np.nan
            # how far from the source the blocking cones get during the solve
            c = centroids(problem)
            dist = [np.median(np.hypot(*(c[r] - SOURCE).T)) for r in records]
            travel = (max(dist) - min(dist)) / hmesh if dist else np.nan
            print(
                f"{problem.ntri:7d} {step:4d} {iters[step - 1]:6d} {sol.iterations:7d} | "
                f"{share[0]:7.3f} {share[1]:7.3f} {share[2]:7.3f} | {allrec.size:7d} "
                f"{int(edge[allrec].sum()):7d} {on_edge:10.2f} {edge.mean():8.3f} | {travel:6.1f} "
                f"{time.perf_counter() - t0:6.1f}",
                flush=True,
            )
    print(
        "it run: iterations of the step in the run (warm start); it cold: from the cold "
        "start; flowing / at rest / below: shares of the triangles (critical with flux "
        "above 1e-4 of the largest / critical without / slope below k); records: "
        "blocking-cone records over all step-length computations of the cold solve; on "
        "edge: those on the edge of the flowing region; edge share: their share; edge "
        "tri: the edge's share of all triangles; travel: how far "
        "the median blocking cone moves from the source during the solve, in mesh sizes"
    )


if __name__ == "__main__":
    main()
