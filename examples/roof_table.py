"""Uniform rain of sand on an open square table: the pile grows to the roof h = k d.

Writes out/roof.pvd, out/roof.png (the pile) and out/roof_profile.png (the profile
along the diagonal against the exact min(w t, k d)).

Run:  python examples/roof_table.py
"""

import numpy as np

import femsand as fs


def main(out="out", small=False):
    dom = fs.Domain.rectangle((-1, -1), (1, 1), h=0.15 if small else 0.03)
    res = fs.VariationalModel(dom, k=1.0, source=1.0).run(
        t_end=1.2, dt=0.3 if small else 0.1, output=f"{out}/roof", progress=not small
    )
    fs.plot_surface(res, f"{out}/roof.png", color_by="h")
    d = lambda x, y: 1 - np.maximum(np.abs(x), np.abs(y))
    fs.plot_profile(
        res,
        (-1, -1),
        (1, 1),
        f"{out}/roof_profile.png",
        exact=lambda x, y: fs.analytic.table(d(x, y), 1.2, 1.0),
    )
    print(res.mass_balance_line())
    return res


if __name__ == "__main__":
    main()
