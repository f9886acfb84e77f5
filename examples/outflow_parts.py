"""How much leaves over each open edge: a table open on three sides, one wall.

The source sits off centre, so most material leaves over the nearest open edge.
Writes out/parts.pvd, out/parts.csv (outflow per boundary part at every step) and
out/parts_outflow.png.

Run:  python examples/outflow_parts.py
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import femsand as fs  # noqa: E402


def main(out="out", small=False):
    dom = fs.Domain.rectangle((0, 0), (2, 1), h=0.2 if small else 0.05, wall="top")
    src = fs.DiskSource((0.6, 0.4), 0.1, 1.0)
    res = fs.VariationalModel(dom, k=1.0, source=src).run(
        t_end=2.0, dt=0.5 if small else 0.05, output=f"{out}/parts", progress=not small
    )
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, q in res.outflow_by_part.items():
        ax.plot(res.times, q, label=f"through {name}")
    ax.plot(res.times, res.inflow, "k--", lw=1, label="inflow")
    ax.set_xlabel("time")
    ax.set_ylabel("cumulative volume")
    ax.legend()
    ax.set_title("outflow per open boundary part")
    fig.tight_layout()
    fig.savefig(f"{out}/parts_outflow.png", dpi=120)
    plt.close(fig)
    for name, q in res.outflow_by_part.items():
        print(f"outflow through {name}: {q[-1]:.4f}")
    print(res.mass_balance_line())
    return res


if __name__ == "__main__":
    main()
