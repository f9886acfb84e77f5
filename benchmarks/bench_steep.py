"""Cost of a step on a support steeper than ``k`` (the general model) against the
convex variational inequality on the same mesh.

Two supports on the unit disk, k = 1, a unit point source at the centre, 10 steps:

* ``pit``: the conical pit ``h0 = 2 r`` (the pile fills its bottom);
* ``hill``: the conical hill ``h0 = 2 (0.4 - r)^+`` with the source on its apex (the
  grains run down the bare face and pile at its foot).

Each runs in three variants of the general model, side by side with the flat support
``h0 = 0`` (the present VI, with the default active region and on the whole mesh), same
mesh, source and steps, in the same process with one BLAS thread:

* ``default``: passes on the active region with the local prediction of the covered
  set (``cover_prediction = 2`` layers, local solves to ``cover_prediction_tol``), also
  before the first pass of a step;
* ``no predict``: passes on the active region, one pass per update of the bare set;
* ``whole``: no prediction, every pass on the whole mesh (``region="whole"``);
* ``known bare``: every step started from the bare set the ``default`` run ended that
  step with, no prediction: one pass per step, the floor of the bare-set fixed point
  (what a prediction that is exact and free would give).

Reported: interior-point iterations per step (the local solves of the prediction
included), passes of the bare-set fixed point per step, the mean share of the free
nodes the passes solved for, seconds per step, its ratio to the flat VI (default
region, and whole mesh) and the largest balance error.

    python benchmarks/bench_steep.py --h 0.05 0.03 0.02 [--cases hill] [--repeat 3]
        [--steps 20 --t-end 0.4]

``--repeat N`` runs every variant and the flat VI N times, round after round through all
of them, and reports the fastest run of each (seconds per step) and the median over the
rounds of each round's ratio to the flat VI (the machine is shared and has slow spells
of minutes: a ratio within one round compares runs made a few seconds apart).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if os.path.isdir(os.path.join(_REPO, "femsand")) and _REPO not in sys.path:
    sys.path.insert(0, _REPO)

import femsand as fs  # noqa: E402

SUPPORTS = {
    "pit": (lambda x, y: 2.0 * np.hypot(x, y), 0.5),
    "hill": (lambda x, y: 2.0 * np.maximum(0.4 - np.hypot(x, y), 0.0), 0.2),
    "flat": (0.0, None),
}


VARIANTS = {
    "default": dict(),
    "no predict": dict(cover_prediction=0),
    "whole": dict(cover_prediction=0, region="whole"),
}


class _Recording(fs.VariationalModel):
    """The general model, keeping the bare set each step ended with."""

    def begin_run(self) -> None:
        super().begin_run()
        self.bare_sets = []

    def step(self, h, t, dt, warm=None):
        out = super().step(h, t, dt, warm)
        if self._bare is not None:
            self.bare_sets.append(self._bare.copy())
        return out


class _KnownBare(fs.VariationalModel):
    """The general model with step ``i`` started from the bare set ``known[i]``."""

    def begin_run(self) -> None:
        super().begin_run()
        self.steps_done = 0

    def step(self, h, t, dt, warm=None):
        self._bare = self.known[self.steps_done].copy()
        self.steps_done += 1
        return super().step(h, t, dt, warm)


def _one(dom, support, t_end, steps, region="auto", cover_prediction=None, known=None):
    cls = _Recording if known is None else _KnownBare
    model = cls(dom, k=1.0, support=support, source=fs.PointSource((0, 0), 1.0), region=region)
    if known is not None:
        model.known = known
        model.cover_prediction = 0
    if cover_prediction is not None:
        model.cover_prediction = cover_prediction
    res = model.run(t_end=t_end, dt=t_end / steps)
    return res, model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h", type=float, nargs="+", default=[0.05, 0.03, 0.02])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument(
        "--t-end", type=float, default=None, help="end time for every case (default: the case's)"
    )
    ap.add_argument("--cases", nargs="+", default=["pit", "hill"], choices=["pit", "hill"])
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    with threadpool_limits(1):
        pools = [(p["internal_api"], p["num_threads"]) for p in threadpool_info()]
        print(f"BLAS thread pools: {pools}")
        print(
            f"{'case':>5} {'triangles':>9} {'variant':>10} {'it/step':>8} {'passes':>7} "
            f"{'max':>4} {'region':>6} {'s/step':>8} {'flat s/step':>11} {'ratio':>6} "
            f"{'range':>10} "
            f"{'flat whole':>10} {'ratio':>6} {'balance':>8}"
        )
        for h in args.h:
            dom = fs.Domain.disk(1.0, h=h, points=[(0.0, 0.0)])
            for case in args.cases:
                support, t_end = SUPPORTS[case]
                t_end = args.t_end or t_end
                # the bare sets of the default run (the same in every run) for `known bare`
                _, model = _one(dom, support, t_end, args.steps)
                plan = {name: (support, kw) for name, kw in VARIANTS.items()}
                plan["known bare"] = (support, dict(known=model.bare_sets))
                plan["flat"] = (0.0, {})
                plan["flat whole"] = (0.0, dict(region="whole"))
                # the repeats go round the variants, so that a slow spell of the machine
                # falls on a whole round; the ratios are taken within each round
                runs, times = {}, {name: [] for name in plan}
                for _ in range(args.repeat):
                    for name, (sup, kw) in plan.items():
                        res, _ = _one(dom, sup, t_end, args.steps, **kw)
                        runs[name] = res
                        times[name].append(res.step_seconds.mean())
                ft, fwt = np.array(times.pop("flat")), np.array(times.pop("flat whole"))
                f, fw = ft.min(), fwt.min()
                for name in times:
                    res, t = runs[name], np.array(times[name])
                    s, r, rw = t.min(), np.median(t / ft), np.median(t / fwt)
                    lo, hi = (t / ft).min(), (t / ft).max()
                    print(
                        f"{case:>5} {dom.ntriangles:>9} {name:>10} "
                        f"{res.iterations.mean():>8.1f} {res.cover_passes.mean():>7.2f} "
                        f"{int(res.cover_passes.max()):>4} {res.region_fraction.mean():>6.2f} "
                        f"{s:>8.3f} {f:>11.3f} {r:>6.2f} {f'{lo:.2f}-{hi:.2f}':>10} "
                        f"{fw:>10.3f} {rw:>6.2f} "
                        f"{res.balance_error.max():>8.1e}",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
