"""The discrete projection problem solved at every step of the variational model.

On P1 triangles the gradient of a trial surface is constant on each triangle, so the
admissible set ``K_h = {phi : |grad phi| <= k on every triangle, phi = h0 on Gamma1}``
is an intersection of one second-order cone per triangle.  After the Dirichlet nodes
are eliminated (``phi = E x + phi_D``) one implicit Euler step is the problem

.. math::

    \\min_x \\tfrac12 x^T M x - b^T x
    \\quad\\text{s.t.}\\quad |g_T(x)| \\le k_T,\\qquad g_T(x) = (G_x x + c_x,\\ G_y x + c_y)_T .

Its KKT conditions, with one vector multiplier ``lam_T`` per triangle, read

.. math::

    M x - b + G_x^T (A\\,\\lambda_x) + G_y^T (A\\,\\lambda_y) = 0,\\qquad
    \\lambda_T = \\mu_T\\, g_T / |g_T|,\\ \\mu_T \\ge 0,\\ \\mu_T (k_T - |g_T|) = 0,

with ``A = diag(area)``.  In the time step ``lam = -tau q``: the multiplier is the
surface flux of rolling grains.  Every solver backend takes a :class:`ProjectionProblem`
and returns a :class:`ProjectionSolution` in this convention.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

__all__ = [
    "ProjectionProblem",
    "ProjectionSolution",
    "warm_state",
    "kkt_residuals",
    "check_problem",
]


@dataclass
class ProjectionProblem:
    """Data of one projection step (free degrees of freedom only).

    The operators are stored as CSR matrices and the vectors as float arrays, whatever
    was passed.

    Attributes
    ----------
    M : scipy.sparse.csr_matrix, shape (n, n)
        Symmetric positive definite mass matrix on the free nodes.
    b : ndarray, shape (n,)
        Linear term of the objective ``1/2 x^T M x - b^T x``.
    Gx, Gy : scipy.sparse.csr_matrix, shape (T, n)
        Per-triangle gradient components acting on the free nodes.
    c : ndarray, shape (T, 2)
        Gradient contribution of the fixed (Dirichlet) nodes.
    area : ndarray, shape (T,)
        Triangle areas (all positive).
    k : ndarray, shape (T,)
        Largest admissible slope per triangle (all positive).
    coords : ndarray, shape (n, 2), optional
        Coordinates of the free nodes: the factorisation of the Newton matrix orders
        them by nested dissection (:mod:`femsand.solvers.ordering`) on large problems.
    """

    M: sp.csr_matrix
    b: np.ndarray
    Gx: sp.csr_matrix
    Gy: sp.csr_matrix
    c: np.ndarray
    area: np.ndarray
    k: np.ndarray
    coords: np.ndarray | None = None

    def __post_init__(self):
        # one representation for every backend: CSR operators, float arrays (objects
        # already in that form are kept, so a solver's cache recognises them by identity)
        for name in ("M", "Gx", "Gy"):
            A = getattr(self, name)
            if not (sp.issparse(A) and A.format == "csr"):
                setattr(self, name, sp.csr_matrix(A))
        for name in ("b", "c", "area", "k"):
            v = getattr(self, name)
            if not (isinstance(v, np.ndarray) and v.dtype == np.float64):
                setattr(self, name, np.asarray(v, dtype=float))

    @property
    def n(self) -> int:
        return self.M.shape[0]

    @property
    def ntri(self) -> int:
        return self.area.shape[0]

    def gradients(self, x: np.ndarray) -> np.ndarray:
        """Per-triangle gradient ``g_T(x)``, shape (T, 2)."""
        return np.column_stack((self.Gx @ x + self.c[:, 0], self.Gy @ x + self.c[:, 1]))

    def stationarity_residual(self, x: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """``M x - b + G^T A lam``: zero at a KKT point."""
        return (
            self.M @ x
            - self.b
            + self.Gx.T @ (self.area * lam[:, 0])
            + self.Gy.T @ (self.area * lam[:, 1])
        )


def warm_state(warm) -> dict:
    """The solver state of a warm start given as a :class:`ProjectionSolution`, its
    ``state`` dict or ``None`` (then an empty dict)."""
    if isinstance(warm, dict):
        return warm
    state = getattr(warm, "state", None)
    return state if isinstance(state, dict) else {}


@dataclass
class ProjectionSolution:
    """Result of one projection solve.

    Attributes
    ----------
    x : ndarray, shape (n,)
        Minimiser on the free nodes.
    lam : ndarray, shape (T, 2)
        Multiplier per triangle in the convention of :class:`ProjectionProblem`.
    iterations : int
        Outer iterations of the solver.
    linear_solves : int
        Linear systems solved (factorisations or preconditioned Krylov solves).
    residuals : dict
        Final residuals reached (names depend on the solver, all relative).
    state : dict
        Solver state worth reusing as a warm start for the next step.
    """

    x: np.ndarray
    lam: np.ndarray
    iterations: int
    linear_solves: int
    residuals: dict = field(default_factory=dict)
    state: dict = field(default_factory=dict)


def kkt_residuals(problem: ProjectionProblem, x: np.ndarray, lam: np.ndarray) -> dict:
    """Problem-level residuals of a candidate solution, all relative: ``stationarity``
    ``|M x - b + G^T A lam| / max(|b|, |M x|)``, ``slope_violation``
    ``max_T (|g_T| - k_T) / k_T`` (0 if admissible) and ``complementarity``
    ``|sum_T a_T mu_T (k_T - |g_T|)| / sum_T a_T mu_T k_T``."""
    g = problem.gradients(x)
    r = problem.stationarity_residual(x, lam)
    scale = max(float(np.linalg.norm(problem.b)), float(np.linalg.norm(problem.M @ x)), 1e-300)
    gn = np.hypot(g[:, 0], g[:, 1])
    mu = np.hypot(lam[:, 0], lam[:, 1])
    viol = float(np.max((gn - problem.k) / problem.k, initial=0.0))
    # complementarity: area-weighted mu_T (k_T - |g_T|), relative to sum area mu k
    comp_scale = max(float(np.sum(problem.area * mu * problem.k)), 1e-300)
    comp = float(abs(np.sum(problem.area * mu * (problem.k - gn)))) / comp_scale
    return {
        "stationarity": float(np.linalg.norm(r) / scale),
        "slope_violation": max(viol, 0.0),
        "complementarity": comp,
    }


def check_problem(problem: ProjectionProblem) -> None:
    """Raise ``ValueError`` for inconsistent shapes or non-positive areas or slopes."""
    n, T = problem.n, problem.ntri
    if problem.Gx.shape != (T, n) or problem.Gy.shape != (T, n):
        raise ValueError("Gx, Gy must have shape (T, n)")
    if problem.c.shape != (T, 2) or problem.k.shape != (T,) or problem.b.shape != (n,):
        raise ValueError("inconsistent problem shapes")
    if np.any(problem.area <= 0) or np.any(problem.k <= 0):
        raise ValueError("areas and slopes k must be positive")
