"""Where one interior-point step spends its time: assembly of H, numeric factorisation,
triangular solves, and the rest (cone algebra, residuals, step lengths).

Two one-step problems on the unit disc (open boundary), refined uniformly from about 4k
triangles (``--sizes``, e.g. ``262k,1M``):

* ``young``: a young pile, the first step of the growth run of ``bench_conic.py`` (point
  source Q = 1 at the centre on a flat support, ``dt = pi 0.9^3 / 60``);
* ``critical``: every triangle critical, a cone support ``c (1 - r)`` with the same point
  source at the apex, ``c`` chosen so that the steepest triangle of its P1 interpolant
  has slope ``0.98 k`` (the interpolant is steeper than the cone where a triangle
  holds the apex).

Each problem runs in a subprocess of its own (its peak RSS is its own), 1 BLAS thread.
Prints one row per problem and size: iterations, seconds per iteration in each part and
the share of the factorisation.

Usage::

    python benchmarks/bench_ipm_cost.py --sizes 262k,1M
    python benchmarks/bench_ipm_cost.py --sizes 1M --compare ../femsand-old   # side by side
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if os.path.isdir(os.path.join(_REPO, "femsand")) and _REPO not in sys.path:
    sys.path.insert(0, _REPO)

LEVEL = {"4k": 0, "16k": 1, "65k": 2, "262k": 3, "1M": 4}


def child(case: str, size: str) -> None:
    from threadpoolctl import threadpool_limits

    import femsand as fs

    threadpool_limits(1)
    dom = fs.Domain.disk(1.0, h=0.042)
    for _ in range(LEVEL[size]):
        dom = dom.refined()
    support = 0.0
    if case == "critical":
        from femsand.analysis.diagnostics import slope
        from femsand.mesh.p1 import p1_space

        x, y = dom.mesh.p
        cone = 1.0 - np.hypot(x, y)
        support = 0.98 * cone / slope(p1_space(dom.mesh), cone).max()
    model = fs.VariationalModel(dom, k=1.0, support=support, source=fs.PointSource((0, 0), 1.0))
    dt = np.pi * 0.9**3 / 60
    t0 = time.perf_counter()
    _, _, _, sol = model.step(model.h0, 0.0, dt)
    wall = time.perf_counter() - t0
    r = sol.residuals
    rest = r["time"] - r["time_factor"] - r["time_solve"] - r["time_assemble"] - r["time_setup"]
    print(
        json.dumps(
            dict(
                case=case,
                size=size,
                tri=dom.ntriangles,
                nodes=dom.nnodes,
                it=sol.iterations,
                solves=r["solves"],
                wall=wall,
                total=r["time"],
                setup=r["time_setup"],
                assemble=r["time_assemble"],
                factor=r["time_factor"],
                solve=r["time_solve"],
                rest=rest,
                binding=r.get("binding"),
                rss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            )
        )
    )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="262k")
    ap.add_argument("--cases", default="young,critical")
    ap.add_argument(
        "--compare",
        default=None,
        help="another checkout of femsand: each problem is run with both, one after the other",
    )
    ap.add_argument("--_child", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args._child:
        child(*args._child)
        return
    print(f"bench_ipm_cost: {' '.join(sys.argv)}; load {os.getloadavg()[0]:.2f}")
    roots = [("this", __file__)]
    if args.compare:
        roots.append(("other", os.path.join(args.compare, "benchmarks", "bench_ipm_cost.py")))
        print(f"this: {_REPO}; other: {os.path.abspath(args.compare)}")
    hdr = (
        f"{'code':5s} {'case':8s} {'tri':>8s} {'it':>3s} {'solves':>6s} {'s/it':>6s} | "
        f"{'assemble':>8s} "
        f"{'factor':>7s} {'solve':>7s} {'rest':>7s} (s/it) | {'factor %':>8s} "
        f"{'setup s':>7s} {'step s':>7s} {'MiB':>6s}"
    )
    print(hdr)
    print("-" * len(hdr))
    for size in args.sizes.split(","):
        for case, (label, script) in ((c, r) for c in args.cases.split(",") for r in roots):
            out = subprocess.run(
                [sys.executable, script, "--_child", case, size],
                capture_output=True,
                text=True,
                env={**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"},
            )
            if out.returncode != 0:
                print(
                    f"{label:5s} {case:8s} {size:>8s} FAILED: {out.stderr.strip().splitlines()[-1]}"
                )
                continue
            d = json.loads(out.stdout.strip().splitlines()[-1])
            it = d["it"]
            per = {k: d[k] / it for k in ("assemble", "factor", "solve", "rest")}
            print(
                f"{label:5s} {case:8s} {d['tri']:8d} {it:3d} {d['solves']:6d} "
                f"{d['total'] / it:6.3f} | "
                f"{per['assemble']:8.3f} {per['factor']:7.3f} {per['solve']:7.3f} "
                f"{per['rest']:7.3f}        | {100 * d['factor'] / d['total']:7.1f}% "
                f"{d['setup']:7.2f} {d['wall']:7.2f} {d['rss']:6.0f}",
                flush=True,
            )
    print(
        "s/it: seconds per interior-point iteration; assemble: H into its fixed pattern; "
        "factor: numeric Cholesky (the first includes the symbolic analysis); solve: "
        "triangular solves; rest: cone algebra, residuals, step lengths; setup: pattern "
        "and symbolic data; step s: the whole model step; MiB: peak RSS of the subprocess; "
        "code: this checkout or the one given by --compare"
    )


if __name__ == "__main__":
    main()
