"""An avalanche: sand piled against the walls of a bin slides when the walls are removed.

The source stops at t = 1.5; at t = 1.6 every wall becomes open and the next step
projects the pile onto the new admissible set -- an instantaneous slide.  Writes
out/avalanche.pvd, out/avalanche_before.png, out/avalanche_after.png and
out/avalanche_history.png (the volume drops, the outflow jumps, the balance holds).

Run:  python examples/avalanche.py
"""

import numpy as np

import femsand as fs
from femsand.io.bundled import bundled_mesh


def main(out="out", small=False):
    dom = fs.Domain.from_file(bundled_mesh("bin"))
    dt = 0.3 if small else 0.1
    model = fs.VariationalModel(dom, k=0.8, source=fs.UniformSource(1.0).between(0, 1.5))
    res = model.run(
        t_end=2.0,
        dt=dt,
        output=f"{out}/avalanche",
        progress=not small,
        events=[fs.Event(1.6, open="all")],
    )
    i = int(np.searchsorted(res.times, 1.6 - 1e-9))
    fs.plot_surface(
        res.output,
        f"{out}/avalanche_before.png",
        time_index=i,
        warp=1.0,
        title=f"before the walls are removed, t = {res.times[i]:.2f}",
    )
    fs.plot_surface(
        res.output,
        f"{out}/avalanche_after.png",
        time_index=-1,
        warp=1.0,
        title=f"after the slide, t = {res.times[-1]:.2f}",
    )
    fs.plot_history(res, f"{out}/avalanche_history.png")
    print(
        f"volume before {res.volume[i]:.4f}, after {res.volume[-1]:.4f}; " + res.mass_balance_line()
    )
    return res


if __name__ == "__main__":
    main()
