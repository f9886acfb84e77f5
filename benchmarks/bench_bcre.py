"""Benchmark of the modified BCRE model: the paper's Fig. 3 piles (nu = 0.2 and 0.01,
lam = 0.1 nu, Q = 1 on r < 0.05, k = 1) grown to t = pi/3 on a graded quarter disc,
both cases side by side in one process; and (``--disc``) the linear solvers side by
side on a pile grown on an open disc at growing mesh sizes.

Prints the BLAS thread setting, then per case: accepted / rejected steps, Newton
iterations, linear solves, LU factorisations, wall time, the relative L2 distance to the
axisymmetric reference (tests/data, 8000-cell BDF solution) and to the exact cone, the
tail length, and the time-discretisation error (distance to a run with rtol / 10 on the
same mesh).  The paper needed 1e5 implicit steps for nu = 0.01; the axisymmetric BDF
reference about 7.5e3.

``--disc 10k:0.3,41k:0.3,164k:0.05`` grows a pile with nu = 0.05, lam = 0.005, k = 1 under
a disc source (radius 0.05, rate 1) at the centre of an open disc of radius 1.5, on
meshes of about 10k, 41k, 164k, 655k triangles (``Domain.disk`` with h = 0.04, 0.02,
0.01, 0.005) up to the given ``t_end``, once per linear solver of ``--solvers``
(``direct`` is SuperLU in the model's default nested-dissection order;
``direct-colamd`` SuperLU with COLAMD and partial pivoting, the order before;
``direct-unpruned`` COLAMD on the Newton matrix with its stored zeros kept, the solver
before they were pruned; ``direct-baseline`` the assembly of the git revision
``--baseline`` with COLAMD, the code before the active-triangle assembly; a solver
limited to a list of sizes by ``name@41k+164k``), and prints per run the steps, Newton
iterations, Newton matrices, factorisations, preconditioner builds, Krylov iterations
per solve, fallbacks, seconds per Newton iteration and, with ``--profile``, the
milliseconds per Newton iteration by part (assembly, factorisation, preconditioner,
solves, error estimate), then the distance of ``h``, ``m`` and the volume to the first
solver's run on the same mesh, and the growth of the cost per Newton iteration against
N log N.

Run:  python benchmarks/bench_bcre.py [--h 0.025] [--threads 1] [--rtol 2e-3]
      [--linear-solver auto] [--nu 0.01] [--no-time-error] [--progress 60]
      python benchmarks/bench_bcre.py --disc 10k:0.3,41k:0.3 --solvers direct,ilu
      [--profile] --threads 1
      python benchmarks/bench_bcre.py --disc 10k:0.02,41k:0.02 --profile --threads 1
      --solvers direct-baseline,direct-colamd,direct [--baseline 732d396]

``--progress S`` prints the simulated time every ``S`` seconds of a Fig. 3 run (the
rate of a run too long to finish), and every Fig. 3 case prints its time by part.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import subprocess
import sys
import tempfile
import time
import warnings
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

# the femsand of this checkout, not an installed one (as the other benchmarks do)
_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if os.path.isdir(os.path.join(_REPO, "femsand")) and _REPO not in sys.path:
    sys.path.insert(0, _REPO)

import femsand as fs  # noqa: E402
from femsand.analysis.profiles import radial_l2_error, radial_profile, tail_length  # noqa: E402
from femsand.mesh.p1 import p1_space  # noqa: E402
from femsand.models.bcre import BCREModel  # noqa: E402

REFERENCE = Path(__file__).resolve().parents[1] / "tests" / "data" / "bcre_radial_reference.npz"
T_END = math.pi / 3


def blas_line() -> str:
    info = [
        f"{d.get('internal_api')} {d.get('version')} threads={d.get('num_threads')}"
        for d in threadpool_info()
        if d.get("user_api") == "blas"
    ]
    return "BLAS: " + ("; ".join(info) if info else "none loaded")


def progress_printer(every: float):
    """A run callback printing the simulated time, the wall time and the steps every
    ``every`` seconds of wall time (a run that cannot finish still gives its rate)."""
    start = last = time.perf_counter()
    steps = 0

    def callback(t, h, m):
        nonlocal last, steps
        steps += 1
        now = time.perf_counter()
        if now - last >= every:
            last = now
            print(
                f"  progress: t = {t:.4f} of {T_END:.4f} after {now - start:.0f} s, {steps} steps",
                flush=True,
            )

    return callback


def run_case(dom, nu: float, rtol: float, linear_solver: str = "auto", progress=None):
    model = BCREModel(
        dom,
        k=1.0,
        nu=nu,
        lam=0.1 * nu,
        rtol=rtol,
        source=fs.DiskSource((0.0, 0.0), radius=0.05, rate=1.0),
        linear_solver=linear_solver,
    )
    tic = time.perf_counter()
    callback = None if progress is None else progress_printer(progress)
    res = model.run(t_end=T_END, callback=callback)
    return res, time.perf_counter() - tic, dict(model.profile)


def main(
    h: float = 0.025,
    rtol: float = 2e-3,
    time_error: bool = True,
    linear_solver: str = "auto",
    nus: tuple = (0.2, 0.01),
    progress: float | None = None,
) -> list[dict]:
    ref = np.load(REFERENCE)
    dom = fs.Domain.quarter_disk(1.5, h, h_center=h / 4, r_center=0.06, r_pile=1.35, h_outer=3 * h)
    M = p1_space(dom.mesh).M
    rc = np.linspace(0.0, 2.0, 4001)
    rp = np.linspace(0.0, 1.45, 1451)
    print(blas_line())
    print(
        f"mesh: quarter disc R = 1.5, h = {h} (centre {h / 4:.4g}), {dom.nnodes} nodes, "
        f"{dom.ntriangles} triangles; unknowns {2 * dom.nnodes}; rtol = {rtol:g}; "
        f"linear_solver = {linear_solver}"
    )
    rows = []
    for nu in nus:
        res, secs, prof = run_case(dom, nu, rtol, linear_solver, progress)
        print(
            f"  nu = {nu}: {secs:.1f} s; "
            + ", ".join(f"{k} {prof[k]:.1f} s" for k in PARTS)
            + f"; {prof['factorizations']} factorisations",
            flush=True,
        )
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
            fine = run_case(dom, nu, rtol / 10, linear_solver)[0]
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


# ------------------------------------------------------------------ linear solvers
DISC_H = {"10k": 0.04, "41k": 0.02, "164k": 0.01, "655k": 0.005}
PARTS = ("assembly", "factor", "precond", "solve", "estimate")


BASELINE_FILE = "femsand/models/bcre_discretisation.py"


def baseline_discretisation(rev: str):
    """``BCREDiscretisation`` of the git revision ``rev`` of this repository (the
    assembly a run with the solver ``direct-baseline`` uses)."""
    root = Path(__file__).resolve().parents[1]
    text = subprocess.run(
        ["git", "-C", str(root), "show", f"{rev}:{BASELINE_FILE}"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    path = Path(tempfile.mkdtemp()) / "baseline_discretisation.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("baseline_discretisation", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.BCREDiscretisation


def open_disc_model(dom, linear_solver: str = "direct") -> BCREModel:
    """The BCRE model of the open-disc runs: nu = 0.05, lam = 0.005, k = 1, a disc source
    of radius 0.05 and rate 1 at the centre."""
    return BCREModel(
        dom,
        k=1.0,
        nu=0.05,
        lam=0.005,
        source=fs.DiskSource((0.0, 0.0), radius=0.05, rate=1.0),
        linear_solver=linear_solver,
    )


def disc_run(dom, solver: str, baseline=None) -> dict:
    """The model of the open-disc growth run with one linear solver.

    ``direct``: SuperLU in the model's nested-dissection order; ``direct-colamd``:
    SuperLU with COLAMD; ``direct-unpruned``: COLAMD with the stored zeros kept;
    ``direct-baseline``: COLAMD on the Newton matrices of the discretisation class
    ``baseline`` (an earlier revision's)."""
    name = "direct" if solver.startswith("direct") else solver
    model = open_disc_model(dom, name)
    model.prune = solver != "direct-unpruned"
    model.nested_dissection = solver not in ("direct-colamd", "direct-unpruned", "direct-baseline")
    if solver == "direct-baseline":
        D = model.disc
        model.disc = baseline(
            model.space, dom, model.k, model.h0, D.nu, D.lam, D.eps_h, D.eps_m, D.sd, model.reg
        )
    return model


def scaling(
    cases: list[tuple[str, float]], solvers: list[str], profile: bool, baseline_rev: str
) -> list[dict]:
    baseline = None
    if any(s.partition("@")[0] == "direct-baseline" for s in solvers):
        baseline = baseline_discretisation(baseline_rev)
        print(f"direct-baseline: the discretisation of revision {baseline_rev}")
    print(blas_line())
    print(
        "open disc R = 1.5, nu = 0.05, lam = 0.005, k = 1, disc source r = 0.05 rate 1; "
        f"solvers {', '.join(solvers)}"
    )
    rows = []
    for size, t_end in cases:
        dom = fs.Domain.disk(radius=1.5, h=DISC_H[size])
        first = None
        for spec in solvers:
            solver, _, only = spec.partition("@")
            if only and size not in only.split("+"):
                continue
            model = disc_run(dom, solver, baseline)
            tic = time.perf_counter()
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", fs.SolverFallbackWarning)
                res = model.run(t_end=t_end)
            secs = time.perf_counter() - tic
            p = dict(model.profile)
            row = dict(
                size=size,
                tri=dom.ntriangles,
                unknowns=2 * dom.nnodes,
                solver=solver,
                method=model.linear_method,
                t_end=t_end,
                seconds=secs,
                accepted=res.accepted,
                rejected=res.rejected,
                newton=res.total_iterations,
                solves=res.total_linear_solves,
                matrices=res.total_factorizations,
                warnings=len(caught),
                **p,
            )
            if first is None:
                first = res
                row.update(dh=0.0, dm=0.0, dvol=0.0, same_steps=True)
            else:
                same = res.times.shape == first.times.shape and np.allclose(
                    res.times, first.times, rtol=1e-9, atol=0
                )
                row.update(
                    dh=float(np.abs(res.h - first.h).max() / np.abs(first.h - first.h0).max()),
                    dm=float(np.abs(res.m - first.m).max() / np.abs(first.m).max()),
                    dvol=abs(res.volume[-1] - first.volume[-1]) / first.volume[-1],
                    same_steps=same,
                )
            rows.append(row)
            print_row(row, profile, header=len(rows) == 1)
    print(
        "matrices: Newton matrices built; LU: SuperLU factorisations (fallbacks included); "
        "PC: preconditioner builds; kit/solve: Krylov iterations per linear solve; "
        "s/Newton: run time per Newton iteration"
    )
    if profile:
        print(
            "ms per Newton iteration: asm = residuals and Jacobians, fact = SuperLU, pc = "
            "preconditioner builds, solve = Newton solves, est = step-size control "
            "(error estimate with its solve); rest = engine, records, step bookkeeping"
        )
    print(
        "dh, dm: max |h - h_1|, max |m - m_1| relative to max |h_1 - h0|, max m_1; dvol: "
        "relative volume difference; h_1 the first solver's run on the mesh; steps: same "
        "accepted times as that run"
    )
    growth_table(rows)
    return rows


def print_row(r: dict, profile: bool, header: bool) -> None:
    head = (
        f"{'tri':>7} {'solver':>15} {'t_end':>5} {'time[s]':>8} {'acc':>4} {'rej':>3} "
        f"{'Newton':>6} {'matr':>5} {'LU':>4} {'PC':>4} {'kit/solve':>9} {'fb':>3} "
        f"{'s/Newton':>8}"
    )
    if profile:
        head += "".join(f" {k:>6}" for k in ("asm", "fact", "pc", "solve", "est", "rest"))
    head += f" {'dh':>8} {'dm':>8} {'dvol':>8} {'steps':>5}"
    if header:
        print(head)
        print("-" * len(head))
    n = max(r["newton"], 1)
    line = (
        f"{r['tri']:>7d} {r['solver']:>15} {r['t_end']:>5g} {r['seconds']:>8.1f} "
        f"{r['accepted']:>4d} {r['rejected']:>3d} {r['newton']:>6d} {r['matrices']:>5d} "
        f"{r['factorizations']:>4d} {r['preconditioners']:>4d} "
        f"{r['krylov_iterations'] / max(r['solves'], 1):>9.1f} {r['fallbacks']:>3d} "
        f"{r['seconds'] / n:>8.4f}"
    )
    if profile:
        parts = [1e3 * r[k] / n for k in PARTS]
        line += "".join(f" {v:>6.1f}" for v in parts)
        line += f" {1e3 * r['seconds'] / n - sum(parts):>6.1f}"
    line += (
        f" {r['dh']:>8.1e} {r['dm']:>8.1e} {r['dvol']:>8.1e} "
        f"{'same' if r['same_steps'] else 'diff':>5}"
    )
    print(line, flush=True)


def growth_table(rows: list[dict]) -> None:
    """Cost per Newton iteration against N log N, per solver, from the smallest mesh."""
    by = {}
    for r in rows:
        by.setdefault(r["solver"], []).append(r)
    print("cost per Newton iteration relative to the smallest mesh, against N log N:")
    for solver, rs in by.items():
        if len(rs) < 2:
            continue
        n0, c0 = rs[0]["unknowns"], rs[0]["seconds"] / rs[0]["newton"]
        parts = []
        for r in rs[1:]:
            n, c = r["unknowns"], r["seconds"] / r["newton"]
            nlogn = n * math.log(n) / (n0 * math.log(n0))
            parts.append(f"{r['size']}: x{c / c0:.2f} (N log N x{nlogn:.2f})")
        print(f"  {solver:>15}: " + "; ".join(parts))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h", type=float, default=0.025, help="mesh size in the pile region")
    ap.add_argument("--rtol", type=float, default=2e-3, help="local error tolerance")
    ap.add_argument("--threads", type=int, default=None, help="limit BLAS threads")
    ap.add_argument("--no-time-error", action="store_true", help="skip the rtol / 10 runs")
    ap.add_argument("--linear-solver", default="auto", help="linear_solver of the Fig. 3 runs")
    ap.add_argument("--nu", default="0.2,0.01", help="Fig. 3 cases (comma separated)")
    ap.add_argument(
        "--disc", default=None, help="open-disc solver comparison: size:t_end,... (10k:0.3)"
    )
    ap.add_argument("--solvers", default="direct-unpruned,direct,ilu,amg", help="for --disc")
    ap.add_argument(
        "--baseline", default="732d396", help="git revision of the direct-baseline assembly"
    )
    ap.add_argument("--profile", action="store_true", help="time per Newton iteration by part")
    ap.add_argument(
        "--progress", type=float, default=None, help="print the simulated time every S seconds"
    )
    a = ap.parse_args()
    if a.disc is not None:
        cases = [(c.split(":")[0], float(c.split(":")[1])) for c in a.disc.split(",")]
        job = lambda: scaling(cases, a.solvers.split(","), a.profile, a.baseline)
    else:
        nus = tuple(float(v) for v in a.nu.split(","))
        job = lambda: main(a.h, a.rtol, not a.no_time_error, a.linear_solver, nus, a.progress)
    print(f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC; load {os.getloadavg()[0]:.2f}")
    if a.threads is not None:
        with threadpool_limits(limits=a.threads, user_api="blas"):
            job()
    else:
        job()
