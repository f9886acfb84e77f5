"""Conic (interior-point) backends for the projection step.

Both backends solve the discrete projection problem of :mod:`femsand.solvers.projection`

.. math::

    \\min_x \\tfrac12 x^T M x - b^T x
    \\quad\\text{s.t.}\\quad |(G_x x + c_x,\\ G_y x + c_y)_T| \\le k_T\\quad\\forall T,

one 3-dimensional second-order cone per triangle, and return the multiplier ``lam`` of
shape (T, 2) with ``M x - b + G_x^T (A lam_x) + G_y^T (A lam_y) = 0``, ``A = diag(area)``.

* :func:`solve_clarabel` hands the cone program to Clarabel (independent reference).
* :func:`solve_ipm` is a structure-exploiting primal-dual interior-point method
  (Nesterov-Todd scaling, Mehrotra predictor-corrector) that eliminates the cone variables,
  so each Newton step solves one N x N SPD system ``M + G^T A W^-2 A G``; it factorises with
  CHOLMOD (cvxopt, a dependency, or scikit-sparse) when importable and with SciPy otherwise.

Accuracy note: the error in ``x`` behaves like the square root of the duality gap.  With the
defaults (``tol=1e-10``) the IPM drives its relative gap to 1e-11 and was measured within
1e-6 (max-norm, relative to max|x|) of tight references; Clarabel at ``tol=1e-10`` was
measured 1e-6 to 1e-5 off on the same problems (use ``tol=1e-12`` for a reference; it may
end ``AlmostSolved``, which only warns).
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import scipy.sparse as sp

from femsand.errors import ConvergenceError
from femsand.solvers.newton import NewtonCache, cholmod_available
from femsand.solvers.projection import (ProjectionProblem, ProjectionSolution, check_problem, kkt_residuals,
                         warm_state)

__all__ = ["solve_clarabel", "solve_ipm", "cholmod_available"]


# ----------------------------------------------------------------------------------------
# Clarabel
# ----------------------------------------------------------------------------------------

def solve_clarabel(problem: ProjectionProblem, *, tol: float = 1e-10, max_iter: int = 200,
                   warm=None, verbose: bool = False) -> ProjectionSolution:
    """Solve the projection step with the Clarabel conic interior-point solver.

    Solves

    .. math::

        \\min_x \\tfrac12 x^T M x - b^T x \\quad\\text{s.t.}\\quad
        |(G_x x + c_x,\\ G_y x + c_y)_T| \\le k_T \\text{ for every triangle } T

    as a conic program with ``P = M`` and one 3-dimensional second-order cone
    ``(A_T k_T, A_T g_T(x)) in Q^3`` per triangle (rows scaled by the area ``A_T``).

    Parameters
    ----------
    problem : ProjectionProblem
        The step data (free degrees of freedom only).
    tol : float, optional
        Used for Clarabel's ``tol_gap_abs``, ``tol_gap_rel`` and ``tol_feas``.  The error in
        ``x`` behaves like ``sqrt(tol)``: 1e-10 gave 1e-6 to 1e-5 relative on the test
        problems, 1e-12 about 1e-7.
    max_iter : int, optional
        Maximum number of interior-point iterations.
    warm : ignored
        Clarabel has no warm start; accepted for a uniform backend signature.
    verbose : bool, optional
        Print Clarabel's iteration log.

    Returns
    -------
    ProjectionSolution
        ``x``, ``lam`` (shape (T, 2), ``M x - b + G_x^T A lam_x + G_y^T A lam_y = 0``),
        ``iterations``, ``linear_solves`` (= iterations, one KKT factorisation each) and
        ``residuals`` (Clarabel's ``gap_rel``, ``gap_abs``, ``res_primal``, ``res_dual`` and
        the problem-level ``stationarity``, ``slope_violation``, ``complementarity``).

    Raises
    ------
    ConvergenceError
        If Clarabel's status is neither ``Solved`` nor ``AlmostSolved``
        (``AlmostSolved`` only warns).
    """
    import clarabel

    check_problem(problem)
    n, T = problem.n, problem.ntri
    area = problem.area
    P = sp.triu(problem.M, format="csc")
    q = -problem.b

    # Constraint A x + s = h, s in Q^3 per triangle, rows (3T, 3T+1, 3T+2):
    #   s_0 = area k,  s_1 = area (Gx x + cx),  s_2 = area (Gy x + cy)
    Gx = problem.Gx.tocoo()
    Gy = problem.Gy.tocoo()
    rows = np.concatenate((3 * Gx.row + 1, 3 * Gy.row + 2))
    cols = np.concatenate((Gx.col, Gy.col))
    vals = np.concatenate((-area[Gx.row] * Gx.data, -area[Gy.row] * Gy.data))
    A = sp.csc_matrix((vals, (rows, cols)), shape=(3 * T, n))
    h = np.empty(3 * T)
    h[0::3] = area * problem.k
    h[1::3] = area * problem.c[:, 0]
    h[2::3] = area * problem.c[:, 1]
    cones = [clarabel.SecondOrderConeT(3)] * T

    settings = clarabel.DefaultSettings()
    settings.verbose = bool(verbose)
    settings.max_iter = int(max_iter)
    settings.tol_gap_abs = float(tol)
    settings.tol_gap_rel = float(tol)
    settings.tol_feas = float(tol)
    settings.tol_ktratio = min(1e-6, float(tol) * 1e4)

    t0 = time.perf_counter()
    solver = clarabel.DefaultSolver(P, q, A, h, cones, settings)
    sol = solver.solve()
    elapsed = time.perf_counter() - t0
    info = solver.get_info()
    status = str(sol.status).split(".")[-1]

    x = np.asarray(sol.x, dtype=float)
    z = np.asarray(sol.z, dtype=float)
    # Clarabel: P x + q + A^T z = 0  =>  M x - b - Gx^T(area z1) - Gy^T(area z2) = 0
    lam = -np.column_stack((z[1::3], z[2::3]))
    residuals = {"gap_rel": float(info.gap_rel), "gap_abs": float(info.gap_abs),
                 "res_primal": float(info.res_primal), "res_dual": float(info.res_dual),
                 "status": status, "time": elapsed}
    if x.shape == (n,) and np.all(np.isfinite(x)):
        residuals.update(kkt_residuals(problem, x, lam))
    iters = int(sol.iterations)
    worst = max(residuals["gap_rel"], residuals["res_primal"], residuals["res_dual"])
    if status == "Solved":
        pass
    elif status == "AlmostSolved":
        warnings.warn(f"Clarabel AlmostSolved after {iters} iterations: gap_rel "
                      f"{residuals['gap_rel']:.2e}, res_primal {residuals['res_primal']:.2e}, "
                      f"res_dual {residuals['res_dual']:.2e} (tol {tol:.1e})",
                      RuntimeWarning, stacklevel=2)
    else:
        raise ConvergenceError(
            f"Clarabel stopped with status {status} after {iters} iterations: gap_rel "
            f"{residuals['gap_rel']:.2e}, res_primal {residuals['res_primal']:.2e}, "
            f"res_dual {residuals['res_dual']:.2e} (tol {tol:.1e})",
            residual=worst, iterations=iters)
    return ProjectionSolution(x=x, lam=lam, iterations=iters, linear_solves=iters,
                              residuals=residuals, state={"backend": "clarabel"})


# ----------------------------------------------------------------------------------------
# Structure-exploiting interior-point method
# ----------------------------------------------------------------------------------------

# --- second-order cone algebra, vectorised over triangles --------------------------------
# Cone vectors are stored as arrays of shape (3, T): row 0 the scalar part, rows 1-2 the
# vector part, so every operation works on contiguous rows.

def _jnorm(v):
    """sqrt(v0^2 - |v1|^2), computed as sqrt((v0-|v1|)(v0+|v1|)), floored at rounding level."""
    r = np.hypot(v[1], v[2])
    return np.sqrt(np.maximum((v[0] - r) * (v[0] + r), np.maximum(1e-15 * v[0], 1e-150) ** 2))


class _NT:
    """Nesterov-Todd scaling W = eta [[w0, w1^T], [w1, I + w1 w1^T/(1+w0)]] of every cone.

    Also holds lambda = W z = W^-1 s and the quantities of lambda that every step-length
    computation needs.
    """

    def __init__(self, s, z):
        ns, nz = _jnorm(s), _jnorm(z)
        sb = s / ns
        zb = z / nz
        gam2 = 2.0 * np.sqrt(0.5 * (1.0 + sb[0] * zb[0] + sb[1] * zb[1] + sb[2] * zb[2]))
        self.wx = (sb[1] - zb[1]) / gam2
        self.wy = (sb[2] - zb[2]) / gam2
        self.w0 = np.sqrt(1.0 + self.wx * self.wx + self.wy * self.wy)
        self.q = 1.0 / (1.0 + self.w0)
        self.eta = np.sqrt(ns / nz)
        self.ieta = 1.0 / self.eta
        self.lam = self.w(z)                      # lambda = W z = W^-1 s
        self.lnrm = np.sqrt(ns * nz)              # sqrt(lambda^T J lambda)

    def _apply(self, v, sign, scale):
        """``W v`` (sign +1, scale eta) or ``W^-1 v`` (sign -1, scale 1/eta): the inverse
        of the NT scaling is the same matrix with ``w1 -> -w1`` and ``eta -> 1/eta``."""
        d = self.wx * v[1] + self.wy * v[2]
        if sign < 0:
            d = -d
        t = v[0] + d * self.q
        if sign < 0:
            t = -t
        out = np.empty_like(v)
        np.multiply(self.w0, v[0], out=out[0])
        out[0] += d
        np.multiply(t, self.wx, out=out[1])
        out[1] += v[1]
        np.multiply(t, self.wy, out=out[2])
        out[2] += v[2]
        out *= scale
        return out

    def w(self, v):
        return self._apply(v, 1, self.eta)

    def winv(self, v):
        return self._apply(v, -1, self.ieta)

    def winv2(self, v):
        """W^-2 v = eta^-2 (2 (Jw)(Jw)^T - J) v."""
        d = 2.0 * (self.w0 * v[0] - self.wx * v[1] - self.wy * v[2])
        out = np.empty_like(v)
        np.multiply(d, self.w0, out=out[0])
        out[0] -= v[0]
        np.multiply(d, self.wx, out=out[1])
        np.subtract(v[1], out[1], out=out[1])
        np.multiply(d, self.wy, out=out[2])
        np.subtract(v[2], out[2], out=out[2])
        out *= self.ieta
        out *= self.ieta
        return out

    def max_step(self, *ds):
        """Largest alpha with lambda + alpha d in every cone, for each d (inf if none)."""
        # lambda normalised to the unit hyperboloid (computed here, not stored: on 1M
        # triangles every stored per-triangle array costs 9 MB)
        il = 1.0 / self.lnrm
        l0, lx, ly = self.lam[0] * il, self.lam[1] * il, self.lam[2] * il
        ql = 1.0 / (1.0 + l0)
        m = 0.0
        for d in ds:
            # Lorentz boost taking lambda/|lambda|_J to e applied to d: e + alpha rho must
            # stay in the cone, i.e. alpha (|rho_1| - rho_0) <= 1
            dd = lx * d[1] + ly * d[2]
            rho0 = l0 * d[0]
            rho0 -= dd
            t = dd * ql
            t -= d[0]
            r1 = t * lx
            r1 += d[1]
            r2 = t * ly
            r2 += d[2]
            r1 *= r1
            r2 *= r2
            r1 += r2
            np.sqrt(r1, out=r1)
            r1 -= rho0
            r1 *= il
            m = max(m, float(r1.max(initial=0.0)))
        return 1.0 / m if m > 0 else np.inf


def _jprod(u, v):
    """Jordan product u o v = (u^T v, u0 v1 + v0 u1)."""
    out = np.empty_like(u)
    np.multiply(u[0], v[0], out=out[0])
    out[0] += u[1] * v[1]
    out[0] += u[2] * v[2]
    np.multiply(u[0], v[1], out=out[1])
    out[1] += v[0] * u[1]
    np.multiply(u[0], v[2], out=out[2])
    out[2] += v[0] * u[2]
    return out


def _jdiv(lam, r, lnrm):
    """Solve lam o w = r for w (lam in the interior), lnrm = sqrt(lam^T J lam)."""
    out = np.empty_like(r)
    with np.errstate(all="ignore"):
        w0 = (lam[0] * r[0] - lam[1] * r[1] - lam[2] * r[2]) / (lnrm * lnrm)
        il0 = 1.0 / lam[0]
        out[0] = w0
        np.multiply(w0, lam[1], out=out[1])
        np.subtract(r[1], out[1], out=out[1])
        out[1] *= il0
        np.multiply(w0, lam[2], out=out[2])
        np.subtract(r[2], out[2], out=out[2])
        out[2] *= il0
    return out


def solve_ipm(problem: ProjectionProblem, *, tol: float = 1e-10, max_iter: int = 80,
              warm=None, factorization: str = "auto", step_fraction: float = 0.99,
              refine_below: float = 1e-6, gap_factor: float = 0.1,
              correctors: int = 2, centrality: int = 0, warm_start: bool = False,
              verbose: bool = False) -> ProjectionSolution:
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
    a binding (cvxopt or scikit-sparse) imports, SuperLU in symmetric mode otherwise.  When the residuals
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
        ``s^T z / max(|x^T M x|, |b^T x|)`` is below ``gap_factor * tol``.  The error in ``x``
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
        Its ``x`` is the starting point only when ``warm_start=True``: on growth runs the
        previous surface (feasible but on the boundary of many cones) was measured to cost
        4-5 more iterations than the cold start.
    warm_start : bool, optional
        Start from ``warm["x"]`` instead of ``x = 0``.
    factorization : {"auto", "cholmod", "cvxopt", "scikit-sparse", "superlu"}, optional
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
        kept while it lengthens the step.  2 cut the iterations per step by 15-20% on the
        disc (16.2 -> 13.8 at 65k triangles) and the walled bin (32.7 -> 27.0 at 16k).
    refine_below : float, optional
        Iterative refinement of the Newton steps is switched on when, with the relative gap
        below this, the dual or primal residual above ``tol`` stops decreasing.
    gap_factor : float, optional
        The gap criterion is ``gap_factor * tol``.
    verbose : bool, optional
        Print one line per iteration.

    Returns
    -------
    ProjectionSolution
        ``x``, ``lam`` (shape (T, 2), ``M x - b + G_x^T A lam_x + G_y^T A lam_y = 0``),
        ``iterations``, ``linear_solves`` (factorisations of H; ``residuals["solves"]``
        counts the triangular solves), ``residuals`` (``primal``, ``dual``, ``gap`` as used for
        stopping, the problem-level ``stationarity``, ``slope_violation``,
        ``complementarity``, the factorisation ``backend`` and timings) and ``state``
        (``x``, ``s``, ``z``, ``backend``, ``history`` of the residuals, and ``cache``: the
        pattern and symbolic factorisation, reused when ``state`` is passed as ``warm``).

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
        res = {"primal": 0.0, "dual": 0.0, "gap": 0.0, "status": "solved",
               "backend": "none", "solves": 0, "time": time.perf_counter() - t_start}
        res.update(kkt_residuals(problem, x0, lam0))
        return ProjectionSolution(x=x0, lam=lam0, iterations=0, linear_solves=0,
                                  residuals=res, state={"x": x0, "backend": "none"})
    t0 = time.perf_counter()
    cache = NewtonCache.reuse(problem, warm, factorization)
    fac, asm = cache.fac, cache.asm
    # the transposes are views (CSC), not copies: on 1M triangles each copy of the
    # gradient operators costs about 80 MB
    Gx, Gy = problem.Gx, problem.Gy
    GxT, GyT = Gx.T, Gy.T
    fac.time = 0.0
    t_setup = time.perf_counter() - t0
    t_asm = 0.0

    # cone data: s = h - A x with s_T = area_T (k_T, g_T(x)); A has no scalar rows
    h = np.empty((3, T))
    h[0] = area * kk
    h[1] = area * problem.c[:, 0]
    h[2] = area * problem.c[:, 1]
    a2 = area * area

    def A_mul(x):
        out = np.empty((3, T))
        out[0] = 0.0
        np.multiply(Gx @ x, area, out=out[1])
        np.multiply(Gy @ x, area, out=out[2])
        return np.negative(out, out=out)

    def AT_mul(z):
        return -(GxT @ (area * z[1]) + GyT @ (area * z[2]))

    def factor(c, wx, wy):
        nonlocal t_asm
        t0 = time.perf_counter()
        H = asm.assemble(c * (1.0 + 2.0 * wx * wx), c * (2.0 * wx * wy), c * (1.0 + 2.0 * wy * wy))
        t_asm += time.perf_counter() - t0
        fac.factor(H)

    # ---- starting point ------------------------------------------------------------
    nfact = 0
    nsolve = 0
    x = None
    if warm_start:
        wx_ = warm_state(warm).get("x")
        if wx_ is not None and np.shape(wx_) == (n,):
            x = np.array(wx_, dtype=float)
    if x is None:
        # x = 0: the support itself where c = 0.  (A least-squares start, (M + A^T A) x =
        # b + A^T h, was measured worse: a point load gives it a spike that costs ~5 extra
        # iterations, more on finer meshes.)
        x = np.zeros(n)
    s = h - A_mul(x)
    # shift s into the cone where needed, on each triangle's own scale area*k
    s[0] = np.maximum(s[0], np.hypot(s[1], s[2]) + 0.5 * h[0])
    # z = zeta e, zeta the expected multiplier size: load to move / domain diameter
    zeta = np.abs(b - M @ x).sum() / np.sqrt(area.sum())
    if not np.isfinite(zeta) or zeta <= 0:
        zeta = 1.0
    z = np.zeros((3, T))
    z[0] = zeta

    nb = max(np.linalg.norm(b), 1e-300)
    nh = max(np.linalg.norm(h), 1e-300)
    iters = 0
    refine = 0
    hist = []
    status = "max_iter"
    pres = dres = gap_rel = np.inf
    while True:
        Mx = M @ x
        rx = Mx - b + AT_mul(z)
        rz = A_mul(x) + s - h
        gap = float(np.vdot(s, z))
        pres = np.linalg.norm(rz) / nh
        dres = np.linalg.norm(rx) / max(nb, np.linalg.norm(Mx))
        gap_rel = gap / max(abs(float(x @ Mx)), abs(float(b @ x)), 1e-300)
        hist.append((pres, dres, gap_rel))
        if verbose:
            print(f"ipm {iters:3d}  pres {pres:.2e}  dres {dres:.2e}  gap {gap_rel:.2e}")
        if pres <= tol and dres <= tol and gap_rel <= gap_factor * tol:
            status = "solved"
            break
        if not (np.isfinite(pres) and np.isfinite(dres) and np.isfinite(gap_rel)):
            status = "numerical breakdown (non-finite residuals)"
            break
        if iters >= max_iter:
            break
        iters += 1
        mu = gap / T
        with np.errstate(all="ignore"):
            W = _NT(s, z)
        lam, lnrm = W.lam, W.lnrm
        if not (np.all(np.isfinite(lam)) and np.all(lnrm > 0)):
            status = "numerical breakdown (iterate left the cone interior)"
            break
        try:
            factor(a2 * W.ieta * W.ieta, W.wx, W.wy)
        except Exception as exc:  # numerically indefinite at rounding level
            # retry with a tiny diagonal shift; refinement on the full system then
            # corrects the steps for it
            try:
                fac.factor(asm.H, shift=1e-14 * float(np.abs(asm.H.data).max()))
                refine = 3
            except Exception:
                status = f"factorisation failed ({type(exc).__name__}: {exc})"
                break
        nfact += 1
        # refine the Newton steps on the full system once the dual (or primal) residual
        # stalls late in the iteration (H is then very ill-conditioned); off otherwise, as
        # each refinement costs a residual evaluation and a solve
        gap_done = gap_rel <= gap_factor * tol
        if not refine and gap_rel < refine_below and len(hist) > 1:
            (pp, dp, _), (pc, dc, _) = hist[-2], hist[-1]
            # a residual that stops decreasing (or grows) late signals inaccurate solves
            stalled = ((dc > 1e-3 * tol and dc > 0.2 * dp)
                       or (pc > 1e-3 * tol and pc > 0.2 * pp))
            refine = 2 if (stalled or gap_done) else 0

        def reduced(rhs_x, rhs_z, rc):
            # eliminate ds, dz: H dx = rhs_x + A^T W^-1 (W^-1 rhs_z - lam \ rc)
            nonlocal nsolve
            u = _jdiv(lam, rc, lnrm)
            dx = fac.solve(rhs_x + AT_mul(W.winv2(rhs_z) - W.winv(u)))
            nsolve += 1
            dzt = W.winv(A_mul(dx) - rhs_z) + u      # W dz
            return dx, u - dzt, dzt                  # dx, W^-1 ds, W dz

        def refined(rhs_x, rhs_z, rc, dx, dst, dzt):
            # iterative refinement of a reduced solve on the full Newton system
            #   M dx + A^T W^-1 dzt = rhs_x,  A dx + W dst = rhs_z,  lam o (dst + dzt) = rc
            nrc = max(np.linalg.norm(rc), 1e-300)
            best = None
            for it in range(refine + 1):
                e1 = rhs_x - M @ dx - AT_mul(W.winv(dzt))
                e2 = rhs_z - A_mul(dx) - W.w(dst)
                e3 = rc - _jprod(lam, dst + dzt)
                nrm = (np.linalg.norm(e1) / nb + np.linalg.norm(e2) / nh
                       + np.linalg.norm(e3) / nrc)
                if best is not None and nrm >= 0.5 * best[0]:
                    if nrm >= best[0]:
                        dx, dst, dzt = best[1:]
                    break
                best = (nrm, dx, dst, dzt)
                if it == refine or nrm <= 1e-15:
                    break
                cx, cs, cz = reduced(e1, e2, e3)
                del e1, e2, e3
                dx, dst, dzt = dx + cx, dst + cs, dzt + cz
            return dx, dst, dzt

        ll = _jprod(lam, lam)
        # predictor (affine scaling) step
        dxa, dsa, dza = reduced(-rx, -rz, -ll)
        aa = min(1.0, W.max_step(dsa, dza))
        # Mehrotra centring from the predicted complementarity
        ga = float(np.sum(_jprod(lam + aa * dsa, lam + aa * dza)[0]))
        sigma = min(1.0, max(0.0, ga / max(gap, 1e-300))) ** 3
        if gap_done:
            # gap already small enough, residuals not: keep mu (pure centring) so that the
            # iterates do not run into the cone boundary at rounding level
            sigma = 1.0
        rc = -ll - _jprod(dsa, dza)
        rc[0] += sigma * mu
        del dxa, dsa, dza
        dx, dst, dzt = reduced(-rx, -rz, rc)
        if not (np.all(np.isfinite(dx)) and np.all(np.isfinite(dst))
                and np.all(np.isfinite(dzt))):
            status = "numerical breakdown (non-finite Newton step)"
            break
        amax = W.max_step(dst, dzt)
        for _ in range(correctors):
            # extra corrector: second-order term from the corrected direction itself
            if amax >= 1.0 / step_fraction:
                break
            rc2 = -ll - _jprod(dst, dzt)
            rc2[0] += sigma * mu
            d2 = reduced(-rx, -rz, rc2)
            a2max = W.max_step(d2[1], d2[2])
            if not a2max > 1.01 * amax:
                break
            dx, dst, dzt = d2
            amax = a2max
            rc = rc2
        for _ in range(centrality):
            # centrality corrector (Gondzio): aim the complementarity of a longer trial
            # step at the band [0.1, 10] sigma mu, eigenvalue by eigenvalue of each cone
            if amax >= 1.0 / step_fraction:
                break
            at = min(1.0, 1.5 * amax)
            v = _jprod(lam + at * dst, lam + at * dzt)
            nv = np.hypot(v[1], v[2])
            lo, hi = 0.1 * sigma * mu, 10.0 * sigma * mu
            d1 = np.maximum(np.clip(v[0] + nv, lo, hi) - (v[0] + nv), -hi)
            d2 = np.maximum(np.clip(v[0] - nv, lo, hi) - (v[0] - nv), -hi)
            with np.errstate(invalid="ignore", divide="ignore"):
                u1 = np.where(nv > 0, v[1] / nv, 1.0)
                u2 = np.where(nv > 0, v[2] / nv, 0.0)
            half = 0.5 * (d1 - d2)
            corr = np.array((0.5 * (d1 + d2), half * u1, half * u2))
            cx, cs, cz = reduced(np.zeros(n), np.zeros((3, T)), corr)
            a2max = W.max_step(dst + cs, dzt + cz)
            if not a2max > 1.01 * amax:
                break
            dx, dst, dzt = dx + cx, dst + cs, dzt + cz
            amax = a2max
            rc = rc + corr
        if refine:
            # only the direction actually taken is refined
            dx, dst, dzt = refined(-rx, -rz, rc, dx, dst, dzt)
            amax = W.max_step(dst, dzt)
        alpha = min(1.0, step_fraction * amax)
        if verbose:
            print(f"      alpha_aff {aa:.3f} sigma {sigma:.2e} alpha {alpha:.3f}")
        x = x + alpha * dx
        s += alpha * W.w(dst)
        z += alpha * W.winv(dzt)

    lam_out = -z[1:].T.copy()
    elapsed = time.perf_counter() - t_start
    residuals = {"primal": float(pres), "dual": float(dres), "gap": float(gap_rel),
                 "backend": fac.backend, "binding": fac.binding, "solves": nsolve, "time": elapsed,
                 "time_factor": fac.time, "time_assemble": t_asm, "time_setup": t_setup,
                 "status": status}
    if np.all(np.isfinite(x)) and np.all(np.isfinite(lam_out)):
        residuals.update(kkt_residuals(problem, x, lam_out))
    if status != "solved":
        worst = float(max(pres, dres, gap_rel))
        raise ConvergenceError(
            f"interior-point method stopped ({status}) after {iters} iterations: primal "
            f"{pres:.2e}, dual {dres:.2e}, gap {gap_rel:.2e} (tol {tol:.1e})",
            residual=worst, iterations=iters)
    return ProjectionSolution(x=x, lam=lam_out, iterations=iters, linear_solves=nfact,
                              residuals=residuals,
                              state={"x": x, "s": s.T.copy(), "z": z.T.copy(),
                                     "backend": fac.backend, "history": hist,
                                     "cache": cache})
