r"""Space discretisation of the modified BCRE model: vectorised residual and exact
Jacobian of one backward-Euler step on P1 (see :mod:`femsand.models.bcre` for the
scheme: upwinded exchange, streamline diffusion with discrete upwinding, open-boundary
outflow).

Every term of the ``m`` balance but the mass is linear in ``m``: the exchange
:math:`E_i = V_i m_i \Psi_i / \nu`, the transport ``L(h) m`` and the outflow ``B``, and
so are their derivatives with respect to ``h``.  They vanish identically on a triangle
none of whose vertices carries rolling grains, so they are evaluated on the *active*
triangles only (a vertex with ``m != 0``): the residual costs :math:`O(\#\text{active})`
plus a few nodal vector operations, and its values are those of the whole-mesh sums (the
skipped contributions are exact zeros).  The residual applies ``L`` edge by edge without
forming its element matrices (:meth:`BCREDiscretisation.transport_apply`).  Only the
Newton matrix needs whole-mesh terms:
:math:`\partial_m E_i = V_i \Psi_i/\nu` at every node and the transport operator
``L(h)`` on every triangle where it does not vanish (``grad h != 0``, or every
triangle if :math:`\varepsilon_m > 0`).
"""

from __future__ import annotations

import math
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp

from femsand.mesh.domain import Domain
from femsand.mesh.p1 import P1Space
from femsand.solvers.ordering import nested_dissection

__all__ = ["BCREDiscretisation"]


def _take(a: np.ndarray, tri: np.ndarray | None) -> np.ndarray:
    """Rows ``tri`` of a per-triangle array (all of it for ``tri = None``)."""
    return a if tri is None else a[tri]


class BCREDiscretisation:
    r"""Vectorised residual and Jacobian of one backward-Euler step.

    Unknowns ``x = [h (N), m (N)]``; rows of ``h`` on the open boundary are Dirichlet
    rows ``h_i - h0_i``.  Residual of a step of size ``dt`` from ``(h^n, m^n)``:

    .. math::

        R_{h,i} &= V_i (h_i - h^n_i) - \Delta t\,(E_i - \varepsilon_h (K h)_i), \\
        R_{m,i} &= \lambda V_i (m_i - m^n_i)
                   + \Delta t\,((L(h) m)_i + E_i + B_i - F_i).

    The terms linear in ``m`` (``E``, ``L m``, ``B`` and their ``h`` derivatives) are
    evaluated on the triangles with a vertex where ``m != 0`` only (they vanish
    elsewhere).  The Jacobian is assembled into a sparsity pattern fixed at
    construction: the element blocks are scattered through precomputed positions in
    the CSR data array with one ``bincount``; the constant diffusion
    :math:`\varepsilon_h K` is scattered once.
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
        c0: float = 0.3,
        sharpness: float = 1000.0,
    ):
        mesh = domain.mesh
        self.space = space
        self.N = N = mesh.p.shape[1]
        self.t = mesh.t.T.copy()  # (T, 3)
        self._tc = np.ascontiguousarray(mesh.t)  # (3, T): vertex columns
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
        self.bf_dphi = self.dphi[tri]  # (E, 3, 2)
        # d(g_T . n)/dh_l for the vertices l of T: dphi_l . n   (E, 3)
        self.bf_dn = np.einsum("eld,de->el", self.bf_dphi, n)
        self.bf_n = n.T  # (E, 2)

    # -- sparsity pattern ---------------------------------------------------------
    def _pattern_setup(self) -> None:
        """The CSR pattern of the Newton matrix and, per block, the position in its
        data array of every element entry: ``_pos_hh``, ``_pos_mh``, ``_pos_mm``
        (T, 9) for the ``(h, h)``, ``(m, h)``, ``(m, m)`` element blocks (row-major
        local pairs ``(i, l)``), ``_pos_diag`` (2N), ``_pos_hm`` (N), ``_pos_b`` (E, 6)
        for the outflow derivatives."""
        N, t = self.N, self.t
        T = t.shape[0]
        ri = np.repeat(t, 3, axis=1).ravel()  # (T*9,) row node of (i, l)
        ci = np.tile(t, (1, 3)).ravel()  # column node
        E = self.bf_nodes.shape[0]
        b_rows = np.repeat(self.bf_nodes, 3, axis=1).ravel()  # (E*2*3,)
        b_cols = np.tile(self.t[self.bf_tri], (1, 2)).ravel()
        diag = np.arange(2 * N)
        rows = np.concatenate([ri, N + ri, N + ri, diag, np.arange(N), N + b_rows])
        cols = np.concatenate([ci, ci, N + ci, diag, N + np.arange(N), b_cols])
        key = rows.astype(np.int64) * (2 * N) + cols
        uniq, pos = np.unique(key, return_inverse=True)
        self._shape = (2 * N, 2 * N)
        r, c = np.divmod(uniq, 2 * N)
        csr = sp.csr_matrix((np.ones(uniq.size), (r, c)), shape=self._shape)
        csr.sort_indices()
        # unique keys (sorted by row, then column) are in CSR data order
        self._indptr, self._indices = csr.indptr, csr.indices
        self._nnz = uniq.size
        cut = np.cumsum([0, 9 * T, 9 * T, 9 * T, 2 * N, N, 6 * E])
        blocks = [pos[a:b] for a, b in zip(cut[:-1], cut[1:])]
        self._pos_hh, self._pos_mh, self._pos_mm = (b.reshape(T, 9) for b in blocks[:3])
        self._pos_diag, self._pos_hm = blocks[3], blocks[4]
        self._pos_b = blocks[5].reshape(E, 6)
        # data positions of the Dirichlet h rows (replaced by identity rows)
        row_of = np.repeat(np.arange(2 * N), np.diff(self._indptr))
        self._pos_fixed = np.flatnonzero((row_of < N) & self.is_fixed[np.minimum(row_of, N - 1)])
        # eps_h K scattered into the pattern once
        self._K_data = None
        if self.eps_h > 0:
            self._K_data = np.bincount(
                self._pos_hh.ravel(),
                weights=(self.area[:, None, None] * self.G).ravel(),
                minlength=self._nnz,
            )

    @cached_property
    def ordering(self) -> np.ndarray:
        """Fill-reducing order of the unknowns for the factorisations of the Newton
        matrix: a nested dissection of the mesh nodes, ``h_i`` and ``m_i`` of a node
        next to each other (``[h_a, m_a, h_b, m_b, ...]``)."""
        nd = nested_dissection(self.space.mesh.p.T, self.K)
        order = np.empty(2 * self.N, dtype=np.int64)
        order[0::2], order[1::2] = nd, nd + self.N
        return order

    # -- element quantities ---------------------------------------------------------
    def active_triangles(self, m: np.ndarray) -> np.ndarray:
        """Indices of the triangles with a vertex where ``m != 0`` (ascending)."""
        nz = m != 0
        tc = self._tc
        return np.flatnonzero(nz[tc[0]] | nz[tc[1]] | nz[tc[2]])

    def local(self, h: np.ndarray, tri: np.ndarray | None = None, derivatives: bool = True) -> dict:
        r"""Per-triangle gradient ``g``, ``s_i = g . grad phi_i``, :math:`\psi_T`, and the
        upwind slope seen from each vertex with its derivatives, on the triangles
        ``tri`` (all for ``None``).

        The slope that vertex ``i`` sees in ``T`` is :math:`q_{T,i} = \chi_{T,i}|g_T|^2/k^2`,
        with :math:`\chi = S(\cos\theta_{T,i} / c_0)`, :math:`\cos\theta = s_i / (|g|\,
        |\nabla\phi_i|)` and ``S`` the C1 smoothstep: ``1`` if ``i`` is uphill in ``T``,
        ``0`` if it is at the bottom (raising it would flatten ``T``).  The derivatives
        ``dq`` (T, 3, 3) only with ``derivatives``.
        """
        dphi = _take(self.dphi, tri)
        k2 = _take(self.k2, tri)
        g = np.einsum("tid,ti->td", dphi, h[_take(self.t, tri)])  # (T, 2)
        s = np.einsum("tid,td->ti", dphi, g)  # (T, 3)
        g2 = (g * g).sum(axis=1)
        psi = 1.0 - g2 / k2
        gn = np.sqrt(g2 + _take(self.g_eps2, tri))
        cos = s / (gn[:, None] * _take(self.dphi_norm, tri))
        x = np.clip(cos / self.c0, 0.0, 1.0)
        chi = x * x * (3.0 - 2.0 * x)
        q = chi * (g2 / k2)[:, None]
        loc = dict(g=g, s=s, psi=psi, q=q, g2=g2, gn=gn, x=x, chi=chi)
        if derivatives:
            loc["dq"] = self.slope_derivatives(loc, tri)
        return loc

    def slope_derivatives(self, loc: dict, tri: np.ndarray | None = None) -> np.ndarray:
        r"""``dq[T, i, l]`` :math:`= \partial q_{T,i} / \partial h_l` from the element
                quantities ``loc`` of :meth:`local` on the triangles ``tri``:

                .. math::  \partial_l q_i = S'(x_i)\,rac{|g|^2}{c_0 k^2}\,\partial_l\cos	heta_i
                           + \chi_i rac{2 s_l}{k^2}, \qquad
                           \partial_l \cos	heta_i = rac{G_{il} - s_i s_l / |g|^2}
                           {|g|\,|
        abla\phi_i|}.
        """
        s, g2, gn, x, chi = loc["s"], loc["g2"], loc["gn"], loc["x"], loc["chi"]
        k2 = _take(self.k2, tri)
        # S'(x) |g|^2 / (c0 k^2 |g| |dphi_i|)   (T, 3); zero where x is clipped
        w = (6.0 * x * (1.0 - x) / self.c0) * (g2 / k2)[:, None]
        w /= gn[:, None] * _take(self.dphi_norm, tri)
        dq = _take(self.G, tri) - (s / (gn * gn)[:, None])[:, :, None] * s[:, None, :]
        dq *= w[:, :, None]
        dq += chi[:, :, None] * (2.0 * s / k2[:, None])[:, None, :]
        return dq

    def upwind_psi(
        self, q: np.ndarray, tri: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        r"""Node value :math:`\Psi_i = \operatorname{softmin}_{T \ni i}(1 - q_{T,i})` and
        the softmin weights :math:`\sigma_{T,i}` (``d Psi_i / d psi_{T,i}``) from the
        slopes ``q`` of the triangles ``tri`` (all for ``None``).

        :math:`\Psi_i = \mu_i - \frac1p \log \sum_T \omega_{T,i}
        e^{-p(\psi_{T,i} - \mu_i)}` with :math:`\mu_i = \min_T \psi_{T,i}` and area
        weights :math:`\omega_{T,i} = |T| / (3 V_i)`: between the minimum and the minimum
        plus :math:`\log(1/\omega)/p`.  ``Psi_i`` is exact at the nodes all of whose
        triangles are in ``tri`` and ``inf`` at the nodes of none of them.
        """
        t, p = _take(self.t, tri), self.sharpness
        pv = 1.0 - q  # (T, 3)
        mu = np.full(self.N, np.inf)
        np.minimum.at(mu, t.ravel(), pv.ravel())
        e = _take(self.omega, tri) * np.exp(-p * (pv - mu[t]))
        Z = np.bincount(t.ravel(), weights=e.ravel(), minlength=self.N)
        with np.errstate(divide="ignore"):
            Psi = mu - np.log(Z) / p
        sigma = e / Z[t]
        return Psi, sigma

    def transport(self, s: np.ndarray, tri: np.ndarray | None = None, m: np.ndarray | None = None):
        r"""Element transport operator ``L`` (T, 3, 3) on the triangles ``tri`` (all for
        ``None``) and, given their element values ``m`` (T, 3), the derivative
        :math:`\partial_{h_l} (L m)_i` (T, 3, 3) of :meth:`transport_derivative`.

        :math:`L^0_{ij} = |T| s_i / 3 + \delta |T| s_i s_j + \varepsilon_m |T| G_{ij}`
        (``G_ij = grad phi_i . grad phi_j``, :math:`\delta = \mathrm{sd} / \sum_k |s_k|`),
        then discrete upwinding on the three edges.
        """
        A = _take(self.area, tri)
        L = np.repeat((A[:, None] * s / 3.0)[:, :, None], 3, axis=2)  # C_ij = A s_i / 3
        if self.sd > 0:
            c = self.sd * A / self._abs_s(s, tri).sum(axis=1)
            L += c[:, None, None] * s[:, :, None] * s[:, None, :]
        if self.eps_m > 0:
            L += self.eps_m * A[:, None, None] * _take(self.G, tri)
        for i, j in self.EDGES:
            d = np.maximum(0.0, np.maximum(L[:, i, j], L[:, j, i]))
            L[:, i, j] -= d
            L[:, j, i] -= d
            L[:, i, i] += d
            L[:, j, j] += d
        return L, (None if m is None else self.transport_derivative(s, tri, m))

    #: local vertex pairs of the three edges of a triangle
    EDGES = ((0, 1), (0, 2), (1, 2))

    def _edge_galerkin_max(self, s, i, j, A, c, G):
        r""":math:`\max(L^0_{ij}, L^0_{ji}) = \tfrac{|T|}{3}\max(s_i, s_j) + c\,s_i s_j
        + \varepsilon_m |T| G_{ij}` on edge ``(i, j)`` (``c`` the streamline-diffusion
        coefficient or None, ``G`` needed only for :math:`\varepsilon_m > 0`)."""
        si, sj = s[:, i], s[:, j]
        d = (A / 3.0) * np.maximum(si, sj)
        if c is not None:
            d += c * si * sj
        if self.eps_m > 0:
            d += (self.eps_m * A) * G[:, i, j]
        return d

    def _abs_s(self, s: np.ndarray, tri: np.ndarray | None) -> np.ndarray:
        """The smoothed :math:`|s_i|` of the streamline diffusion (T, 3)."""
        a = _take(self.a, tri)
        return np.sqrt(s * s + (a * a)[:, None])

    def transport_derivative(
        self, s: np.ndarray, tri: np.ndarray | None, m: np.ndarray
    ) -> np.ndarray:
        r"""``dLm[T, i, l]`` :math:`= \partial (L m)_i / \partial h_l` on the triangles
        ``tri`` (all for ``None``) from their element values ``m`` (T, 3).

        Without upwinding, with :math:`c = \mathrm{sd}\,|T|/\sigma`,
        :math:`\sigma = \sum_k |s_k|` and :math:`\partial_l \log\sigma = \sigma_l`:

        .. math::  \partial_l (L^0 m)_i = G_{il}\,(\tfrac{|T|}{3}\textstyle\sum_j m_j
                   + c\, s\cdot m) + c\, s_i\,((G m)_l - (s\cdot m)\,\sigma_l);

        an upwinded edge ``(i, j)`` (:math:`d_{ij} = L^0_{ab} > 0` with ``a`` its
        upstream end, :math:`s_a \ge s_b`) adds
        :math:`\partial_l d_{ij}\,(m_i - m_j)` to row ``i`` and its negative to row
        ``j``, :math:`\partial_l L^0_{ab} = |T| G_{al}/3 + c\,(G_{al} s_b + s_a G_{bl}
        - s_a s_b \sigma_l)`.
        """
        A, G = _take(self.area, tri), _take(self.G, tri)
        A3 = A / 3.0
        alpha = A3 * m.sum(axis=1)
        c = None
        if self.sd > 0:
            abs_s = self._abs_s(s, tri)
            sig = abs_s.sum(axis=1)
            c = self.sd * A / sig
            sm = (s * m).sum(axis=1)
            dsig = np.einsum("tk,tkl->tl", s / abs_s, G) / sig[:, None]  # d log sig / d h_l
            alpha += c * sm
            w = np.einsum("tjl,tj->tl", G, m) - sm[:, None] * dsig
            dLm = (c[:, None] * s)[:, :, None] * w[:, None, :]
            dLm += G * alpha[:, None, None]
        else:
            dLm = G * alpha[:, None, None]
        for i, j in self.EDGES:
            si, sj = s[:, i], s[:, j]
            d = self._edge_galerkin_max(s, i, j, A, c, G)
            fwd = (si >= sj)[:, None]
            Ga = np.where(fwd, G[:, i], G[:, j])  # (T, 3): the upstream vertex a
            dd = A3[:, None] * Ga
            if c is not None:
                Gb = np.where(fwd, G[:, j], G[:, i])
                sa, sb = np.maximum(si, sj), np.minimum(si, sj)
                dd += c[:, None] * (Ga * sb[:, None] + sa[:, None] * Gb - (sa * sb)[:, None] * dsig)
            dd *= np.where(d > 0, m[:, i] - m[:, j], 0.0)[:, None]
            dLm[:, i] += dd
            dLm[:, j] -= dd
        return dLm

    def transport_apply(self, s: np.ndarray, tri: np.ndarray, m: np.ndarray) -> np.ndarray:
        r"""Element values of ``L m`` (T, 3) on the triangles ``tri``, from their element
        values ``m`` (T, 3), without forming ``L`` (see :meth:`transport`):

        .. math::  (L^0 m)_i = \tfrac{|T|}{3} s_i \textstyle\sum_j m_j
                   + \delta |T| s_i (s \cdot m) + \varepsilon_m |T| (G m)_i ,

        then on each edge ``(i, j)`` the upwinding
        :math:`d_{ij} = \max(0, L^0_{ij}, L^0_{ji})` adds :math:`d_{ij}(m_i - m_j)` to row
        ``i`` and its negative to row ``j``; :math:`\max(L^0_{ij}, L^0_{ji}) =
        \tfrac{|T|}{3}\max(s_i, s_j) + \delta |T| s_i s_j + \varepsilon_m |T| G_{ij}`.
        """
        A = self.area[tri]
        A3 = A / 3.0
        Lm = (A3 * m.sum(axis=1))[:, None] * s
        c = None
        if self.sd > 0:
            c = self.sd * A / self._abs_s(s, tri).sum(axis=1)
            Lm += (c * (s * m).sum(axis=1))[:, None] * s
        G = self.G[tri] if self.eps_m > 0 else None
        if G is not None:
            Lm += (self.eps_m * A)[:, None] * np.einsum("tij,tj->ti", G, m)
        for i, j in self.EDGES:
            d = self._edge_galerkin_max(s, i, j, A, c, G)
            np.maximum(d, 0.0, out=d)
            d *= m[:, i] - m[:, j]
            Lm[:, i] += d
            Lm[:, j] -= d
        return Lm

    # -- residual and Jacobian ---------------------------------------------------------
    def evaluate(self, h: np.ndarray, m: np.ndarray, jacobian: bool = True) -> dict:
        r"""Spatial terms at ``(h, m)``: exchange ``E``, transport ``L m``, outflow ``B``
        (all ``(N,)``, from the active triangles ``act``, those with a vertex where
        ``m != 0``) and, with ``jacobian``, their derivatives: the element blocks
        :math:`\partial_h E` and :math:`\partial_h (L m)` on ``act``, the operator ``L``
        on the triangles ``tri`` where it does not vanish (``act`` and those with
        ``grad h != 0``; every triangle if :math:`\varepsilon_m > 0`), and the diagonal
        :math:`\partial_m E` at every node."""
        N = self.N
        act = self.active_triangles(m)
        tA = self.t[act]
        mA = m[tA]
        if jacobian:  # whole-mesh slopes (for d E / d m), their derivatives where m != 0
            full = self.local(h, derivatives=False)
            Psi, sigma_all = self.upwind_psi(full["q"])
            s_all = full["s"]
            if self.eps_m > 0:
                tri = None
            else:
                moving = (s_all[:, 0] != 0) | (s_all[:, 1] != 0) | (s_all[:, 2] != 0)
                moving[act] = True
                tri = np.flatnonzero(moving)
            L = self.transport(_take(s_all, tri), tri)[0]
            tT = _take(self.t, tri)
            Lm_T = np.einsum("tij,tj->ti", L, m[tT])
            loc = {key: v[act] for key, v in full.items()}
            loc["dq"] = self.slope_derivatives(loc, act)
            sigma = sigma_all[act]
        else:
            tT = tA
            loc = self.local(h, act, derivatives=False)
            Psi, sigma = self.upwind_psi(loc["q"], act)  # exact where m != 0
            Lm_T = self.transport_apply(loc["s"], act, mA)
        nz = np.flatnonzero(m)
        E = np.zeros(N)
        E[nz] = self.V[nz] * m[nz] * Psi[nz] / self.nu
        Lm = np.bincount(tT.ravel(), weights=Lm_T.ravel(), minlength=N)
        # outflow through the open boundary (lumped on the facet)
        g = np.einsum("tid,ti->td", self.bf_dphi, h[self.t[self.bf_tri]])
        gn = -(g * self.bf_n).sum(axis=1)  # b . n
        out = np.maximum(gn, 0.0)
        bw = self.bf_half * out  # (E,)
        B = np.bincount(
            self.bf_nodes.ravel(), weights=(bw[:, None] * m[self.bf_nodes]).ravel(), minlength=N
        )
        res: dict[str, Any] = dict(E=E, Lm=Lm, B=B, act=act)
        if not jacobian:
            return res
        # dE_i/dh_l = (V m / nu)_i * sum_T sigma_Ti * (-dq_Til)
        coef = (self.V * m / self.nu)[tA]  # (T, 3)
        res["dE_dh"] = -(coef * sigma)[:, :, None] * loc["dq"]  # (T, i, l)
        res["dE_dm"] = self.V * Psi / self.nu  # diagonal
        res["L"], res["tri"] = L, tri
        res["dLm_dh"] = self.transport_derivative(loc["s"], act, mA)  # (T, i, l)
        res["B_diag"] = np.bincount(self.bf_nodes.ravel(), weights=np.repeat(bw, 2), minlength=N)
        # dB_a/dh_l = half * 1[gn > 0] * m_a * (-dphi_l . n)
        res["dB_dh"] = (
            (self.bf_half * (gn > 0))[:, None, None]
            * m[self.bf_nodes][:, :, None]
            * (-self.bf_dn)[:, None, :]
        )  # (E, 2, 3)
        return res

    def fields(self, h: np.ndarray, m: np.ndarray) -> dict:
        r"""Output fields of the state: per triangle the gradient ``g`` (T, 2) and
        :math:`\psi_T`, per node the exchange rate :math:`m_i \Psi_i / \nu`."""
        loc = self.local(h, derivatives=False)
        Psi, _ = self.upwind_psi(loc["q"])
        return dict(g=loc["g"], psi=loc["psi"], exchange=m * Psi / self.nu)

    def rhs(
        self, h: np.ndarray, m: np.ndarray, F: np.ndarray, ev: dict | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Right-hand sides of ``V dh/dt = F_h`` and ``lam V dm/dt = F_m`` (all nodes)."""
        ev = ev if ev is not None else self.evaluate(h, m, jacobian=False)
        Fh = ev["E"] - (self.eps_h * (self.K @ h) if self.eps_h > 0 else 0.0)
        Fm = F - ev["Lm"] - ev["E"] - ev["B"]
        return Fh, Fm

    def residual(self, dh, dm, h_old, m_old, dt, F, ev):
        """Backward-Euler residual of the step's increments ``dh = h - h_old``,
        ``dm = m - m_old`` (Dirichlet ``h`` rows replaced by ``h - h0``) and the raw ``h``
        rows (whose Dirichlet part is the reaction).  The storage terms are formed from
        the increments, so that a support at any height leaves them exact."""
        Fh, Fm = self.rhs(h_old + dh, m_old + dm, F, ev)
        Rh_raw = self.V * dh - dt * Fh
        Rh = np.where(self.is_fixed, dh + (h_old - self.h0), Rh_raw)
        Rm = self.lam * self.V * dm - dt * Fm
        return np.concatenate((Rh, Rm)), Rh_raw

    def jacobian(self, dt: float, ev: dict) -> sp.csr_matrix:
        r"""Newton matrix ``d R / d x`` in CSR form.

        .. math::

            J = \begin{pmatrix} V - \Delta t\,(\partial_h E - \varepsilon_h K) &
                -\Delta t\,\partial_m E \\
                \Delta t\,(\partial_h (L m) + \partial_h E + \partial_h B) &
                \lambda V + \Delta t\,(L + \partial_m E + \partial_m B) \end{pmatrix},

        Dirichlet ``h`` rows replaced by identity rows.
        """
        act = ev["act"]
        dEh = ev["dE_dh"]
        idx = np.concatenate(
            (
                self._pos_hh[act].ravel(),
                self._pos_mh[act].ravel(),
                _take(self._pos_mm, ev["tri"]).ravel(),
                self._pos_diag,
                self._pos_hm,
                self._pos_b.ravel(),
            )
        )
        vals = np.concatenate(
            (
                (-dt * dEh).ravel(),
                (dt * (ev["dLm_dh"] + dEh)).ravel(),
                (dt * ev["L"]).ravel(),
                self.V,
                self.lam * self.V + dt * (ev["dE_dm"] + ev["B_diag"]),
                -dt * ev["dE_dm"],
                (dt * ev["dB_dh"]).ravel(),
            )
        )
        # float64 with weights (numpy's stubs give bincount an integer result)
        data: np.ndarray = np.bincount(idx, weights=vals, minlength=self._nnz)
        if self._K_data is not None:
            data += (dt * self.eps_h) * self._K_data
        data[self._pos_fixed] = 0.0
        data[self._pos_diag[self.fixed]] = 1.0
        return sp.csr_matrix((data, self._indices, self._indptr), shape=self._shape)
