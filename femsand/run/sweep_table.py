"""The table of a parameter sweep: one row per run, written as CSV, plotted."""

from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from femsand.errors import InputError
from femsand.io.files import atomic_write_text

__all__ = ["SweepTable", "METRICS"]

# the columns every row has after the parameters, in order (then outflow per part)
METRICS = (
    "status",
    "t_end",
    "volume",
    "inflow",
    "outflow",
    "balance_error",
    "max_height",
    "max_thickness",
    "max_slope_ratio",
    "steps",
    "rejected",
    "iterations",
    "seconds",
    "resumed_from",
)
_TAIL = ("worker", "folder", "error")


def _text(v) -> str:
    from femsand.run.sweep import value_text

    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return value_text(v)


@dataclass
class SweepTable:
    """Results of a sweep, one row per run in the sweep's order.

    Every row holds ``run`` (its index), the parameters (one column per key path),
    ``status`` (``done``, ``failed`` or ``pending``), the final ``volume``, ``inflow``
    and ``outflow`` and ``outflow:<part>`` for each open boundary part, the relative
    mass-balance error, ``max_height`` (``max h``), ``max_thickness``
    (``max (h - h0)``), ``max_slope_ratio`` (``max |grad h| / k`` over the run),
    ``steps`` (accepted), ``rejected``, ``iterations`` (solver iterations in all
    steps), ``seconds`` (wall time of the run on its worker; a resumed run counts its
    own part), ``resumed_from`` (the time of the checkpoint it continued, 0 for a
    fresh run), ``worker``, ``folder`` and ``error`` (the exception of a failed run).

    Attributes
    ----------
    keys : list of str
        The key paths varied.
    rows : list of dict
    executed : list of int
        Indices of the runs computed by the call that returned the table (the others
        were finished already and read back on resume).

    Examples
    --------
    >>> from femsand import SweepTable
    >>> tab = SweepTable(["model.k"], [
    ...     {"run": 0, "model.k": 0.6, "status": "done", "outflow": 0.25},
    ...     {"run": 1, "model.k": 0.8, "status": "failed", "error": "InputError: k"}])
    >>> len(tab), tab.column("model.k").tolist(), [r["run"] for r in tab.failed]
    (2, [0.6, 0.8], [1])
    >>> tab.column("outflow").tolist()
    [0.25, nan]
    """

    keys: list
    rows: list
    executed: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def columns(self) -> list[str]:
        """Column names: ``run``, the key paths, the metrics, ``outflow:<part>`` for
        every open part seen, then worker, folder and error."""
        parts = sorted({k for r in self.rows for k in r if k.startswith("outflow:")})
        return ["run", *self.keys, *METRICS, *parts, *_TAIL]

    @property
    def failed(self) -> list[dict]:
        """Rows of the runs that failed."""
        return [r for r in self.rows if r.get("status") == "failed"]

    @property
    def done(self) -> list[dict]:
        """Rows of the runs that finished."""
        return [r for r in self.rows if r.get("status") == "done"]

    def column(self, name: str) -> np.ndarray:
        """One column over all rows (floats, NaN where a run has no value; objects for
        non-numeric columns)."""
        if name not in self.columns:
            raise InputError(
                f"sweep table: no column {name!r} (columns: {', '.join(self.columns)})"
            )
        vals = [r.get(name) for r in self.rows]
        if all(isinstance(v, int | float) and not isinstance(v, bool) or v is None for v in vals):
            return np.array([np.nan if v is None else v for v in vals], dtype=float)
        return np.array(vals, dtype=object)

    def csv_text(self) -> str:
        """The table as CSV text (numbers to full precision)."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        cols = self.columns
        w.writerow(cols)
        for r in self.rows:
            w.writerow([_text(r.get(c)) for c in cols])
        return buf.getvalue()

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write the table as CSV, atomically (temporary name, rename); numbers to full
        precision.  Returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, self.csv_text(), durable=True)
        return path

    def __str__(self) -> str:
        cols = ["run", *self.keys, "status", "volume", "outflow", "max_slope_ratio", "steps"]
        cols += ["iterations", "seconds"]

        def cell(r, c):
            v = r.get(c)
            if isinstance(v, float):
                return f"{v:.6g}"
            return "" if v is None else str(v)

        cells = [[cell(r, c) for c in cols] for r in self.rows]
        width = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
        lines = ["  ".join(c.rjust(w) for c, w in zip(cols, width))]
        lines += ["  ".join(v.rjust(w) for v, w in zip(row, width)) for row in cells]
        for r in self.failed:
            lines.append(f"run {r['run']} failed: {r.get('error', '')}")
        return "\n".join(lines)

    def plot(self, x: str, y, png: str | os.PathLike | None = None, *, ax=None):
        """Plot column(s) ``y`` against the parameter ``x``: one line for every
        combination of the other parameters; failed runs are left out.

        Parameters
        ----------
        x : str
            A key path of the sweep (or any numeric column).
        y : str or list of str
            Column(s) to draw, e.g. ``"outflow"`` or ``["inflow", "outflow"]``.
        png : path, optional
            Save the figure there (and close it).
        ax : matplotlib Axes, optional
            Draw into these axes.

        Returns
        -------
        Path or Axes
            The PNG written, or the axes when ``png`` is None.
        """
        import matplotlib

        if png is not None and ax is None:
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        ys = [y] if isinstance(y, str) else list(y)
        for c in [x, *ys]:
            if c not in self.columns:
                raise InputError(
                    f"sweep table: no column {c!r} (columns: {', '.join(self.columns)})"
                )
        others = [k for k in self.keys if k != x]
        groups: dict = {}
        for r in self.done:
            label = ", ".join(f"{k} = {_text(r[k])}" for k in others)
            groups.setdefault(label, []).append(r)
        fig = None
        if ax is None:
            fig, ax = plt.subplots(figsize=(6, 4.5))
        for label, rows in groups.items():
            rows = sorted(rows, key=lambda r: r[x])
            for c in ys:
                name = ", ".join(s for s in (c if len(ys) > 1 else "", label) if s)
                ax.plot([r[x] for r in rows], [r.get(c, np.nan) for r in rows], "o-", label=name)
        ax.set_xlabel(x)
        ax.set_ylabel(ys[0] if len(ys) == 1 else ", ".join(ys))
        if len(groups) > 1 or len(ys) > 1:
            ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        if png is None:
            return ax
        fig = fig or ax.figure
        fig.tight_layout()
        fig.savefig(png, dpi=120)
        plt.close(fig)
        return Path(png)
