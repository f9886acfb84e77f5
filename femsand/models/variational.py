r"""The variational model of pile growth (Prigozhin): an evolutionary variational inequality.

Find :math:`h(t) \in K = \{\varphi : |\nabla\varphi| \le k,\ \varphi = h_0 \text{ on } \Gamma_1\}`
with :math:`(\partial_t h - w, \varphi - h) \ge 0` for all :math:`\varphi \in K`,
:math:`h(0) = h_0`.  Implicit Euler in time and P1 in space make every step the
:math:`L^2` projection

.. math::

    h^{n+1} = \arg\min_{\varphi \in K_h}
              \tfrac12 \|\varphi - h^n\|_M^2 - \tau\,(F^{n+1/2}, \varphi),

one second-order cone per triangle (see :mod:`femsand.solvers.projection`).  The multiplier of
the slope constraint is the surface flux: :math:`q_T = -\lambda_T / \tau` and
:math:`m_T = |q_T| / k_T`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from femsand.analysis import diagnostics
from femsand.errors import ConvergenceError, InputError
from femsand.inputs.fields import nodal_field, repose_field
from femsand.inputs.sources import SourceLike, as_source
from femsand.mesh.domain import Domain
from femsand.mesh.p1 import P1Space, p1_space
from femsand.models import steep
from femsand.models.node_set import node_set_problem
from femsand.models.projection_step import ProjectionStep, Unsettled
from femsand.run.engine import EngineModel, StepOutcome
from femsand.run.events import Configuration
from femsand.run.results import RunResult
from femsand.solvers.al import solve_al
from femsand.solvers.alg2 import solve_alg2
from femsand.solvers.clarabel import solve_clarabel
from femsand.solvers.frame import Frame
from femsand.solvers.ipm import solve_ipm
from femsand.solvers.nested import NestedSolver, nested_map
from femsand.solvers.newton import cholmod_available
from femsand.solvers.projection import ProjectionProblem, ProjectionSolution

__all__ = ["VariationalModel", "VariationalResult", "SOLVERS", "auto_solver"]

#: Solver backends of the projection step, their functions and default tolerances.
SOLVERS = ("auto", "ipm", "al", "clarabel", "alg2")
BACKENDS = {"ipm": solve_ipm, "clarabel": solve_clarabel, "al": solve_al, "alg2": solve_alg2}
DEFAULT_TOL = {"ipm": 1e-10, "clarabel": 1e-10, "al": 1e-8, "alg2": 1e-11}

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
            f"CHOLMOD, 3-6x faster than Clarabel on such meshes",
            RuntimeWarning,
            stacklevel=3,
        )
    return "clarabel"


_WARNED_NO_CHOLMOD = False


@dataclass(kw_only=True)
class VariationalResult(RunResult):
    """What :meth:`VariationalModel.run` returns: the common record of
    :class:`~femsand.run.results.RunResult` (``times``, ``h``, ``h0``, ``volume``,
    ``inflow``, ``outflow``, ``outflow_by_part``, ``iterations``, ``step_seconds``,
    ``balance_error``, ``thickness``, ...) and

    Attributes
    ----------
    flux : ndarray (T, 2)
        Final surface flux ``q = -m grad h`` per triangle (step average).
    m : ndarray (T,)
        Final ``m = |q| / k`` per triangle.
    min_thickness : ndarray (S+1,)
        ``min (h - h0)`` at each time (``>= 0`` up to solver accuracy).
    step_balance : ndarray (S,)
        Each step's measured volume balance: the change of the volume above the support
        (the P1 integral of ``h - h0``) minus the inflow plus the outflow (the solver's
        residual; a step whose balance misses 1e-9 of its volume raises).
    region_fraction : ndarray (S,)
        Share of the free nodes each step solved for (1 on the whole mesh).
    region_retries : ndarray of int (S,)
        How often each step's active region had to grow before its certificate held.
    passes : ndarray of int (S,)
        Passes of each step (:mod:`femsand.models.projection_step`): 1 unless its bare
        set moved or sand ran over bare nodes whose flux the first pass did not know.
    min_outflow : ndarray (S,)
        The smallest outflow of an open-boundary node in each step (negative only by
        the solver's noise in the multiplier).
    bare : ndarray of bool (N,)
        Nodes held bare at the final time (supports steeper than ``k``; all False
        otherwise).
    solver : str
        Backend of the projection step.

    Examples
    --------
    A point source on a closed box (walls only): nothing leaves, the volume is what
    was poured, and the flux vanishes where the surface is below the critical slope.

    >>> import numpy as np
    >>> import femsand as fs
    >>> box = fs.Domain.rectangle((0, 0), (1, 1), h=0.2, open=[], wall="all")
    >>> res = fs.VariationalModel(box, source=fs.PointSource((0.5, 0.5), 1.0)).run(0.2, 0.1)
    >>> round(float(res.volume[-1]), 12), float(np.abs(res.outflow).max())
    (0.2, 0.0)
    >>> bool(res.min_thickness.min() >= -1e-9), res.flux.shape == (box.ntriangles, 2)
    (True, True)
    """

    flux: np.ndarray
    m: np.ndarray
    min_thickness: np.ndarray
    solver: str
    step_balance: np.ndarray = field(default_factory=lambda: np.zeros(0))
    region_fraction: np.ndarray = field(default_factory=lambda: np.zeros(0))
    region_retries: np.ndarray = field(default_factory=lambda: np.zeros(0))
    passes: np.ndarray = field(default_factory=lambda: np.zeros(0))
    min_outflow: np.ndarray = field(default_factory=lambda: np.zeros(0))
    bare: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))


class VariationalModel(EngineModel):
    """The variational (critical-slope) model of pile growth on a :class:`Domain`.

    Parameters
    ----------
    domain : Domain
        Mesh with open (``h = h0``) and wall boundary parts.
    k : float, array (T,) or callable f(x, y)
        Tangent of the angle of repose, ``> 0`` (per triangle if an array or function).
    support : float, array (N,) or callable f(x, y)
        Support surface ``h0`` (nodal), finite.  Where it is steeper than ``k`` the
        general model applies (:mod:`femsand.models.steep`): ``h >= h0``, the slope
        bounded by ``k`` where sand lies, grains running down bare steep faces; the
        passes of each step are then solved on the active region too (``region``),
        with every node that may be bare in it.  Supports with ``|grad h0| <= k``
        give the convex variational inequality, unchanged.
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
        in ``h`` behaves like the square root of the gap, 1e-8 for ``"al"`` and 1e-11
        for ALG2, whose multiplier carries noise of about 100 times its tolerance into
        the reactions on the open boundary).
    solver_options : dict, optional
        Extra keyword arguments of the backend (e.g. ``r``, ``alpha``, ``max_iter``).
    mass : {"lumped", "consistent"}
        Mass matrix of the projection.  The lumped (diagonal) mass keeps
        ``h >= h0`` under non-negative sources; the consistent mass undershoots at
        the pile foot (``tau M^-1 F`` oscillates) by a few percent of the cone height
        on coarse meshes.  Volumes are the same with either (equal row sums).  A
        support steeper than ``k`` needs the lumped mass (``InputError`` otherwise).
    region : {"auto", "whole"}
        ``"auto"`` solves each step on the part of the mesh its sand can reach (the
        nodes its sources load and the triangles that carried flux in the previous
        step, with a halo sized from the step's volume and ``k``), keeps the rest at
        its old height and certifies the answer on the whole mesh (no reaction on
        the cut, every triangle admissible), growing the region where the certificate
        fails (:mod:`femsand.models.region`); it takes the whole mesh when the region
        would cover more than half of it and for the first step after an event.  The
        interior point starts a region other than the last step's (and the first
        whole-mesh step after a region) from the old surface and the last step's
        multiplier pushed into the cones
        (:func:`femsand.solvers.ipm.shifted_start`): on the 1M-triangle young pile
        of ``benchmarks/bench_region.py`` its second step took 14 instead of 19
        iterations from the cold start.  ``"whole"`` solves every step on the whole
        mesh.
    start : {"warm", "nested"}
        How the interior point (``solver="ipm"``) starts the steps solved on the whole
        mesh.  ``"warm"``: from the previous step (its stored iterates or its shifted
        solution, :func:`~femsand.solvers.ipm.solve_ipm`'s ``warm_start="iterate"``).
        ``"nested"``, for a domain made by :meth:`Domain.refined` (the chain of
        :attr:`Domain.parent`): from the step's Galerkin coarse problems on the coarser
        meshes of the chain, the coarsest from its cold start, each finer one from the
        coarser iterate at relative gap and residuals 1e-2
        (:class:`femsand.solvers.nested.NestedSolver` with ``fine="auto"``, the chain
        built once per configuration), unless the step's own warm start is the shifted
        previous solution or a stored iterate of level 3e-4 or below, or the carried
        start's relative dual residual exceeds 0.5: then the warm start.  Measured on
        20-step runs from a 1k-triangle mesh refined 1-4 times
        (benchmarks/bench_ipm_nested.py), mean (max) iterations per step at 4k / 16k /
        65k / 262k triangles: walled bin ``"warm"`` 15.2 (21) / 21.8 (29) / 30.0 (46) /
        52.2 (72), ``"nested"`` 15.8 (21) / 17.7 (25) / 19.2 (25) / 25.1 (37) (with
        ``solver_options={"centrality": 2}``: 13.1 (18) / 18.2 (25) / 26.6 (43) /
        45.7 (68) against 13.4 (17) / 15.1 (21) / 16.4 (24) / 22.6 (33)); the coarse levels
        add about a tenth of the fine work.  Open disc: the same as ``"warm"`` (its
        point load makes the carried start poor).  Steps on an active region
        (``region="auto"``) and supports steeper than ``k`` keep the warm start; a
        nested start that does not converge is retried from it.

    Raises
    ------
    InputError
        For a non-positive or non-finite ``k``, a NaN or infinite support, an
        unknown solver or an invalid source.

    Examples
    --------
    ``run`` (from :class:`~femsand.run.engine.EngineModel`) takes fixed steps ``dt``:

    >>> import femsand as fs
    >>> dom = fs.Domain.disk(1.0, h=0.2)
    >>> model = fs.VariationalModel(dom, k=1.0, source=fs.PointSource((0, 0), 1.0))
    >>> res = model.run(t_end=0.2, dt=0.1)
    >>> bool(abs(res.volume[-1] - 0.2) < 1e-6)
    True
    """

    def __init__(
        self,
        domain: Domain,
        k=1.0,
        support=0.0,
        source: SourceLike = None,
        *,
        solver: str = "auto",
        tol: float | None = None,
        solver_options: dict | None = None,
        mass: str = "lumped",
        region: str = "auto",
        start: str = "warm",
    ):
        if not isinstance(domain, Domain):
            raise InputError(f"domain must be a femsand.Domain, got {type(domain).__name__}")
        if solver not in SOLVERS:
            raise InputError(f"unknown solver {solver!r}; choose one of {SOLVERS}")
        if tol is not None and not (np.isfinite(tol) and 0 < tol < 1):
            raise InputError(f"tol must be in (0, 1), got {tol!r}")
        if mass not in ("lumped", "consistent"):
            raise InputError(f"mass must be 'lumped' or 'consistent', got {mass!r}")
        if region not in ("auto", "whole"):
            raise InputError(f"region must be 'auto' or 'whole', got {region!r}")
        if start not in ("warm", "nested"):
            raise InputError(f"start must be 'warm' or 'nested', got {start!r}")
        self.mass, self.region, self.start = mass, region, start
        self.space: P1Space = p1_space(domain.mesh)
        S = self.space
        self._volumes = S.node_volumes()  # lumped mass, also the area a region seed covers
        self.frame = Frame(float(np.sqrt(S.area.sum())))
        self.M = S.M if mass == "consistent" else sp.diags(self._volumes).tocsr()
        self.h0 = nodal_field(support, S, "support")
        self.stepper = ProjectionStep(self)
        self.solver = auto_solver(domain.nnodes) if solver == "auto" else solver
        self.tol = tol if tol is not None else DEFAULT_TOL[self.solver]
        self.solver_options = dict(solver_options or {})
        if start == "nested" and self.solver != "ipm":
            raise InputError(f"start='nested' needs solver 'ipm', not {self.solver!r}")
        if start == "nested" and domain.parent is None:
            raise InputError(
                "start='nested' needs a domain made by Domain.refined() (its parent chain)"
            )
        k = repose_field(k, S, "k (tangent of the angle of repose)")
        self.initial_configuration = Configuration(domain, k, as_source(source))
        self.configure(self.initial_configuration)

    # ------------------------------------------------------------------ configuration
    name = "variational"
    adaptive = False
    history_columns: tuple[str, ...] = ()

    def check_configuration(self, cfg: Configuration, when: str = "") -> None:
        """Every configuration is admissible: a support steeper than its ``k`` takes
        the general model."""

    def configure(self, cfg: Configuration) -> None:
        """Set the admissible set (open part, k) and the source; assemble the step data.
        A new admissible set forgets the warm start."""
        self.check_configuration(cfg)
        self.configuration = cfg
        self.domain, self.k, self.source = cfg.domain, cfg.k, cfg.source
        S, n = self.space, self.space.nnodes
        self.fixed = cfg.domain.open_nodes
        self._open_mask = np.zeros(n, dtype=bool)
        self._open_mask[self.fixed] = True
        free = np.ones(n, dtype=bool)
        free[self.fixed] = False
        self.free = np.nonzero(free)[0]
        self._boundary_tags = cfg.domain.boundary_tags()
        self._problem: ProjectionProblem | None = None
        self._load_cache: np.ndarray | None = None
        self._step_load: tuple | None = None
        self._warm: dict | None = None
        self._unsettled = 0  # steps in a row handed back unsettled
        self.faces = steep.SteepSupport(S, self.h0, cfg.k, self._open_mask)
        if self.faces.steep.any() and self.mass != "lumped":
            # measured: on the steep hill every step ran into the pass limit
            raise InputError(
                "a support steeper than k (the general model) needs mass='lumped': with "
                "the consistent mass the surface dips below the support next to the pile "
                "and the bare set of the steep faces does not settle"
            )
        self.stepper.configure(cfg.k, self._open_mask, self.faces)
        self._nested = None
        if self.start == "nested":
            self._nested = self._nested_solver(cfg)

    def _nested_solver(self, cfg: Configuration) -> NestedSolver | None:
        """The interior point of the whole-mesh steps on the chain of ``cfg.domain``'s
        parents (built once per configuration: their P1 operators, free nodes, the
        support at their nodes and the maps between them); None for a domain without
        a parent (a configuration's domain made otherwise: the warm start)."""
        chain, d = [], cfg.domain.parent
        while d is not None:
            chain.append(d)
            d = d.parent
        if not chain:
            return None
        chain.reverse()
        meshes = [d.mesh for d in chain] + [cfg.domain.mesh]
        frees = [np.setdiff1d(np.arange(d.nnodes), d.open_nodes) for d in chain] + [self.free]
        templates, h0s = [], []
        for d, free in zip(chain, frees):
            nc = d.nnodes
            # uniform refinement keeps the coarse vertices first, in their order
            if not np.array_equal(d.mesh.p, self.space.mesh.p[:, :nc]):
                raise InputError("the domain's parent chain is not its uniform coarsening")
            S = p1_space(d.mesh)
            h0 = self.h0[:nc]
            fixed = d.open_nodes
            M = sp.diags(S.node_volumes()).tocsr()
            templates.append(node_set_problem(S, M, free, fixed, h0[fixed], np.ones(S.area.size)))
            h0s.append(h0)
        try:
            maps = [
                nested_map(meshes[i], meshes[i + 1], frees[i], frees[i + 1], h0s[i])
                for i in range(len(chain))
            ]
        except ValueError as exc:
            raise InputError(f"the domain's parent chain is not nested: {exc}") from exc
        return NestedSolver(templates, maps, fine="auto", free_nodes=frees)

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

    def _solve(
        self,
        problem: ProjectionProblem,
        warm: dict | None,
        f: np.ndarray,
        h: np.ndarray,
        tol: float | None = None,
        max_iter: int | None = None,
        start: tuple | None = None,
        stop_at: float | None = None,
        shifted: tuple | None = None,
    ) -> ProjectionSolution:
        """Solve ``problem`` (free nodes ``f``) for the increment over the old surface
        ``h`` in the model's :class:`~femsand.solvers.frame.Frame`.  The interior point's
        relative gap is also measured against the energy of the pile's thickness (the
        answer's accuracy is wanted relative to the pile, not to one step's change)."""
        x_ref = h[f]
        options = dict(self.solver_options)
        if self.solver == "ipm" and "gap_floor" not in options:
            th = x_ref - self.h0[f]
            options["gap_floor"] = float(th @ (problem.M @ th)) / self.frame.area**2
        if max_iter is not None and self.solver == "ipm":
            options["max_iter"] = min(max_iter, options.get("max_iter", max_iter))
        if start is not None:
            options["start"] = start
        elif shifted is not None and self.solver == "ipm":
            options["shifted"] = shifted
        if stop_at is not None:
            options["stop_at"] = stop_at
        return self.frame.solve(
            BACKENDS[self.solver],
            problem,
            x_ref,
            warm=warm,
            tol=self.tol if tol is None else tol,
            **options,
        )

    def step(
        self, h: np.ndarray, t: float, dt: float, warm: dict | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, ProjectionSolution]:
        """One implicit step from ``h`` at time ``t`` to ``t + dt``
        (:class:`~femsand.models.projection_step.ProjectionStep`).

        Returns
        -------
        h_new : ndarray (N,)
        lam : ndarray (T, 2)
            Multiplier (``q = -lam / dt``).
        outflow : ndarray (N,)
            Volume that left through each open-boundary node during the step.
        solution : ProjectionSolution
            The last pass's solution; its ``residuals`` also hold the step's record
            (``passes``, ``region_fraction``, ``region_retries``, ``balance``,
            ``held_below``).
        """
        res = self.stepper.step(h, self.load(t, t + dt), dt, warm)
        res.solution.residuals.update(res.record)
        return res.h, res.lam, res.outflow, res.solution

    def _solve_pass(self, problem, warm, f, h, start=None, surface=None):
        """A pass's projection (free nodes ``f``, old surface ``h``): from ``warm``, a
        solver state, or where its unknowns differ from the problem's, from
        ``start = (lam, shift)``: the surface ``surface`` (default ``h``) and the
        multiplier ``lam`` of the problem's triangles pushed into the cones
        (:func:`femsand.solvers.ipm.shifted_start`), and from the solver's own start
        where that does not converge."""
        shifted = None
        if (
            start is not None
            and self.solver == "ipm"
            and self.solver_options.get("warm_start", "iterate") is not False
            and "start" not in self.solver_options
            and np.shape((warm or {}).get("s")) != (problem.ntri, 3)
        ):
            lam, shift = start
            shifted = ((h if surface is None else surface)[f], lam, shift)
        return self._solve_started(problem, warm, f, h, shifted=shifted)

    def _solve_nested(self, problem, warm, h):
        """A whole-mesh step from the coarse levels of the domain's parent chain
        (``start="nested"``)."""
        return self._nested.solve(
            problem, warm, frame=self.frame, reference=h, tol=self.tol, **self.solver_options
        )

    def _solve_started(self, problem, warm, f, h, start=None, shifted=None, stop_at=None):
        """:meth:`_solve` from ``start`` (an interior-point start ``(x, s, z)``, see
        :meth:`~femsand.solvers.frame.Frame.start_in`) or the ``shifted`` surface and
        multiplier, from the solver's own start where neither is given or the started
        solve failed to converge (the failed attempt's iterations count); ``stop_at``:
        the interior point's early stop."""
        spent = 0
        if start is not None or shifted is not None:
            try:
                return self._solve(
                    problem, warm, f, h, start=start, shifted=shifted, stop_at=stop_at
                )
            except ConvergenceError as exc:  # the solver's own start below
                spent = exc.iterations or 0
        sol = self._solve(problem, warm, f, h, stop_at=stop_at)
        sol.iterations += spent
        return sol

    # ------------------------------------------------------------------ run engine
    def begin_run(self) -> None:
        """Forget the warm start, the active region and the bare set an earlier run
        left."""
        self._warm = None
        self._unsettled = 0
        if self._nested is not None:
            self._nested.reset()
        self.stepper.begin_run()

    def initial_state(self) -> dict:
        """The state at ``t = 0``: ``h = h0`` and no flux."""
        ntri = self.space.area.size
        return {"h": self.h0.copy(), "flux": np.zeros((ntri, 2))}

    #: Times in a row a step whose passes do not settle is retried shorter (by the
    #: engine) before its error is raised.
    max_unsettled_retries = 4

    def advance(self, state: dict, t: float, dt: float, estimate: bool = False) -> StepOutcome:
        """One step for the run engine (warm-started from the previous one); a step
        whose passes do not settle is handed back unconverged, to be retried shorter."""
        try:
            h, lam, out, sol = self.step(state["h"], t, dt, self._warm)
        except Unsettled as exc:
            self._unsettled += 1
            if self._unsettled > self.max_unsettled_retries:
                raise
            return StepOutcome(
                state=state, converged=False, residual=exc.residual, iterations=exc.iterations
            )
        self._unsettled = 0
        self._warm = dict(sol.state)
        return StepOutcome(
            state={"h": h, "flux": -lam / dt},
            inflow=float(dt * self.load(t, t + dt).sum()),
            outflow=out,
            iterations=sol.iterations,
            linear_solves=sol.linear_solves,
            factorizations=sol.linear_solves if self.solver in ("ipm", "al") else 0,
            record={
                "step_balance": sol.residuals["balance"],
                "region_fraction": sol.residuals["region_fraction"],
                "region_retries": sol.residuals["region_retries"],
                "passes": sol.residuals["passes"],
                "min_outflow": sol.residuals["min_outflow"],
            },
        )

    def _m(self, flux: np.ndarray) -> np.ndarray:
        return np.hypot(flux[:, 0], flux[:, 1]) / self.k

    @property
    def problem(self) -> ProjectionProblem:
        """The projection problem of a step on the whole mesh with no bare node (the
        free nodes :attr:`free`, ``b`` zero, ``c`` the open boundary's support), built
        once per configuration."""
        if self._problem is None:
            f, d = self.free, self.fixed
            self._problem = node_set_problem(self.space, self.M, f, d, self.h0[d], self.k)
        return self._problem

    @property
    def bare(self) -> np.ndarray:
        """Nodes held bare now: the steep faces without sand, and the nodes next to a
        pile's contact line that P1 would draw below the support
        (:mod:`femsand.models.steep`)."""
        assert self.stepper.bare is not None  # configure() set it
        return self.stepper.bare.copy()

    def covered(self) -> np.ndarray:
        """Triangles whose slope is bounded by ``k`` now: all but those with a bare
        node, those a pile's contact line crosses at a loose node and the steep ones
        with an open node (see :mod:`femsand.models.steep`)."""
        assert self.stepper.bare is not None  # configure() set it
        return self.stepper.bounds(self.stepper.bare, self.stepper.contact_tris) == self.k

    def record(self, state: dict) -> dict:
        """Diagnostics of a time level, measured from its surface: the volume above the
        support (the P1 integral of ``h - h0``), the largest slope / k on the triangles
        bounded by ``k`` and the smallest thickness."""
        h, S = state["h"], self.space
        vol = diagnostics.volume(S, h - self.h0)
        k = np.where(self.covered(), self.k, np.inf)
        return {
            "volume": vol,
            "stored_volume": vol,
            "max_slope_ratio": diagnostics.max_slope_ratio(S, h, k),
            "min_thickness": float(np.min(h - self.h0)),
        }

    def callback_args(self, state: dict) -> tuple:
        """What a user callback receives after ``t``: ``(h, flux, m)``."""
        return state["h"], state["flux"], self._m(state["flux"])

    def snapshot(self, state: dict) -> tuple:
        """What ``save_at`` keeps of a state: ``(h,)``."""
        return (state["h"].copy(),)

    def parameters(self) -> dict:
        """Inputs besides mesh, support, ``k`` and source that a checkpoint must match."""
        return {"mass": self.mass}

    def solver_memory(self) -> dict:
        """What a checkpoint keeps so that a resumed run repeats the uninterrupted one:
        the interior point's warm-start iterates, the active region, the last step's
        multiplier and the bare set."""
        mem = {k: v for k, v in (self._warm or {}).items() if isinstance(v, np.ndarray)}
        mem.update(self.stepper.memory())
        return mem

    def restore_solver_memory(self, memory: dict) -> None:
        """Take back what :meth:`solver_memory` gave a checkpoint."""
        memory = dict(memory)
        mine = ("region_seed", "region_halo", "region_lam", "bare", "loose", "spill")
        self.stepper.restore({k: memory.pop(k) for k in mine if k in memory})
        for k in [k for k in memory if k.startswith("steep_")]:
            memory.pop(k)  # memory of earlier versions of the general model
        self._warm = memory or None

    def make_result(self, *, state, **run) -> VariationalResult:
        """The :class:`VariationalResult` of a run from the engine's record."""
        flux = state["flux"]
        return VariationalResult(
            h=state["h"],
            h0=self.h0.copy(),
            flux=flux,
            m=self._m(flux),
            solver=self.solver,
            bare=self.bare,
            domain=self.initial_configuration.domain,
            **run,
        )

    def fields(self, state: dict, outcome: StepOutcome | None = None) -> tuple[dict, dict]:
        """Point and cell data written to VTK for a state."""
        h, flux = state["h"], state["flux"]
        point = {
            "h": h,
            "thickness": h - self.h0,
            "support": self.h0,
            "boundary": self._boundary_tags,
        }
        point["bare"] = self.bare.astype(float)
        cell = {
            "slope": diagnostics.slope(self.space, h),
            "flux": flux,
            "m": self._m(flux),
            "k": self.k,
        }
        cell["covered"] = self.covered().astype(float)
        return point, cell
