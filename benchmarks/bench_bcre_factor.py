"""SuperLU on Newton matrices of the grown Fig. 3 pile: COLAMD with partial pivoting
against the nested-dissection order with partial and with threshold pivoting.

The Fig. 3 case (nu = 0.01, lam = 0.001, quarter disc) is run on a coarse mesh
(``--coarse``, mesh size) to the times ``--at``; each state is interpolated to a fine
mesh (``--fine``), the Newton matrix of a step ``dt = 2e-3`` is assembled there (exact
zeros dropped, as the model does) and factorised three ways, each the fastest of three:

* ``colamd``: COLAMD column order, SuperLU's partial pivoting (``diag_pivot_thresh = 1``);
* ``nd, pivot 1``: the model's nested-dissection order, partial pivoting;
* ``nd, pivot 0.01``: that order, the diagonal kept as pivot unless it is below 0.01
  of its column (the model's default).

Printed per time: unknowns, entries, seconds of factorisation (the permutation
included) and of one solve, entries of the factors and the relative residual of the
solve.  1 BLAS thread.

    python benchmarks/bench_bcre_factor.py                       # 65k states on 262k
    python benchmarks/bench_bcre_factor.py --coarse 0.016 --fine 0.008 --at 0.3
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator
from threadpoolctl import threadpool_limits

_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if os.path.isdir(os.path.join(_REPO, "femsand")) and _REPO not in sys.path:
    sys.path.insert(0, _REPO)

import femsand as fs  # noqa: E402
from femsand.models.bcre import BCREModel  # noqa: E402
from femsand.solvers.krylov import PermutedLU  # noqa: E402


def fig3_model(h: float) -> BCREModel:
    dom = fs.Domain.quarter_disk(1.5, h, h_center=h / 4, r_center=0.06, r_pile=1.35, h_outer=3 * h)
    return BCREModel(
        dom, k=1.0, nu=0.01, lam=0.001, source=fs.DiskSource((0.0, 0.0), radius=0.05, rate=1.0)
    )


def states_at(h: float, times: list[float]) -> dict:
    """``(h, m)`` of the coarse Fig. 3 run at the first accepted step past each time."""
    model = fig3_model(h)
    out = {}

    def callback(t, hh, m):
        for tc in times:
            if t >= tc and tc not in out:
                out[tc] = (hh.copy(), m.copy())

    model.run(t_end=max(times) * 1.001, callback=callback)
    return out, model.domain.mesh.p.T


def interpolate(xy_from, v, xy_to):
    out = LinearNDInterpolator(xy_from, v)(xy_to)
    bad = ~np.isfinite(out)  # fine nodes just outside the coarse polygonal boundary
    out[bad] = NearestNDInterpolator(xy_from, v)(xy_to[bad])
    return out


def fastest(f, n=3):
    best, r = math.inf, None
    for _ in range(n):
        t = time.perf_counter()
        r = f()
        best = min(best, time.perf_counter() - t)
    return best, r


VARIANTS = {
    "colamd": lambda J, order: spla.splu(sp.csc_matrix(J), permc_spec="COLAMD"),
    "nd, pivot 1": lambda J, order: PermutedLU(J, order, pivot_threshold=1.0),
    "nd, pivot 0.01": lambda J, order: PermutedLU(J, order, pivot_threshold=0.01),
}


def measure(factor, J, order, b):
    """Seconds of the factorisation and of a solve, entries of the factors, residual."""
    tf, lu = fastest(lambda: factor(J, order))
    ts, x = fastest(lambda: lu.solve(b))
    inner = getattr(lu, "lu", lu)  # the SuperLU object inside a PermutedLU
    res = float(np.linalg.norm(J @ x - b) / np.linalg.norm(b))
    return tf, ts, inner.L.nnz + inner.U.nnz, res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--coarse", type=float, default=0.008)
    ap.add_argument("--fine", type=float, default=0.004)
    ap.add_argument("--at", type=float, nargs="+", default=[0.3, 0.6, 1.0])
    a = ap.parse_args()
    with threadpool_limits(1):
        states, xy_c = states_at(a.coarse, a.at)
        fine = fig3_model(a.fine)
        xy = fine.domain.mesh.p.T
        print(
            f"Fig. 3 states of the h = {a.coarse} run on the h = {a.fine} quarter disc "
            f"({fine.domain.ntriangles} triangles); 1 BLAS thread"
        )
        print(
            f"{'t':>5} {'unknowns':>9} {'entries':>9} {'variant':>15} {'factor s':>9} "
            f"{'solve s':>8} {'fill':>11} {'residual':>9}"
        )
        for tc, (hc, mc) in states.items():
            D = fig3_model(a.fine).disc
            h = np.maximum(interpolate(xy_c, hc, xy), fine.h0)
            m = np.maximum(interpolate(xy_c, mc, xy), 0.0)
            J = sp.csr_matrix(D.jacobian(2e-3, D.evaluate(h, m, jacobian=True)), copy=True)
            J.eliminate_zeros()
            b = np.random.default_rng(0).standard_normal(J.shape[0])
            for name, factor in VARIANTS.items():
                tf, ts, fill, res = measure(factor, J, D.ordering, b)
                print(
                    f"{tc:>5} {J.shape[0]:>9} {J.nnz:>9} {name:>15} {tf:>9.3f} {ts:>8.4f} "
                    f"{fill:>11} {res:>9.1e}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
