"""Monolithic reference: the whole train-controller-guideway system as one ODE.

All cars, their controllers and all girders are integrated together with scipy's solve_ivp
(RK45) at tight tolerance. The coupling is written here directly (surface under each magnet, magnet
forces on the girders), independently of how the FMUs exchange signals, so that the
co-simulation can be verified against it. The state is::

    Y = [q, q', X (13 per car), Xc (controller states per car), E_C, E_M, E_D (per car)]

Integration is split at every time a magnet crosses a support, where the surface slope (and
so r_j') jumps, so that the integrator never steps across a discontinuity.

With ``vehicle.magnet = "nonlinear"`` the magnets' force and current equations are the exact
ones (:meth:`ReferenceSystem.magnet_remainder`, in the physical current and gap; the vehicle
FMU integrates the same equations in the flux), added to the linear block.
"""

from __future__ import annotations

import time as _time

import numpy as np
from scipy.integrate import solve_ivp

from . import interrupt
from .controller import LinearController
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
        nx = 13 * nc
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
                         gap=gap.T, gap_rate=gapd.T, current=Xs[:, 10:13, :].reshape(nm, N).T,
                         voltage=U.T, force=F.T, midspan=np.atleast_2d(mid).T if mid.ndim == 1 else mid.T,
                         energy=energy, info={"spans_per_girder": sc.girder.n_spans})


def solve_reference(sc: Scenario, controller: LinearController | None = None, *,
                    rtol: float = 1e-8, atol: float = 1e-11, method: str = "RK45", sample_step: float | None = None,
                    t_end: float | None = None, magnet: str | None = None) -> RunResult:
    """Integrate the coupled system of ``sc`` from static equilibrium to ``t_end``.

    Parameters
    ----------
    sc : Scenario
    controller : LinearController, optional
        Default: the scenario's law (:meth:`~maglev.scenario.Scenario.controller_law`): the LQG
        of its weights or the PID of its gains, designed for its car.
    rtol, atol : float
        Tolerances. The defaults put the integration error far below the co-simulation
        errors it is used to measure: the gap histories agree with DOP853 at rtol 1e-11 to
        about 1e-5 of their peak (1e-4 at rtol 1e-7).
    method : str
        scipy.integrate.solve_ivp method. RK45 is the default: the roughness spline is C2, so
        the forcing has limited smoothness and DOP853's higher order buys nothing but rejected
        steps.
    sample_step : float, optional
        Output sample period [s]; default ``output.sample_step_s`` of the configuration.
        Samples are at ``k * sample_step`` (integer k).
    t_end : float, optional
        End time [s]; default the scenario's.
    magnet : str, optional
        "linear" or "nonlinear" (:meth:`ReferenceSystem.magnet_remainder`); default
        ``vehicle.magnet`` of the configuration.

    Returns
    -------
    RunResult
        With ``status == "failed"`` and the samples up to the failure if a gap closes (or
        opens beyond the nominal gap); the message names car, magnet, time and x. With
        ``status == "interrupted"`` and the samples of the segments completed before an
        interrupt (:mod:`maglev.interrupt`).
    """
    wall0 = _time.perf_counter()
    sysm = ReferenceSystem(sc, controller, magnet)
    dt = sample_step or sc.config["output"]["sample_step_s"]
    t_end = sc.t_end if t_end is None else t_end
    n_samples = int(np.floor(t_end / dt + 1e-9)) + 1
    t_out = np.arange(n_samples) * dt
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
    res = sysm.outputs(t_arr, Y_arr)
    res.info.update(nfev=nfev, method=f"monolithic {method}", rtol=rtol, atol=atol,
                    wall_time_s=_time.perf_counter() - wall0, t_end=t_end)
    if isinstance(failed, Interrupted):
        res.status = "interrupted"
        res.message = f"{failed} at t = {res.time[-1] if res.time.size else 0.0:.6g} s"
    elif failed is not None:
        res.status, res.message = "failed", str(failed)
        res.info["error"] = failed
    return res


def _gap_failure(sysm, te, Ye) -> SimulationError:
    q, qd, X, _ = sysm.unpack(Ye)
    x, _, r, _ = sysm.surface(te, q, qd)
    dz = X[2:5].T.ravel() - r
    m = int(np.argmax(np.abs(dz)))
    car, mag = divmod(m, 3)
    return gap_error(mag + 1, te, x[m], dz[m], car=car + 1)
