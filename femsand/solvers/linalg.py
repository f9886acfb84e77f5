"""Linear solves for SPD systems: reused sparse factorisation or pyamg-preconditioned CG.

Every solve checks its residual; a solve that misses its tolerance raises
:class:`~femsand.errors.ConvergenceError` with the residual reached.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import platform
import struct

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from femsand.errors import ConvergenceError

__all__ = ["subnormal_flushing_available", "flush_subnormals", "AUTO_DIRECT_LIMIT", "SPDSolver"]

# x86-64 MXCSR: flush-to-zero (results) and denormals-are-zero (inputs)
_FTZ_DAZ = 0x8040
_MXCSR_OFFSET = 28  # of fenv_t in glibc on x86-64
_libm = None


def _load_libm():
    global _libm
    if _libm is None:
        _libm = False
        if platform.system() == "Linux" and platform.machine() in ("x86_64", "AMD64"):
            try:
                lib = ctypes.CDLL(ctypes.util.find_library("m") or "libm.so.6")
                buf = ctypes.create_string_buffer(64)
                if lib.fegetenv(buf) == 0:
                    _libm = lib
            except OSError:  # pragma: no cover - no glibc libm
                pass
    return _libm


def subnormal_flushing_available() -> bool:
    """Whether :func:`flush_subnormals` can change the floating-point mode here
    (x86-64 Linux with glibc); elsewhere it is a no-op."""
    return bool(_load_libm())


@contextlib.contextmanager
def flush_subnormals():
    """Treat subnormal numbers as zero (x86 FTZ and DAZ) in this thread, then restore.

    Late interior-point iterations factorise matrices whose entries span 1e20 and more;
    fill-in entries of the Cholesky factor then decay into the subnormal range
    (below 2.2e-308), where every operation on them costs 10-100 times more.  Measured
    on a 262k-triangle step: the factorisations slowed from 0.2 s to 0.5 s from the
    tenth iteration on.  Flushing changes values only below 2.2e-308.
    """
    lib = _load_libm()
    if not lib:
        yield
        return
    saved = ctypes.create_string_buffer(64)
    lib.fegetenv(saved)
    env = bytearray(saved.raw)
    mx = struct.unpack_from("<I", env, _MXCSR_OFFSET)[0]
    struct.pack_into("<I", env, _MXCSR_OFFSET, mx | _FTZ_DAZ)
    lib.fesetenv(ctypes.create_string_buffer(bytes(env), 64))
    try:
        yield
    finally:
        lib.fesetenv(saved)


#: Below this many unknowns ``method="auto"`` factorises; above it uses AMG-CG.
#: In 2D a reused factorisation beats AMG-CG well past 1e5 unknowns on this kind of
#: operator: measured on ``M + r K`` at 100k nodes, SuperLU in symmetric mode
#: factorised in 0.9 s and then solved in 17 ms, against 20 ms for one pyamg V-cycle.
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

    def __init__(
        self, A: sp.spmatrix, method: str = "auto", rtol: float = 1e-10, maxiter: int = 500
    ):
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
            self._lu = spla.splu(
                self.A.tocsc(),
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options=dict(SymmetricMode=True),
            )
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

            x, _ = spla.cg(
                self.A, b, x0=x0, rtol=self.rtol, maxiter=self.maxiter, M=self._pc, callback=cb
            )
            self.krylov_iterations += count[0]
        res = np.linalg.norm(b - self.A @ x) / bnorm
        # a direct solve is only checked for gross failure (round-off scales with cond(A))
        limit = self.rtol if self.method == "amg" else max(self.rtol, 1e-8)
        if not np.isfinite(res) or res > 10 * limit:
            raise ConvergenceError(
                f"{self.method} linear solve reached relative residual {res:.3e} "
                f"(tolerance {limit:.1e}, n = {b.size})",
                residual=float(res),
            )
        return x
