"""Preconditioner candidates for the BCRE Newton matrix, side by side on one matrix.

Grows the open-disc pile of ``bench_bcre.py --disc`` (nu = 0.05, lam = 0.005, disc
source radius 0.05 rate 1, open disc R = 1.5) to ``--t`` with the direct solver, takes
the Newton matrix of the next step at the reached state (exact zeros pruned, rows
scaled by the diagonal) and the right-hand side of its first Newton iteration, and
solves it with SuperLU and with GMRES (restart 100, relative residual 1e-8)
preconditioned by:

* ``ilu(tol)``: SuperLU's incomplete LU (ILUTP, COLAMD) with drop tolerance ``tol``;
* ``air``: one V-cycle of a pyamg AIR hierarchy of the whole system;
* ``sa-bsr``: one V-cycle of pyamg smoothed aggregation (nonsymmetric) on the system
  with ``(h_i, m_i)`` interleaved in 2x2 blocks;
* ``block-gs(exact)``: block lower Gauss-Seidel with the two diagonal blocks solved
  exactly by SuperLU (a bound on what any block preconditioner can reach);

and prints the build and solve times, GMRES iterations and the error against SuperLU.

Run:  python benchmarks/bench_bcre_precond.py --sizes 10k,41k --t 0.15
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import pyamg
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from threadpoolctl import threadpool_limits

# the femsand of this checkout, not an installed one (as the other benchmarks do)
_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if os.path.isdir(os.path.join(_REPO, "femsand")) and _REPO not in sys.path:
    sys.path.insert(0, _REPO)

from bench_bcre import open_disc_model  # noqa: E402

import femsand as fs  # noqa: E402

DISC_H = {"10k": 0.04, "41k": 0.02, "164k": 0.01}


def newton_system(size: str, t: float):
    dom = fs.Domain.disk(radius=1.5, h=DISC_H[size])
    model = open_disc_model(dom)
    res = model.run(t_end=t)
    D = model.disc
    dt = float(res.step_sizes[-1])
    ev = D.evaluate(res.h, res.m, jacobian=True)
    J = D.jacobian(dt, ev)
    stored = J.nnz
    J.eliminate_zeros()
    R, _ = D.residual(res.h, res.m, res.h, res.m, dt, model.load(t + dt), ev)
    return dom, J.tocsr(), -R, stored


def timed(f):
    tic = time.perf_counter()
    out = f()
    return out, time.perf_counter() - tic


def compare(size: str, t: float) -> None:
    dom, J, b, stored = newton_system(size, t)
    n = J.shape[0]
    N = n // 2
    lu, t_lu = timed(lambda: spla.splu(J.tocsc(), permc_spec="COLAMD"))
    x_ref, t_sol = timed(lambda: lu.solve(b))
    print(
        f"{size}: {dom.ntriangles} triangles, {n} unknowns, t = {t}; stored entries "
        f"{stored}, nonzero {J.nnz} ({1 - J.nnz / stored:.0%} zeros)"
    )
    print(f"  {'SuperLU':<18} build {t_lu:7.3f} s  solve {t_sol:7.4f} s")
    d = J.diagonal()
    A = sp.csr_matrix(sp.diags(1.0 / d) @ J)
    bs = b / d
    perm = np.empty(n, dtype=int)
    perm[0::2], perm[1::2] = np.arange(N), N + np.arange(N)
    Ap = sp.csr_matrix(A[perm][:, perm])

    def report(name, build, mat, rhs, ref):
        try:
            M, t_b = timed(build)
        except RuntimeError as exc:
            print(f"  {name:<18} build failed: {exc}")
            return
        count = [0]

        def cb(_):
            count[0] += 1

        (x, info), t_s = timed(
            lambda: spla.gmres(
                mat,
                rhs,
                M=M,
                rtol=1e-8,
                restart=100,
                maxiter=3,
                callback=cb,
                callback_type="pr_norm",
            )
        )
        err = np.linalg.norm(x - ref) / np.linalg.norm(ref)
        print(
            f"  {name:<18} build {t_b:7.3f} s  solve {t_s:7.4f} s  {count[0]:4d} its  "
            f"{'converged' if info == 0 else 'NOT converged'}  error {err:.1e}",
            flush=True,
        )

    for tol in (1e-3, 1e-4, 1e-5):
        report(
            f"ilu({tol:g})",
            lambda tol=tol: spla.LinearOperator(
                A.shape,
                spla.spilu(sp.csc_matrix(A), drop_tol=tol, fill_factor=10).solve,
            ),
            A,
            bs,
            x_ref,
        )
    report("air", lambda: pyamg.air_solver(A).aspreconditioner(), A, bs, x_ref)
    report(
        "sa-bsr",
        lambda: pyamg.smoothed_aggregation_solver(
            Ap.tobsr(blocksize=(2, 2)), symmetry="nonsymmetric"
        ).aspreconditioner(),
        Ap,
        bs[perm],
        x_ref[perm],
    )

    def block_gs():
        lh = spla.splu(sp.csc_matrix(A[:N, :N]))
        lm = spla.splu(sp.csc_matrix(A[N:, N:]))
        Amh = A[N:, :N]

        def apply(r):
            xh = lh.solve(r[:N])
            return np.concatenate((xh, lm.solve(r[N:] - Amh @ xh)))

        return spla.LinearOperator(A.shape, apply)

    report("block-gs(exact)", block_gs, A, bs, x_ref)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10k,41k")
    ap.add_argument("--t", type=float, default=0.15, help="state the matrix is taken at")
    a = ap.parse_args()
    with threadpool_limits(limits=1, user_api="blas"):
        for size in a.sizes.split(","):
            compare(size, a.t)
