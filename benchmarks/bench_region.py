"""Steps on the active region against steps on the whole mesh, side by side.

* ``young``: a young pile on a large bare table, the open unit disc refined to
  ``--young-size`` (default 1M triangles): a point source of rate 0.1 at the centre,
  two steps of 0.1 (the pile covers about 5% of the table).  Each solver setting runs in
  a subprocess of its own, so that its peak RSS is its own.
* ``growth``: the growth runs of ``bench_conic.py`` (cone on the open disc, walled bin)
  at ``--sizes``, 20 steps (``--steps`` cuts them), region against whole mesh in one
  process: seconds per step, iterations, the share of the nodes solved for, how many
  steps had to grow their region, and the largest difference between the two answers.

1 BLAS thread.  Usage::

    python benchmarks/bench_region.py                      # 1M young pile, 4k-65k growth
    python benchmarks/bench_region.py --young-size none --sizes 262k --steps 3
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

from bench_conic import SIZE_LEVEL, case_setup  # noqa: E402


def young_child(size: str, region: str) -> None:
    from threadpoolctl import threadpool_limits

    import femsand as fs

    threadpool_limits(1)
    t0 = time.perf_counter()
    dom = fs.Domain.disk(1.0, h=0.042)
    for _ in range(SIZE_LEVEL[size]):
        dom = dom.refined()
    model = fs.VariationalModel(dom, k=1.0, source=fs.PointSource((0, 0), 0.1), region=region)
    setup = time.perf_counter() - t0
    res = model.run(t_end=0.2, dt=0.1)
    pile = float(np.mean(res.h - res.h0 > 1e-9 * res.h.max()))
    print(
        json.dumps(
            dict(
                tri=dom.ntriangles,
                setup=setup,
                steps=res.step_seconds.tolist(),
                it=res.iterations.tolist(),
                frac=res.region_fraction.tolist(),
                retries=res.region_retries.tolist(),
                pile=pile,
                hmax=float(res.h.max()),
                h=None,
                rss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            )
        )
    )
    np.save(os.environ["FEMSAND_BENCH_OUT"], res.h)


def young(size: str) -> None:
    import tempfile

    print(f"\n[young pile] disc {size}, point source 0.1, two steps of 0.1")
    print(
        f"{'region':7s} {'tri':>8s} {'step 1 s':>8s} {'step 2 s':>8s} {'it':>7s} "
        f"{'solved':>13s} {'retries':>7s} {'pile':>5s} {'MiB':>6s}"
    )
    hs = {}
    for region in ("auto", "whole"):
        with tempfile.TemporaryDirectory() as tmp:
            out = os.path.join(tmp, "h.npy")
            proc = subprocess.run(
                [sys.executable, __file__, "--_young", size, region],
                capture_output=True,
                text=True,
                env={**os.environ, "FEMSAND_BENCH_OUT": out},
            )
            if proc.returncode != 0:
                print(f"{region:7s} FAILED: {proc.stderr.strip().splitlines()[-1]}")
                continue
            d = json.loads(proc.stdout.strip().splitlines()[-1])
            hs[region] = np.load(out)
        print(
            f"{region:7s} {d['tri']:8d} {d['steps'][0]:8.2f} {d['steps'][1]:8.2f} "
            f"{'/'.join(map(str, d['it'])):>7s} "
            f"{'/'.join(f'{f:.3f}' for f in d['frac']):>13s} "
            f"{'/'.join(str(int(r)) for r in d['retries']):>7s} {d['pile']:5.3f} {d['rss']:6.0f}",
            flush=True,
        )
    if len(hs) == 2:
        diff = np.abs(hs["auto"] - hs["whole"]).max() / np.abs(hs["whole"]).max()
        print(f"max |h_region - h_whole| / max h = {diff:.1e}")
    print(
        "solved: share of the free nodes each step solved for; pile: share of the "
        "nodes the sand covers; MiB: peak RSS of the subprocess"
    )


def growth(sizes, cases, steps) -> None:
    import femsand as fs

    print(f"\n[growth runs] {steps or 'all'} steps")
    print(
        f"{'case':4s} {'tri':>7s} {'region':>6s} | {'s/step':>7s} {'it/st':>6s} "
        f"{'solved':>7s} {'grown':>5s} | {'t/t_whole':>9s} {'max diff':>9s}"
    )
    for size in sizes:
        for case in cases:
            dom, kw, t_end, dt = case_setup(case, size, steps)
            runs = {}
            for region in ("auto", "whole"):
                model = fs.VariationalModel(dom, region=region, **kw)
                runs[region] = model.run(t_end=t_end, dt=dt)
            a, w = runs["auto"], runs["whole"]
            diff = np.abs(a.h - w.h).max() / w.h.max()
            for region, r in runs.items():
                ratio = r.step_seconds.sum() / w.step_seconds.sum()
                print(
                    f"{case:4s} {dom.ntriangles:7d} {region:>6s} | {r.step_seconds.mean():7.3f} "
                    f"{r.iterations.mean():6.1f} {r.region_fraction.mean():7.3f} "
                    f"{int(np.sum(r.region_retries > 0)):5d} | {ratio:9.2f} "
                    f"{diff if region == 'auto' else float('nan'):9.1e}",
                    flush=True,
                )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--young-size", default="1M")
    ap.add_argument("--sizes", default="4k,16k,65k")
    ap.add_argument("--cases", default="disc,bin")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--_young", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args._young:
        young_child(*args._young)
        return
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    print(f"bench_region: {' '.join(sys.argv)}; load {os.getloadavg()[0]:.2f}")
    if args.young_size.lower() != "none":
        young(args.young_size)
    sizes = [s for s in args.sizes.split(",") if s and s.lower() != "none"]
    if sizes:
        growth(sizes, args.cases.split(","), args.steps)
    print(
        "solved: mean share of the free nodes solved for; grown: steps whose region "
        "had to grow; t/t_whole: total step time against the whole-mesh run; max diff: "
        "max |h_region - h_whole| / max h at the end"
    )


if __name__ == "__main__":
    main()
