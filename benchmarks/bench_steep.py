"""Cost of a step of the general model (supports steeper than ``k``) against the convex
step on the same mesh, source and steps.

Cases (k = 1 unless said, a unit point source, 10 steps):

* ``pit``: the conical pit ``h0 = 2 r`` on the unit disk, source at its bottom, to t = 0.5;
* ``hill``: the conical hill ``h0 = 2 (0.4 - r)^+``, source on its apex, to t = 0.2;
* ``pile``: a second pour at k = 0.99 at (0.3, 0) on the surface of a k = 1 pile grown
  from the centre to t = 0.5, to t = 0.3 (the convex step: the same pour at k = 1.001);
* ``dem``: the West Bijou gully DEM (3 m cells, 1680-1725 m, ``meshes/west_bijou_gully.asc``),
  50 m^3/s at its centre, k = 0.5, ten 1 s steps (the convex step: k = 0.9, which no
  triangle exceeds).

Every case runs beside its convex step (the flat support ``h0 = 0`` for the pit and the
hill), in rounds through all of them with one BLAS thread; the ratio is the median over
the rounds of each round's ratio of seconds per step (the machine is shared: a ratio
within a round compares runs made seconds apart).  Reported: interior-point iterations
and passes per step, seconds per step, the ratio with its range, and the largest
measured step balance relative to the step's volume scale.

    python benchmarks/bench_steep.py [--h 0.05 0.03 0.02] [--cases pit hill pile dem]
        [--repeat 3]
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

import femsand as fs

ROOT = Path(__file__).resolve().parents[1]


def _pit(h):
    dom = fs.Domain.disk(1.0, h=h, points=[(0.0, 0.0)])
    src = fs.PointSource((0, 0), 1.0)
    steep = dict(k=1.0, support=lambda x, y: 2.0 * np.hypot(x, y), source=src)
    return dom, steep, dict(k=1.0, source=src), 0.5


def _hill(h):
    dom = fs.Domain.disk(1.0, h=h, points=[(0.0, 0.0)])
    src = fs.PointSource((0, 0), 1.0)
    steep = dict(k=1.0, support=lambda x, y: 2.0 * np.maximum(0.4 - np.hypot(x, y), 0.0))
    steep["source"] = src
    return dom, steep, dict(k=1.0, source=src), 0.2


def _pile(h):
    dom = fs.Domain.disk(1.0, h=h)
    old = fs.VariationalModel(dom, k=1.0, source=fs.PointSource((0, 0), 1.0))
    h1 = old.run(t_end=0.5, dt=0.05).h
    src = fs.PointSource((0.3, 0.0), 1.0)
    return dom, dict(k=0.99, support=h1, source=src), dict(k=1.001, support=h1, source=src), 0.3


def _dem(h):
    dom, h0 = fs.grid_domain(ROOT / "meshes" / "west_bijou_gully.asc")
    c = dom.mesh.p.mean(axis=1)
    src = fs.PointSource(tuple(c), 50.0)
    return dom, dict(k=0.5, support=h0, source=src), dict(k=0.9, support=h0, source=src), 10.0


CASES = {"pit": _pit, "hill": _hill, "pile": _pile, "dem": _dem}


def _run(dom, kw, t_end, steps):
    return fs.VariationalModel(dom, **kw).run(t_end=t_end, dt=t_end / steps)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h", type=float, nargs="+", default=[0.05, 0.03, 0.02])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--cases", nargs="+", default=["pit", "hill", "pile", "dem"], choices=CASES)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    commit = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    with threadpool_limits(1):
        pools = [(p["internal_api"], p["num_threads"]) for p in threadpool_info()]
        print(f"femsand {fs.__version__} at {commit or '?'}; BLAS thread pools: {pools}")
        print(
            f"{'case':>5} {'triangles':>9} {'it/step':>8} {'passes':>7} {'max':>4} "
            f"{'s/step':>8} {'convex':>8} {'ratio':>6} {'range':>10} {'balance':>8}"
        )
        for case in args.cases:
            for h in args.h if case != "dem" else [None]:
                dom, steep, convex, t_end = CASES[case](h)
                steep_t, convex_t = [], []
                for _ in range(args.repeat):
                    res = _run(dom, steep, t_end, args.steps)
                    ref = _run(dom, convex, t_end, args.steps)
                    steep_t.append(res.step_seconds.mean())
                    convex_t.append(ref.step_seconds.mean())
                st, ct = np.array(steep_t), np.array(convex_t)
                ratio = st / ct
                scale = np.maximum(np.maximum(res.volume[1:], np.diff(res.inflow)), 1e-300)
                bal = np.abs(res.step_balance / scale).max()
                print(
                    f"{case:>5} {dom.ntriangles:>9} {res.iterations.mean():>8.1f} "
                    f"{res.passes.mean():>7.2f} {int(res.passes.max()):>4} {st.min():>8.3f} "
                    f"{ct.min():>8.3f} {np.median(ratio):>6.2f} "
                    f"{f'{ratio.min():.2f}-{ratio.max():.2f}':>10} {bal:>8.1e}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
