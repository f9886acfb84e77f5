"""Outflow against the angle of repose for the walled bin: a parameter sweep.

A disk source pours Q = 1 into the bin (walls on three sides, the side y = 1 open)
for each slope k.  The pile reaches the open side early and from then on most of the
inflow spills, while the pile keeps filling slowly against the walls.  The model has
an exact scaling: the admissible set of slope k is k times that of slope 1, so
``h_k(t) = k h_1(t / k)`` (with the step scaled alike): ``volume / k`` against
``t / k`` is one curve for every k, and a smaller slope is further along it at the
same time.  The left panel shows outflow and volume at t = 3 against k; the right one
``volume / k`` against ``t / k`` from every run's history CSV (the curves differ only
by the time step, ``dt / k`` in the scaled time).

The runs go to a LocalCluster of worker processes (one BLAS thread each).  Writes
out/sweep_bin/ (sweep.csv and one folder per run with its VTK series and history)
and out/sweep_bin.png.

Run:  python examples/sweep_bin.py [--workers N]
"""

import functools
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import femsand as fs  # noqa: E402
from femsand.io.bundled import bundled_mesh  # noqa: E402


def bin_run(k, t_end=3.0, dt=0.05):
    """The walled bin under a disk source, slope k: a model and its run arguments."""
    dom = fs.Domain.from_file(bundled_mesh("bin"))
    model = fs.VariationalModel(dom, k=k, source=fs.DiskSource((0.6, 0.4), 0.1, 1.0))
    return model, {"t_end": t_end, "dt": dt}


def main(out="out", small=False, workers=None):
    t_end = 1.0 if small else 3.0
    build = functools.partial(bin_run, t_end=t_end, dt=0.25 if small else 0.05)
    ks = [0.5, 0.8, 1.1] if small else list(np.round(np.linspace(0.4, 1.2, 9), 3))
    table = fs.sweep(
        build, {"k": ks}, workers=workers, output=f"{out}/sweep_bin", progress=not small
    )
    print(table)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.5))
    table.plot("k", ["outflow", "volume"], ax=ax)
    ax.plot(table.column("k"), t_end + 0 * table.column("k"), "k--", lw=1, label="inflow Q t")
    ax.set_ylabel("volume")
    ax.set_title(f"walled bin, Q = 1, t = {t_end:g}: what stays and what spills")
    ax.legend(fontsize=8)
    for row in table.done:
        hist = np.genfromtxt(f"{row['folder']}/run.csv", delimiter=",", names=True)
        k = row["k"]
        bx.plot(hist["time"] / k, hist["volume"] / k, lw=1.2, label=f"k = {k:g}")
    bx.set_xlabel("t / k")
    bx.set_ylabel("volume / k")
    bx.set_title("every slope on one curve: h_k(t) = k h_1(t / k)")
    bx.legend(fontsize=7, ncol=2)
    bx.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(f"{out}/sweep_bin.png", dpi=120)
    plt.close(fig)
    return table


if __name__ == "__main__":
    n = int(sys.argv[sys.argv.index("--workers") + 1]) if "--workers" in sys.argv else None
    main(workers=n)
