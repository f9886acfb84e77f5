"""Scripted mesh-refinement studies: error tables and observed orders of convergence.

A study refines a domain uniformly (every triangle split in four, boundary parts
kept), runs the same model on every level and measures the error of a quantity
against an exact solution or, without one, against the finest level.  The observed
order between two levels is ``log(e_coarse / e_fine) / log(h_coarse / h_fine)``;
the fitted order is the least-squares slope of ``log e`` against ``log h``.
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from femsand.errors import InputError
from femsand.io.files import atomic_write_text
from femsand.mesh.domain import Domain
from femsand.mesh.p1 import P1Space, locate_points, p1_space

__all__ = ["NORMS", "RefinementTable", "refinement_study"]

#: The error norms a study can measure.
NORMS = ("L1", "L2", "Linf")


@dataclass
class RefinementTable:
    """Errors and observed orders of a refinement study.

    Attributes
    ----------
    h : ndarray (L,)
        Mean edge length of every level.
    dofs : ndarray (L,)
        Nodes of every level.
    errors : dict of norm -> ndarray (L,)
        Error of every level (NaN for the finest level of a self-convergence study).
    seconds : ndarray (L,)
        Wall time of every level's run.
    quantity, reference : str
        What was measured and against what (``"exact solution"`` or ``"finest level"``).
    results : list
        The result of every level's run.

    Examples
    --------
    Errors divided by four whenever ``h`` is halved are of order 2:

    >>> import numpy as np
    >>> import femsand as fs
    >>> table = fs.RefinementTable(
    ...     h=np.array([0.2, 0.1, 0.05]),
    ...     dofs=np.array([40, 150, 580]),
    ...     errors={"L2": np.array([4e-2, 1e-2, 2.5e-3])},
    ...     seconds=np.zeros(3),
    ...     quantity="h",
    ...     reference="exact solution",
    ... )
    >>> table.orders("L2").tolist(), round(table.fitted_order("L2"), 12)
    ([2.0, 2.0], 2.0)
    >>> print(table)
    refinement study of h against the exact solution
    level         h     dofs      err L2  order   time s
        0    0.2000       40   4.000e-02      -     0.00
        1    0.1000      150   1.000e-02   2.00     0.00
        2    0.0500      580   2.500e-03   2.00     0.00
    fitted orders: L2 2.00
    """

    h: np.ndarray
    dofs: np.ndarray
    errors: dict
    seconds: np.ndarray
    quantity: str
    reference: str
    results: list = field(default_factory=list, repr=False)

    def orders(self, norm: str) -> np.ndarray:
        """Observed order between consecutive levels (length L - 1, NaN where undefined).

        ``log(e[i] / e[i+1]) / log(h[i] / h[i+1])``.

        Parameters
        ----------
        norm : str
            One of the norms of :attr:`errors`.

        Returns
        -------
        ndarray (L - 1,)

        Raises
        ------
        KeyError
            For a norm the study did not measure.

        Examples
        --------
        >>> import numpy as np
        >>> import femsand as fs
        >>> table = fs.RefinementTable(h=np.array([0.2, 0.1]), dofs=np.array([40, 150]),
        ...                            errors={"L1": np.array([0.3, 0.1])},
        ...                            seconds=np.zeros(2), quantity="h", reference="exact")
        >>> table.orders("L1").round(6).tolist()
        [1.584963]
        """
        e = self.errors[norm]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.log(e[:-1] / e[1:]) / np.log(self.h[:-1] / self.h[1:])

    def fitted_order(self, norm: str) -> float:
        """Least-squares slope of ``log e`` against ``log h`` over the levels with an error.

        Parameters
        ----------
        norm : str
            One of the norms of :attr:`errors`.

        Returns
        -------
        float
            NaN with fewer than two levels of finite positive error.

        Examples
        --------
        The finest level of a self-convergence study has no error of its own:

        >>> import numpy as np
        >>> import femsand as fs
        >>> table = fs.RefinementTable(h=np.array([0.4, 0.2, 0.1]), dofs=np.array([9, 25, 81]),
        ...                            errors={"Linf": np.array([0.2, 0.1, np.nan])},
        ...                            seconds=np.zeros(3), quantity="h",
        ...                            reference="finest level")
        >>> round(table.fitted_order("Linf"), 12)
        1.0
        """
        e = self.errors[norm]
        ok = np.isfinite(e) & (e > 0)
        if ok.sum() < 2:
            return float("nan")
        return float(np.polyfit(np.log(self.h[ok]), np.log(e[ok]), 1)[0])

    def rows(self) -> list[dict]:
        """The table as one dict per level (the rows of :meth:`to_csv`).

        Returns
        -------
        list of dict
            Keys ``level``, ``h``, ``dofs``, ``seconds`` and, for every norm,
            ``error_<norm>`` and ``order_<norm>`` (the order from the previous level,
            NaN on level 0).

        Examples
        --------
        >>> import numpy as np
        >>> import femsand as fs
        >>> table = fs.RefinementTable(h=np.array([0.2, 0.1]), dofs=np.array([40, 150]),
        ...                            errors={"L2": np.array([4e-2, 1e-2])},
        ...                            seconds=np.array([0.5, 2.0]), quantity="h",
        ...                            reference="exact solution")
        >>> table.rows()[1]
        {'level': 1, 'h': 0.1, 'dofs': 150, 'seconds': 2.0, 'error_L2': 0.01, 'order_L2': 2.0}
        """
        out = []
        for i in range(len(self.h)):
            row = {
                "level": i,
                "h": float(self.h[i]),
                "dofs": int(self.dofs[i]),
                "seconds": float(self.seconds[i]),
            }
            for norm, e in self.errors.items():
                row[f"error_{norm}"] = float(e[i])
                row[f"order_{norm}"] = float(self.orders(norm)[i - 1]) if i else float("nan")
            out.append(row)
        return out

    def __str__(self) -> str:
        norms = list(self.errors)
        head = (
            f"{'level':>5} {'h':>9} {'dofs':>8} "
            + " ".join(f"{'err ' + n:>11} {'order':>6}" for n in norms)
            + f" {'time s':>8}"
        )
        lines = [f"refinement study of {self.quantity} against the {self.reference}", head]
        for r in self.rows():
            cells = " ".join(f"{r['error_' + n]:11.3e} {r['order_' + n]:6.2f}" for n in norms)
            lines.append(
                f"{r['level']:5d} {r['h']:9.4f} {r['dofs']:8d} {cells} {r['seconds']:8.2f}"
            )
        lines.append(
            "fitted orders: " + ", ".join(f"{n} {self.fitted_order(n):.2f}" for n in norms)
        )
        return "\n".join(lines).replace(" nan", "   -").replace("  nan", "    -")

    def to_csv(self, path: str | Path) -> Path:
        """Write the table as CSV; returns the path.

        Parameters
        ----------
        path : str or path
            CSV file to write (its folder must exist).

        Returns
        -------
        pathlib.Path

        Examples
        --------
        >>> import tempfile
        >>> from pathlib import Path
        >>> import numpy as np
        >>> import femsand as fs
        >>> table = fs.RefinementTable(h=np.array([0.2, 0.1]), dofs=np.array([40, 150]),
        ...                            errors={"L2": np.array([4e-2, 1e-2])},
        ...                            seconds=np.zeros(2), quantity="h", reference="exact")
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     print(table.to_csv(Path(tmp) / "study.csv").read_text())
        level,h,dofs,seconds,error_L2,order_L2
        0,0.2,40,0.0,0.04,nan
        1,0.1,150,0.0,0.01,2.0
        <BLANKLINE>
        """
        path = Path(path)
        rows = self.rows()
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
        atomic_write_text(path, buf.getvalue())
        return path

    def plot(self, png: str | Path) -> Path:
        """Log-log plot of the errors against h with reference slopes; returns the path.

        Parameters
        ----------
        png : str or path
            Picture to write (matplotlib, off screen).

        Returns
        -------
        pathlib.Path

        Raises
        ------
        ImportError
            If matplotlib is not installed.

        Examples
        --------
        >>> import tempfile
        >>> from pathlib import Path
        >>> import numpy as np
        >>> import femsand as fs
        >>> table = fs.RefinementTable(h=np.array([0.2, 0.1]), dofs=np.array([40, 150]),
        ...                            errors={"L2": np.array([4e-2, 1e-2])},
        ...                            seconds=np.zeros(2), quantity="h", reference="exact")
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     png = table.plot(Path(tmp) / "orders.png")
        ...     print(png.name, png.stat().st_size > 0)
        orders.png True
        """
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4.5))
        for norm, e in self.errors.items():
            ok = np.isfinite(e)
            ax.loglog(
                self.h[ok], e[ok], "o-", label=f"{norm} (order {self.fitted_order(norm):.2f})"
            )
        h = self.h
        for p, style in ((1, "k--"), (2, "k:")):
            ref = [e for e in self.errors.values() if np.isfinite(e).any()]
            if ref:
                e0 = np.nanmax(ref[0])
                ax.loglog(h, e0 * (h / h[0]) ** p, style, lw=0.8, label=f"slope {p}")
        ax.set_xlabel("mean edge length h")
        ax.set_ylabel("error")
        ax.set_title(f"{self.quantity} vs {self.reference}")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(png, dpi=120)
        plt.close(fig)
        return Path(png)


def _nodal(result, quantity) -> tuple[np.ndarray, str]:
    if callable(quantity):
        return np.asarray(quantity(result), dtype=float), "nodes"
    if quantity in ("h", "thickness"):
        v = result.h if quantity == "h" else result.h - result.h0
        return np.asarray(v, dtype=float), "nodes"
    if quantity == "m" and np.shape(result.m) == np.shape(result.h):
        return np.asarray(result.m, dtype=float), "nodes"
    if quantity in ("flux", "m"):
        v = np.hypot(*np.asarray(result.flux).T) if quantity == "flux" else result.m
        return np.asarray(v, dtype=float), "cells"
    raise InputError(
        f"unknown quantity {quantity!r}: use 'h', 'thickness', 'm', 'flux' "
        "or a function of the result"
    )


def _norms(space: P1Space, e: np.ndarray, where: str, norms) -> dict:
    if where == "nodes":
        vals = {
            "L1": space.integrate(np.abs(e)),
            "L2": float(np.sqrt(max(e @ (space.M @ e), 0.0))),
            "Linf": float(np.abs(e).max()),
        }
    else:
        vals = {
            "L1": float(space.area @ np.abs(e)),
            "L2": float(np.sqrt(space.area @ e**2)),
            "Linf": float(np.abs(e).max()),
        }
    return {n: vals[n] for n in norms}


def _prolong(coarse: Domain, fine: Domain, values: np.ndarray, where: str) -> np.ndarray:
    """Values of a coarse P1 (nodes) or P0 (cells) field on a nested finer mesh."""
    if where == "nodes":
        pts = fine.mesh.p.T
    else:
        pts = fine.mesh.p[:, fine.mesh.t].mean(axis=1).T
    tri, bary = locate_points(coarse.mesh, pts)
    if (tri < 0).any():
        raise InputError(
            "refinement levels are not nested (a fine point lies outside the coarse mesh)"
        )
    if where == "cells":
        return values[tri]
    return (values[coarse.mesh.t[:, tri]].T * bary).sum(axis=1)


def refinement_study(
    make_model: Callable,
    domain: Domain,
    levels: int = 4,
    *,
    t_end: float,
    dt: float | None = None,
    dt_refine: bool = False,
    exact: Callable | None = None,
    norms=NORMS,
    quantity="h",
    progress: bool = False,
) -> RefinementTable:
    """Run ``make_model`` on ``levels`` uniformly refined copies of ``domain``.

    Parameters
    ----------
    make_model : callable
        ``make_model(domain)`` returns a model with ``run(t_end, dt, ...)``.
    domain : Domain
        Coarsest level.
    levels : int
        Number of levels (``>= 2``); level ``i`` is ``domain.refined(i)``.
    t_end, dt : float
        Time span and step of every run (``dt=None`` for adaptive models).
    dt_refine : bool
        Halve ``dt`` with the mesh size on every level.
    exact : callable, optional
        ``exact(x, y, t)`` for the quantity (at nodes, or at centroids for the
        per-triangle ``"flux"`` / ``"m"``); without it the finest level is the
        reference (its own error is NaN).
    norms : tuple of {"L1", "L2", "Linf"}
    quantity : {"h", "thickness", "m", "flux"} or callable
        What is compared; ``"flux"`` is ``|q|`` per triangle; a callable gets the
        result and returns nodal values.

    progress : bool
        Print the size and wall time of every level.

    Returns
    -------
    RefinementTable

    Raises
    ------
    InputError
        For fewer than two levels, an unknown norm or an unknown quantity.

    Examples
    --------
    The growing cone of a point source against its exact solution: the error falls as
    the disk is refined.

    >>> import femsand as fs
    >>> def make_model(dom):
    ...     return fs.VariationalModel(dom, k=1.0, source=fs.PointSource((0, 0), 1.0))
    >>> table = fs.refinement_study(make_model, fs.Domain.disk(1.0, h=0.5), levels=3,
    ...                             t_end=0.2, dt=0.1, exact=fs.analytic.cone)
    >>> table.reference, len(table.results)
    ('exact solution', 3)
    >>> bool(table.errors["L1"][2] < table.errors["L1"][0] / 2)
    True
    >>> fs.refinement_study(make_model, fs.Domain.disk(1.0, h=0.5), levels=1, t_end=0.2)
    Traceback (most recent call last):
    ...
    femsand.errors.InputError: levels must be an integer >= 2, got 1
    """
    if int(levels) != levels or levels < 2:
        raise InputError(f"levels must be an integer >= 2, got {levels!r}")
    bad = [n for n in norms if n not in NORMS]
    if bad:
        raise InputError(f"unknown norm(s) {bad}; choose from {NORMS}")
    doms, results, secs = [], [], []
    dom = domain
    for i in range(int(levels)):
        if i:
            dom = dom.refined()
        doms.append(dom)
        model = make_model(dom)
        kw = dict(t_end=t_end)
        if dt is not None:
            kw["dt"] = dt / 2**i if dt_refine else dt
        t0 = time.perf_counter()
        res = model.run(**kw)
        secs.append(time.perf_counter() - t0)
        results.append(res)
        if progress:
            print(f"level {i}: {dom.ntriangles} triangles, {secs[-1]:.2f} s", flush=True)
    fields = [_nodal(r, quantity) for r in results]
    where = fields[0][1]
    errors = {n: np.full(len(doms), np.nan) for n in norms}
    if exact is not None:
        for i, (d, (v, _)) in enumerate(zip(doms, fields)):
            pts = d.mesh.p if where == "nodes" else d.mesh.p[:, d.mesh.t].mean(axis=1)
            ex = np.asarray(exact(pts[0], pts[1], t_end), dtype=float) * np.ones(v.shape)
            for n, e in _norms(p1_space(d.mesh), v - ex, where, norms).items():
                errors[n][i] = e
        reference = "exact solution"
    else:
        fine, vf = doms[-1], fields[-1][0]
        space = p1_space(fine.mesh)
        for i, (d, (v, _)) in enumerate(zip(doms[:-1], fields[:-1])):
            for n, e in _norms(space, _prolong(d, fine, v, where) - vf, where, norms).items():
                errors[n][i] = e
        reference = "finest level"
    name = quantity if isinstance(quantity, str) else getattr(quantity, "__name__", "quantity")
    return RefinementTable(
        h=np.array([d.mesh_size for d in doms]),
        dofs=np.array([d.nnodes for d in doms]),
        errors=errors,
        seconds=np.array(secs),
        quantity=name,
        reference=reference,
        results=results,
    )
