"""Accuracy of the general model (supports steeper than k) against the exact
axisymmetric piles, and the relaxed convex model for comparison.

k = 1, unit point source at the centre of the unit disk (a mesh node), dt = 0.05:

* pit ``h0 = 2 r`` at t = 0.5: ``h = max(h0, H - k r)``, ``pi H^3 / (3 (s+k)^2) = Q t``;
* hill ``h0 = 2 (0.4 - r)^+`` at t = 0.2: ``h = max(h0, (H - k r)^+)``, H by the volume.

Prints the relative L2 error of the thickness, the observed order, the mass balance,
the largest slope ratio on covered triangles, the smallest thickness and the passes of
the bare-set fixed point per step; then the relaxed model on the hill.

    python benchmarks/steep_accuracy.py --h 0.1 0.05 0.03
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from threadpoolctl import threadpool_limits

_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if os.path.isdir(os.path.join(_REPO, "femsand")) and _REPO not in sys.path:
    sys.path.insert(0, _REPO)

import femsand as fs  # noqa: E402
from femsand import analytic  # noqa: E402
from femsand.mesh.p1 import p1_space  # noqa: E402

CASES = {
    "pit": (lambda x, y: 2.0 * np.hypot(x, y), 0.5, lambda x, y, t: analytic.pit(x, y, t, 2.0)),
    "hill": (
        lambda x, y: 2.0 * np.maximum(0.4 - np.hypot(x, y), 0.0),
        0.2,
        lambda x, y, t: analytic.hill(x, y, t, 2.0, 0.4),
    ),
}


def l2_rel(dom, thickness, exact):
    S = p1_space(dom.mesh)
    e = fs.diagnostics.error_norms(S, thickness, exact)
    return e["L2"] / np.sqrt(exact @ (S.M @ exact))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h", type=float, nargs="+", default=[0.1, 0.05, 0.03])
    args = ap.parse_args()
    with threadpool_limits(1):
        print(
            f"{'case':>5} {'h':>5} {'triangles':>9} {'L2 rel':>8} {'order':>6} {'balance':>8} "
            f"{'covered max slope/k - 1':>23} {'min h-h0':>9} {'passes':>6} {'max':>4}"
        )
        for case, (support, t_end, exact_f) in CASES.items():
            prev = None
            for h in args.h:
                dom = fs.Domain.disk(1.0, h=h, points=[(0.0, 0.0)])
                res = fs.VariationalModel(
                    dom, k=1.0, support=support, source=fs.PointSource((0, 0), 1.0)
                ).run(t_end=t_end, dt=0.05)
                x, y = dom.mesh.p
                err = l2_rel(dom, res.thickness, exact_f(x, y, t_end) - res.h0)
                order = "" if prev is None else f"{np.log(prev[1] / err) / np.log(prev[0] / h):.2f}"
                prev = (h, err)
                print(
                    f"{case:>5} {h:>5} {dom.ntriangles:>9} {err:>8.4f} {order:>6} "
                    f"{res.balance_error.max():>8.1e} {res.max_slope_ratio.max() - 1:>23.1e} "
                    f"{res.min_thickness.min():>9.1e} {res.passes.mean():>6.2f} "
                    f"{int(res.passes.max()):>4}",
                    flush=True,
                )
        support, t_end, exact_f = CASES["hill"]
        print("relaxed convex model (k = max(1, |grad h0|)) on the hill:")
        for h in args.h:
            dom = fs.Domain.disk(1.0, h=h, points=[(0.0, 0.0)])
            S = p1_space(dom.mesh)
            h0 = support(*dom.mesh.p)
            kr = np.maximum(1.0, fs.diagnostics.slope(S, h0))
            res = fs.VariationalModel(
                dom, k=kr, support=support, source=fs.PointSource((0, 0), 1.0)
            ).run(t_end=t_end, dt=0.05)
            x, y = dom.mesh.p
            err = l2_rel(dom, res.thickness, exact_f(x, y, t_end) - h0)
            apex = res.thickness[int(np.argmin(np.hypot(x, y)))]
            print(f"  h {h}: L2 rel {err:.4f}, thickness on the apex {apex:.4f} (exact 0)")


if __name__ == "__main__":
    main()
