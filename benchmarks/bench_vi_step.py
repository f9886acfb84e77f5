"""Cost of the variational-model step per solver: iterations, linear solves, time.

A cone grows under a unit point source on an open unit disk (the demo problem) for
``--steps`` steps up to the time its foot reaches r = 0.9.  Every solver runs the same
steps in the same process; the table also gives the max difference to Clarabel.

    python benchmarks/bench_vi_step.py --h 0.04 0.02 --steps 5 --solvers ipm al clarabel alg2
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

import femsand as fs


def run(h: float, steps: int, solvers: list[str], alg2_tol: float) -> list[dict]:
    dom = fs.Domain.disk(1.0, h=h)
    t_end = fs.analytic.cone_arrival_time(0.9)
    rows, ref = [], None
    for name in ["clarabel"] + [s for s in solvers if s != "clarabel"]:
        tol = alg2_tol if name == "alg2" else None
        model = fs.VariationalModel(
            dom, k=1.0, source=fs.PointSource((0, 0), 1.0), solver=name, tol=tol
        )
        t0 = time.perf_counter()
        res = model.run(t_end=t_end, dt=t_end / steps)
        wall = time.perf_counter() - t0
        if name == "clarabel":
            ref = res
        rows.append(
            dict(
                tri=dom.ntriangles,
                solver=name,
                tol=model.tol,
                it=res.iterations.mean(),
                it_max=res.iterations.max(),
                ls=res.linear_solves.mean(),
                step=res.step_seconds.mean(),
                total=wall,
                diff=np.abs(res.h - ref.h).max() / ref.h.max(),
                apex=res.h.max() / fs.analytic.cone_height(t_end) - 1,
            )
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h", type=float, nargs="+", default=[0.04, 0.02])
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--solvers", nargs="+", default=["ipm", "al", "clarabel", "alg2"])
    ap.add_argument(
        "--alg2-tol",
        type=float,
        default=1e-6,
        help="ALG2 tolerance (at 1e-8 it misses it within 50000 iterations on the "
        "4652-triangle mesh)",
    )
    ap.add_argument("--threads", type=int, default=1, help="BLAS threads (default 1)")
    a = ap.parse_args()
    with threadpool_limits(a.threads):
        blas = [(i["internal_api"], i["num_threads"]) for i in threadpool_info()]
        print(f"BLAS thread pools: {blas}")
        print(
            f"{'triangles':>9} {'solver':>9} {'tol':>7} {'it/step':>8} {'it max':>7} "
            f"{'solves':>8} {'s/step':>8} {'total s':>8} {'|h-h_clar|':>10} {'apex err':>9}"
        )
        for h in a.h:
            for r in run(h, a.steps, a.solvers, a.alg2_tol):
                print(
                    f"{r['tri']:9d} {r['solver']:>9} {r['tol']:7.0e} {r['it']:8.1f} "
                    f"{r['it_max']:7d} {r['ls']:8.1f} {r['step']:8.3f} {r['total']:8.2f} "
                    f"{r['diff']:10.2e} {r['apex']:+9.2e}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
