"""Nodal and per-triangle fields given as a number, a function ``f(x, y)`` or an array:
supports ``h0``, slope limits ``k``, and their checks."""

from __future__ import annotations

import math

import numpy as np

from femsand.errors import InputError
from femsand.mesh.p1 import P1Space

__all__ = ["nodal_field", "triangle_field", "real_parameter", "check_support"]


def _field(value, xy: np.ndarray, name: str, what: str) -> np.ndarray:
    """A constant, a callable ``f(x, y)`` evaluated at the points ``xy`` (2, n), or an
    array of n values, as a finite float array (n,)."""
    n = xy.shape[1]
    if callable(value):
        out = np.asarray(value(xy[0], xy[1]), dtype=float)
        if out.ndim == 0:
            out = np.full(n, float(out))
        if out.shape != (n,):
            raise InputError(f"{name} function returned shape {out.shape}, expected ({n},)")
    else:
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            out = np.full(n, float(arr))
        elif arr.shape == (n,):
            out = arr.copy()
        else:
            raise InputError(
                f"{name} must be a number, a function f(x, y) or an array of "
                f"{n} {what} values; got an array of shape {arr.shape}"
            )
    if not np.isfinite(out).all():
        bad = int(np.count_nonzero(~np.isfinite(out)))
        raise InputError(f"{name} has {bad} NaN or infinite {what} value(s)")
    return out


def nodal_field(value, space: P1Space, name: str) -> np.ndarray:
    """A constant, callable ``f(x, y)`` or nodal array as a finite nodal array (N,)."""
    return _field(value, space.mesh.p, name, "nodal")


def triangle_field(value, space: P1Space, name: str, positive: bool = True) -> np.ndarray:
    """A constant, callable ``f(x, y)`` (at centroids) or per-triangle array as (T,)."""
    mesh = space.mesh
    out = _field(value, mesh.p[:, mesh.t].mean(axis=1), name, "per-triangle")
    if positive and (out <= 0).any():
        raise InputError(f"{name} must be > 0 everywhere (min {out.min():.6g})")
    return out


#: The smallest tangent of the angle of repose accepted: slopes below it are round-off on
#: meshes of real size (a support at 1e4 on 1 m cells has gradients of 1e-12 from
#: round-off alone), so a smaller ``k`` would make flat ground steep.
K_MIN = 1e-6


def repose_field(value, space: P1Space, name: str) -> np.ndarray:
    """``k`` (the tangent of the angle of repose) as a per-triangle field (see
    :func:`triangle_field`), at least :data:`K_MIN` everywhere."""
    out = triangle_field(value, space, name)
    if out.min() < K_MIN:
        raise InputError(f"{name} must be at least {K_MIN:g} everywhere (min {out.min():.6g})")
    return out


def real_parameter(value, name: str, *, positive: bool) -> float:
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


def check_support(space: P1Space, h0: np.ndarray, k: np.ndarray, when: str = "") -> None:
    """Refuse a support steeper than the angle of repose, ``|grad h0| > k`` on some
    triangle, naming how many, how steep and where (``when`` names the occasion)."""
    ratio = space.slope(h0) / k
    if ratio.max() > 1.0 + 1e-9:
        i = int(np.argmax(ratio))
        mesh = space.mesh
        c = mesh.p[:, mesh.t[:, i]].mean(axis=1)
        raise InputError(
            f"the support is steeper than k{when} on {int((ratio > 1 + 1e-9).sum())} "
            f"triangle(s) (max |grad h0| / k = {ratio.max():.6g} near x={c[0]:.4g}, "
            f"y={c[1]:.4g}); supports steeper than the angle of repose are not supported"
        )
