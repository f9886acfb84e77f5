"""Structure-exploiting primal-dual interior point for the projection step.

Solves the discrete projection problem of :mod:`femsand.solvers.projection`

.. math::

    \\min_x \\tfrac12 x^T M x - b^T x
    \\quad\\text{s.t.}\\quad |(G_x x + c_x,\\ G_y x + c_y)_T| \\le k_T\\quad\\forall T,

one 3-dimensional second-order cone per triangle, and returns the multiplier ``lam`` of
shape (T, 2) with ``M x - b + G_x^T (A lam_x) + G_y^T (A lam_y) = 0``, ``A = diag(area)``.
Nesterov-Todd scaling and a Mehrotra predictor-corrector; the cone variables are
eliminated, so each Newton step solves one N x N SPD system ``M + G^T A W^-2 A G``,
factorised with CHOLMOD (cvxopt, a dependency, or scikit-sparse) when importable and
with SciPy otherwise.  The cone algebra is in :mod:`femsand.solvers.cones`.

Accuracy note: the error in ``x`` behaves like the square root of the duality gap.  With the
defaults (``tol=1e-10``) the IPM drives its relative gap to 1e-11 and was measured within
1e-6 (max-norm, relative to max|x|) of tight references; Clarabel at ``tol=1e-10`` was
measured 1e-6 to 1e-5 off on the same problems.
"""

from __future__ import annotations

import logging
import time
from typing import Protocol

import numpy as np

from femsand.errors import ConvergenceError
from femsand.solvers.cones import ConeMap, NTScaling, jdiv, jprod
from femsand.solvers.newton import NewtonCache
from femsand.solvers.projection import (
    ProjectionProblem,
    ProjectionSolution,
    check_problem,
    kkt_residuals,
    warm_state,
)

__all__ = ["solve_ipm", "warm_point", "shifted_start"]

log = logging.getLogger(__name__)


class _Newton:
    """The reduced Newton system of the current iterate: factorised once per iteration,
    solved for the predictor, the correctors and the refinement steps."""

    #: the scaling of the iteration (set by :meth:`factor`, dropped by :meth:`release`)
    W: NTScaling | None

    def __init__(self, problem: ProjectionProblem, cmap: ConeMap, cache: NewtonCache):
        self.M, self.cmap = problem.M, cmap
        self.fac, self.asm = cache.fac, cache.asm
        self.a2 = problem.area * problem.area
        self.nb = max(float(np.linalg.norm(problem.b)), 1e-300)
        self.nh = max(float(np.linalg.norm(cmap.h)), 1e-300)
        self.factorizations = self.solves = 0
        self.t_assemble = 0.0

    def factor(self, W: NTScaling) -> bool:
        r"""Assemble and factorise :math:`H = M + \sum_T A_T^2 \eta_T^{-2} G_T^T
        (I + 2 w_T w_T^T) G_T`; retry with a tiny diagonal shift when ``H`` is
        numerically indefinite (the refinement then corrects the steps for it).
        Returns True when it had to shift."""
        self.W = W
        self.lam, self.lnrm = W.lam, W.lnrm
        c, wx, wy = self.a2 * W.ieta * W.ieta, W.wx, W.wy
        t0 = time.perf_counter()
        H = self.asm.assemble(
            c * (1.0 + 2.0 * wx * wx), c * (2.0 * wx * wy), c * (1.0 + 2.0 * wy * wy)
        )
        self.t_assemble += time.perf_counter() - t0
        self.factorizations += 1
        try:
            self.fac.factor(H)
            return False
        except Exception:  # numerically indefinite at rounding level
            self.fac.factor(H, shift=1e-14 * float(np.abs(H.data).max()))
            return True

    def reduced(self, rhs_x, rhs_z, rc):
        """Eliminate ds, dz: ``H dx = rhs_x + A^T W^-1 (W^-1 rhs_z - lam \\ rc)``;
        returns ``dx, W^-1 ds, W dz``."""
        W, A = self.W, self.cmap
        assert W is not None  # factor() set it for this iteration
        u = jdiv(self.lam, rc, self.lnrm)
        v = W.winv2(rhs_z)
        v -= W.winv(u)
        v = A.transpose(v)
        v += rhs_x
        dx = self.fac.solve(v)
        del v
        self.solves += 1
        v = A.apply(dx)
        v -= rhs_z
        dzt = W.winv(v)
        del v
        dzt += u
        np.subtract(u, dzt, out=u)
        return dx, u, dzt

    def release(self) -> None:
        """Drop the references to the iteration's scaling and right-hand sides."""
        self.W = self.lam = self.lnrm = None
        self._rx = self._rz = self._w2rz = None

    def set_residuals(self, rx, rz):
        """The right-hand sides ``-rx, -rz`` that the predictor and every Mehrotra
        corrector of this iteration share; ``W^-2 rz`` is computed once for all."""
        self._rx, self._rz = rx, rz
        assert self.W is not None  # factor() set it for this iteration
        self._w2rz = self.W.winv2(rz)

    def direction(self, rc):
        """:meth:`reduced` for the right-hand sides of :meth:`set_residuals`."""
        W, A = self.W, self.cmap
        assert W is not None  # factor() set it for this iteration
        u = jdiv(self.lam, rc, self.lnrm)
        v = W.winv(u)
        v += self._w2rz
        v = A.transpose(v)
        v += self._rx
        np.negative(v, out=v)
        dx = self.fac.solve(v)
        self.solves += 1
        v = A.apply(dx)
        v += self._rz
        dzt = W.winv(v)
        del v
        dzt += u
        np.subtract(u, dzt, out=u)
        return dx, u, dzt

    def refined(self, rhs_x, rhs_z, rc, step, passes: int):
        """Iterative refinement of a reduced solve on the full Newton system
        ``M dx + A^T W^-1 dzt = rhs_x``, ``A dx + W dst = rhs_z``,
        ``lam o (dst + dzt) = rc``, kept while it halves the residual."""
        W, A = self.W, self.cmap
        assert W is not None  # factor() set it for this iteration
        dx, dst, dzt = step
        nrc = max(float(np.linalg.norm(rc)), 1e-300)
        best = None
        for it in range(passes + 1):
            # residuals of the full system, built in place (every (3, T) temporary
            # counts on a large mesh)
            e1 = self.M @ dx
            e1 += A.transpose(W.winv(dzt))
            np.subtract(rhs_x, e1, out=e1)
            e2 = A.apply(dx)
            e2 += W.w(dst)
            np.subtract(rhs_z, e2, out=e2)
            e3 = dst + dzt
            e3 = jprod(self.lam, e3)
            np.subtract(rc, e3, out=e3)
            nrm = (
                np.linalg.norm(e1) / self.nb
                + np.linalg.norm(e2) / self.nh
                + np.linalg.norm(e3) / nrc
            )
            if best is not None and nrm >= 0.5 * best[0]:
                if nrm >= best[0]:
                    dx, dst, dzt = best[1:]
                break
            best = (nrm, dx, dst, dzt)
            if it == passes or nrm <= 1e-15:
                break
            cx, cs, cz = self.reduced(e1, e2, e3)
            del e1, e2, e3
            dx = dx + cx
            del cx
            dst = dst + cs
            del cs
            dzt = dzt + cz
            del cz
        return dx, dst, dzt


def _mehrotra_correctors(newton: _Newton, ll, sigma_mu, step, amax, rc, count, step_fraction):
    """Extra correctors: the second-order term recomputed from the corrected direction,
    kept while it lengthens the step."""
    W = newton.W
    assert W is not None  # the iteration's factor() set it
    for _ in range(count):
        if amax >= 1.0 / step_fraction:
            break
        rc2 = jprod(step[1], step[2])
        rc2 += ll
        np.negative(rc2, out=rc2)
        rc2[0] += sigma_mu
        d2 = newton.direction(rc2)
        a2max = W.max_step(d2[1], d2[2])
        if not a2max > 1.01 * amax:
            break
        step, amax, rc = d2, a2max, rc2
    return step, amax, rc


def _centrality_correctors(newton: _Newton, sigma_mu, step, amax, rc, count, step_fraction):
    """Gondzio's centrality correctors: aim the complementarity of a 1.5 times longer trial
    step at the band ``[0.1, 10] sigma mu``, eigenvalue by eigenvalue of each cone."""
    W, lam = newton.W, newton.lam
    assert W is not None  # the iteration's factor() set it
    n, T = newton.M.shape[0], lam.shape[1]
    dx, dst, dzt = step
    for _ in range(count):
        if amax >= 1.0 / step_fraction:
            break
        at = min(1.0, 1.5 * amax)
        v = jprod(lam + at * dst, lam + at * dzt)
        nv = np.hypot(v[1], v[2])
        lo, hi = 0.1 * sigma_mu, 10.0 * sigma_mu
        d1 = np.maximum(np.clip(v[0] + nv, lo, hi) - (v[0] + nv), -hi)
        d2 = np.maximum(np.clip(v[0] - nv, lo, hi) - (v[0] - nv), -hi)
        with np.errstate(invalid="ignore", divide="ignore"):
            u1 = np.where(nv > 0, v[1] / nv, 1.0)
            u2 = np.where(nv > 0, v[2] / nv, 0.0)
        half = 0.5 * (d1 - d2)
        corr = np.array((0.5 * (d1 + d2), half * u1, half * u2))
        cx, cs, cz = newton.reduced(np.zeros(n), np.zeros((3, T)), corr)
        a2max = W.max_step(dst + cs, dzt + cz)
        if not a2max > 1.01 * amax:
            break
        dx, dst, dzt = dx + cx, dst + cs, dzt + cz
        amax = a2max
        rc = rc + corr
    return (dx, dst, dzt), amax, rc


def solve_ipm(
    problem: ProjectionProblem,
    *,
    tol: float = 1e-10,
    max_iter: int = 80,
    warm=None,
    factorization: str = "auto",
    step_fraction: float = 0.99,
    refine_below: float = 1e-6,
    gap_factor: float = 0.1,
    correctors: int = 2,
    centrality: int = 0,
    warm_start: bool | str = "iterate",
    warm_levels: tuple = (1e-2, 1e-3, 3e-4),
    warm_kappa: float = 3.0,
    warm_shift: float = 1e-2,
    warm_shift_max: float = 0.1,
    start: tuple | None = None,
    stop_at: float | None = None,
    gap_floor: float = 0.0,
    verbose: bool = False,
) -> ProjectionSolution:
    """Solve the projection step with a structure-exploiting primal-dual interior-point method.

    Solves

    .. math::

        \\min_x \\tfrac12 x^T M x - b^T x \\quad\\text{s.t.}\\quad
        |(G_x x + c_x,\\ G_y x + c_y)_T| \\le k_T \\text{ for every triangle } T

    written as the cone program ``s_T = A_T (k_T, g_T(x)) in Q^3`` (``A_T`` the area) with a
    slack ``s_T`` and a dual ``z_T`` per triangle.  Each iteration uses Nesterov-Todd scaling
    ``W`` and a Mehrotra predictor-corrector step.  The cone variables are eliminated, so both
    Newton systems share the N x N SPD matrix

    .. math::

        H = M + \\sum_T A_T^2\\, G_T^T\\, \\eta_T^{-2} (I + 2 w_T w_T^T)\\, G_T ,

    (a 2x2 block per triangle) assembled vectorised into a sparsity pattern computed once and
    factorised once per iteration: CHOLMOD with a reused symbolic analysis when
    a binding (cvxopt or scikit-sparse) imports, SuperLU in symmetric mode otherwise.  When
    the residuals
    stall late in the iteration (H then spans many orders of magnitude), each step is refined
    on the full (unreduced) Newton system, which brings the dual residual back to rounding
    level.

    Parameters
    ----------
    problem : ProjectionProblem
        The step data (free degrees of freedom only).
    tol : float, optional
        Stop when the relative primal residual ``|A x + s - h| / |h|`` and the relative dual
        residual ``|M x - b + A^T z| / max(|b|, |M x|)`` are below ``tol`` and the relative gap
        ``s^T z / max(|x^T M x|, |b^T x|, sum_T A_T k_T z_T0, gap_floor)`` is below
        ``gap_factor * tol``.  The error in ``x``
        behaves like the square root of the gap: with the defaults the max-norm error
        relative to max|x| was measured between 1e-9 and 1e-7 on the test and benchmark
        problems (one test case showed 2e-6 at a gap of 1.3e-11, i.e. just outside this
        criterion).  Values of ``tol`` below about 1e-11 may end in a numerical breakdown
        (:class:`ConvergenceError`).
    max_iter : int, optional
        Maximum number of interior-point iterations.
    warm : ProjectionSolution or dict, optional
        A previous solution (or its ``state``).  If it was computed on the same mesh (same
        ``M``, ``Gx``, ``Gy``), its sparsity pattern and symbolic factorisation are reused.
        How it starts the iteration is set by ``warm_start``.
    warm_start : {"iterate", True, False}, optional
        ``"iterate"`` (default): between the steps of a run only ``b`` changes, so the
        previous solve's points stay primal feasible and only their dual residual grows,
        by the change of ``b``.  The start is the first that fits of: an iterate the
        previous solve stored (``warm_levels``) of level below ``warm_shift`` whose dual
        residual for the new step is below ``warm_kappa`` times its level; the previous
        solution pushed into the interior by ``warm_shift``, if its dual residual is below
        ``warm_shift_max`` and at most 1 % of its cones are off-centre (nearly degenerate
        cones, critical slope with almost no flux, make it a poor start); a stored iterate
        of a higher level; the cold start (``benchmarks/bench_conic.py`` measures it
        against the cold start on growth runs).  ``True``: start from ``warm["x"]`` alone
        (the previous surface, feasible but on the boundary of many cones: more
        iterations than the cold start).  ``False``: always the cold start.
    warm_levels : tuple of float, optional
        Relative gaps at which the iterate is stored for the next solve: the first iterate
        whose relative gap and residuals are all below each level (one copy of ``x`` and
        ``z`` per level).  The finest level starts the late steps of a run, once the pile
        changes little per step; coarser levels start the early ones (levels chosen on
        the walled-bin growth runs of ``benchmarks/bench_conic.py``; the figures are in
        the numerics notes of the documentation).
    warm_kappa : float, optional
        A stored iterate of level ``L`` is a start if its dual residual for the new problem
        is below ``warm_kappa * L``.
    warm_shift, warm_shift_max : float, optional
        The shifted start: the previous solution with ``s_T`` and ``z_T`` pushed into their
        cones by ``warm_shift`` times the cold start's scale (``area k`` and ``zeta``); a
        candidate if its dual residual for the new problem is below ``warm_shift_max``.
    start : tuple of ndarray, optional
        An explicit starting point ``(x, s, z)``, ``s`` and ``z`` of shape (3, T) strictly
        inside their cones (e.g. a coarse iterate carried to this mesh by
        :func:`femsand.solvers.nested.prolong_iterate`); it replaces the start
        ``warm_start`` would choose (``warm`` still lends its factorisation pattern).
        ``residuals["warm_start"]`` is then ``"given"``.
    stop_at : float, optional
        Stop (``residuals["status"]`` ``"level"``, no error) at the first iterate after
        the start whose relative gap and residuals are all below ``stop_at``: the
        iterate :func:`femsand.solvers.nested.prolong_iterate` carries to a finer mesh.
        The iterates up to it are those of the full solve (a ``tol`` of ``stop_at``
        would not do: the steps turn to pure centring once the gap is below
        ``gap_factor * tol``).
    gap_floor : float, optional
        An energy the relative gap is also measured against (0: none): a caller that
        solves for one step's increment gives the energy of the pile it adds to, so that
        the answer's accuracy is relative to the pile and not to the step.
    factorization : {"auto", "cholmod", "cvxopt", "sksparse", "superlu"}, optional
        Sparse factorisation of H.  "auto" takes CHOLMOD when available.
    step_fraction : float, optional
        Fraction of the step to the cone boundary taken.
    correctors : int, optional
        Extra correctors per iteration (each one more solve with the same factorisation):
        the second-order term is recomputed from the corrected direction and kept while it
        lengthens the step.  2 saves about a fifth of the iterations on the disk benchmark.
    centrality : int, optional
        Centrality correctors per iteration (Gondzio): the complementarity of a trial
        step 1.5 times longer is aimed, eigenvalue by eigenvalue of each cone, at the
        band ``[0.1, 10] sigma mu``; each is one more solve with the same factorisation,
        kept while it lengthens the step.  Fewer iterations, about the same time per
        step (``benchmarks/bench_conic.py``).
    refine_below : float, optional
        Iterative refinement of the Newton steps is switched on when, with the relative gap
        below this, the dual or primal residual above ``tol`` stops decreasing.
    gap_factor : float, optional
        The gap criterion is ``gap_factor * tol``.
    verbose : bool, optional
        Log one line per iteration (logger ``femsand.solvers.ipm``, level INFO).

    Returns
    -------
    ProjectionSolution
        ``x``, ``lam`` (shape (T, 2), ``M x - b + G_x^T A lam_x + G_y^T A lam_y = 0``),
        ``iterations``, ``linear_solves`` (factorisations of H; ``residuals["solves"]``
        counts the triangular solves), ``residuals`` (``primal``, ``dual``, ``gap`` as used for
        stopping, the problem-level ``stationarity``, ``slope_violation``,
        ``complementarity``, the factorisation ``backend`` and timings) and ``state``
        (``x``, ``s``, ``z``, ``backend``, ``history`` of the residuals, ``cache``: the
        pattern and symbolic factorisation, reused when ``state`` is passed as ``warm``, and
        the stored iterates ``warm_levels``, ``warm_x``, ``warm_z`` of the next warm start).
        ``residuals["warm_start"]`` says how it started (``"cold"``, ``"x"``, ``"shift"``,
        ``"iterate"`` or ``"given"``) and ``residuals["warm_level"]`` the level of the stored
        iterate (NaN otherwise).

    Raises
    ------
    ConvergenceError
        If the tolerance is not reached within ``max_iter`` iterations or the iteration
        breaks down numerically.

    Notes
    -----
    The multiplier ``lam`` is not unique in general (there are about twice as many triangles
    as nodes); ``G^T A lam = b - M x`` is.  Interior-point methods tend to the analytic centre
    of the optimal multiplier set, so two of them agree on ``lam`` only as both tolerances go
    to zero.
    """
    check_problem(problem)
    t_start = time.perf_counter()
    n, T = problem.n, problem.ntri
    area, kk, M, b = problem.area, problem.k, problem.M, problem.b
    if not np.any(b) and np.all(np.hypot(problem.c[:, 0], problem.c[:, 1]) <= kk):
        # nothing to move and x = 0 admissible: it is the minimiser (no relative gap exists)
        x0, lam0 = np.zeros(n), np.zeros((T, 2))
        res = {
            "primal": 0.0,
            "dual": 0.0,
            "gap": 0.0,
            "status": "solved",
            "backend": "none",
            "solves": 0,
            "time": time.perf_counter() - t_start,
        }
        res.update(kkt_residuals(problem, x0, lam0))
        return ProjectionSolution(
            x=x0,
            lam=lam0,
            iterations=0,
            linear_solves=0,
            residuals=res,
            state={"x": x0, "backend": "none"},
        )
    t0 = time.perf_counter()
    cache = NewtonCache.reuse(problem, warm, factorization)
    fac = cache.fac
    fac.reset_timers()
    cmap = ConeMap(problem)
    h = cmap.h
    newton = _Newton(problem, cmap, cache)
    t_setup = time.perf_counter() - t0

    # ---- starting point ------------------------------------------------------------
    x = s = z = None
    warm_level, how = np.nan, "cold"
    if start is not None:
        x, s, z = (np.array(v, dtype=float) for v in start)
        if x.shape != (n,) or s.shape != (3, T) or z.shape != (3, T):
            raise ValueError("start needs x of shape (n,) and s, z of shape (3, T)")
        if not (np.all(s[0] > np.hypot(s[1], s[2])) and np.all(z[0] > np.hypot(z[1], z[2]))):
            raise ValueError("start: s and z must lie strictly inside their cones")
        how = "given"
    elif warm_start == "iterate":
        start = _warm_point(
            warm_state(warm), problem, cmap, newton, warm_kappa, warm_shift, warm_shift_max
        )
        if start is not None:
            how, warm_level, x, s, z = start
            if verbose:
                log.info("ipm warm start: %s (level %.0e)", how, warm_level)
    elif warm_start:
        wx_ = warm_state(warm).get("x")
        if wx_ is not None and np.shape(wx_) == (n,):
            x = np.array(wx_, dtype=float)
            how = "x"
    if x is None:
        # x = 0: the support itself where c = 0.  (A least-squares start, (M + A^T A) x =
        # b + A^T h, was measured worse: a point load gives it a spike that costs ~5 extra
        # iterations, more on finer meshes.)
        x = np.zeros(n)
    if s is None:
        s = h - cmap.apply(x)
        # shift s into the cone where needed, on each triangle's own scale area*k
        s[0] = np.maximum(s[0], np.hypot(s[1], s[2]) + 0.5 * h[0])
    if z is None:
        # z = zeta e, zeta the expected multiplier size: load to move / domain diameter
        zeta = np.abs(b - M @ x).sum() / np.sqrt(area.sum())
        if not np.isfinite(zeta) or zeta <= 0:
            zeta = 1.0
        z = np.zeros((3, T))
        z[0] = zeta
    # iterates stored for the next solve's warm start: the first one below each level
    to_store = sorted(map(float, warm_levels), reverse=True) if warm_start == "iterate" else []
    stored_levels: list[float] = []
    stored_x: np.ndarray | None = None
    stored_z: np.ndarray | None = None

    iters = 0
    refine = 0
    hist = []
    status = "max_iter"
    pres = dres = gap_rel = np.inf
    while True:
        Mx = M @ x
        rx = cmap.transpose(z)
        rx += Mx
        rx -= b
        rz = cmap.apply(x)
        rz += s
        rz -= h
        gap = float(np.vdot(s, z))
        pres = np.linalg.norm(rz) / newton.nh
        dres = np.linalg.norm(rx) / max(newton.nb, float(np.linalg.norm(Mx)))
        # the flux's work sum_T A_T k_T |lam_T| scales the gap too: a step whose answer
        # barely moves (a full pile passing all its sand on) has x = 0
        work = float(h[0] @ z[0])
        gap_rel = gap / max(abs(float(x @ Mx)), abs(float(b @ x)), work, gap_floor, 1e-300)
        hist.append((pres, dres, gap_rel))
        while to_store and iters > 0 and max(gap_rel, dres, pres) <= to_store[0]:
            if stored_x is None:  # one block for all levels (8 n + 24 T bytes per level)
                nl = len(to_store)
                stored_x, stored_z = np.empty((nl, n)), np.empty((nl, 3, T))
            assert stored_z is not None  # allocated together with stored_x
            i = len(stored_levels)
            stored_levels.append(to_store.pop(0))
            stored_x[i] = x
            stored_z[i] = z
        if verbose:
            log.info("ipm %3d  pres %.2e  dres %.2e  gap %.2e", iters, pres, dres, gap_rel)
        if pres <= tol and dres <= tol and gap_rel <= gap_factor * tol:
            status = "solved"
            break
        if stop_at is not None and iters > 0 and max(pres, dres, gap_rel) <= stop_at:
            status = "level"
            break
        if not (np.isfinite(pres) and np.isfinite(dres) and np.isfinite(gap_rel)):
            status = "numerical breakdown (non-finite residuals)"
            break
        if iters >= max_iter:
            break
        iters += 1
        mu = gap / T
        with np.errstate(all="ignore"):
            W = NTScaling(s, z)
        lam = W.lam
        if not (np.all(np.isfinite(lam)) and np.all(W.lnrm > 0)):
            status = "numerical breakdown (iterate left the cone interior)"
            break
        try:
            if newton.factor(W):
                refine = 3
        except Exception as exc:
            status = f"factorisation failed ({type(exc).__name__}: {exc})"
            break
        # refine the Newton steps on the full system once the dual (or primal) residual
        # stalls late in the iteration (H is then very ill-conditioned); off otherwise, as
        # each refinement costs a residual evaluation and a solve
        gap_done = gap_rel <= gap_factor * tol
        if not refine and gap_rel < refine_below and len(hist) > 1:
            (pp, dp, _), (pc, dc, _) = hist[-2], hist[-1]
            # a residual that stops decreasing (or grows) late signals inaccurate solves
            stalled = (dc > 1e-3 * tol and dc > 0.2 * dp) or (pc > 1e-3 * tol and pc > 0.2 * pp)
            refine = 2 if (stalled or gap_done) else 0

        ll = jprod(lam, lam)
        # predictor (affine scaling) step
        newton.set_residuals(rx, rz)
        dxa, dsa, dza = newton.direction(-ll)
        aa = min(1.0, W.max_step(dsa, dza))
        # Mehrotra centring from the predicted complementarity
        # (lam + aa dsa)^T (lam + aa dza), expanded to avoid two temporaries of shape (3, T)
        ga = float(
            np.vdot(lam, lam)
            + aa * (np.vdot(lam, dza) + np.vdot(dsa, lam))
            + aa * aa * np.vdot(dsa, dza)
        )
        sigma = min(1.0, max(0.0, ga / max(gap, 1e-300))) ** 3
        if gap_done:
            # gap already small enough, residuals not: keep mu (pure centring) so that the
            # iterates do not run into the cone boundary at rounding level
            sigma = 1.0
        rc = jprod(dsa, dza)
        rc += ll
        np.negative(rc, out=rc)
        rc[0] += sigma * mu
        del dxa, dsa, dza
        step = newton.direction(rc)
        if not all(np.all(np.isfinite(d)) for d in step):
            status = "numerical breakdown (non-finite Newton step)"
            break
        amax = W.max_step(step[1], step[2])
        step, amax, rc = _mehrotra_correctors(
            newton, ll, sigma * mu, step, amax, rc, correctors, step_fraction
        )
        step, amax, rc = _centrality_correctors(
            newton, sigma * mu, step, amax, rc, centrality, step_fraction
        )
        if refine:
            # only the direction actually taken is refined
            step = newton.refined(-rx, -rz, rc, step, refine)
            amax = W.max_step(step[1], step[2])
        alpha = min(1.0, step_fraction * amax)
        if verbose:
            log.info("      alpha_aff %.3f sigma %.2e alpha %.3f", aa, sigma, alpha)
        dx, dst, dzt = step
        del step
        x = x + alpha * dx
        del dx
        ds = W.w(dst)
        del dst
        ds *= alpha
        s += ds
        del ds
        dz = W.winv(dzt)
        del dzt
        dz *= alpha
        z += dz
        # nothing of this iteration outlives it: on 1M triangles each (3, T) array is
        # 26 MB, and the next scaling is built before the next factorisation
        del dz, W, lam, ll, rc
        newton.release()

    lam_out = -z[1:].T.copy()
    elapsed = time.perf_counter() - t_start
    residuals = {
        "primal": float(pres),
        "dual": float(dres),
        "gap": float(gap_rel),
        "backend": fac.backend,
        "binding": fac.binding,
        "solves": newton.solves,
        "time": elapsed,
        "time_factor": fac.time_factor,
        "time_solve": fac.time_solve,
        "time_assemble": newton.t_assemble,
        "time_setup": t_setup,
        "status": status,
        "warm_start": how,
        "warm_level": float(warm_level),
    }
    if np.all(np.isfinite(x)) and np.all(np.isfinite(lam_out)):
        residuals.update(kkt_residuals(problem, x, lam_out))
    if status not in ("solved", "level"):
        worst = float(max(pres, dres, gap_rel))
        raise ConvergenceError(
            f"interior-point method stopped ({status}) after {iters} iterations: primal "
            f"{pres:.2e}, dual {dres:.2e}, gap {gap_rel:.2e} (tol {tol:.1e})",
            residual=worst,
            iterations=iters,
        )
    return ProjectionSolution(
        x=x,
        lam=lam_out,
        iterations=iters,
        linear_solves=newton.factorizations,
        residuals=residuals,
        state={
            "x": x,
            "s": s.T.copy(),
            "z": z.T.copy(),
            "backend": fac.backend,
            "history": hist,
            "cache": cache,
            **_pack_iterates(stored_levels, stored_x, stored_z),
        },
    )


def warm_point(
    problem: ProjectionProblem,
    warm,
    *,
    warm_kappa: float = 3.0,
    warm_shift: float = 1e-2,
    warm_shift_max: float = 0.1,
):
    """The start :func:`solve_ipm` takes with ``warm_start="iterate"`` (same parameters).

    Returns
    -------
    tuple or None
        ``(how, level, x, s, z)``: ``how`` is ``"iterate"`` (``level`` the stored
        iterate's) or ``"shift"`` (``level`` NaN), ``s`` and ``z`` of shape (3, T), to be
        passed on as ``start=(x, s, z)``; None where the cold start would be taken.
    """

    class _Scale:
        nb = max(float(np.linalg.norm(problem.b)), 1e-300)

    return _warm_point(
        warm_state(warm), problem, ConeMap(problem), _Scale, warm_kappa, warm_shift, warm_shift_max
    )


def _pushed_in(problem, cmap: ConeMap, x, z, shift: float):
    """``(s, z)`` of the point ``x``, ``z`` pushed into the cones: ``s = h - A x`` and
    ``z`` (shape (3, T), modified in place) with their scalar parts raised to
    ``max(v0, |v1|) + shift`` times the cold start's scale (``area k`` for ``s``,
    ``zeta = |b|_1 / |Omega|^(1/2)`` for ``z``), and by 1e-12 of their vector parts
    (so that they lie strictly inside whatever the scales); raising ``z0`` leaves
    ``A^T z`` unchanged."""
    h = cmap.h
    s = h - cmap.apply(x)
    r = np.hypot(s[1], s[2])
    s[0] = np.maximum(s[0], r) + shift * h[0] + 1e-12 * r
    zeta = np.abs(problem.b).sum() / np.sqrt(problem.area.sum())
    # the relative floor keeps z inside where the load is round-off next to the multiplier
    r = np.hypot(z[1], z[2])
    z[0] = np.maximum(z[0], r) + shift * (zeta if zeta > 0 else 1.0) + 1e-12 * r
    return s, z


def shifted_start(problem: ProjectionProblem, x, lam, shift: float = 0.1) -> tuple:
    """A start for :func:`solve_ipm` (``start=``) from a surface and a multiplier
    computed on other free nodes or triangles, e.g. the previous step on another
    active region: ``x`` and ``z = (|lam|, -lam)`` pushed into the cones by ``shift``
    times the cold start's scale.

    Parameters
    ----------
    problem : ProjectionProblem
        The problem to start.
    x : ndarray (n,)
        Heights of its free nodes (the previous surface there).
    lam : ndarray (T, 2)
        Multiplier of its triangles (the previous step's; zero where it had none).
    shift : float, optional
        On growth runs of a young pile on the open disc, steps on the active region
        (8k / 18k triangles, 10 steps): 122 / 138 iterations from the cold start,
        100 / 105 with 0.1, 99 / 107 with 0.03, 103 / 116 with 0.01, 103 / 114 with
        0.3, 116 / 124 with 1.

    Returns
    -------
    tuple
        ``(x, s, z)``, ``s`` and ``z`` of shape (3, T) strictly inside their cones.
    """
    x = np.array(x, dtype=float)
    lam = np.asarray(lam, dtype=float)
    if x.shape != (problem.n,) or lam.shape != (problem.ntri, 2):
        raise ValueError("shifted_start needs x of shape (n,) and lam of shape (T, 2)")
    z = np.empty((3, problem.ntri))
    z[1:] = -lam.T
    z[0] = 0.0
    s, z = _pushed_in(problem, ConeMap(problem), x, z, shift)
    return x, s, z


def _pack_iterates(levels, xs, zs) -> dict:
    """The stored iterates as arrays (so that a checkpoint keeps them)."""
    if not levels:
        return {}
    k = len(levels)
    return {"warm_levels": np.array(levels), "warm_x": xs[:k], "warm_z": zs[:k]}


class _NormOfB(Protocol):
    """What :func:`_warm_point` reads of its ``newton``: ``nb``, the norm of ``b``."""

    nb: float


def _warm_point(wst: dict, problem, cmap: ConeMap, newton: _NormOfB, kappa, shift, shift_max):
    """The warm start ``(how, level, x, s, z)`` from the previous solve's state, or None
    (cold start).

    Candidates, in this order: a stored iterate of level below ``shift`` whose dual residual
    for ``problem`` is below ``kappa * level`` (the most advanced first); the previous
    solution with its cones pushed into the interior by ``shift`` times the cold start's
    scale (``"shift"``), if its dual residual is below ``shift_max`` and at most 1 % of its
    scaled eigenvalues are off-centre (``lambda_i^2 < 0.01 mu``: many nearly degenerate
    cones, critical slope with almost no flux, make it a poor start); a stored iterate of
    level ``shift`` or above.  The cone data (``h``) are the same between the steps of a
    run, so ``s = h - A x`` is the previous slack; it is checked to be interior all the same
    (then it is a valid start for any problem on the same mesh, only maybe a poor one).
    """
    n, T = problem.n, problem.ntri
    M, b, h = problem.M, problem.b, cmap.h
    # walls only (no Dirichlet node): the constants are feasible directions (G 1 = 0); the
    # start is moved along them to the exact minimiser, so that its dual residual, and with
    # it the volume drift of the answer, has no constant part
    one = np.ones(n)
    gscale = max(
        np.abs(problem.Gx.data).max(initial=0.0), np.abs(problem.Gy.data).max(initial=0.0), 1e-300
    )
    const_free = bool(
        np.abs(problem.Gx @ one).max(initial=0.0) <= 1e-12 * gscale
        and np.abs(problem.Gy @ one).max(initial=0.0) <= 1e-12 * gscale
    )
    m1 = float(one @ (M @ one))

    def prepared(x, z):
        x = np.array(x, dtype=float)
        if const_free and m1 > 0:
            x -= float(one @ (M @ x - b)) / m1
        Mx = M @ x
        dres = np.linalg.norm(Mx - b + cmap.transpose(z)) / max(newton.nb, np.linalg.norm(Mx))
        return x, dres

    def interior(v):
        return bool(np.all(v[0] > np.hypot(v[1], v[2])))

    stored = []
    levels, xs, zs = wst.get("warm_levels"), wst.get("warm_x"), wst.get("warm_z")
    if levels is not None and xs is not None and zs is not None:
        levels = np.atleast_1d(np.asarray(levels, dtype=float))
        xs, zs = np.asarray(xs), np.asarray(zs)
        if xs.shape == (levels.size, n) and zs.shape == (levels.size, 3, T):
            stored = [(float(levels[i]), xs[i], zs[i]) for i in np.argsort(levels)]

    def from_stored(deep: bool):
        for L, xw, z in stored:  # the most advanced (smallest level) first
            if (L < shift) != deep:
                continue
            x, dres = prepared(xw, z)
            if dres > kappa * L:
                continue
            s = h - cmap.apply(x)
            if interior(s) and interior(z):
                return "iterate", L, x, s, np.array(z, dtype=float)
        return None

    def shifted():
        xp, zp = wst.get("x"), wst.get("z")
        if xp is None or zp is None or np.shape(xp) != (n,) or np.shape(zp) != (T, 3):
            return None
        z = np.array(zp, dtype=float).T.copy()
        x, dres = prepared(xp, z)
        if not dres <= shift_max:
            return None
        s, z = _pushed_in(problem, cmap, x, z, shift)
        with np.errstate(all="ignore"):
            lam = NTScaling(s, z).lam
        mu = float(np.vdot(s, z)) / T
        nl = np.hypot(lam[1], lam[2])
        off = np.count_nonzero((lam[0] - nl) ** 2 < 0.01 * mu) / T
        if not (np.all(np.isfinite(lam)) and off <= 0.01):
            return None
        return "shift", np.nan, x, s, z

    return from_stored(True) or shifted() or from_stored(False)
