from __future__ import annotations

import numpy as np

from ..errors import check_choice, check_range, gap_error
from ..vehicle import CarModel
from .base import Component
from .discretisation import hold_matrices
from .ports import (BASELINE_CAR, BASELINE_OP, MAGNET_MODELS, X_START_DEFAULT, V_DEFAULT,
                    car_params, car_ports, input_port, numbered, output_port, param_port)


class VehicleComponent(Component):
    """One car: cabin heave and pitch, three bogies, three magnets (:class:`~maglev.vehicle.CarModel`).

    Inputs (``INPUTS``): ``surface_j`` r_j [m] and ``surface_rate_j`` r_j' [m/s] under magnet j
    (girder deflection plus roughness, positive downward), ``voltage_j`` [V] absolute coil
    voltage and ``voltage_rate_j`` [V/s] its slope (default 0), ``surface_accel_j`` [m/s^2] and
    ``surface_jerk_j`` [m/s^3] the surface's second and third derivatives (default 0). Over a
    step ``r(tau) = r + r' tau + r'' tau^2 / 2 + r''' tau^3 / 6`` (so ``r'`` is the surface
    rate in the current equation) and ``v(tau) = v + v' tau``, from where and when they were
    set until set again (the outputs after a step are at the end of these polynomials);
    ``dv = v - R i_0``.

    Outputs (``OUTPUTS``): absolute ``airgap_j = z_0 + z_bj - r_j``, ``airgap_rate_j``,
    ``current_j = i_0 + di_j``, total magnet force ``force_j = F0_j + dF_j`` on the guideway
    (downward), its rate ``force_rate_j = dF_j'`` (exact, with the current inputs),
    ``position_j = x_c(t) + a_j`` (``x_c(t) = initial_position + V t``), ``heave`` z_c,
    ``pitch`` theta_c (nose-up), ``heave_accel`` z_c'', ``pitch_accel`` theta_c'' and
    ``bogie_j`` z_bj.

    State (starts at zero, static equilibrium): the 10 mechanical deviations of
    :mod:`maglev.vehicle` and, for each magnet, instead of the current the flux deviation::

        phi_j = di_j - (i_0 / z_0) dz_j,     dF_j = k_i phi_j  (k_i i_0 / z_0 = k_z)
        L_0 phi_j' = dv_j - R di_j,          di_j = phi_j + (i_0 / z_0)(z_bj - r_j)

    (the current equation of :mod:`maglev.vehicle` rewritten: the same model). The flux, and so
    the force, is what stays continuous when the master sets a surface that differs from the
    end of the previous step's straight line; the current and the gap follow the new surface at
    once, as in a real magnet. The surface rate then enters only as the slope of r, so that even
    a master that extrapolates with the instantaneous rates couples to second order. Direct
    feedthrough: airgap and current from the surface, airgap_rate from the surface rate,
    force_rate from the voltage and the surface; the force depends on the state only.

    Nonlinear magnet (``magnet = "nonlinear"``): force mu0 N^2 A i^2 / (4 z^2) and inductance
    L(z) = mu0 N^2 A / (2 z) at gap z = z_0 + dz_j, from the same operating point. The same
    state is then the exact flux, L(z) i = L_0 (i_0 + phi_j), so that::

        F_j = F0_j (1 + phi_j / i_0)^2 = F0_j + k_i phi_j + F0_j phi_j^2 / i_0^2
        di_j = phi_j + (i_0 / z_0) dz_j + phi_j dz_j / z_0,     L_0 phi_j' = dv_j - R di_j

    (no singularity at z = 0: the force depends on the flux only), the linear model plus the
    remainder ``E n``, n = [phi_j dz_j / z_0, phi_j^2]. A step is the linear magnet's exact
    step plus the remainder integrated through the same matrix exponentials as the quadratic
    through its values at tau = 0, h/2, h (those from the corrected states, three fixed-point
    passes): fourth order in h, 1.3e-7 of the gap swing at 6 ms (``tests/test_magnet.py``).

    After every step the gap is checked at the step end: ``z_0 + dz_j <= 0`` sets
    ``status = "gap_closed"`` and a message naming the magnet, the time and x (the model is
    linear and keeps going; the master decides).
    """

    MODEL_NAME = "MaglevVehicle"
    PARAMETERS = tuple(car_ports() + [
        param_port("speed", "Real", "m/s", V_DEFAULT, "Train speed V (constant)", tunable=True),
        param_port("initial_position", "Real", "m", X_START_DEFAULT - BASELINE_CAR.a[0],
             "Track position x_c of the car centre at t = 0 (the default puts the front magnet "
             "of the baseline run's first car at the lead-in start)"),
        param_port("magnet", "String", "", "linear",
             "Magnet model: 'linear' (linearised at the static-load operating point, exact "
             "discretisation) or 'nonlinear' (force mu0 N^2 A i^2 / (4 z^2), inductance "
             "mu0 N^2 A / (2 z), from the same operating point)"),
    ])
    INPUTS = tuple(
        [input_port(n, "m", 0.0, f"Guideway surface under magnet {j} (girder deflection + roughness), "
                           f"positive downward") for j, n in enumerate(numbered("surface_{j}"), 1)]
        + [input_port(n, "m/s", 0.0, f"Rate of surface_{j}, used as its slope over the step")
           for j, n in enumerate(numbered("surface_rate_{j}"), 1)]
        + [input_port(n, "V", float(BASELINE_OP.v0[j - 1]),
                f"Absolute coil voltage of magnet {j} (start: R i_0 of the normal-load car)")
           for j, n in enumerate(numbered("voltage_{j}"), 1)]
        + [input_port(n, "V/s", 0.0, f"Slope of voltage_{j} over the step (optional)")
           for j, n in enumerate(numbered("voltage_rate_{j}"), 1)]
        + [input_port(n, "m/s2", 0.0, f"Second derivative of surface_{j} (optional)")
           for j, n in enumerate(numbered("surface_accel_{j}"), 1)]
        + [input_port(n, "m/s3", 0.0, f"Third derivative of surface_{j} (optional)")
           for j, n in enumerate(numbered("surface_jerk_{j}"), 1)])
    OUTPUTS = tuple(
        [output_port(n, "m", f"Air gap of magnet {j}, absolute (z_0 at equilibrium)")
         for j, n in enumerate(numbered("airgap_{j}"), 1)]
        + [output_port(n, "m/s", f"Rate of airgap_{j}") for j, n in enumerate(numbered("airgap_rate_{j}"), 1)]
        + [output_port(n, "A", f"Coil current of magnet {j}, absolute (i_0 + di)")
           for j, n in enumerate(numbered("current_{j}"), 1)]
        + [output_port(n, "N", f"Total force of magnet {j} on the guideway (F0 + dF), downward")
           for j, n in enumerate(numbered("force_{j}"), 1)]
        + [output_port(n, "N/s", f"Rate of force_{j} (exact, from the state derivative)")
           for j, n in enumerate(numbered("force_rate_{j}"), 1)]
        + [output_port(n, "m", f"Track position x_j of magnet {j} (front bogie is 1)")
           for j, n in enumerate(numbered("position_{j}"), 1)]
        + [output_port("heave", "m", "Cabin heave z_c from equilibrium, positive downward"),
           output_port("pitch", "rad", "Cabin pitch theta_c, positive nose-up"),
           output_port("heave_accel", "m/s2", "Cabin heave acceleration z_c''"),
           output_port("pitch_accel", "rad/s2", "Cabin pitch acceleration theta_c''")]
        + [output_port(n, "m", f"Bogie {j} displacement z_b{j} from equilibrium, positive downward")
           for j, n in enumerate(numbered("bogie_{j}"), 1)])
    TUNABLE = ("speed",)
    DERIVATIVES = (tuple((f"surface_{j}", f"surface_rate_{j}", f"surface_accel_{j}",
                          f"surface_jerk_{j}") for j in (1, 2, 3))
                   + tuple((f"voltage_{j}", f"voltage_rate_{j}") for j in (1, 2, 3)))
    #: direct feedthrough: output -> the inputs it depends on without delay
    FEEDTHROUGH = {
        **{f"airgap_{j}": (f"surface_{j}",) for j in range(1, 4)},
        **{f"airgap_rate_{j}": (f"surface_rate_{j}",) for j in range(1, 4)},
        **{f"current_{j}": (f"surface_{j}",) for j in range(1, 4)},
        **{f"force_rate_{j}": (f"surface_{j}", f"voltage_{j}") for j in range(1, 4)},
    }

    def _setup(self):
        p = self.params
        self.car = car = CarModel.of(car_params(p))
        self.op = op = car.op
        self.v0 = op.v0.copy()
        self.V = check_range(f"{self.MODEL_NAME}.speed", p["speed"], 0.0, 500.0 / 3.6, unit="m/s")
        self.a = np.asarray(car.params.a)
        # z = [xf (13), r, r', dv, v', r'', r'''] that the step and output matrices act on,
        # with xf = [z_c, theta_c, z_b (3), their rates (5), phi (3)] a view of it
        self._zu = np.zeros(31)
        self._zin = self._zu[13:]
        self._uoff = np.concatenate([np.zeros(6), self.v0, np.zeros(9)])
        # position x_c(t) = x_ref + V (t - t_ref); (x_ref, t_ref) move when V is tuned
        self.x_ref = check_range(f"{self.MODEL_NAME}.initial_position", p["initial_position"],
                                 unit="m")
        self.t_ref = 0.0
        # physical state x = P xf - Eg r (di = phi + g (z_b - r)); xf' without r'
        g = np.diag(op.i0 / op.z0)
        Eg = np.zeros((13, 3))
        Eg[10:13] = g
        P = np.eye(13)
        P[10:13, 2:5] = g
        Pi = np.eye(13)
        Pi[10:13, 2:5] = -g
        A = car.A
        self._Af = Pi @ A @ P
        self._Bf = np.hstack([Pi @ car.Bv, Pi @ (car.Br - A @ Eg)])      # inputs [dv, r]
        # z = [xf (13), r (3), r' (3), dv (3), v' (3), r'' (3), r''' (3)]; Tx z = physical x
        nz = 31
        S = np.eye(nz)
        Tx = np.hstack([P, -Eg, np.zeros((13, 15))])
        self._D = A @ Tx + np.hstack([np.zeros((13, 13)), car.Br, car.Brd, car.Bv,
                                      np.zeros((13, 9))])               # x' = D z
        zb, zbd, phi = S[2:5], S[7:10], S[10:13]
        r, rd, dv = S[13:16], S[16:19], S[19:22]
        ki = np.diag(op.k_i)
        di = phi + g @ (zb - r)
        rows = [zb - r, zbd - rd, di, ki @ phi, ki @ (dv - op.R * di) / op.L0,
                np.zeros((3, nz)), S[0:1], S[1:2], self._D[5:7], zb]
        self._C = np.vstack(rows)
        self._c0 = np.concatenate([np.full(3, op.z0), np.zeros(3), op.i0, op.F0, np.zeros(3),
                                   self.a, np.zeros(7)])
        self._pos = slice(15, 18)
        self._P, self._Pi, self._Eg = P, Pi, Eg
        self.nonlinear = check_choice(f"{self.MODEL_NAME}.magnet", p["magnet"],
                                      MAGNET_MODELS) == "nonlinear"
        # the nonlinear magnet's remainder enters xf' as E n, n = [phi dz / z0, phi^2] (6):
        # in L0 phi' = dv - R di (di = phi + g dz + phi dz / z0) and in m_b z_b'' = f - dF
        # (dF = k_i phi + F0 phi^2 / i0^2); see the class docstring
        E = np.zeros((13, 6))
        E[10:13, 0:3] = -op.R / op.L0 * np.eye(3)
        E[7:10, 3:6] = np.diag(-op.F0 / (car.params.m_b * op.i0 ** 2))
        self._E_nl = E           # (not _E: the base class keeps its Taylor matrix there)
        self._F0_i02 = op.F0 / op.i0 ** 2

    def _make_step(self, h):
        # the fused step: the rows of _step_rows, then every output at the step end (one
        # product gives the new state, the gap check and the outputs)
        rows = self._step_rows(h)
        # z at the step end: the state of the step rows, the inputs at their polynomials' end
        # values (the base class's input model): W maps z to those inputs
        I3 = np.eye(3)
        W = np.zeros((18, 31))
        W[:, 13:31] = np.eye(18)
        W[0:3, 16:19], W[0:3, 25:28], W[0:3, 28:31] = h * I3, h * h / 2 * I3, h ** 3 / 6 * I3
        W[3:6, 25:28], W[3:6, 28:31] = h * I3, h * h / 2 * I3
        W[6:9, 22:25] = h * I3
        W[12:15, 28:31] = h * I3
        return np.vstack([rows, self._C @ np.vstack([rows[:13], W])])

    def _step_rows(self, h):
        # inputs over the step: dv(tau) = dv + v' tau, r(tau) = r + r' tau + r'' tau^2 / 2
        # + r''' tau^3 / 6; rows: xf(h) = M z, then the gap fluctuation at the step end,
        # z_b(h) - r(h)
        Ad, G = hold_matrices(self._Af, self._Bf, h, 3)
        r, v = slice(3, 6), slice(0, 3)
        M = np.hstack([Ad, G[0][:, r], G[1][:, r], G[0][:, v], G[1][:, v], G[2][:, r],
                       G[3][:, r]])
        S = np.zeros((3, 31))
        I3 = np.eye(3)
        S[:, 13:16], S[:, 16:19] = -I3, -h * I3
        S[:, 25:28], S[:, 28:31] = -h * h / 2 * I3, -h ** 3 / 6 * I3
        return np.vstack([M, M[2:5] + S])

    @property
    def xf(self) -> np.ndarray:
        """The state vector (a view; see the class docstring)."""
        return self._zu[:13]

    @xf.setter
    def xf(self, value):
        self._zu[:13] = value

    def _z(self):
        # filled in place (the hot path); dv by subtraction, so that v = R i0 gives exactly 0
        # (one subtraction of all inputs: the offset is R i0 at the voltages, 0 elsewhere, and
        # u - 0.0 is u to the bit)
        np.subtract(self.u, self._uoff, out=self._zin)
        return self._zu

    @property
    def x(self) -> np.ndarray:
        """Physical state of :mod:`maglev.vehicle` (13,), currents with the current surface input."""
        x = self._P @ self.xf - self._Eg @ self.u[0:3]
        if self.nonlinear:
            x[10:13] += self.xf[10:13] * (x[2:5] - self.u[0:3]) / self.op.z0
        return x

    def set_physical_state(self, x) -> None:
        """Set the state from the physical state of :mod:`maglev.vehicle` (with the current inputs)."""
        x = np.asarray(x, dtype=float)
        xf = self._Pi @ (x + self._Eg @ self.u[0:3])
        if self.nonlinear:
            xf[10:13] /= 1.0 + (x[2:5] - self.u[0:3]) / self.op.z0
        self.xf = xf
        self._out = None

    def _make_step_nonlinear(self, h):
        # the linear step to h and to h / 2 (rows of _step_rows) and the weights of the
        # remainder n(s) = n0 + n1 s + n2 s^2 / 2 over the step, int e^{A (t - s)} E s^j / j! ds
        half = self._step_rows(0.5 * h)[:13]
        full = self._step_rows(h)[:13]
        _, Gh = hold_matrices(self._Af, self._E_nl, 0.5 * h, 2)
        _, Gf = hold_matrices(self._Af, self._E_nl, h, 2)
        return full, half, np.hstack(Gf), np.hstack(Gh)

    def _remainder(self, xf, r):
        """n = [phi dz / z0, phi^2] of the nonlinear magnet at state ``xf`` and surface ``r``."""
        phi = xf[10:13]
        return np.concatenate([phi * (xf[2:5] - r) / self.op.z0, phi * phi])

    def _advance_nonlinear(self, t, h):
        # exponential integrator: the linear part exactly (as the linear magnet), the
        # remainder n (quadratic in the deviations) as the quadratic through its values at
        # tau = 0, h/2, h, those at h/2 and h from the corrected states (fixed point, 3 passes)
        full, half, Gf, Gh = self._cache.get_or_make(h, self._make_step_nonlinear)
        z = self._z()
        r0, r1, r2, r3 = z[13:16], z[16:19], z[25:28], z[28:31]

        def surf(s):
            return r0 + s * (r1 + s * (r2 / 2.0 + s * r3 / 6.0))
        rh, rf = surf(0.5 * h), surf(h)
        xh_lin, xf_lin = half @ z, full @ z
        n0 = self._remainder(z[:13], r0)
        xh, xe = xh_lin, xf_lin
        for _ in range(3):
            nh, nf = self._remainder(xh, rh), self._remainder(xe, rf)
            c = np.concatenate([n0, (4.0 * nh - 3.0 * n0 - nf) / h,
                                4.0 * (n0 - 2.0 * nh + nf) / (h * h)])
            xh, xe = xh_lin + Gh @ c, xf_lin + Gf @ c
        return xe, xe[2:5] - rf

    def _advance(self, t, h):
        out = None
        if self.nonlinear:
            self.xf, dz = self._advance_nonlinear(t, h)
            dz = dz.tolist()
        else:
            # the fused step: the new state, the gap check's rows and the outputs at the
            # step end in one product
            res = self._cache.get_or_make(h, self._make_step) @ self._z()
            self._zu[:13] = res[:13]
            dz = res[13:16].tolist()
            out = res[16:]
            out += self._c0
            out[self._pos] += self._xc(t + h)
        if self.status == "ok":
            if min(dz) <= -self.op.z0:
                j = dz.index(min(dz))
                te = t + h
                self.status = "gap_closed"
                self.message = str(gap_error(j + 1, te, self._xc(te) + self.a[j], dz[j]))
        return out

    def _xc(self, t):
        return self.x_ref + self.V * (t - self.t_ref)

    def _outputs(self):
        z = self._z()
        out = self._C @ z + self._c0
        out[self._pos] += self._xc(self.t)
        if self.nonlinear:
            op, phi = self.op, z[10:13]
            dz = z[2:5] - z[13:16]
            out[6:9] += phi * dz / op.z0                       # di = phi + g dz + phi dz / z0
            out[9:12] += self._F0_i02 * phi * phi              # dF = k_i phi + F0 phi^2 / i0^2
            di = out[6:9] - op.i0
            out[12:15] = (op.k_i + 2.0 * self._F0_i02 * phi) * (z[19:22] - op.R * di) / op.L0
        return out

    def derivative(self) -> np.ndarray:
        """State derivative x' (13,) with the current inputs (the physical state of
        :mod:`maglev.vehicle`; with the nonlinear magnet its di_j' and z_bj'')."""
        z = self._z()
        xd = self._D @ z
        if self.nonlinear:
            op, phi = self.op, z[10:13]
            dz, dzd = z[2:5] - z[13:16], z[7:10] - z[16:19]
            xd[7:10] -= self._F0_i02 * phi * phi / self.car.params.m_b
            di = phi + (op.i0 / op.z0) * dz + phi * dz / op.z0
            phid = (z[19:22] - op.R * di) / op.L0
            xd[10:13] = phid * (1.0 + dz / op.z0) + (op.i0 + phi) * dzd / op.z0
        return xd

    def _tune(self, name, value):
        V = check_range(f"{self.MODEL_NAME}.speed", value, 0.0, 500.0 / 3.6, unit="m/s")
        self.x_ref, self.t_ref, self.V = self._xc(self.t), self.t, V

    def _state(self):
        return {"xf": self.xf.copy(), "V": self.V, "x_ref": self.x_ref, "t_ref": self.t_ref}

    def _restore(self, s):
        self._zu[:13] = s["xf"]
        self.V, self.x_ref, self.t_ref = s["V"], s["x_ref"], s["t_ref"]
