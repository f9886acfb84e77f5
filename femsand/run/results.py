"""What every run returns: the fields and histories common to all models."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from femsand.analysis import diagnostics
from femsand.mesh.domain import Domain

__all__ = ["RunResult"]


@dataclass(kw_only=True)
class RunResult:
    r"""The record of a run, shared by every model (each model's result adds its fields).

    Attributes
    ----------
    times : ndarray (S+1,)
        Times of the accepted steps, ``times[0] = 0`` (or the start of the first run
        when it was extended).
    h, h0 : ndarray (N,)
        Final nodal surface and the support.
    volume : ndarray (S+1,)
        Volume of the pile, :math:`\int (h - h_0)\,dx`, at each time.
    stored_volume : ndarray (S+1,)
        All material in the domain: ``volume`` plus what is in transit (the BCRE model's
        ``lam * rolling_volume``; equal to ``volume`` in the variational model).
    inflow, outflow : ndarray (S+1,)
        Cumulative volume delivered by the sources and cumulative volume that left
        through the open boundary.  ``stored_volume = inflow - outflow`` checks the run.
    outflow_by_part : dict of str -> ndarray (S+1,)
        Cumulative outflow through each named open boundary part (gmsh group or
        ``left`` / ``right`` / ... of built-in shapes; ``"open"`` for unnamed facets).
    iterations, linear_solves : ndarray of int (S,)
        Solver (Newton or interior-point) iterations and linear solves of every
        accepted step.
    step_sizes, step_seconds : ndarray (S,)
        Size and wall time of every accepted step.
    error_estimates : ndarray (S,)
        Normalised local error estimate of every accepted step (``<= 1``; NaN for
        fixed steps).
    max_slope_ratio : ndarray (S+1,)
        ``max_T |grad h|_T / k_T`` at each time.
    accepted, rejected : int
        Accepted steps and rejected attempts (error too large or solver failure).
    total_iterations, total_linear_solves, total_factorizations : int
        Including the rejected attempts.
    snapshots : list of tuples
        ``(t, h, ...)`` at the requested ``save_at`` times (the model's state fields).
    seconds : float
        Wall time of this call of ``run`` (a resumed run counts its own part only).
    domain : Domain
        The domain at the start of the run.
    output : str or None
        Path of the PVD collection written, if any.

    Examples
    --------
    Uniform rain of intensity 1 on an open disk: the sources deliver the area per unit
    time, and what the pile does not hold has left through the rim (the boundary
    group ``"circle"`` of the built-in disk):

    >>> import numpy as np
    >>> import femsand as fs
    >>> dom = fs.Domain.disk(1.0, h=0.25)
    >>> res = fs.VariationalModel(dom, k=1.0, source=fs.UniformSource(1.0)).run(
    ...     t_end=1.0, dt=0.25)
    >>> isinstance(res, fs.RunResult), res.accepted, res.times.tolist()
    (True, 4, [0.0, 0.25, 0.5, 0.75, 1.0])
    >>> bool(np.isclose(res.inflow[-1], dom.area))
    True
    >>> bool(np.allclose(res.stored_volume, res.inflow - res.outflow))
    True
    >>> bool(res.outflow[-1] > 0), bool(np.allclose(res.outflow_by_part["circle"], res.outflow))
    (True, True)
    """

    times: np.ndarray
    h: np.ndarray
    h0: np.ndarray
    volume: np.ndarray
    stored_volume: np.ndarray
    inflow: np.ndarray
    outflow: np.ndarray
    outflow_by_part: dict = field(default_factory=dict)
    iterations: np.ndarray
    linear_solves: np.ndarray
    step_sizes: np.ndarray
    step_seconds: np.ndarray
    error_estimates: np.ndarray
    max_slope_ratio: np.ndarray
    accepted: int
    rejected: int = 0
    total_iterations: int = 0
    total_linear_solves: int = 0
    total_factorizations: int = 0
    snapshots: list = field(default_factory=list)
    seconds: float = 0.0
    domain: Domain | None = None
    output: str | None = None

    @property
    def thickness(self) -> np.ndarray:
        """``h - h0`` at the final time.

        Examples
        --------
        The apex of a cone grown by a point source, against the exact cone height:

        >>> import femsand as fs
        >>> model = fs.VariationalModel(fs.Domain.disk(1.0, h=0.25), k=1.0,
        ...                             source=fs.PointSource((0, 0), 1.0), support=0.1)
        >>> res = model.run(t_end=0.2, dt=0.1)
        >>> bool(abs(res.thickness.max() - fs.analytic.cone_height(0.2)) < 0.1)
        True
        >>> bool(abs(res.thickness.min()) < 1e-12)  # the rim is still bare
        True
        """
        return self.h - self.h0

    @property
    def balance_error(self) -> np.ndarray:
        """Relative mass-balance error of ``stored_volume = inflow - outflow`` at each
        time (see :func:`femsand.analysis.diagnostics.balance_error`).

        Examples
        --------
        >>> import femsand as fs
        >>> res = fs.VariationalModel(fs.Domain.disk(1.0, h=0.25), k=1.0,
        ...                           source=fs.PointSource((0, 0), 1.0)).run(0.2, 0.1)
        >>> bool(res.balance_error.max() < 1e-12)
        True
        """
        return diagnostics.balance_error(self.stored_volume, self.inflow, self.outflow)

    def mass_balance_line(self) -> str:
        """One line summarising the final mass balance.

        Examples
        --------
        >>> import femsand as fs
        >>> res = fs.VariationalModel(fs.Domain.disk(1.0, h=0.25), k=1.0,
        ...                           source=fs.PointSource((0, 0), 1.0)).run(0.2, 0.1)
        >>> print(res.mass_balance_line())
        t = 0.2: volume 0.2 = inflow 0.2 - outflow ... (relative error ...)
        """
        transit = self.stored_volume[-1] - self.volume[-1]
        held = f" + in transit {transit:.4g}" if transit else ""
        return (
            f"t = {self.times[-1]:.6g}: volume {self.volume[-1]:.10g}{held} = inflow "
            f"{self.inflow[-1]:.10g} - outflow {self.outflow[-1]:.10g} "
            f"(relative error {self.balance_error[-1]:.2e})"
        )

    def stats_line(self) -> str:
        """Accepted / rejected steps, iterations, linear solves, wall time.

        Examples
        --------
        >>> import femsand as fs
        >>> res = fs.VariationalModel(fs.Domain.disk(1.0, h=0.25), k=1.0,
        ...                           source=fs.PointSource((0, 0), 1.0)).run(0.2, 0.1)
        >>> print(res.stats_line())
        2 accepted + 0 rejected steps, ... iterations, ... linear solves (... factorisations), ... s
        """
        return (
            f"{self.accepted} accepted + {self.rejected} rejected steps, "
            f"{self.total_iterations} iterations, {self.total_linear_solves} linear "
            f"solves ({self.total_factorizations} factorisations), {self.seconds:.1f} s"
        )
