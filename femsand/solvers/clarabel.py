"""Clarabel backend of the projection step: the generic conic interior-point solver, one
second-order cone per triangle (the independent reference of the structure-exploiting
interior point, :mod:`femsand.solvers.ipm`)."""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp

from femsand.errors import ConvergenceError
from femsand.solvers.projection import (
    ProjectionProblem,
    ProjectionSolution,
    check_problem,
    kkt_residuals,
)

__all__ = ["solve_clarabel"]


def solve_clarabel(
    problem: ProjectionProblem,
    *,
    tol: float = 1e-10,
    max_iter: int = 200,
    warm=None,
    verbose: bool = False,
    settings: dict | None = None,
) -> ProjectionSolution:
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
    settings : dict, optional
        Further Clarabel settings by name (e.g. ``{"equilibrate_enable": False}``).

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
    # Clarabel's gap tests are absolute below objectives of 1: the objective is scaled by
    # |M 1| / |b|_1^2, the inverse energy of the load |b|_1 spread evenly, so that its
    # relative test is one whatever the units and the load
    load = float(np.abs(problem.b).sum())
    beta = float(problem.M.sum()) / load**2 if np.isfinite(load) and load > 0 else 1.0
    P = sp.triu(beta * problem.M, format="csc")
    q = -beta * problem.b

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

    chosen = clarabel.DefaultSettings()
    chosen.verbose = bool(verbose)
    chosen.max_iter = int(max_iter)
    chosen.tol_gap_abs = float(tol)
    chosen.tol_gap_rel = float(tol)
    chosen.tol_feas = float(tol)
    chosen.tol_ktratio = min(1e-6, float(tol) * 1e4)
    for name, value in (settings or {}).items():
        if not hasattr(chosen, name):
            raise ValueError(f"unknown Clarabel setting {name!r}")
        setattr(chosen, name, value)

    t0 = time.perf_counter()
    solver = clarabel.DefaultSolver(P, q, A, h, cones, chosen)
    sol = solver.solve()
    elapsed = time.perf_counter() - t0
    info = solver.get_info()
    status = str(sol.status).split(".")[-1]

    x = np.asarray(sol.x, dtype=float)
    z = np.asarray(sol.z, dtype=float) / beta
    # Clarabel: P x + q + A^T z = 0  =>  M x - b - Gx^T(area z1) - Gy^T(area z2) = 0
    lam = -np.column_stack((z[1::3], z[2::3]))
    residuals: dict[str, Any] = {
        "gap_rel": float(info.gap_rel),
        "gap_abs": float(info.gap_abs),
        "res_primal": float(info.res_primal),
        "res_dual": float(info.res_dual),
        "status": status,
        "time": elapsed,
    }
    if x.shape == (n,) and np.all(np.isfinite(x)):
        residuals.update(kkt_residuals(problem, x, lam))
    iters = int(sol.iterations)
    worst = max(residuals["gap_rel"], residuals["res_primal"], residuals["res_dual"])
    if status == "Solved":
        pass
    elif status == "AlmostSolved":
        warnings.warn(
            f"Clarabel AlmostSolved after {iters} iterations: gap_rel "
            f"{residuals['gap_rel']:.2e}, res_primal {residuals['res_primal']:.2e}, "
            f"res_dual {residuals['res_dual']:.2e} (tol {tol:.1e})",
            RuntimeWarning,
            stacklevel=2,
        )
    else:
        raise ConvergenceError(
            f"Clarabel stopped with status {status} after {iters} iterations: gap_rel "
            f"{residuals['gap_rel']:.2e}, res_primal {residuals['res_primal']:.2e}, "
            f"res_dual {residuals['res_dual']:.2e} (tol {tol:.1e})",
            residual=worst,
            iterations=iters,
        )
    return ProjectionSolution(
        x=x,
        lam=lam,
        iterations=iters,
        linear_solves=iters,
        residuals=residuals,
        state={"backend": "clarabel"},
    )
