"""Command line: ``femsand demo | info MESH``."""

from __future__ import annotations

import argparse
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np


def bundled_mesh(name: str) -> Path:
    """Path of a mesh shipped with femsand (``disk``, ``table``, ``bin``, ``lshape``,
    ``plate_hole``)."""
    try:
        folder = Path(str(resources.files("femsand.meshes")))
    except ModuleNotFoundError:  # running from a source checkout
        folder = Path(__file__).resolve().parents[1] / "meshes"
    path = folder / f"{name}.msh"
    if not path.is_file():
        raise FileNotFoundError(f"no bundled mesh named {name!r} ({path})")
    return path


def _demo(args: argparse.Namespace) -> int:
    import femsand as fs

    mesh = bundled_mesh("disk")
    dom = fs.Domain.from_file(mesh)
    rate, k = 1.0, 1.0
    t_end = fs.analytic.cone_arrival_time(0.95, rate, k)  # foot stays inside the disk
    print(f"femsand demo: cone under a point source on {mesh.name} "
          f"({dom.nnodes} nodes, {dom.ntriangles} triangles), k = {k}, Q = {rate}")
    model = fs.VariationalModel(dom, k=k, support=0.0, source=fs.PointSource((0.0, 0.0), rate),
                                solver=args.solver)
    out = Path(args.out) / "cone"
    t0 = time.perf_counter()
    res = model.run(t_end=t_end, dt=t_end / args.steps, output=str(out), progress=not args.quiet)
    wall = time.perf_counter() - t0
    H = fs.analytic.cone_height(t_end, rate, k)
    print(f"solver {res.solver}: {len(res.times) - 1} steps in {wall:.2f} s, "
          f"{res.iterations.mean():.1f} iterations per step")
    print(f"apex height {res.h.max():.5f}, exact cone {H:.5f} "
          f"(relative difference {res.h.max() / H - 1:+.2e}); max slope / k = "
          f"{res.max_slope_ratio.max():.8f}")
    print("mass balance: " + res.mass_balance_line())
    print(f"wrote {res.output} (open it in ParaView)")
    return 0


def _info(args: argparse.Namespace) -> int:
    import femsand as fs

    dom = fs.Domain.from_file(args.mesh, open=args.open, wall=args.wall)
    print(f"{args.mesh}:")
    print(dom.summary())
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``femsand`` console script."""
    parser = argparse.ArgumentParser(prog="femsand", description=(
        "Finite-element simulation of sand-pile surfaces (variational model)."))
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="grow a cone on the bundled open disk and write VTK")
    p.add_argument("--out", default="femsand-demo", help="output folder (default femsand-demo)")
    p.add_argument("--steps", type=int, default=20, help="number of time steps (default 20)")
    p.add_argument("--solver", default="auto", help="ipm, clarabel, alg2 or auto")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_demo)
    p = sub.add_parser("info", help="describe a mesh: nodes, triangles, boundary parts, angles")
    p.add_argument("mesh", help="mesh file (gmsh .msh or any format meshio reads)")
    p.add_argument("--open", default="open", help="open boundary group (default 'open')")
    p.add_argument("--wall", default="wall", help="wall boundary group (default 'wall')")
    p.set_defaults(func=_info)
    args = parser.parse_args(argv)
    from .errors import FemsandError

    try:
        return args.func(args)
    except (FemsandError, FileNotFoundError) as exc:
        print(f"femsand: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
