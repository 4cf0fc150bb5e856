"""Master algorithms: fixed-step co-simulation of the train, its controllers and the guideway.

Every method works on a :class:`~orchestrator.system.CosimSystem` and follows the stepper
contract of scipy.integrate: ``Master(system, h, ...)``, ``step()`` advances one
communication step, ``status`` ("running", "finished", "failed"), counters ``n_steps``,
``n_iterations``, ``n_cap_hits``; ``run(t_end)`` returns a :class:`~maglev.results.RunResult`.
Time is ``k * h`` with an integer step count ``k``.

Exchange at a communication point (``refresh``): the outputs are read and the inputs set in
the order of the data flow, so that direct feedthrough is resolved exactly::

    car positions -> guideway surface, surface rate -> car gaps, forces
                  -> controller voltages (and rates) -> car force rates -> guideway forces

The FMUs take an input with a paired rate input as a straight line over the step
(``docs/fmus.md``): ``surface + surface_rate * tau``, ``voltage + voltage_rate * tau``,
``force + force_rate * tau``, ``airgap + airgap_rate * tau``. What each method passes as
these slopes decides its order (``docs/orchestrator.md``):

``jacobi``
    All FMUs step from the values at t_k; slopes are the exchanged rates at t_k (the
    physical surface, force and voltage rates): a linear extrapolation, second order on
    those links; links without a rate (the controller's gap rate and current) are held,
    first order. Cost per step: one exchange, one doStep per FMU.
``gauss-seidel``
    The guideway first (the cars' forces at t_k along their exact rates; the positions at
    t_k, which the guideway moves at the train speed); then per car the controller (its
    voltage at t_k+1 read with the gap moved along its rate), the car with that voltage
    interpolated over the step, the guideway's surface at t_k+1 set on the car and all the
    car's outputs read, and the controller's inputs and voltage at t_k+1. The feedthrough
    chain at t_k+1 (surface -> gap -> voltage) is resolved exactly, as in the exchange
    above, with 21 FMI calls per step for two cars (3 for the guideway, 9 per car).
``iterative``
    Jacobi with rollback (fmi2GetFMUstate / fmi2SetFMUstate): the step is repeated with the
    slopes of the straight lines between the start values and the end values of the
    previous iterate until the end values change by less than ``tolerance`` (scaled by the
    nominal gap, force and voltage); ``max_iterations`` caps it and the cap hits are counted.
``multirate``
    Jacobi for cars and guideway; the controllers run at their own sample period (an integer
    multiple of the step) with their voltages held between samples, as a digital levitation
    controller does.
``rates = False`` (any method) sets every slope to zero: inputs held constant over the
step, the classic zero-order-hold coupling, first order whatever the iteration.
"""

from __future__ import annotations

import math
import sys
import time as _time

import numpy as np

from maglev.errors import GapClosedError, ParameterError, SimulationError, check_choice
from maglev.results import RunResult

from .instances import StepError


class Master:
    """Base of the master algorithms (see the module docstring)."""

    name = ""
    order = 1

    def __init__(self, system, h: float, *, rates: bool = True, tolerance: float = 1e-6,
                 max_iterations: int = 10, controller_period: float = 0.0, progress: bool = False):
        if not (h > 0 and math.isfinite(h)):
            raise ParameterError(f"cosim.step_s = {h!r} must be > 0")
        self.sys = system
        self.h = float(h)
        self.rates = rates
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.progress = progress
        self.k = 0
        self.n_steps = 0
        self.n_iterations = 0
        self.n_cap_hits = 0
        self.status = "running"
        self.message = ""
        sc = system.sc
        nc, nm, ns = system.nc, system.nm, system.ns
        self.nc, self.nm, self.ns = nc, nm, ns
        self.z0 = sc.train.car.z0
        op = sc.op
        self.i0 = np.tile(op.i0, nc)
        self.v0 = np.tile(op.v0, nc)
        self.F0 = np.tile(op.F0, nc)
        # signal store: the latest value of every exchanged output
        z = np.zeros
        self.pos, self.r, self.rd, self.mid = z(nm), z(nm), z(nm), z(ns)
        self.gap, self.gapd, self.cur, self.F, self.Fr = z(nm), z(nm), z(nm), z(nm), z(nm)
        self.v, self.vr = self.v0.copy(), z(nm)
        self._hpa = z((nc, 3))             # heave, pitch, heave acceleration of every car
        self.heave, self.pitch, self.acc = self._hpa[:, 0], self._hpa[:, 1], self._hpa[:, 2]
        self._ctrl_sample_every = 1

    # -- exchange -----------------------------------------------------------------------
    def refresh(self, controllers: bool = True, positions: bool = True, force_rates: bool = True):
        """Read outputs and set inputs in data-flow order at the current communication point
        (``positions=False``: the car positions were read already, right after the step;
        ``force_rates=False``: the caller sets the cars' voltages and the guideway's forces
        itself before the next step, so the last stage is skipped)."""
        S = self.sys
        nc = self.nc
        for k in range(nc):
            if positions:
                self.pos[3 * k:3 * k + 3] = S.car_pos[k].get()
        S.gw_pos.set(self.pos)
        o = S.gw_out.get()
        nm = self.nm
        self.r[:] = o[:nm]
        self.rd[:] = o[nm:2 * nm]
        self.mid[:] = o[2 * nm:]
        for k in range(nc):
            sl = slice(3 * k, 3 * k + 3)
            S.car_surf[k].set(np.concatenate([self.r[sl], self.rd[sl]]))
            o = S.car_out[k].get()
            self.gap[sl], self.gapd[sl], self.cur[sl], self.F[sl] = o[0:3], o[3:6], o[6:9], o[9:12]
            self.heave[k], self.pitch[k], self.acc[k] = o[12], o[13], o[14]
            if controllers:
                S.ctrl_in[k].set(o[S._ctrl_src])
                c = S.ctrl_out[k].get()
                self.v[sl] = c[0:3]
                self.vr[sl] = c[3:6] if (S.has_vrate and self.rates) else 0.0
            if force_rates:
                S.car_volt[k].set(np.concatenate([self.v[sl], self.vr[sl]]))
                self.Fr[sl] = S.car_frate[k].get() if self.rates else 0.0
        if force_rates:
            S.gw_force.set(np.concatenate([self.F, self.Fr]))

    def _step_all(self, t, h):
        for inst in self.sys.instances:
            inst.do_step(t, h)

    def _advance(self, t, h):
        raise NotImplementedError

    # -- stepper contract ----------------------------------------------------------------
    #: True where ``_advance`` itself leaves every signal at t_k+1 (no exchange after it)
    exchanges_in_step = False

    def step(self):
        t = self.k * self.h
        self._advance(t, self.h)
        self.k += 1
        self.n_steps += 1
        if not self.exchanges_in_step:
            self.refresh(controllers=self._samples_controller(self.k))
        self._check_gaps(self.k * self.h)

    def _samples_controller(self, k):
        return k % self._ctrl_sample_every == 0

    def _check_gaps(self, t):
        g = self.gap
        if g.min() > 0.0 and g.max() < 2.0 * self.z0:
            return
        dz = g - self.z0
        m = int(np.argmax(np.abs(dz)))
        if abs(dz[m]) >= self.z0:
            car, mag = divmod(m, 3)
            what = "touched the rail" if dz[m] < 0 else "opened beyond twice the nominal gap"
            cls = GapClosedError if dz[m] < 0 else SimulationError
            raise cls(f"car {car+1} magnet {mag+1} {what} at t = {t:.4f} s, x = {self.pos[m]:.2f} m "
                      f"(gap fluctuation {1e3*dz[m]:.2f} mm)")

    def run(self, t_end: float) -> RunResult:
        """Step to ``t_end`` (rounded down to a whole number of steps), recording every step.

        A failure (an FMU error, a gap that closes) stops the run; the result then has
        ``status == "failed"``, the samples up to the failure and a message naming the
        instance or magnet, the time and the cause.
        """
        n = int(math.floor(t_end / self.h + 1e-9))
        rec = _Recorder(self, n + 1)
        wall0 = _time.perf_counter()
        bar = _Progress(n) if self.progress else None
        try:
            self.refresh()
            rec.record(0)
            for i in range(1, n + 1):
                self.step()
                rec.record(i)
                if bar is not None:
                    bar.update(i)
            self.status = "finished"
        except (StepError, SimulationError) as e:
            self.status, self.message = "failed", str(e)
        finally:
            if bar is not None:
                bar.close()
        res = rec.result()
        res.info.update(method=self.name, step_s=self.h, n_steps=self.n_steps,
                        fmu_calls=sum(i.calls for i in self.sys.instances),
                        iterations=self.n_iterations, iteration_cap_hits=self.n_cap_hits,
                        max_final_change=getattr(self, "max_final_change", None),
                        wall_time_s=_time.perf_counter() - wall0, rates=self.rates)
        if self.status == "failed":
            res.status, res.message = "failed", self.message
        return res


class Jacobi(Master):
    name = "jacobi"
    order = 2

    def _advance(self, t, h):
        self._step_all(t, h)


class GaussSeidel(Master):
    name = "gauss-seidel"
    order = 2
    exchanges_in_step = True

    def __init__(self, system, h, **kw):
        super().__init__(system, h, **kw)
        nm = self.nm
        # the guideway's inputs in one array whose parts are the signal store's pos, F, F'
        self._gw_u = np.zeros(3 * nm)
        self.pos, self.F, self.Fr = self._gw_u[:nm], self._gw_u[nm:2 * nm], self._gw_u[2 * nm:]
        # each car's voltage input [v(t_k), slope]
        self._volt = [np.zeros(6) for _ in range(self.nc)]

    def _advance(self, t, h):
        S = self.sys
        inv_h = 1.0 / h
        rates = self.rates
        # the guideway first: the forces at t_k along their rates, the positions at t_k (the
        # guideway moves them at the train speed, so its outputs are at the magnets' places
        # at t_k+1)
        S.gw_in.set(self._gw_u)
        S.guideway.do_step(t, h)
        o = S.gw_by_car.get()
        for k in range(self.nc):
            # the controller, then its voltage at t_k+1 with the gap along its rate to there
            ctrl = S.ctrls[k]
            ctrl.do_step(t, h)
            S.ctrl_in[k].set(self._ctrl_ext[k])
            c = S.ctrl_v[k].get()
            # the car: the voltage interpolated over the step, the surface along its rate;
            # then the surface at t_k+1 and everything the car gives there
            vb = self._volt[k]
            if rates:
                np.subtract(c[0:3], vb[0:3], out=vb[3:6])
                vb[3:6] *= inv_h
            S.car_volt[k].set(vb)
            S.cars[k].do_step(t, h)
            S.car_surf[k].set(o[6 * k:6 * k + 6])
            self._take_car_outputs(k, S.car_all[k].get())
            # the controller's inputs and voltage at t_k+1
            S.ctrl_in[k].set(self._ctrl_y[k])
            self._take_voltages(k, S.ctrl_v[k].get())
        self.mid[:] = o[6 * self.nc:]

    def _take_car_outputs(self, k, y):
        sl = slice(3 * k, 3 * k + 3)
        self.gap[sl], self.gapd[sl], self.cur[sl], self.F[sl] = y[0:3], y[3:6], y[6:9], y[9:12]
        self._hpa[k] = y[12:15]
        if self.rates:
            self.Fr[sl] = y[15:18]
        self.pos[sl] = y[18:21]
        # the controller's inputs at t_k+1, and along the gap rate to t_k+2 (one product)
        ye = self._W @ y
        n = ye.size // 2
        self._ctrl_y[k], self._ctrl_ext[k] = ye[:n], ye[n:]

    def _take_voltages(self, k, c):
        # the voltage rates are not read: this method interpolates the voltage
        self.v[3 * k:3 * k + 3] = c
        self._volt[k][0:3] = c

    def refresh(self, **kw):
        super().refresh(**kw)
        S = self.sys
        names = list(S.car_all[0].names)
        ni = len(S.ctrl_inputs)
        # rows: controller input i from the car's output vector; then the same with the gap
        # moved along its rate over one step
        W = np.zeros((2 * ni, len(names)))
        for i, n in enumerate(S.ctrl_inputs):
            W[i, names.index(n)] = W[ni + i, names.index(n)] = 1.0
            if n.startswith("airgap_") and not n.startswith("airgap_rate") and self.rates:
                W[ni + i, names.index("airgap_rate_" + n[-1])] = self.h
        self._W = W
        self._ctrl_y, self._ctrl_ext = [None] * self.nc, [None] * self.nc
        for k in range(self.nc):
            self._take_car_outputs(k, S.car_all[k].get())
            self._volt[k][0:3] = self.v[3 * k:3 * k + 3]



class Iterative(Master):
    name = "iterative"
    order = 2
    exchanges_in_step = True            # the iteration refreshes at t_k+1
    #: largest scaled change of the interface signals in the last iteration of any step
    max_final_change = 0.0

    def _scaled(self):
        z0, F0, v0 = self.z0, self.F0, self.v0
        tau = 0.1                     # rates are scaled by nominal value / 0.1 s
        return np.concatenate([self.r / z0, self.rd * tau / z0, self.gap / z0, self.gapd * tau / z0,
                               self.F / F0, self.Fr * tau / F0, self.v / v0, self.vr * tau / v0])

    def _advance(self, t, h):
        S = self.sys
        insts = S.instances
        states = [i.get_state() for i in insts]
        start = {k: getattr(self, k).copy() for k in ("r", "rd", "F", "Fr", "v", "vr", "gap", "gapd", "cur")}
        prev = None
        change = np.inf
        try:
            for it in range(self.max_iterations):
                if it > 0:
                    for inst, s in zip(insts, states):
                        inst.set_state(s)
                    self._set_secant_inputs(start, h)
                self._step_all(t, h)
                self.n_iterations += 1
                self.refresh()
                cur = self._scaled()
                if prev is not None:
                    change = float(np.max(np.abs(cur - prev)))
                    if change < self.tolerance:
                        break
                prev = cur
            else:
                self.n_cap_hits += 1
            self.max_final_change = max(self.max_final_change, change)
        finally:
            for inst, s in zip(insts, states):
                inst.free_state(s)
        self._refreshed = True

    def _set_secant_inputs(self, s, h):
        """Inputs at t_k with the slopes of the lines to the previous iterate's end values."""
        S = self.sys
        for k in range(self.nc):
            sl = slice(3 * k, 3 * k + 3)
            r_sl = (self.r[sl] - s["r"][sl]) / h if self.rates else s["rd"][sl]
            S.car_surf[k].set(np.concatenate([s["r"][sl], r_sl]))
            v_sl = (self.v[sl] - s["v"][sl]) / h if self.rates else np.zeros(3)
            S.car_volt[k].set(np.concatenate([s["v"][sl], v_sl]))
            # the controller's gap rate is the slope of its gap input: the secant too
            g_sl = (self.gap[sl] - s["gap"][sl]) / h if self.rates else s["gapd"][sl]
            y = np.concatenate([s["gap"][sl], g_sl, s["cur"][sl]])
            S.ctrl_in[k].set(y[S._ctrl_src])
        f_sl = (self.F - s["F"]) / h if self.rates else np.zeros(self.nm)
        S.gw_force.set(np.concatenate([s["F"], f_sl]))



class Multirate(Master):
    name = "multirate"
    order = 1

    def __init__(self, system, h, *, controller_period: float = 0.0, **kw):
        super().__init__(system, h, **kw)
        Tc = controller_period or h
        m = Tc / h
        if m < 1 - 1e-9 or abs(m - round(m)) > 1e-9:
            raise ParameterError(f"cosim.controller_period_s = {Tc:g} s must be an integer multiple "
                                 f"of the step {h:g} s")
        self._ctrl_sample_every = int(round(m))
        self.Tc = self._ctrl_sample_every * h

    def refresh(self, controllers: bool = True):
        super().refresh(controllers)
        if controllers:
            # a digital controller holds its output over the sample period: no slope
            self.vr[:] = 0.0
            for k in range(self.nc):
                sl = slice(3 * k, 3 * k + 3)
                self.sys.car_volt[k].set(np.concatenate([self.v[sl], self.vr[sl]]))
                self.Fr[sl] = self.sys.car_frate[k].get() if self.rates else 0.0
            self.sys.gw_force.set(np.concatenate([self.F, self.Fr]))

    def _advance(self, t, h):
        if self.k % self._ctrl_sample_every == 0:
            for c in self.sys.ctrls:
                c.do_step(t, self.Tc)
        for inst in [self.sys.guideway, *self.sys.cars]:
            inst.do_step(t, h)


ALGORITHMS = {"jacobi": Jacobi, "gauss-seidel": GaussSeidel, "iterative": Iterative,
              "multirate": Multirate}

#: default communication step of each method [s] (the largest meeting the accuracy bounds:
#: see docs/orchestrator.md and benchmarks/)
DEFAULT_STEP = {"jacobi": 0.006, "gauss-seidel": 0.009, "iterative": 0.009, "multirate": 0.001}
DEFAULT_METHOD = "gauss-seidel"


def make_master(method: str, system, h: float | None = None, **kw) -> Master:
    """The master ``method`` (one of :data:`ALGORITHMS`) at step ``h`` (default: the method's)."""
    check_choice("cosim.method", method, tuple(ALGORITHMS))
    cls = ALGORITHMS[method]
    if method != "multirate":
        kw.pop("controller_period", None)
    return cls(system, h or DEFAULT_STEP[method], **kw)


class _Recorder:
    """Reads the master's signal store after every step into preallocated arrays (read only)."""

    def __init__(self, m: Master, n: int):
        self.m = m
        self.n = 0
        z = np.zeros
        nc, nm, ns = m.nc, m.nm, m.ns
        self.t = z(n); self.x = z(n)
        self.heave, self.pitch, self.acc = z((n, nc)), z((n, nc)), z((n, nc))
        self.gap, self.gapd, self.cur, self.v, self.F = (z((n, nm)) for _ in range(5))
        self.mid = z((n, ns))

    def record(self, i):
        m = self.m
        self.t[i] = i * m.h
        self.x[i] = m.pos[0]
        self.heave[i], self.pitch[i], self.acc[i] = m.heave, m.pitch, m.acc
        self.gap[i] = m.gap                 # absolute here; deviations in result()
        self.gapd[i] = m.gapd
        self.cur[i] = m.cur
        self.v[i] = m.v
        self.F[i] = m.F
        self.mid[i] = m.mid
        self.n = i + 1

    def result(self) -> RunResult:
        n, m = self.n, self.m
        return RunResult(time=self.t[:n], x_front=self.x[:n], heave=self.heave[:n],
                         pitch=self.pitch[:n], heave_accel=self.acc[:n], gap=self.gap[:n] - m.z0,
                         gap_rate=self.gapd[:n], current=self.cur[:n] - m.i0,
                         voltage=self.v[:n] - m.v0,
                         force=self.F[:n], midspan=self.mid[:n], energy=None,
                         info={"spans_per_girder": self.m.sys.sc.girder.n_spans})


class _Progress:
    """A one-line progress bar on stderr."""

    def __init__(self, n):
        self.n = max(n, 1)
        self.last = -1
        self.t0 = _time.perf_counter()

    def update(self, i):
        pct = int(100 * i / self.n)
        if pct != self.last:
            self.last = pct
            bar = "#" * (pct // 4) + "." * (25 - pct // 4)
            el = _time.perf_counter() - self.t0
            sys.stderr.write(f"\r[{bar}] {pct:3d}%  {el:5.1f} s")
            sys.stderr.flush()

    def close(self):
        sys.stderr.write("\n")
        sys.stderr.flush()
