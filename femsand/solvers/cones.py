r"""Second-order cone algebra of the interior point, vectorised over triangles.

Cone vectors are stored as arrays of shape (3, T): row 0 the scalar part, rows 1-2 the
vector part, so every operation works on contiguous rows.  The cone of triangle ``T``
is :math:`Q^3 = \{(v_0, v_1) : |v_1| \le v_0\}` with the Jordan product
:math:`u \circ v = (u^T v,\ u_0 v_1 + v_0 u_1)` and :math:`J = \mathrm{diag}(1, -1, -1)`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["BLOCK", "blocks", "vnorm", "jnorm", "NTScaling", "jprod", "jdiv", "ConeMap"]


#: Cones per block of the cone algebra.  Every operation runs block by block, so that
#: its temporaries stay in the processor's cache: on 1M triangles a step-length
#: computation took 59 ms instead of 105 ms (blocks of 8k-32k cones measured alike).
BLOCK = 16384


def blocks(n: int):
    """Slices of at most :data:`BLOCK` cones covering ``range(n)``."""
    if n <= BLOCK:
        return (slice(None),)
    return [slice(i, min(i + BLOCK, n)) for i in range(0, n, BLOCK)]


def vnorm(v):
    """|v_1| = sqrt(v_1^2 + v_2^2) of every cone vector (``np.hypot`` costs about ten
    times as much; the cone vectors of the interior point are far from overflow)."""
    r = v[1] * v[1]
    r += v[2] * v[2]
    return np.sqrt(r, out=r)


def jnorm(v):
    """sqrt(v0^2 - |v1|^2), computed as sqrt((v0-|v1|)(v0+|v1|)), floored at rounding level."""
    out = np.empty(v.shape[1])
    for b in blocks(v.shape[1]):
        vb = v[:, b]
        r = vnorm(vb)
        d = vb[0] - r
        r += vb[0]
        r *= d
        floor = np.maximum(1e-15 * vb[0], 1e-150)
        floor *= floor
        np.maximum(r, floor, out=r)
        np.sqrt(r, out=out[b])
    return out


class NTScaling:
    """Nesterov-Todd scaling W = eta [[w0, w1^T], [w1, I + w1 w1^T/(1+w0)]] of every cone.

    Also holds lambda = W z = W^-1 s and sqrt(lambda^T J lambda).  Stored per cone: w1,
    w0, 1/eta and those; everything else is recomputed block by block where it is needed.
    """

    def __init__(self, s, z):
        T = s.shape[1]
        # per cone: w_1 = (wx, wy), w0, 1 / eta and sqrt(lambda^T J lambda); eta and
        # 1 / (1 + w0) are recomputed block by block where needed (on 1M triangles every
        # stored per-triangle array costs 9 MB)
        self.wx, self.wy, self.w0 = np.empty(T), np.empty(T), np.empty(T)
        self.ieta, self.lnrm = np.empty(T), np.empty(T)
        for b in blocks(T):
            sb, zb = s[:, b], z[:, b]
            ns, nz = jnorm(sb), jnorm(zb)
            sb = sb / ns
            zb = zb / nz
            # gamma = sqrt((1 + sb^T zb) / 2); w1 = (sb_1 - zb_1) / (2 gamma)
            g = sb[0] * zb[0]
            g += sb[1] * zb[1]
            g += sb[2] * zb[2]
            g += 1.0
            g *= 2.0
            np.sqrt(g, out=g)
            wx, wy = self.wx[b], self.wy[b]
            np.subtract(sb[1], zb[1], out=wx)
            wx /= g
            np.subtract(sb[2], zb[2], out=wy)
            wy /= g
            w0 = self.w0[b]
            np.multiply(wx, wx, out=w0)
            w0 += wy * wy
            w0 += 1.0
            np.sqrt(w0, out=w0)
            ieta = self.ieta[b]
            np.divide(nz, ns, out=ieta)
            np.sqrt(ieta, out=ieta)
            ns *= nz
            np.sqrt(ns, out=self.lnrm[b])  # sqrt(lambda^T J lambda)
        self.lam = self.w(z)  # lambda = W z = W^-1 s

    def _apply(self, v, sign):
        """``W v`` (sign +1) or ``W^-1 v`` (sign -1): the inverse of the NT scaling is
        the same matrix with ``w1 -> -w1`` and ``eta -> 1/eta``."""
        out = np.empty_like(v)
        for b in blocks(v.shape[1]):
            wx, wy, w0 = self.wx[b], self.wy[b], self.w0[b]
            sc = self.ieta[b] if sign < 0 else 1.0 / self.ieta[b]
            v0, v1, v2 = v[0, b], v[1, b], v[2, b]
            o0, o1, o2 = out[0, b], out[1, b], out[2, b]
            d = wx * v1
            d += wy * v2
            if sign < 0:
                np.negative(d, out=d)
            t = w0 + 1.0
            np.divide(d, t, out=t)
            t += v0
            if sign < 0:
                np.negative(t, out=t)
            np.multiply(w0, v0, out=o0)
            o0 += d
            o0 *= sc
            np.multiply(t, wx, out=o1)
            o1 += v1
            o1 *= sc
            np.multiply(t, wy, out=o2)
            o2 += v2
            o2 *= sc
        return out

    def w(self, v):
        """``W v``."""
        return self._apply(v, 1)

    def winv(self, v):
        """``W^-1 v``."""
        return self._apply(v, -1)

    def winv2(self, v):
        """W^-2 v = eta^-2 (2 (Jw)(Jw)^T - J) v."""
        out = np.empty_like(v)
        for b in blocks(v.shape[1]):
            w0, wx, wy = self.w0[b], self.wx[b], self.wy[b]
            v0, v1, v2 = v[0, b], v[1, b], v[2, b]
            o0, o1, o2 = out[0, b], out[1, b], out[2, b]
            e2 = self.ieta[b] * self.ieta[b]
            d = w0 * v0
            d -= wx * v1
            d -= wy * v2
            d *= 2.0
            np.multiply(d, w0, out=o0)
            o0 -= v0
            o0 *= e2
            np.multiply(d, wx, out=o1)
            np.subtract(v1, o1, out=o1)
            o1 *= e2
            np.multiply(d, wy, out=o2)
            np.subtract(v2, o2, out=o2)
            o2 *= e2
        return out

    def step_ratios(self, ds, b=slice(None)):
        """Per cone of the slice ``b``: the largest ``1 / alpha_max`` over the directions
        ``ds``, where ``alpha_max`` is the longest step with lambda + alpha d in the cone
        (zero or negative where no step leaves it)."""
        # lambda normalised to the unit hyperboloid
        il = 1.0 / self.lnrm[b]
        l0, lx, ly = self.lam[0, b] * il, self.lam[1, b] * il, self.lam[2, b] * il
        ql = l0 + 1.0
        np.reciprocal(ql, out=ql)
        out = None
        for d in ds:
            # Lorentz boost taking lambda/|lambda|_J to e applied to d: e + alpha rho
            # must stay in the cone, i.e. alpha (|rho_1| - rho_0) <= 1
            d0, d1, d2 = d[0, b], d[1, b], d[2, b]
            dd = lx * d1
            dd += ly * d2
            rho0 = l0 * d0
            rho0 -= dd
            dd *= ql
            dd -= d0
            r1 = dd * lx
            r1 += d1
            dd *= ly
            dd += d2
            r1 *= r1
            dd *= dd
            r1 += dd
            np.sqrt(r1, out=r1)
            r1 -= rho0
            r1 *= il
            out = r1 if out is None else np.maximum(out, r1, out=out)
        return out

    def max_step(self, *ds):
        """Largest alpha with lambda + alpha d in every cone, for each d (inf if none)."""
        m = 0.0
        if ds:
            for b in blocks(self.lnrm.size):
                m = max(m, float(self.step_ratios(ds, b).max(initial=0.0)))
        return 1.0 / m if m > 0 else np.inf


def jprod(u, v):
    """Jordan product u o v = (u^T v, u0 v1 + v0 u1)."""
    out = np.empty_like(u)
    for b in blocks(u.shape[1]):
        u0, u1, u2 = u[0, b], u[1, b], u[2, b]
        v0, v1, v2 = v[0, b], v[1, b], v[2, b]
        o0, o1, o2 = out[0, b], out[1, b], out[2, b]
        np.multiply(u0, v0, out=o0)
        o0 += u1 * v1
        o0 += u2 * v2
        np.multiply(u0, v1, out=o1)
        o1 += v0 * u1
        np.multiply(u0, v2, out=o2)
        o2 += v0 * u2
    return out


def jdiv(lam, r, lnrm):
    """Solve lam o w = r for w (lam in the interior), lnrm = sqrt(lam^T J lam)."""
    out = np.empty_like(r)
    with np.errstate(all="ignore"):
        for b in blocks(r.shape[1]):
            l0, l1, l2 = lam[0, b], lam[1, b], lam[2, b]
            r0, r1, r2 = r[0, b], r[1, b], r[2, b]
            o0, o1, o2 = out[0, b], out[1, b], out[2, b]
            np.multiply(l0, r0, out=o0)
            o0 -= l1 * r1
            o0 -= l2 * r2
            n2 = lnrm[b] * lnrm[b]
            o0 /= n2
            np.multiply(o0, l1, out=o1)
            np.subtract(r1, o1, out=o1)
            o1 /= l0
            np.multiply(o0, l2, out=o2)
            np.subtract(r2, o2, out=o2)
            o2 /= l0
    return out


class ConeMap:
    r"""The affine map of the cone program: ``s = h - A x`` with
    :math:`s_T = |T|\,(k_T,\ g_T(x))`, ``g_T = (G_x x + c_x, G_y x + c_y)_T``.

    ``A`` has no scalar rows: :math:`(A x)_T = -|T|\,(0,\ G_x x,\ G_y x)_T`.
    """

    def __init__(self, problem):
        self.Gx, self.Gy, self.area = problem.Gx, problem.Gy, problem.area
        # the transposes are views (CSC), not copies: on 1M triangles each copy of the
        # gradient operators costs about 80 MB
        self.GxT, self.GyT = problem.Gx.T, problem.Gy.T
        T = problem.ntri
        self._narea = -problem.area  # the sign of A folded into the areas
        self.h = np.empty((3, T))
        self.h[0] = problem.area * problem.k
        self.h[1] = problem.area * problem.c[:, 0]
        self.h[2] = problem.area * problem.c[:, 1]

    def apply(self, x):
        """``A x``, shape (3, T)."""
        out = np.empty((3, self.area.size))
        out[0] = 0.0
        np.multiply(self.Gx @ x, self._narea, out=out[1])
        np.multiply(self.Gy @ x, self._narea, out=out[2])
        return out

    def transpose(self, z):
        """``A^T z`` for z of shape (3, T)."""
        out = self.GxT @ (self._narea * z[1])
        out += self.GyT @ (self._narea * z[2])
        return out
