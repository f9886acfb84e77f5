"""Conic (interior-point) backends for the projection step.

Both backends solve the discrete projection problem of :mod:`femsand.projection`

.. math::

    \\min_x \\tfrac12 x^T M x - b^T x
    \\quad\\text{s.t.}\\quad |(G_x x + c_x,\\ G_y x + c_y)_T| \\le k_T\\quad\\forall T,

one 3-dimensional second-order cone per triangle, and return the multiplier ``lam`` of
shape (T, 2) with ``M x - b + G_x^T (A lam_x) + G_y^T (A lam_y) = 0``, ``A = diag(area)``.

* :func:`solve_clarabel` hands the cone program to Clarabel (independent reference).
* :func:`solve_ipm` is a structure-exploiting primal-dual interior-point method
  (Nesterov-Todd scaling, Mehrotra predictor-corrector) that eliminates the cone variables,
  so each Newton step solves one N x N SPD system ``M + G^T A W^-2 A G``; it factorises with
  CHOLMOD (scikit-sparse) when importable and with SciPy otherwise.

Accuracy note: the error in ``x`` behaves like the square root of the duality gap, so a
relative accuracy of 1e-6 in ``x`` needs ``tol`` of about 1e-10 (the default).
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import scipy.sparse as sp

from .errors import ConvergenceError
from .projection import ProjectionProblem, ProjectionSolution

__all__ = ["solve_clarabel", "solve_ipm", "cholmod_available"]


# ----------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------

def _kkt_residuals(problem: ProjectionProblem, x: np.ndarray, lam: np.ndarray) -> dict:
    """Problem-level residuals of a candidate solution (all relative)."""
    g = problem.gradients(x)
    r = problem.stationarity_residual(x, lam)
    scale = max(np.linalg.norm(problem.b), np.linalg.norm(problem.M @ x), 1e-300)
    gn = np.hypot(g[:, 0], g[:, 1])
    mu = np.hypot(lam[:, 0], lam[:, 1])
    viol = float(np.max((gn - problem.k) / problem.k, initial=0.0))
    # complementarity: area-weighted mu_T (k_T - |g_T|), relative to sum area mu k
    comp_scale = max(float(np.sum(problem.area * mu * problem.k)), 1e-300)
    comp = float(abs(np.sum(problem.area * mu * (problem.k - gn)))) / comp_scale
    return {"stationarity": float(np.linalg.norm(r) / scale),
            "slope_violation": max(viol, 0.0),
            "complementarity": comp}


def _check_problem(problem: ProjectionProblem) -> None:
    n, T = problem.n, problem.ntri
    if problem.Gx.shape != (T, n) or problem.Gy.shape != (T, n):
        raise ValueError("Gx, Gy must have shape (T, n)")
    if problem.c.shape != (T, 2) or problem.k.shape != (T,) or problem.b.shape != (n,):
        raise ValueError("inconsistent problem shapes")
    if np.any(problem.area <= 0) or np.any(problem.k <= 0):
        raise ValueError("areas and slopes k must be positive")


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
        ``x`` behaves like ``sqrt(tol)``: 1e-10 gives about 1e-6 relative.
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

    _check_problem(problem)
    n, T = problem.n, problem.ntri
    area = np.asarray(problem.area, dtype=float)
    P = sp.triu(problem.M, format="csc")
    q = -np.asarray(problem.b, dtype=float)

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
        residuals.update(_kkt_residuals(problem, x, lam))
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

def cholmod_available() -> bool:
    """Whether CHOLMOD (``scikit-sparse``) can be imported."""
    try:
        import sksparse.cholmod  # noqa: F401
    except Exception:  # pragma: no cover - depends on the environment
        return False
    return True


def _local_structure(problem: ProjectionProblem):
    """Padded per-triangle node lists and gradient coefficients, shapes (T, m)."""
    T, n = problem.ntri, problem.n
    Gx = sp.csr_matrix(problem.Gx)
    Gy = sp.csr_matrix(problem.Gy)
    # union pattern of Gx and Gy per row; values of both on it
    P = (abs(Gx) + abs(Gy)).tocsr()
    P.sum_duplicates()
    P.sort_indices()
    cnt = np.diff(P.indptr)
    m = max(int(cnt.max(initial=0)), 1)
    cols = np.zeros((T, m), dtype=np.int64)
    gx = np.zeros((T, m))
    gy = np.zeros((T, m))
    rows = np.repeat(np.arange(T), cnt)
    slot = np.arange(P.nnz) - np.repeat(P.indptr[:-1], cnt)
    cols[rows, slot] = P.indices
    # pad with the first node of the row (zero coefficient) or node 0 for empty rows
    first = np.where(cnt > 0, cols[:, 0], 0)
    pad = slot_mask = np.arange(m)[None, :] >= cnt[:, None]
    cols[pad] = np.broadcast_to(first[:, None], (T, m))[pad]
    del slot_mask
    Gxs = Gx.copy()
    Gxs.sum_duplicates()
    Gys = Gy.copy()
    Gys.sum_duplicates()
    # values looked up on the union pattern
    gx[rows, slot] = np.asarray(Gxs[rows, P.indices]).ravel() if P.nnz else 0.0
    gy[rows, slot] = np.asarray(Gys[rows, P.indices]).ravel() if P.nnz else 0.0
    return cols, gx, gy


class _HAssembler:
    """Assemble ``H = M + sum_T G_T^T B_T G_T`` (B_T symmetric 2x2) into a fixed pattern.

    The pattern (lower triangle for CHOLMOD, full otherwise) is computed once; each
    assembly is one sparse mat-vec ``data = S @ [B00; B01; B11] + M_data``.
    """

    def __init__(self, problem: ProjectionProblem, lower: bool):
        n, T = problem.n, problem.ntri
        cols, gx, gy = _local_structure(problem)
        m = cols.shape[1]
        M = sp.coo_matrix(problem.M)
        # local contributions: triangle t, local (p, q)
        r = np.repeat(cols, m, axis=1).ravel()          # cols[t, p]
        c = np.tile(cols, (1, m)).ravel()               # cols[t, q]
        tt = np.repeat(np.arange(T), m * m)
        gxp = np.repeat(gx, m, axis=1).ravel()
        gxq = np.tile(gx, (1, m)).ravel()
        gyp = np.repeat(gy, m, axis=1).ravel()
        gyq = np.tile(gy, (1, m)).ravel()
        vxx = gxp * gxq
        vxy = gxp * gyq + gyp * gxq
        vyy = gyp * gyq
        if lower:
            keep = r >= c
            r, c, tt, vxx, vxy, vyy = r[keep], c[keep], tt[keep], vxx[keep], vxy[keep], vyy[keep]
            mk = M.row >= M.col
            mr, mc, mv = M.row[mk], M.col[mk], M.data[mk]
        else:
            mr, mc, mv = M.row, M.col, M.data
        # CSC ordering: key = col * n + row
        keys = np.concatenate((c.astype(np.int64) * n + r, mc.astype(np.int64) * n + mr))
        ukeys, inv = np.unique(keys, return_inverse=True)
        nnz = ukeys.size
        ne = r.size
        inv_loc, inv_m = inv[:ne], inv[ne:]
        S = sp.csr_matrix(
            (np.concatenate((vxx, vxy, vyy)),
             (np.concatenate((inv_loc, inv_loc, inv_loc)),
              np.concatenate((tt, tt + T, tt + 2 * T)))),
            shape=(nnz, 3 * T))
        S.sum_duplicates()
        self.S = S
        self.m_data = np.bincount(inv_m, weights=mv, minlength=nnz)
        rows = (ukeys % n).astype(np.int32)
        colsH = (ukeys // n).astype(np.int64)
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(colsH, minlength=n), out=indptr[1:])
        self.H = sp.csc_matrix((self.m_data.copy(), rows, indptr.astype(np.int32)), shape=(n, n))
        self.H.has_sorted_indices = True
        self.T = T

    def assemble(self, b00, b01, b11):
        self.H.data[:] = self.S @ np.concatenate((b00, b01, b11)) + self.m_data
        return self.H


class _Factor:
    """SPD factorisation of H with a fixed pattern: CHOLMOD if possible, else SuperLU."""

    def __init__(self, backend: str = "auto"):
        if backend == "auto":
            backend = "cholmod" if cholmod_available() else "superlu"
        if backend not in ("cholmod", "superlu"):
            raise ValueError(f"unknown factorisation backend {backend!r}")
        self.backend = backend
        self.lower = backend == "cholmod"
        self._f = None
        self.time = 0.0

    def factor(self, H):
        t0 = time.perf_counter()
        if self.backend == "cholmod":
            from sksparse import cholmod
            if self._f is None:
                self._f = cholmod.analyze(H, mode="supernodal", ordering_method="metis")
            self._f.cholesky_inplace(H)
        else:
            from scipy.sparse.linalg import splu
            self._f = splu(H, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options=dict(SymmetricMode=True))
        self.time += time.perf_counter() - t0

    def solve(self, rhs):
        t0 = time.perf_counter()
        out = self._f(rhs) if self.backend == "cholmod" else self._f.solve(rhs)
        self.time += time.perf_counter() - t0
        return out


# --- second-order cone algebra, vectorised over triangles --------------------------------
# Cone vectors are stored as arrays of shape (3, T): row 0 the scalar part, rows 1-2 the
# vector part, so every operation works on contiguous rows.

def _jnorm(v):
    """sqrt(v0^2 - |v1|^2), computed as sqrt((v0-|v1|)(v0+|v1|)), floored at rounding level."""
    r = np.hypot(v[1], v[2])
    return np.sqrt(np.maximum((v[0] - r) * (v[0] + r), np.maximum(1e-15 * v[0], 1e-150) ** 2))


class _NT:
    """Nesterov-Todd scaling W = eta [[w0, w1^T], [w1, I + w1 w1^T/(1+w0)]] of every cone."""

    def __init__(self, s, z):
        ns, nz = _jnorm(s), _jnorm(z)
        sb = s / ns
        zb = z / nz
        gam = np.sqrt(0.5 * (1.0 + sb[0] * zb[0] + sb[1] * zb[1] + sb[2] * zb[2]))
        self.wx = (sb[1] - zb[1]) / (2.0 * gam)
        self.wy = (sb[2] - zb[2]) / (2.0 * gam)
        self.w0 = np.sqrt(1.0 + self.wx * self.wx + self.wy * self.wy)
        self.q = 1.0 / (1.0 + self.w0)
        self.eta = np.sqrt(ns / nz)
        self.ieta = 1.0 / self.eta
        self.lam = self.w(z)                      # lambda = W z = W^-1 s
        self.lnrm = np.sqrt(ns * nz)              # sqrt(lambda^T J lambda)

    def w(self, v):
        d = self.wx * v[1] + self.wy * v[2]
        t = v[0] + d * self.q
        return self.eta * np.array((self.w0 * v[0] + d, v[1] + t * self.wx, v[2] + t * self.wy))

    def winv(self, v):
        d = self.wx * v[1] + self.wy * v[2]
        t = d * self.q - v[0]
        return self.ieta * np.array((self.w0 * v[0] - d, v[1] + t * self.wx,
                                     v[2] + t * self.wy))


def _jprod(u, v):
    """Jordan product u o v = (u^T v, u0 v1 + v0 u1)."""
    return np.array((u[0] * v[0] + u[1] * v[1] + u[2] * v[2],
                     u[0] * v[1] + v[0] * u[1], u[0] * v[2] + v[0] * u[2]))


def _jdiv(lam, r, lnrm):
    """Solve lam o w = r for w (lam in the interior), lnrm = sqrt(lam^T J lam)."""
    with np.errstate(all="ignore"):
        w0 = (lam[0] * r[0] - lam[1] * r[1] - lam[2] * r[2]) / (lnrm * lnrm)
        il0 = 1.0 / lam[0]
        return np.array((w0, (r[1] - w0 * lam[1]) * il0, (r[2] - w0 * lam[2]) * il0))


def _max_step(lam, lnrm, d):
    """Largest alpha with lam + alpha d in the cone, over all triangles (inf if unbounded)."""
    il = 1.0 / lnrm
    l0, lx, ly = lam[0] * il, lam[1] * il, lam[2] * il
    dd = lx * d[1] + ly * d[2]
    rho0 = (l0 * d[0] - dd) * il
    t = (dd / (1.0 + l0) - d[0])
    r1 = (d[1] + t * lx) * il
    r2 = (d[2] + t * ly) * il
    m = float(np.max(np.hypot(r1, r2) - rho0, initial=0.0))
    return 1.0 / m if m > 0 else np.inf


def solve_ipm(problem: ProjectionProblem, *, tol: float = 1e-10, max_iter: int = 80,
              warm=None, factorization: str = "auto", step_fraction: float = 0.99,
              refine_below: float = 1e-6, gap_factor: float = 0.1,
              verbose: bool = False, _init="zero", _sshift=0.5, _zscale=1.0, _ncorr=0) -> ProjectionSolution:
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
    ``scikit-sparse`` is importable, SuperLU in symmetric mode otherwise.  Late iterations
    refine each step on the full (unreduced) Newton system, which keeps the dual residual at
    rounding level although H becomes very ill-conditioned.

    Parameters
    ----------
    problem : ProjectionProblem
        The step data (free degrees of freedom only).
    tol : float, optional
        Stop when the relative primal residual ``|A x + s - h| / |h|`` and the relative dual
        residual ``|M x - b + A^T z| / max(|b|, |M x|)`` are below ``tol`` and the relative gap
        ``s^T z / max(|x^T M x|, |b^T x|)`` is below ``gap_factor * tol``.  The error in ``x``
        behaves like the square root of the gap; the default gives about 1e-6 relative.
        Values below about 1e-12 may end in a numerical breakdown.
    max_iter : int, optional
        Maximum number of interior-point iterations.
    warm : ProjectionSolution or dict, optional
        A previous solution (or its ``state``); its ``x`` is the starting point.
    factorization : {"auto", "cholmod", "superlu"}, optional
        Sparse factorisation of H.  "auto" takes CHOLMOD when available.
    step_fraction : float, optional
        Fraction of the step to the cone boundary taken.
    refine_below : float, optional
        Iterative refinement of the Newton steps once the relative gap is below this.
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
        (``x``, ``s``, ``z``, ``backend``).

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
    _check_problem(problem)
    t_start = time.perf_counter()
    n, T = problem.n, problem.ntri
    area = np.asarray(problem.area, dtype=float)
    kk = np.asarray(problem.k, dtype=float)
    M = sp.csr_matrix(problem.M)
    b = np.asarray(problem.b, dtype=float)
    G = sp.vstack((sp.csr_matrix(problem.Gx), sp.csr_matrix(problem.Gy)), format="csr")
    GT = G.T.tocsr()

    fac = _Factor(factorization)
    t0 = time.perf_counter()
    asm = _HAssembler(problem, lower=fac.lower)
    t_setup = time.perf_counter() - t0
    t_asm = 0.0

    # cone data: s = h - A x with s_T = area_T (k_T, g_T(x)); A has no scalar rows
    h = np.empty((3, T))
    h[0] = area * kk
    h[1] = area * problem.c[:, 0]
    h[2] = area * problem.c[:, 1]
    a2 = area * area
    zero = np.zeros(T)

    def A_mul(x):
        g = G @ x
        return np.array((zero, -area * g[:T], -area * g[T:]))

    def AT_mul(z):
        return -(GT @ np.concatenate((area * z[1], area * z[2])))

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
    if warm is not None:
        wx_ = warm.get("x") if isinstance(warm, dict) else getattr(warm, "x", None)
        if wx_ is not None and np.shape(wx_) == (n,):
            x = np.array(wx_, dtype=float)
    if x is None:
        if _init == "ls":
            # least squares with W = I: (M + A^T A) x = b + A^T h
            factor(a2, zero, zero)
            nfact += 1
            x = fac.solve(b + AT_mul(h))
            nsolve += 1
        else:
            x = np.zeros(n)
    s = h - A_mul(x)
    # shift s into the cone where needed, per triangle on its own scale area*k
    s[0] = np.maximum(s[0], np.hypot(s[1], s[2]) + _sshift * h[0])
    # z = zeta e with zeta the expected multiplier size: outflow volume / domain diameter
    zeta = _zscale * np.abs(b - M @ x).sum() / np.sqrt(area.sum())
    if not np.isfinite(zeta) or zeta <= 0:
        zeta = 1.0
    z = np.zeros((3, T))
    z[0] = zeta

    nb = max(np.linalg.norm(b), 1e-300)
    nh = max(np.linalg.norm(h), 1e-300)
    iters = 0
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
        except Exception as exc:  # not positive definite / singular
            status = f"factorisation failed ({type(exc).__name__}: {exc})"
            break
        nfact += 1
        refine = 2 if gap_rel < refine_below else 0

        def reduced(rhs_x, rhs_z, rc):
            # eliminate ds, dz: H dx = rhs_x + A^T W^-1 (W^-1 rhs_z - lam \ rc)
            nonlocal nsolve
            u = _jdiv(lam, rc, lnrm)
            dx = fac.solve(rhs_x + AT_mul(W.winv(W.winv(rhs_z) - u)))
            nsolve += 1
            dzt = W.winv(A_mul(dx) - rhs_z) + u      # W dz
            return dx, u - dzt, dzt                  # dx, W^-1 ds, W dz

        def newton(rhs_x, rhs_z, rc):
            # reduced solve, then iterative refinement on the full system
            #   M dx + A^T W^-1 dzt = rhs_x,  A dx + W dst = rhs_z,  lam o (dst + dzt) = rc
            dx, dst, dzt = reduced(rhs_x, rhs_z, rc)
            if refine == 0:
                return dx, dst, dzt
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
                dx, dst, dzt = dx + cx, dst + cs, dzt + cz
            return dx, dst, dzt

        ll = _jprod(lam, lam)
        # predictor (affine scaling) step
        dxa, dsa, dza = newton(-rx, -rz, -ll)
        aa = min(1.0, _max_step(lam, lnrm, dsa), _max_step(lam, lnrm, dza))
        # Mehrotra centring from the predicted complementarity
        ga = float(np.sum(_jprod(lam + aa * dsa, lam + aa * dza)[0]))
        sigma = min(1.0, max(0.0, ga / max(gap, 1e-300))) ** 3
        rc = -ll - _jprod(dsa, dza)
        rc[0] += sigma * mu
        dx, dst, dzt = newton(-rx, -rz, rc)
        if not (np.all(np.isfinite(dx)) and np.all(np.isfinite(dst))
                and np.all(np.isfinite(dzt))):
            status = "numerical breakdown (non-finite Newton step)"
            break
        amax = min(_max_step(lam, lnrm, dst), _max_step(lam, lnrm, dzt))
        for _ in range(_ncorr):
            # extra corrector: second-order term from the corrected direction itself
            if amax >= 1.0 / step_fraction:
                break
            rc2 = -ll - _jprod(dst, dzt)
            rc2[0] += sigma * mu
            d2 = newton(-rx, -rz, rc2)
            a2max = min(_max_step(lam, lnrm, d2[1]), _max_step(lam, lnrm, d2[2]))
            if not a2max > 1.01 * amax:
                break
            dx, dst, dzt = d2
            amax = a2max
        alpha = min(1.0, step_fraction * amax)
        if verbose:
            print(f"      alpha_aff {aa:.3f} sigma {sigma:.2e} alpha {alpha:.3f}")
        x = x + alpha * dx
        s = s + alpha * W.w(dst)
        z = z + alpha * W.winv(dzt)

    lam_out = -z[1:].T.copy()
    elapsed = time.perf_counter() - t_start
    residuals = {"primal": float(pres), "dual": float(dres), "gap": float(gap_rel),
                 "backend": fac.backend, "solves": nsolve, "time": elapsed,
                 "time_factor": fac.time, "time_assemble": t_asm, "time_setup": t_setup,
                 "status": status}
    if np.all(np.isfinite(x)) and np.all(np.isfinite(lam_out)):
        residuals.update(_kkt_residuals(problem, x, lam_out))
    if status != "solved":
        worst = float(max(pres, dres, gap_rel))
        raise ConvergenceError(
            f"interior-point method stopped ({status}) after {iters} iterations: primal "
            f"{pres:.2e}, dual {dres:.2e}, gap {gap_rel:.2e} (tol {tol:.1e})",
            residual=worst, iterations=iters)
    return ProjectionSolution(x=x, lam=lam_out, iterations=iters, linear_solves=nfact,
                              residuals=residuals,
                              state={"x": x, "s": s.T.copy(), "z": z.T.copy(),
                                     "backend": fac.backend, "history": hist})
