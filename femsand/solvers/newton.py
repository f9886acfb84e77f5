"""The Newton matrix of the projection solvers and its factorisation.

Both the interior point (:func:`femsand.solvers.ipm.solve_ipm`) and the augmented Lagrangian
(:func:`femsand.solvers.al.solve_al`) solve, at every iteration, one N x N SPD system

.. math::

    H = M + \\sum_T G_T^T B_T G_T ,

``G_T`` the 2 x N gradient of triangle ``T`` and ``B_T`` a symmetric 2x2 block per
triangle (the scaled cone of the interior point, the generalised Hessian of the penalty
for the augmented Lagrangian).  The sparsity pattern is that of the P1 stiffness matrix
and never changes: :class:`HAssembler` computes it once and then assembles ``H`` with one
sparse mat-vec; :class:`Factor` factorises it with CHOLMOD (symbolic analysis reused)
or SuperLU; :class:`NewtonCache` keeps both between the steps of a run on one mesh.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from femsand.solvers.linalg import flush_subnormals
from femsand.solvers.ordering import nested_dissection
from femsand.solvers.projection import ProjectionProblem, warm_state

__all__ = ["cholmod_available", "HAssembler", "Factor", "NewtonCache"]


#: CHOLMOD bindings in the order ``factorization="cholmod"`` tries them: cvxopt's PyPI
#: wheels carry CHOLMOD for Linux, macOS and Windows (measured faster here than
#: scikit-sparse with METIS: 1.09 s against 1.66 s for a 525k-node numeric
#: factorisation); scikit-sparse needs SuiteSparse from the system.
CHOLMOD_BINDINGS = ("cvxopt", "sksparse")


def _binding_available(name: str) -> bool:
    try:
        if name == "cvxopt":
            import cvxopt.cholmod  # noqa: F401
        else:
            import sksparse.cholmod  # noqa: F401
    except Exception:  # pragma: no cover - depends on the environment
        return False
    return True


def cholmod_binding() -> str | None:
    """The CHOLMOD binding ``factorization="cholmod"`` uses, or None if none imports."""
    for name in CHOLMOD_BINDINGS:
        if _binding_available(name):
            return name
    return None


def cholmod_available() -> bool:
    """Whether CHOLMOD can be imported (through cvxopt or scikit-sparse)."""
    return cholmod_binding() is not None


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
    ux, uy = (
        np.concatenate((Gx.data, np.zeros(Gy.nnz))),
        np.concatenate((np.zeros(Gx.nnz), Gy.data)),
    )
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


class HAssembler:
    """Assemble ``H = M + sum_T G_T^T B_T G_T`` (B_T symmetric 2x2) into a fixed pattern.

    The pattern (lower triangle for CHOLMOD, full otherwise) is computed once; each
    assembly is three sparse mat-vecs ``data = M_data + S00 B00 + S01 B01 + S11 B11``
    (the scatter matrices share their index array).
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
        np.multiply(gyp, gyq, out=data[2 * ne :].reshape(T, npairs))
        vxy = data[ne : 2 * ne].reshape(T, npairs)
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
        idx_dtype = np.int32 if max(nnz, 3 * ne) < 2**31 - 1 else np.int64
        inv_loc = np.searchsorted(ukeys, keys).astype(idx_dtype)
        del keys
        inv_m = np.searchsorted(ukeys, mkeys)
        # one scatter matrix per block entry (B00, B01, B11), all three sharing one index
        # array (on 1M triangles a tiled copy of it cost 52 MB more)
        indptr = np.arange(T + 1, dtype=idx_dtype) * npairs
        self.S = tuple(
            sp.csc_matrix((data[i * ne : (i + 1) * ne], inv_loc, indptr), shape=(nnz, T))
            for i in range(3)
        )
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
        out = self.H.data
        np.copyto(out, self.m_data)
        for S, b in zip(self.S, (b00, b01, b11)):
            out += S @ b
        return self.H


#: From this many unknowns on, CHOLMOD through cvxopt (AMD otherwise) is given a nested
#: dissection ordering: at 134k nodes the numeric factorisation took 0.14 s against
#: 0.18 s with AMD (the ordering itself 0.5 s, paid once per pattern), at 537k 0.72 s
#: against 1.22 s.
NESTED_DISSECTION_MIN_NODES = 50_000


class NewtonCache:
    """What a solve on one mesh can reuse: the pattern assembler and the factorisation
    with its symbolic analysis.

    It keeps references to the problem's ``M``, ``Gx``, ``Gy`` (no copies) to recognise
    the same mesh again.
    """

    def __init__(self, problem: ProjectionProblem, factorization: str):
        self.factorization = factorization
        self.fac = Factor(factorization)
        self.asm = HAssembler(problem, lower=self.fac.lower)
        self.mats = (problem.M, problem.Gx, problem.Gy)
        if (
            self.fac.binding == "cvxopt"
            and problem.coords is not None
            and problem.n >= NESTED_DISSECTION_MIN_NODES
        ):
            self.fac.perm = nested_dissection(problem.coords, self.asm.H)

    @classmethod
    def reuse(cls, problem: ProjectionProblem, warm, factorization: str) -> NewtonCache:
        """The cache in ``warm`` (a solution or its state) if it fits ``problem``, else a
        new one."""
        cache = warm_state(warm).get("cache")
        if isinstance(cache, cls) and cache.matches(problem, factorization):
            return cache
        return cls(problem, factorization)

    def matches(self, problem: ProjectionProblem, factorization: str) -> bool:
        if factorization != self.factorization:
            return False
        for A, B in zip(self.mats, (problem.M, problem.Gx, problem.Gy)):
            if A is B:
                continue
            A, B = sp.csr_matrix(A), sp.csr_matrix(B)
            if (
                A.shape != B.shape
                or A.nnz != B.nnz
                or not np.array_equal(A.indptr, B.indptr)
                or not np.array_equal(A.indices, B.indices)
                or not np.array_equal(A.data, B.data)
            ):
                return False
        return True


class Factor:
    """SPD factorisation of H with a fixed pattern: CHOLMOD if possible, else SuperLU.

    Parameters
    ----------
    backend : {"auto", "cholmod", "cvxopt", "sksparse", "superlu"}
        ``"cholmod"`` takes the first importable binding of :data:`CHOLMOD_BINDINGS`;
        ``"cvxopt"`` and ``"sksparse"`` name one; ``"auto"`` is ``"cholmod"`` when
        a binding imports and SuperLU (symmetric mode, minimum degree) otherwise.
        CHOLMOD is given the lower triangle and keeps its symbolic analysis between
        factorisations.
    """

    def __init__(self, backend: str = "auto"):
        if backend not in ("auto", "cholmod", "superlu") + CHOLMOD_BINDINGS:
            raise ValueError(
                f"unknown factorisation backend {backend!r}; expected 'auto', "
                f"'cholmod', 'cvxopt', 'sksparse' or 'superlu'"
            )
        binding = None
        if backend in ("auto", "cholmod"):
            binding = cholmod_binding()
            if binding is None and backend == "cholmod":
                raise ImportError(
                    "no CHOLMOD binding imports: install cvxopt (pip install cvxopt) or sksparse"
                )
        elif backend in CHOLMOD_BINDINGS:
            if not _binding_available(backend):
                raise ImportError(f"the CHOLMOD binding {backend!r} does not import")
            binding = backend
        self.binding = binding
        self.backend = "superlu" if binding is None else "cholmod"
        self.lower = binding is not None
        # the factor: a CHOLMOD factor (cvxopt or scikit-sparse) or a SuperLU object
        self._f: Any = None
        self._cvx = None  # cvxopt: the spmatrix of the pattern and its diagonal slots
        self.perm: np.ndarray | None = None  # fill-reducing ordering (cvxopt), else AMD
        self.time_factor = 0.0  # seconds in numeric factorisations
        self.time_solve = 0.0  # seconds in triangular solves

    def reset_timers(self) -> None:
        self.time_factor = self.time_solve = 0.0

    def __getstate__(self):
        # the numeric factor (a CHOLMOD / SuperLU object) is not picklable; drop it
        d = dict(self.__dict__)
        d["_f"] = None
        d["_cvx"] = None
        return d

    def factor(self, H, shift: float = 0.0):
        """Factorise ``H + shift I`` (H in the pattern of the first call)."""
        t0 = time.perf_counter()
        with flush_subnormals():
            if self.binding == "cvxopt":
                self._factor_cvxopt(H, shift)
            elif self.binding == "sksparse":
                from sksparse import cholmod

                if self._f is None:
                    self._f = cholmod.analyze(H, mode="supernodal", ordering_method="metis")
                self._f.cholesky_inplace(H, beta=shift)
            else:
                from scipy.sparse.linalg import splu

                if shift:
                    H = H + shift * sp.eye(H.shape[0], format="csc")
                self._f = splu(
                    H,
                    permc_spec="MMD_AT_PLUS_A",
                    diag_pivot_thresh=0.0,
                    options=dict(SymmetricMode=True),
                )
        self.time_factor += time.perf_counter() - t0

    def _factor_cvxopt(self, H, shift):
        # H: lower triangle in CSC with sorted row indices, which is cvxopt's own storage
        # order, so its values are copied straight into the spmatrix of the pattern
        import cvxopt
        from cvxopt import cholmod

        if self._cvx is None:
            n = H.shape[0]
            cols = np.repeat(np.arange(n, dtype=np.int64), np.diff(H.indptr))
            rows = H.indices.astype(np.int64)
            S = cvxopt.spmatrix(
                cvxopt.matrix(np.asarray(H.data, dtype=float)),
                cvxopt.matrix(rows),
                cvxopt.matrix(cols),
                (n, n),
            )
            self._cvx = (S, np.flatnonzero(rows == cols))
            cholmod.options["supernodal"] = 2
            if self.perm is None:
                self._f = cholmod.symbolic(S, uplo="L")
            else:
                p = cvxopt.matrix(self.perm.astype(np.int64).tolist(), tc="i")
                self._f = cholmod.symbolic(S, p, uplo="L")
        S, diag = self._cvx
        data = np.array(H.data, dtype=float)
        if shift:
            data[diag] += shift
        S.V = cvxopt.matrix(data)
        try:
            cholmod.numeric(S, self._f)
        except ArithmeticError as exc:
            raise np.linalg.LinAlgError(
                f"CHOLMOD: matrix not positive definite at column {exc.args[0]}"
            ) from exc

    def solve(self, rhs):
        t0 = time.perf_counter()
        with flush_subnormals():
            if self.binding == "cvxopt":
                import cvxopt
                from cvxopt import cholmod

                B = cvxopt.matrix(np.array(rhs, dtype=float, order="F"))
                cholmod.solve(self._f, B)
                out = np.array(B).reshape(np.shape(rhs))
            elif self.binding == "sksparse":
                out = self._f(rhs)
            else:
                out = self._f.solve(rhs)
        self.time_solve += time.perf_counter() - t0
        return out
