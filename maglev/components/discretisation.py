"""Exact discretisation of linear time-invariant systems with polynomial inputs.

The components integrate ``x' = A x + B u(tau)`` with ``u(tau) = u0 + u1 tau`` (and, for
the vehicle's surface, up to a cubic) exactly::

    x(t + h) = Ad x + G0 u0 + G1 u1,
    expm([[A, B, 0], [0, 0, I], [0, 0, 0]] h) = [[Ad, G0, G1], [0, I, h I], [0, 0, I]]

(:func:`foh_matrices`, one ``scipy.linalg.expm`` of the augmented matrix), with the matrices
cached per step size ``h`` (:class:`StepCache`); a step is a few matrix-vector products,
without Python loops over modes or magnets.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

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
    E = scipy.linalg.expm(M * h)
    return E[..., :n, :n], [E[..., :n, n + j * m:n + (j + 1) * m] for j in range(k)]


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
