r"""ALG2: the augmented-Lagrangian method of Fortin and Glowinski for the projection step.

The constraint ``|G_T x + c_T| <= k_T`` is split off with an auxiliary field ``p``
(one vector per triangle): minimise ``1/2 x^T M x - b^T x + I_K(p)`` subject to
``g(x) = p``, with the augmented Lagrangian

.. math::

    L_r(x, p, \lambda) = \tfrac12 x^T M x - b^T x + \sum_T a_T\left[\lambda_T\cdot(g_T(x) - p_T)
    + \tfrac r2 |g_T(x) - p_T|^2\right].

One iteration (with over-relaxation ``alpha``, as in ADMM):

1. ``(M + r K) x = b - G^T A (lambda - r (p - c))`` (``K = G^T A G``; the matrix is
   fixed, so it is factorised or given an AMG hierarchy once and reused);
2. ``p = proj_disc(k)(alpha g(x) + (1 - alpha) p + lambda / r)`` per triangle;
3. ``lambda += r (alpha g(x) + (1 - alpha) p_old - p)``.

At convergence ``lambda`` is the multiplier of :mod:`femsand.solvers.projection`.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from femsand.errors import ConvergenceError
from femsand.solvers.linalg import SPDSolver
from femsand.solvers.projection import ProjectionProblem, ProjectionSolution

__all__ = ["project_discs", "default_penalty", "solve_alg2"]


def project_discs(v: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Project each row of ``v`` (T, 2) onto the disc of radius ``k_T``."""
    norm = np.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2)
    scale = np.minimum(1.0, k / np.maximum(norm, 1e-300))
    return v * scale[:, None]


def default_penalty(problem: ProjectionProblem) -> float:
    """``r = 8 h sqrt(|Omega|)``, ``h`` the mean edge length.

    ``r`` has the units of an area (``M`` against ``r K``).  On the cone test
    (benchmarks/bench_vi_step.py) the iteration count is flat within 20% for r within
    a factor 2 of this value, and the best fixed r halved with h: 0.58 at h = 0.039
    and 0.3 at h = 0.02 on the unit disk (3.6e3 and 6e3 iterations at tol 1e-6).
    """
    h = float(np.sqrt(4.0 * problem.area.mean() / np.sqrt(3.0)))
    return 8.0 * h * float(np.sqrt(problem.area.sum()))


def solve_alg2(
    problem: ProjectionProblem,
    *,
    tol: float = 1e-8,
    max_iter: int = 50_000,
    r: float | None = None,
    alpha: float = 1.7,
    linear: str = "auto",
    warm: dict | None = None,
) -> ProjectionSolution:
    r"""Solve the projection problem with ALG2.

    Parameters
    ----------
    problem : ProjectionProblem
    tol : float
        Stop when the primal residual :math:`\|g(x) - p\|_A / \|k\|_A` and the dual
        residual :math:`\|p - p_{old}\|_A / \|k\|_A` are both below ``tol``.
    max_iter : int
        Iteration limit; reaching it raises :class:`ConvergenceError`.
    r : float, optional
        Penalty; default :func:`default_penalty`.
    alpha : float
        Over-relaxation in (0, 2).
    linear : {"auto", "direct", "amg"}
        Linear solver for ``M + r K`` (see :class:`~femsand.solvers.linalg.SPDSolver`).
    warm : dict, optional
        ``state`` of the previous step's solution: warm start of ``x, p, lambda`` and
        the reused factorisation / AMG hierarchy.
    """
    if not 0.0 < alpha < 2.0:
        raise ValueError(f"ALG2 over-relaxation alpha must be in (0, 2), got {alpha}")
    r = default_penalty(problem) if r is None else float(r)
    if r <= 0:
        raise ValueError(f"ALG2 penalty r must be > 0, got {r}")
    warm = warm or {}
    key = (id(problem.M), id(problem.Gx), r, linear)
    lin = warm.get("linear_solver")
    if lin is None or warm.get("linear_key") != key:
        A = sp.diags(problem.area)
        K = problem.Gx.T @ A @ problem.Gx + problem.Gy.T @ A @ problem.Gy
        lin = SPDSolver(problem.M + r * K, method=linear, rtol=min(1e-10, 1e-2 * tol))
    solves0 = lin.solves
    a = problem.area[:, None]
    k = problem.k
    knorm = np.sqrt(np.sum(problem.area * k**2))
    x = warm.get("x")
    x = np.zeros(problem.n) if x is None or x.shape != (problem.n,) else x.copy()
    p = warm.get("p")
    lam = warm.get("lam")
    # a warm state without lam (it holds both p and lam, or neither) starts cold too
    if p is None or lam is None or p.shape != (problem.ntri, 2):
        p = project_discs(problem.gradients(x), k)
        lam = np.zeros((problem.ntri, 2))
    c = problem.c
    GxT, GyT = problem.Gx.T.tocsr(), problem.Gy.T.tocsr()
    primal = dual = np.inf
    for it in range(1, max_iter + 1):  # noqa: B007 (it is the count reported)
        y = a * (lam - r * (p - c))
        x = lin.solve(problem.b - GxT @ y[:, 0] - GyT @ y[:, 1], x0=x)
        g = problem.gradients(x)
        # the multiplier this x is stationary for: M x - b + G^T A (lam + r (g - p)) = 0
        # up to the linear solve (the reactions, hence the volume balance, are exact)
        lam_stat = lam + r * (g - p)
        ghat = alpha * g + (1.0 - alpha) * p
        p_old = p
        p = project_discs(ghat + lam / r, k)
        lam = lam + r * (ghat - p)
        primal = np.sqrt(np.sum(a * (g - p) ** 2)) / knorm
        dual = np.sqrt(np.sum(a * (p - p_old) ** 2)) / knorm
        if primal < tol and dual < tol:
            break
    else:
        raise ConvergenceError(
            f"ALG2 did not converge in {max_iter} iterations: primal residual {primal:.3e}, "
            f"dual residual {dual:.3e} (tolerance {tol:.1e})",
            residual=max(primal, dual),
            iterations=max_iter,
        )
    state = dict(x=x, p=p, lam=lam, linear_solver=lin, linear_key=key)
    return ProjectionSolution(
        x=x,
        lam=lam_stat,
        iterations=it,
        linear_solves=lin.solves - solves0,
        residuals=dict(primal=primal, dual=dual),
        state=state,
    )
