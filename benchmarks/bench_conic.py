"""Projection backends on growth runs: the structure-exploiting IPM, Clarabel, ALG2.

Everything goes through ``VariationalModel(...).run`` (lumped mass, the package defaults), so the
numbers are what users get.  All runs are made side by side in one process, sequentially, with
the BLAS thread setting of ``--threads`` (threadpoolctl; default 1).

Cases (``--cases``):

* ``disc``: open unit disc (whole boundary open), point source Q = 1 at the centre, k = 1,
  ``t_end = pi 0.9^3 / 3`` (the cone foot reaches r = 0.9), ``dt = t_end / 20``.
* ``bin``: walled bin ``Domain.rectangle((0, 0), (2, 1), open="top")``,
  ``DiskSource((0.6, 0.4), 0.1, 1.0)``, k = 0.8, ``t_end = 2``, ``dt = 0.1``.

Meshes: one gmsh mesh of about 4k triangles per case (``Domain.disk(1, h)`` /
``Domain.rectangle(..., h)``), refined uniformly (x4 triangles each time): 4k, 16k, 65k, 262k,
1M.  At the sizes in ``--big`` (default 262k) only the first ``--big-steps`` steps are run
(Clarabel takes ~35 s a step there).

For each case and size, each solver's run is compared with a reference run (Clarabel at tol
1e-12 by default, ``--ref-solver``): the error is ``max_n max_i |h_i^n - h_ref,i^n| / max h_ref``
over all steps.  ALG2 (``--alg2-tol``, default 1e-6) runs only at ``--alg2-sizes``.

``--one-step SIZE`` (default 1M, run in a subprocess so its peak RSS is its own): one IPM step of
the disc case (the first step, a cone of radius ~0.42), reporting time, iterations and ru_maxrss.

Usage::

    python benchmarks/bench_conic.py                          # default: 4k,16k,65k (~15 min)
    python benchmarks/bench_conic.py --sizes 4k,16k,65k,262k --big 262k   # full (~60 min)
    python benchmarks/bench_conic.py --sizes 4k,16k --steps 5 --one-step none
    python benchmarks/bench_conic.py --cases disc --sizes 65k --alg2-sizes none
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
import warnings

import numpy as np

# measure the working tree this file belongs to, not whatever copy of femsand is installed
_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if os.path.isdir(os.path.join(_REPO, "femsand")) and _REPO not in sys.path:
    sys.path.insert(0, _REPO)

SIZE_LEVEL = {"4k": 0, "16k": 1, "65k": 2, "262k": 3, "1M": 4}
#: gmsh sizes giving about 4k triangles (checked: disc 4 1xx, bin 4 1xx)
BASE_H = {"disc": 0.042, "bin": 0.0335}


def _levels(spec: str) -> list[str]:
    if spec.strip().lower() in ("", "none"):
        return []
    out = [s.strip() for s in spec.split(",")]
    for s in out:
        if s not in SIZE_LEVEL:
            raise SystemExit(f"unknown size {s!r}; choose from {', '.join(SIZE_LEVEL)}")
    return out


def case_setup(case: str, level: str, steps: int | None = None):
    """(domain, model kwargs, t_end, dt) of a case at a size; ``steps`` cuts t_end."""
    import femsand

    lv = SIZE_LEVEL[level]
    if case == "disc":
        dom = femsand.Domain.disk(1.0, h=BASE_H["disc"])
        kw = dict(k=1.0, support=0.0, source=femsand.PointSource((0.0, 0.0), 1.0))
        t_end = np.pi * 0.9**3 / 3
        dt = t_end / 20
    elif case == "bin":
        dom = femsand.Domain.rectangle((0.0, 0.0), (2.0, 1.0), h=BASE_H["bin"], open="top")
        kw = dict(k=0.8, support=0.0, source=femsand.DiskSource((0.6, 0.4), 0.1, 1.0))
        t_end, dt = 2.0, 0.1
    else:
        raise SystemExit(f"unknown case {case!r}")
    if lv:
        dom = dom.refined(lv)
    nfull = int(round(t_end / dt))
    if steps is not None and steps < nfull:
        t_end = steps * dt
    return dom, kw, t_end, dt


def limit_threads(threads: int) -> None:
    """Import every library that brings a BLAS / OpenMP pool, then limit them all (pools loaded
    after a threadpool_limits call keep their own default, so this is re-applied per run)."""
    import importlib

    for mod in ("scipy.sparse.linalg", "clarabel", "sksparse.cholmod", "skfem", "pyamg"):
        try:
            importlib.import_module(mod)
        except Exception:
            pass
    if threads > 0:
        from threadpoolctl import threadpool_limits

        threadpool_limits(threads)


THREADS = 1


def parse_label(label: str):
    """``solver[:key=value...][@tol]`` -> (solver, tol or None, solver_options)."""
    head, _, tol_s = label.partition("@")
    name, *items = head.split(":")
    opts = {}
    for item in items:
        key, _, val = item.partition("=")
        opts[key] = json.loads(val)
    return name, (float(tol_s) if tol_s else None), opts


def run_solver(dom, kw, t_end, dt, solver, tol, options=None):
    """One growth run through VariationalModel.run; per-step h recorded by callback."""
    from femsand import VariationalModel

    limit_threads(THREADS)

    hs = []
    t0 = time.perf_counter()
    model = VariationalModel(dom, solver=solver, tol=tol, solver_options=options, **kw)
    t_setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = model.run(t_end, dt, callback=lambda t, h, q, m: hs.append(h.copy()))
    wall = time.perf_counter() - t0
    return dict(res=res, hs=hs, wall=wall, setup=t_setup)


def blas_report(threads: int) -> list[str]:
    from threadpoolctl import threadpool_info

    lines = [
        "BLAS thread pools (threadpoolctl, after limits): "
        + ", ".join(
            f"{i['internal_api']}[{os.path.basename(i.get('filepath', '?'))}]:{i['num_threads']}"
            for i in threadpool_info()
        )
    ]
    lines.append(
        f"--threads {threads}; env OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, "
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}"
    )
    try:
        with open("/proc/self/maps") as fh:
            libs = sorted(
                {
                    ln.split()[-1]
                    for ln in fh
                    if len(ln.split()) >= 6
                    and os.path.basename(ln.split()[-1]).startswith(
                        (
                            "libblas",
                            "libopenblas",
                            "liblapack",
                            "libmkl",
                            "libflexiblas",
                            "libblis",
                            "libcholmod",
                        )
                    )
                }
            )
        lines.append("shared BLAS/LAPACK/CHOLMOD libraries mapped: " + ", ".join(libs))
        real = sorted({os.path.realpath(p) for p in libs})
        lines.append("  (resolved: " + ", ".join(real) + ")")
    except OSError:
        pass
    return lines


def one_step_child(level: str, threads: int, label: str = "ipm") -> None:
    """Subprocess body of --one-step: one step of the disc case, JSON on stdout."""
    import femsand  # noqa: F401
    from femsand import VariationalModel

    limit_threads(threads)

    rss = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # MiB
    r0 = rss()
    t0 = time.perf_counter()
    dom, kw, t_end, dt = case_setup("disc", level)
    t_mesh = time.perf_counter() - t0
    t0 = time.perf_counter()
    solver, tol, opts = parse_label(label)
    model = VariationalModel(dom, solver=solver, tol=tol, solver_options=opts, **kw)
    t_model = time.perf_counter() - t0
    r1 = rss()
    t0 = time.perf_counter()
    res = model.run(dt, dt)
    t_run = time.perf_counter() - t0
    r2 = rss()
    print(
        json.dumps(
            dict(
                label=label,
                level=level,
                tri=dom.ntriangles,
                nodes=dom.nnodes,
                t_mesh=t_mesh,
                t_model=t_model,
                t_run=t_run,
                step=float(res.step_seconds[0]),
                it=int(res.iterations[0]),
                ls=int(res.linear_solves[0]),
                rss_start=r0,
                rss_setup=r1,
                rss_end=r2,
                blas=blas_report(threads),
            )
        )
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="disc,bin")
    ap.add_argument(
        "--sizes",
        default="4k,16k,65k",
        help="comma list of 4k,16k,65k,262k,1M (add 262k for the full run: about "
        "12-15 min per case at 5 steps, mostly Clarabel and its reference)",
    )
    ap.add_argument(
        "--steps",
        type=int,
        default=None,
        help="cut every run to this many steps (default: the full 20)",
    )
    ap.add_argument(
        "--big",
        default="65k,262k",
        help="sizes run with only --big-steps steps ('none': all sizes 20 steps; "
        "20 steps at 65k take ~9 min (disc) / ~12 min (bin), mostly Clarabel)",
    )
    ap.add_argument("--big-steps", type=int, default=5)
    ap.add_argument(
        "--solvers",
        default="ipm,al,clarabel,clarabel@1e-11",
        help="comma list of solver[@tol] (default tol: --tol; 'al' uses --al-tol); "
        "clarabel@1e-11 is Clarabel at about the IPM's accuracy",
    )
    ap.add_argument(
        "--al-tol",
        type=float,
        default=None,
        help="tolerance of the augmented Lagrangian (default: femsand's default)",
    )
    ap.add_argument("--tol", type=float, default=1e-10, help="ipm and clarabel tolerance")
    ap.add_argument("--alg2-sizes", default="4k,16k")
    ap.add_argument("--alg2-tol", type=float, default=1e-6)
    ap.add_argument(
        "--alg2-steps",
        default="16k:5",
        help="per-size step cap of the ALG2 runs, e.g. '16k:5' (its ~15 s a step "
        "at 16k would take ~10 min for two 20-step runs); 'none': no cap",
    )
    ap.add_argument("--ref-solver", default="clarabel", choices=["clarabel", "ipm"])
    ap.add_argument("--ref-tol", type=float, default=1e-12)
    ap.add_argument(
        "--ref2-tol",
        type=float,
        default=1e-11,
        help="second reference: the IPM at this tol (0: skip).  Clarabel's 1e-12 "
        "answer violates the slope bound by up to ~3e-7 relative; the IPM's "
        "is feasible to 1e-15 (at 1e-12 the IPM can break down: H indefinite)",
    )
    ap.add_argument("--one-step", default="1M", help="size of the single IPM step ('none' skips)")
    ap.add_argument(
        "--one-step-solvers",
        default="ipm",
        help="comma list of solver labels for the single step, one subprocess each",
    )
    ap.add_argument(
        "--one-step-clarabel",
        action="store_true",
        help="also one Clarabel step at the --one-step size (slow, memory-hungry)",
    )
    ap.add_argument("--threads", type=int, default=1, help="BLAS threads (0: leave as is)")
    ap.add_argument("--_child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--_label", default="ipm", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args._child:
        one_step_child(args._child, args.threads, args._label)
        return

    global THREADS
    THREADS = args.threads
    import femsand  # noqa: F401

    limit_threads(args.threads)
    from femsand.solvers.newton import cholmod_available

    t_all = time.perf_counter()
    cases, sizes = [c.strip() for c in args.cases.split(",")], _levels(args.sizes)
    big, alg2_sizes = set(_levels(args.big)), set(_levels(args.alg2_sizes))
    alg2_cap = {}
    if args.alg2_steps.lower() != "none":
        for item in args.alg2_steps.split(","):
            lv, n = item.split(":")
            alg2_cap[_levels(lv)[0]] = int(n)
    solvers = [s.strip() for s in args.solvers.split(",")]
    print(f"bench_conic: {' '.join(sys.argv)}")
    print(f"femsand imported from {os.path.dirname(femsand.__file__)}")
    print(
        f"python {sys.version.split()[0]}, cores {os.cpu_count()}, CHOLMOD {cholmod_available()}, "
        f"tol {args.tol:.0e} (ipm, clarabel), alg2 tol {args.alg2_tol:.0e}, reference "
        f"{args.ref_solver} tol {args.ref_tol:.0e}"
    )
    print(f"load average at start: {os.getloadavg()}", flush=True)

    hdr = (
        f"{'case':4s} {'tri':>7s} {'nodes':>6s} {'steps':>5s} {'solver':>16s} | {'mean s':>7s} "
        f"{'max s':>7s} {'it/st':>6s} {'ls/st':>6s} {'total s':>8s} | {'err vs ref':>10s} "
        f"{'vs ipm ref':>10s} "
        f"{'t/t_ipm':>8s} {'load':>5s}"
    )
    table: list[str] = []
    summary: dict = {}

    def emit(line):
        table.append(line)
        print(line, flush=True)

    def order():
        # smaller sizes of every case first, then the one-step run, then the big sizes
        small = [s for s in sizes if s not in big]
        return [(s, c) for s in small for c in cases], [
            (s, c) for s in sizes if s in big for c in cases
        ]

    def bench(level, case):
        steps = args.steps if args.steps is not None else (args.big_steps if level in big else None)
        dom, kw, t_end, dt = case_setup(case, level, steps)
        nst = int(round(t_end / dt))
        print(
            f"\n[{case} {level}] {dom.ntriangles} triangles, {dom.nnodes} nodes, {nst} steps "
            f"of dt {dt:.4g}; load {os.getloadavg()[0]:.2f}",
            flush=True,
        )
        runs = {}
        try:
            ref = run_solver(dom, kw, t_end, dt, args.ref_solver, args.ref_tol)
            ref_name = f"{args.ref_solver}@{args.ref_tol:.0e}"
        except Exception as exc:  # Clarabel may not reach 1e-12
            print(
                f"  reference {args.ref_solver} tol {args.ref_tol:.0e} failed ({exc}); "
                f"using ipm at 1e-12",
                flush=True,
            )
            ref = run_solver(dom, kw, t_end, dt, "ipm", 1e-12)
            ref_name = "ipm@1e-12"
        runs["ref"] = ref
        hmax = max(float(np.max(h)) for h in ref["hs"])
        ref2 = None
        if args.ref2_tol > 0:
            try:
                ref2 = run_solver(dom, kw, t_end, dt, "ipm", args.ref2_tol)
            except Exception as exc:
                print(f"  second reference ipm tol {args.ref2_tol:.0e} failed ({exc})", flush=True)
        order_s = list(solvers) + (["alg2"] if level in alg2_sizes else [])
        for label in order_s:
            sv, tol, opts = parse_label(label)
            if tol is None:
                tol = args.alg2_tol if sv == "alg2" else args.al_tol if sv == "al" else args.tol
            load = os.getloadavg()[0]
            nrun, te = nst, t_end
            if sv == "alg2" and level in alg2_cap and alg2_cap[level] < nst:
                nrun, te = alg2_cap[level], alg2_cap[level] * dt
            try:
                r = run_solver(dom, kw, te, dt, sv, tol, opts)
            except Exception as exc:
                emit(
                    f"{case:4s} {dom.ntriangles:7d} {dom.nnodes:6d} {nst:5d} {label:>16s} | "
                    f"FAILED: {type(exc).__name__}: {str(exc)[:120]}"
                )
                continue
            runs[label] = r
            res = r["res"]
            err = max(float(np.max(np.abs(a - b))) for a, b in zip(r["hs"], ref["hs"])) / hmax
            err2 = (
                max(float(np.max(np.abs(a - b))) for a, b in zip(r["hs"], ref2["hs"])) / hmax
                if ref2 is not None
                else float("nan")
            )
            ss = res.step_seconds
            assert len(ss) == nrun, (len(ss), nrun)
            ratio = ""
            if label != "ipm" and "ipm" in runs:
                ratio = f"{ss.sum() / runs['ipm']['res'].step_seconds.sum():8.2f}"
            emit(
                f"{case:4s} {dom.ntriangles:7d} {dom.nnodes:6d} {nrun:5d} {label:>16s} | "
                f"{ss.mean():7.3f} {ss.max():7.3f} {res.iterations.mean():6.1f} "
                f"{res.linear_solves.mean():6.1f} {ss.sum():8.2f} | {err:10.1e} {err2:10.1e} "
                f"{ratio:>8s} {load:5.2f}"
            )
            summary[(case, level, label)] = dict(
                mean=ss.mean(),
                it=res.iterations.mean(),
                total=ss.sum(),
                err=err,
                its=[int(i) for i in res.iterations],
            )
        rr = ref["res"]
        emit(
            f"{case:4s} {dom.ntriangles:7d} {dom.nnodes:6d} {nst:5d} {'ref':>16s} | "
            f"{rr.step_seconds.mean():7.3f} {rr.step_seconds.max():7.3f} "
            f"{rr.iterations.mean():6.1f} {rr.linear_solves.mean():6.1f} "
            f"{rr.step_seconds.sum():8.2f} | {ref_name:>10s}"
        )
        if ref2 is not None:
            rr = ref2["res"]
            e = max(float(np.max(np.abs(a - b))) for a, b in zip(ref2["hs"], ref["hs"])) / hmax
            emit(
                f"{case:4s} {dom.ntriangles:7d} {dom.nnodes:6d} {nst:5d} {'ipm ref':>16s} | "
                f"{rr.step_seconds.mean():7.3f} {rr.step_seconds.max():7.3f} "
                f"{rr.iterations.mean():6.1f} {rr.linear_solves.mean():6.1f} "
                f"{rr.step_seconds.sum():8.2f} | {e:10.1e} "
                f"{'ipm@' + format(args.ref2_tol, '.0e'):>10s}"
            )

    first, second = order()
    print("\n" + hdr + "\n" + "-" * len(hdr), flush=True)
    for level, case in first:
        bench(level, case)

    ones = []
    if args.one_step.lower() != "none":
        _levels(args.one_step)
        for label in args.one_step_solvers.split(","):
            print(
                f"\n[one step] disc {args.one_step}, {label}, subprocess; load "
                f"{os.getloadavg()[0]:.2f}",
                flush=True,
            )
            cmd = [
                sys.executable,
                os.path.abspath(__file__),
                "--_child",
                args.one_step,
                "--_label",
                label,
                "--threads",
                str(args.threads),
            ]
            p = subprocess.run(cmd, capture_output=True, text=True)
            if p.returncode == 0:
                one = json.loads(p.stdout.strip().splitlines()[-1])
                ones.append(one)
                print(
                    f"  {one['tri']} triangles: step {one['step']:.2f} s, {one['it']} "
                    f"iterations, ru_maxrss {one['rss_end']:.0f} MiB (after mesh+model "
                    f"{one['rss_setup']:.0f} MiB)",
                    flush=True,
                )
            else:
                print(f"  one-step run failed (rc {p.returncode}): {p.stderr[-2000:]}", flush=True)

    for level, case in second:
        bench(level, case)

    print("\n" + "=" * 30 + " growth runs " + "=" * 30)
    print(
        "times: seconds per step (VariationalResult.step_seconds: the solve of each step); "
        "it/st, ls/st: mean iterations and linear solves (factorisations) per step; "
        "err vs ref: max over steps of max|h - h_ref| / max h_ref (ref: the 'ref' row's run; "
        "'vs ipm ref': "
        "same against the 'ipm ref' row's run); clar/ipm: total Clarabel "
        "time / total ipm time; load: 1-min load average when the run started"
    )
    print(hdr + "\n" + "-" * len(hdr))
    for ln in table:
        print(ln)
    for one in ones:
        print("\n" + "=" * 30 + f" one step: {one['label']} " + "=" * 30)
        print(
            f"disc {one['level']}: {one['tri']} triangles, {one['nodes']} nodes: step "
            f"{one['step']:.2f} s ({one['it']} iterations, {one['ls']} factorisations); mesh "
            f"{one['t_mesh']:.1f} s, model setup {one['t_model']:.1f} s, run() {one['t_run']:.2f} s"
        )
        print(
            f"ru_maxrss (peak of the subprocess): {one['rss_start']:.0f} MiB at start, "
            f"{one['rss_setup']:.0f} MiB after mesh+model, {one['rss_end']:.0f} MiB after the "
            f"step"
        )
        print("child BLAS: " + " | ".join(one["blas"][:2]))
    if ones and not args.one_step_clarabel:
        print(
            "Clarabel at this size: not run (~4x the 262k time per step, and its KKT "
            "system of ~9.5M x 9.5M needs far more memory; use --one-step-clarabel)"
        )
    if args.one_step_clarabel and args.one_step.lower() != "none":
        dom, kw, t_end, dt = case_setup("disc", args.one_step)
        r = run_solver(dom, kw, dt, dt, "clarabel", args.tol)
        print(
            f"clarabel one step at {args.one_step}: {r['res'].step_seconds[0]:.2f} s, "
            f"{int(r['res'].iterations[0])} iterations"
        )

    # iterations growth of every solver, small -> big
    print("\n" + "=" * 30 + " BLAS " + "=" * 30)
    for ln in blas_report(args.threads):
        print(ln)
    print("\niterations per step of every run (growth over the steps common to all sizes):")
    for case in cases:
        for label in solvers:
            lv = [s for s in sizes if (case, s, label) in summary]
            for s_ in lv:
                print(f"  {case} {s_} {label}: {summary[(case, s_, label)]['its']}")
            if len(lv) >= 2:
                n = min(len(summary[(case, s_, label)]["its"]) for s_ in lv)
                a = np.mean(summary[(case, lv[0], label)]["its"][:n])
                b = np.mean(summary[(case, lv[-1], label)]["its"][:n])
                print(
                    f"{case}: {label} iterations/step over the first {n} steps: {lv[0]} "
                    f"{a:.1f} -> {lv[-1]} {b:.1f} (x{b / a:.2f})"
                )
    print(f"load average at end: {os.getloadavg()}; total wall {time.perf_counter() - t_all:.0f} s")
    return summary


if __name__ == "__main__":
    main()
