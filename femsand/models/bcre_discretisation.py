r"""Space discretisation of the modified BCRE model: vectorised residual and exact
Jacobian of one backward-Euler step on P1 (see :mod:`femsand.models.bcre` for the
scheme: upwinded exchange, streamline diffusion with discrete upwinding, open-boundary
outflow)."""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from femsand.mesh.domain import Domain
from femsand.mesh.p1 import P1Space

__all__ = ["BCREDiscretisation"]


class BCREDiscretisation:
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

    def __init__(
        self,
        space: P1Space,
        domain: Domain,
        k: np.ndarray,
        h0: np.ndarray,
        nu: float,
        lam: float,
        eps_h: float,
        eps_m: float,
        sd: float,
        reg: float,
        c0: float = 0.1,
        sharpness: float = 1000.0,
    ):
        mesh = domain.mesh
        self.space = space
        self.N = N = mesh.p.shape[1]
        self.t = mesh.t.T.copy()  # (T, 3)
        self.area = A = space.area
        self.dphi = space.dphi  # (T, 3, 2)
        self.G = np.einsum("tid,tjd->tij", self.dphi, self.dphi)  # grad phi_i . grad phi_j
        self.V = space.node_volumes()
        self.k2 = k**2
        self.h0 = h0
        self.nu, self.lam, self.eps_h, self.eps_m, self.sd = nu, lam, eps_h, eps_m, sd
        # smoothing scale of |s| in the streamline diffusion
        self.a = reg * k / np.sqrt(4.0 * A / math.sqrt(3.0))
        self.dphi_norm = np.linalg.norm(self.dphi, axis=2)  # (T, 3)
        self.g_eps2 = (1e-6 * k) ** 2
        self.c0 = c0
        self.sharpness = sharpness
        self.omega = A[:, None] / (3.0 * self.V[self.t])  # area weights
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
        nodes = mesh.facets[:, f].T  # (E, 2)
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
        self.bf_n = n.T  # (E, 2)

    # -- sparsity pattern ---------------------------------------------------------
    def _pattern_setup(self) -> None:
        N, t = self.N, self.t
        ri = np.repeat(t, 3, axis=1).ravel()  # (T*9,) row node of (i, l)
        ci = np.tile(t, (1, 3)).ravel()  # column node
        E = self.bf_nodes.shape[0]
        b_rows = np.repeat(self.bf_nodes, 3, axis=1).ravel()  # (E*2*3,)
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
    def local(self, h: np.ndarray, derivatives: bool = True) -> dict:
        r"""Per-triangle gradient ``g``, ``s_i = g . grad phi_i``, :math:`\psi_T`, and the
        upwind slope seen from each vertex with its derivatives.

        The slope that vertex ``i`` sees in ``T`` is :math:`q_{T,i} = \chi_{T,i}|g_T|^2/k^2`,
        with :math:`\chi = S(\cos\theta_{T,i} / c_0)`, :math:`\cos\theta = s_i / (|g|\,
        |\nabla\phi_i|)` and ``S`` the C1 smoothstep: ``1`` if ``i`` is uphill in ``T``,
        ``0`` if it is at the bottom (raising it would flatten ``T``).  The derivatives
        ``dq`` (T, 3, 3) only with ``derivatives``.
        """
        dphi = self.dphi
        g = np.einsum("tid,ti->td", dphi, h[self.t])  # (T, 2)
        s = np.einsum("tid,td->ti", dphi, g)  # (T, 3)
        g2 = (g * g).sum(axis=1)
        psi = 1.0 - g2 / self.k2
        gn = np.sqrt(g2 + self.g_eps2)
        cos = s / (gn[:, None] * self.dphi_norm)
        x = np.clip(cos / self.c0, 0.0, 1.0)
        chi = x * x * (3.0 - 2.0 * x)
        q = chi * (g2 / self.k2)[:, None]
        if not derivatives:
            return dict(g=g, s=s, psi=psi, q=q)
        dchi_dx = 6.0 * x * (1.0 - x) / self.c0
        # d cos_i / d h_l = G_il / (|g| |dphi_i|) - s_i s_l / (|g|^3 |dphi_i|)
        dcos = (self.G - (s / gn[:, None] ** 2)[:, :, None] * s[:, None, :]) / (
            gn[:, None] * self.dphi_norm
        )[:, :, None]
        dq = (
            dchi_dx[:, :, None] * dcos * (g2 / self.k2)[:, None, None]
            + chi[:, :, None] * (2.0 * s / self.k2[:, None])[:, None, :]
        )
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
        pv = 1.0 - loc["q"]  # (T, 3)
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
        L0 = np.repeat(As3[:, :, None], 3, axis=2)  # C_ij = A s_i / 3
        if self.sd > 0:
            abs_s = np.sqrt(s * s + (self.a * self.a)[:, None])
            sig = abs_s.sum(axis=1)  # 1 / delta_T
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
        dLm = A3 * G * m.sum(axis=1)[:, None, None]  # C part
        if self.sd > 0:
            sm = (s * m).sum(axis=1)
            Gm = np.einsum("tjl,tj->tl", G, m)
            dsig = np.einsum("tk,tkl->tl", s / abs_s, G) / sig[:, None]  # d log sig / d h_l
            dLm += c[:, None, None] * (
                G * sm[:, None, None]
                + s[:, :, None] * Gm[:, None, :]
                - (s * sm[:, None])[:, :, None] * dsig[:, None, :]
            )

        def dL0(i, j):  # d L0_ij / d h_l, shape (T, 3)
            out = A3[:, 0] * G[:, i, :]
            if self.sd > 0:
                out = out + c[:, None] * (
                    G[:, i, :] * s[:, j, None]
                    + s[:, i, None] * G[:, j, :]
                    - (s[:, i] * s[:, j])[:, None] * dsig
                )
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
        loc = self.local(h, derivatives=jacobian)
        psi = loc["psi"]
        Psi, sigma = self.upwind_psi(loc)
        E = self.V * m * Psi / self.nu
        mT = m[t]
        L, dLm = self.transport(loc["s"], mT if jacobian else None)
        Lm = np.bincount(t.ravel(), weights=np.einsum("tij,tj->ti", L, mT).ravel(), minlength=N)
        # outflow through the open boundary (lumped on the facet)
        gn = -(loc["g"][self.bf_tri] * self.bf_n).sum(axis=1)  # b . n
        out = np.maximum(gn, 0.0)
        bw = self.bf_half * out  # (E,)
        B = np.bincount(
            self.bf_nodes.ravel(), weights=(bw[:, None] * m[self.bf_nodes]).ravel(), minlength=N
        )
        res = dict(E=E, Psi=Psi, Lm=Lm, B=B, g=loc["g"], psi=psi)
        if not jacobian:
            return res
        # dE_i/dh_l = (V m / nu)_i * sum_T sigma_Ti * (-dq_Til)
        coef = (self.V * m / self.nu)[t]  # (T, 3)
        res["dE_dh"] = -(coef * sigma)[:, :, None] * loc["dq"]  # (T, i, l)
        res["dE_dm"] = self.V * Psi / self.nu  # diagonal
        res["L"] = L
        res["dLm_dh"] = dLm  # (T, i, l)
        res["B_diag"] = np.bincount(self.bf_nodes.ravel(), weights=np.repeat(bw, 2), minlength=N)
        # dB_a/dh_l = half * 1[gn > 0] * m_a * (-dphi_l . n)
        res["dB_dh"] = (
            (self.bf_half * (gn > 0))[:, None, None]
            * m[self.bf_nodes][:, :, None]
            * (-self.bf_dn)[:, None, :]
        )  # (E, 2, 3)
        return res

    def rhs(
        self, h: np.ndarray, m: np.ndarray, F: np.ndarray, ev: dict | None = None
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
        vals[self._sizes[3] : self._sizes[3] + N] = np.where(self.is_fixed, 1.0, self.V)
        data = np.bincount(self._map, weights=vals, minlength=self._nnz)
        return sp.csr_matrix((data, self._indices, self._indptr), shape=self._shape)
