"""The sweep of examples/sweep_bin.py (outflow against k for the walled bin) on a
LocalCluster of 1 and of 2 worker processes, side by side.

Prints, per cluster size, the wall time of the whole sweep (cluster start and stop
included), the sum and mean of the runs' own wall times on their workers, the speed-up
against 1 worker and the largest difference of the results to the 1-worker sweep.  Each
worker uses one BLAS thread.  The machine is shared, so the rounds alternate
(1, 2, 1, 2, ...) and the table shows every round.  Usage::

    python benchmarks/bench_sweep.py                 # 9 slopes, 60 steps each, 2 rounds
    python benchmarks/bench_sweep.py --rounds 1 --small
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import os
import sys
import tempfile
import time

_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if os.path.isdir(os.path.join(_REPO, "femsand")) and _REPO not in sys.path:
    sys.path.insert(0, _REPO)


def _example():
    spec = importlib.util.spec_from_file_location(
        "sweep_bin", os.path.join(_REPO, "examples", "sweep_bin.py")
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    import numpy as np

    import femsand as fs

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--small", action="store_true", help="3 slopes, 4 steps each")
    args = ap.parse_args()
    mod = _example()
    if args.small:
        build, ks = functools.partial(mod.bin_run, t_end=1.0, dt=0.25), [0.5, 0.8, 1.1]
    else:
        build, ks = mod.bin_run, list(np.round(np.linspace(0.4, 1.2, 9), 3))
    print(
        f"bench_sweep: {len(ks)} runs of the walled bin (1872 triangles), "
        f"{'4' if args.small else '60'} steps each; load {os.getloadavg()[0]:.2f}"
    )
    rows, ref = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for n in (1, 2):
                t0 = time.perf_counter()
                tab = fs.sweep(build, {"k": ks}, workers=n, output=f"{tmp}/r{r}w{n}")
                wall = time.perf_counter() - t0
                sec = tab.column("seconds")
                out = tab.column("outflow")
                ref = out if ref is None else ref
                rows.append((r, n, wall, sec.sum(), sec.mean(), np.abs(out - ref).max()))
    base = {r: w for r, n, w, *_ in rows if n == 1}
    print(
        f"{'round':>5} {'workers':>7} {'wall s':>8} {'sum run s':>9} {'mean run s':>10} "
        f"{'speed-up':>8} {'max |d outflow|':>15}"
    )
    for r, n, wall, tot, mean, diff in rows:
        print(
            f"{r:5d} {n:7d} {wall:8.2f} {tot:9.2f} {mean:10.3f} {base[r] / wall:8.2f} {diff:15.1e}"
        )
    print(f"load at the end {os.getloadavg()[0]:.2f} (2 cores, shared)")
    print(
        "wall: whole sweep, cluster start and stop included; run s: each run's own wall "
        "time on its worker; speed-up: 1-worker wall / this wall, same round"
    )


if __name__ == "__main__":
    main()
