r"""Linear solves with the Newton matrices of the BCRE model: SuperLU or
preconditioned GMRES.

The Newton matrix of a backward-Euler step (see
:class:`~femsand.models.bcre_discretisation.BCREDiscretisation`) is the nonsymmetric
``2N x 2N`` block matrix

.. math::

    J = \begin{pmatrix} V - \Delta t\,\partial_h E & -\Delta t\,\partial_m E \\
        \Delta t\,(\partial_h (L m) + \partial_h E) &
        \lambda V + \Delta t\,(L + \partial_m E + \partial_m B) \end{pmatrix}

with Dirichlet ``h`` rows replaced by identity rows.  Its diagonal blocks are
transport operators in opposite directions (``h`` information travels uphill, ``m``
flows downhill), coupled through the elliptic term
:math:`\partial_h (L m) \approx -\Delta t\,\nabla\cdot(m\nabla\,\delta h)`.

:class:`NewtonSolver` solves ``J x = b`` either with a SuperLU factorisation
(``"direct"``) or with restarted GMRES on the row-scaled system
:math:`D^{-1} J x = D^{-1} b` (``D`` the diagonal of ``J``), preconditioned by one
V-cycle of a pyamg AIR hierarchy of the whole scaled matrix (``"amg"``) or by an
incomplete LU factorisation (ILUTP, ``"ilu"``).  The preconditioner is kept when the
matrix is replaced (new Newton matrices of later iterations and steps) as long as the
GMRES iteration count stays within ``growth`` times the count measured right after it
was built; then it is rebuilt from the current matrix.

Every Krylov solve checks the relative residual of the scaled system it reached.  A
solve that misses ``rtol`` (or a preconditioner that cannot be built) emits a
:class:`~femsand.errors.SolverFallbackWarning` with the residual reached and the
system is solved by SuperLU instead; nothing fails silently.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from femsand.errors import InputError, SolverFallbackWarning

__all__ = [
    "NewtonSolver",
    "LINEAR_SOLVERS",
    "AUTO_KRYLOV_UNKNOWNS",
    "choose_linear_solver",
    "factorize",
    "PermutedLU",
]

#: Accepted values of ``linear_solver``.
LINEAR_SOLVERS = ("auto", "direct", "amg", "ilu")

#: ``"auto"`` uses ``"ilu"`` from this many unknowns (``2 N``) on, SuperLU below;
#: ``None``: always SuperLU.  No crossover was measured (benchmarks/bench_bcre.py
#: --disc, open-disc growth runs side by side): with the exact zeros pruned, SuperLU
#: was faster than ``"ilu"`` at 20k, 82k and 330k unknowns (1.4x at 20k and 1.6x at
#: 82k per Newton iteration) and 13x faster than ``"amg"`` at 20k.
AUTO_KRYLOV_UNKNOWNS: int | None = None


def choose_linear_solver(linear_solver: str, unknowns: int) -> str:
    """The method of :class:`NewtonSolver` for ``linear_solver`` on ``unknowns`` unknowns:
    ``"auto"`` is ``"direct"`` below :data:`AUTO_KRYLOV_UNKNOWNS` (always, while it is
    ``None``) and ``"ilu"`` from there on; the other values are returned unchanged.

    Raises
    ------
    InputError
        For a value not in :data:`LINEAR_SOLVERS`.
    """
    if not isinstance(linear_solver, str) or linear_solver not in LINEAR_SOLVERS:
        raise InputError(
            f"linear_solver must be one of {', '.join(map(repr, LINEAR_SOLVERS))}, "
            f"got {linear_solver!r}"
        )
    if linear_solver == "auto":
        limit = AUTO_KRYLOV_UNKNOWNS
        return "ilu" if limit is not None and unknowns >= limit else "direct"
    return linear_solver


class PermutedLU:
    """SuperLU factorisation of :math:`P J P^T`, ``P`` the permutation ``order``
    (``(P b)_i = b_{order_i}``), in SuperLU's natural column order; :meth:`solve`
    solves with ``J``.  With a nested-dissection ``order`` of the mesh (see
    :func:`femsand.solvers.ordering.nested_dissection`) the fill is that of a planar
    graph, :math:`O(n \\log n)`.

    ``pivot_threshold`` is SuperLU's ``diag_pivot_thresh``: the diagonal entry is the
    pivot unless it is smaller than that fraction of the largest entry of its column.
    SuperLU's default (1, partial pivoting) swaps rows wherever the off-diagonal
    coupling of the BCRE matrix dominates and so undoes the ordering: on a Newton matrix
    of the grown Fig. 3 pile on 262k triangles the factors held 102 million entries
    instead of 23 million and took 14.7 instead of 2.3 s (COLAMD: 37 million, 7.8 s).
    The threshold 0.01 still bounds the growth of the factors (residuals 1e-14 to 1e-13
    relative there, as with COLAMD).
    """

    def __init__(self, J: sp.spmatrix, order: np.ndarray, pivot_threshold: float = 0.01):
        self.order = order
        self.lu = spla.splu(
            sp.csc_matrix(sp.csr_matrix(J)[order][:, order]),
            permc_spec="NATURAL",
            diag_pivot_thresh=pivot_threshold,
        )

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``J^{-1} b``."""
        x = np.empty_like(b)
        x[self.order] = self.lu.solve(b[self.order])
        return x


def factorize(J: sp.spmatrix, order: np.ndarray | None = None) -> spla.SuperLU | PermutedLU:
    """SuperLU factorisation of ``J``: COLAMD column ordering, or the symmetric
    permutation ``order`` (:class:`PermutedLU`).

    Raises
    ------
    RuntimeError
        If ``J`` is singular (SuperLU's own error, or its rank warning turned into one).
    """
    with warnings.catch_warnings():
        warnings.simplefilter("error", spla.MatrixRankWarning)
        try:
            if order is not None:
                return PermutedLU(J, order)
            return spla.splu(sp.csc_matrix(J), permc_spec="COLAMD")
        except spla.MatrixRankWarning as exc:
            raise RuntimeError(str(exc)) from exc


class NewtonSolver:
    r"""Solves with a sequence of Newton matrices ``J`` of one size.

    Parameters
    ----------
    method : {"direct", "amg", "ilu"}
        ``"direct"``: SuperLU of every matrix.  ``"amg"``: GMRES preconditioned by a
        V-cycle of a pyamg AIR hierarchy (approximate ideal restriction, for
        nonsymmetric, transport-dominated matrices) of the whole row-scaled system.
        ``"ilu"``: GMRES preconditioned by SuperLU's incomplete LU (ILUTP, COLAMD
        ordering, drop tolerance ``drop_tol``).
    rtol : float
        Relative residual :math:`\|D^{-1}(b - J x)\| / \|D^{-1} b\|` every Krylov solve
        must reach.
    maxiter : int
        GMRES iterations per solve (``restart`` inner iterations per cycle, and one more
        cycle).
    restart : int
        GMRES restart length.
    growth : float
        The preconditioner is rebuilt from the current matrix when a solve needs more
        than ``growth * n0 + 2`` iterations, ``n0`` the count of the first solve after
        the last rebuild (and at once, before the solve is given up, when a solve with a
        preconditioner built from an older matrix misses ``rtol``).
    drop_tol : float
        Drop tolerance of the incomplete LU (``"ilu"``).
    order : ndarray of int, optional
        Fill-reducing symmetric permutation of the unknowns for SuperLU (the direct
        solves and the fallbacks); COLAMD without it.
    prune : bool
        Remove the entries of ``J`` that are exactly zero before anything else.  The
        BCRE Jacobian is assembled into a pattern fixed for the whole mesh, and
        wherever ``m = 0`` on a flat surface most of its blocks vanish: 63 % and 69 % of
        the stored entries at 10k and 41k triangles in the open-disc growth run at
        t = 0.15 (benchmarks/results/bench_bcre_precond.txt), which SuperLU factorised
        like any other entry; pruned, the factorisations of the 164k-triangle run took
        33 instead of 1120 ms per Newton iteration (bench_bcre_solvers.txt).

    Attributes
    ----------
    stats : dict
        Counters and wall times: ``factorizations`` (SuperLU), ``preconditioners``
        (AMG / ILU builds), ``solves``, ``krylov_iterations``, ``fallbacks``,
        ``factor_seconds``, ``precond_seconds``, ``solve_seconds``.
    """

    def __init__(
        self,
        method: str = "direct",
        rtol: float = 1e-10,
        maxiter: int = 300,
        restart: int = 60,
        growth: float = 2.0,
        drop_tol: float = 1e-5,
        prune: bool = True,
        order: np.ndarray | None = None,
    ):
        if method not in ("direct", "amg", "ilu"):
            raise InputError(
                f"linear solver method must be 'direct', 'amg' or 'ilu', got {method!r}"
            )
        if int(maxiter) != maxiter or maxiter < 1:
            raise InputError(f"maxiter must be a positive integer, got {maxiter!r}")
        self.method = method
        self.rtol, self.maxiter = float(rtol), int(maxiter)
        self.restart, self.growth, self.drop_tol = int(restart), float(growth), float(drop_tol)
        self.prune = bool(prune)
        self.order = order
        self.J: sp.csr_matrix | None = None
        # SuperLU of the current J (direct, or after a fallback)
        self._lu: spla.SuperLU | PermutedLU | None = None
        self._pc = None  # preconditioner (callable on scaled residuals)
        self._n0: int | None = None  # iterations of the first solve after a rebuild
        self._rebuild = True
        self._pc_fresh = False
        self.last_iterations = 0
        self.stats = dict(
            factorizations=0,
            preconditioners=0,
            solves=0,
            krylov_iterations=0,
            fallbacks=0,
            factor_seconds=0.0,
            precond_seconds=0.0,
            solve_seconds=0.0,
        )

    # ------------------------------------------------------------------ matrices
    def set_matrix(self, J: sp.spmatrix) -> None:
        """Make ``J`` the matrix of the following solves.

        ``"direct"`` factorises it (raises ``RuntimeError`` if it is singular); the
        Krylov methods keep their preconditioner unless the iteration count grew.
        """
        self.J = sp.csr_matrix(J, copy=True)
        if self.prune:
            self.J.eliminate_zeros()
        self._lu = None
        if self.method == "direct":
            self._factorize()
            return
        d = self.J.diagonal()
        self._dinv = 1.0 / np.where(np.abs(d) > 1e-300, d, 1.0)
        self._A = sp.csr_matrix(sp.diags(self._dinv) @ self.J)
        self._pc_fresh = False
        if self._pc is None or self._rebuild:
            self._build_preconditioner()

    def _factorize(self) -> None:
        tic = time.perf_counter()
        try:
            self._lu = factorize(self.J, self.order)
        finally:
            self.stats["factor_seconds"] += time.perf_counter() - tic
        self.stats["factorizations"] += 1

    def _build_preconditioner(self) -> None:
        tic = time.perf_counter()
        self._pc, self._n0, self._rebuild, self._pc_fresh = None, None, False, True
        try:
            if self.method == "amg":
                import pyamg

                ml = pyamg.air_solver(self._A)
                self._pc = ml.aspreconditioner(cycle="V")
            else:
                ilu = spla.spilu(
                    sp.csc_matrix(self._A),
                    drop_tol=self.drop_tol,
                    fill_factor=10,
                    permc_spec="COLAMD",
                )
                self._pc = spla.LinearOperator(self._A.shape, ilu.solve)
        except (RuntimeError, ValueError, ZeroDivisionError, np.linalg.LinAlgError) as exc:
            self._pc = None
            warnings.warn(
                f"{self.method} preconditioner could not be built ({exc}); "
                "solving with SuperLU instead",
                SolverFallbackWarning,
                stacklevel=3,
            )
        finally:
            self.stats["precond_seconds"] += time.perf_counter() - tic
        self.stats["preconditioners"] += 1

    # ------------------------------------------------------------------ solves
    def solve(self, b: np.ndarray) -> np.ndarray:
        """Solve ``J x = b`` with the current matrix.

        Raises
        ------
        RuntimeError
            If the direct solve (or the fallback factorisation) finds ``J`` singular.
        """
        if self.J is None:
            raise RuntimeError("NewtonSolver.solve called before set_matrix")
        self.stats["solves"] += 1
        tic = time.perf_counter()
        try:
            if self.method == "direct" or self._lu is not None:
                if self._lu is None:  # the direct factorisation of J failed in set_matrix
                    raise RuntimeError("NewtonSolver.solve: the current matrix is singular")
                return self._lu.solve(b)
            if self._pc is None:
                return self._fallback(b, None, "no preconditioner")
            return self._krylov(b)
        finally:
            self.stats["solve_seconds"] += time.perf_counter() - tic

    def _krylov(self, b: np.ndarray) -> np.ndarray:
        n0 = self._n0
        # with a preconditioner from an older matrix, give up early and rebuild it
        cap = self.maxiter
        if not self._pc_fresh and n0 is not None:
            cap = min(self.maxiter, int(self.growth * n0) + 2)
        x, res, its = self._gmres(b, cap)
        total = its
        if not res <= self.rtol and not self._pc_fresh:
            # the preconditioner was built from an older matrix: rebuild it and retry
            self._build_preconditioner()
            if self._pc is None:
                return self._fallback(b, None, "no preconditioner")
            x, res, its = self._gmres(b, self.maxiter)
            total += its
        self.last_iterations = total
        if not res <= self.rtol:
            return self._fallback(b, res, f"{total} iterations")
        if self._n0 is None:
            self._n0 = max(its, 1)
        elif its > self.growth * self._n0 + 2:
            if self._pc_fresh:
                self._rebuild = True  # the next matrix gets a fresh preconditioner
            else:  # built from an older matrix: rebuild it for the next solves with J
                self._build_preconditioner()
        return x

    def _gmres(self, b: np.ndarray, maxiter: int) -> tuple[np.ndarray, float, int]:
        """GMRES on the scaled system; the solution, its true relative residual and the
        iteration count."""
        bs = self._dinv * b
        bnorm = float(np.linalg.norm(bs))
        if bnorm == 0.0:
            return np.zeros_like(b), 0.0, 0
        count = [0]

        def cb(_):
            count[0] += 1

        x, _info = spla.gmres(
            self._A,
            bs,
            M=self._pc,
            rtol=self.rtol,
            atol=0.0,
            restart=min(self.restart, maxiter),
            # one more cycle: a cycle ends on GMRES's estimate of the preconditioned
            # residual, which can stop just short of the true residual wanted
            maxiter=-(-maxiter // min(self.restart, maxiter)) + 1,
            callback=cb,
            callback_type="pr_norm",
        )
        its = count[0]
        self.stats["krylov_iterations"] += its
        # the true residual of the scaled system, not GMRES's own estimate
        res = float(np.linalg.norm(bs - self._A @ x)) / bnorm if np.isfinite(x).all() else np.inf
        return x, res, its

    def _fallback(self, b: np.ndarray, res: float | None, why: str) -> np.ndarray:
        self.stats["fallbacks"] += 1
        if res is not None:
            warnings.warn(
                f"GMRES ({self.method} preconditioner) stopped at relative residual "
                f"{res:.3e} > rtol = {self.rtol:.1e} after {why}; "
                "solving with SuperLU instead",
                SolverFallbackWarning,
                stacklevel=4,
            )
        self._factorize()
        self._rebuild = True
        assert self._lu is not None  # _factorize() set it or raised
        return self._lu.solve(b)
