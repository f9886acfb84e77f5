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

from .errors import ConvergenceError
from .linalg import flush_subnormals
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
    """Padded per-triangle node lists and gradient coefficients, arrays of shape (T, m).

    ``m`` is the largest number of free nodes of a triangle (3 for P1; fewer where Dirichlet
    nodes were eliminated, the missing slots padded with zero coefficients).
    """
    T, n = problem.ntri, problem.n
    Gx = sp.coo_matrix(problem.Gx)
    Gy = sp.coo_matrix(problem.Gy)
    row = np.concatenate((Gx.row, Gy.row)).astype(np.int64)
    col = np.concatenate((Gx.col, Gy.col)).astype(np.int64)
    ux, uy = np.concatenate((Gx.data, np.zeros(Gy.nnz))), np.concatenate((np.zeros(Gx.nnz),
                                                                           Gy.data))
    keys, inv = np.unique(row * n + col, return_inverse=True)
    urow, ucol = keys // n, keys % n
    vx = np.bincount(inv, weights=ux, minlength=keys.size)
    vy = np.bincount(inv, weights=uy, minlength=keys.size)
    cnt = np.bincount(urow, minlength=T)
    m = max(int(cnt.max(initial=0)), 1)
    start = np.zeros(T + 1, dtype=np.int64)
    np.cumsum(cnt, out=start[1:])
    slot = np.arange(keys.size) - start[urow]
    cols = np.zeros((T, m), dtype=np.int64)
    gx = np.zeros((T, m))
    gy = np.zeros((T, m))
    cols[urow, slot] = ucol
    gx[urow, slot] = vx
    gy[urow, slot] = vy
    # padded slots point at the row's first node (coefficient 0), node 0 for empty rows
    pad = np.arange(m)[None, :] >= cnt[:, None]
    cols[pad] = np.broadcast_to(cols[:, :1], (T, m))[pad]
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
        # local contributions of triangle t for local pairs (p, q): all m*m pairs for the
        # full pattern, the m(m+1)/2 pairs p >= q (mapped to row >= col) for the lower one;
        # arrays of shape (T, npairs), raveled triangle-major
        pairs = [(p, q) for p in range(m) for q in (range(p + 1) if lower else range(m))]
        P = np.array([p for p, _ in pairs])
        Q = np.array([q for _, q in pairs])
        npairs = len(pairs)
        ne = T * npairs
        # S in CSC form, built directly: column t (t + T, t + 2T) holds triangle t's
        # entries, contiguous and in triangle order (duplicates are summed by the mat-vec).
        # Temporaries are freed as soon as possible: on 1M triangles they dominate the
        # memory of the whole step.
        data = np.empty(3 * ne)
        gxp, gxq, gyp, gyq = gx[:, P], gx[:, Q], gy[:, P], gy[:, Q]
        np.multiply(gxp, gxq, out=data[:ne].reshape(T, npairs))
        np.multiply(gyp, gyq, out=data[2 * ne:].reshape(T, npairs))
        vxy = data[ne:2 * ne].reshape(T, npairs)
        np.multiply(gxp, gyq, out=vxy)
        vxy += gyp * gxq
        del gxp, gxq, gyp, gyq, vxy, gx, gy
        cp, cq = cols[:, P].ravel(), cols[:, Q].ravel()
        del cols
        if lower:
            # CSC ordering of the lower triangle: key = col * n + row with row >= col
            keys = np.minimum(cp, cq) * n + np.maximum(cp, cq)
            mk = M.row >= M.col
            mkeys = M.col[mk].astype(np.int64) * n + M.row[mk]
            mv = M.data[mk]
        else:
            keys = cq * n + cp
            mkeys = M.col.astype(np.int64) * n + M.row
            mv = M.data
        del cp, cq
        ukeys = np.unique(np.concatenate((keys, mkeys)))
        nnz = ukeys.size
        idx_dtype = np.int32 if max(nnz, 3 * ne) < 2 ** 31 - 1 else np.int64
        inv_loc = np.searchsorted(ukeys, keys).astype(idx_dtype)
        del keys
        inv_m = np.searchsorted(ukeys, mkeys)
        indptr = np.arange(3 * T + 1, dtype=idx_dtype) * npairs
        self.S = sp.csc_matrix((data, np.tile(inv_loc, 3), indptr), shape=(nnz, 3 * T))
        del inv_loc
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


class _Cache:
    """What a solve on one mesh can reuse: the pattern assembler and the factorisation
    with its symbolic analysis.

    It keeps references to the problem's ``M``, ``Gx``, ``Gy`` (no copies) to recognise
    the same mesh again.
    """

    def __init__(self, problem: ProjectionProblem, factorization: str):
        self.factorization = factorization
        self.fac = _Factor(factorization)
        self.asm = _HAssembler(problem, lower=self.fac.lower)
        self.mats = (problem.M, problem.Gx, problem.Gy)

    def matches(self, problem: ProjectionProblem, factorization: str) -> bool:
        if factorization != self.factorization:
            return False
        for A, B in zip(self.mats, (problem.M, problem.Gx, problem.Gy)):
            if A is B:
                continue
            A, B = sp.csr_matrix(A), sp.csr_matrix(B)
            if (A.shape != B.shape or A.nnz != B.nnz or not np.array_equal(A.indptr, B.indptr)
                    or not np.array_equal(A.indices, B.indices)
                    or not np.array_equal(A.data, B.data)):
                return False
        return True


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

    def __getstate__(self):
        # the numeric factor (a CHOLMOD / SuperLU object) is not picklable; drop it
        d = dict(self.__dict__)
        d["_f"] = None
        return d

    def factor(self, H, shift: float = 0.0):
        """Factorise ``H + shift I`` (H in the pattern of the first call)."""
        t0 = time.perf_counter()
        with flush_subnormals():
            if self.backend == "cholmod":
                from sksparse import cholmod
                if self._f is None:
                    self._f = cholmod.analyze(H, mode="supernodal", ordering_method="metis")
                self._f.cholesky_inplace(H, beta=shift)
            else:
                from scipy.sparse.linalg import splu
                if shift:
                    H = H + shift * sp.eye(H.shape[0], format="csc")
                self._f = splu(H, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                               options=dict(SymmetricMode=True))
        self.time += time.perf_counter() - t0

    def solve(self, rhs):
        t0 = time.perf_counter()
        with flush_subnormals():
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
        self.e2 = self.ieta * self.ieta
        self.lam = self.w(z)                      # lambda = W z = W^-1 s
        self.lnrm = np.sqrt(ns * nz)              # sqrt(lambda^T J lambda)
        # lambda normalised to the unit hyperboloid, for max_step
        self.il = 1.0 / self.lnrm
        self.l0 = self.lam[0] * self.il
        self.lx = self.lam[1] * self.il
        self.ly = self.lam[2] * self.il
        self.ql = 1.0 / (1.0 + self.l0)

    def w(self, v):
        d = self.wx * v[1] + self.wy * v[2]
        t = v[0] + d * self.q
        out = np.empty_like(v)
        np.multiply(self.w0, v[0], out=out[0])
        out[0] += d
        np.multiply(t, self.wx, out=out[1])
        out[1] += v[1]
        np.multiply(t, self.wy, out=out[2])
        out[2] += v[2]
        out *= self.eta
        return out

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
        out *= self.e2
        return out

    def winv(self, v):
        d = self.wx * v[1] + self.wy * v[2]
        t = d * self.q
        t -= v[0]
        out = np.empty_like(v)
        np.multiply(self.w0, v[0], out=out[0])
        out[0] -= d
        np.multiply(t, self.wx, out=out[1])
        out[1] += v[1]
        np.multiply(t, self.wy, out=out[2])
        out[2] += v[2]
        out *= self.ieta
        return out

    def max_step(self, *ds):
        """Largest alpha with lambda + alpha d in every cone, for each d (inf if none)."""
        m = 0.0
        for d in ds:
            # Lorentz boost taking lambda/|lambda|_J to e applied to d: e + alpha rho must
            # stay in the cone, i.e. alpha (|rho_1| - rho_0) <= 1
            dd = self.lx * d[1] + self.ly * d[2]
            rho0 = self.l0 * d[0]
            rho0 -= dd
            t = dd * self.ql
            t -= d[0]
            r1 = t * self.lx
            r1 += d[1]
            r2 = t * self.ly
            r2 += d[2]
            r1 *= r1
            r2 *= r2
            r1 += r2
            np.sqrt(r1, out=r1)
            r1 -= rho0
            r1 *= self.il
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
              correctors: int = 2, warm_start: bool = False,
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
    ``scikit-sparse`` is importable, SuperLU in symmetric mode otherwise.  When the residuals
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
    factorization : {"auto", "cholmod", "superlu"}, optional
        Sparse factorisation of H.  "auto" takes CHOLMOD when available.
    step_fraction : float, optional
        Fraction of the step to the cone boundary taken.
    correctors : int, optional
        Extra correctors per iteration (each one more solve with the same factorisation):
        the second-order term is recomputed from the corrected direction and kept while it
        lengthens the step.  2 saves about a fifth of the iterations on the disk benchmark.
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
    _check_problem(problem)
    t_start = time.perf_counter()
    n, T = problem.n, problem.ntri
    area = np.asarray(problem.area, dtype=float)
    kk = np.asarray(problem.k, dtype=float)
    M = sp.csr_matrix(problem.M)
    b = np.asarray(problem.b, dtype=float)
    if not np.any(b) and np.all(np.hypot(problem.c[:, 0], problem.c[:, 1]) <= kk):
        # nothing to move and x = 0 admissible: it is the minimiser (no relative gap exists)
        x0, lam0 = np.zeros(n), np.zeros((T, 2))
        res = {"primal": 0.0, "dual": 0.0, "gap": 0.0, "status": "solved",
               "backend": "none", "solves": 0, "time": time.perf_counter() - t_start}
        res.update(_kkt_residuals(problem, x0, lam0))
        return ProjectionSolution(x=x0, lam=lam0, iterations=0, linear_solves=0,
                                  residuals=res, state={"x": x0, "backend": "none"})
    t0 = time.perf_counter()
    # reuse the pattern and the symbolic factorisation of a previous solve on the same mesh
    cache = None
    if warm is not None:
        wstate = warm if isinstance(warm, dict) else getattr(warm, "state", {})
        cache = wstate.get("cache") if isinstance(wstate, dict) else None
        if not (isinstance(cache, _Cache) and cache.matches(problem, factorization)):
            cache = None
    if cache is None:
        cache = _Cache(problem, factorization)
    fac, asm = cache.fac, cache.asm
    # the transposes are views (CSC), not copies: on 1M triangles each copy of the
    # gradient operators costs about 80 MB
    Gx, Gy = sp.csr_matrix(problem.Gx), sp.csr_matrix(problem.Gy)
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
    if warm is not None and warm_start:
        wx_ = warm.get("x") if isinstance(warm, dict) else getattr(warm, "x", None)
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
        if refine:
            # only the direction actually taken is refined
            dx, dst, dzt = refined(-rx, -rz, rc, dx, dst, dzt)
            amax = W.max_step(dst, dzt)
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
                                     "backend": fac.backend, "history": hist,
                                     "cache": cache})
