"""Piecewise cubics in numpy alone: Hermite and clamped cubic splines.

The roughness profiles and the FE mode shapes of a run are piecewise cubics that need no
more than these two constructions; building them here keeps ``scipy.interpolate`` (about
0.3 s of imports, most of it ``scipy.optimize``, ``scipy.special`` and ``scipy.fft`` that it
pulls in) off the path of a run. The coefficients are in scipy's ``PPoly`` layout,
``c[k, i]`` the coefficient of ``(x - x_i)^(3 - k)`` on interval i, with the same formulas
as ``scipy.interpolate.CubicHermiteSpline`` and ``CubicSpline`` (so the same values but for
the last bits of the clamped spline's tridiagonal solve).
"""

from __future__ import annotations

import numpy as np


def hermite_coefficients(x, y, dydx) -> np.ndarray:
    """Coefficients (4, n - 1, ...) of the cubic Hermite interpolant of values ``y`` and
    slopes ``dydx`` (leading axis along ``x``, increasing) in ``PPoly`` layout."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    dydx = np.asarray(dydx, dtype=float)
    dx = np.diff(x).reshape((-1,) + (1,) * (y.ndim - 1))
    slope = np.diff(y, axis=0) / dx
    t = (dydx[:-1] + dydx[1:] - 2.0 * slope) / dx
    c = np.empty((4, x.size - 1) + y.shape[1:])
    c[0] = t / dx
    c[1] = (slope - dydx[:-1]) / dx - t
    c[2] = dydx[:-1]
    c[3] = y[:-1]
    return c


def clamped_slopes(x, y, d0: float, d1: float) -> np.ndarray:
    """Node slopes of the cubic spline through ``(x, y)`` (1-D, x increasing) with the end
    slopes ``d0``, ``d1`` given (C2 inside): the tridiagonal system of ``CubicSpline``'s
    ``bc_type=((1, d0), (1, d1))``, strictly diagonally dominant, solved by elimination
    without pivoting (Thomas), in Python floats (about 1 us per node)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n = x.size
    if n < 2:
        raise ValueError("a spline needs at least two nodes")
    if n == 2:
        return np.array([float(d0), float(d1)])
    dx = np.diff(x)
    slope = np.diff(y) / dx
    # rows i = 1..n-2: dx_i s_{i-1} + 2 (dx_{i-1} + dx_i) s_i + dx_{i-1} s_{i+1}
    #                  = 3 (dx_i slope_{i-1} + dx_{i-1} slope_i)
    lo = dx[1:].tolist()                       # coefficient of s_{i-1}
    di = (2.0 * (dx[:-1] + dx[1:])).tolist()    # of s_i
    up = dx[:-1].tolist()                      # of s_{i+1}
    rhs = (3.0 * (dx[1:] * slope[:-1] + dx[:-1] * slope[1:])).tolist()
    m = n - 2
    rhs[0] -= lo[0] * d0
    rhs[-1] -= up[-1] * d1
    cp = [0.0] * m
    dp = [0.0] * m
    c, d = up[0] / di[0], rhs[0] / di[0]
    cp[0], dp[0] = c, d
    for i in range(1, m):
        den = di[i] - lo[i] * c
        c = up[i] / den
        d = (rhs[i] - lo[i] * d) / den
        cp[i], dp[i] = c, d
    s = [0.0] * m
    v = dp[-1]
    s[-1] = v
    for i in range(m - 2, -1, -1):
        v = dp[i] - cp[i] * v
        s[i] = v
    return np.array([float(d0)] + s + [float(d1)])


def clamped_coefficients(x, y, d0: float, d1: float) -> np.ndarray:
    """Coefficients (4, n - 1) of the clamped cubic spline (:func:`clamped_slopes`)."""
    return hermite_coefficients(x, y, clamped_slopes(x, y, d0, d1))
