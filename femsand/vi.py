r"""The variational model of pile growth (Prigozhin): an evolutionary variational inequality.

Find :math:`h(t) \in K = \{\varphi : |\nabla\varphi| \le k,\ \varphi = h_0 \text{ on } \Gamma_1\}`
with :math:`(\partial_t h - w, \varphi - h) \ge 0` for all :math:`\varphi \in K`,
:math:`h(0) = h_0`.  Implicit Euler in time and P1 in space make every step the
:math:`L^2` projection

.. math::

    h^{n+1} = \arg\min_{\varphi \in K_h} \tfrac12 \|\varphi - h^n\|_M^2 - \tau\,(F^{n+1/2}, \varphi),

one second-order cone per triangle (see :mod:`femsand.projection`).  The multiplier of
the slope constraint is the surface flux: :math:`q_T = -\lambda_T / \tau` and
:math:`m_T = |q_T| / k_T`.
"""

from __future__ import annotations

import dataclasses
import time as _time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp

from . import diagnostics
from .domain import Domain
from .errors import InputError
from .fem import P1Space, p1_space
from .output import SeriesWriter
from .projection import ProjectionProblem, ProjectionSolution
from .sources import SourceLike, as_source, nodal_field, triangle_field
from .stepping import Progress, time_grid

#: Solver backends of the projection step.
SOLVERS = ("auto", "ipm", "clarabel", "alg2")


@dataclass
class VariationalResult:
    """What :meth:`VariationalModel.run` returns.

    Attributes
    ----------
    times : ndarray (S+1,)
        Output times, ``times[0] = 0``.
    h : ndarray (N,)
        Final nodal heights.
    h0 : ndarray (N,)
        Support.
    flux : ndarray (T, 2)
        Final surface flux ``q = -m grad h`` per triangle (step average).
    m : ndarray (T,)
        Final ``m = |q| / k`` per triangle.
    volume, inflow, outflow : ndarray (S+1,)
        Volume of ``h - h0``, cumulative inflow and cumulative outflow through the
        open boundary at each time.  ``volume = inflow - outflow`` up to solver accuracy.
    iterations, linear_solves : ndarray (S,)
        Solver iterations and linear solves of every step.
    step_seconds : ndarray (S,)
        Wall time of every step's solve.
    max_slope_ratio : ndarray (S+1,)
        ``max |grad h| / k`` after every step.
    solver : str
        Backend used.
    """

    times: np.ndarray
    h: np.ndarray
    h0: np.ndarray
    flux: np.ndarray
    m: np.ndarray
    volume: np.ndarray
    inflow: np.ndarray
    outflow: np.ndarray
    iterations: np.ndarray
    linear_solves: np.ndarray
    step_seconds: np.ndarray
    max_slope_ratio: np.ndarray
    min_thickness: np.ndarray
    solver: str
    output: str | None = None

    @property
    def thickness(self) -> np.ndarray:
        """``h - h0`` at the final time."""
        return self.h - self.h0

    @property
    def balance_error(self) -> np.ndarray:
        """Relative mass-balance error at each time (see :func:`diagnostics.balance_error`)."""
        return diagnostics.balance_error(self.volume, self.inflow, self.outflow)

    def mass_balance_line(self) -> str:
        """One line summarising the final mass balance."""
        return (f"t = {self.times[-1]:.6g}: volume {self.volume[-1]:.10g} = inflow "
                f"{self.inflow[-1]:.10g} - outflow {self.outflow[-1]:.10g} "
                f"(relative error {self.balance_error[-1]:.2e})")


class VariationalModel:
    """The variational (critical-slope) model of pile growth on a :class:`Domain`.

    Parameters
    ----------
    domain : Domain
        Mesh with open (``h = h0``) and wall boundary parts.
    k : float, array (T,) or callable f(x, y)
        Tangent of the angle of repose, ``> 0`` (per triangle if an array or function).
    support : float, array (N,) or callable f(x, y)
        Support surface ``h0`` (nodal).  It must satisfy ``|grad h0| <= k``.
    source : Source, callable w(x, y, t), float or list, optional
        Source intensity ``w >= 0`` (see :func:`femsand.sources.as_source`).
    solver : {"auto", "ipm", "clarabel", "alg2"}
        Backend of the projection step.  ``"auto"`` takes the fastest available
        (the structure-exploiting interior-point method ``"ipm"``).
    tol : float, optional
        Solver tolerance (default 1e-10 for the interior-point solvers, whose error
        in ``h`` behaves like the square root of the gap, and 1e-8 for ALG2).
    solver_options : dict, optional
        Extra keyword arguments of the backend (e.g. ``r``, ``alpha``, ``max_iter``).
    mass : {"lumped", "consistent"}
        Mass matrix of the projection.  The lumped (diagonal) mass keeps
        ``h >= h0`` under non-negative sources; the consistent mass undershoots at
        the pile foot (``tau M^-1 F`` oscillates) by a few percent of the cone height
        on coarse meshes.  Volumes are the same with either (equal row sums).

    Raises
    ------
    InputError
        For a non-positive or non-finite ``k``, a NaN support, a support steeper
        than ``k``, an unknown solver or an invalid source.
    """

    def __init__(self, domain: Domain, k=1.0, support=0.0, source: SourceLike = None, *,
                 solver: str = "auto", tol: float | None = None,
                 solver_options: dict | None = None, mass: str = "lumped"):
        if not isinstance(domain, Domain):
            raise InputError(f"domain must be a femsand.Domain, got {type(domain).__name__}")
        if solver not in SOLVERS:
            raise InputError(f"unknown solver {solver!r}; choose one of {SOLVERS}")
        if tol is not None and not (np.isfinite(tol) and 0 < tol < 1):
            raise InputError(f"tol must be in (0, 1), got {tol!r}")
        if mass not in ("lumped", "consistent"):
            raise InputError(f"mass must be 'lumped' or 'consistent', got {mass!r}")
        self.domain = domain
        self.mass = mass
        self.space: P1Space = p1_space(domain.mesh)
        self.k = triangle_field(k, self.space, "k (tangent of the angle of repose)")
        self.h0 = nodal_field(support, self.space, "support")
        self.source = as_source(source)
        self.solver = "ipm" if solver == "auto" else solver
        self.tol = tol if tol is not None else (1e-8 if self.solver == "alg2" else 1e-10)
        self.solver_options = dict(solver_options or {})
        ratio = diagnostics.slope(self.space, self.h0) / self.k
        if ratio.max() > 1.0 + 1e-9:
            i = int(np.argmax(ratio))
            c = domain.mesh.p[:, domain.mesh.t[:, i]].mean(axis=1)
            raise InputError(
                f"the support is steeper than k on {int((ratio > 1 + 1e-9).sum())} triangle(s) "
                f"(max |grad h0| / k = {ratio.max():.6g} near x={c[0]:.4g}, y={c[1]:.4g}); "
                "supports steeper than the angle of repose are not supported")
        self._setup()

    # ------------------------------------------------------------------ discretisation
    def _setup(self) -> None:
        S = self.space
        n = S.M.shape[0]
        self.M = S.M if self.mass == "consistent" else sp.diags(S.node_volumes()).tocsr()
        self.fixed = self.domain.open_nodes
        free = np.ones(n, dtype=bool)
        free[self.fixed] = False
        self.free = np.nonzero(free)[0]
        f, d = self.free, self.fixed
        Mf = self.M[f][:, f].tocsr()
        self._MfD = self.M[f][:, d].tocsr()
        Gx, Gy = S.Gx.tocsc(), S.Gy.tocsc()
        c = np.column_stack((Gx[:, d] @ self.h0[d], Gy[:, d] @ self.h0[d]))
        self.problem = ProjectionProblem(M=Mf, b=np.zeros(f.size), Gx=Gx[:, f].tocsr(),
                                         Gy=Gy[:, f].tocsr(), c=c, area=S.area, k=self.k)
        self._load_cache: np.ndarray | None = None

    def load(self, t: float) -> np.ndarray:
        """Nodal source load ``F_i = int w(., t) phi_i`` (cached for steady sources)."""
        if self.source.steady:
            if self._load_cache is None:
                self._load_cache = self.source.load(self.space, t)
            return self._load_cache
        return self.source.load(self.space, t)

    def _solve(self, problem: ProjectionProblem, warm: dict | None) -> ProjectionSolution:
        opts = dict(self.solver_options)
        if self.solver == "alg2":
            from .alg2 import solve_alg2
            return solve_alg2(problem, tol=self.tol, warm=warm, **opts)
        from . import conic
        fn = conic.solve_ipm if self.solver == "ipm" else conic.solve_clarabel
        return fn(problem, tol=self.tol, warm=warm, **opts)

    def step(self, h: np.ndarray, t: float, dt: float, warm: dict | None = None
             ) -> tuple[np.ndarray, np.ndarray, float, ProjectionSolution]:
        """One implicit step from ``h`` at time ``t`` to ``t + dt``.

        Returns
        -------
        h_new : ndarray (N,)
        lam : ndarray (T, 2)
            Multiplier (``q = -lam / dt``).
        outflow : float
            Volume that left through the open boundary during the step.
        solution : ProjectionSolution
        """
        S, f, d = self.space, self.free, self.fixed
        F = self.load(t + 0.5 * dt)
        M = self.M
        rhs = M @ h + dt * F
        b = rhs[f] - self._MfD @ self.h0[d]
        problem = dataclasses.replace(self.problem, b=b)
        warm = dict(warm or {})
        warm.setdefault("x", h[f])
        sol = self._solve(problem, warm)
        h_new = h.copy()
        h_new[f] = sol.x
        h_new[d] = self.h0[d]
        if d.size == 0:
            # walls only: constants are feasible directions (G 1 = 0); the exact
            # minimiser along them restores volume = inflow to round-off
            h_new += (dt * F.sum() - (M @ (h_new - h)).sum()) / M.sum()
        lam = sol.lam
        # reaction on the Dirichlet rows = minus the volume leaving through Gamma1
        reaction = (M @ (h_new - h) - dt * F + S.Gx.T @ (S.area * lam[:, 0])
                    + S.Gy.T @ (S.area * lam[:, 1]))
        return h_new, lam, float(-reaction[d].sum()), sol

    # ------------------------------------------------------------------ time loop
    def run(self, t_end: float, dt: float, output: str | None = None, *,
            progress: bool = False, callback: Callable | None = None) -> VariationalResult:
        """Integrate from ``t = 0`` to ``t_end`` with steps ``dt``.

        Parameters
        ----------
        t_end, dt : float
            Final time and step (the last step is shortened to end at ``t_end``).
        output : str, optional
            Prefix of the VTK series: ``"out/cone"`` writes ``out/cone.pvd`` and one
            VTU per step (including ``t = 0``) in ``out/cone/``.
        progress : bool
            Show a progress bar.
        callback : callable, optional
            Called as ``callback(t, h, flux, m)`` after every step.
        """
        times = time_grid(t_end, dt)
        S = self.space
        h = self.h0.copy()
        nstep = len(times) - 1
        vol, inflow, outflow = (np.zeros(nstep + 1) for _ in range(3))
        slope_ratio, min_thick = np.zeros(nstep + 1), np.zeros(nstep + 1)
        iters, solves = np.zeros(nstep, dtype=int), np.zeros(nstep, dtype=int)
        secs = np.zeros(nstep)
        slope_ratio[0] = diagnostics.max_slope_ratio(S, h, self.k)
        flux = np.zeros((S.area.size, 2))
        m = np.zeros(S.area.size)
        writer = SeriesWriter(output, self.domain.mesh.p, self.domain.mesh.t) if output else None
        if writer:
            writer.write(0.0, *self.fields(h, flux, m))
        bar = Progress(times[-1], progress, desc="variational")
        warm = None
        try:
            for n in range(nstep):
                t, tau = times[n], times[n + 1] - times[n]
                t0 = _time.perf_counter()
                h, lam, out, sol = self.step(h, t, tau, warm)
                secs[n] = _time.perf_counter() - t0
                warm = sol.state
                flux = -lam / tau
                m = np.hypot(flux[:, 0], flux[:, 1]) / self.k
                iters[n], solves[n] = sol.iterations, sol.linear_solves
                inflow[n + 1] = inflow[n] + tau * self.load(t + 0.5 * tau).sum()
                outflow[n + 1] = outflow[n] + out
                vol[n + 1] = diagnostics.volume(S, h - self.h0)
                slope_ratio[n + 1] = diagnostics.max_slope_ratio(S, h, self.k)
                min_thick[n + 1] = float(np.min(h - self.h0))
                if writer:
                    writer.write(times[n + 1], *self.fields(h, flux, m))
                if callback is not None:
                    callback(times[n + 1], h, flux, m)
                err = diagnostics.balance_error(vol[n + 1], inflow[n + 1], outflow[n + 1])
                bar.update(times[n + 1], dt=f"{tau:.3g}", it=sol.iterations, balance=f"{err:.1e}")
        finally:
            bar.close()
        return VariationalResult(times=times, h=h, h0=self.h0.copy(), flux=flux, m=m,
                                 volume=vol, inflow=inflow, outflow=outflow, iterations=iters,
                                 linear_solves=solves, step_seconds=secs,
                                 max_slope_ratio=slope_ratio, min_thickness=min_thick,
                                 solver=self.solver,
                                 output=str(writer.pvd) if writer else None)

    def fields(self, h: np.ndarray, flux: np.ndarray, m: np.ndarray) -> tuple[dict, dict]:
        """Point and cell data written to VTK for the state ``h``."""
        point = {"h": h, "thickness": h - self.h0, "support": self.h0,
                 "boundary": self.domain.boundary_tags()}
        cell = {"slope": diagnostics.slope(self.space, h), "flux": flux, "m": m,
                "k": self.k}
        return point, cell
