r"""Augmented Lagrangian with a globalised semismooth Newton inner solver.

For a multiplier estimate ``lam`` (one 2-vector per triangle) and a penalty ``r`` the
projection step of :mod:`femsand.solvers.projection` is relaxed to the minimisation of

.. math::

    L_r(x; \lambda) = \tfrac12 x^T M x - b^T x + \sum_T a_T \Big[\tfrac r2
    \,\big|y_T - P_T(y_T)\big|^2 - \tfrac{|\lambda_T|^2}{2r}\Big],
    \qquad y_T = g_T(x) + \lambda_T / r,

``P_T`` the projection onto the disc of radius ``k_T``.  ``L_r`` is convex and
continuously differentiable with gradient ``M x - b + G^T A psi``,
``psi_T = r (y_T - P_T(y_T))``; the multiplier update is ``lam <- psi``.  A fixed point
(zero gradient, ``g_T = P_T(y_T)``) is a KKT point of the projection step with multiplier
``psi``.

The inner minimisation is a semismooth Newton method: the generalised Hessian

.. math::

    H = M + r \sum_T a_T\, G_T^T D_T G_T,\qquad
    D_T = \begin{cases} (1 - \rho_T) I + \rho_T \hat y_T \hat y_T^T, & \rho_T = k_T/|y_T| < 1\\
    0 & |y_T| \le k_T \end{cases}

is SPD (``M`` is), so every direction is a descent direction; the step length is an
exact line search on the convex one-dimensional function ``L_r(x + alpha d)`` (a few
vectorised evaluations per step), which keeps the Newton steps from overshooting where
``D`` jumps at the moving pile front.  ``H`` has the sparsity pattern of the interior
point's Newton matrix: it is assembled into the same fixed pattern and factorised with
CHOLMOD (symbolic analysis reused) or SuperLU.

Warm starts are natural here (unlike for the interior point): the previous step's surface
and multiplier are the starting point on a growth run.  The penalty, however, restarts
from :func:`default_al_penalty` at every step and follows its own path (raised tenfold
whenever a multiplier update fails to reduce the constraint residual fourfold): carried
over from the previous step, the large penalty reached there made the next step's line
searches stall (150-250 Newton steps per step at 16k triangles, against 25-35).

Measured (cone growth on the open disc, steps compared with :func:`femsand.solvers.ipm.solve_ipm`
at ``tol=1e-10``, error ``max|h - h_ipm| / max h_ipm``, default ``tol=1e-8``): 40-98 Newton
steps (factorisations) per step at 4k triangles, 25-35 at 16k after a first step of 115,
73-92 at 65k (first step 275), against 12-17 for the interior point; 2-4x its time; error
7.5e-7, 1.2e-6 and 6.3e-6.  On the walled bin it needs 80-160 Newton steps per step.  The
error in ``x`` is 100 to 1000 times the stopping tolerance, and ``tol=1e-9`` is often not
reached.  Two mechanisms limit it: (1) within one penalty problem the moving pile front
(triangles inactive in the Newton model that become steep) cuts the line search to
``alpha`` ~ 0.05-0.2 for tens of steps, a few triangles joining the active set per step
(full semismooth Newton steps, without line search, diverge); (2) the multiplier updates
converge sublinearly (the dual is degenerate, about two triangles per node, and the cones
are not polyhedral).  Variants tried and rejected: smoothing ``s_eps(|y| - k)^2`` with eps-
and r-continuation (removes (1) at eps ~ 1e-2 k, but every later decrease of eps or increase
of r again cuts the steps to ``alpha`` ~ 1e-3); an equality active-set polish with frozen
normals (diverges when the front is wrong); a primal log-barrier path following (about 30
Newton steps per step on the disc, but it jams at the fraction-to-boundary rule and breaks
down on the walled bin).  The interior point remains the recommended projection solver.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import scipy.sparse as sp

from femsand.errors import ConvergenceError
from femsand.solvers.newton import NewtonCache
from femsand.solvers.projection import (
    ProjectionProblem,
    ProjectionSolution,
    check_problem,
    kkt_residuals,
    warm_state,
)

log = logging.getLogger(__name__)

__all__ = ["solve_al", "default_al_penalty"]


def default_al_penalty(problem: ProjectionProblem, scale: float = 1.0) -> float:
    """Penalty ``r = scale * mean(diag M) / mean(diag G^T A G)``.

    With this ``r`` the penalty term ``r G^T A G`` and the mass matrix weigh the same on
    average, independently of the mesh size and the units of ``x``.
    """
    A = problem.area
    dK = (
        sp.csr_matrix(problem.Gx).multiply(problem.Gx).T @ A
        + sp.csr_matrix(problem.Gy).multiply(problem.Gy).T @ A
    )
    dM = problem.M.diagonal()
    return float(scale * dM.mean() / max(dK.mean(), 1e-300))


class _Penalised:
    """The disc-constraint part of ``L_r`` along a line, vectorised over triangles."""

    def __init__(self, k, area, r):
        self.k, self.area, self.r = k, area, r

    def psi(self, yx, yy):
        """``psi = r (y - P(y))`` and ``|y|``."""
        ny = np.hypot(yx, yy)
        f = self.r * np.maximum(0.0, 1.0 - self.k / np.maximum(ny, 1e-300))
        return f * yx, f * yy, ny

    def hessian_blocks(self, yx, yy, ny):
        """Coefficients ``r a_T D_T`` (00, 01, 11) of the generalised Hessian."""
        act = ny > self.k
        rho = np.where(act, self.k / np.maximum(ny, 1e-300), 1.0)
        ux, uy = yx / np.maximum(ny, 1e-300), yy / np.maximum(ny, 1e-300)
        c = np.where(act, self.r * self.area, 0.0)
        return (
            c * (1.0 - rho + rho * ux * ux),
            c * (rho * ux * uy),
            c * (1.0 - rho + rho * uy * uy),
        )

    def curvature(self, yx, yy, ny, dx, dy):
        """``sum_T a_T r d_T^T D_T d_T`` along the direction ``d`` (gradient change)."""
        act = ny > self.k
        if not np.any(act):
            return 0.0
        yx, yy, ny, dx, dy = yx[act], yy[act], ny[act], dx[act], dy[act]
        rho = self.k[act] / ny
        proj = (yx * dx + yy * dy) / ny
        quad = (1.0 - rho) * (dx * dx + dy * dy) + rho * proj * proj
        return float(self.r * np.sum(self.area[act] * quad))


def _line_search(pen, y0x, y0y, gdx, gdy, c1, c2, max_eval=30, rtol=1e-2):
    """Minimise the convex ``phi(alpha) = L_r(x + alpha d)``; return (alpha, evaluations).

    ``phi'(alpha) = c1 + alpha c2 + sum_T a_T psi_T(alpha) . (G d)_T`` with
    ``c1 = d^T (M x - b)``, ``c2 = d^T M d``.  Safeguarded Newton on ``phi'`` (monotone)
    from ``alpha = 1``, bracketing from ``alpha = 0`` where ``phi' < 0``; stops at
    ``|phi'(alpha)| <= rtol |phi'(0)|``.
    """
    A = pen.area

    def dphi(a):
        yx, yy = y0x + a * gdx, y0y + a * gdy
        px, py, ny = pen.psi(yx, yy)
        return c1 + a * c2 + float(np.sum(A * (px * gdx + py * gdy))), (yx, yy, ny)

    d0, _ = dphi(0.0)
    if d0 >= 0.0:
        return 0.0, 1
    lo, hi = 0.0, np.inf
    a, n = 1.0, 1
    while True:
        d, (yx, yy, ny) = dphi(a)
        if abs(d) <= rtol * abs(d0) or n >= max_eval:
            return a, n
        if d < 0.0:
            lo = a
        else:
            hi = a
        curv = c2 + pen.curvature(yx, yy, ny, gdx, gdy)
        a_new = a - d / curv if curv > 0 else np.nan
        if not (lo < a_new < hi):
            a_new = 0.5 * (lo + hi) if np.isfinite(hi) else 2.0 * a
        a = a_new
        n += 1


def solve_al(
    problem: ProjectionProblem,
    *,
    tol: float = 1e-8,
    max_iter: int = 500,
    penalty: float | None = None,
    warm=None,
    factorization: str = "auto",
    inner_ratio: float = 0.1,
    penalty_growth: float = 10.0,
    verbose: bool = False,
) -> ProjectionSolution:
    r"""Solve the projection step by an augmented Lagrangian with semismooth Newton steps.

    Minimises :math:`\tfrac12 x^T M x - b^T x` subject to :math:`|g_T(x)| \le k_T` on every
    triangle (see the module docstring for the augmented Lagrangian ``L_r``, its
    generalised Hessian and the line search).  Each Newton step factorises
    ``H = M + r G^T A D G`` once; the multiplier is updated (``lam <- psi``) whenever the
    inner gradient has dropped below ``inner_ratio`` times the constraint residual.

    Parameters
    ----------
    problem : ProjectionProblem
        The step data (free degrees of freedom only).
    tol : float, optional
        Stop when the relative stationarity residual
        ``|M x - b + G^T A psi| / max(|b|, |M x|)`` and the relative constraint residual
        ``|g - P(g + lam / r)|_A / |k|_A`` are both below ``tol``.  The measured error in
        ``x`` (max-norm, relative) was 100 to 1000 times ``tol`` on the disc benchmark
        (4.6e-4 at ``tol=1e-6``, 2.1e-6 at ``tol=1e-8``); ``tol=1e-9`` may not be reached
        (see the module docstring).
    max_iter : int, optional
        Maximum number of Newton steps (factorisations).
    penalty : float, optional
        Initial penalty ``r``; default :func:`default_al_penalty`.
    warm : ProjectionSolution or dict, optional
        A previous solution or its ``state``: ``x`` and ``lam`` are the starting point,
        and ``cache`` (same mesh) the sparsity pattern and symbolic factorisation.
        Without ``x`` the start is the unconstrained minimiser ``M^-1 b``.
    factorization : {"auto", "cholmod", "cvxopt", "sksparse", "superlu"}, optional
        Sparse factorisation of ``H``.
    inner_ratio : float, optional
        Multiplier update once ``stationarity <= inner_ratio * constraint residual``.
    penalty_growth : float, optional
        Factor by which ``r`` grows when a multiplier update reduced the constraint
        residual less than fourfold (at most ``1e8`` times the initial ``r``); ``1`` keeps
        ``r`` fixed.
    verbose : bool, optional
        Log one line per Newton step (logger ``femsand.solvers.al``, level INFO).

    Returns
    -------
    ProjectionSolution
        ``x``, ``lam`` (= ``psi``), ``iterations`` (Newton steps), ``linear_solves``
        (factorisations), ``residuals`` (``primal``, ``dual``, ``penalty``,
        ``multiplier_updates``, ``line_search_evaluations``, the problem-level
        ``stationarity``, ``slope_violation``, ``complementarity`` and timings) and
        ``state`` (``x``, ``lam``, ``cache``).

    Raises
    ------
    ConvergenceError
        If the tolerance is not reached within ``max_iter`` Newton steps.
    """
    check_problem(problem)
    t_start = time.perf_counter()
    n, T = problem.n, problem.ntri
    area, kk, M, b = problem.area, problem.k, problem.M, problem.b
    Gx, Gy = problem.Gx, problem.Gy
    GxT, GyT = Gx.T, Gy.T  # views, not copies
    cx, cy = problem.c[:, 0], problem.c[:, 1]

    wstate = warm_state(warm)
    cache = NewtonCache.reuse(problem, warm, factorization)
    fac, asm = cache.fac, cache.asm
    fac.reset_timers()
    t_setup = time.perf_counter() - t_start

    r = float(penalty) if penalty is not None else default_al_penalty(problem)
    if not (np.isfinite(r) and r > 0):
        raise ValueError(f"augmented-Lagrangian penalty must be > 0, got {r!r}")
    r_max = 1e8 * r if penalty_growth > 1 else r
    x = wstate.get("x")
    cold = x is None or np.shape(x) != (n,)
    if cold:
        # no previous surface: start from the unconstrained minimiser M^-1 b (one solve
        # with the factorisation of H at D = 0, which is M)
        fac.factor(asm.assemble(np.zeros(T), np.zeros(T), np.zeros(T)))
        x = fac.solve(b)
    else:
        x = np.array(x, dtype=float)
    lam = wstate.get("lam")
    if lam is None or np.shape(lam) != (T, 2):
        lam = np.zeros((T, 2))
    lx, ly = np.array(lam[:, 0], dtype=float), np.array(lam[:, 1], dtype=float)

    nb = max(float(np.linalg.norm(b)), 1e-300)
    knorm = max(float(np.sqrt(np.sum(area * kk * kk))), 1e-300)
    pen = _Penalised(kk, area, r)
    iters = updates = nls = 0
    pres_last_update = np.inf
    t_asm = 0.0
    hist = []
    while True:
        gx, gy = Gx @ x + cx, Gy @ x + cy
        yx, yy = gx + lx / r, gy + ly / r
        px, py, ny = pen.psi(yx, yy)
        Mx = M @ x
        grad = Mx - b + GxT @ (area * px) + GyT @ (area * py)
        dres = float(np.linalg.norm(grad)) / max(nb, float(np.linalg.norm(Mx)))
        # g - P(y) = (psi - lam) / r
        pres = float(np.sqrt(np.sum(area * ((px - lx) ** 2 + (py - ly) ** 2)))) / (r * knorm)
        hist.append((pres, dres, r))
        if verbose:
            log.info("al %3d  pres %.2e  dres %.2e  r %.2e", iters, pres, dres, r)
        if dres <= tol and pres <= tol:
            status = "solved"
            break
        if not (np.isfinite(pres) and np.isfinite(dres)):
            status = "numerical breakdown (non-finite residuals)"
            break
        if dres <= max(tol, inner_ratio * pres) and pres > tol:
            # inner problem solved well enough: multiplier update, path following in r
            lx, ly = px, py
            updates += 1
            if pres > 0.25 * pres_last_update and r < r_max:
                r *= penalty_growth
                pen = _Penalised(kk, area, r)
            pres_last_update = pres
            continue
        if iters >= max_iter:
            status = "max_iter"
            break
        iters += 1
        t0 = time.perf_counter()
        H = asm.assemble(*pen.hessian_blocks(yx, yy, ny))
        t_asm += time.perf_counter() - t0
        fac.factor(H)
        d = -fac.solve(grad)
        gdx, gdy = Gx @ d, Gy @ d
        Md = M @ d
        alpha, ne = _line_search(pen, yx, yy, gdx, gdy, float(d @ (Mx - b)), float(d @ Md))
        nls += ne
        if alpha <= 0.0:
            status = "numerical breakdown (no descent along the Newton direction)"
            break
        x = x + alpha * d

    lam_out = np.column_stack((px, py))
    elapsed = time.perf_counter() - t_start
    residuals = {
        "primal": pres,
        "dual": dres,
        "penalty": r,
        "multiplier_updates": updates,
        "line_search_evaluations": nls,
        "status": status,
        "backend": fac.backend,
        "time": elapsed,
        "time_factor": fac.time_factor,
        "time_solve": fac.time_solve,
        "time_assemble": t_asm,
        "time_setup": t_setup,
    }
    if status != "solved":
        raise ConvergenceError(
            f"augmented Lagrangian stopped ({status}) after {iters} Newton steps and "
            f"{updates} multiplier updates: constraint residual {pres:.2e}, stationarity "
            f"{dres:.2e} (tol {tol:.1e}, penalty {r:.2e})",
            residual=max(pres, dres),
            iterations=iters,
        )
    residuals.update(kkt_residuals(problem, x, lam_out))
    return ProjectionSolution(
        x=x,
        lam=lam_out,
        iterations=iters,
        linear_solves=iters + int(cold),
        residuals=residuals,
        state={"x": x, "lam": lam_out, "cache": cache, "backend": fac.backend, "history": hist},
    )
