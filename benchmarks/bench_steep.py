"""Cost of a step on a support steeper than ``k`` (the general model) against the
convex variational inequality on the same mesh.

Two supports on the unit disk, k = 1, a unit point source at the centre, 10 steps:

* ``pit``: the conical pit ``h0 = 2 r`` (the pile fills its bottom);
* ``hill``: the conical hill ``h0 = 2 (0.4 - r)^+`` with the source on its apex (the
  grains run down the bare face and pile at its foot).

Each is run with its passes on the active region (``region="auto"``, the default) and
on the whole mesh, side by side with the flat support ``h0 = 0`` (the present VI, with
the default active region and on the whole mesh), same mesh, source and steps, in the
same process with one BLAS thread.  Reported: interior-point iterations per step,
passes of the bare-set fixed point per step, the mean share of the free nodes the
passes solved for, seconds per step and the ratios to the flat VI (default region).

    python benchmarks/bench_steep.py --h 0.05 0.03 0.02
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

import femsand as fs

SUPPORTS = {
    "pit": (lambda x, y: 2.0 * np.hypot(x, y), 0.5),
    "hill": (lambda x, y: 2.0 * np.maximum(0.4 - np.hypot(x, y), 0.0), 0.2),
    "flat": (0.0, None),
}


def one(dom, support, t_end, steps, region="auto"):
    model = fs.VariationalModel(
        dom, k=1.0, support=support, source=fs.PointSource((0, 0), 1.0), region=region
    )
    t0 = time.perf_counter()
    res = model.run(t_end=t_end, dt=t_end / steps)
    wall = time.perf_counter() - t0
    return res, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h", type=float, nargs="+", default=[0.05, 0.03, 0.02])
    ap.add_argument("--steps", type=int, default=10)
    args = ap.parse_args()
    with threadpool_limits(1):
        pools = [(p["internal_api"], p["num_threads"]) for p in threadpool_info()]
        print(f"BLAS thread pools: {pools}")
        print(
            f"{'case':>5} {'triangles':>9} {'it/step':>8} {'passes':>7} {'max':>4} "
            f"{'region':>6} {'s/step':>8} {'whole it':>8} {'whole s':>8} {'flat s/step':>11} "
            f"{'flat whole':>10} {'ratio':>6} {'whole ratio':>11} {'balance':>8}"
        )
        for h in args.h:
            dom = fs.Domain.disk(1.0, h=h, points=[(0.0, 0.0)])
            for case in ("pit", "hill"):
                support, t_end = SUPPORTS[case]
                res, _ = one(dom, support, t_end, args.steps)
                sw, _ = one(dom, support, t_end, args.steps, region="whole")
                flat, _ = one(dom, 0.0, t_end, args.steps)
                whole, _ = one(dom, 0.0, t_end, args.steps, region="whole")
                s, f = res.step_seconds.mean(), flat.step_seconds.mean()
                balance = max(res.balance_error.max(), sw.balance_error.max())
                print(
                    f"{case:>5} {dom.ntriangles:>9} {res.iterations.mean():>8.1f} "
                    f"{res.cover_passes.mean():>7.2f} {int(res.cover_passes.max()):>4} "
                    f"{res.region_fraction.mean():>6.2f} {s:>8.3f} {sw.iterations.mean():>8.1f} "
                    f"{sw.step_seconds.mean():>8.3f} {f:>11.3f} "
                    f"{whole.step_seconds.mean():>10.3f} {s / f:>6.2f} "
                    f"{sw.step_seconds.mean() / f:>11.2f} {balance:>8.1e}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
