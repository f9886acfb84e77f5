"""Sand poured into a hopper with steep walls: a flat bottom of radius 0.3 and conical
walls rising at slope 2.5, steeper than the angle of repose (k = 0.7).  The pile fills
the bottom and climbs the walls at slope k; above it the walls stay bare (the general
model: h >= h0, |grad h| <= k where sand lies).  Writes out/hopper.pvd, out/hopper.png
(the surface, coloured by thickness) and out/hopper_profile.png (a section).

Run:  python examples/hopper.py
"""

import numpy as np

import femsand as fs

SLOPE, BOTTOM, K = 2.5, 0.3, 0.7


def support(x, y):
    return SLOPE * np.maximum(np.hypot(x, y) - BOTTOM, 0.0)


def main(out="out", small=False):
    dom = fs.Domain.disk(1.0, h=0.08 if small else 0.025)
    model = fs.VariationalModel(
        dom, k=K, support=support, source=fs.DiskSource((0.12, 0.0), 0.08, 1.0)
    )
    res = model.run(
        t_end=1.0,  # the pile stands above the hopper's bottom rim, in view
        dt=0.2 if small else 0.05,
        output=f"{out}/hopper",
        progress=not small,
    )
    fs.plot_surface(res, f"{out}/hopper.png", color_by="thickness")
    fs.plot_profile(res, (-1.0, 0.0), (1.0, 0.0), f"{out}/hopper_profile.png")
    print(res.mass_balance_line())
    print(f"bare nodes at the end: {int(res.bare.sum())} of {dom.nnodes}")
    return res


if __name__ == "__main__":
    main()
