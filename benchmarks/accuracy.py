"""The accuracy table: observed orders under uniform refinement for every exact solution.

Each study refines the coarsest mesh uniformly (boundary parts kept) and prints the
errors in L1, L2 and Linf with observed orders between levels and the fitted order.

    python benchmarks/accuracy.py [--levels 4]
"""

from __future__ import annotations

import argparse

import numpy as np

import femsand as fs
from femsand import analytic
from femsand.analysis.refinement import refinement_study
from femsand.mesh.p1 import p1_space


def roof(x, y, t):
    return analytic.table(1.0 - np.maximum(np.abs(x), np.abs(y)), t, 1.0)


def ring_flux_error(levels: int) -> None:
    edges = np.linspace(0.1, 0.9, 9)
    rr = np.linspace(edges[:-1], edges[1:], 2001)
    q = analytic.disc_table_flux(rr, 1.5, 1.0)
    exact = np.trapezoid(q * rr, rr, axis=0) / np.trapezoid(rr, rr, axis=0)
    dom = fs.Domain.disk(1.0, h=0.2)
    print("disc table, steady flux q = (w/2) r: mean over 8 rings of |ring mean of q.r - exact|")
    print(f"{'level':>5} {'h':>9} {'triangles':>9} {'error':>11} {'order':>6}")
    prev = None
    for i in range(levels):
        res = fs.VariationalModel(dom, k=1.0, source=1.0).run(t_end=1.5, dt=0.5)
        m = fs.diagnostics.ring_mean_radial_flux(p1_space(dom.mesh), res.flux, edges)
        e = float(np.abs(m - exact).mean())
        order = np.log(prev[1] / e) / np.log(prev[0] / dom.mesh_size) if prev else float("nan")
        print(f"{i:5d} {dom.mesh_size:9.4f} {dom.ntriangles:9d} {e:11.3e} {order:6.2f}")
        prev = (dom.mesh_size, e)
        dom = dom.refined()
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--levels", type=int, default=4)
    L = ap.parse_args().levels
    vi = lambda src: lambda d: fs.VariationalModel(d, k=1.0, source=src)
    studies = [
        (
            "open square table, uniform source, filling (t = 0.5): min(w t, k d)",
            lambda: refinement_study(
                vi(1.0),
                fs.Domain.rectangle((-1, -1), (1, 1), h=0.125),
                levels=L,
                t_end=0.5,
                dt=0.25,
                exact=roof,
            ),
        ),
        (
            "open square table, steady roof (t = 2): k d",
            lambda: refinement_study(
                vi(1.0),
                fs.Domain.rectangle((-1, -1), (1, 1), h=0.125),
                levels=L,
                t_end=2.0,
                dt=1.0,
                exact=roof,
            ),
        ),
        (
            "growing cone under a point source (t = 0.5)",
            lambda: refinement_study(
                vi(fs.PointSource((0, 0), 1.0)),
                fs.Domain.disk(1.0, h=0.2),
                levels=L,
                t_end=0.5,
                dt=0.25,
                exact=lambda x, y, t: analytic.cone(x, y, t),
            ),
        ),
        (
            "BCRE nu = 0.2, lam = 0.02, self-convergence of h (fixed dt = 0.01, t = 0.3)",
            lambda: refinement_study(
                lambda d: fs.BCREModel(
                    d, k=1.0, nu=0.2, lam=0.02, source=fs.DiskSource((0, 0), 0.15, 0.5)
                ),
                fs.Domain.rectangle((0, 0), (1, 1), h=0.2, wall=["left", "bottom"]),
                levels=L,
                t_end=0.3,
                dt=0.01,
            ),
        ),
    ]
    for title, make in studies:
        print(title)
        tab = make()
        print(tab)
        print(
            "max mass-balance error over all levels: "
            f"{max(r.balance_error.max() for r in tab.results):.1e}\n"
        )
    ring_flux_error(L)


if __name__ == "__main__":
    main()
