from __future__ import annotations

import numpy as np

from ..control.lqg import LQGWeights, design_lqg
from ..errors import check_choice, check_range
from ..parameters import OperatingPoint
from ..control.pid import GAIN_NAMES, PIDGains, pid_law
from .base import Component
from .discretisation import foh_matrices
from .ports import (BASELINE_CAR, BASELINE_OP, car_params, car_ports, input_port, numbered,
                    output_port, param_port)


class _LinearController(Component):
    """What the LQG and the PID components share: a linear law stepped exactly.

    A subclass's ``_design`` sets the output map ``_C``, ``_c0``, the state ``xi`` (the first
    ``_n`` entries of ``z``) and its ``_step_rows(h)`` gives ``xi(h) = M z``; ``_z`` gathers
    ``z = [xi, dz, dz', further held inputs]``. A step is one product with ``[M; C Z]``,
    ``Z`` the map from z to z at the step end (the state by M, the inputs at their Taylor
    polynomials' end values, the base class's input model), cached per step size: the new
    state and the outputs at the step end at once. Changing a tunable parameter re-designs
    the law and keeps the state (a failed re-design restores the old parameters), and the
    tuned values travel with the FMU state.
    """

    def _make_step(self, h):
        M = self._step_rows(h)
        n, m = M.shape
        W = np.zeros((m - n, m))            # the inputs at the step end: dz + h dz', the rest
        W[:, n:] = np.eye(m - n)
        W[0:3, n + 3:n + 6] = h * np.eye(3)
        return np.vstack([M, self._C @ np.vstack([M, W])])

    def _advance(self, t, h):
        res = self._cache.get_or_make(h, self._make_step) @ self._z()
        n = self._n
        self._zu[:n] = res[:n]
        out = res[n:]
        out += self._c0
        return out

    def _outputs(self):
        return self._C @ self._z() + self._c0

    def _tune(self, name, value):
        old = dict(self.params)
        self.params[name] = value
        try:
            self._design()
        except Exception:
            self.params = old
            self._design()
            raise

    def _state(self):
        return {"xi": self._zu[:self._n].copy(), "tuned": self._tuned()}

    def _tuned(self) -> tuple:
        # the tunable values as one tuple, built again only after a change (_design: a state
        # is saved at every step of a controlled run)
        t = self._tuned_values
        if t is None:
            t = self._tuned_values = tuple(self.params[k] for k in self.TUNABLE)
        return t

    def _restore(self, s):
        tuned = s["tuned"]
        if isinstance(tuned, dict):                 # (a state of an earlier version)
            tuned = tuple(tuned[k] for k in self.TUNABLE)
        if tuned != self._tuned():
            self.params.update(zip(self.TUNABLE, tuned))
            self._design()
        self._zu[:self._n] = s["xi"]


class ControllerComponent(_LinearController):
    """The LQG levitation controller of one car (paper section 3.1, docs/model.md §6).

    Designed at construction with :func:`~maglev.control.lqg.design_lqg` for the car of its own
    parameters (the same names as the vehicle's, so it is designed for the same operating
    point) and the weights of ``preset``/``softness``/``gap_ref``/``accel_ref``.

    Inputs per the controller contract (``docs/fmus.md §8``): ``airgap_j`` [m],
    ``airgap_rate_j`` [m/s], ``current_j`` [A] (declared, unused by the LQG). Over a step the gap
    is taken as ``airgap + airgap_rate tau`` (from where and when it was set, until set again)
    and the rate held. Observer::

        x_hat' = (A - B G - L C) x_hat + L y,   y = [dz_1, dz_1', dz_2, dz_2', dz_3, dz_3']

    with ``dz_j = airgap_j - z_0``. Outputs: ``voltage_j = R i_0 + u_j``, ``u = -G x_hat``, and
    ``voltage_rate_j = -G x_hat'`` (exact, with the current inputs). At the nominal point (gap
    z_0, no motion) the state stays zero and the output is R i_0.

    State: ``xi = x_hat - L_r dz`` (``L_r`` the columns of L on the gap rates), which obeys
    ``xi' = Ac xi + (Ac L_r + L_z) dz`` (the same observer, the rate measurement integrated
    once). It stays continuous when the master sets a gap that differs from the end of the
    previous step's straight line: x_hat then moves with the measured gap at once, as the
    observer's response to that gap change (whose rate is an impulse) is. So the held rate never
    enters the integration, which keeps an extrapolating master second order. Direct
    feedthrough: ``voltage_j`` from every airgap, ``voltage_rate_j`` from every airgap and
    airgap rate.

    ``preset``, ``softness``, ``gap_ref`` and ``accel_ref`` are tunable: changing one re-designs
    the gains and keeps x_hat.
    """

    MODEL_NAME = "MaglevLQGController"
    PARAMETERS = tuple(car_ports() + [
        param_port("preset", "String", "", "paper",
             "LQG tuning preset: 'paper' (soft loop, section 8 of the paper) or 'robust'",
             tunable=True),
        param_port("softness", "Real", "", -1.0,
             "Tuning between robust (0) and the softest (1; paper: 0.6), log-linear; "
             "-1 = the preset's", tunable=True),
        param_port("gap_ref", "Real", "m", LQGWeights().gap_ref,
             "LQR weight: gap fluctuation that costs as much as voltage_ref", tunable=True),
        param_port("accel_ref", "Real", "m/s2", LQGWeights().accel_ref,
             "LQR weight: cabin heave acceleration of the same cost", tunable=True),
    ])
    INPUTS = tuple(
        [input_port(n, "m", BASELINE_CAR.z0, f"Air gap of magnet {j} (z_0 at nominal)")
         for j, n in enumerate(numbered("airgap_{j}"), 1)]
        + [input_port(n, "m/s", 0.0, f"Time derivative of airgap_{j}")
           for j, n in enumerate(numbered("airgap_rate_{j}"), 1)]
        + [input_port(n, "A", float(BASELINE_OP.i0[j - 1]),
                f"Coil current of magnet {j} (not used by the LQG)")
           for j, n in enumerate(numbered("current_{j}"), 1)])
    OUTPUTS = tuple(
        [output_port(n, "V", f"Coil voltage commanded to magnet {j} (R i_0 at nominal)")
         for j, n in enumerate(numbered("voltage_{j}"), 1)]
        + [output_port(n, "V/s", f"Rate of voltage_{j} (exact, from the observer derivative)")
           for j, n in enumerate(numbered("voltage_rate_{j}"), 1)])
    TUNABLE = ("preset", "softness", "gap_ref", "accel_ref")
    DERIVATIVES = tuple((f"airgap_{j}", f"airgap_rate_{j}") for j in (1, 2, 3))
    FEEDTHROUGH = {**{f"voltage_{j}": tuple(numbered("airgap_{j}")) for j in range(1, 4)},
                   **{f"voltage_rate_{j}": tuple(numbered("airgap_{j}") + numbered("airgap_rate_{j}"))
                      for j in range(1, 4)}}

    def _setup(self):
        self.car_params = car_params(self.params)
        self.xi = None
        self._design()

    def weights(self) -> LQGWeights:
        p = self.params
        check_choice(f"{self.MODEL_NAME}.preset", p["preset"], ("paper", "robust"))
        s = check_range(f"{self.MODEL_NAME}.softness", p["softness"], -1.0, 1.0)
        kw = dict(gap_ref=p["gap_ref"], accel_ref=p["accel_ref"])
        return LQGWeights.preset(p["preset"], **kw) if s < 0 else LQGWeights.from_softness(s, **kw)

    def _design(self):
        self._tuned_values = None
        xh = None if self.xi is None else self.xh          # kept through a re-design
        self.lqg = lqg = design_lqg(self.car_params, self.weights())
        self.op = op = lqg.plant.op
        self.z0 = op.z0
        self.v0 = op.v0.copy()
        Ac, L, G = lqg.Ac, lqg.L, lqg.G
        n = Ac.shape[0]
        Lz, Lr = L[:, 0::2], L[:, 1::2]                    # y = [dz1, dz1', dz2, ...]
        self._Lr = Lr
        self._Bxi = Ac @ Lr + Lz                           # xi' = Ac xi + Bxi dz
        # z = [xi (n), dz (3), dz' (3)]; x_hat = xi + Lr dz; x_hat' = Ac xi + Bxi dz + Lr dz'
        Xh = np.hstack([np.eye(n), Lr, np.zeros((n, 3))])
        Xhd = np.hstack([Ac, self._Bxi, Lr])
        self._C = np.vstack([-G @ Xh, -G @ Xhd])
        self._c0 = np.concatenate([self.v0, np.zeros(3)])
        self._Xh = Xh
        self._cache.clear()
        if getattr(self, "_zu", None) is None or self._zu.size != n + 6:
            # z = [xi (n), dz, dz'] that the step and output matrices act on (xi a view)
            self._zu, self._n = np.zeros(n + 6), n
        self._zin = self._zu[n:]
        self._uoff = np.concatenate([np.full(3, self.z0), np.zeros(3)])
        self.xi = np.zeros(n) if xh is None else xh - Lr @ (self.u[0:3] - self.z0)

    @property
    def xi(self):
        """Observer state xi = x_hat - L_r dz (a view; see the class docstring)."""
        zu = getattr(self, "_zu", None)
        return None if zu is None else zu[:self._n]

    @xi.setter
    def xi(self, value):
        if value is not None:
            self._zu[:self._n] = value

    @property
    def xh(self) -> np.ndarray:
        """Observer state x_hat (with the current gap inputs)."""
        return self._Xh @ self._z()

    def set_observer_state(self, xh) -> None:
        """Set x_hat (with the current gap inputs)."""
        self.xi = np.asarray(xh, dtype=float) - self._Lr @ (self.u[0:3] - self.z0)
        self._out = None

    def _step_rows(self, h):
        # dz(tau) = dz + dz' tau: xi+ = Ad xi + G0 dz + G1 dz'
        Ad, G0, G1 = foh_matrices(self.lqg.Ac, self._Bxi, h)
        return np.hstack([Ad, G0, G1])

    def _z(self):
        # filled in place (the hot path); dz by subtraction: exactly 0 at the nominal gap
        np.subtract(self.u[0:6], self._uoff, out=self._zin)     # (offsets z_0 and 0)
        return self._zu


class PIDControllerComponent(_LinearController):
    """The PID levitation controller of one car (:mod:`maglev.control.pid`): decentralised, per
    magnet an outer gap loop (PID on the gap and gap rate), an inner current loop, a voltage
    amplifier lag and the feed-forward of the nominal voltage R i_0.

    Parameters: the car's (the same names as the vehicle's: R, i_0 and z_0 come from them)
    and the gains ``kp`` [A/m], ``kd`` [A s/m], ``ki`` [A/(m s)], ``kc`` [V/A], ``tau_a`` [s]
    (:class:`~maglev.control.pid.PIDGains`), all gains tunable between steps (the state is kept).

    Inputs per the controller contract (``docs/fmus.md §8``): ``airgap_j`` [m],
    ``airgap_rate_j`` [m/s], ``current_j`` [A]. Over a step the gap is taken as
    ``airgap + airgap_rate tau`` and the current held (the contract has no current rate).
    Outputs: ``voltage_j = R i_0 + dv_j`` and ``voltage_rate_j = dv_j'`` (exact, with the
    current inputs: the law has no direct feedthrough, its voltage is a state).

    State: the law's ``xc = [eta (3), dv (3)]`` of :func:`~maglev.control.pid.pid_law` as
    ``xi = xc - B_d dz`` (``B_d`` its columns on the gap rates), which obeys
    ``xi' = Ac xi + (Ac B_d + B_z) dz + B_i di``: the gap rate enters only as the slope of the
    gap, as in the LQG's observer, so the held rate never enters the integration. Direct
    feedthrough: ``voltage_j`` from ``airgap_j`` (through ``B_d dz``), ``voltage_rate_j`` from
    the gap, gap rate and current of magnet j.
    """

    MODEL_NAME = "MaglevPIDController"
    PARAMETERS = tuple(car_ports() + [
        param_port("kp", "Real", "A/m", PIDGains().kp,
             "Gap gain: reference current per metre of gap opening; 0 = KP_RATIO i_0 / z_0 of "
             "the car (scheduled on the load)", tunable=True),
        param_port("kd", "Real", "A.s/m", PIDGains().kd, "Gap-rate gain", tunable=True),
        param_port("ki", "Real", "A/(m.s)", PIDGains().ki,
             "Integral gain on the gap (0: a PD)", tunable=True),
        param_port("kc", "Real", "V/A", PIDGains().kc, "Current-loop gain", tunable=True),
        param_port("tau_a", "Real", "s", PIDGains().tau_a,
             "Time constant of the voltage amplifier", tunable=True),
    ])
    INPUTS = ControllerComponent.INPUTS[:6] + tuple(
        input_port(n, "A", float(BASELINE_OP.i0[j - 1]), f"Coil current of magnet {j}")
        for j, n in enumerate(numbered("current_{j}"), 1))
    OUTPUTS = tuple(
        [output_port(n, "V", f"Coil voltage commanded to magnet {j} (R i_0 at nominal)")
         for j, n in enumerate(numbered("voltage_{j}"), 1)]
        + [output_port(n, "V/s", f"Rate of voltage_{j} (exact, from the controller state derivative)")
           for j, n in enumerate(numbered("voltage_rate_{j}"), 1)])
    TUNABLE = GAIN_NAMES
    DERIVATIVES = tuple((f"airgap_{j}", f"airgap_rate_{j}") for j in (1, 2, 3))
    FEEDTHROUGH = {**{f"voltage_{j}": (f"airgap_{j}",) for j in range(1, 4)},
                   **{f"voltage_rate_{j}": (f"airgap_{j}", f"airgap_rate_{j}", f"current_{j}")
                      for j in range(1, 4)}}

    def _setup(self):
        self.car_params = car_params(self.params)
        self.op = op = OperatingPoint.of(self.car_params)
        self.z0, self.i0, self.v0 = op.z0, op.i0.copy(), op.v0.copy()
        self.xi = None
        self._design()

    def gains(self) -> PIDGains:
        return PIDGains(**{k: self.params[k] for k in GAIN_NAMES})

    def _design(self):
        self._tuned_values = None
        xc = None if self.xi is None else self.xc            # kept through a change of gains
        self.law = law = pid_law(self.gains(), self.car_params)
        Ac, Bc, Cc = law.Ac, law.Bc, law.Cc
        Bz, Bd, Bi = Bc[:, 0:3], Bc[:, 3:6], Bc[:, 6:9]
        self._Bd = Bd
        self._Bxi = np.hstack([Ac @ Bd + Bz, Bi])          # xi' = Ac xi + Bxi [dz, di]
        # z = [xi (6), dz (3), dz' (3), di (3)]; xc = xi + Bd dz; xc' = Ac xc + Bc y
        Xc = np.hstack([np.eye(6), Bd, np.zeros((6, 6))])
        Xcd = np.hstack([Ac, Ac @ Bd + Bz, Bd, Bi])
        self._C = np.vstack([Cc @ Xc, Cc @ Xcd])
        self._c0 = np.concatenate([self.v0, np.zeros(3)])
        self._Xc = Xc
        # the current's rate over a step, from the coil equation with the controller's own
        # voltage: L_0 di' = dv - R di + L_0 (i_0 / z_0) dz' (the contract has no current rate;
        # holding the current would make the current loop's link first order)
        op = self.op
        Di = np.zeros((3, 15))
        Di += Cc @ Xc / op.L0
        Di[:, 12:15] -= np.eye(3) * op.R / op.L0
        Di[:, 9:12] += np.diag(op.i0 / op.z0)
        self._Di = Di
        self._cache.clear()
        if getattr(self, "_zu", None) is None:
            self._zu, self._n = np.zeros(15), 6
            self._zin = self._zu[6:]
            self._uoff = np.concatenate([np.full(3, self.z0), np.zeros(3), self.i0])
        self.xi = np.zeros(6) if xc is None else xc - Bd @ (self.u[0:3] - self.z0)

    @property
    def xi(self):
        """Controller state xi = xc - B_d dz (a view; see the class docstring)."""
        zu = getattr(self, "_zu", None)
        return None if zu is None else zu[:6]

    @xi.setter
    def xi(self, value):
        if value is not None:
            self._zu[:6] = value

    @property
    def xc(self) -> np.ndarray:
        """The law's state [eta (3) m s, dv (3) V] (with the current gap inputs)."""
        return self._Xc @ self._z()

    def _step_rows(self, h):
        # dz(tau) = dz + dz' tau, di(tau) = di + di' tau with di' = D z from the coil
        # equation: xi+ = Ad xi + G0 [dz, di] + G1 [dz', D z]
        Ad, G0, G1 = foh_matrices(self.law.Ac, self._Bxi, h)
        M = np.hstack([Ad, G0[:, 0:3], G1[:, 0:3], G0[:, 3:6]])
        return M + G1[:, 3:6] @ self._Di

    def _z(self):
        # filled in place; deviations by subtraction: exactly 0 at the nominal point
        np.subtract(self.u, self._uoff, out=self._zin)          # (offsets z_0, 0, i_0)
        return self._zu
