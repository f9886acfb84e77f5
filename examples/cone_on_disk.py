"""A cone grows under a point source on the bundled open disk.

Writes ``out/cone.pvd`` (open it in ParaView) and ``out/cone.png``: the height field,
the flux magnitude and the radial profile against the exact cone ``h = H(t) - k r``,
``pi H^3 / (3 k^2) = Q t``.

Run:  python examples/cone_on_disk.py [--out out] [--h 0.04]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import femsand as fs  # noqa: E402
from femsand.io.bundled import bundled_mesh  # noqa: E402


def main(
    out: str = "out", h: float | None = None, steps: int = 10, small: bool = False
) -> fs.VariationalResult:
    if small:
        h, steps = 0.15, 3
    dom = fs.Domain.from_file(bundled_mesh("disk")) if h is None else fs.Domain.disk(1.0, h=h)
    Q, k = 1.0, 1.0
    t_end = fs.analytic.cone_arrival_time(0.9, Q, k)
    model = fs.VariationalModel(dom, k=k, support=0.0, source=fs.PointSource((0.0, 0.0), Q))
    res = model.run(t_end=t_end, dt=t_end / steps, output=f"{out}/cone", progress=True)
    print(res.mass_balance_line())

    x, y = dom.mesh.p
    fig, (ax1, ax3, ax2) = plt.subplots(1, 3, figsize=(16, 4.5))
    tpc = ax1.tripcolor(x, y, dom.mesh.t.T, res.h, shading="gouraud", cmap="viridis")
    fig.colorbar(tpc, ax=ax1, label="height h")
    ax1.set_aspect("equal")
    ax1.set_title(f"pile at t = {t_end:.3f} ({dom.ntriangles} triangles)")
    tpc = ax3.tripcolor(x, y, dom.mesh.t.T, facecolors=res.m, cmap="magma")
    fig.colorbar(tpc, ax=ax3, label="m = |q| / k")
    ax3.set_aspect("equal")
    ax3.set_title("surface flux magnitude (the multiplier)")
    r = np.hypot(x, y)
    order = np.argsort(r)
    ax2.plot(r[order], res.h[order], ".", ms=2, label="femsand (nodes)")
    ax2.plot(
        r[order], fs.analytic.cone(x, y, t_end, rate=Q, k=k)[order], "k-", lw=1, label="exact cone"
    )
    ax2.set_xlabel("r")
    ax2.set_ylabel("h")
    ax2.legend()
    ax2.set_title("radial profile")
    fig.tight_layout()
    Path(out).mkdir(parents=True, exist_ok=True)
    fig.savefig(f"{out}/cone.png", dpi=120)
    plt.close(fig)
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out")
    ap.add_argument(
        "--h",
        type=float,
        default=None,
        help="mesh size of a generated disk (default: the bundled disk mesh)",
    )
    ap.add_argument("--steps", type=int, default=10)
    a = ap.parse_args()
    main(a.out, a.h, a.steps)
