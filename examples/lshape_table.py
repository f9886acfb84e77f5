"""An L-shaped table with walls at the re-entrant corner under a uniform source.

The steady pile is k times the distance to the open edges: the walls hold material
up near the corner.  Writes out/lshape.pvd, out/lshape.png and out/lshape_profile.png
(a cut through the corner against the exact k d).

Run:  python examples/lshape_table.py
"""

import femsand as fs
from femsand.io.bundled import bundled_mesh


def main(out="out", small=False):
    dom = fs.Domain.from_file(bundled_mesh("lshape"))
    res = fs.VariationalModel(dom, k=1.0, source=1.0).run(
        t_end=1.5, dt=0.5 if small else 0.1, output=f"{out}/lshape", progress=not small
    )
    fs.plot_surface(res, f"{out}/lshape.png", color_by="h")
    fs.plot_profile(
        res,
        (0.0, 0.0),
        (1.0, 1.0),
        f"{out}/lshape_profile.png",
        exact=lambda x, y: fs.analytic.open_distance(dom, x, y),
    )
    print(res.mass_balance_line())
    return res


if __name__ == "__main__":
    main()
