"""Linear model of one car: cabin heave and pitch, three bogies, three electromagnets.

State (13), deviations from static equilibrium on rigid track, SI, positive downward::

    x = [z_c, theta_c, z_b1, z_b2, z_b3,  z_c', theta_c', z_b1', z_b2', z_b3',  di_1, di_2, di_3]

Equations (docs/model.md §2, paper Eqs. 4, 7-9), j = 1..3, x_j = x_c + a_j::

    s_j  = z_c - a_j theta_c - z_bj              secondary suspension stretch
    f_j  = k_s s_j + c_s s_j'                    suspension force
    m_c z_c''     = - sum_j f_j
    I_c theta_c'' = + sum_j a_j f_j
    m_b z_bj''    = f_j - dF_j
    dF_j = k_i di_j - k_z dz_j,   dz_j = z_bj - r_j
    L_0 di_j'     = - R di_j + L_0 (i_0/z_0) dz_j' + dv_j

``r_j`` is the guideway surface under magnet ``j`` (girder deflection plus roughness) and
``dv_j`` the control voltage increment. In first-order form::

    x' = A x + B_v dv + B_r r + B_rd r'

The model is linear and time invariant: every FMU step or reference right-hand side is a
matrix product with the matrices precomputed here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .parameters import OperatingPoint, VehicleParams

N_STATES = 13
IDX_ZC, IDX_TH = 0, 1
IDX_ZB = slice(2, 5)
IDX_V = slice(5, 10)
IDX_ZBD = slice(7, 10)
IDX_DI = slice(10, 13)


@dataclass
class CarModel:
    """State-space matrices of one car (see module docstring).

    Attributes
    ----------
    A : (13, 13) array
    Bv : (13, 3) array      control voltage increments dv [V]
    Br, Brd : (13, 3) arrays  surface under the magnets r [m] and its rate r' [m/s]
    T : (3, 5) array        suspension stretch s = T q, q = first five states
    """

    params: VehicleParams
    op: OperatingPoint

    @classmethod
    def of(cls, params: VehicleParams) -> "CarModel":
        m = cls(params, OperatingPoint.of(params))
        m._build()
        return m

    def _build(self):
        p, op = self.params, self.op
        a = np.asarray(p.a)
        T = np.zeros((3, 5))
        T[:, 0] = 1.0
        T[:, 1] = -a
        T[:, 2:] = -np.eye(3)
        M = np.diag([p.m_c, p.I_c, p.m_b, p.m_b, p.m_b])
        Minv = np.linalg.inv(M)
        Ks = p.k_s * T.T @ T
        Cs = p.c_s * T.T @ T
        E = np.zeros((5, 3))
        E[2:, :] = np.eye(3)              # magnet force increments act on the bogies only
        kz, ki = np.diag(op.k_z), np.diag(op.k_i)
        A = np.zeros((13, 13))
        A[0:5, 5:10] = np.eye(5)
        # M q'' = -Ks q - Cs q' - E (k_i di - k_z (z_b - r))
        A[5:10, 0:5] = Minv @ (-Ks + E @ kz @ E.T)
        A[5:10, 5:10] = Minv @ (-Cs)
        A[5:10, 10:13] = Minv @ (-E @ ki)
        Br = np.zeros((13, 3))
        Br[5:10, :] = Minv @ (-E @ kz)
        # L0 di' = -R di + L0 (i0/z0)(z_b' - r') + dv
        g = op.i0 / op.z0
        A[10:13, 10:13] = -op.R / op.L0 * np.eye(3)
        A[10:13, 7:10] = np.diag(g)
        Brd = np.zeros((13, 3))
        Brd[10:13, :] = -np.diag(g)
        Bv = np.zeros((13, 3))
        Bv[10:13, :] = np.eye(3) / op.L0
        self.A, self.Bv, self.Br, self.Brd, self.T, self.M = A, Bv, Br, Brd, T, M
        # output maps: gap dz = Cz x - r, gap rate = Czd x - r', force increment dF = Cf x + kz r
        self.Cz = np.zeros((3, 13)); self.Cz[:, IDX_ZB] = np.eye(3)
        self.Czd = np.zeros((3, 13)); self.Czd[:, IDX_ZBD] = np.eye(3)
        self.Ci = np.zeros((3, 13)); self.Ci[:, IDX_DI] = np.eye(3)
        self.Cf = ki @ self.Ci - kz @ self.Cz
        self.Df_r = kz.copy()

    @property
    def B(self) -> np.ndarray:
        """All inputs at once, (13, 9): [dv, r, r']."""
        return np.hstack([self.Bv, self.Br, self.Brd])

    def derivative(self, x, dv, r, rd):
        """x' for the state ``x`` (13,) or (13, k) and inputs of 3 (or (3, k))."""
        return self.A @ x + self.Bv @ dv + self.Br @ r + self.Brd @ rd

    def gap(self, x, r):
        """Gap fluctuation dz_j = z_bj - r_j [m]."""
        return x[IDX_ZB] - r

    def force_increment(self, x, r):
        """dF_j = k_i di_j - k_z dz_j [N], upward on the bogie, downward on the girder."""
        return self.op.k_i * x[IDX_DI] - self.op.k_z * (x[IDX_ZB] - r)

    def suspension_stretch(self, x):
        """(s_j, s_j') of the three secondary suspensions."""
        return self.T @ x[0:5], self.T @ x[5:10]

    def energy_rates(self, x, r):
        """Integrands of the bogie energy terms (paper Eq. 15, Appendix C) at one instant.

        Returns ``(E_K, E_S, dE_C, dE_M, dE_D)``: the two internal energies and the rates
        of the three external ones, summed over the bogies::

            E_K = sum 1/2 m_b z_bj'^2,  E_S = sum 1/2 k_s s_j^2,
            dE_C = sum (k_s s_j + c_s s_j') w_j,  w_j = z_c' - a_j theta_c',
            dE_M = - sum dF_j z_bj',  dE_D = sum c_s s_j'^2.
        """
        p = self.params
        s, sd = self.suspension_stretch(x)
        zbd = x[IDX_ZBD]
        w = x[5] - np.asarray(p.a)[:, None] * x[6] if x.ndim == 2 else x[5] - np.asarray(p.a) * x[6]
        f = p.k_s * s + p.c_s * sd
        dF = self.force_increment(x, r)
        return (0.5 * p.m_b * (zbd ** 2).sum(axis=0), 0.5 * p.k_s * (s ** 2).sum(axis=0),
                (f * w).sum(axis=0), -(dF * zbd).sum(axis=0), (p.c_s * sd ** 2).sum(axis=0))

    def rigid_track_plant(self):
        """Design model on a rigid smooth guideway: (A, B_v, C_y) with y = [dz1, dz1', dz2, ...]."""
        C = np.zeros((6, 13))
        for j in range(3):
            C[2 * j, 2 + j] = 1.0
            C[2 * j + 1, 7 + j] = 1.0
        return self.A.copy(), self.Bv.copy(), C
