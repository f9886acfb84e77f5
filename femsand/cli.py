"""Command line: ``femsand demo | run CASE.toml | sweep CASE.toml | converge CASE.toml |
render RUN.pvd | info MESH``."""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

from femsand.io.bundled import bundled_mesh

__all__ = ["main"]


def _check_folder(path) -> None:
    """Refuse an output folder that cannot be one (a file on its path) before any work."""
    from femsand.errors import InputError

    path = Path(path)
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                raise InputError(f"output folder {path}: {p} is a file, not a folder")
            return


def _demo(args: argparse.Namespace) -> int:
    import femsand as fs

    _check_folder(args.out)
    mesh = bundled_mesh("disk")
    dom = fs.Domain.from_file(mesh)
    rate, k = 1.0, 1.0
    t_end = fs.analytic.cone_arrival_time(0.95, rate, k)  # foot stays inside the disk
    print(
        f"femsand demo: cone under a point source on {mesh.name} "
        f"({dom.nnodes} nodes, {dom.ntriangles} triangles), k = {k}, Q = {rate}"
    )
    model = fs.VariationalModel(
        dom, k=k, support=0.0, source=fs.PointSource((0.0, 0.0), rate), solver=args.solver
    )
    out = Path(args.out) / "cone"
    t0 = time.perf_counter()
    res = model.run(t_end=t_end, dt=t_end / args.steps, output=str(out), progress=not args.quiet)
    assert isinstance(res, fs.VariationalResult)  # what VariationalModel.run returns
    wall = time.perf_counter() - t0
    H = fs.analytic.cone_height(t_end, rate, k)
    print(
        f"solver {res.solver}: {len(res.times) - 1} steps in {wall:.2f} s, "
        f"{res.iterations.mean():.1f} iterations per step"
    )
    print(
        f"apex height {res.h.max():.5f}, exact cone {H:.5f} "
        f"(relative difference {res.h.max() / H - 1:+.2e}); max slope / k = "
        f"{res.max_slope_ratio.max():.8f}"
    )
    print("mass balance: " + res.mass_balance_line())
    print(f"wrote {res.output} (open it in ParaView)")
    return 0


def _run(args: argparse.Namespace) -> int:
    from femsand.io.case import load_case

    case = load_case(args.case)
    prefix = case.output_prefix(args.out)
    if prefix:
        _check_folder(Path(prefix).parent)
    dom = case.domain()
    model = case.make_model(dom)  # every input is checked before computing
    kw = case.run_kwargs(prefix)
    if prefix:
        ck = prefix + ".checkpoint.npz"
        kw.update(checkpoint=ck, checkpoint_every=args.checkpoint_every)
        if args.resume:
            kw["resume"] = ck
    print(
        f"femsand run {args.case}: {dom.nnodes} nodes, {dom.ntriangles} triangles, "
        f"model {case.model.get('type', 'variational')}"
    )
    t0 = time.perf_counter()
    res = model.run(progress=not args.quiet, **kw)
    print(f"{len(res.times) - 1} steps in {time.perf_counter() - t0:.2f} s")
    print("mass balance: " + res.mass_balance_line())
    for name, v in getattr(res, "outflow_by_part", {}).items():
        print(f"  outflow through {name}: {v[-1]:.8g}")
    if prefix:
        print(f"wrote {res.output}")
        if case.output.get("png", False):
            from femsand.viz import plot_surface

            png = plot_surface(res, prefix + ".png")
            print(f"wrote {png}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from femsand.io.case import load_case
    from femsand.run.cluster import sweep
    from femsand.run.sweep import parse_vary, plan_sweep

    case = load_case(args.case)
    vary = parse_vary(args.vary or [])
    zipped = True if args.zip else None
    plan = plan_sweep(case, vary, zip=zipped)  # every key path and value, before any run
    out = args.out or str(Path(case.output.get("folder", "out")) / f"{plan.name}_sweep")
    _check_folder(out)
    where = (
        f"scheduler {args.scheduler}"
        if args.scheduler
        else (f"{args.workers or os.cpu_count()} local worker processes")
    )
    print(
        f"femsand sweep {args.case}: {len(plan.runs)} run{'s' if len(plan.runs) != 1 else ''} over "
        f"{', '.join(plan.keys)} ({'zip' if plan.zip else 'product'}) on {where}, into {out}"
    )
    client = None
    if args.scheduler:
        from distributed import Client

        try:
            client = Client(args.scheduler, timeout=args.timeout)
        except OSError as exc:
            print(
                f"femsand: error: cannot reach the scheduler {args.scheduler}: {exc}",
                file=sys.stderr,
            )
            return 2
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # failures are printed below
            tab = sweep(
                case,
                vary,
                zip=zipped,
                workers=args.workers,
                client=client,
                output=out,
                resume=args.resume,
                progress=not args.quiet,
                checkpoint_every=args.checkpoint_every,
            )
    finally:
        if client is not None:
            client.close()
    print(tab)
    reused = len(tab) - len(tab.executed)
    print(
        f"{len(tab.done)} of {len(tab)} runs done"
        + (f" ({reused} finished earlier)" if reused else "")
        + f", {len(tab.failed)} failed, in {time.perf_counter() - t0:.2f} s; "
        f"wrote {Path(out) / 'sweep.csv'}"
    )
    return 1 if tab.failed else 0


def _converge(args: argparse.Namespace) -> int:
    from femsand.analysis.refinement import refinement_study
    from femsand.io.case import load_case

    case = load_case(args.case)
    _check_folder(args.out)
    dom = case.domain()
    case.make_model(dom)  # check the model before the study starts
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    dt = case.time.get("dt")
    tab = refinement_study(
        case.make_model,
        dom,
        levels=args.levels,
        t_end=case.time["t_end"],
        dt=dt,
        dt_refine=args.dt_refine and dt is not None,
        progress=not args.quiet,
    )
    print(tab)
    stem = out / f"{Path(args.case).stem}_convergence"
    print(f"wrote {tab.to_csv(stem.with_suffix('.csv'))} and {tab.plot(stem.with_suffix('.png'))}")
    return 0


def _render(args: argparse.Namespace) -> int:
    from femsand.viz import render

    for path in render(
        args.run,
        args.png,
        gif=args.gif,
        color_by=args.color_by,
        time_index=args.time_index,
        warp=args.warp,
    ):
        print(f"wrote {path}")
    return 0


def _info(args: argparse.Namespace) -> int:
    import femsand as fs

    dom = fs.Domain.from_file(args.mesh, open=args.open, wall=args.wall)
    print(f"{args.mesh}:")
    print(dom.summary())
    return 0


def _positive_int(text: str) -> int:
    """A count of at least 1 (an argparse type: a bad one exits 2 with its message)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``femsand`` console script."""
    parser = argparse.ArgumentParser(
        prog="femsand",
        description=(
            "Finite-element simulation of sand-pile surfaces: the variational model "
            "(any support) and the modified BCRE model."
        ),
    )
    from femsand import __version__

    parser.add_argument("--version", action="version", version=f"femsand {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="grow a cone on the bundled open disk and write VTK")
    p.add_argument("--out", default="femsand-demo", help="output folder (default femsand-demo)")
    p.add_argument(
        "--steps", type=_positive_int, default=20, help="number of time steps (default 20)"
    )
    p.add_argument("--solver", default="auto", help="auto, ipm, al, clarabel or alg2")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_demo)
    p = sub.add_parser("run", help="run a case file (TOML): mesh, model, sources, times, output")
    p.add_argument("case", help="case file, see examples/cases/")
    p.add_argument("--out", default=None, help="output folder (default: [output].folder)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--checkpoint-every",
        type=_positive_int,
        default=10,
        help="steps between checkpoints (default 10)",
    )
    p.add_argument(
        "--resume", action="store_true", help="continue an interrupted run from its checkpoint"
    )
    p.set_defaults(func=_run)
    p = sub.add_parser(
        "sweep",
        help="run a case file over every combination of parameter values on a Dask cluster",
    )
    p.add_argument("case", help="case file; its [sweep] table, if any, lists values too")
    p.add_argument(
        "--vary",
        action="append",
        metavar="KEY=V1,V2,...",
        help="values of one key path, e.g. model.k=0.6,0.8 or sources.0.rate=0.5,1 "
        "(repeatable; adds to or replaces the keys of the [sweep] table)",
    )
    p.add_argument("--zip", action="store_true", help="pair the value lists instead of combining")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        help="local worker processes (default: the cores)",
    )
    g.add_argument("--scheduler", default=None, help="address of a Dask scheduler, tcp://HOST:PORT")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to reach the scheduler")
    p.add_argument("--out", default=None, help="sweep folder (default: [output].folder/NAME_sweep)")
    p.add_argument(
        "--resume", action="store_true", help="keep finished runs, continue interrupted ones"
    )
    p.add_argument(
        "--checkpoint-every",
        type=_positive_int,
        default=10,
        help="steps between checkpoints (default 10)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_sweep)
    p = sub.add_parser("converge", help="mesh-refinement study of a case file")
    p.add_argument("case", help="case file")
    p.add_argument("--levels", type=_positive_int, default=4, help="refinement levels (default 4)")
    p.add_argument("--dt-refine", action="store_true", help="halve dt with the mesh size")
    p.add_argument("--out", default="out", help="folder for the CSV table and PNG plot")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_converge)
    p = sub.add_parser("render", help="draw a run (PVD or VTU) as a PNG and/or a GIF animation")
    p.add_argument("run", help="a .pvd collection or a .vtu file")
    p.add_argument("--png", default=None, help="picture of one step (default: the last)")
    p.add_argument("--gif", default=None, help="animation of every step")
    p.add_argument("--color-by", default="h", choices=("h", "thickness", "flux", "m", "slope"))
    p.add_argument("--time-index", type=int, default=-1, help="step drawn in the PNG")
    p.add_argument("--warp", type=float, default=1.0, help="vertical exaggeration")
    p.set_defaults(func=_render)
    p = sub.add_parser("info", help="describe a mesh: nodes, triangles, boundary parts, angles")
    p.add_argument("mesh", help="mesh file (gmsh .msh or any format meshio reads)")
    p.add_argument("--open", default="open", help="open boundary group (default 'open')")
    p.add_argument("--wall", default="wall", help="wall boundary group (default 'wall')")
    p.set_defaults(func=_info)
    args = parser.parse_args(argv)
    from femsand.errors import FemsandError, Interrupted

    try:
        return args.func(args)
    except (FemsandError, FileNotFoundError, ImportError) as exc:
        print(f"femsand: error: {exc}", file=sys.stderr)
        return 2
    except Interrupted as exc:  # SIGINT / SIGTERM: the checkpoint holds the last step
        print(f"femsand: {exc}", file=sys.stderr)
        if exc.checkpoint and args.command == "run":
            out = f" --out {args.out}" if args.out else ""
            print(f"femsand: continue with: femsand run {args.case}{out} --resume", file=sys.stderr)
        return exc.exit_status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
