r"""The modified BCRE model of pile growth (Prigozhin & Zaltzman 2000, eqs. 20-21).

Dimensionless equations for the surface ``h`` and the rolling-layer variable ``m >= 0``
on a :class:`~femsand.mesh.domain.Domain`, :math:`\psi(u) = 1 - u^2/k^2`:

.. math::

    \partial_t h &= \frac{m\,\psi(|\nabla h|)}{\nu} + \varepsilon_h \Delta h, \\
    \lambda\,\partial_t m - \nabla\cdot(m \nabla h) &= w - \frac{m\,\psi(|\nabla h|)}{\nu}
        + \varepsilon_m \Delta m,

with ``h = h0`` on the open boundary :math:`\Gamma_1`, no flux through the walls
(:math:`m\,\partial_n h = 0`, natural conditions for the diffusion terms), free outflow of
``m`` through :math:`\Gamma_1` and ``m = 0`` wherever the flow would enter through it;
``h(0) = h0``, ``m(0) = 0``.  ``lam = 0`` is the quasistationary model: the ``m``
equation is then algebraic and is solved together with ``h`` at every step.  As
``nu -> 0`` the solutions tend to the variational model (:mod:`femsand.models.variational`).

Discretisation (P1 for both fields, lumped mass, nodal volumes :math:`V_i`)
-----------------------------------------------------------------------------
On a triangle ``T`` the gradient :math:`g_T = \nabla h|_T` is constant, so is
:math:`\psi_T = 1 - |g_T|^2/k_T^2`.  Write :math:`s_{T,i} = g_T\cdot\nabla\phi_i` for
its vertices (``s > 0``: raising ``h_i`` steepens ``T``, i.e. ``i`` is uphill).

* **Exchange (upwinded slope).**  The ``h`` equation is a Hamilton-Jacobi equation whose
  characteristics run *uphill* (speed :math:`2 m g/(\nu k^2)`), so the slope that
  controls the growth of node ``i`` is the slope of the triangles *below* it (where
  raising ``h_i`` steepens the triangle), as in Godunov's scheme
  :math:`|h_x|^2 \approx \max((D^-h)^+, (D^+h)^-)^2` in 1D.  Vertex ``i`` sees in ``T``
  the slope :math:`q_{T,i} = \chi_{T,i}\,|g_T|^2/k^2` with
  :math:`\chi = S(\cos\theta_{T,i}/c_0)`, :math:`\cos\theta = s_{T,i}/(|g_T||\nabla\phi_i|)`,
  ``S`` the C1 smoothstep and :math:`c_0 = 0.1` (``chi = 1`` uphill, ``0`` at the
  bottom), and the node takes the steepest of them through a smooth minimum:

  .. math::  E_i = \frac{V_i\,m_i}{\nu}\,\Psi_i, \qquad
             \Psi_i = \operatorname{softmin}_{T\ni i}(1 - q_{T,i})
                    = \mu_i - \frac1p\log\sum_{T\ni i}\frac{|T|}{3V_i}
                      e^{-p\,(1 - q_{T,i} - \mu_i)},

  :math:`\mu_i = \min_T (1 - q_{T,i})`, ``p = 1000``.  ``E_i`` is added to the ``h`` row
  and removed from the ``m`` row of node ``i`` (the exchange conserves volume node by
  node and is diagonal, hence implicit and positivity preserving, in ``m``).  A node
  with ``m_i > 0`` stops growing when its steepest downhill triangle reaches ``k``, and
  erodes when that triangle is steeper, so ``max |grad h| <= k (1 + O(1/p))``.  The
  Galerkin average of :math:`\psi_T` (centred) is neutral for the slope and let slopes
  overshoot ``k`` by 16 % at the apex; an upwind *average* over the downhill triangles
  still overshot there.

* **Transport of m** with velocity :math:`b = -g_T` (downslope): conservative Galerkin
  :math:`-\int m\,b\cdot\nabla\phi_i`, whose element matrix is
  :math:`C^T_{ij} = |T|\,s_{T,i}/3`, plus streamline diffusion
  :math:`S^T_{ij} = \delta_T |T| (b\cdot\nabla\phi_i)(b\cdot\nabla\phi_j)` with
  :math:`\delta_T = c\,h_T/(2|b|)` (``c = streamline_diffusion``, 0.5 by default) and
  :math:`h_T = 2/\sum_i|\hat b\cdot\nabla\phi_i|` the element length along the flow,
  i.e. :math:`\delta_T = c/\sum_i |s_{T,i}|`; plus
  :math:`\varepsilon_m |T|\nabla\phi_i\cdot\nabla\phi_j`.  The element operator
  :math:`L^0 = C + S + \varepsilon_m A` is then made an M-matrix by element-level
  *discrete upwinding* (Kuzmin): for every edge ``ij`` of ``T`` the symmetric
  diffusion :math:`d_{ij} = \max(0, L^0_{ij}, L^0_{ji})` is subtracted from the
  off-diagonals and added to the diagonals.  Column sums stay zero (conservation) and
  all off-diagonals are ``<= 0``; with the lumped mass and the diagonal exchange the
  implicit ``m`` system is an M-matrix whenever
  :math:`\lambda/\Delta t + \Psi_i/\nu > 0`, so ``m >= 0`` (discrete maximum principle).
  Outflow through :math:`\Gamma_1`: :math:`\tfrac12|e|\,(-g_T\cdot n_e)^+ m_a` at each
  end ``a`` of an open facet ``e``.

* **Time:** backward Euler (L-stable, positivity preserving, exact volume balance per
  step, and exact in time for the growing cone of the ``nu -> 0`` limit), solved by
  Newton's method on the coupled ``(h, m)`` system with the exact Jacobian assembled
  vectorised over triangles into a fixed sparsity pattern and factorised by SuperLU;
  the factorisation is reused (simplified Newton) while the iteration contracts with
  rate below 0.3 and the step size stays within 25 %, and fresh Newton steps are
  damped by backtracking on the residual.  A step whose Newton iteration fails is
  retried with a quarter of the step (half for fixed steps).  The step size is adapted
  from the difference between the Euler step and the trapezoidal rule,
  :math:`e = (\mathcal M - \Delta t J)^{-1}\,\tfrac{\Delta t}{2}\,(F^{n+1} - F^n)`
  (filtered through the Newton matrix so stiff components do not inflate it), measured
  in the relative :math:`L^2` norm of ``h - h0``.

* **Mass balance:** the volume leaving through :math:`\Gamma_1` is the ``m`` outflow
  plus minus the reaction of the Dirichlet ``h`` rows (what the exchange deposits on
  nodes held at ``h0``, and the :math:`\varepsilon_h` flux), so
  ``volume + lam * rolling_volume = inflow - outflow`` checks the solve at every step.
"""

from __future__ import annotations

import math
import time as _time
import warnings
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from femsand.analysis import diagnostics
from femsand.mesh.domain import Domain
from femsand.errors import ConvergenceError, InputError
from femsand.mesh.p1 import P1Space, p1_space
from femsand.io.vtk import SeriesWriter, load_checkpoint, save_checkpoint, write_history_csv
from femsand.inputs.sources import SourceLike, as_source, nodal_field, triangle_field
from femsand.run.schedule import Progress, time_grid

__all__ = ["BCREModel", "BCREResult", "quarter_disk", "radial_profile", "radial_l2_error",
           "tail_length"]


# ---------------------------------------------------------------------------- results
@dataclass
class BCREResult:
    """What :meth:`BCREModel.run` returns.

    Attributes
    ----------
    times : ndarray (S+1,)
        Times of the accepted steps, ``times[0] = 0``.
    h, m : ndarray (N,)
        Final nodal height and rolling-layer variable.
    h0 : ndarray (N,)
        Support.
    volume : ndarray (S+1,)
        :math:`\\int (h - h_0)\\,dx` after every step.
    rolling_volume : ndarray (S+1,)
        :math:`\\int m\\,dx` after every step (the material in transit is
        ``lam * rolling_volume``).
    inflow, outflow : ndarray (S+1,)
        Cumulative source volume and cumulative volume that left through the open
        boundary.  ``volume + lam * rolling_volume = inflow - outflow``.
    lam : float
        The model's ``lam`` (kept for the balance).
    step_sizes : ndarray (S,)
        Accepted step sizes.
    newton_iterations, linear_solves : ndarray (S,)
        Newton iterations and linear solves of every accepted step (the error
        estimate costs one extra solve).
    accepted, rejected : int
        Accepted steps and rejected attempts (error too large or Newton failure).
    total_newton_iterations, total_linear_solves, total_factorizations : int
        Including the rejected attempts; the Newton matrix is LU-factorised only when
        it is rebuilt (see :meth:`BCREModel.step`).
    error_estimates : ndarray (S,)
        Normalised local error estimate of every accepted step (``<= 1``; NaN with fixed
        steps).
    max_slope_ratio : ndarray (S+1,)
        ``max_T |grad h|_T / k_T`` after every step.
    min_m : ndarray (S+1,)
        ``min m`` after every step.
    snapshots : list of (t, h, m)
        States at the requested ``save_at`` times.
    seconds : float
        Wall time of the run.
    domain : Domain
    output : str or None
        Path of the PVD collection written, if any.
    """

    times: np.ndarray
    h: np.ndarray
    m: np.ndarray
    h0: np.ndarray
    volume: np.ndarray
    rolling_volume: np.ndarray
    inflow: np.ndarray
    outflow: np.ndarray
    lam: float
    step_sizes: np.ndarray
    newton_iterations: np.ndarray
    linear_solves: np.ndarray
    accepted: int
    rejected: int
    total_newton_iterations: int
    total_linear_solves: int
    total_factorizations: int
    error_estimates: np.ndarray
    max_slope_ratio: np.ndarray
    min_m: np.ndarray
    snapshots: list = field(default_factory=list)
    seconds: float = 0.0
    domain: Domain | None = None
    output: str | None = None

    @property
    def thickness(self) -> np.ndarray:
        """``h - h0`` at the final time."""
        return self.h - self.h0

    @property
    def balance_error(self) -> np.ndarray:
        """Relative mass-balance error of ``volume + lam * rolling_volume`` at each time
        (see :func:`femsand.analysis.diagnostics.balance_error`)."""
        return diagnostics.balance_error(self.volume + self.lam * self.rolling_volume,
                                         self.inflow, self.outflow)

    def mass_balance_line(self) -> str:
        """One line summarising the final mass balance."""
        return (f"t = {self.times[-1]:.6g}: volume {self.volume[-1]:.10g} + lam * rolling "
                f"{self.lam * self.rolling_volume[-1]:.4g} = inflow {self.inflow[-1]:.10g} - "
                f"outflow {self.outflow[-1]:.6g} (relative error {self.balance_error.max():.2e})")

    def stats_line(self) -> str:
        """Accepted / rejected steps, Newton iterations, linear solves, wall time."""
        return (f"{self.accepted} accepted + {self.rejected} rejected steps, "
                f"{self.total_newton_iterations} Newton iterations, "
                f"{self.total_linear_solves} linear solves "
                f"({self.total_factorizations} factorisations), {self.seconds:.1f} s")


# ---------------------------------------------------------------------------- checks
def _parameter(value, name: str, *, positive: bool) -> float:
    """A finite real number, ``> 0`` (``positive``) or ``>= 0``; InputError naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{name} must be finite, got {value!r}")
    if positive and v <= 0:
        raise InputError(f"{name} must be > 0, got {value!r}")
    if not positive and v < 0:
        raise InputError(f"{name} must be >= 0, got {value!r}")
    return v


# ---------------------------------------------------------------------------- assembly
class _Discretisation:
    r"""Vectorised residual and Jacobian of one backward-Euler step.

    Unknowns ``x = [h (N), m (N)]``; rows of ``h`` on the open boundary are Dirichlet
    rows ``h_i - h0_i``.  Residual of a step of size ``dt`` from ``(h^n, m^n)``:

    .. math::

        R_{h,i} &= V_i (h_i - h^n_i) - \Delta t\,(E_i - \varepsilon_h (K h)_i), \\
        R_{m,i} &= \lambda V_i (m_i - m^n_i)
                   + \Delta t\,((L(h) m)_i + E_i + B_i - F_i).

    The Jacobian is assembled into a sparsity pattern fixed at construction (values are
    scattered with one ``bincount``).
    """

    def __init__(self, space: P1Space, domain: Domain, k: np.ndarray, h0: np.ndarray,
                 nu: float, lam: float, eps_h: float, eps_m: float, sd: float, reg: float,
                 c0: float = 0.1, sharpness: float = 1000.0):
        mesh = domain.mesh
        self.space = space
        self.N = N = mesh.p.shape[1]
        self.t = mesh.t.T.copy()                          # (T, 3)
        self.area = A = space.area
        self.dphi = space.dphi                            # (T, 3, 2)
        self.G = np.einsum("tid,tjd->tij", self.dphi, self.dphi)   # grad phi_i . grad phi_j
        self.V = space.node_volumes()
        self.k2 = k ** 2
        self.h0 = h0
        self.nu, self.lam, self.eps_h, self.eps_m, self.sd = nu, lam, eps_h, eps_m, sd
        # smoothing scale of |s| in the streamline diffusion
        self.a = reg * k / np.sqrt(4.0 * A / math.sqrt(3.0))
        self.dphi_norm = np.linalg.norm(self.dphi, axis=2)           # (T, 3)
        self.g_eps2 = (1e-6 * k) ** 2
        self.c0 = c0
        self.sharpness = sharpness
        self.omega = A[:, None] / (3.0 * self.V[self.t])              # area weights
        self.K = space.K
        self.fixed = domain.open_nodes
        self.is_fixed = np.zeros(N, dtype=bool)
        self.is_fixed[self.fixed] = True
        self._boundary_setup(domain)
        self._pattern_setup()

    # -- open-boundary outflow facets ---------------------------------------------
    def _boundary_setup(self, domain: Domain) -> None:
        mesh = domain.mesh
        f = domain.open_facets
        tri = mesh.f2t[0, f]
        nodes = mesh.facets[:, f].T                       # (E, 2)
        p = mesh.p
        d = p[:, nodes[:, 1]] - p[:, nodes[:, 0]]
        length = np.hypot(d[0], d[1])
        n = np.vstack((d[1], -d[0])) / length
        # orient outward: away from the opposite vertex's side
        c = p[:, self.t[tri]].mean(axis=2)
        mid = 0.5 * (p[:, nodes[:, 0]] + p[:, nodes[:, 1]])
        n *= np.sign(((mid - c) * n).sum(axis=0))
        self.bf_tri, self.bf_nodes, self.bf_half = tri, nodes, 0.5 * length
        # d(g_T . n)/dh_l for the vertices l of T: dphi_l . n   (E, 3)
        self.bf_dn = np.einsum("eld,de->el", self.dphi[tri], n)
        self.bf_n = n.T                                   # (E, 2)

    # -- sparsity pattern ---------------------------------------------------------
    def _pattern_setup(self) -> None:
        N, t = self.N, self.t
        ri = np.repeat(t, 3, axis=1).ravel()             # (T*9,) row node of (i, l)
        ci = np.tile(t, (1, 3)).ravel()                  # column node
        E = self.bf_nodes.shape[0]
        b_rows = np.repeat(self.bf_nodes, 3, axis=1).ravel()          # (E*2*3,)
        b_cols = np.tile(self.t[self.bf_tri], (1, 2)).ravel()
        diag = np.arange(2 * N)
        rows = np.concatenate([ri, N + ri, N + ri, diag, np.arange(N), N + b_rows])
        cols = np.concatenate([ci, ci, N + ci, diag, N + np.arange(N), b_cols])
        self._sizes = np.cumsum([0, ri.size, ri.size, ri.size, 2 * N, N, E * 6])
        key = rows.astype(np.int64) * (2 * N) + cols
        uniq, self._map = np.unique(key, return_inverse=True)
        self._shape = (2 * N, 2 * N)
        r, c = np.divmod(uniq, 2 * N)
        csr = sp.csr_matrix((np.ones(uniq.size), (r, c)), shape=self._shape)
        csr.sort_indices()
        # map unique (sorted by row, then column) -> csr data positions: identical order
        self._indptr, self._indices = csr.indptr, csr.indices
        # entries in Dirichlet h rows are dropped (the row becomes h_i = h0_i)
        self._keep = ~((rows < N) & self.is_fixed[np.minimum(rows, N - 1)])
        self._nnz = uniq.size

    # -- element quantities ---------------------------------------------------------
    def local(self, h: np.ndarray) -> dict:
        r"""Per-triangle gradient ``g``, ``s_i = g . grad phi_i``, :math:`\psi_T`, and the
        upwind slope seen from each vertex with its derivatives.

        The slope that vertex ``i`` sees in ``T`` is :math:`q_{T,i} = \chi_{T,i}|g_T|^2/k^2`,
        with :math:`\chi = S(\cos\theta_{T,i} / c_0)`, :math:`\cos\theta = s_i / (|g|\,
        |\nabla\phi_i|)` and ``S`` the C1 smoothstep: ``1`` if ``i`` is uphill in ``T``,
        ``0`` if it is at the bottom (raising it would flatten ``T``).
        """
        dphi = self.dphi
        g = np.einsum("tid,ti->td", dphi, h[self.t])     # (T, 2)
        s = np.einsum("tid,td->ti", dphi, g)              # (T, 3)
        g2 = (g * g).sum(axis=1)
        psi = 1.0 - g2 / self.k2
        gn = np.sqrt(g2 + self.g_eps2)
        cos = s / (gn[:, None] * self.dphi_norm)
        x = np.clip(cos / self.c0, 0.0, 1.0)
        chi = x * x * (3.0 - 2.0 * x)
        dchi_dx = 6.0 * x * (1.0 - x) / self.c0
        # d cos_i / d h_l = G_il / (|g| |dphi_i|) - s_i s_l / (|g|^3 |dphi_i|)
        dcos = (self.G - (s / gn[:, None] ** 2)[:, :, None] * s[:, None, :]) \
            / (gn[:, None] * self.dphi_norm)[:, :, None]
        q = chi * (g2 / self.k2)[:, None]
        dq = (dchi_dx[:, :, None] * dcos * (g2 / self.k2)[:, None, None]
              + chi[:, :, None] * (2.0 * s / self.k2[:, None])[:, None, :])
        return dict(g=g, s=s, psi=psi, q=q, dq=dq)

    def upwind_psi(self, loc: dict) -> tuple[np.ndarray, np.ndarray]:
        r"""Node value :math:`\Psi_i = \operatorname{softmin}_{T \ni i}(1 - q_{T,i})` and
        the softmin weights :math:`\sigma_{T,i}` (``d Psi_i / d psi_{T,i}``).

        :math:`\Psi_i = \mu_i - \frac1p \log \sum_T \omega_{T,i}
        e^{-p(\psi_{T,i} - \mu_i)}` with :math:`\mu_i = \min_T \psi_{T,i}` and area
        weights :math:`\omega_{T,i} = |T| / (3 V_i)`: between the minimum and the minimum
        plus :math:`\log(1/\omega)/p`.
        """
        t, p = self.t, self.sharpness
        pv = 1.0 - loc["q"]                               # (T, 3)
        mu = np.full(self.N, np.inf)
        np.minimum.at(mu, t.ravel(), pv.ravel())
        e = self.omega * np.exp(-p * (pv - mu[t]))
        Z = np.bincount(t.ravel(), weights=e.ravel(), minlength=self.N)
        Psi = mu - np.log(Z) / p
        sigma = e / Z[t]
        return Psi, sigma

    def transport(self, s: np.ndarray, m: np.ndarray | None = None):
        r"""Element transport operator ``L`` (T, 3, 3) and, given the element values ``m``
        (T, 3), the derivative :math:`\partial_{h_l} (L m)_i` (T, 3, 3).

        :math:`L^0_{ij} = |T| s_i / 3 + \delta |T| s_i s_j + \varepsilon_m |T| G_{ij}`
        (``G_ij = grad phi_i . grad phi_j``, :math:`\delta = \mathrm{sd} / \sum_k |s_k|`),
        then discrete upwinding on the three edges.
        """
        A, G = self.area, self.G
        As3 = A[:, None] * s / 3.0
        L0 = np.repeat(As3[:, :, None], 3, axis=2)                        # C_ij = A s_i / 3
        if self.sd > 0:
            abs_s = np.sqrt(s * s + (self.a * self.a)[:, None])
            sig = abs_s.sum(axis=1)                                       # 1 / delta_T
            c = self.sd * A / sig
            L0 += c[:, None, None] * s[:, :, None] * s[:, None, :]
        if self.eps_m > 0:
            L0 += self.eps_m * A[:, None, None] * G
        L = L0.copy()
        pairs = ((0, 1), (0, 2), (1, 2))
        dlist = []
        for i, j in pairs:
            d = np.maximum(0.0, np.maximum(L0[:, i, j], L0[:, j, i]))
            L[:, i, j] -= d
            L[:, j, i] -= d
            L[:, i, i] += d
            L[:, j, j] += d
            dlist.append(d)
        if m is None:
            return L, None
        # derivative of (L m)_i with respect to h_l
        A3 = (A / 3.0)[:, None, None]
        dLm = A3 * G * m.sum(axis=1)[:, None, None]                       # C part
        if self.sd > 0:
            sm = (s * m).sum(axis=1)
            Gm = np.einsum("tjl,tj->tl", G, m)
            dsig = np.einsum("tk,tkl->tl", s / abs_s, G) / sig[:, None]   # d log sig / d h_l
            dLm += c[:, None, None] * (G * sm[:, None, None] + s[:, :, None] * Gm[:, None, :]
                                       - (s * sm[:, None])[:, :, None] * dsig[:, None, :])

        def dL0(i, j):          # d L0_ij / d h_l, shape (T, 3)
            out = A3[:, 0] * G[:, i, :]
            if self.sd > 0:
                out = out + c[:, None] * (G[:, i, :] * s[:, j, None] + s[:, i, None] * G[:, j, :]
                                          - (s[:, i] * s[:, j])[:, None] * dsig)
            return out

        for (i, j), d in zip(pairs, dlist):
            active = d > 0
            if not active.any():
                continue
            use_ij = (L0[:, i, j] >= L0[:, j, i])[:, None]
            dd = np.where(use_ij, dL0(i, j), dL0(j, i)) * active[:, None]
            diff = (m[:, i] - m[:, j])[:, None]
            dLm[:, i, :] += dd * diff
            dLm[:, j, :] -= dd * diff
        return L, dLm

    # -- residual and Jacobian ---------------------------------------------------------
    def evaluate(self, h: np.ndarray, m: np.ndarray, jacobian: bool = True) -> dict:
        r"""Spatial terms at ``(h, m)``: exchange ``E``, transport ``L m``, outflow ``B``
        and, with ``jacobian``, their derivatives (element blocks)."""
        N, t = self.N, self.t
        loc = self.local(h)
        psi = loc["psi"]
        Psi, sigma = self.upwind_psi(loc)
        E = self.V * m * Psi / self.nu
        mT = m[t]
        L, dLm = self.transport(loc["s"], mT if jacobian else None)
        Lm = np.bincount(t.ravel(), weights=np.einsum("tij,tj->ti", L, mT).ravel(), minlength=N)
        # outflow through the open boundary (lumped on the facet)
        gn = -(loc["g"][self.bf_tri] * self.bf_n).sum(axis=1)          # b . n
        out = np.maximum(gn, 0.0)
        bw = self.bf_half * out                                          # (E,)
        B = np.bincount(self.bf_nodes.ravel(), weights=(bw[:, None] * m[self.bf_nodes]).ravel(),
                        minlength=N)
        res = dict(E=E, Psi=Psi, Lm=Lm, B=B, g=loc["g"], psi=psi)
        if not jacobian:
            return res
        # dE_i/dh_l = (V m / nu)_i * sum_T sigma_Ti * (-dq_Til)
        coef = (self.V * m / self.nu)[t]                                 # (T, 3)
        res["dE_dh"] = -(coef * sigma)[:, :, None] * loc["dq"]           # (T, i, l)
        res["dE_dm"] = self.V * Psi / self.nu                            # diagonal
        res["L"] = L
        res["dLm_dh"] = dLm                                              # (T, i, l)
        res["B_diag"] = np.bincount(self.bf_nodes.ravel(), weights=np.repeat(bw, 2),
                                    minlength=N)
        # dB_a/dh_l = half * 1[gn > 0] * m_a * (-dphi_l . n)
        res["dB_dh"] = (self.bf_half * (gn > 0))[:, None, None] * m[self.bf_nodes][:, :, None] \
            * (-self.bf_dn)[:, None, :]                                   # (E, 2, 3)
        return res

    def rhs(self, h: np.ndarray, m: np.ndarray, F: np.ndarray, ev: dict | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
        """Right-hand sides of ``V dh/dt = F_h`` and ``lam V dm/dt = F_m`` (all nodes)."""
        ev = ev if ev is not None else self.evaluate(h, m, jacobian=False)
        Fh = ev["E"] - (self.eps_h * (self.K @ h) if self.eps_h > 0 else 0.0)
        Fm = F - ev["Lm"] - ev["E"] - ev["B"]
        return Fh, Fm

    def residual(self, h, m, h_old, m_old, dt, F, ev):
        """Backward-Euler residual (Dirichlet ``h`` rows replaced by ``h - h0``) and the
        raw ``h`` rows (whose Dirichlet part is the reaction)."""
        Fh, Fm = self.rhs(h, m, F, ev)
        Rh_raw = self.V * (h - h_old) - dt * Fh
        Rh = np.where(self.is_fixed, h - self.h0, Rh_raw)
        Rm = self.lam * self.V * (m - m_old) - dt * Fm
        return np.concatenate((Rh, Rm)), Rh_raw

    def jacobian(self, dt: float, ev: dict) -> sp.csr_matrix:
        """Newton matrix ``d R / d x`` in CSR form."""
        N = self.N
        dEh = ev["dE_dh"]
        hh = (-dt * dEh).ravel()
        if self.eps_h > 0:
            hh = hh + dt * self.eps_h * (self.area[:, None, None] * self.G).ravel()
        mh = (dt * (ev["dLm_dh"] + dEh)).ravel()
        mm = (dt * ev["L"]).ravel()
        diag = np.concatenate((self.V, self.lam * self.V + dt * (ev["dE_dm"] + ev["B_diag"])))
        hm = -dt * ev["dE_dm"]
        bnd = (dt * ev["dB_dh"]).ravel()
        vals = np.concatenate((hh, mh, mm, diag, hm, bnd))
        vals = vals * self._keep
        vals[self._sizes[3]:self._sizes[3] + N] = np.where(self.is_fixed, 1.0, self.V)
        data = np.bincount(self._map, weights=vals, minlength=self._nnz)
        return sp.csr_matrix((data, self._indices, self._indptr), shape=self._shape)


# ---------------------------------------------------------------------------- model
class BCREModel:
    r"""The modified BCRE model (eqs. 20-21 of Prigozhin & Zaltzman 2000) on a Domain.

    Parameters
    ----------
    domain : Domain
        Mesh with open (``h = h0``, free outflow) and wall (no flux) boundary parts.
    k : float, array (T,) or callable f(x, y)
        Tangent of the angle of repose, ``> 0`` (per triangle if an array or function).
    nu : float
        Mean rolling path over the pile size, :math:`\nu = L_P / L > 0`.
    lam : float
        Rolling-layer inertia :math:`\lambda \ge 0` (``0``: quasistationary model).
    eps_h, eps_m : float
        Diffusion coefficients :math:`\varepsilon_h, \varepsilon_m \ge 0`.
    support : float, array (N,) or callable f(x, y)
        Support ``h0`` (nodal), with ``|grad h0| <= k``.
    source : Source, callable w(x, y, t), float or list, optional
        Source intensity ``w >= 0`` (see :func:`femsand.inputs.sources.as_source`).
    rtol, atol : float
        Local error tolerance of the adaptive steps: the estimate ``e`` of the local
        error in ``h`` must satisfy
        :math:`\|e\|_V \le \mathrm{rtol}\,\|h - h_0\|_V + \mathrm{atol}\,|\Omega|^{1/2}`.
    dt0, dt_max : float, optional
        First and largest adaptive step (defaults ``1e-6 t_end`` and ``t_end / 20``).
    newton_tol : float
        Newton stops when the update is below ``newton_tol`` times the size of
        ``h - h0`` and of ``m`` (max norms).
    max_newton : int
        Newton iterations per attempt before the step is retried with ``dt / 4``.
    streamline_diffusion : float
        Factor ``c`` of the streamline diffusion :math:`\delta_T = c\,h_T/(2|b|)`.  The
        discrete upwinding that follows adds at least this much streamwise diffusion
        wherever Galerkin violates the M-matrix property, so factors up to about 0.5
        change nothing; ``1`` adds more (more diffusive, measured 20 % larger errors).
    reg : float
        Relative smoothing of :math:`|s_i|` in the streamline-diffusion parameter.

    Raises
    ------
    InputError
        For ``nu <= 0``, ``lam < 0``, ``eps_h < 0``, ``eps_m < 0``, ``k <= 0``, NaN or
        infinite values, a support steeper than ``k`` or an invalid source.
    """

    def __init__(self, domain: Domain, k=1.0, nu: float = 0.01, lam: float = 0.001,
                 eps_h: float = 0.0, eps_m: float = 0.0, support=0.0,
                 source: SourceLike = None, *, rtol: float = 2e-3, atol: float = 1e-6,
                 dt0: float | None = None, dt_max: float | None = None,
                 newton_tol: float = 1e-9, max_newton: int = 15,
                 streamline_diffusion: float = 0.5, reg: float = 1e-2):
        if not isinstance(domain, Domain):
            raise InputError(f"domain must be a femsand.Domain, got {type(domain).__name__}")
        self.nu = _parameter(nu, "nu", positive=True)
        self.lam = _parameter(lam, "lam", positive=False)
        self.eps_h = _parameter(eps_h, "eps_h", positive=False)
        self.eps_m = _parameter(eps_m, "eps_m", positive=False)
        self.rtol = _parameter(rtol, "rtol", positive=True)
        self.atol = _parameter(atol, "atol", positive=False)
        self.newton_tol = _parameter(newton_tol, "newton_tol", positive=True)
        self.sd = _parameter(streamline_diffusion, "streamline_diffusion", positive=False)
        self.reg = _parameter(reg, "reg", positive=True)
        self.dt0 = None if dt0 is None else _parameter(dt0, "dt0", positive=True)
        self.dt_max = None if dt_max is None else _parameter(dt_max, "dt_max", positive=True)
        if int(max_newton) != max_newton or max_newton < 1:
            raise InputError(f"max_newton must be a positive integer, got {max_newton!r}")
        self.max_newton = int(max_newton)
        if not isinstance(k, bool) and isinstance(k, (int, float, np.integer, np.floating)):
            _parameter(k, "k (tangent of the angle of repose)", positive=True)
        self.domain = domain
        self._boundary_tags = domain.boundary_tags()
        self.space: P1Space = p1_space(domain.mesh)
        self.k = triangle_field(k, self.space, "k (tangent of the angle of repose)")
        self.h0 = nodal_field(support, self.space, "support")
        self.source = as_source(source)
        ratio = diagnostics.slope(self.space, self.h0) / self.k
        if ratio.max() > 1.0 + 1e-9:
            i = int(np.argmax(ratio))
            c = domain.mesh.p[:, domain.mesh.t[:, i]].mean(axis=1)
            raise InputError(
                f"the support is steeper than k on {int((ratio > 1 + 1e-9).sum())} triangle(s) "
                f"(max |grad h0| / k = {ratio.max():.6g} near x={c[0]:.4g}, y={c[1]:.4g}); "
                "supports steeper than the angle of repose are not supported")
        self.disc = _Discretisation(self.space, domain, self.k, self.h0, self.nu, self.lam,
                                    self.eps_h, self.eps_m, self.sd, self.reg)
        self._load_cache: np.ndarray | None = None
        self._lu, self._lu_dt = None, 1.0
        #: Newton tuning (measured on the Fig. 3 runs): reuse the factorisation while the
        #: contraction rate is below ``theta_max`` (2-3x faster than full Newton);
        #: start from the old state, not from a linear extrapolation (``predictor``),
        #: which made Newton diverge more often at the moving pile front.
        self.reuse, self.theta_max, self.predictor = True, 0.3, False

    def __repr__(self) -> str:
        return (f"BCREModel(nu={self.nu}, lam={self.lam}, eps_h={self.eps_h}, "
                f"eps_m={self.eps_m}, {self.domain!r}, source={self.source!r})")

    def load(self, t: float) -> np.ndarray:
        """Nodal source load ``F_i = int w(., t) phi_i`` (cached for steady sources)."""
        if self.source.steady:
            if self._load_cache is None:
                self._load_cache = self.source.load(self.space, t)
            return self._load_cache
        return self.source.load(self.space, t)

    # ------------------------------------------------------------------ one step
    def step(self, h: np.ndarray, m: np.ndarray, t: float, dt: float,
             estimate: bool = True, guess: tuple | None = None) -> "_Step":
        r"""One backward-Euler step from ``(h, m)`` at ``t`` to ``t + dt`` by Newton's method.

        The Newton matrix (the exact Jacobian, assembled and LU-factorised) is reused
        from earlier iterations and steps while the iteration contracts fast (rate
        :math:`\theta < 0.3`) and the step size is within 25 % of the one it was built
        with (a simplified Newton iteration); otherwise it is rebuilt at the current
        iterate.  Returns a :class:`_Step` with the new state, the volume balance of the
        step, the iteration counts and, with ``estimate``, the normalised local error
        estimate.  A Newton failure is reported as ``converged = False``, not raised.
        ``guess`` is an initial iterate ``(h, m)`` (default: the old state).
        """
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return self._newton(h, m, t, dt, estimate, guess)

    def _newton(self, h, m, t, dt, estimate, guess) -> "_Step":
        D = self.disc
        N = D.N
        F = self.load(t + dt)
        x = np.concatenate(guess if guess is not None else (h, m))
        lu = self._lu if (self.reuse and self._lu is not None
                          and abs(dt / self._lu_dt - 1.0) <= 0.25) else None
        fresh = False
        ev = D.evaluate(x[:N], x[N:], jacobian=lu is None)
        R, Rh_raw = D.residual(x[:N], x[N:], h, m, dt, F, ev)
        out = _Step(h=h, m=m, converged=False, iterations=0, solves=0,
                    residual=float(np.abs(R).max()))
        eta_prev = None
        for _ in range(self.max_newton):
            if lu is None:
                if "L" not in ev:
                    ev = D.evaluate(x[:N], x[N:], jacobian=True)
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("error", spla.MatrixRankWarning)
                        lu = spla.splu(D.jacobian(dt, ev).tocsc(), permc_spec="COLAMD")
                except (RuntimeError, spla.MatrixRankWarning):
                    self._lu = None
                    return out
                self._lu, self._lu_dt, fresh = lu, dt, True
                self._lu_at = x.copy()          # where it was built: a checkpoint rebuilds it
                out.factorizations += 1
                eta_prev = None
            dx = lu.solve(-R)
            out.solves += 1
            out.iterations += 1
            if not np.isfinite(dx).all():
                self._lu = None
                return out
            x_prev, R_prev = x, R
            rn_prev = float(np.linalg.norm(R))
            for _ls in range(6):                # backtracking on ||R|| (fresh matrix only)
                x = x_prev + dx
                ev = D.evaluate(x[:N], x[N:], jacobian=False)
                R, Rh_raw = D.residual(x[:N], x[N:], h, m, dt, F, ev)
                rn = float(np.linalg.norm(R))
                if not fresh or (np.isfinite(rn) and rn <= 1.0001 * rn_prev):
                    break
                dx = 0.5 * dx
            out.residual = float(np.abs(R).max())
            scale_h = max(float(np.abs(x[:N] - self.h0).max()), 1e-12)
            scale_m = max(float(np.abs(x[N:]).max()), 1e-12)
            eta = max(float(np.abs(dx[:N]).max()) / scale_h, float(np.abs(dx[N:]).max()) / scale_m)
            theta = eta / eta_prev if eta_prev else 0.0
            eta_prev = eta
            if eta <= self.newton_tol or (0 < theta < 1 and theta / (1 - theta) * eta
                                          <= self.newton_tol):
                out.converged = bool(np.isfinite(x).all())
                break
            if not fresh and theta >= 1.0:
                x, R, lu = x_prev, R_prev, None     # a stale matrix diverges: rebuild it
                continue
            if eta > 1e6:
                self._lu = None             # diverging: give up, the step is retried
                return out
            if theta > self.theta_max or not self.reuse:
                lu = None                   # slow: rebuild the matrix at this iterate
        else:
            return out
        out.h, out.m = x[:N].copy(), x[N:].copy()
        # volume balance: m leaving through Gamma1 plus minus the reaction on Dirichlet rows
        out.outflow = float(dt * ev["B"].sum() - Rh_raw[D.fixed].sum())
        out.inflow = float(dt * F.sum())
        out.ev = ev
        if estimate:
            Fh1, Fm1 = D.rhs(out.h, out.m, F, ev)
            Fh0, Fm0 = D.rhs(h, m, F)
            rhs = 0.5 * dt * np.concatenate((np.where(D.is_fixed, 0.0, Fh1 - Fh0), Fm1 - Fm0))
            e = lu.solve(rhs)
            out.solves += 1
            eh = e[:N]
            V = D.V
            th = out.h - self.h0
            tol = (self.rtol * math.sqrt(float(V @ (th * th)))
                   + self.atol * math.sqrt(float(V.sum())))
            out.error = math.sqrt(float(V @ (eh * eh))) / tol
        return out

    # ------------------------------------------------------------------ time loop
    def run(self, t_end: float, dt: float | None = None, output: str | None = None,
            progress: bool = False, *, save_at=(), callback: Callable | None = None,
            checkpoint: str | None = None, checkpoint_every: int = 10,
            resume: str | None = None) -> BCREResult:
        """Integrate from ``t = 0`` (``h = h0``, ``m = 0``) to ``t_end``.

        Parameters
        ----------
        t_end : float
            Final time.
        dt : float, optional
            Fixed step (the last one shortened to end at ``t_end``).  By default the
            steps are adaptive (local error control, see the class parameters).  A
            fixed step whose Newton iteration fails is split in halves.
        output : str, optional
            Prefix of the VTK series: ``"out/bcre"`` writes ``out/bcre.pvd`` and one VTU
            per accepted step (point data ``h``, ``thickness``, ``m``, ``support``,
            ``boundary``, ``exchange``; cell data ``slope``, ``psi``, ``flux``, ``k``).
        progress : bool
            Show a progress bar.
        save_at : sequence of float
            Times at which the steps land exactly and the state is kept in
            ``result.snapshots``.
        callback : callable, optional
            Called as ``callback(t, h, m)`` after every accepted step.
        checkpoint : str, optional
            File (``.npz``) that receives the full state (fields, step size, the state
            the Newton matrix was built at, the diagnostics so far) every
            ``checkpoint_every`` accepted steps, at the end and on interruption.
        resume : str, optional
            Checkpoint to continue from (same model, ``t_end``, ``dt`` and ``save_at``);
            the resumed run repeats the uninterrupted one to round-off.

        Raises
        ------
        InputError
            For a non-positive or non-finite ``t_end`` or ``dt``.
        ConvergenceError
            If Newton's method fails even with a step ``1e-10 t_end`` (the message names
            the time, the step and the residual).
        """
        grid = time_grid(t_end, dt if dt is not None else t_end)
        t_end = float(grid[-1])
        save = sorted(float(s) for s in np.atleast_1d(np.asarray(save_at, dtype=float)))
        if any(not (0 < s <= t_end) for s in save):
            raise InputError(f"save_at times must lie in (0, t_end = {t_end:g}], got {save}")
        marks = np.unique(np.concatenate((grid[1:] if dt is not None else [t_end], save)))
        adaptive = dt is None
        dt_max = self.dt_max or t_end / 20.0
        h_step = (self.dt0 or 1e-6 * t_end) if adaptive else float(dt)
        dt_min = 1e-10 * t_end

        if int(checkpoint_every) != checkpoint_every or checkpoint_every < 1:
            raise InputError(f"checkpoint_every must be a positive integer, got {checkpoint_every!r}")
        h, m = self.h0.copy(), np.zeros(self.disc.N)
        self._lu, self._lu_at = None, None
        rec = _Recorder(self.space, self.h0, self.k, self.lam)
        rec.start(h, m)
        snapshots = []
        t, imark, prev = 0.0, 0, None
        entries = None
        if resume is not None:
            t, imark, h_step, h, m, prev, entries = self._restore(resume, marks, rec, snapshots)
        writer = None
        if output:
            writer = SeriesWriter(output, self.domain.mesh.p, self.domain.mesh.t, entries=entries)
            if len(writer.entries) < rec.accepted + 1:
                writer.write(t, *self.fields(h, m))

        def checkpoint_now():
            self._save(checkpoint, marks, t, imark, h_step, h, m, prev, rec, snapshots, writer)

        bar = Progress(t_end, progress, desc="bcre")
        bar.update(t)
        tic = _time.perf_counter()
        try:
            while imark < marks.size:
                target = float(marks[imark])
                tau = min(h_step, target - t)
                if target - t - tau < 1e-3 * tau:      # do not leave a sliver before a mark
                    tau = target - t
                guess = None
                if prev is not None and self.predictor:    # extrapolate the last step
                    c = tau / prev[2]
                    gh = h + c * (h - prev[0])
                    gh[self.disc.fixed] = self.h0[self.disc.fixed]
                    guess = (gh, np.maximum(m + c * (m - prev[1]), 0.0))
                st = self.step(h, m, t, tau, estimate=adaptive, guess=guess)
                rec.attempt(st)
                if not st.converged or (adaptive and st.error > 1.0):
                    rec.rejected += 1
                    if not st.converged:
                        h_step = 0.25 * tau if adaptive else 0.5 * tau
                    else:
                        h_step = tau * max(0.1, min(0.5, 0.9 / math.sqrt(st.error)))
                    if h_step < dt_min:
                        if checkpoint:
                            checkpoint_now()        # the last good state
                        what = ("Newton did not converge" if not st.converged else
                                f"error estimate {st.error:.3g} > 1")
                        raise ConvergenceError(
                            f"BCRE step {rec.accepted + 1} from t = {t:.6g} with dt = {tau:.3g} "
                            f"failed ({what}; Newton residual {st.residual:.3e} after "
                            f"{st.iterations} iterations) and the next step would be below "
                            f"dt_min = {dt_min:.2g}", residual=st.residual,
                            iterations=st.iterations)
                    continue
                landed = tau == target - t
                t = target if landed else t + tau
                prev = (h, m, tau)
                h, m = st.h, st.m
                rec.accept(t, tau, st, h, m)
                if landed:
                    if target in save:
                        snapshots.append((t, h.copy(), m.copy()))
                    imark += 1
                if writer:
                    writer.write(t, *self.fields(h, m, st.ev))
                    write_history_csv(writer.pvd.with_suffix(".csv"), rec.history())
                if adaptive:
                    fac = 0.9 / math.sqrt(max(st.error, 1e-8))
                    fac = 1.0 if 1.0 <= fac <= 1.2 else min(4.0, max(0.2, fac))
                    h_step = min(dt_max, max(h_step, tau) * fac if landed else tau * fac)
                else:
                    h_step = min(float(dt), 2.0 * h_step)
                if checkpoint and (rec.accepted % checkpoint_every == 0 or imark == marks.size):
                    checkpoint_now()
                if callback is not None:
                    callback(t, h, m)
                bar.update(t, dt=f"{tau:.3g}", newton=st.iterations,
                           balance=f"{rec.balance():.1e}")
        except KeyboardInterrupt:
            if checkpoint:
                checkpoint_now()
            raise
        finally:
            bar.close()
        return rec.result(h, m, self.lam, snapshots, _time.perf_counter() - tic,
                          self.domain, str(writer.pvd) if writer else None)

    _REC = ("times", "vol", "mvol", "inflow", "outflow", "slope", "min_m", "dts", "iters",
            "solves", "errs")

    def _save(self, path, marks, t, imark, h_step, h, m, prev, rec, snapshots, writer) -> None:
        data = dict(marks=marks, t=t, imark=imark, h_step=h_step, h=h, m=m,
                    totals=np.array([rec.rejected, rec.total_iters, rec.total_solves,
                                     rec.total_factorizations]))
        data.update({f"rec_{k}": np.asarray(getattr(rec, k), dtype=float) for k in self._REC})
        if prev is not None:
            data.update(prev_h=prev[0], prev_m=prev[1], prev_tau=prev[2])
        if self._lu is not None and self._lu_at is not None:
            data.update(lu_at=self._lu_at, lu_dt=self._lu_dt)
        if snapshots:
            data.update(snap_t=np.array([s[0] for s in snapshots]),
                        snap_h=np.array([s[1] for s in snapshots]),
                        snap_m=np.array([s[2] for s in snapshots]))
        if writer is not None:
            entries = writer.entries[:rec.accepted + 1]
            data.update(pvd_times=np.array([e[0] for e in entries]),
                        pvd_files=np.array([e[1] for e in entries], dtype=str))
        save_checkpoint(path, data)

    def _restore(self, path, marks, rec, snapshots):
        d = load_checkpoint(path)
        if "marks" not in d or d["marks"].shape != marks.shape or \
                not np.allclose(d["marks"], marks, rtol=0, atol=1e-12 * marks[-1]):
            raise InputError(f"checkpoint {path} was written for other times (t_end, dt or "
                             "save_at differ); resume with the same run parameters")
        if d["h"].shape != (self.disc.N,):
            raise InputError(f"checkpoint {path} was written for another mesh "
                             f"({d['h'].size} nodes)")
        for k in self._REC:
            v = d[f"rec_{k}"]
            setattr(rec, k, [int(x) for x in v] if k in ("iters", "solves") else list(v))
        rec.rejected, rec.total_iters, rec.total_solves, rec.total_factorizations = \
            (int(x) for x in d["totals"])
        prev = (d["prev_h"], d["prev_m"], float(d["prev_tau"])) if "prev_h" in d else None
        if "lu_at" in d:            # rebuild the reused Newton matrix where it was built
            x, dt = d["lu_at"], float(d["lu_dt"])
            ev = self.disc.evaluate(x[:self.disc.N], x[self.disc.N:], jacobian=True)
            self._lu = spla.splu(self.disc.jacobian(dt, ev).tocsc(), permc_spec="COLAMD")
            self._lu_dt, self._lu_at = dt, x
        if "snap_t" in d:
            snapshots.extend(zip(d["snap_t"].tolist(), d["snap_h"], d["snap_m"]))
        entries = (list(zip(d["pvd_times"].tolist(), d["pvd_files"].tolist()))
                   if "pvd_files" in d else None)
        return (float(d["t"]), int(d["imark"]), float(d["h_step"]), d["h"], d["m"], prev,
                entries)

    def fields(self, h: np.ndarray, m: np.ndarray, ev: dict | None = None
               ) -> tuple[dict, dict]:
        """Point and cell data written to VTK for the state ``(h, m)``."""
        ev = ev if ev is not None else self.disc.evaluate(h, m, jacobian=False)
        g = ev["g"]
        mT = m[self.domain.mesh.t].mean(axis=0)
        point = {"h": h, "thickness": h - self.h0, "m": m, "support": self.h0,
                 "exchange": m * ev["Psi"] / self.nu, "boundary": self._boundary_tags}
        cell = {"slope": np.hypot(g[:, 0], g[:, 1]), "psi": ev["psi"],
                "flux": -mT[:, None] * g, "k": self.k}
        return point, cell


@dataclass
class _Step:
    """Outcome of one step attempt."""

    h: np.ndarray
    m: np.ndarray
    converged: bool
    iterations: int
    solves: int
    residual: float
    outflow: float = 0.0
    inflow: float = 0.0
    error: float = float("nan")
    ev: dict | None = None
    factorizations: int = 0


class _Recorder:
    """Collects the per-step diagnostics of a run."""

    def __init__(self, space: P1Space, h0: np.ndarray, k: np.ndarray, lam: float):
        self.S, self.h0, self.k, self.lam = space, h0, k, lam
        self.times, self.vol, self.mvol, self.inflow, self.outflow = [], [], [], [], []
        self.slope, self.min_m, self.dts, self.iters, self.solves, self.errs = \
            [], [], [], [], [], []
        self.rejected = self.total_iters = self.total_solves = self.total_factorizations = 0

    def _state(self, h, m):
        self.vol.append(diagnostics.volume(self.S, h - self.h0))
        self.mvol.append(self.S.integrate(m))
        self.slope.append(diagnostics.max_slope_ratio(self.S, h, self.k))
        self.min_m.append(float(m.min()))

    def start(self, h, m):
        self.times.append(0.0)
        self.inflow.append(0.0)
        self.outflow.append(0.0)
        self._state(h, m)

    def attempt(self, st: _Step):
        self.total_iters += st.iterations
        self.total_solves += st.solves
        self.total_factorizations += st.factorizations

    def accept(self, t, dt, st: _Step, h, m):
        self.times.append(t)
        self.inflow.append(self.inflow[-1] + st.inflow)
        self.outflow.append(self.outflow[-1] + st.outflow)
        self._state(h, m)
        self.dts.append(dt)
        self.iters.append(st.iterations)
        self.solves.append(st.solves)
        self.errs.append(st.error)

    @property
    def accepted(self) -> int:
        return len(self.dts)

    def history(self) -> dict:
        """Columns of the history CSV written next to the PVD."""
        a = np.asarray
        vol = a(self.vol) + self.lam * a(self.mvol)
        return {"time": a(self.times), "volume": a(self.vol), "rolling_volume": a(self.mvol),
                "inflow": a(self.inflow), "outflow": a(self.outflow),
                "balance_error": diagnostics.balance_error(vol, a(self.inflow), a(self.outflow))}

    def balance(self) -> float:
        """Relative mass-balance error after the last step."""
        return float(diagnostics.balance_error(self.vol[-1] + self.lam * self.mvol[-1],
                                               self.inflow[-1], self.outflow[-1]))

    def result(self, h, m, lam, snapshots, seconds, domain, output) -> BCREResult:
        a = np.asarray
        return BCREResult(
            times=a(self.times), h=h, m=m, h0=self.h0.copy(), volume=a(self.vol),
            rolling_volume=a(self.mvol), inflow=a(self.inflow), outflow=a(self.outflow),
            lam=lam, step_sizes=a(self.dts), newton_iterations=a(self.iters, dtype=int),
            linear_solves=a(self.solves, dtype=int), accepted=len(self.dts),
            rejected=self.rejected, total_newton_iterations=self.total_iters,
            total_linear_solves=self.total_solves,
            total_factorizations=self.total_factorizations, error_estimates=a(self.errs),
            max_slope_ratio=a(self.slope), min_m=a(self.min_m), snapshots=snapshots,
            seconds=seconds, domain=domain, output=output)


# ---------------------------------------------------------------------------- meshes
def quarter_disk(radius: float = 1.5, h: float = 0.03, *, h_center: float | None = None,
                 r_center: float = 0.1, r_pile: float | None = None,
                 h_outer: float | None = None) -> Domain:
    r"""Graded unstructured mesh of the quarter disc :math:`x, y \ge 0, r \le R` (gmsh).

    The straight edges ``x = 0`` and ``y = 0`` are walls (boundary group ``"wall"``), the
    arc is open (group ``"open"``).  For a problem symmetric in ``x`` and ``y`` (a source
    and support symmetric about both axes) this is exactly the full disc, four times
    cheaper: the symmetry planes carry no flux.  A source centred at the origin keeps
    only its quarter inside the domain, so e.g. ``DiskSource((0, 0), a, rate=Q)`` feeds
    ``Q / 4`` here, which is a pile of the full-disc rate ``Q``.

    Parameters
    ----------
    radius : float
        Disc radius ``R``.
    h : float
        Mesh size in the pile region ``r_center < r < r_pile``.
    h_center : float, optional
        Size at the origin, within ``r_center`` (default ``h / 3``), growing linearly to
        ``h`` over the next ``4 (h - h_center)`` in ``r``.
    r_pile : float, optional
        Radius beyond which the size grows linearly to ``h_outer`` at ``R``
        (default: ``R``, no coarsening).
    h_outer : float, optional
        Size at the arc (default ``h``).
    """
    from femsand.mesh.shapes import quarter_disk_mesh

    for name, v in (("radius", radius), ("h", h), ("r_center", r_center)):
        _parameter(v, name, positive=True)
    hc = h / 3.0 if h_center is None else _parameter(h_center, "h_center", positive=True)
    rp = radius if r_pile is None else _parameter(r_pile, "r_pile", positive=True)
    ho = h if h_outer is None else _parameter(h_outer, "h_outer", positive=True)
    mesh = quarter_disk_mesh(radius, h, hc, r_center, rp, ho)
    return Domain(mesh, open="open", wall="wall")


# ---------------------------------------------------------------------------- profiles
def radial_profile(domain: Domain, u: np.ndarray, r: np.ndarray,
                   center=(0.0, 0.0)) -> np.ndarray:
    """Azimuthal mean of the P1 field ``u`` at radii ``r`` (exact P1 evaluation on rays
    spread over the angles the domain covers)."""
    from femsand.mesh.p1 import locate_points

    r = np.asarray(r, dtype=float)
    p = domain.mesh.p
    ang = np.arctan2(p[1] - center[1], p[0] - center[0])
    lo, hi = ang.min(), ang.max()
    th = lo + (hi - lo) * (np.arange(16) + 0.5) / 16
    pts = np.column_stack(((center[0] + np.outer(r, np.cos(th))).ravel(),
                           (center[1] + np.outer(r, np.sin(th))).ravel()))
    tri, bary = locate_points(domain.mesh, pts)
    vals = np.where(tri >= 0, (u[domain.mesh.t[:, np.maximum(tri, 0)]].T * bary).sum(1), np.nan)
    return np.nanmean(vals.reshape(r.size, th.size), axis=1)


def radial_l2_error(domain: Domain, u: np.ndarray, r_ref: np.ndarray, u_ref: np.ndarray,
                    center=(0.0, 0.0)) -> float:
    r"""Relative :math:`L^2(\Omega)` distance of the nodal field ``u`` to the radial
    profile ``u_ref(r_ref)``: :math:`\|u - I u_{ref}\|_M / \|I u_{ref}\|_M`, with
    ``I`` the P1 interpolation and ``M`` the consistent mass matrix."""
    from femsand.mesh.p1 import p1_space

    M = p1_space(domain.mesh).M
    p = domain.mesh.p
    ref = np.interp(np.hypot(p[0] - center[0], p[1] - center[1]), r_ref, u_ref)
    e = u - ref
    return float(np.sqrt(e @ (M @ e) / (ref @ (M @ ref))))


def tail_length(r: np.ndarray, h: np.ndarray, level: float = 1e-3,
                band: tuple[float, float] = (0.3, 0.7)) -> tuple[float, float, float]:
    """Tail of a pile profile: the front minus the foot of the straight flank.

    Parameters
    ----------
    r, h : ndarray
        A radial profile (``r`` increasing), e.g. from :func:`radial_profile`.
    level : float
        The front is where ``h`` falls below ``level`` times the apex height.
    band : (float, float)
        The straight flank is fitted (least squares, a line in ``r``) where
        ``band[0] H < h < band[1] H``; its zero is the foot.

    Returns
    -------
    tail, front, foot : float
    """
    r, h = np.asarray(r, dtype=float), np.asarray(h, dtype=float)
    H = float(np.nanmax(h))
    sel = (h > band[0] * H) & (h < band[1] * H)
    slope, icpt = np.polyfit(r[sel], h[sel], 1)
    foot = -icpt / slope
    above = np.nonzero(h > level * H)[0]
    i = above[-1]
    if i + 1 < r.size:       # interpolate the crossing
        front = r[i] + (h[i] - level * H) / (h[i] - h[i + 1]) * (r[i + 1] - r[i])
    else:
        front = r[i]
    return float(front - foot), float(front), float(foot)
