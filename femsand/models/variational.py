r"""The variational model of pile growth (Prigozhin): an evolutionary variational inequality.

Find :math:`h(t) \in K = \{\varphi : |\nabla\varphi| \le k,\ \varphi = h_0 \text{ on } \Gamma_1\}`
with :math:`(\partial_t h - w, \varphi - h) \ge 0` for all :math:`\varphi \in K`,
:math:`h(0) = h_0`.  Implicit Euler in time and P1 in space make every step the
:math:`L^2` projection

.. math::

    h^{n+1} = \arg\min_{\varphi \in K_h} \tfrac12 \|\varphi - h^n\|_M^2 - \tau\,(F^{n+1/2}, \varphi),

one second-order cone per triangle (see :mod:`femsand.solvers.projection`).  The multiplier of
the slope constraint is the surface flux: :math:`q_T = -\lambda_T / \tau` and
:math:`m_T = |q_T| / k_T`.
"""

from __future__ import annotations

import warnings

import dataclasses
import time as _time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp

from femsand.analysis import diagnostics
from femsand.solvers.al import solve_al
from femsand.solvers.alg2 import solve_alg2
from femsand.solvers.ipm import cholmod_available, solve_clarabel, solve_ipm
from femsand.mesh.domain import Domain
from femsand.errors import ConvergenceError, InputError
from femsand.mesh.p1 import P1Space, p1_space
from femsand.io.vtk import SeriesWriter, load_checkpoint, save_checkpoint, write_history_csv
from femsand.solvers.projection import ProjectionProblem, ProjectionSolution
from femsand.inputs.sources import SourceLike, as_source, nodal_field, triangle_field
from femsand.run.schedule import KEEP, Event, Progress, time_grid, with_event_times

#: Solver backends of the projection step, their functions and default tolerances.
SOLVERS = ("auto", "ipm", "al", "clarabel", "alg2")
BACKENDS = {"ipm": solve_ipm, "clarabel": solve_clarabel, "al": solve_al, "alg2": solve_alg2}
DEFAULT_TOL = {"ipm": 1e-10, "clarabel": 1e-10, "al": 1e-8, "alg2": 1e-8}

#: Without CHOLMOD the interior point factorises with SuperLU, which the benchmark
#: measured slower than Clarabel from about 30k nodes (65k triangles) up.
SUPERLU_IPM_LIMIT = 30_000


def auto_solver(nnodes: int) -> str:
    """The backend ``solver="auto"`` picks: the structure-exploiting interior point
    ``"ipm"`` (fastest in benchmarks/bench_conic.py: 1.3-4.1x Clarabel from 4k to 262k
    triangles with CHOLMOD, 2-5x the augmented Lagrangian ``"al"``), or Clarabel on large
    meshes when no CHOLMOD binding imports.  That fallback is slower than the interior
    point with CHOLMOD, so it warns (once per process) and names the fix."""
    if cholmod_available() or nnodes <= SUPERLU_IPM_LIMIT:
        return "ipm"
    global _WARNED_NO_CHOLMOD
    if not _WARNED_NO_CHOLMOD:
        _WARNED_NO_CHOLMOD = True
        warnings.warn(
            f"no CHOLMOD binding imports, so solver='auto' takes Clarabel for this "
            f"{nnodes}-node mesh (the interior point with SuperLU is slower still above "
            f"{SUPERLU_IPM_LIMIT} nodes); 'pip install cvxopt' gives the interior point "
            f"CHOLMOD, 3-6x faster than Clarabel on such meshes", RuntimeWarning,
            stacklevel=3)
    return "clarabel"


_WARNED_NO_CHOLMOD = False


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
    domain : Domain
        The domain the run was made on.
    outflow_by_part : dict of str -> ndarray (S+1,)
        Cumulative outflow through each named open boundary part (gmsh group or
        ``left`` / ``right`` / ... of built-in shapes; ``"open"`` for unnamed facets).
    output : str or None
        Path of the PVD collection written, if any.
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
    domain: Domain | None = None
    outflow_by_part: dict = field(default_factory=dict)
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
        Source intensity ``w >= 0`` (see :func:`femsand.inputs.sources.as_source`).
    solver : {"auto", "ipm", "al", "clarabel", "alg2"}
        Backend of the projection step.  ``"auto"`` takes the fastest available
        (see :func:`auto_solver`): the structure-exploiting interior-point method
        ``"ipm"``.  Clarabel is the independent reference (slower, and its answer at
        the default tolerance is only good to about 1e-5).  ``"al"`` (augmented
        Lagrangian with semismooth Newton steps, warm-started) and ALG2 (the classical
        splitting, no factorisation beyond one fixed matrix) are for comparison and
        research: both were measured several times slower than ``"ipm"`` and less
        accurate per unit of work (README, "Solvers").
    tol : float, optional
        Solver tolerance (default 1e-10 for the interior-point solvers, whose error
        in ``h`` behaves like the square root of the gap, and 1e-8 for ``"al"`` and
        ALG2).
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
        self.mass = mass
        self.space: P1Space = p1_space(domain.mesh)
        S = self.space
        self.M = S.M if mass == "consistent" else sp.diags(S.node_volumes()).tocsr()
        self.h0 = nodal_field(support, S, "support")
        self.solver = auto_solver(domain.nnodes) if solver == "auto" else solver
        self.tol = tol if tol is not None else DEFAULT_TOL[self.solver]
        self.solver_options = dict(solver_options or {})
        k = triangle_field(k, S, "k (tangent of the angle of repose)")
        self._initial = (domain, k, as_source(source))
        self._configure(*self._initial)

    # ------------------------------------------------------------------ discretisation
    def _check_support(self, k: np.ndarray, when: str = "") -> None:
        ratio = diagnostics.slope(self.space, self.h0) / k
        if ratio.max() > 1.0 + 1e-9:
            i = int(np.argmax(ratio))
            mesh = self.space.mesh
            c = mesh.p[:, mesh.t[:, i]].mean(axis=1)
            raise InputError(
                f"the support is steeper than k{when} on {int((ratio > 1 + 1e-9).sum())} "
                f"triangle(s) (max |grad h0| / k = {ratio.max():.6g} near x={c[0]:.4g}, "
                f"y={c[1]:.4g}); supports steeper than the angle of repose are not supported")

    def _configure(self, domain: Domain, k: np.ndarray, source) -> None:
        """Set the admissible set (open part, k) and the source; assemble the step data."""
        self._check_support(k)
        self.domain, self.k, self.source = domain, k, source
        S, n = self.space, self.space.nnodes
        self.fixed = domain.open_nodes
        free = np.ones(n, dtype=bool)
        free[self.fixed] = False
        self.free = np.nonzero(free)[0]
        f, d = self.free, self.fixed
        self._MfD = self.M[f][:, d].tocsr()
        Gx, Gy = S.Gx.tocsc(), S.Gy.tocsc()
        c = np.column_stack((Gx[:, d] @ self.h0[d], Gy[:, d] @ self.h0[d]))
        self.problem = ProjectionProblem(M=self.M[f][:, f].tocsr(), b=np.zeros(f.size),
                                         Gx=Gx[:, f].tocsr(), Gy=Gy[:, f].tocsr(), c=c,
                                         area=S.area, k=k)
        self._part_weights = _open_part_weights(domain)
        self._boundary_tags = domain.boundary_tags()
        self._load_cache: np.ndarray | None = None
        self._step_load: tuple | None = None

    def _event_configs(self, events: list[Event]) -> list[tuple[Event, tuple]]:
        """Validate every event before any computation: the configuration after each."""
        cfg, out = self._initial, []
        for ev in sorted(events, key=lambda e: e.time):
            if not isinstance(ev, Event):
                raise InputError(f"events must be femsand.Event objects, got {ev!r}")
            domain, k, source = cfg
            if ev.open is not KEEP or ev.wall is not KEEP:
                domain = Domain(domain.mesh, open=None if ev.open is KEEP else ev.open,
                                wall=None if ev.wall is KEEP else ev.wall)
            if ev.k is not KEEP:
                k = triangle_field(ev.k, self.space, f"k of the event at t={ev.time:g}")
            if ev.source is not KEEP:
                source = as_source(ev.source)
            self._check_support(k, f" after the event at t={ev.time:g}")
            cfg = (domain, k, source)
            out.append((ev, cfg))
        return out

    def load(self, t0: float, t1: float | None = None) -> np.ndarray:
        """Nodal source load ``F_i = int w phi_i``: at ``t0``, or its mean over
        ``[t0, t1]`` (computed once for steady sources, and once per step otherwise)."""
        if self.source.steady:
            if self._load_cache is None:
                self._load_cache = self.source.load(self.space, t0)
            return self._load_cache
        if t1 is None:
            return self.source.load(self.space, t0)
        if self._step_load is None or self._step_load[0] != (t0, t1):
            self._step_load = ((t0, t1), self.source.step_load(self.space, t0, t1))
        return self._step_load[1]

    def _solve(self, problem: ProjectionProblem, warm: dict | None) -> ProjectionSolution:
        return BACKENDS[self.solver](problem, tol=self.tol, warm=warm, **self.solver_options)

    def step(self, h: np.ndarray, t: float, dt: float, warm: dict | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, ProjectionSolution]:
        """One implicit step from ``h`` at time ``t`` to ``t + dt``.

        Returns
        -------
        h_new : ndarray (N,)
        lam : ndarray (T, 2)
            Multiplier (``q = -lam / dt``).
        outflow : ndarray (N,)
            Volume that left through each open-boundary node during the step (the
            reaction of the Dirichlet rows; zero elsewhere).
        solution : ProjectionSolution
        """
        S, f, d = self.space, self.free, self.fixed
        F = self.load(t, t + dt)
        M = self.M
        b = (M @ h + dt * F)[f] - self._MfD @ self.h0[d]
        problem = dataclasses.replace(self.problem, b=b)
        warm = dict(warm or {})
        if warm.get("x") is None or np.shape(warm["x"]) != (f.size,):
            warm["x"] = h[f]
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
        out = np.zeros_like(h)
        out[d] = -reaction[d]
        return h_new, lam, out, sol

    # ------------------------------------------------------------------ time loop
    def run(self, t_end: float, dt: float, output: str | None = None, *,
            progress: bool = False, callback: Callable | None = None,
            events: list[Event] | None = None, checkpoint: str | None = None,
            checkpoint_every: int = 10, resume: str | None = None) -> VariationalResult:
        """Integrate from ``t = 0`` to ``t_end`` with steps ``dt``.

        Parameters
        ----------
        t_end, dt : float
            Final time and step (the last step is shortened to end at ``t_end``;
            event times are added to the steps).
        output : str, optional
            Prefix of the VTK series: ``"out/cone"`` writes ``out/cone.pvd``, one VTU
            per step (including ``t = 0``) in ``out/cone/`` and ``out/cone.csv``
            (time, volume, inflow, outflow and outflow per open boundary part).
        progress : bool
            Show a progress bar (time, step, iterations, mass-balance error).
        callback : callable, optional
            Called as ``callback(t, h, flux, m)`` after every step.
        events : list of Event, optional
            Changes of ``k``, of the open / wall parts or of the source during the
            run (avalanches: the next step projects onto the new admissible set).
        checkpoint : str, optional
            File (``.npz``) that receives the full state every ``checkpoint_every``
            steps, at the end, on interruption (Ctrl-C) and before a solver error is
            raised.  Written atomically.
        resume : str, optional
            Checkpoint to continue from (same model, ``t_end``, ``dt`` and events).
            The output series is continued in place.

        Raises
        ------
        InputError
            For bad times, events or checkpoint files (before any computation).
        ConvergenceError
            When a step's solver misses its tolerance; the message names the step,
            the time and the residual reached.
        """
        times = time_grid(t_end, dt)
        events = list(events or [])
        configs = self._event_configs(events)
        times = with_event_times(times, events)
        if int(checkpoint_every) != checkpoint_every or checkpoint_every < 1:
            raise InputError(f"checkpoint_every must be a positive integer, got {checkpoint_every!r}")
        nstep = len(times) - 1
        S = self.space
        ntri = S.area.size
        parts = list(self._part_names(configs))
        st = _RunState.fresh(self.h0, times, ntri, parts)
        st.slope[0] = diagnostics.max_slope_ratio(S, self.h0, self._initial[1])
        entries = None
        if resume is not None:
            st, entries = _RunState.load(resume, times, self.h0.size, ntri, parts)
        writer = None
        if output:
            writer = SeriesWriter(output, S.mesh.p, S.mesh.t, entries=entries)
            if len(writer.entries) < st.n + 1:   # fresh run, or cut between step and write
                writer.write(times[st.n], *self.fields(st.h, st.flux, st.m))
        self._configure(*self._initial)
        pending = list(configs)
        bar = Progress(times[-1], progress, desc="variational")
        bar.update(times[st.n])
        warm, n = st.warm, st.n
        try:
            for n in range(st.n, nstep):
                t, tau = times[n], times[n + 1] - times[n]
                while pending and pending[0][0].time <= t + 1e-9 * tau:
                    self._configure(*pending.pop(0)[1])
                    warm = None       # a new admissible set: no warm start
                t0 = _time.perf_counter()
                try:
                    h, lam, out, sol = self.step(st.h, t, tau, warm)
                except ConvergenceError as exc:
                    if checkpoint:
                        st.save(checkpoint, times, warm, writer)
                    raise ConvergenceError(
                        f"step {n + 1} (t = {t:.6g} -> {t + tau:.6g}, dt = {tau:.3g}): {exc}",
                        residual=exc.residual, iterations=exc.iterations) from exc
                st.secs[n] = _time.perf_counter() - t0
                warm = dict(sol.state)
                st.advance(self, h, lam, out, sol, times, n)
                if writer:
                    writer.write(times[n + 1], *self.fields(st.h, st.flux, st.m))
                    write_history_csv(writer.pvd.with_suffix(".csv"), st.history(parts, n + 1))
                if checkpoint and ((n + 1) % checkpoint_every == 0 or n + 1 == nstep):
                    st.save(checkpoint, times, warm, writer)
                if callback is not None:
                    callback(times[n + 1], st.h, st.flux, st.m)
                bar.update(times[n + 1], dt=f"{tau:.3g}", it=sol.iterations,
                           balance=f"{st.balance(n + 1):.1e}")
        except KeyboardInterrupt:
            if checkpoint:
                st.save(checkpoint, times, warm, writer)
            raise
        finally:
            bar.close()
            self._configure(*self._initial)
        return st.result(self, times, parts, writer)

    def _part_names(self, configs) -> dict:
        names: dict = {}
        for dom in [self._initial[0]] + [c[1][0] for c in configs]:
            names.update(dict.fromkeys(_open_part_weights(dom)))
        return names

    def fields(self, h: np.ndarray, flux: np.ndarray, m: np.ndarray) -> tuple[dict, dict]:
        """Point and cell data written to VTK for the state ``h``."""
        point = {"h": h, "thickness": h - self.h0, "support": self.h0,
                 "boundary": self._boundary_tags}
        cell = {"slope": diagnostics.slope(self.space, h), "flux": flux, "m": m,
                "k": self.k}
        return point, cell


def _open_part_weights(domain: Domain) -> dict[str, np.ndarray]:
    """Per-node weights that split the open boundary into its named parts.

    Every named boundary group with facets in the open part is one part; open facets
    in no named group form the part ``"open"``.  A node shared by several parts is
    split equally between them, so the parts add up to the whole outflow.
    """
    mesh = domain.mesh
    n = mesh.p.shape[1]
    open_f = domain.open_facets
    parts: dict[str, np.ndarray] = {}
    covered = np.zeros(0, dtype=np.int64)
    for name, facets in sorted(domain.groups.items()):
        f = np.intersect1d(facets, open_f)
        if f.size:
            parts[name] = np.unique(mesh.facets[:, f])
            covered = np.union1d(covered, f)
    rest = np.setdiff1d(open_f, covered)
    if rest.size or not parts:
        parts["open"] = np.unique(mesh.facets[:, rest])
    count = np.zeros(n)
    for nodes in parts.values():
        count[nodes] += 1
    weights = {}
    for name, nodes in parts.items():
        w = np.zeros(n)
        w[nodes] = 1.0 / count[nodes]
        weights[name] = w
    return weights


@dataclass
class _RunState:
    """Everything a run accumulates; saved to and restored from checkpoints."""

    n: int
    h: np.ndarray
    flux: np.ndarray
    m: np.ndarray
    vol: np.ndarray
    inflow: np.ndarray
    outflow: np.ndarray
    parts: np.ndarray          # (P, S+1) cumulative outflow per open part
    slope: np.ndarray
    thick: np.ndarray
    iters: np.ndarray
    solves: np.ndarray
    secs: np.ndarray
    times: np.ndarray
    names: list
    warm: dict | None = None

    @classmethod
    def fresh(cls, h0, times, ntri, parts) -> "_RunState":
        nstep = len(times) - 1
        z = lambda: np.zeros(nstep + 1)
        return cls(n=0, times=times, names=list(parts), h=h0.copy(), flux=np.zeros((ntri, 2)), m=np.zeros(ntri), vol=z(),
                   inflow=z(), outflow=z(), parts=np.zeros((len(parts), nstep + 1)),
                   slope=z(), thick=z(), iters=np.zeros(nstep, dtype=int),
                   solves=np.zeros(nstep, dtype=int), secs=np.zeros(nstep))

    _ARRAYS = ("h", "flux", "m", "vol", "inflow", "outflow", "parts", "slope", "thick",
               "iters", "solves", "secs")

    def advance(self, model: "VariationalModel", h, lam, out, sol, times, n) -> None:
        """Record step ``n -> n + 1``; the state moves to ``n + 1`` only at the end, so
        an interruption inside leaves the last complete state for the checkpoint."""
        S, tau = model.space, times[n + 1] - times[n]
        flux = -lam / tau
        self.iters[n], self.solves[n] = sol.iterations, sol.linear_solves
        self.inflow[n + 1] = self.inflow[n] + tau * model.load(times[n], times[n + 1]).sum()
        self.outflow[n + 1] = self.outflow[n] + out.sum()
        self.parts[:, n + 1] = self.parts[:, n]
        for name, w in model._part_weights.items():
            self.parts[self.names.index(name), n + 1] += w @ out
        self.vol[n + 1] = diagnostics.volume(S, h - model.h0)
        self.slope[n + 1] = diagnostics.max_slope_ratio(S, h, model.k)
        self.thick[n + 1] = float(np.min(h - model.h0))
        self.h, self.flux, self.m = h, flux, np.hypot(flux[:, 0], flux[:, 1]) / model.k
        self.n = n + 1

    def balance(self, n: int) -> float:
        return float(diagnostics.balance_error(self.vol[n], self.inflow[n], self.outflow[n]))

    def history(self, parts, last: int) -> dict:
        """Columns of the history CSV for time levels ``0 .. last``."""
        upto = last + 1
        cols = {"time": self.times[:upto], "volume": self.vol[:upto],
                "inflow": self.inflow[:upto], "outflow": self.outflow[:upto]}
        for i, name in enumerate(parts):
            cols[f"outflow:{name}"] = self.parts[i, :upto]
        cols["balance_error"] = diagnostics.balance_error(self.vol[:upto], self.inflow[:upto],
                                                          self.outflow[:upto])
        return cols

    def save(self, path, times, warm, writer) -> None:
        data = {k: getattr(self, k) for k in self._ARRAYS}
        data.update(n=self.n, times=times, part_names=np.array(self.names, dtype=str))
        for k, v in (warm or {}).items():
            if isinstance(v, np.ndarray):
                data[f"warm:{k}"] = v
        if writer is not None:           # the frames of time levels 0 .. n only
            entries = writer.entries[:self.n + 1]
            data["pvd_times"] = np.array([e[0] for e in entries])
            data["pvd_files"] = np.array([e[1] for e in entries], dtype=str)
        save_checkpoint(path, data)

    @classmethod
    def load(cls, path, times, nnode, ntri, parts):
        d = load_checkpoint(path)
        if "times" not in d or d["times"].shape != times.shape or \
                not np.allclose(d["times"], times, rtol=0, atol=1e-12 * times[-1]):
            raise InputError(f"checkpoint {path} was written for other times (t_end, dt or "
                             "events differ); resume with the same run parameters")
        if d["h"].shape != (nnode,) or d["flux"].shape != (ntri, 2):
            raise InputError(f"checkpoint {path} was written for another mesh "
                             f"({d['h'].size} nodes, {d['flux'].shape[0]} triangles)")
        if list(d["part_names"]) != list(parts):
            raise InputError(f"checkpoint {path} has other boundary parts {list(d['part_names'])}")
        st = cls(n=int(d["n"]), times=times, names=list(parts),
                 **{k: d[k] for k in cls._ARRAYS})
        st.warm = {k[5:]: v for k, v in d.items() if k.startswith("warm:")} or None
        entries = None
        if "pvd_files" in d:
            entries = list(zip(d["pvd_times"].tolist(), d["pvd_files"].tolist()))
        return st, entries

    def result(self, model, times, parts, writer) -> VariationalResult:
        return VariationalResult(
            times=times, h=self.h, h0=model.h0.copy(), flux=self.flux, m=self.m,
            volume=self.vol, inflow=self.inflow, outflow=self.outflow, iterations=self.iters,
            linear_solves=self.solves, step_seconds=self.secs, max_slope_ratio=self.slope,
            min_thickness=self.thick, solver=model.solver, domain=model.domain,
            outflow_by_part={name: self.parts[i] for i, name in enumerate(parts)},
            output=str(writer.pvd) if writer else None)
