"""Benchmark of the conic projection backends: Clarabel against the structure-exploiting IPM.

Unit disk (``skfem.MeshTri.init_circle(r)``: 4096 / 16384 / 65536 / 262144 triangles for
r = 5 / 6 / 7 / 8), whole boundary open (h0 = 0), k = 1, a point source at the centre with
Q tau = pi/24, so that the first step is a cone of radius 0.5.  Row group "step 1" is that
first projection; row group "growth" continues the pile for a few more steps (both solvers
are given the same problem, built from the IPM's previous surface; both start from a cold
point, the IPM reusing the previous step's sparsity pattern and symbolic factorisation).
Both solvers run side by side in one process with the same BLAS thread setting.  ``--ref``
adds, on the step-1 rows, each solver's error against Clarabel at tol 1e-12.

Usage::

    python benchmarks/bench_conic.py                 # sizes 5 6 7 8, 3 growth steps
    python benchmarks/bench_conic.py --sizes 5 6 --steps 2 --threads 0
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.sparse as sp
import skfem

from femsand.conic import cholmod_available, solve_clarabel, solve_ipm
from femsand.projection import ProjectionProblem


def p1_gradients(mesh):
    p, t = mesh.p, mesh.t
    x0, y0 = p[0, t[0]], p[1, t[0]]
    x1, y1 = p[0, t[1]], p[1, t[1]]
    x2, y2 = p[0, t[2]], p[1, t[2]]
    det = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    gx = np.stack([y1 - y2, y2 - y0, y0 - y1]) / det
    gy = np.stack([x2 - x1, x0 - x2, x1 - x0]) / det
    T, N = t.shape[1], p.shape[1]
    rows = np.tile(np.arange(T), 3)
    Gx = sp.csr_matrix((gx.ravel(), (rows, t.ravel())), shape=(T, N))
    Gy = sp.csr_matrix((gy.ravel(), (rows, t.ravel())), shape=(T, N))
    return Gx, Gy, 0.5 * np.abs(det)


class DiskSetup:
    """Open unit disk, point source at the centre; builds the problem of each step."""

    def __init__(self, refine: int, qtau: float, k: float = 1.0):
        self.mesh = skfem.MeshTri.init_circle(refine)
        mesh = self.mesh

        @skfem.BilinearForm
        def mass(u, v, w):
            return u * v

        M = mass.assemble(skfem.Basis(mesh, skfem.ElementTriP1())).tocsr()
        Gx, Gy, area = p1_gradients(mesh)
        N = mesh.nvertices
        self.free = np.setdiff1d(np.arange(N), mesh.boundary_nodes())
        f = self.free
        self.Mfull = M
        self.M = M[f][:, f].tocsr()
        self.Gx, self.Gy = Gx[:, f].tocsr(), Gy[:, f].tocsr()
        self.area = area
        self.k = np.full(mesh.nelements, k)
        self.F = np.zeros(N)
        self.F[np.argmin(np.sum(mesh.p ** 2, axis=0))] = qtau

    def problem(self, h_prev_free):
        h = np.zeros(self.mesh.nvertices)
        h[self.free] = h_prev_free
        b = (self.Mfull @ h + self.F)[self.free]
        return ProjectionProblem(M=self.M, b=b, Gx=self.Gx, Gy=self.Gy,
                                 c=np.zeros((self.mesh.nelements, 2)), area=self.area, k=self.k)


def run_pair(prob, ipm_tol, clar_tol, warm=None):
    t0 = time.perf_counter()
    c = solve_clarabel(prob, tol=clar_tol)
    tc = time.perf_counter() - t0
    t0 = time.perf_counter()
    s = solve_ipm(prob, tol=ipm_tol, warm=warm)
    ti = time.perf_counter() - t0
    err = np.max(np.abs(s.x - c.x)) / np.max(np.abs(c.x))
    return c, tc, s, ti, err


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 6, 7, 8],
                    help="refinement levels of MeshTri.init_circle (5 -> 4096 triangles)")
    ap.add_argument("--steps", type=int, default=3, help="growth steps after the first")
    ap.add_argument("--threads", type=int, default=1,
                    help="BLAS threads via threadpoolctl (0: leave as is)")
    ap.add_argument("--ipm-tol", type=float, default=1e-10)
    ap.add_argument("--clarabel-tol", type=float, default=1e-10)
    ap.add_argument("--ref", action="store_true",
                    help="also solve step 1 with Clarabel at tol 1e-12 and report each "
                         "solver's max-norm error against it (slow: ~45 s at 262k)")
    ap.add_argument("--qtau", type=float, default=np.pi / 24,
                    help="point-source volume per step (pi/24: cone radius 0.5 for k = 1)")
    args = ap.parse_args(argv)

    from threadpoolctl import threadpool_info, threadpool_limits
    limiter = threadpool_limits(args.threads) if args.threads > 0 else None
    blas = ", ".join(f"{i['internal_api']}({i.get('prefix', '')}):{i['num_threads']}"
                     for i in threadpool_info())
    print(f"BLAS/thread pools: {blas}")
    if cholmod_available():
        try:  # CHOLMOD links the system BLAS, which threadpoolctl may not list
            with open("/proc/self/maps") as fh:
                libs = sorted({ln.split()[-1] for ln in fh
                               if ln.split()[-1].rsplit("/", 1)[-1].startswith(
                                   ("libblas", "libopenblas", "liblapack", "libmkl",
                                    "libflexiblas", "libblis"))})
            print(f"system BLAS loaded (CHOLMOD): {', '.join(libs) or 'none found'}")
        except OSError:
            pass
    print(f"CHOLMOD available: {cholmod_available()};  ipm tol {args.ipm_tol:.0e}, "
          f"clarabel tol {args.clarabel_tol:.0e}, Q*tau = {args.qtau:.4f}")
    hdr = (f"{'group':8s} {'tri':>7s} {'nodes':>7s} | {'clar s':>7s} {'it':>3s} {'ls':>3s} | "
           f"{'ipm s':>7s} {'it':>3s} {'ls':>3s} {'sol':>3s} {'fact s':>7s} | "
           f"{'max|dx|/max|x|':>14s} {'clar/ipm':>8s}")
    print(hdr)
    print("-" * len(hdr))
    rows = []
    for r in args.sizes:
        setup = DiskSetup(r, args.qtau)
        T, n = setup.mesh.nelements, setup.free.size
        prob = setup.problem(np.zeros(n))
        c, tc, s, ti, err = run_pair(prob, args.ipm_tol, args.clarabel_tol)
        rows.append(("step 1", T, n, tc, c, ti, s, err))
        extra = ""
        if args.ref:
            import warnings
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                ref = solve_clarabel(prob, tol=1e-12)
            xs = np.max(np.abs(ref.x))
            extra = (f"   vs clarabel(1e-12, {ref.residuals['status']}): ipm "
                     f"{np.max(np.abs(s.x - ref.x)) / xs:.1e}, clarabel "
                     f"{np.max(np.abs(c.x - ref.x)) / xs:.1e}")
        print(f"{'step 1':8s} {T:7d} {n:7d} | {tc:7.2f} {c.iterations:3d} {c.linear_solves:3d} | "
              f"{ti:7.2f} {s.iterations:3d} {s.linear_solves:3d} {s.residuals['solves']:3d} "
              f"{s.residuals['time_factor']:7.2f} | {err:14.1e} {tc / ti:8.2f}{extra}",
              flush=True)
        if args.steps > 0:
            tcs = tis = 0.0
            its_c, its_i, ls_i, sol_i, errs, tf = [], [], [], [], [], 0.0
            for _ in range(args.steps):
                prob = setup.problem(s.x)
                c, tc, s, ti, err = run_pair(prob, args.ipm_tol, args.clarabel_tol, warm=s)
                tcs += tc
                tis += ti
                tf += s.residuals["time_factor"]
                its_c.append(c.iterations)
                its_i.append(s.iterations)
                ls_i.append(s.linear_solves)
                sol_i.append(s.residuals["solves"])
                errs.append(err)
            m = args.steps
            print(f"{'growth':8s} {T:7d} {n:7d} | {tcs / m:7.2f} {np.mean(its_c):3.0f} "
                  f"{np.mean(its_c):3.0f} | {tis / m:7.2f} {np.mean(its_i):3.0f} "
                  f"{np.mean(ls_i):3.0f} {np.mean(sol_i):3.0f} {tf / m:7.2f} | {max(errs):14.1e} "
                  f"{tcs / tis:8.2f}",
                  flush=True)
    print("(times per step in seconds, fact s = IPM factorisation + solve time; growth rows: "
          "mean over the steps, worst difference; ls = factorisations (Clarabel: iterations), "
          f"sol = IPM triangular solves; IPM backend {s.residuals['backend']})")
    if limiter is not None:
        limiter.unregister() if hasattr(limiter, "unregister") else None
    return rows


if __name__ == "__main__":
    main()
