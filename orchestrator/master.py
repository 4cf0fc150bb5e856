"""Master algorithms: fixed-step co-simulation of the train, its controllers and the guideway.

Every method works on a :class:`~orchestrator.system.CosimSystem` and follows the stepper
contract of scipy.integrate: ``Master(system, h, ...)``, ``step()`` advances one
communication step, ``status`` ("running", "finished", "failed"), counters ``n_steps``,
``n_iterations``, ``n_cap_hits``; ``run(t_end)`` returns a :class:`~maglev.results.RunResult`.
Time is ``k * h`` with an integer step count ``k``.

Once, before the loop (``initialize``), the outputs are read and the inputs set in the order of
the data flow, so that the direct feedthrough of the FMUs is resolved exactly at t = 0::

    car positions -> guideway surface -> car gaps, forces -> controller voltages
                  -> car force rates -> guideway forces

In the loop every FMU gets its inputs in one ``fmi2SetReal`` call and gives its outputs in
one ``fmi2GetReal`` call per step (per iteration for ``iterative``). The FMUs take an input
with a paired rate input as a straight line from where and when it was set
(``docs/fmus.md``): ``surface + surface_rate * tau``, ``voltage + voltage_rate * tau``,
``force + force_rate * tau``, ``airgap + airgap_rate * tau``, and their outputs after a step
are those at the end of the lines. What each method passes as these slopes, and in which
order it steps the FMUs, decides its order (``docs/orchestrator.md``):

``jacobi``
    All FMUs step from the outputs at t_k, with the exchanged rates at t_k as slopes (an
    extrapolation), then all are read. Second order on a smooth surface; the gaps read after
    a step that crosses a girder end were computed with the surface extrapolated over the
    change of slope, so the max-norm error tends to first order on a line of girders.
``gauss-seidel``
    The guideway first (the cars' forces at t_k along their rates; the positions at t_k,
    which the guideway moves at the train speed), then per car: the controller (set with
    the car's outputs at t_k, its voltage and voltage rate read there, stepped), then the car
    with the surface as the secant to the guideway's surface at t_k+1 and the voltage from
    t_k along its rate, read at t_k+1. Second order; 3 FMI calls per FMU and step.
``iterative``
    Jacobi with rollback (fmi2GetFMUstate / fmi2SetFMUstate): the step is repeated with the
    slopes of the straight lines between the start values and the end values of the
    previous iterate until the end values change by less than ``tolerance`` (scaled by the
    nominal gap, force and voltage); ``max_iterations`` caps it and the cap hits are counted.
``multirate``
    Jacobi for cars and guideway; the controllers run at their own sample period (an integer
    multiple of the step): at a sample a controller takes its car's outputs, gives its voltage
    at once and holds it until the next sample, as a digital levitation controller does.
``rates = False`` (any method) holds the voltages and forces constant over the step and the
surface along its rate at t_k (the classic zero-order-hold coupling), first order whatever the
iteration.
"""

from __future__ import annotations

import math
import sys
import time as _time
from pathlib import Path

import numpy as np

from maglev import interrupt
from maglev.components import hermite_derivatives
from maglev.errors import GapClosedError, Interrupted, ParameterError, SimulationError, check_choice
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
        # signal store: the latest value of every exchanged output. The guideway's inputs are
        # one array whose parts are pos, F and the force slope; each car's inputs one array
        # [surface, its rate, voltage, its slope, the surface's second and third derivatives]
        z = np.zeros
        self._gw_u = z(3 * nm)
        self.pos, self.F, self.Fr = self._gw_u[:nm], self._gw_u[nm:2 * nm], self._gw_u[2 * nm:]
        self.r, self.rd, self.mid = z(nm), z(nm), z(ns)
        self.gap, self.gapd, self.cur = z(nm), z(nm), z(nm)
        self.v, self.vr = self.v0.copy(), z(nm)
        self._hpa = z((nc, 4))             # heave, pitch, their accelerations, of every car
        self.heave, self.pitch, self.acc = self._hpa[:, 0], self._hpa[:, 1], self._hpa[:, 2]
        self.pacc = self._hpa[:, 3]
        self._car_u = [z(18) for _ in range(nc)]
        self._ctrl_y = [None] * nc         # each controller's inputs (from its car's outputs)

    # -- the exchange ---------------------------------------------------------------------
    def initialize(self):
        """Make the outputs at the start consistent: read and set in data-flow order once,
        before the loop, so that the direct feedthrough of the FMUs is resolved exactly::

            car positions -> guideway surface -> car gaps, currents, forces
                          -> controller voltages -> car force rates -> guideway forces
        """
        S = self.sys
        for k in range(self.nc):
            self.pos[3 * k:3 * k + 3] = S.car_pos[k].get()
        S.gw_pos.set(self.pos)
        self._take_guideway_outputs(S.gw_out.get())
        for k in range(self.nc):
            sl = slice(3 * k, 3 * k + 3)
            S.car_surf[k].set(np.concatenate([self.r[sl], self.rd[sl]]))
            S.ctrl_in[k].set(S.car_out[k].get()[S._ctrl_src])
            c = S.ctrl_out[k].get()
            S.car_volt[k].set(np.concatenate([c[0:3], np.zeros(3)]))
            self._take_car_outputs(k, S.car_all[k].get())
            self._take_voltages(k, c)
        S.gw_force.set(np.concatenate([self.F, self.Fr]))

    def _take_guideway_outputs(self, o):
        nm = self.nm
        self.r[:] = o[:nm]
        self.rd[:] = o[nm:2 * nm]
        self.mid[:] = o[2 * nm:]

    def _take_car_outputs(self, k, y):
        sl = slice(3 * k, 3 * k + 3)
        self.gap[sl], self.gapd[sl], self.cur[sl], self.F[sl] = y[0:3], y[3:6], y[6:9], y[9:12]
        self._hpa[k] = y[12:16]
        self.Fr[sl] = y[16:19] if self.rates else 0.0
        self.pos[sl] = y[19:22]
        self._ctrl_y[k] = y[self.sys._ctrl_src]

    def _take_voltages(self, k, c):
        sl = slice(3 * k, 3 * k + 3)
        self.v[sl] = c[0:3]
        self.vr[sl] = c[3:6] if (self.sys.has_vrate and self.rates) else 0.0

    def _read_all(self):
        """Every FMU's outputs in one call each (after a step)."""
        S = self.sys
        self._take_guideway_outputs(S.gw_out.get())
        for k in range(self.nc):
            self._take_car_outputs(k, S.car_all[k].get())
            self._take_voltages(k, S.ctrl_out[k].get())

    def _set_all(self):
        """Every FMU's inputs in one call each, from the signal store (the values at t_k, with
        the exchanged rates as slopes)."""
        self._set_guideway_and_cars()
        for k in range(self.nc):
            self.sys.ctrl_in[k].set(self._ctrl_y[k])

    def _set_guideway_and_cars(self):
        S = self.sys
        S.gw_in.set(self._gw_u)
        for k in range(self.nc):
            sl = slice(3 * k, 3 * k + 3)
            cu = self._car_u[k]
            cu[0:3], cu[3:6] = self.r[sl], self.rd[sl]
            cu[6:9], cu[9:12] = self.v[sl], self.vr[sl]
            cu[12:18] = 0.0
            S.car_in[k].set(cu)

    def _step_all(self, t, h):
        for inst in self.sys.instances:
            inst.do_step(t, h)

    def _advance(self, t, h):
        raise NotImplementedError

    # -- stepper contract ----------------------------------------------------------------
    def step(self):
        """Advance one communication step (every signal of the store is then at t_k+1)."""
        t = self.k * self.h
        self._advance(t, self.h)
        self.k += 1
        self.n_steps += 1
        self._check_gaps(self.k * self.h)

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
        instance or magnet, the time and the cause. An interrupt (:mod:`maglev.interrupt`,
        checked between two steps, never inside an FMU's call) stops it the same way with
        ``status == "interrupted"``.
        """
        n = int(math.floor(t_end / self.h + 1e-9))
        rec = _Recorder(self, n + 1)
        wall0 = _time.perf_counter()
        bar = _Progress(n) if self.progress else None
        try:
            self.initialize()
            rec.record(0)
            check = interrupt.check
            for i in range(1, n + 1):
                check()
                self.step()
                rec.record(i)
                if bar is not None:
                    bar.update(i)
            self.status = "finished"
        except (StepError, SimulationError) as e:
            self.status, self.message = "failed", str(e)
        except Interrupted as e:
            self.status = "interrupted"
            self.message = f"{e} at t = {(rec.n - 1) * self.h if rec.n else 0.0:.6g} s"
        finally:
            if bar is not None:
                bar.close()
        res = rec.result()
        res.info.update(method=self.name, step_s=self.h, n_steps=self.n_steps,
                        fmu_calls=sum(i.calls for i in self.sys.instances),
                        iterations=self.n_iterations, iteration_cap_hits=self.n_cap_hits,
                        max_final_change=getattr(self, "max_final_change", None),
                        wall_time_s=_time.perf_counter() - wall0, rates=self.rates)
        if self.status in ("failed", "interrupted"):
            res.status, res.message = self.status, self.message
        return res


class Jacobi(Master):
    name = "jacobi"
    order = 1

    def _advance(self, t, h):
        self._set_all()
        self._step_all(t, h)
        self._read_all()


class GaussSeidel(Master):
    name = "gauss-seidel"
    order = 2

    def initialize(self):
        super().initialize()
        self._r_start = np.concatenate([self.r, self.rd])   # the surface and its rate at t_k

    def _advance(self, t, h):
        S = self.sys
        nm = self.nm
        # the guideway: the forces at t_k along their rates, the positions at t_k (which it
        # moves at the train speed), so its outputs are at the magnets' places at t_k+1
        S.gw_in.set(self._gw_u)
        S.guideway.do_step(t, h)
        o = S.gw_out.get()
        # the surface under every magnet as the cubic through its values and rates at t_k and
        # t_k+1 (Hermite): r0 + d0 tau + acc tau^2 / 2 + jerk tau^3 / 6
        a = self._r_start
        r0, d0 = a[:nm], a[nm:]
        if self.rates:
            acc, jerk = hermite_derivatives(r0, d0, o[:nm], o[nm:2 * nm], h)
        else:
            acc = jerk = np.zeros(nm)
        vrate = S.has_vrate and self.rates
        for k in range(self.nc):
            sl = slice(3 * k, 3 * k + 3)
            cu = self._car_u[k]
            # the controller: its inputs at t_k, its voltage there, its step
            S.ctrl_in[k].set(self._ctrl_y[k])
            c = S.ctrl_out[k].get()
            S.ctrls[k].do_step(t, h)
            # the car: that surface, the voltage from t_k along its rate (held without one)
            cu[0:3], cu[3:6], cu[6:9] = r0[sl], d0[sl], c[0:3]
            if vrate:
                cu[9:12] = c[3:6]
            cu[12:15], cu[15:18] = acc[sl], jerk[sl]
            S.car_in[k].set(cu)
            S.cars[k].do_step(t, h)
            self._take_car_outputs(k, S.car_all[k].get())
            # the voltage the car has reached at t_k+1 (the controller's is read next step)
            self.v[sl] = cu[6:9] + h * cu[9:12]
        a[:] = o[:2 * nm]
        self._take_guideway_outputs(o)


class Iterative(Master):
    name = "iterative"
    order = 2
    #: largest scaled change of the interface signals in the last iteration of any step
    max_final_change = 0.0

    def __init__(self, system, h, **kw):
        super().__init__(system, h, **kw)
        for inst in system.instances:
            if not getattr(inst, "can_get_and_set_state", True):
                raise ParameterError(f"--method iterative repeats steps from saved states, but "
                                     f"{Path(inst.path).name} ({inst.name}) declares "
                                     f"canGetAndSetFMUstate = false; use another method")

    def _scaled(self):
        z0, F0, v0 = self.z0, self.F0, self.v0
        tau = 0.1                     # rates are scaled by nominal value / 0.1 s
        return np.concatenate([self.r / z0, self.rd * tau / z0, self.gap / z0, self.F / F0,
                               self.v / v0])

    def _advance(self, t, h):
        S = self.sys
        insts = S.instances
        states = [i.get_state() for i in insts]
        start = {k: getattr(self, k).copy()
                 for k in ("pos", "r", "rd", "F", "v", "gap", "gapd", "cur")}
        prev = None
        change = np.inf
        try:
            for it in range(self.max_iterations):
                if it == 0:
                    self._set_all()
                else:
                    for inst, s in zip(insts, states):
                        inst.set_state(s)
                    self._set_secant_inputs(start, h)
                self._step_all(t, h)
                self.n_iterations += 1
                self._read_all()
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

    def _set_secant_inputs(self, s, h):
        """Inputs at t_k with the slopes of the lines to the previous iterate's end values
        (one call per FMU)."""
        S = self.sys
        rates = self.rates
        f_sl = (self.F - s["F"]) / h if rates else np.zeros(self.nm)
        S.gw_in.set(np.concatenate([s["pos"], s["F"], f_sl]))
        if rates:
            acc, jerk = hermite_derivatives(s["r"], s["rd"], self.r, self.rd, h)
        else:
            acc = jerk = np.zeros(self.nm)
        for k in range(self.nc):
            sl = slice(3 * k, 3 * k + 3)
            v_sl = (self.v[sl] - s["v"][sl]) / h if rates else np.zeros(3)
            S.car_in[k].set(np.concatenate([s["r"][sl], s["rd"][sl], s["v"][sl], v_sl, acc[sl],
                                            jerk[sl]]))
            # the controller's gap rate is the slope of its gap input: the secant too
            g_sl = (self.gap[sl] - s["gap"][sl]) / h if rates else s["gapd"][sl]
            y = np.concatenate([s["gap"][sl], g_sl, s["cur"][sl]])
            S.ctrl_in[k].set(y[S._ctrl_src])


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

    def _advance(self, t, h):
        S = self.sys
        if self.k % self._ctrl_sample_every == 0:
            # a digital controller: it samples the car's outputs, gives its voltage at once and
            # holds it over the sample period
            for k in range(self.nc):
                S.ctrl_in[k].set(self._ctrl_y[k])
                c = S.ctrl_v[k].get()
                S.ctrls[k].do_step(t, self.Tc)
                self.v[3 * k:3 * k + 3] = c
            self.vr[:] = 0.0
        # guideway and cars: jacobi (from the outputs at t_k; the voltages held)
        self._set_guideway_and_cars()
        for inst in [S.guideway, *S.cars]:
            inst.do_step(t, h)
        self._take_guideway_outputs(S.gw_out.get())
        for k in range(self.nc):
            self._take_car_outputs(k, S.car_all[k].get())


ALGORITHMS = {"jacobi": Jacobi, "gauss-seidel": GaussSeidel, "iterative": Iterative,
              "multirate": Multirate}

#: default communication step of each method [s]: the largest below which every step meets the
#: accuracy bounds on the baseline (docs/orchestrator.md, tests/test_master.py)
DEFAULT_STEP = {"jacobi": 0.001, "gauss-seidel": 0.006, "iterative": 0.010, "multirate": 0.0005}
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
        self.heave, self.pitch, self.acc, self.pacc = (z((n, nc)) for _ in range(4))
        self.gap, self.gapd, self.cur, self.v, self.F = (z((n, nm)) for _ in range(5))
        self.mid = z((n, ns))

    def record(self, i):
        m = self.m
        self.t[i] = i * m.h
        self.x[i] = m.pos[0]
        self.heave[i], self.pitch[i], self.acc[i], self.pacc[i] = m.heave, m.pitch, m.acc, m.pacc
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
                         pitch_accel=self.pacc[:n],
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
