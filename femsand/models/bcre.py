r"""The modified BCRE model of pile growth (Prigozhin & Zaltzman 2000, eqs. 20-21).

Dimensionless equations for the surface ``h`` and the rolling-layer variable ``m >= 0``
on a :class:`~femsand.mesh.domain.Domain`, :math:`\psi(u) = 1 - u^2/k^2`:

.. math::

    \partial_t h &= \frac{m\,\psi(|\nabla h|)}{\nu} + \varepsilon_h \Delta h, \\
    \lambda\,\partial_t m - \nabla\cdot(m \nabla h) &= w - \frac{m\,\psi(|\nabla h|)}{\nu}
        + \varepsilon_m \Delta m,

with ``h = h0`` on the open boundary :math:`\Gamma_1`, no flux through the walls
(:math:`m\,\partial_n h = 0`, natural conditions for the diffusion terms), free outflow of
``m`` through :math:`\Gamma_1` and ``m = 0`` wherever the flow would enter through it;
``h(0) = h0``, ``m(0) = 0``.  ``lam = 0`` is the quasistationary model: the ``m``
equation is then algebraic and is solved together with ``h`` at every step.  As
``nu -> 0`` the solutions tend to the variational model (:mod:`femsand.models.variational`).

Discretisation (P1 for both fields, lumped mass, nodal volumes :math:`V_i`)
-----------------------------------------------------------------------------
On a triangle ``T`` the gradient :math:`g_T = \nabla h|_T` is constant, so is
:math:`\psi_T = 1 - |g_T|^2/k_T^2`.  Write :math:`s_{T,i} = g_T\cdot\nabla\phi_i` for
its vertices (``s > 0``: raising ``h_i`` steepens ``T``, i.e. ``i`` is uphill).

* **Exchange (upwinded slope).**  The ``h`` equation is a Hamilton-Jacobi equation whose
  characteristics run *uphill* (speed :math:`2 m g/(\nu k^2)`), so the slope that
  controls the growth of node ``i`` is the slope of the triangles *below* it (where
  raising ``h_i`` steepens the triangle), as in Godunov's scheme
  :math:`|h_x|^2 \approx \max((D^-h)^+, (D^+h)^-)^2` in 1D.  Vertex ``i`` sees in ``T``
  the slope :math:`q_{T,i} = \chi_{T,i}\,|g_T|^2/k^2` with
  :math:`\chi = S(\cos\theta_{T,i}/c_0)`, :math:`\cos\theta = s_{T,i}/(|g_T||\nabla\phi_i|)`,
  ``S`` the C1 smoothstep and :math:`c_0 = 0.3` (``chi = 1`` uphill, ``0`` at the
  bottom), and the node takes the steepest of them through a smooth minimum:

  .. math::  E_i = \frac{V_i\,m_i}{\nu}\,\Psi_i, \qquad
             \Psi_i = \operatorname{softmin}_{T\ni i}(1 - q_{T,i})
                    = \mu_i - \frac1p\log\sum_{T\ni i}\frac{|T|}{3V_i}
                      e^{-p\,(1 - q_{T,i} - \mu_i)},

  :math:`\mu_i = \min_T (1 - q_{T,i})`, ``p = 1000``.  The width :math:`c_0` does not
  change the limit :math:`h \to 0` (some triangle at a vertex always lies uphill by more
  than :math:`c_0`) but sets how sharply Newton sees the switch between triangles: on
  the Fig. 3 case (65k triangles) :math:`c_0 = 0.3` took 148 factorisations and 1234
  Newton iterations against 606 and 2517 with :math:`c_0 = 0.1`, with the same largest
  slope (1.0006 k) and the profile 0.176 % instead of 0.149 % from the axisymmetric
  reference; on 262k triangles 433 s instead of 1979 s.  ``E_i`` is added to the ``h`` row
  and removed from the ``m`` row of node ``i`` (the exchange conserves volume node by
  node and is diagonal, hence implicit and positivity preserving, in ``m``).  A node
  with ``m_i > 0`` stops growing when its steepest downhill triangle reaches ``k``, and
  erodes when that triangle is steeper, so ``max |grad h| <= k (1 + O(1/p))``.  The
  Galerkin average of :math:`\psi_T` (centred) is neutral for the slope and let slopes
  overshoot ``k`` by 16 % at the apex; an upwind *average* over the downhill triangles
  still overshot there.

* **Transport of m** with velocity :math:`b = -g_T` (downslope): conservative Galerkin
  :math:`-\int m\,b\cdot\nabla\phi_i`, whose element matrix is
  :math:`C^T_{ij} = |T|\,s_{T,i}/3`, plus streamline diffusion
  :math:`S^T_{ij} = \delta_T |T| (b\cdot\nabla\phi_i)(b\cdot\nabla\phi_j)` with
  :math:`\delta_T = c\,h_T/(2|b|)` (``c = streamline_diffusion``, 0.5 by default) and
  :math:`h_T = 2/\sum_i|\hat b\cdot\nabla\phi_i|` the element length along the flow,
  i.e. :math:`\delta_T = c/\sum_i |s_{T,i}|`; plus
  :math:`\varepsilon_m |T|\nabla\phi_i\cdot\nabla\phi_j`.  The element operator
  :math:`L^0 = C + S + \varepsilon_m A` is then made an M-matrix by element-level
  *discrete upwinding* (Kuzmin): for every edge ``ij`` of ``T`` the symmetric
  diffusion :math:`d_{ij} = \max(0, L^0_{ij}, L^0_{ji})` is subtracted from the
  off-diagonals and added to the diagonals.  Column sums stay zero (conservation) and
  all off-diagonals are ``<= 0``; with the lumped mass and the diagonal exchange the
  implicit ``m`` system is an M-matrix whenever
  :math:`\lambda/\Delta t + \Psi_i/\nu > 0`, so ``m >= 0`` (discrete maximum principle).
  Outflow through :math:`\Gamma_1`: :math:`\tfrac12|e|\,(-g_T\cdot n_e)^+ m_a` at each
  end ``a`` of an open facet ``e``.

* **Time:** backward Euler (L-stable, positivity preserving, exact volume balance per
  step, and exact in time for the growing cone of the ``nu -> 0`` limit), solved by
  Newton's method on the coupled ``(h, m)`` system with the exact Jacobian assembled
  vectorised over triangles into a fixed sparsity pattern (the terms linear in ``m``
  on the triangles with rolling grains only, see
  :class:`~femsand.models.bcre_discretisation.BCREDiscretisation`) and factorised by
  SuperLU;
  the factorisation is reused (simplified Newton) while that is cheaper than a new one
  (:func:`rebuild_pays`: the iterations still needed at the observed contraction rate
  against those of a fresh matrix plus the cost of building it) and the step size
  stays within 25 %, and fresh Newton steps are damped by backtracking on the
  residual.  A step whose Newton iteration fails is retried with a quarter of the step
  (half for fixed steps).  The step size is adapted
  from the difference between the Euler step and the trapezoidal rule,
  :math:`e = (\mathcal M - \Delta t J)^{-1}\,\tfrac{\Delta t}{2}\,(F^{n+1} - F^n)`
  (filtered through the Newton matrix so stiff components do not inflate it), measured
  in the relative :math:`L^2` norm of ``h - h0``.

* **Mass balance:** the volume leaving through :math:`\Gamma_1` is the ``m`` outflow
  plus minus the reaction of the Dirichlet ``h`` rows (what the exchange deposits on
  nodes held at ``h0``, and the :math:`\varepsilon_h` flux), so
  ``volume + lam * rolling_volume = inflow - outflow`` checks the solve at every step.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from femsand.analysis import diagnostics
from femsand.errors import InputError
from femsand.inputs.fields import check_support, nodal_field, real_parameter, repose_field
from femsand.inputs.sources import SourceLike, as_source
from femsand.mesh.domain import Domain
from femsand.mesh.p1 import P1Space, p1_space
from femsand.models.bcre_discretisation import BCREDiscretisation
from femsand.run.engine import EngineModel, StepOutcome
from femsand.run.events import Configuration
from femsand.run.results import RunResult
from femsand.solvers.krylov import NewtonSolver, choose_linear_solver

__all__ = ["BCREModel", "BCREResult"]


#: Newton also iterates until the volume defect of the step (the sum of its residual
#: rows) is below this fraction of the stored and the delivered volume, so that the
#: balance ``volume + lam * rolling_volume = inflow - outflow`` holds to 1e-9 over a
#: thousand steps whatever ``newton_tol`` (the simplified Newton iteration keeps it but
#: for the outflow through the open boundary).
BALANCE_TOL = 1e-12

#: Cost of building and factorising a Newton matrix, in simplified Newton iterations
#: (residual and solve), at 17 000 unknowns; it grows as the fourth root of the size.
#: Measured on the Fig. 3 runs (1 thread): 6.4 at 17k, 6.6 at 67k and about 12 at
#: 264k unknowns.
REBUILD_COST_17K = 6.0


def rebuild_cost(unknowns: int) -> float:
    r"""Cost of a new Newton matrix (assembly and factorisation) in Newton iterations
    with a reused one, :math:`6\,(n / 17000)^{1/4}` for ``n`` unknowns: a deterministic
    estimate, so that a run (and a run resumed from a checkpoint) takes the same
    iterations on every machine."""
    return REBUILD_COST_17K * (unknowns / 17000.0) ** 0.25


def rebuild_pays(
    theta: float, eta: float, tol: float, left: int, cost: float, fresh_rate: float
) -> bool:
    r"""Whether to rebuild the Newton matrix after an iteration with contraction rate
    ``theta`` and (relative) update ``eta``.

    With the matrix kept, reaching ``tol`` takes about
    :math:`n_k = \log(\mathrm{tol}\,(1-\theta)/(\theta\eta)) / \log\theta` more
    iterations (the stopping test :math:`\theta\eta/(1-\theta) \le \mathrm{tol}`);
    with a new one, :math:`n_f = \log(\mathrm{tol}/\eta)/\log\theta_f` at the rate
    ``fresh_rate`` plus the matrix's ``cost`` in iterations.  Rebuild if
    :math:`n_k - n_f > \mathrm{cost}`, if ``n_k`` exceeds the ``left`` iterations of the
    attempt, or if the iteration does not contract (``theta >= 1``).

    Examples
    --------
    A slow reused matrix (rate 0.27, update 2e-4, tolerance 1e-9) needs 8.6 more
    iterations, a fresh one 5.3 plus its cost:

    >>> rebuild_pays(0.27, 2e-4, 1e-9, left=10, cost=5.0, fresh_rate=0.1)
    False
    >>> rebuild_pays(0.27, 2e-4, 1e-9, left=10, cost=3.0, fresh_rate=0.1)
    True
    >>> rebuild_pays(0.27, 2e-4, 1e-9, left=8, cost=5.0, fresh_rate=0.1)
    True
    """
    if theta >= 1.0:
        return True
    if theta <= 0.0 or eta <= tol:
        return False
    keep = math.log(tol * (1.0 - theta) / (theta * eta)) / math.log(theta)
    fresh = math.log(tol / eta) / math.log(fresh_rate)
    return keep > left or keep - fresh > cost


@dataclass(kw_only=True)
class BCREResult(RunResult):
    """What :meth:`BCREModel.run` returns: the common record of
    :class:`~femsand.run.results.RunResult` (``times``, ``h``, ``h0``, ``volume``,
    ``stored_volume = volume + lam * rolling_volume``, ``inflow``, ``outflow``,
    ``outflow_by_part``, ``iterations`` (Newton), ``step_sizes``, ``error_estimates``,
    ``accepted``, ``rejected``, ``total_*``, ``snapshots`` as ``(t, h, m)``, ...) and

    Attributes
    ----------
    m : ndarray (N,)
        Final nodal rolling-layer variable.
    rolling_volume : ndarray (S+1,)
        :math:`\\int m\\,dx` after every step (the material in transit is
        ``lam * rolling_volume``).
    lam : float
        The model's ``lam``.
    min_m : ndarray (S+1,)
        ``min m`` after every step (``>= 0``: discrete maximum principle).

    Examples
    --------
    A small pile on an open disc: the stored volume (standing grains and grains in
    transit) is what the source delivered minus what left, and ``m`` stays >= 0.

    >>> import numpy as np
    >>> import femsand as fs
    >>> model = fs.BCREModel(fs.Domain.disk(1.0, h=0.25), nu=0.2, lam=0.02,
    ...                      source=fs.DiskSource((0.0, 0.0), 0.3, 1.0))
    >>> res = model.run(t_end=0.1)
    >>> gap = res.stored_volume - (res.inflow - res.outflow)
    >>> bool(np.abs(gap).max() < 1e-10), bool(res.min_m.min() >= 0.0)
    (True, True)
    >>> round(float(res.inflow[-1]), 10)
    0.1
    """

    m: np.ndarray
    rolling_volume: np.ndarray
    lam: float
    min_m: np.ndarray


class BCREModel(EngineModel):
    r"""The modified BCRE model (eqs. 20-21 of Prigozhin & Zaltzman 2000) on a Domain.

    Parameters
    ----------
    domain : Domain
        Mesh with open (``h = h0``, free outflow) and wall (no flux) boundary parts.
    k : float, array (T,) or callable f(x, y)
        Tangent of the angle of repose, ``> 0`` (per triangle if an array or function).
    nu : float
        Mean rolling path over the pile size, :math:`\nu = L_P / L > 0`.
    lam : float
        Rolling-layer inertia :math:`\lambda \ge 0` (``0``: quasistationary model).
    eps_h, eps_m : float
        Diffusion coefficients :math:`\varepsilon_h, \varepsilon_m \ge 0`.
    support : float, array (N,) or callable f(x, y)
        Support ``h0`` (nodal), with ``|grad h0| <= k``.
    source : Source, callable w(x, y, t), float or list, optional
        Source intensity ``w >= 0`` (see :func:`femsand.inputs.sources.as_source`).
    rtol, atol : float
        Local error tolerance of the adaptive steps: the estimate ``e`` of the local
        error in ``h`` must satisfy
        :math:`\|e\|_V \le \mathrm{rtol}\,\|h - h_0\|_V + \mathrm{atol}\,|\Omega|`
        (``atol`` is a fraction of the domain's size :math:`|\Omega|^{1/2}`, so that the
        steps do not depend on the length unit).
    dt0, dt_max : float, optional
        First and largest adaptive step (defaults ``1e-6 t_end`` and ``t_end / 20``).
    newton_tol : float
        Newton stops when the update (or, from the contraction rate, the error left) is
        below ``newton_tol`` times the size of ``h - h0`` and of ``m`` (max norms).  The
        default is 2000 times below the default ``rtol``: on the Fig. 3 case (65k
        triangles) ``1e-6`` instead of ``1e-9`` changed the distance to the reference
        profile from 0.148 % to 0.149 %.  Whatever the tolerance, Newton also iterates
        until the volume defect of the step is below :data:`BALANCE_TOL` of the stored
        and delivered volume.
    max_newton : int
        Newton iterations per attempt before the step is retried with ``dt / 4``.
    streamline_diffusion : float
        Factor ``c`` of the streamline diffusion :math:`\delta_T = c\,h_T/(2|b|)`.  The
        discrete upwinding that follows adds at least this much streamwise diffusion
        wherever Galerkin violates the M-matrix property, so factors up to about 0.5
        change nothing; ``1`` adds more (more diffusive, measured 20 % larger errors).
    reg : float
        Relative smoothing of :math:`|s_i|` in the streamline-diffusion parameter.
    linear_solver : {"auto", "direct", "amg", "ilu"}
        How the Newton systems are solved (:class:`~femsand.solvers.krylov.NewtonSolver`):
        ``"direct"`` factorises the Newton matrix with SuperLU; ``"amg"`` runs GMRES
        preconditioned by a pyamg AIR hierarchy, ``"ilu"`` GMRES preconditioned by an
        incomplete LU, both reusing the preconditioner across Newton matrices while the
        GMRES iteration count stays low, both checking the residual they reach and
        falling back to SuperLU with a :class:`~femsand.errors.SolverFallbackWarning`
        when they miss it.  ``"auto"`` takes ``"direct"`` below
        :data:`~femsand.solvers.krylov.AUTO_KRYLOV_UNKNOWNS` unknowns (``2 N``) and
        ``"ilu"`` from there on; no crossover was measured, so it is ``"direct"``.
    krylov_rtol : float
        Relative residual of the (row-scaled) Newton system every Krylov solve reaches.
    krylov_maxiter : int
        GMRES iterations per solve before the fallback to SuperLU.

    Raises
    ------
    InputError
        For ``nu <= 0``, ``lam < 0``, ``eps_h < 0``, ``eps_m < 0``, ``k <= 0``, NaN or
        infinite values, a support steeper than ``k``, an invalid source or an unknown
        ``linear_solver``.

    Attributes
    ----------
    linear_method : str
        The linear solver in use (``"auto"`` resolved).
    profile : dict
        Wall time of the last run by part: ``assembly`` (residuals, Jacobians),
        ``factor`` (SuperLU factorisations), ``precond`` (AMG / ILU builds), ``solve``
        (linear solves of the Newton iteration), ``estimate`` (the error estimate of
        the step control, including its linear solve), ``total`` (all of the steps),
        and the solver counters (``krylov_iterations``, ``fallbacks``, ...).

    Examples
    --------
    The same pile with the direct and the ILU-preconditioned Krylov solves of the
    Newton systems: the answers agree to the Newton tolerance.

    >>> import numpy as np
    >>> import femsand as fs
    >>> dom = fs.Domain.disk(1.0, h=0.25)
    >>> src = fs.DiskSource((0.0, 0.0), 0.3, 1.0)
    >>> runs = [fs.BCREModel(dom, nu=0.2, lam=0.02, source=src, linear_solver=s).run(0.1)
    ...         for s in ("direct", "ilu")]
    >>> bool(np.abs(runs[0].h - runs[1].h).max() < 1e-6 * runs[0].h.max())
    True
    >>> fs.BCREModel(dom, nu=-0.1)
    Traceback (most recent call last):
        ...
    femsand.errors.InputError: nu must be > 0, got -0.1
    """

    def __init__(
        self,
        domain: Domain,
        k=1.0,
        nu: float = 0.01,
        lam: float = 0.001,
        eps_h: float = 0.0,
        eps_m: float = 0.0,
        support=0.0,
        source: SourceLike = None,
        *,
        rtol: float = 2e-3,
        atol: float = 1e-6,
        dt0: float | None = None,
        dt_max: float | None = None,
        newton_tol: float = 1e-6,
        max_newton: int = 15,
        streamline_diffusion: float = 0.5,
        reg: float = 1e-2,
        linear_solver: str = "auto",
        krylov_rtol: float = 1e-8,
        krylov_maxiter: int = 300,
    ):
        if not isinstance(domain, Domain):
            raise InputError(f"domain must be a femsand.Domain, got {type(domain).__name__}")
        self.nu = real_parameter(nu, "nu", positive=True)
        self.lam = real_parameter(lam, "lam", positive=False)
        self.eps_h = real_parameter(eps_h, "eps_h", positive=False)
        self.eps_m = real_parameter(eps_m, "eps_m", positive=False)
        self.rtol = real_parameter(rtol, "rtol", positive=True)
        self.atol = real_parameter(atol, "atol", positive=False)
        self.newton_tol = real_parameter(newton_tol, "newton_tol", positive=True)
        self.sd = real_parameter(streamline_diffusion, "streamline_diffusion", positive=False)
        self.reg = real_parameter(reg, "reg", positive=True)
        self.dt0 = None if dt0 is None else real_parameter(dt0, "dt0", positive=True)
        self.dt_max = None if dt_max is None else real_parameter(dt_max, "dt_max", positive=True)
        if int(max_newton) != max_newton or max_newton < 1:
            raise InputError(f"max_newton must be a positive integer, got {max_newton!r}")
        self.max_newton = int(max_newton)
        choose_linear_solver(linear_solver, 0)  # validates
        self.linear_solver = linear_solver
        self.krylov_rtol = real_parameter(krylov_rtol, "krylov_rtol", positive=True)
        if int(krylov_maxiter) != krylov_maxiter or krylov_maxiter < 1:
            raise InputError(f"krylov_maxiter must be a positive integer, got {krylov_maxiter!r}")
        self.krylov_maxiter = int(krylov_maxiter)
        if not isinstance(k, bool) and isinstance(k, (int, float, np.integer, np.floating)):
            real_parameter(k, "k (tangent of the angle of repose)", positive=True)
        self.space: P1Space = p1_space(domain.mesh)
        self.h0 = nodal_field(support, self.space, "support")
        k = repose_field(k, self.space, "k (tangent of the angle of repose)")
        #: Newton tuning (measured on the Fig. 3 runs): reuse the Newton matrix while
        #: :func:`rebuild_pays` says so, with the contraction rate ``fresh_rate``
        #: expected of a new matrix (2-3x faster than full Newton).  Starting from a
        #: linear extrapolation of the last step instead of the old state made Newton
        #: diverge more often at the moving front.
        self.reuse, self.fresh_rate = True, 0.3
        #: Drop the exact zeros of the Newton matrix (the pattern covers the whole mesh,
        #: the values vanish wherever m = 0 on a flat surface) before solving with it.
        self.prune = True
        #: Factorise with SuperLU in a nested-dissection order of the mesh nodes (``h_i``
        #: and ``m_i`` next to each other), pivoting on the diagonal where it is at least
        #: 0.01 of its column (:class:`~femsand.solvers.krylov.PermutedLU`); ``False``:
        #: COLAMD with partial pivoting.  Newton matrices of the grown Fig. 3 pile on
        #: 262k triangles factorise 3-5x faster so (2.3 instead of 7.8 s late in the run).
        self.nested_dissection = True
        self.disc: BCREDiscretisation | None = None
        self._solver: NewtonSolver | None = None
        self._reset_profile()
        self.initial_configuration = Configuration(domain, k, as_source(source))
        self.configure(self.initial_configuration)

    def __repr__(self) -> str:
        return (
            f"BCREModel(nu={self.nu}, lam={self.lam}, eps_h={self.eps_h}, "
            f"eps_m={self.eps_m}, {self.domain!r}, source={self.source!r})"
        )

    # ------------------------------------------------------------------ configuration
    name = "bcre"
    adaptive = True
    history_columns = ("rolling_volume",)

    def check_configuration(self, cfg: Configuration, when: str = "") -> None:
        """Refuse a configuration whose ``k`` the support is steeper than."""
        check_support(self.space, self.h0, cfg.k, when)

    def configure(self, cfg: Configuration) -> None:
        """Set the boundary parts, ``k`` and the source; a new domain or ``k``
        rebuilds the discretisation and drops the reused Newton matrix."""
        self.check_configuration(cfg)
        old = getattr(self, "configuration", None)
        self.configuration = cfg
        self.domain, self.k, self.source = cfg.domain, cfg.k, cfg.source
        # ``old`` is None only on the first call, when ``disc`` is None too
        if self.disc is None or old is None or old.domain is not cfg.domain or old.k is not cfg.k:
            self.disc = BCREDiscretisation(
                self.space,
                cfg.domain,
                cfg.k,
                self.h0,
                self.nu,
                self.lam,
                self.eps_h,
                self.eps_m,
                self.sd,
                self.reg,
            )
            self._boundary_tags = cfg.domain.boundary_tags()
            self._new_solver()
        self._load_cache: np.ndarray | None = None

    def _new_solver(self) -> None:
        """A fresh linear solver (no reused matrix)."""
        assert self.disc is not None  # configure() built it
        method = choose_linear_solver(self.linear_solver, 2 * self.disc.N)
        self.linear_method = method
        self._flush_counters()
        self._solver = NewtonSolver(
            method,
            rtol=self.krylov_rtol,
            maxiter=self.krylov_maxiter,
            prune=self.prune,
            order=self.disc.ordering if self.nested_dissection else None,
        )
        #: the reused Newton matrix is in the linear solver (True) or not (None), the step
        #: size and the iterate it was built with
        self._lu: bool | None = None
        self._lu_dt = 1.0
        self._lu_at: np.ndarray | None = None

    _COUNTERS = ("factorizations", "preconditioners", "krylov_iterations", "fallbacks")

    def _reset_profile(self) -> None:
        self.profile = dict.fromkeys(
            ("assembly", "factor", "precond", "solve", "estimate", "total"), 0.0
        )
        self.profile.update(dict.fromkeys(self._COUNTERS, 0))

    def _flush_counters(self) -> None:
        """Add the counters of the current linear solver to ``profile`` and zero them."""
        solver = getattr(self, "_solver", None)
        if solver is not None:
            for key in self._COUNTERS:
                self.profile[key] += solver.stats[key]
                solver.stats[key] = 0

    def _set_matrix(self, J) -> bool:
        """Give the Newton matrix ``J`` to the linear solver; False if it is singular."""
        assert self._solver is not None  # configure() and begin_run() make one
        st = self._solver.stats
        f0, p0 = st["factor_seconds"], st["precond_seconds"]
        try:
            self._solver.set_matrix(J)
        except RuntimeError:
            return False
        finally:
            self.profile["factor"] += st["factor_seconds"] - f0
            self.profile["precond"] += st["precond_seconds"] - p0
        return True

    def _solve(self, b: np.ndarray, part: str = "solve") -> np.ndarray:
        """Solve with the current Newton matrix; its time goes to ``profile[part]``
        (a fallback factorisation to ``profile["factor"]``)."""
        assert self._solver is not None  # configure() and begin_run() make one
        st = self._solver.stats
        f0, s0 = st["factor_seconds"], st["solve_seconds"]
        try:
            return self._solver.solve(b)
        finally:
            df = st["factor_seconds"] - f0  # a fallback factorisation
            self.profile["factor"] += df
            self.profile[part] += st["solve_seconds"] - s0 - df

    def load(self, t: float) -> np.ndarray:
        """Nodal source load ``F_i = int w(., t) phi_i`` (cached for steady sources)."""
        if self.source.steady:
            if self._load_cache is None:
                self._load_cache = self.source.load(self.space, t)
            return self._load_cache
        return self.source.load(self.space, t)

    # ------------------------------------------------------------------ one step
    def step(
        self, h: np.ndarray, m: np.ndarray, t: float, dt: float, estimate: bool = True
    ) -> StepOutcome:
        r"""One backward-Euler step from ``(h, m)`` at ``t`` to ``t + dt`` by Newton's method.

        The Newton matrix (the exact Jacobian, assembled and handed to the linear solver:
        LU-factorised, or preconditioned for GMRES) is reused
        from earlier iterations and steps while that is cheaper than a new one
        (:func:`rebuild_pays`) and the step size is within 25 % of the one it was built
        with (a simplified Newton iteration); otherwise it is rebuilt at the current
        iterate.  Newton stops when the update, or the error left at the observed rate,
        is below ``newton_tol`` and the step's volume defect below :data:`BALANCE_TOL`.
        Returns a :class:`~femsand.run.engine.StepOutcome` with the new state,
        the volume balance of the step, the iteration counts and, with ``estimate``, the
        normalised local error estimate.  A Newton failure is reported as
        ``converged = False``, not raised.
        """
        tic = time.perf_counter()
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                return self._newton(h, m, t, dt, estimate)
        finally:
            self.profile["total"] += time.perf_counter() - tic

    def _newton(self, h, m, t, dt, estimate) -> StepOutcome:
        D = self.disc
        assert D is not None  # configure() built it
        N = D.N
        prof = self.profile
        clock = time.perf_counter
        F = self.load(t + dt)
        x0 = np.concatenate((h, m))
        d = np.zeros(2 * N)  # Newton's unknown: the step's increment of (h, m)
        x = x0
        # ``lu``: the reused Newton matrix is in the linear solver (the name is historic)
        lu = self.reuse and self._lu is not None and abs(dt / self._lu_dt - 1.0) <= 0.25
        fresh = False
        tic = clock()
        ev = D.evaluate(x[:N], x[N:], jacobian=not lu)
        R, Rh_raw = D.residual(d[:N], d[N:], h, m, dt, F, ev)
        prof["assembly"] += clock() - tic
        out = StepOutcome(state={"h": h, "m": m}, converged=False, residual=float(np.abs(R).max()))
        eta_prev = None
        cost = rebuild_cost(2 * N)
        volume = float(D.V @ np.abs(h - self.h0)) + self.lam * float(D.V @ m)
        for it in range(self.max_newton):
            if not lu:
                tic = clock()
                if "L" not in ev:
                    ev = D.evaluate(x[:N], x[N:], jacobian=True)
                J = D.jacobian(dt, ev)
                prof["assembly"] += clock() - tic
                if not self._set_matrix(J):
                    self._lu = None
                    return out
                lu = True
                self._lu, self._lu_dt, fresh = True, dt, True
                self._lu_at = x.copy()  # where it was built: a checkpoint rebuilds it
                out.factorizations += 1
                eta_prev = None
            try:
                dx = self._solve(-R)
            except RuntimeError:  # a fallback factorisation found the matrix singular
                self._lu = None
                return out
            out.linear_solves += 1
            out.iterations += 1
            if not np.isfinite(dx).all():
                self._lu = None
                return out
            d_prev, R_prev = d, R
            rn_prev = float(np.linalg.norm(R))
            for _ls in range(6):  # backtracking on ||R|| (fresh matrix only)
                d = d_prev + dx
                x = x0 + d
                tic = clock()
                ev = D.evaluate(x[:N], x[N:], jacobian=False)
                R, Rh_raw = D.residual(d[:N], d[N:], h, m, dt, F, ev)
                prof["assembly"] += clock() - tic
                rn = float(np.linalg.norm(R))
                if not fresh or (np.isfinite(rn) and rn <= 1.0001 * rn_prev):
                    break
                dx = 0.5 * dx
            out.residual = float(np.abs(R).max())
            scale_h = max(float(np.abs(x[:N] - self.h0).max()), 1e-12)
            scale_m = max(float(np.abs(x[N:]).max()), 1e-12)
            eta = max(float(np.abs(dx[:N]).max()) / scale_h, float(np.abs(dx[N:]).max()) / scale_m)
            theta = eta / eta_prev if eta_prev else 0.0
            eta_prev = eta
            # the step's volume defect: the sum of the residual rows but the Dirichlet ones
            # (stored volume change minus inflow plus outflow, reaction included)
            defect = abs(float(R.sum()) - float(R[D.fixed].sum()))
            if (
                eta <= self.newton_tol
                or (0 < theta < 1 and theta / (1 - theta) * eta <= self.newton_tol)
            ) and defect <= BALANCE_TOL * (volume + float(dt * F.sum())):
                out.converged = bool(np.isfinite(x).all())
                break
            if not fresh and theta >= 1.0:
                d, R, lu = d_prev, R_prev, False  # a stale matrix diverges: rebuild it
                x = x0 + d
                continue
            if eta > 1e6:
                self._lu = None  # diverging: give up, the step is retried
                return out
            if not self.reuse or rebuild_pays(
                theta, eta, self.newton_tol, self.max_newton - it - 1, cost, self.fresh_rate
            ):
                lu = False  # slow: rebuild the matrix at this iterate
        else:
            return out
        h1, m1 = x[:N].copy(), x[N:].copy()
        out.state = {"h": h1, "m": m1}
        # volume balance: m leaving through Gamma1 plus minus the reaction on Dirichlet rows
        outflow = dt * ev["B"]
        outflow[D.fixed] -= Rh_raw[D.fixed]
        out.outflow = outflow
        out.inflow = float(dt * F.sum())
        if estimate:
            tic = clock()
            Fh1, Fm1 = D.rhs(h1, m1, F, ev)
            Fh0, Fm0 = D.rhs(h, m, F)
            rhs = 0.5 * dt * np.concatenate((np.where(D.is_fixed, 0.0, Fh1 - Fh0), Fm1 - Fm0))
            prof["estimate"] += clock() - tic
            try:
                e = self._solve(rhs, part="estimate")
            except RuntimeError:
                self._lu = None
                return out
            out.linear_solves += 1
            tic = clock()
            eh = e[:N]
            V = D.V
            th = h1 - self.h0
            tol = self.rtol * math.sqrt(float(V @ (th * th))) + self.atol * float(V.sum())
            out.error = math.sqrt(float(V @ (eh * eh))) / tol
            prof["estimate"] += clock() - tic
        return out

    # ------------------------------------------------------------------ run engine
    def begin_run(self) -> None:
        """Forget the Newton matrices and preconditioners an earlier run left, and
        start the time profile afresh."""
        self._reset_profile()
        self._solver = None
        self._new_solver()

    def initial_state(self) -> dict:
        """The state at ``t = 0``: ``h = h0`` and no rolling layer."""
        assert self.disc is not None  # configure() built it
        return {"h": self.h0.copy(), "m": np.zeros(self.disc.N)}

    def advance(self, state: dict, t: float, dt: float, estimate: bool = True) -> StepOutcome:
        """One step for the run engine."""
        return self.step(state["h"], state["m"], t, dt, estimate=estimate)

    def record(self, state: dict) -> dict:
        """Diagnostics of a time level: volume, rolling volume, stored volume
        ``volume + lam * rolling_volume``, largest slope / k and smallest ``m``."""
        h, m, S = state["h"], state["m"], self.space
        vol, mvol = diagnostics.volume(S, h - self.h0), S.integrate(m)
        return {
            "volume": vol,
            "stored_volume": vol + self.lam * mvol,
            "rolling_volume": mvol,
            "max_slope_ratio": diagnostics.max_slope_ratio(S, h, self.k),
            "min_m": float(m.min()),
        }

    def callback_args(self, state: dict) -> tuple:
        """What a user callback receives after ``t``: ``(h, m)``."""
        return state["h"], state["m"]

    def snapshot(self, state: dict) -> tuple:
        """What ``save_at`` keeps of a state: ``(h, m)``."""
        return state["h"].copy(), state["m"].copy()

    def parameters(self) -> dict:
        """Inputs besides mesh, support, ``k`` and source that a checkpoint must match."""
        return {"nu": self.nu, "lam": self.lam, "eps_h": self.eps_h, "eps_m": self.eps_m}

    def solver_memory(self) -> dict:
        """Where the reused Newton matrix was built (a resumed run rebuilds it there)."""
        if self._lu is None or self._lu_at is None:
            return {}
        return {"lu_at": self._lu_at, "lu_dt": np.array(self._lu_dt)}

    def restore_solver_memory(self, memory: dict) -> None:
        """Rebuild the reused Newton matrix where :meth:`solver_memory` says it was built."""
        self._lu, self._lu_at = None, None
        if "lu_at" in memory:
            x, dt = memory["lu_at"], float(memory["lu_dt"])
            D = self.disc
            assert D is not None  # configure() built it
            ev = D.evaluate(x[: D.N], x[D.N :], jacobian=True)
            if self._set_matrix(D.jacobian(dt, ev)):
                self._lu, self._lu_dt, self._lu_at = True, dt, x

    def run_options(self) -> dict:
        return {"dt0": self.dt0, "dt_max": self.dt_max}

    def make_result(self, *, state, rolling_volume, min_m, **run) -> BCREResult:
        """The :class:`BCREResult` of a run from the engine's record."""
        self._flush_counters()
        return BCREResult(
            h=state["h"],
            m=state["m"],
            h0=self.h0.copy(),
            rolling_volume=rolling_volume,
            lam=self.lam,
            min_m=min_m,
            domain=self.initial_configuration.domain,
            **run,
        )

    def fields(self, state: dict, outcome: StepOutcome | None = None) -> tuple[dict, dict]:
        """Point and cell data written to VTK for the state ``(h, m)``."""
        h, m = state["h"], state["m"]
        assert self.disc is not None  # configure() built it
        f = self.disc.fields(h, m)
        g = f["g"]
        mT = m[self.domain.mesh.t].mean(axis=0)
        point = {
            "h": h,
            "thickness": h - self.h0,
            "m": m,
            "support": self.h0,
            "exchange": f["exchange"],
            "boundary": self._boundary_tags,
        }
        cell = {
            "slope": np.hypot(g[:, 0], g[:, 1]),
            "psi": f["psi"],
            "flux": -mT[:, None] * g,
            "k": self.k,
        }
        return point, cell
