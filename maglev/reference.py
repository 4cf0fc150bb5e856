"""Monolithic reference: the whole train-controller-guideway system as one ODE.

All cars, their controllers and all girders are integrated together. The coupling is written
here directly (surface under each magnet, magnet forces on the girders), independently of how
the FMUs exchange signals, so that the co-simulation can be verified against it. The state is::

    Y = [q, q', X (13 per car), Xc (controller states per car), E_C, E_M, E_D (per car)]

The default integrator (``method="pieces"``, :func:`solve_reference`) is the Dormand-Prince
5(4) Runge-Kutta at fixed steps on the pieces between the instants at which some magnet
crosses a break of the roughness spline or of the mode shapes (supports among them): inside a
piece the right-hand side is smooth (polynomial roughness, smooth mode shapes), so a
fifth-order step keeps its order there, while an adaptive solver stepping across the breaks
(the spline's third derivative jumps every 0.05 m) is held to steps of a fraction of a
millisecond. With the linear magnet the right-hand side is affine in the state with a
coupling of rank 3 n_m (:meth:`ReferenceSystem.stage_matrices`), assembled for many stages at
once, so that a stage costs three matrix-vector products. scipy's adaptive solvers stay
available (``method="RK45"``, the former default, at rtol 1e-8), split at every support
crossing where the surface slope (and so r_j') jumps.

Only the girders under the train are in the ODE of ``"pieces"`` (:func:`girder_windows`: the
run is cut where some magnet crosses a girder's end); every other girder is in free vibration
and advanced exactly (:func:`free_vibration`) to when a magnet arrives and to the samples of
its midspans, so the cost per simulated second does not grow with the line.

With ``vehicle.magnet = "nonlinear"`` the magnets' force and current equations are the exact
ones (:meth:`ReferenceSystem.magnet_remainder`, in the physical current and gap; the vehicle
FMU integrates the same equations in the flux), added to the linear block.
"""

from __future__ import annotations

import time as _time

import numpy as np
from scipy.integrate import solve_ivp

from . import interrupt
from .control.lqg import LinearController
from .errors import ConfigError, Interrupted, SimulationError, check_choice, gap_error
from .results import RunResult
from .scenario import Scenario
from .vehicle import CarModel


class ReferenceSystem:
    """Right-hand side and output map of the coupled system of a :class:`Scenario`.

    The vehicles and controllers of all cars form one constant linear block
    ``Z' = Azz Z + Bzr r + Bzrd r'`` with ``Z = [X_1 .. X_nc, Xc_1 .. Xc_nc]``; only the mode
    shapes under the moving magnets change with time. Everything constant is assembled once.
    """

    def __init__(self, sc: Scenario, controller: LinearController | None = None,
                 magnet: str | None = None):
        self.sc = sc
        magnet = magnet or sc.config.get("vehicle", {}).get("magnet", "linear")
        self.nonlinear = check_choice("vehicle.magnet", magnet, ("linear", "nonlinear")) == "nonlinear"
        self.car = car = CarModel.of(sc.train.car)
        if controller is None:
            controller = sc.controller_law()
            if controller is None:
                raise ConfigError("the monolithic reference needs the control law: a foreign "
                                  "controller FMU (controller.kind = path) has none; pass it as "
                                  "a LinearController")
        self.ctrl = ctrl = controller
        self.nc = nc = sc.train.n_cars
        self.nq = nq = sc.line.n_q
        self.ncs = ncs = controller.n_states
        self.sl_q = slice(0, nq)
        self.sl_qd = slice(nq, 2 * nq)
        o = 2 * nq
        self.sl_z = slice(o, o + (13 + ncs) * nc)
        self.sl_x = slice(o, o + 13 * nc); o += 13 * nc
        self.sl_xc = slice(o, o + ncs * nc); o += ncs * nc
        self.sl_e = slice(o, o + 3 * nc); o += 3 * nc
        self.n = o
        self.F0 = sc.magnet_forces_static()
        I = np.eye(nc)
        kron = np.kron
        # controller input y = [dz, dz', di] per car = Cy X + Dyr r + Dyrd r'
        Cy1 = np.vstack([car.Cz, car.Czd, car.Ci])
        Dyr1 = np.vstack([-np.eye(3), np.zeros((3, 3)), np.zeros((3, 3))])
        Dyrd1 = np.vstack([np.zeros((3, 3)), -np.eye(3), np.zeros((3, 3))])
        Cy, Dyr, Dyrd = kron(I, Cy1), kron(I, Dyr1), kron(I, Dyrd1)
        A, Bv, Br, Brd = (kron(I, m) for m in (car.A, car.Bv, car.Br, car.Brd))
        Ac, Bc, Cc, Dc = (kron(I, m) for m in (ctrl.Ac, ctrl.Bc, ctrl.Cc, ctrl.Dc))
        self.Azz = np.block([[A + Bv @ Dc @ Cy, Bv @ Cc], [Bc @ Cy, Ac]])
        self.Bzr = np.vstack([Br + Bv @ Dc @ Dyr, Bc @ Dyr])
        self.Bzrd = np.vstack([Brd + Bv @ Dc @ Dyrd, Bc @ Dyrd])
        # voltage, force, energy maps on Z
        nz = self.Azz.shape[0]
        self.CU = np.hstack([Dc @ Cy, Cc]); self.DUr = Dc @ Dyr; self.DUrd = Dc @ Dyrd
        kz = np.tile(car.op.k_z, nc)
        self.kz = kz
        self.CF = np.hstack([kron(I, car.Cf), np.zeros((3 * nc, ncs * nc))])   # dF = CF Z + kz r
        p = car.params
        a = np.asarray(p.a)
        T = kron(I, car.T)                       # s = T q_car
        sel_q = np.zeros((5 * nc, nz)); sel_qd = np.zeros((5 * nc, nz))
        for k in range(nc):
            sel_q[5 * k:5 * k + 5, 13 * k:13 * k + 5] = np.eye(5)
            sel_qd[5 * k:5 * k + 5, 13 * k + 5:13 * k + 10] = np.eye(5)
        W1 = np.zeros((3, 5)); W1[:, 0] = 1.0; W1[:, 1] = -a       # w_j = z_c' - a_j theta'
        self.Ts = T @ sel_q
        self.Tsd = T @ sel_qd
        self.Tw = kron(I, W1) @ sel_qd
        self.Tzbd = np.zeros((3 * nc, nz))
        for k in range(nc):
            self.Tzbd[3 * k:3 * k + 3, 13 * k + 7:13 * k + 10] = np.eye(3)
        self.ks, self.cs = p.k_s, p.c_s
        self.Tenergy = np.vstack([self.Ts, self.Tsd, self.Tw, self.Tzbd])
        # the nonlinear magnet: where its states sit in Z, and its constants per magnet
        base = 13 * np.repeat(np.arange(nc), 3) + np.tile(np.arange(3), nc)
        self.i_zb, self.i_zbd, self.i_di = base + 2, base + 7, base + 10
        op = car.op
        self.i0, self.ki = np.tile(op.i0, nc), np.tile(op.k_i, nc)
        self.c_mag = 2.0 * op.L0 * op.z0               # mu0 N^2 A
        self.z0, self.L0, self.R, self.m_b = op.z0, op.L0, op.R, p.m_b
        # for rhs_stage: the surface and its rate enter Z' through one matrix
        self.Bzrr = np.hstack([self.Bzr, self.Bzrd])
        self.line_k, self.line_c = sc.line.stiffness, sc.line.damping

    def magnet_remainder(self, Z, r, rd):
        """What the nonlinear magnet adds to the linear block (``Z`` (nz,) or (nz, N)).

        Written in the physical variables, gap z = z_0 + dz, current i = i_0 + di::

            F = mu0 N^2 A i^2 / (4 z^2),   L(z) = mu0 N^2 A / (2 z),
            d(L(z) i)/dt = v - R i   =>   di' = (v - R i) / L(z) + i z' / z

        Returns ``(dZd, dF)``: the difference of Z' from the linear block's (bogie
        accelerations and current rates) and the magnet force increment F - F0 (all magnets).
        """
        zb, zbd, di = Z[self.i_zb], Z[self.i_zbd], Z[self.i_di]
        F0 = self.F0 if Z.ndim == 1 else self.F0[:, None]
        i0, ki, kz = ((v if Z.ndim == 1 else v[:, None]) for v in (self.i0, self.ki, self.kz))
        dz, dzd = zb - r, zbd - rd
        z, i = self.z0 + dz, i0 + di
        dv = self.CU @ Z + self.DUr @ r + self.DUrd @ rd
        F = self.c_mag * i * i / (4.0 * z * z)
        did = (dv - self.R * di) * (z / (self.z0 * self.L0)) + i * dzd / z     # v - R i = dv - R di
        did_lin = (dv - self.R * di) / self.L0 + i0 * dzd / self.z0
        dF = F - F0
        dZd = np.zeros_like(Z)
        dZd[self.i_zbd] = -(dF - (ki * di - kz * dz)) / self.m_b
        dZd[self.i_di] = did - did_lin
        return dZd, dF

    def unpack(self, Y):
        """Views (q, qd, X (13, nc), Xc (ncs, nc)) of a state vector."""
        X = Y[self.sl_x].reshape(self.nc, 13).T
        Xc = Y[self.sl_xc].reshape(self.nc, self.ncs).T
        return Y[self.sl_q], Y[self.sl_qd], X, Xc

    def surface(self, t, q, qd):
        """Positions, mode shapes, surface r and its rate r' under every magnet at time t."""
        sc = self.sc
        x = sc.positions(t)
        Phi, dPhi = sc.line.Phi_dPhi(x)
        zr, zs = sc.roughness.z_slope(x)
        r = Phi @ q + zr
        rd = Phi @ qd + sc.V * (dPhi @ q + zs)
        return x, Phi, r, rd

    def rhs(self, t, Y):
        interrupt.check()               # a safe point: stops the segment, the earlier ones stay
        q, qd = Y[self.sl_q], Y[self.sl_qd]
        Z = Y[self.sl_z]
        _, Phi, r, rd = self.surface(t, q, qd)
        Zd = self.Azz @ Z + self.Bzr @ r + self.Bzrd @ rd
        if self.nonlinear:
            dZd, dF = self.magnet_remainder(Z, r, rd)
            Zd += dZd
        else:
            dF = self.CF @ Z + self.kz * r
        line = self.sc.line
        qdd = -line.stiffness * q - line.damping * qd + Phi.T @ (self.F0 + dF)
        # bogie energy rates (paper Eq. 15): cabin input, magnet input, damper dissipation
        s, sd, w, zbd = (self.Tenergy @ Z).reshape(4, -1)
        f = self.ks * s + self.cs * sd
        Ed = np.stack([f * w, -dF * zbd, self.cs * sd * sd]).reshape(3, self.nc, 3).sum(axis=2)
        return np.concatenate([qd, qdd, Zd, Ed.T.ravel()])

    def rhs_stage(self, Y, M, w, Phi):
        """:meth:`rhs` with the time functions already evaluated (the fixed-step hot path).

        ``M`` (2 n_m, 2 n_q) and ``w`` (2 n_m,) give the surface and its rate under the magnets
        as ``[r, r'] = M [q, q'] + w``: ``M = [[Phi, 0], [V dPhi, Phi]]``, ``w = [z_r, V z_r']``;
        ``Phi`` (n_m, n_q) are the mode shapes under the magnets.
        """
        nq2, nm = 2 * self.nq, 3 * self.nc
        Z = Y[self.sl_z]
        rr = M @ Y[:nq2] + w
        r, rd = rr[:nm], rr[nm:]
        Zd = self.Azz @ Z + self.Bzrr @ rr
        if self.nonlinear:
            dZd, dF = self.magnet_remainder(Z, r, rd)
            Zd += dZd
        else:
            dF = self.CF @ Z + self.kz * r
        q, qd = Y[self.sl_q], Y[self.sl_qd]
        qdd = Phi.T @ (self.F0 + dF) - self.line_k * q - self.line_c * qd
        s, sd, wv, zbd = (self.Tenergy @ Z).reshape(4, -1)
        f = self.ks * s + self.cs * sd
        Ed = np.stack([f * wv, -dF * zbd, self.cs * sd * sd]).reshape(3, self.nc, 3).sum(axis=2)
        return np.concatenate([qd, qdd, Zd, Ed.T.ravel()])

    def constant_matrix(self):
        """The time-invariant part ``A0`` of ``y' = A0 y + L_k R_k y + b_k`` (see
        :meth:`stage_matrices`), ``y = [q, q', Z]``: the free girder modes and the
        vehicle-controller block."""
        nq = self.nq
        nz = self.Azz.shape[0]
        ny = 2 * nq + nz
        ar = np.arange(nq)
        A0 = np.zeros((ny, ny))
        A0[ar, nq + ar] = 1.0
        A0[nq + ar, ar] = -self.line_k
        A0[nq + ar, nq + ar] = -self.line_c
        A0[2 * nq:, 2 * nq:] = self.Azz
        return A0

    def stage_matrices(self, Phi, dPhi, zr, zs, out=None):
        """The linear system at k instants as ``y' = A0 y + L_k (R_k y) + b_k``, ``y = [q, q', Z]``.

        ``Phi``, ``dPhi`` (k, n_m, n_q): mode shapes and slopes under the magnets; ``zr``,
        ``zs`` (k, n_m): roughness and its slope there. With the linear magnet the whole
        right-hand side but the energies (quadratic, :meth:`energy_rates`) is this affine
        map; the coupling passes through the 3 n_m signals ``R_k y`` = (force increment
        without the roughness's share ``kz Phi q + CF Z``, surface ``Phi q`` and its rate
        ``Phi q' + V dPhi q`` under the magnets), so that assembling ``R_k`` and ``L_k`` for
        many instants at once is cheap and leaves three matrix-vector products per stage.

        Parameters
        ----------
        out : tuple, optional
            ``(R, L, b)`` of a previous call with at least k instants, reused (their constant
            blocks are already in place; only the time-varying ones are written).

        Returns
        -------
        R : numpy.ndarray, shape (k, 3 n_m, n_y)
        L : numpy.ndarray, shape (k, n_y, 3 n_m)
        b : numpy.ndarray, shape (k, n_y)
        """
        k, nm, nq = Phi.shape
        V = self.sc.V
        nz = self.Azz.shape[0]
        ny = 2 * nq + nz
        if out is None or out[0].shape[0] < k:
            R = np.zeros((k, 3 * nm, ny))
            R[:, :nm, 2 * nq:] = self.CF
            L = np.zeros((k, ny, 3 * nm))
            L[:, 2 * nq:, nm:2 * nm] = self.Bzr                 # Z' += Bzr r + Bzrd r'
            L[:, 2 * nq:, 2 * nm:] = self.Bzrd
            b = np.zeros((k, ny))
        else:
            R, L, b = (a[:k] for a in out)
        np.multiply(self.kz[:, None], Phi, out=R[:, :nm, :nq])
        R[:, nm:2 * nm, :nq] = Phi
        np.multiply(V, dPhi, out=R[:, 2 * nm:, :nq])
        R[:, 2 * nm:, nq:2 * nq] = Phi
        L[:, nq:2 * nq, :nm] = Phi.transpose(0, 2, 1)          # q'' += Phi^T dF
        b[:, nq:2 * nq] = np.einsum("kmn,km->kn", Phi, self.F0 + self.kz * zr)
        b[:, 2 * nq:] = zr @ self.Bzr.T + V * (zs @ self.Bzrd.T)
        return R, L, b

    def energy_rates(self, y, Phi, zr):
        """E_C', E_M', E_D' of every car (k, 3 n_c) at k instants of ``y = [q, q', Z]`` (k, n_y)
        with the linear magnet (paper Eq. 15, as in :meth:`rhs`)."""
        nq = self.nq
        Z = y[:, 2 * nq:]
        r = np.einsum("kmn,kn->km", Phi, y[:, :nq]) + zr
        dF = Z @ self.CF.T + self.kz * r
        s, sd, w, zbd = (Z @ self.Tenergy.T).reshape(len(y), 4, -1).transpose(1, 0, 2)
        f = self.ks * s + self.cs * sd
        Ed = np.stack([f * w, -dF * zbd, self.cs * sd * sd], axis=1)      # (k, 3, n_m)
        return Ed.reshape(len(y), 3, self.nc, 3).sum(axis=3).transpose(0, 2, 1).reshape(len(y), -1)

    def gap_margin(self, t, Y):
        """z_0 - max_j |dz_j|: crosses zero when a gap closes or opens beyond the nominal gap."""
        q, qd, X, _ = self.unpack(Y)
        _, _, r, _ = self.surface(t, q, qd)
        dz = X[2:5].T.ravel() - r
        return self.car.op.z0 - np.max(np.abs(dz))

    def outputs(self, t, Ys) -> RunResult:
        """Sampled signals for states ``Ys`` (n, N) at times ``t`` (N,), vectorised over samples."""
        sc, car = self.sc, self.car
        t = np.asarray(t, dtype=float)
        N = len(t)
        nc, nm = self.nc, 3 * self.nc
        r = np.empty((nm, N)); rd = np.empty((nm, N))
        for ch in np.array_split(np.arange(N), max(1, N // 1000)):
            if ch.size == 0:
                continue
            x = sc.positions(t[ch])                       # (k, nm)
            Phi, dPhi = sc.line.Phi_dPhi(x.ravel())
            Phi = Phi.reshape(ch.size, nm, -1); dPhi = dPhi.reshape(ch.size, nm, -1)
            zr, zs = sc.roughness.z_slope(x)
            q = Ys[self.sl_q][:, ch]; qd = Ys[self.sl_qd][:, ch]
            r[:, ch] = (np.einsum("kmn,nk->mk", Phi, q) + zr.T)
            rd[:, ch] = (np.einsum("kmn,nk->mk", Phi, qd)
                         + sc.V * (np.einsum("kmn,nk->mk", dPhi, q) + zs.T))
        Z = Ys[self.sl_z]
        Zd = self.Azz @ Z + self.Bzr @ r + self.Bzrd @ rd
        if self.nonlinear:
            dZd, dF = self.magnet_remainder(Z, r, rd)
            Zd += dZd
        Xs = Z[:13 * nc].reshape(nc, 13, N)
        Xd = Zd[:13 * nc].reshape(nc, 13, N)
        gap = Xs[:, 2:5, :].reshape(nm, N) - r
        gapd = Xs[:, 7:10, :].reshape(nm, N) - rd
        U = self.CU @ Z + self.DUr @ r + self.DUrd @ rd
        F = self.F0[:, None] + (dF if self.nonlinear else self.CF @ Z + self.kz[:, None] * r)
        mid = sc.line.midspan_deflection(Ys[self.sl_q])
        s = self.Ts @ Z
        EK = 0.5 * car.params.m_b * ((self.Tzbd @ Z) ** 2).sum(axis=0)
        ES = 0.5 * self.ks * (s ** 2).sum(axis=0)
        E = Ys[self.sl_e].reshape(nc, 3, N).sum(axis=0)
        energy = np.column_stack([EK, ES, E[0], E[1], E[2]])
        return RunResult(time=t, x_front=sc.x_front0 + sc.V * t,
                         heave=Xs[:, 0, :].T, pitch=Xs[:, 1, :].T, heave_accel=Xd[:, 5, :].T,
                         pitch_accel=Xd[:, 6, :].T,
                         airgap=gap.T, airgap_rate=gapd.T, current=Xs[:, 10:13, :].reshape(nm, N).T,
                         voltage=U.T, force=F.T, midspan=np.atleast_2d(mid).T if mid.ndim == 1 else mid.T,
                         energy=energy, info={"spans_per_girder": sc.girder.n_spans})


def _dp5():
    """Dormand-Prince 5(4) (scipy's RK45): A (7, 7) with the FSAL row, b (6,), c (7,) and
    the 4th-order dense output P (7, 4)."""
    from scipy.integrate import RK45 as m
    A = np.zeros((7, 7))
    A[:6, :5] = m.A
    A[6, :6] = m.B
    return A, np.array(m.B), np.append(m.C, 1.0), np.array(m.P)


#: The fixed-step method of :func:`solve_reference`.
PIECES = "pieces"
#: Its largest step [s], and the largest ``h omega_max`` of a step (omega_max the fastest
#: eigenvalue of the girders and of the vehicle-controller block [rad/s]). At h omega = 1.5
#: the Dormand-Prince 5 step is well inside its stability region (|h lambda| < 3.3 on the
#: imaginary axis) and its local error on the fastest mode is about (h omega)^6/720 = 2 %
#: of that mode's small share: on the baseline the gap histories move by 2.5e-6 of their
#: peak against steps of 1/omega_max (docs/model.md, "Monolithic reference").
MAX_STEP_S = 2e-3
STEP_OMEGA = 1.5


def _roughness_breaks(rough):
    """Break points [m] of the roughness's piecewise polynomial, or None if it has none known
    (a roughness object that is not a :class:`~maglev.roughness.RoughnessProfile`)."""
    for _ in range(4):
        b = getattr(rough, "breaks", None)
        if b is not None:
            return np.asarray(b, dtype=float)
        inner = getattr(rough, "profile", None)
        if inner is None:
            return None
        rough = inner
    return None


def _mode_breaks(sc):
    """Break points [m] of the mode shapes along the line (the elements of piecewise cubic
    modes; the supports for the analytic ones)."""
    if sc.line.rigid:
        return np.zeros(0)
    return sc.line.mode_breaks()


def piece_grid(sc, t_end, h_max, t_start=0.0):
    """Steps of the fixed-step method from ``t_start`` to ``t_end`` [s]: the pieces between the
    times at which some magnet crosses a break of the roughness or of the mode shapes (the
    supports among them), cut into equal steps of at most ``h_max`` [s].

    Returns
    -------
    start, h : numpy.ndarray
        Start time and length of every step [s].
    jump : numpy.ndarray of bool
        Steps that start where the right-hand side may jump (a support crossing: the slope of
        the mode shapes jumps there), so that their first stage is evaluated afresh.
    """
    rb = _roughness_breaks(sc.roughness)
    X = np.concatenate([rb, _mode_breaks(sc)])
    V, x0 = sc.V, sc.x_front0
    lo, hi = x0 + sc.offsets.min() + V * t_start, x0 + sc.offsets.max() + V * t_end
    X = np.unique(X[(X > lo) & (X < hi)])
    tk = ((X[None, :] - x0 - sc.offsets[:, None]) / V).ravel()
    tb = np.unique(np.concatenate([[t_start, t_end], tk[(tk > t_start) & (tk < t_end)]]))
    # breaks closer than 1e-9 s are one (a sliver step would be harmless but wasted)
    tb = tb[np.concatenate([[True], np.diff(tb) > 1e-9])]
    tb[-1] = t_end
    L = np.diff(tb)
    n = np.maximum(1, np.ceil(L / h_max - 1e-9).astype(np.intp))
    h = np.repeat(L / n, n)
    first = np.cumsum(n) - n
    start = np.repeat(tb[:-1], n) + (np.arange(n.sum()) - np.repeat(first, n)) * h
    ct = sc.crossing_times()
    jump = np.zeros(start.size, dtype=bool)
    if ct.size:
        k = np.clip(np.searchsorted(ct, start), 0, ct.size - 1)
        k2 = np.clip(k - 1, 0, ct.size - 1)
        jump = np.minimum(np.abs(ct[k] - start), np.abs(ct[k2] - start)) < 2e-9
    jump[0] = True
    return start, h, jump


def _solve_pieces(sysm, sc, t_out, t_end, h_max, chunk=64, t_start=0.0, Y0=None, progress=None):
    """Dormand-Prince 5(4) at fixed steps on the pieces of :func:`piece_grid` from
    ``t_start`` (state ``Y0``, default rest) to ``t_end``, the samples ``t_out`` (within that
    interval) from its dense output (see :func:`solve_reference`).

    Returns (t, Y at the samples, failure or None, right-hand side evaluations, steps done,
    the state at the end of the last step done).
    """
    A, b, c, P = _dp5()
    ns = 7                                  # six stages and the FSAL one (the next first)
    bE = np.append(b, 0.0)
    start, h, jump = piece_grid(sc, t_end, h_max, t_start)
    nstep = start.size
    nm, nq = 3 * sysm.nc, sysm.nq
    V = sc.V
    # stage times pulled 1e-9 of a step inside it, so that a stage at a step end evaluates
    # the surface and the mode shapes on the piece's own side of a break (the slope of the
    # shapes jumps at a support); the shift changes the result by ~1e-9 h |Y''|
    ce = 1e-9 + c * (1.0 - 2e-9)
    ny = sysm.sl_e.start
    linear = not sysm.nonlinear
    A0 = sysm.constant_matrix() if linear else None
    bufs = None
    Y = np.zeros(sysm.n) if Y0 is None else np.array(Y0, dtype=float)
    Yend = np.empty((sysm.n, nstep + 1))
    Yend[:, 0] = Y
    nk = ny if linear else sysm.n
    # samples: sample m lies in step sample_step[m] at the fraction theta[m] of it
    end = start + h
    sample_step = np.minimum(np.searchsorted(end, t_out - 1e-12), nstep - 1)
    theta = np.clip((t_out - start[sample_step]) / h[sample_step], 0.0, 1.0)
    Ys = np.empty((sysm.n, t_out.size))
    failed = None
    done = 0
    n_rhs = 0
    K_last = None
    for s0 in range(0, nstep, chunk):
        try:
            if progress is not None:
                progress(float(start[s0]))
            interrupt.check()         # a safe point: the samples reached so far are kept
        except Interrupted as e:
            failed = e
            break
        s1 = min(nstep, s0 + chunk)
        m = s1 - s0
        tt = start[s0:s1, None] + ce[None, :] * h[s0:s1, None]        # (m, ns)
        x = sc.positions(tt.ravel())                                 # (m ns, nm)
        Phi, dPhi = sc.line.Phi_dPhi(x.ravel())
        zr, zs = sc.roughness.z_slope(x)
        kk = tt.size
        Phi = Phi.reshape(kk, nm, nq)
        dPhi = dPhi.reshape(kk, nm, nq)
        Kc = np.empty((m, ns, nk))
        ysc = np.empty((m, ns, nk))
        if linear:
            Rs, Ls, bs = bufs = sysm.stage_matrices(Phi, dPhi, zr, zs, bufs)
        else:
            M = np.zeros((kk, 2 * nm, 2 * nq))
            M[:, :nm, :nq] = Phi
            M[:, nm:, :nq] = V * dPhi
            M[:, nm:, nq:] = Phi
            w = np.concatenate([zr, V * zs], axis=1)
        y = Y[:nk]
        for st in range(s0, s1):
            hs = h[st]
            K = Kc[st - s0]
            yv = ysc[st - s0]
            i = (st - s0) * ns
            for j in range(ns):
                yj = yv[j]
                if j == 0:
                    yj[:] = y
                    if K_last is not None and not jump[st]:
                        K[0] = K_last             # FSAL: the last stage of the step before
                        continue
                elif j == 1:
                    np.multiply(K[0], hs * A[1, 0], out=yj)
                    yj += y
                else:
                    np.dot(A[j, :j], K[:j], out=yj)
                    yj *= hs
                    yj += y
                Kj = K[j]
                n_rhs += 1
                if linear:
                    np.dot(A0, yj, out=Kj)
                    Kj += Ls[i + j] @ (Rs[i + j] @ yj)
                    Kj += bs[i + j]
                else:
                    Kj[:] = sysm.rhs_stage(yj, M[i + j], w[i + j], Phi[i + j])
            y = yv[6]                             # y_(n+1): the FSAL stage's argument
            K_last = K[6]
            Yend[:nk, st + 1] = y
        if linear:
            # the energies are quadratures of the stage values with the same weights
            Ed = sysm.energy_rates(ysc.reshape(kk, ny), Phi, zr).reshape(m, ns, -1)
            dE = np.einsum("j,kje->ke", bE, Ed) * h[s0:s1, None]
            Yend[ny:, s0 + 1:s1 + 1] = (Y[ny:] + np.cumsum(dE, axis=0)).T
            KE = np.concatenate([Kc, Ed], axis=2)
        else:
            KE = Kc
        # the gap margin at the step ends of the chunk; a crossing is located by the
        # adaptive solver over the step in which it happens
        with np.errstate(invalid="ignore", over="ignore"):
            te = end[s0:s1]
            xe = sc.positions(te)
            Pe, _ = sc.line.Phi_dPhi(xe.ravel())
            re = np.einsum("kmn,nk->km", Pe.reshape(m, nm, nq), Yend[:nq, s0 + 1:s1 + 1])
            re = re + sc.roughness.z(xe)
            Xe = Yend[sysm.sl_x, s0 + 1:s1 + 1].reshape(sysm.nc, 13, -1)[:, 2:5].reshape(nm, -1)
            margin = sysm.car.op.z0 - np.abs(Xe.T - re).max(axis=1)
        bad = np.flatnonzero(~(margin >= 0.0))
        s_ok = s1 if not bad.size else s0 + int(bad[0])
        # dense output of the samples in the steps completed: y_n + h K^T P [th, th^2, ..]
        sel = np.flatnonzero((sample_step >= s0) & (sample_step < s_ok))
        if sel.size:
            k = sample_step[sel] - s0
            th = theta[sel]
            pw = th[:, None] ** np.arange(1, P.shape[1] + 1)
            wts = (pw @ P.T) * h[sample_step[sel]][:, None]            # (n_s, ns)
            Ys[:, sel] = Yend[:, sample_step[sel]] + np.einsum("sj,sjn->ns", wts, KE[k])
        if bad.size:
            failed = _locate_failure(sysm, start[s_ok], end[s_ok], Yend[:, s_ok])
            done = s_ok
            break
        Y = Yend[:, s1].copy()
        done = s1
    # a sample at the start is the initial state, no step needed (kept when a window of
    # _solve_windows is interrupted at its first safe point; theta = 0 gives it bit for bit)
    first = t_out <= start[0] + 1e-12
    Ys[:, first] = Yend[:, :1]
    ok = (sample_step < done) | first
    return t_out[ok], Ys[:, ok], failed, n_rhs, done, Yend[:, done]


class _WindowScenario:
    """A scenario whose line is a window of its line (:meth:`~maglev.guideway.GuidewayLine.window`:
    some consecutive girders; everything else the scenario's)."""

    def __init__(self, sc, window):
        self._sc, self.line = sc, window

    def __getattr__(self, name):
        return getattr(self._sc, name)


def girder_windows(sc, t_end):
    """The intervals between the instants at which some magnet crosses a girder's end, and
    the girders some magnet is on in each: ``[(t0, t1, g0, k), ...]`` covering ``[0, t_end]``
    [s] (girders ``g0 .. g0 + k - 1``; ``k = 0``: no magnet on a girder)."""
    line, V = sc.line, sc.V
    G = line.n_girders
    ends = line.starts
    tc = ((ends[None, :] - sc.x_front0 - sc.offsets[:, None]) / V).ravel()
    tb = np.unique(np.concatenate([[0.0, t_end], tc[(tc > 0.0) & (tc < t_end)]]))
    tb = tb[np.concatenate([[True], np.diff(tb) > 1e-9])]
    tb[-1] = t_end
    out = []
    for t0, t1 in zip(tb[:-1], tb[1:]):
        x = sc.positions(0.5 * (t0 + t1))
        g, _, on = line.locate(x)
        g = g[on]
        if g.size:
            out.append((t0, t1, int(g.min()), int(g.max() - g.min()) + 1))
        else:
            out.append((t0, t1, 0, 0))
    return out


def free_vibration(q, qd, omega, zeta, dt):
    """Exact free vibration of the modes ``q'' + 2 zeta w q' + w^2 q = 0`` over ``dt`` [s].

    ``q``, ``qd`` (..., n) at time 0, ``omega`` (n,) or broadcast against ``q`` [rad/s],
    ``zeta`` < 1 (a number, or broadcast against ``q``), ``dt`` broadcast against ``q[..., 0]``:
    the state (q, q') at ``dt``."""
    sigma = -zeta * omega
    wd = omega * np.sqrt(1.0 - zeta * zeta)
    dt = np.asarray(dt, dtype=float)[..., None]
    e = np.exp(sigma * dt)
    c, s = np.cos(wd * dt), np.sin(wd * dt)
    q1 = e * (q * c + (qd - sigma * q) / wd * s)
    qd1 = e * (qd * c + (sigma * qd - omega ** 2 * q) / wd * s)
    return q1, qd1


def _concat_results(parts, midspan):
    """One :class:`RunResult` of consecutive pieces (their samples in order), with the
    midspans ``midspan`` (already filled, its first rows)."""
    kw = {}
    for name, v in parts[0].__dict__.items():
        if name == "midspan":
            kw[name] = midspan[:sum(len(p.time) for p in parts)]
        elif isinstance(v, np.ndarray):
            kw[name] = np.concatenate([getattr(p, name) for p in parts], axis=0)
        else:
            kw[name] = v
    return RunResult(**kw)


def _solve_windows(sysm, sc, t_out, t_end, h_max, progress=None):
    """:func:`_solve_pieces` window by window (:func:`girder_windows`): only the girders under
    the train are in the ODE; every other girder is in free vibration, advanced exactly
    (:func:`free_vibration`) from when the last magnet left it to when one arrives again and
    to every sample of its midspans. Girders of several types (a girder table) are held
    padded to the most modes and spans of any (the padding at rest). Returns (RunResult,
    failure or None, right-hand side evaluations, steps)."""
    line = sc.line
    G, n, ns = line.n_girders, line.n_modes, int(line.spans_of.max())
    T = len(line.types)
    # per type, padded: frequencies (padding 1 rad/s: its state stays zero), midspan shapes
    om_t = np.ones((T, n))
    Phm_t = np.zeros((T, ns, n))
    for t, (m, _) in enumerate(line.types):
        om_t[t, :m.n_modes] = m.omega
        Phm_t[t, :m.n_spans, :m.n_modes] = m.phi_dphi(m.midspan_positions())[0]
    omega = om_t[line.type_of]                                            # (G, n)
    zeta = np.array([z for _, z in line.types])[line.type_of][:, None]   # (G, 1)
    valid = np.arange(n)[None, :] < line.modes_of[:, None]                 # (G, n) modes
    span_valid = np.arange(ns)[None, :] < line.spans_of[:, None]           # (G, ns) spans
    so = line.span_offsets
    q = np.zeros((G, n))
    qd = np.zeros((G, n))
    t_free = np.zeros(G)                      # when each girder's (q, q') hold
    loaded = np.zeros(G, dtype=bool)          # has moved (the others are exactly at rest)
    systems = {}
    nz = sysm.n - sysm.sl_z.start             # vehicles, controllers, energies
    Zrest = np.zeros(nz)
    parts, failed, nfev, steps = [], None, 0, 0
    # the midspans of every girder at every sample: filled interval by interval (the one
    # array of the result that grows with the line: N samples x all the spans)
    mid_all = np.zeros((t_out.size, line.n_spans_total))
    row = 0
    windows = girder_windows(sc, t_end)
    for i, (t0, t1, g0, k) in enumerate(windows):
        last = i == len(windows) - 1
        key = tuple(line.type_of[g0:g0 + max(k, 1)].tolist())
        if key not in systems:
            win = line.window(g0, max(k, 1))
            wsc = _WindowScenario(sc, win)
            systems[key] = (ReferenceSystem(wsc, sysm.ctrl, "nonlinear" if sysm.nonlinear
                                            else "linear"), win, wsc, win.starts - win.starts[0])
        ws, win, wsc, rel = systems[key]
        win.starts = rel + line.starts[g0]        # the window's girders, where they are
        nk = max(k, 1)
        gw = np.arange(g0, g0 + nk)
        Y0 = np.zeros(ws.n)
        Y0[ws.sl_z.start:] = Zrest
        if k:
            back = gw[loaded[gw]]
            if back.size:                         # loaded before: advanced exactly to t0
                q[back], qd[back] = free_vibration(q[back], qd[back], omega[back], zeta[back],
                                                   t0 - t_free[back])
                t_free[back] = t0
            Y0[ws.sl_q] = q[gw][valid[gw]]
            Y0[ws.sl_qd] = qd[gw][valid[gw]]
        # (k = 0: the window's one girder has no magnet on it and stays at rest, unused)
        sel = (t_out >= t0 - 1e-12) & ((t_out <= t1 + 1e-12) if last else (t_out < t1 - 1e-12))
        t_arr, Y_arr, failed, n_rhs, done, Y1 = _solve_pieces(ws, wsc, t_out[sel], t1, h_max,
                                                               t_start=t0, Y0=Y0,
                                                               progress=progress)
        nfev += n_rhs
        steps += done
        part = ws.outputs(t_arr, Y_arr)
        mid = mid_all[row:row + t_arr.size]
        row += t_arr.size
        free = np.flatnonzero(loaded)
        if k:
            mid[:, so[g0]:so[g0 + k]] = part.midspan          # the window's spans, in order
            free = free[(free < g0) | (free >= g0 + k)]
        if free.size and t_arr.size:
            qs, _ = free_vibration(q[free][:, None], qd[free][:, None], omega[free][:, None],
                                   zeta[free][:, None],
                                   t_arr[None, :] - t_free[free][:, None])   # (f, N, n)
            mf = np.einsum("fkn,fsn->kfs", qs, Phm_t[line.type_of[free]])    # (N, f, ns)
            cols = so[free][:, None] + np.arange(ns)[None, :]
            ok = span_valid[free]
            mid[:, cols[ok]] = mf[:, ok]
        part.midspan = None
        parts.append(part)
        if failed is not None:
            break
        Zrest = Y1[ws.sl_z.start:]
        if k:
            qw = np.zeros((nk, n))
            qw[valid[gw]] = Y1[ws.sl_q]
            q[gw] = qw
            qw = np.zeros((nk, n))
            qw[valid[gw]] = Y1[ws.sl_qd]
            qd[gw] = qw
            t_free[gw] = t1
            loaded[gw] = True
    res = _concat_results(parts, mid_all)
    return res, failed, nfev, steps


def _locate_failure(sysm, t0, t1, Y0):
    """Where in [t0, t1] the gap margin crosses zero (RK45 with its event), as the error."""
    ev = lambda t, Y: sysm.gap_margin(t, Y)     # noqa: E731
    ev.terminal, ev.direction = True, -1
    sol = solve_ivp(sysm.rhs, (t0, t1), Y0, method="RK45", rtol=1e-8, atol=1e-11, events=ev)
    if sol.status == 1:
        return _gap_failure(sysm, sol.t_events[0][0], sol.y_events[0][0])
    return _gap_failure(sysm, t1, sol.y[:, -1])


def solve_reference(sc: Scenario, controller: LinearController | None = None, *,
                    rtol: float = 1e-8, atol: float = 1e-11, method: str = "pieces",
                    sample_step: float | None = None, t_end: float | None = None,
                    magnet: str | None = None, max_step: float | None = None,
                    progress=None) -> RunResult:
    """Integrate the coupled system of ``sc`` from static equilibrium to ``t_end``.

    Parameters
    ----------
    sc : Scenario
    controller : LinearController, optional
        Default: the scenario's law (:meth:`~maglev.scenario.Scenario.controller_law`): the LQG
        of its weights or the PID of its gains, designed for its car.
    rtol, atol : float
        Tolerances of an adaptive ``method`` (scipy's). The defaults put the integration error
        far below the co-simulation errors it is used to measure: the gap histories agree with
        DOP853 at rtol 1e-11 to about 1e-5 of their peak (1e-4 at rtol 1e-7).
    method : str
        ``"pieces"`` (default): the Dormand-Prince 5(4) Runge-Kutta at fixed steps of at
        most ``max_step``, on the pieces between the times where some magnet crosses a break
        of the roughness spline or of the mode shapes (a support among them), where the
        right-hand side is smooth; samples from its 4th-order dense output. A roughness
        without known breaks (not a spline profile) falls back to ``"RK45"``. Any other name
        is a scipy.integrate.solve_ivp method, adaptive with ``rtol``/``atol`` on the
        segments between support crossings; ``"RK45"`` at rtol 1e-8 is the former default
        and the check of ``"pieces"`` (docs/model.md, "Monolithic reference").
    sample_step : float, optional
        Output sample period [s]; default ``output.sample_step_s`` of the configuration.
        Samples are at ``k * sample_step`` (integer k).
    t_end : float, optional
        End time [s]; default the scenario's.
    magnet : str, optional
        "linear" or "nonlinear" (:meth:`ReferenceSystem.magnet_remainder`); default
        ``vehicle.magnet`` of the configuration.
    max_step : float, optional
        Largest step of ``"pieces"`` [s]; default ``1.5 / omega_max`` (omega_max the
        largest |eigenvalue| of the girders' modes and of the vehicle-controller block
        [rad/s]), at most 2 ms.
    progress : callable, optional
        Called with the simulated time reached [s] at every safe point, just before the
        interrupt check there (:mod:`maglev.interrupt`; ``"pieces"``: every 64 steps, about
        0.1 s; other methods: every segment between support crossings); every sample up to
        that time is kept if the run stops there. For a progress display, or for a test that
        raises a signal at a chosen simulated time (``tests/test_faults.py``).

    Returns
    -------
    RunResult
        With ``status == "failed"`` and the samples up to the failure if a gap closes (or
        opens beyond the nominal gap); the message names car, magnet, time and x. With
        ``status == "interrupted"`` and the samples reached before an interrupt
        (:mod:`maglev.interrupt`). ``info`` holds ``method``, ``nfev`` (right-hand side
        evaluations), ``steps`` (of a ``"pieces"`` method) and ``wall_time_s``.
    """
    wall0 = _time.perf_counter()
    sysm = ReferenceSystem(sc, controller, magnet)
    dt = sample_step or sc.config["output"]["sample_step_s"]
    t_end = sc.t_end if t_end is None else t_end
    n_samples = int(np.floor(t_end / dt + 1e-9)) + 1
    t_out = np.arange(n_samples) * dt
    info = {}
    if method == PIECES and _roughness_breaks(sc.roughness) is None:
        method = "RK45"           # a roughness of unknown breaks: the adaptive solver
    if method == PIECES:
        if max_step is None:
            w_max = max(float(np.max(sc.line.omega, initial=0.0)),
                        float(np.abs(np.linalg.eigvals(sysm.Azz)).max(initial=0.0)))
            max_step = min(MAX_STEP_S, STEP_OMEGA / w_max) if w_max > 0 else MAX_STEP_S
        if sc.line.rigid:
            t_arr, Y_arr, failed, nfev, steps, _ = _solve_pieces(sysm, sc, t_out, t_end,
                                                                 max_step, progress=progress)
            res = sysm.outputs(t_arr, Y_arr)
        else:
            res, failed, nfev, steps = _solve_windows(sysm, sc, t_out, t_end, max_step,
                                                      progress=progress)
        info = dict(nfev=nfev, steps=steps, method=f"monolithic {method} (Dormand-Prince 5, "
                    f"fixed steps <= {max_step:.3g} s)", max_step=max_step)
    else:
        t_arr, Y_arr, failed, nfev = _solve_adaptive(sysm, sc, t_out, t_end, method, rtol, atol,
                                                     progress)
        info = dict(nfev=nfev, method=f"monolithic {method}", rtol=rtol, atol=atol)
        res = sysm.outputs(t_arr, Y_arr)
    res.info.update(info, wall_time_s=_time.perf_counter() - wall0, t_end=t_end,
                    spans_of=sc.line.spans_of.tolist())
    if isinstance(failed, Interrupted):
        res.status = "interrupted"
        res.message = f"{failed} at t = {res.time[-1] if res.time.size else 0.0:.6g} s"
    elif failed is not None:
        res.status, res.message = "failed", str(failed)
        res.info["error"] = failed
    return res


def _solve_adaptive(sysm, sc, t_out, t_end, method, rtol, atol, progress=None):
    """scipy's solve_ivp on the segments between support crossings (the former default)."""
    breaks = np.concatenate([[0.0], sc.crossing_times(), [t_end]])
    breaks = np.unique(breaks[(breaks >= 0) & (breaks <= t_end)])
    Y = np.zeros(sysm.n)
    ts, Ys = [], []
    def event(t, Y):
        return sysm.gap_margin(t, Y)
    event.terminal = True
    event.direction = -1
    failed = None
    nfev = 0
    for t0, t1 in zip(breaks[:-1], breaks[1:]):
        last = t1 >= t_end
        sel = t_out[(t_out >= t0) & ((t_out <= t1 + 1e-12) if last else (t_out < t1))]
        # the segment end is always evaluated: it is the next segment's initial state
        t_eval = np.append(sel, t1) if (sel.size == 0 or sel[-1] < t1) else sel
        try:
            if progress is not None:
                progress(float(t0))
            interrupt.check()           # a safe point: the segments before stay
            sol = solve_ivp(sysm.rhs, (t0, t1), Y, method=method, rtol=rtol, atol=atol,
                            t_eval=t_eval, events=event)
        except Interrupted as e:
            failed = e
            break
        nfev += sol.nfev
        is_sample = np.isin(sol.t, sel)
        ts.append(sol.t[is_sample])
        Ys.append(sol.y[:, is_sample])
        if sol.status == 1:
            failed = _gap_failure(sysm, sol.t_events[0][0], sol.y_events[0][0])
            break
        if sol.status < 0:
            failed = SimulationError(f"reference integration failed at t = {sol.t[-1]:.4f} s: {sol.message}")
            break
        Y = sol.y[:, -1]
    t_arr = np.concatenate(ts) if ts else np.zeros(0)
    Y_arr = np.hstack(Ys) if Ys else np.zeros((sysm.n, 0))
    return t_arr, Y_arr, failed, nfev


def _gap_failure(sysm, te, Ye) -> SimulationError:
    q, qd, X, _ = sysm.unpack(Ye)
    x, _, r, _ = sysm.surface(te, q, qd)
    dz = X[2:5].T.ravel() - r
    m = int(np.argmax(np.abs(dz)))
    car, mag = divmod(m, 3)
    return gap_error(mag + 1, te, x[m], dz[m], car=car + 1)
