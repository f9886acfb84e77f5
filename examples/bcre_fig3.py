"""Fig. 3 of Prigozhin & Zaltzman (2000): piles growing below a point-like source.
The modified BCRE model with eps_h = eps_m = 0, m(0) = 0, lam = 0.1 nu, k = 1.

(a) small piles, nu = 0.2: the curved tails at the foot are clearly seen;
(b) large piles, nu = 0.01 (solid) against the growing cone of the variational model
    (dashed), pi H^3 / 3 = Q t: the tails are hard to detect.

The source (rate Q = 1 on the disc r < 0.05) sits at the corner of a quarter disc whose
straight edges are walls, which is the full axisymmetric problem at a quarter of the cost.
Stages are shown when the exact cone has height H = 0.25, 0.5, 0.75 and 1.

Writes ``OUT/bcre_fig3.png`` and the VTK series ``OUT/bcre_nu0p2.pvd``,
``OUT/bcre_nu0p01.pvd`` (point data h, thickness, m; cell data slope, psi, flux).

Run:  python examples/bcre_fig3.py [--out out] [--small]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import femsand as fs  # noqa: E402
from femsand.analysis.profiles import radial_profile  # noqa: E402
from femsand.models.bcre import BCREModel  # noqa: E402

STAGES = (0.25, 0.5, 0.75, 1.0)  # heights of the exact cone at the stages
REFERENCE = Path(__file__).resolve().parents[1] / "tests" / "data" / "bcre_radial_reference.npz"


def main(out: str = "out", small: bool = False) -> dict:
    """Run both cases, draw the figure; returns ``{nu: BCREResult}``."""
    h = 0.08 if small else 0.025
    dom = fs.Domain.quarter_disk(1.5, h, h_center=h / 4, r_center=0.06, r_pile=1.35, h_outer=3 * h)
    times = [math.pi * H**3 / 3.0 for H in STAGES]
    Path(out).mkdir(parents=True, exist_ok=True)
    runs = {}
    for nu in (0.2, 0.01):
        model = BCREModel(
            dom, k=1.0, nu=nu, lam=0.1 * nu, source=fs.DiskSource((0.0, 0.0), radius=0.05, rate=1.0)
        )
        prefix = f"{out}/bcre_nu{nu:g}".replace(".", "p")  # bcre_nu0p2, bcre_nu0p01
        res = model.run(t_end=times[-1], output=prefix, save_at=times)
        print(f"nu = {nu}: {res.stats_line()}; {res.mass_balance_line()}")
        runs[nu] = res

    ref = np.load(REFERENCE) if REFERENCE.is_file() else None
    r = np.linspace(0.0, 1.4, 701)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8), sharey=True)
    for ax, nu, label in zip(axes, (0.2, 0.01), ("(a) small piles", "(b) large piles")):
        for i, (t, hs, _) in enumerate(runs[nu].snapshots):
            ax.plot(
                r,
                radial_profile(dom, hs, r),
                "C0-",
                lw=1.6,
                label=f"BCRE, nu = {nu}" if i == 0 else None,
            )
            if nu == 0.01:
                ax.plot(
                    r,
                    fs.analytic.cone(r, 0 * r, t),
                    "k--",
                    lw=1.0,
                    label="variational model (cone)" if i == 0 else None,
                )
            elif ref is not None:
                ax.plot(
                    ref["r_nu0.2"],
                    ref["h_stages_nu0.2"][i],
                    "k:",
                    lw=1.0,
                    label="axisymmetric reference" if i == 0 else None,
                )
        ax.set_xlim(0, 1.4)
        ax.set_ylim(0, 1.05)
        ax.set_xlabel("r")
        ax.set_title(f"{label}: nu = {nu}, lambda = {0.1 * nu:g}")
        ax.legend(loc="upper right")
    axes[0].set_ylabel("h")
    fig.suptitle(f"Piles growing below a point-like source ({dom.nnodes} nodes, quarter disc)")
    fig.tight_layout()
    fig.savefig(f"{out}/bcre_fig3.png", dpi=120)
    plt.close(fig)
    return runs


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out")
    ap.add_argument("--small", action="store_true", help="coarse mesh (a quick look)")
    a = ap.parse_args()
    main(a.out, a.small)
