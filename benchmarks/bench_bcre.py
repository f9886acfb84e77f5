"""Benchmark of the modified BCRE model: the paper's Fig. 3 piles (nu = 0.2 and 0.01,
lam = 0.1 nu, Q = 1 on r < 0.05, k = 1) grown to t = pi/3 on a graded quarter disc,
both cases side by side in one process.

Prints the BLAS thread setting, then per case: accepted / rejected steps, Newton
iterations, linear solves, LU factorisations, wall time, the relative L2 distance to the
axisymmetric reference (tests/data, 8000-cell BDF solution) and to the exact cone, the
tail length, and the time-discretisation error (distance to a run with rtol / 10 on the
same mesh).  The paper needed 1e5 implicit steps for nu = 0.01; the axisymmetric BDF
reference about 7.5e3.

Run:  python benchmarks/bench_bcre.py [--h 0.025] [--threads 1] [--rtol 2e-3]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

import femsand as fs
from femsand.analysis.profiles import radial_l2_error, radial_profile, tail_length
from femsand.mesh.p1 import p1_space
from femsand.mesh.shapes import quarter_disk
from femsand.models.bcre import BCREModel

REFERENCE = Path(__file__).resolve().parents[1] / "tests" / "data" / "bcre_radial_reference.npz"
T_END = math.pi / 3


def blas_line() -> str:
    info = [
        f"{d.get('internal_api')} {d.get('version')} threads={d.get('num_threads')}"
        for d in threadpool_info()
        if d.get("user_api") == "blas"
    ]
    return "BLAS: " + ("; ".join(info) if info else "none loaded")


def run_case(dom, nu: float, rtol: float):
    model = BCREModel(
        dom,
        k=1.0,
        nu=nu,
        lam=0.1 * nu,
        rtol=rtol,
        source=fs.DiskSource((0.0, 0.0), radius=0.05, rate=1.0),
    )
    tic = time.perf_counter()
    res = model.run(t_end=T_END)
    return res, time.perf_counter() - tic


def main(h: float = 0.025, rtol: float = 2e-3, time_error: bool = True) -> list[dict]:
    ref = np.load(REFERENCE)
    dom = quarter_disk(1.5, h, h_center=h / 4, r_center=0.06, r_pile=1.35, h_outer=3 * h)
    M = p1_space(dom.mesh).M
    rc = np.linspace(0.0, 2.0, 4001)
    rp = np.linspace(0.0, 1.45, 1451)
    print(blas_line())
    print(
        f"mesh: quarter disc R = 1.5, h = {h} (centre {h / 4:.4g}), {dom.nnodes} nodes, "
        f"{dom.ntriangles} triangles; unknowns {2 * dom.nnodes}; rtol = {rtol:g}"
    )
    rows = []
    for nu in (0.2, 0.01):
        res, secs = run_case(dom, nu, rtol)
        row = dict(
            nu=nu,
            lam=0.1 * nu,
            accepted=res.accepted,
            rejected=res.rejected,
            newton=res.total_iterations,
            solves=res.total_linear_solves,
            lu=res.total_factorizations,
            seconds=secs,
            ref=radial_l2_error(dom, res.h, ref[f"r_nu{nu}"], ref[f"h_nu{nu}"]),
            cone=radial_l2_error(dom, res.h, rc, np.maximum(0.0, 1.0 - rc)),
            tail=tail_length(rp, radial_profile(dom, res.h, rp))[0],
            balance=res.balance_error.max(),
            slope=res.max_slope_ratio.max(),
            min_m=res.min_m.min(),
            terr=float("nan"),
        )
        if time_error:
            fine, _ = run_case(dom, nu, rtol / 10)
            e = res.h - fine.h
            row["terr"] = math.sqrt(e @ (M @ e) / (fine.h @ (M @ fine.h)))
            row["fine_steps"] = fine.accepted
        rows.append(row)
    head = (
        f"{'nu':>5} {'lam':>6} {'acc':>5} {'rej':>4} {'Newton':>7} {'solves':>7} {'LU':>5} "
        f"{'time[s]':>8} {'L2 ref':>8} {'L2 cone':>8} {'tail':>6} {'t-err':>8} "
        f"{'balance':>8} {'slope/k':>8} {'min m':>8}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        print(
            f"{r['nu']:>5g} {r['lam']:>6g} {r['accepted']:>5d} {r['rejected']:>4d} "
            f"{r['newton']:>7d} {r['solves']:>7d} {r['lu']:>5d} {r['seconds']:>8.2f} "
            f"{r['ref']:>8.2%} {r['cone']:>8.2%} {r['tail']:>6.3f} {r['terr']:>8.1e} "
            f"{r['balance']:>8.1e} {r['slope']:>8.5f} {r['min_m']:>8.1e}"
        )
    print(
        "reference (README): L2 to the cone 12.6 % (nu = 0.2), 1.05 % (nu = 0.01); tails 0.21, 0.02"
    )
    if time_error:
        print(
            "t-err: relative L2 distance of h to a run with rtol / 10 "
            f"({', '.join(str(r['fine_steps']) for r in rows)} steps)"
        )
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h", type=float, default=0.025, help="mesh size in the pile region")
    ap.add_argument("--rtol", type=float, default=2e-3, help="local error tolerance")
    ap.add_argument("--threads", type=int, default=None, help="limit BLAS threads")
    ap.add_argument("--no-time-error", action="store_true", help="skip the rtol / 10 runs")
    a = ap.parse_args()
    if a.threads is not None:
        with threadpool_limits(limits=a.threads, user_api="blas"):
            main(a.h, a.rtol, not a.no_time_error)
    else:
        main(a.h, a.rtol, not a.no_time_error)
