r"""Second-order cone algebra of the interior point, vectorised over triangles.

Cone vectors are stored as arrays of shape (3, T): row 0 the scalar part, rows 1-2 the
vector part, so every operation works on contiguous rows.  The cone of triangle ``T``
is :math:`Q^3 = \{(v_0, v_1) : |v_1| \le v_0\}` with the Jordan product
:math:`u \circ v = (u^T v,\ u_0 v_1 + v_0 u_1)` and :math:`J = \mathrm{diag}(1, -1, -1)`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["vnorm", "jnorm", "NTScaling", "jprod", "jdiv", "ConeMap"]


def vnorm(v):
    """|v_1| = sqrt(v_1^2 + v_2^2) of every cone vector (``np.hypot`` costs about ten
    times as much; the cone vectors of the interior point are far from overflow)."""
    r = v[1] * v[1]
    r += v[2] * v[2]
    return np.sqrt(r, out=r)


def jnorm(v):
    """sqrt(v0^2 - |v1|^2), computed as sqrt((v0-|v1|)(v0+|v1|)), floored at rounding level."""
    r = vnorm(v)
    d = v[0] - r
    r += v[0]
    r *= d
    floor = np.maximum(1e-15 * v[0], 1e-150)
    floor *= floor
    np.maximum(r, floor, out=r)
    return np.sqrt(r, out=r)


class NTScaling:
    """Nesterov-Todd scaling W = eta [[w0, w1^T], [w1, I + w1 w1^T/(1+w0)]] of every cone.

    Also holds lambda = W z = W^-1 s and the quantities of lambda that every step-length
    computation needs.
    """

    def __init__(self, s, z):
        ns, nz = jnorm(s), jnorm(z)
        sb = s / ns
        zb = z / nz
        gam2 = 2.0 * np.sqrt(0.5 * (1.0 + sb[0] * zb[0] + sb[1] * zb[1] + sb[2] * zb[2]))
        self.wx = (sb[1] - zb[1]) / gam2
        self.wy = (sb[2] - zb[2]) / gam2
        self.w0 = np.sqrt(1.0 + self.wx * self.wx + self.wy * self.wy)
        self.q = 1.0 / (1.0 + self.w0)
        self.eta = np.sqrt(ns / nz)
        self.ieta = 1.0 / self.eta
        self.lam = self.w(z)  # lambda = W z = W^-1 s
        self.lnrm = np.sqrt(ns * nz)  # sqrt(lambda^T J lambda)
        self._unit = None

    def _apply(self, v, sign, scale):
        """``W v`` (sign +1, scale eta) or ``W^-1 v`` (sign -1, scale 1/eta): the inverse
        of the NT scaling is the same matrix with ``w1 -> -w1`` and ``eta -> 1/eta``."""
        d = self.wx * v[1] + self.wy * v[2]
        if sign < 0:
            d = -d
        t = v[0] + d * self.q
        if sign < 0:
            t = -t
        out = np.empty_like(v)
        np.multiply(self.w0, v[0], out=out[0])
        out[0] += d
        np.multiply(t, self.wx, out=out[1])
        out[1] += v[1]
        np.multiply(t, self.wy, out=out[2])
        out[2] += v[2]
        out *= scale
        return out

    def w(self, v):
        return self._apply(v, 1, self.eta)

    def winv(self, v):
        return self._apply(v, -1, self.ieta)

    def winv2(self, v):
        """W^-2 v = eta^-2 (2 (Jw)(Jw)^T - J) v."""
        d = 2.0 * (self.w0 * v[0] - self.wx * v[1] - self.wy * v[2])
        out = np.empty_like(v)
        np.multiply(d, self.w0, out=out[0])
        out[0] -= v[0]
        np.multiply(d, self.wx, out=out[1])
        np.subtract(v[1], out[1], out=out[1])
        np.multiply(d, self.wy, out=out[2])
        np.subtract(v[2], out[2], out=out[2])
        out *= self.ieta
        out *= self.ieta
        return out

    def _unit_lambda(self):
        """lambda normalised to the unit hyperboloid and ``1 / (1 + l0)``, computed at the
        first step-length computation of an iteration and kept for the others."""
        if self._unit is None:
            il = 1.0 / self.lnrm
            l0, lx, ly = self.lam[0] * il, self.lam[1] * il, self.lam[2] * il
            ql = 1.0 + l0
            np.reciprocal(ql, out=ql)
            self._unit = (il, l0, lx, ly, ql)
        return self._unit

    def max_step(self, *ds):
        """Largest alpha with lambda + alpha d in every cone, for each d (inf if none)."""
        il, l0, lx, ly, ql = self._unit_lambda()
        m = 0.0
        for d in ds:
            # Lorentz boost taking lambda/|lambda|_J to e applied to d: e + alpha rho must
            # stay in the cone, i.e. alpha (|rho_1| - rho_0) <= 1
            dd = lx * d[1]
            dd += ly * d[2]
            rho0 = l0 * d[0]
            rho0 -= dd
            dd *= ql
            dd -= d[0]
            r1 = dd * lx
            r1 += d[1]
            dd *= ly
            dd += d[2]
            r1 *= r1
            dd *= dd
            r1 += dd
            np.sqrt(r1, out=r1)
            r1 -= rho0
            r1 *= il
            m = max(m, float(r1.max(initial=0.0)))
        return 1.0 / m if m > 0 else np.inf


def jprod(u, v):
    """Jordan product u o v = (u^T v, u0 v1 + v0 u1)."""
    out = np.empty_like(u)
    np.multiply(u[0], v[0], out=out[0])
    out[0] += u[1] * v[1]
    out[0] += u[2] * v[2]
    np.multiply(u[0], v[1], out=out[1])
    out[1] += v[0] * u[1]
    np.multiply(u[0], v[2], out=out[2])
    out[2] += v[0] * u[2]
    return out


def jdiv(lam, r, lnrm):
    """Solve lam o w = r for w (lam in the interior), lnrm = sqrt(lam^T J lam)."""
    out = np.empty_like(r)
    with np.errstate(all="ignore"):
        w0 = (lam[0] * r[0] - lam[1] * r[1] - lam[2] * r[2]) / (lnrm * lnrm)
        il0 = 1.0 / lam[0]
        out[0] = w0
        np.multiply(w0, lam[1], out=out[1])
        np.subtract(r[1], out[1], out=out[1])
        out[1] *= il0
        np.multiply(w0, lam[2], out=out[2])
        np.subtract(r[2], out[2], out=out[2])
        out[2] *= il0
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
