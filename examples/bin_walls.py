"""A bin with walls on three sides: the pile leans on the walls and spills over the
open side.  Writes out/bin.pvd, out/bin.png (flux magnitude on the pile) and
out/bin_history.png (volume, inflow, outflow).

Run:  python examples/bin_walls.py
"""

import femsand as fs
from femsand.io.bundled import bundled_mesh


def main(out="out", small=False):
    dom = fs.Domain.from_file(bundled_mesh("bin"))
    model = fs.VariationalModel(dom, k=0.8, source=fs.DiskSource((0.6, 0.4), 0.1, 1.0))
    res = model.run(
        t_end=1.0 if small else 2.0,
        dt=0.25 if small else 0.05,
        output=f"{out}/bin",
        progress=not small,
    )
    fs.plot_surface(res, f"{out}/bin.png", color_by="flux")
    fs.plot_history(res, f"{out}/bin_history.png")
    print(res.mass_balance_line())
    return res


if __name__ == "__main__":
    main()
