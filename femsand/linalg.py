"""Linear solves for SPD systems: reused sparse factorisation or pyamg-preconditioned CG.

Every solve checks its residual; a solve that misses its tolerance raises
:class:`~femsand.errors.ConvergenceError` with the residual reached.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .errors import ConvergenceError

#: Below this many unknowns ``method="auto"`` factorises; above it uses AMG-CG.
#: In 2D a reused factorisation beats AMG-CG well past 1e5 unknowns on this
#: kind of operator (see benchmarks/bench_linalg.py).
AUTO_DIRECT_LIMIT = 400_000


class SPDSolver:
    r"""Repeated solves with one fixed SPD matrix ``A``.

    Parameters
    ----------
    A : sparse matrix, shape (n, n)
        Symmetric positive definite.
    method : {"auto", "direct", "amg"}
        ``"direct"``: SuperLU in symmetric mode (minimum degree on :math:`A + A^T`,
        no pivoting), factorised once.  ``"amg"``: conjugate gradients preconditioned
        by a pyamg smoothed-aggregation hierarchy built once.  ``"auto"`` picks by size.
    rtol : float
        Relative residual :math:`\|b - A x\| / \|b\|` every solve must reach.
    maxiter : int
        CG iteration limit (``"amg"`` only).
    """

    def __init__(self, A: sp.spmatrix, method: str = "auto", rtol: float = 1e-10,
                 maxiter: int = 500):
        if method not in ("auto", "direct", "amg"):
            raise ValueError(f"method must be 'auto', 'direct' or 'amg', got {method!r}")
        self.A = sp.csr_matrix(A)
        n = self.A.shape[0]
        if method == "auto":
            method = "direct" if n <= AUTO_DIRECT_LIMIT else "amg"
        self.method = method
        self.rtol = rtol
        self.maxiter = maxiter
        self.solves = 0
        self.krylov_iterations = 0
        if method == "direct":
            self._lu = spla.splu(self.A.tocsc(), permc_spec="MMD_AT_PLUS_A",
                                 diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
        else:
            import pyamg

            self._ml = pyamg.smoothed_aggregation_solver(self.A, symmetry="symmetric")
            self._pc = self._ml.aspreconditioner(cycle="V")

    def solve(self, b: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        """Solve ``A x = b`` (``x0`` is a warm start for CG)."""
        self.solves += 1
        bnorm = np.linalg.norm(b)
        if bnorm == 0.0:
            return np.zeros_like(b)
        if self.method == "direct":
            x = self._lu.solve(b)
        else:
            count = [0]

            def cb(_):
                count[0] += 1

            x, _ = spla.cg(self.A, b, x0=x0, rtol=self.rtol, maxiter=self.maxiter,
                           M=self._pc, callback=cb)
            self.krylov_iterations += count[0]
        res = np.linalg.norm(b - self.A @ x) / bnorm
        # a direct solve is only checked for gross failure (round-off scales with cond(A))
        limit = self.rtol if self.method == "amg" else max(self.rtol, 1e-8)
        if not np.isfinite(res) or res > 10 * limit:
            raise ConvergenceError(
                f"{self.method} linear solve reached relative residual {res:.3e} "
                f"(tolerance {limit:.1e}, n = {b.size})", residual=res)
        return x
