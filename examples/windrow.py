"""A stacker moving back and forth along a line builds a windrow (a stockpile ridge).

Writes out/windrow.pvd, out/windrow.png and out/windrow.gif (the growth).

Run:  python examples/windrow.py
"""

import femsand as fs


def main(out="out", small=False):
    dom = fs.Domain.rectangle((0, 0), (3, 1.2), h=0.15 if small else 0.04)
    src = fs.MovingSource([(0.5, 0.6), (2.5, 0.6)], speed=2.0, rate=0.4, mode="bounce")
    res = fs.VariationalModel(dom, k=0.7, source=src).run(
        t_end=0.6 if small else 2.0,
        dt=0.2 if small else 0.05,
        output=f"{out}/windrow",
        progress=not small,
    )
    fs.plot_surface(res, f"{out}/windrow.png", color_by="h", warp=2.0)
    fs.animate(res.output, f"{out}/windrow.gif", color_by="h", warp=2.0, every=1 if small else 2)
    print(res.mass_balance_line())
    return res


if __name__ == "__main__":
    main()
