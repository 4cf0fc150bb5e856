"""Exact discretisation of linear time-invariant systems with polynomial inputs.

The components integrate ``x' = A x + B u(tau)`` with ``u(tau) = u0 + u1 tau`` (and, for
the vehicle's surface, up to a cubic) exactly::

    x(t + h) = Ad x + G0 u0 + G1 u1,
    expm([[A, B, 0], [0, 0, I], [0, 0, 0]] h) = [[Ad, G0, G1], [0, I, h I], [0, 0, I]]

(:func:`foh_matrices`, one matrix exponential of the augmented matrix, :func:`expm`), with
the matrices cached per step size ``h`` (:class:`StepCache`); a step is a few matrix-vector
products, without Python loops over modes or magnets.
"""

from __future__ import annotations

import math

import numpy as np

CACHE_SIZE = 32              #: step sizes whose discretisations are kept


def hold_matrices(A, B, h, order=1):
    """Exact discretisation of ``x' = A x + B u(tau)`` for a polynomial input
    ``u(tau) = sum_j u_j tau^j / j!`` (``u_j`` the j-th derivative at the step start).

    Parameters
    ----------
    A : array_like, shape (..., n, n)
        System matrix (a stack of systems is allowed: every leading axis is a batch axis).
    B : array_like, shape (..., n, m)
        Input matrix.
    h : float
        Step size [s], > 0.
    order : int
        Degree of the input polynomial (1: a straight line).

    Returns
    -------
    Ad, G : numpy.ndarray (..., n, n) and a list of ``order + 1`` arrays (..., n, m)
        ``x(h) = Ad x(0) + sum_j G[j] u_j``, i.e. ``Ad = e^{A h}`` and
        ``G[j] = int_0^h e^{A (h - s)} B s^j / j! ds``, from one matrix exponential of the
        augmented matrix ``[[A, B, 0, ..], [0, 0, I, ..], .., [0, .., 0]] h`` (the input and
        its derivatives as a chain of integrators).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, m = A.shape[-1], B.shape[-1]
    k = int(order) + 1
    batch = np.broadcast_shapes(A.shape[:-2], B.shape[:-2])
    M = np.zeros(batch + (n + k * m, n + k * m))
    M[..., :n, :n] = A
    M[..., :n, n:n + m] = B
    for j in range(1, k):
        M[..., n + (j - 1) * m:n + j * m, n + j * m:n + (j + 1) * m] = np.eye(m)
    E = expm(M * h)
    return E[..., :n, :n], [E[..., :n, n + j * m:n + (j + 1) * m] for j in range(k)]


#: Pade degree 13's coefficients and the norm up to which its backward error is below the
#: unit roundoff (Higham, SIAM J. Matrix Anal. Appl. 26 (2005) 1179, Table 2.3 and (10.42))
_B13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
        129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
        40840800.0, 960960.0, 16380.0, 182.0, 1.0)
_THETA13 = 5.371920351148152
#: 1 / |c_27|, the leading coefficient of the degree-13 approximant's backward error:
#: binomial(26, 13) 27!
_C27_RECIP = 10400600.0 * 10888869450418352160768000000.0


def _norm1(a) -> float:
    return float(np.abs(a).sum(axis=0).max())


def _expm_one(A):
    n = A.shape[0]
    ident = np.eye(n)
    a1 = _norm1(A)
    if a1 == 0.0:
        return ident
    if not math.isfinite(a1):
        raise ValueError("expm: the matrix has values that are not finite")
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    # the scaling from the norms of the powers, which are far below the powers of the norm
    # for the components' non-normal, badly scaled matrices (Al-Mohy and Higham, SIAM J.
    # Matrix Anal. Appl. 31 (2009) 970, Algorithm 5.1): fewer squarings, fewer digits lost
    d6 = _norm1(A6) ** (1.0 / 6.0)
    d8 = _norm1(A4 @ A4) ** 0.125
    d10 = _norm1(A4 @ A6) ** 0.1
    eta = min(max(d6, d8), max(d8, d10))
    s = max(int(math.ceil(math.log2(eta / _THETA13))), 0) if eta > 0.0 else 0
    # and more if the approximant's backward error bound at that scaling is above roundoff
    P = np.abs(A) * 2.0 ** -s
    P2 = P @ P
    P8 = (P2 @ P2) @ (P2 @ P2)
    v = ((np.ones(n) @ (P8 @ P8)) @ P8) @ P2 @ P       # the 1-norm of |A|^27
    alpha = float(v.max()) / (a1 * 2.0 ** -s * _C27_RECIP)
    if alpha > 0.0:
        s += max(int(math.ceil(math.log2(alpha / 2.0 ** -53) / 26.0)), 0)
    if s:
        A, A2, A4, A6 = A * 2.0 ** -s, A2 * 4.0 ** -s, A4 * 16.0 ** -s, A6 * 64.0 ** -s
    b = _B13
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2)
             + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * ident)
    V = (A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2)
         + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * ident)
    E = np.linalg.solve(V - U, V + U)
    for _ in range(s):
        E = E @ E
    return E


def expm(A):
    """The matrix exponential ``e^A`` of a square matrix or a stack of them.

    Scaling and squaring with the degree-13 Pade approximant, the scaling chosen from the
    1-norms of the matrix's powers and the approximant's backward error (Al-Mohy and Higham
    2009, as ``scipy.linalg.expm``, whose lower degrees for small norms are left out: degree
    13 is accurate there too). Numpy only, so that the components (and the FMUs) need no
    scipy on a run's path: ``scipy.linalg`` costs about 0.3 s of a fresh process's imports
    (it loads ``numpy.f2py`` and ``numpy.testing`` through its array-API layer). Agrees with
    ``scipy.linalg.expm`` and with a 40-digit mpmath result to about 1e-15 of the result's
    largest entry on the components' matrices (tests/test_components.py).

    Parameters
    ----------
    A : array_like, shape (..., n, n)

    Returns
    -------
    numpy.ndarray, shape (..., n, n)
    """
    A = np.asarray(A, dtype=float)
    if A.ndim == 2:
        return _expm_one(A)
    flat = A.reshape((-1,) + A.shape[-2:])
    return np.stack([_expm_one(a) for a in flat]).reshape(A.shape)


def foh_matrices(A, B, h):
    """:func:`hold_matrices` for a straight-line input ``u0 + u1 tau``: ``(Ad, G0, G1)``."""
    Ad, (G0, G1) = hold_matrices(A, B, h, 1)
    return Ad, G0, G1



def oscillator_foh_matrices(omega, zeta, h):
    """:func:`foh_matrices` of a stack of damped oscillators ``q'' + 2 zeta w q' + w^2 q =
    Q0 + Q1 tau`` (state ``[q, q']``, input ``Q``), in closed form.

    The guideway steps every mode at every step size it is given (an event cuts a step to
    any size), and a batch of 4x4 ``expm`` costs about 0.4 ms per mode; the closed form costs
    a few microseconds for all of them. Modes that are not underdamped, or for which
    ``w h < OSC_SMALL`` (where ``A^-1 (e^{Ah} - I)`` loses digits), fall back to
    :func:`foh_matrices`.

    Returns
    -------
    Ad, G0, G1 : numpy.ndarray, shapes (n, 2, 2), (n, 2, 1), (n, 2, 1)
    """
    w = np.asarray(omega, dtype=float).reshape(-1)
    z = np.broadcast_to(np.asarray(zeta, dtype=float), w.shape)
    n = w.size
    Ad = np.empty((n, 2, 2))
    G0 = np.empty((n, 2, 1))
    G1 = np.empty((n, 2, 1))
    fast = (z < 1.0) & (w * h >= OSC_SMALL)
    if fast.any():
        wf, zf = w[fast], z[fast]
        sig = zf * wf
        wd = wf * np.sqrt(1.0 - zf * zf)
        e = np.exp(-sig * h)
        c, sn = np.cos(wd * h), np.sin(wd * h)
        a11 = e * (c + sig / wd * sn)
        a12 = e * sn / wd
        a21 = -e * wf * wf / wd * sn
        a22 = e * (c - sig / wd * sn)
        Ad[fast] = np.stack([np.stack([a11, a12], -1), np.stack([a21, a22], -1)], -2)
        # A^-1 = [[-2 zeta w, -1], [w^2, 0]] / w^2; G0 = A^-1 (Ad - I) B, G1 = A^-1 (G0 - h B)
        w2 = wf * wf
        b1, b2 = a12, a22 - 1.0                       # (Ad - I) B, B = [0, 1]
        g01 = (-2.0 * sig * b1 - b2) / w2
        g02 = b1
        g11 = (-2.0 * sig * g01 - (g02 - h)) / w2
        g12 = g01
        G0[fast, :, 0] = np.stack([g01, g02], -1)
        G1[fast, :, 0] = np.stack([g11, g12], -1)
    slow = ~fast
    if slow.any():
        ws, zs = w[slow], z[slow]
        A = np.zeros((ws.size, 2, 2))
        A[:, 0, 1] = 1.0
        A[:, 1, 0] = -ws ** 2
        A[:, 1, 1] = -2.0 * zs * ws
        B = np.zeros((ws.size, 2, 1))
        B[:, 1, 0] = 1.0
        Ad[slow], G0[slow], G1[slow] = foh_matrices(A, B, h)
    return Ad, G0, G1


#: below this ``w h`` an oscillator's step matrices come from the matrix exponential
OSC_SMALL = 1e-2


def hermite_derivatives(z0, d0, z1, d1, h):
    """Second and third derivatives at tau = 0 of the cubic through the values ``z0``, ``z1``
    and rates ``d0``, ``d1`` at tau = 0 and tau = h (Hermite):
    ``z(tau) = z0 + d0 tau + z'' tau^2 / 2 + z''' tau^3 / 6`` (the vehicle's surface input)."""
    inv_h = 1.0 / h
    sec = (z1 - z0) * inv_h
    return ((6.0 * sec - 4.0 * d0 - 2.0 * d1) * inv_h,
            (6.0 * (d0 + d1) - 12.0 * sec) * (inv_h * inv_h))


class StepCache(dict):
    """Discretisations per step size, at most ``CACHE_SIZE`` of them (oldest dropped)."""

    def get_or_make(self, h, make):
        m = self.get(h)
        if m is None:
            if len(self) >= CACHE_SIZE:
                del self[next(iter(self))]
            m = self[h] = make(h)
        return m
