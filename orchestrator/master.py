"""Master algorithms: fixed-step co-simulation of the train, its controllers and the guideway.

Every method works on a :class:`~orchestrator.system.CosimSystem` and follows the stepper
contract of scipy.integrate: ``Master(system, h, ...)``, ``initialize()``, then ``try_step(t,
h)``, one step of any size reported with a :class:`StepReport`; ``status`` ("running",
"finished", "failed"), counters ``n_steps``, ``n_iterations``, ``n_cap_hits``. The execution
(:class:`~orchestrator.execution.Execution`, through ``run(t_end)``, which returns a
:class:`~maglev.results.RunResult`) drives every method so: it owns the clock (a fixed
step's time is ``k * h`` with an integer step count ``k``), checks the gaps after each
accepted step and handles the failures. ``step()`` is ``try_step(k h, h)`` and the gap
check, for the analyses that step a master outside an execution.

The signals' positions in the transfer vectors (one per FMU and direction) come from the
system's layouts (:mod:`orchestrator.connections`); nothing here names a port.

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
``controlled`` (the default of ``run``)
    Gauss-seidel's exchange with an error estimate per step from the interface values at
    t_k+1, rollback of a rejected step through fmi2GetFMUstate / fmi2SetFMUstate, and steps
    that end before a magnet reaches a girder support (:class:`Controlled`); the clock and
    the step controller are the execution's (:mod:`orchestrator.execution`).
``rates = False`` (any method) holds the voltages and forces constant over the step and the
surface along its rate at t_k (the classic zero-order-hold coupling), first order whatever the
iteration.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np

from maglev.components.discretisation import hermite_derivatives
from maglev.errors import ParameterError, check_choice, gap_error
from maglev.results import RunResult

from .recorder import SignalStore


class Master:
    """Base of the master algorithms (see the module docstring)."""

    name = ""
    order = 1
    #: the options this method takes (``make_master`` keyword -> default) and their config keys
    options: dict = {}
    #: default communication step [s] (the initial step of a variable-step method)
    default_step = 0.006
    #: whether the execution chooses the step (from the error estimate of ``try_step``)
    variable_step = False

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
        # the positions of every signal in the transfer vectors, from the system's layouts
        # (orchestrator.connections): guideway inputs gi and outputs go, car inputs ci and
        # outputs co, controller outputs ko
        L = system.layouts
        gi, go, ci, co, ko = (L[k] for k in ("gw_in", "gw_out", "car_in", "car_out", "ctrl_out"))
        self._go_r, self._go_rd, self._go_mid = go["surface"], go["surface_rate"], go["midspan"]
        self._co = tuple(co[k] for k in ("airgap", "airgap_rate", "current", "force", "motion",
                                         "force_rate", "position"))
        self._co_len = len(co)
        self._ci_r, self._ci_rd = ci["surface"], ci["surface_rate"]
        self._ci_v, self._ci_vr = ci["voltage"], ci["voltage_rate"]
        self._ci_acc, self._ci_jerk = ci["surface_accel"], ci["surface_jerk"]
        self._ko_v = ko["voltage"]
        self._ko_vr = ko["voltage_rate"] if "voltage_rate" in ko else None
        self._gi = tuple(gi[k] for k in ("position", "force", "force_rate"))
        self._gw_u = z(len(gi))
        self.pos, self.F, self.Fr = (self._gw_u[part] for part in self._gi)
        self.r, self.rd, self.mid = z(nm), z(nm), z(ns)
        self.gap, self.gapd, self.cur = z(nm), z(nm), z(nm)
        self.v, self.vr = self.v0.copy(), z(nm)
        self._hpa = z((nc, 4))             # heave, pitch, their accelerations, of every car
        self.heave, self.pitch, self.acc = self._hpa[:, 0], self._hpa[:, 1], self._hpa[:, 2]
        self.pacc = self._hpa[:, 3]
        self._car_u = [z(len(ci)) for _ in range(nc)]
        self._ctrl_y = [None] * nc         # each controller's inputs (from its car's outputs)
        # what the observers read: the same arrays, written in place by the exchange
        self.signals = SignalStore(pos=self.pos, gap=self.gap, gapd=self.gapd, cur=self.cur,
                                   v=self.v, F=self.F, mid=self.mid, hpa=self._hpa, z0=self.z0,
                                   i0=self.i0, v0=self.v0)

    # -- the exchange ---------------------------------------------------------------------
    def _require_fmu_state(self, why: str, instead: str) -> None:
        """Refuse a system with an FMU that cannot save its state, for a method that needs it."""
        for inst in self.sys.instances:
            if not getattr(inst, "can_get_and_set_state", True):
                raise ParameterError(f"--method {self.name} {why} from saved states, but "
                                     f"{Path(inst.path).name} ({inst.name}) declares "
                                     f"canGetAndSetFMUstate = false; {instead}")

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
            S.ctrl_in[k].set(S.car_out[k].get()[S.ctrl_src])
            c = S.ctrl_out[k].get()
            S.car_volt[k].set(np.concatenate([c[self._ko_v], np.zeros(3)]))
            self._take_car_outputs(k, S.car_out[k].get())
            self._take_voltages(k, c)
        S.gw_force.set(np.concatenate([self.F, self.Fr]))

    def _take_guideway_outputs(self, o):
        self.r[:] = o[self._go_r]
        self.rd[:] = o[self._go_rd]
        self.mid[:] = o[self._go_mid]

    def _take_car_outputs(self, k, y):
        sl = slice(3 * k, 3 * k + 3)
        gap, gapd, cur, F, motion, Fr, pos = self._co
        self.gap[sl], self.gapd[sl], self.cur[sl], self.F[sl] = y[gap], y[gapd], y[cur], y[F]
        self._hpa[k] = y[motion]
        self.Fr[sl] = y[Fr] if self.rates else 0.0
        self.pos[sl] = y[pos]
        self._ctrl_y[k] = y[self.sys.ctrl_src]

    def _take_voltages(self, k, c):
        sl = slice(3 * k, 3 * k + 3)
        self.v[sl] = c[self._ko_v]
        self.vr[sl] = c[self._ko_vr] if (self.sys.has_vrate and self.rates) else 0.0

    def _read_all(self):
        """Every FMU's outputs in one call each (after a step)."""
        S = self.sys
        self._take_guideway_outputs(S.gw_out.get())
        for k in range(self.nc):
            self._take_car_outputs(k, S.car_out[k].get())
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
            cu[self._ci_r], cu[self._ci_rd] = self.r[sl], self.rd[sl]
            cu[self._ci_v], cu[self._ci_vr] = self.v[sl], self.vr[sl]
            cu[self._ci_acc] = cu[self._ci_jerk] = 0.0
            S.car_in[k].set(cu)

    def _step_all(self, t, h):
        for inst in self.sys.instances:
            inst.do_step(t, h)

    def _advance(self, t, h):
        raise NotImplementedError

    # -- stepper contract ----------------------------------------------------------------
    def step(self):
        """One fixed step from ``k h`` through :meth:`try_step` and the gap check, outside an
        execution (the stability analysis steps a master so; a run's clock is the
        execution's)."""
        self.try_step(self.k * self.h, self.h)
        self.k += 1
        self.check_gaps(self.k * self.h)

    def check_gaps(self, t):
        """Raise :class:`~maglev.errors.GapError` if a gap has left (0, 2 z_0) at ``t`` [s]
        (the execution calls it after every accepted step)."""
        g = self.gap
        if g.min() > 0.0 and g.max() < 2.0 * self.z0:
            return
        dz = g - self.z0
        m = int(np.argmax(np.abs(dz)))
        if abs(dz[m]) >= self.z0:
            car, mag = divmod(m, 3)
            raise gap_error(mag + 1, t, self.pos[m], dz[m], car=car + 1)

    def run(self, t_end: float) -> RunResult:
        """Step to ``t_end`` with :class:`~orchestrator.execution.Execution` (which owns the
        clock, the recorder and the failure handling); see there."""
        from .execution import Execution
        return Execution(self, t_end, progress=self.progress).run()

    # -- the algorithm's side of the execution ------------------------------------------
    def try_step(self, t: float, h: float, **kw) -> "StepReport":
        """One communication step from ``t`` [s] of size ``h`` [s]: every algorithm's one
        entry point, called by the execution (which owns the clock, the gap check and the
        failure handling). A fixed-step method always accepts the step (it has no error
        estimate); a failing FMU raises :class:`~orchestrator.instances.StepError`."""
        self._advance(t, h)
        self.n_steps += 1
        return StepReport(True)

    def next_event(self, t: float) -> float:
        """Time [s] of the next known event after ``t`` (inf: none; fixed-step methods
        ignore events)."""
        return math.inf


class Jacobi(Master):
    name = "jacobi"
    order = 1
    default_step = 0.001

    def _advance(self, t, h):
        self._set_all()
        self._step_all(t, h)
        self._read_all()


class GaussSeidel(Master):
    name = "gauss-seidel"
    order = 2
    # the largest step below which every 1 ms step keeps the baseline's max-gap error under
    # 1 % at the calibrated defaults (6 ms: 1.39 %, 5 ms: 1.39 %, 4 ms: 0.73 %, 3 ms: 0.46 %;
    # tests/test_master.py); it was 6 ms with the softer pre-calibration preset (0.3 %)
    default_step = 0.004

    def initialize(self):
        super().initialize()
        self._r_start = np.concatenate([self.r, self.rd])   # the surface and its rate at t_k

    def _guideway_step(self, t, h, cubic: bool):
        """The guideway's step and outputs; the surface under every magnet over the step as
        the cubic through its values and rates at t_k and t_k+1 (Hermite, ``cubic``; else a
        line): ``r0 + d0 tau + acc tau^2 / 2 + jerk tau^3 / 6``. Returns ``(o, acc, jerk)``."""
        S = self.sys
        # the forces at t_k along their rates, the positions at t_k (which it moves at the
        # train speed), so its outputs are at the magnets' places at t_k+1
        S.gw_in.set(self._gw_u)
        S.guideway.do_step(t, h)
        o = S.gw_out.get()
        nm = self.nm
        a = self._r_start
        if cubic:
            acc, jerk = hermite_derivatives(a[:nm], a[nm:], o[self._go_r], o[self._go_rd], h)
        else:
            acc = jerk = np.zeros(nm)
        return o, acc, jerk

    def _car_step(self, k, t, h, c, vrate: bool, acc, jerk):
        """Car ``k``'s step: the surface of :meth:`_guideway_step`, the voltage of its
        controller's outputs ``c`` at t_k along their rate (held without one); its outputs
        read at t_k+1. Returns its inputs."""
        S = self.sys
        sl = slice(3 * k, 3 * k + 3)
        nm = self.nm
        a = self._r_start
        cu = self._car_u[k]
        cu[self._ci_r], cu[self._ci_rd], cu[self._ci_v] = a[:nm][sl], a[nm:][sl], c[self._ko_v]
        cu[self._ci_vr] = c[self._ko_vr] if vrate else 0.0
        cu[self._ci_acc], cu[self._ci_jerk] = acc[sl], jerk[sl]
        S.car_in[k].set(cu)
        S.cars[k].do_step(t, h)
        self._take_car_outputs(k, S.car_out[k].get())
        return cu

    def _take_guideway_step(self, o):
        """Accept the guideway's outputs ``o`` at t_k+1 (the start of the next step's cubic)."""
        nm = self.nm
        self._r_start[:nm], self._r_start[nm:] = o[self._go_r], o[self._go_rd]
        self._take_guideway_outputs(o)

    def _advance(self, t, h):
        S = self.sys
        o, acc, jerk = self._guideway_step(t, h, self.rates)
        vrate = S.has_vrate and self.rates
        for k in range(self.nc):
            # the controller: its inputs at t_k, its voltage there, its step
            S.ctrl_in[k].set(self._ctrl_y[k])
            c = S.ctrl_out[k].get()
            S.ctrls[k].do_step(t, h)
            cu = self._car_step(k, t, h, c, vrate, acc, jerk)
            # the voltage the car has reached at t_k+1 (the controller's is read next step)
            self.v[3 * k:3 * k + 3] = cu[self._ci_v] + h * cu[self._ci_vr]
        self._take_guideway_step(o)


class Iterative(Master):
    name = "iterative"
    order = 2
    default_step = 0.010
    options = {"tolerance": 1e-6, "max_iterations": 10}
    #: largest scaled change of the interface signals in the last iteration of any step
    max_final_change = 0.0

    def __init__(self, system, h, **kw):
        super().__init__(system, h, **kw)
        self._require_fmu_state("repeats steps", "use another method")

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
        gw_u = np.empty_like(self._gw_u)
        for part, values in zip(self._gi, (s["pos"], s["F"], f_sl)):
            gw_u[part] = values
        S.gw_in.set(gw_u)
        if rates:
            acc, jerk = hermite_derivatives(s["r"], s["rd"], self.r, self.rd, h)
        else:
            acc = jerk = np.zeros(self.nm)
        gap, gapd, cur = self._co[:3]
        for k in range(self.nc):
            sl = slice(3 * k, 3 * k + 3)
            v_sl = (self.v[sl] - s["v"][sl]) / h if rates else np.zeros(3)
            cu = np.empty_like(self._car_u[k])
            cu[self._ci_r], cu[self._ci_rd], cu[self._ci_v] = s["r"][sl], s["rd"][sl], s["v"][sl]
            cu[self._ci_vr], cu[self._ci_acc], cu[self._ci_jerk] = v_sl, acc[sl], jerk[sl]
            S.car_in[k].set(cu)
            # the controller's gap rate is the slope of its gap input: the secant too
            g_sl = (self.gap[sl] - s["gap"][sl]) / h if rates else s["gapd"][sl]
            y = np.zeros(self._co_len)              # as the car's outputs, for ctrl_src
            y[gap], y[gapd], y[cur] = s["gap"][sl], g_sl, s["cur"][sl]
            S.ctrl_in[k].set(y[S.ctrl_src])


class Multirate(Master):
    name = "multirate"
    order = 1
    default_step = 0.0005
    options = {"controller_period": 0.0}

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
        # the sample phase from the time the execution gives (t = k h)
        if int(round(t / self.h)) % self._ctrl_sample_every == 0:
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
            self._take_car_outputs(k, S.car_out[k].get())


class StepReport:
    """What an algorithm's ``try_step`` reports (scipy ``OdeSolver.step`` style).

    Attributes
    ----------
    accepted : bool
        False: the step was rolled back (every FMU and the signal store are at its start).
    error : float
        The scaled error estimate (<= 1: within the tolerances; inf: an unstable step);
        0 for a method without an estimate.
    order : int
        The order in h of the error estimate (what the step controller's exponent uses).
    """

    __slots__ = ("accepted", "error", "order")

    def __init__(self, accepted: bool, error: float = 0.0, order: int = 2):
        self.accepted, self.error, self.order = accepted, error, order


class Controlled(GaussSeidel):
    """Gauss-seidel with an error estimate, rollback and known events (the default method).

    Each step is gauss-seidel's exchange with one reorder: after the car's step its outputs
    at t_k+1 go to its controller and the controller's voltage at t_k+1 is read at once
    (gauss-seidel does the same set and get at the start of the next step, so the FMI calls
    and, at a fixed step, the numbers are gauss-seidel's). Then the interface values at t_k+1
    are known before the step is accepted, and the estimate compares them with what the
    FMUs were given over the step (the inputs extrapolated from t_k)::

        voltage  v(t_k+1)  - (v_k + h v'_k)        (v'_k = 0: a controller without rates)
        force    F(t_k+1)  - (F_k + h F'_k)
        gap      z(t_k+1)  - (z_k + h z'_k)        (the controller's gap input)

    each scaled by ``atol * nominal + rtol * |deviation from nominal|`` (nominal: R i_0,
    F_0, z_0); the error is the largest over magnets and signals. A defect is O(h^2) for a
    line along an exact rate and O(h) for a held voltage; the order is reported with it.

    Before a step every FMU's state is saved (fmi2GetFMUstate); a step with error > 1, or
    whose gaps leave (0, 2 z_0) (an unstable coupling), is rolled back (fmi2SetFMUstate and
    the store restored) and retried smaller by the execution's step controller.
    Known events: :meth:`next_event` is the next time a magnet (its position output moves at
    the train speed) crosses a girder support or joint of the configuration.
    """

    name = "controlled"
    order = 2
    default_step = 0.002            # the first step; the controller takes it from there
    variable_step = True
    options = {"rtol": 0.03, "atol": 0.003, "min_step": 1e-5, "max_step": 0.05}

    def __init__(self, system, h, *, rtol: float = 0.03, atol: float = 0.003,
                 min_step: float = 1e-5, max_step: float = 0.05, **kw):
        super().__init__(system, h, **kw)
        self._require_fmu_state("rolls back rejected steps", "use --step H (a fixed step)")
        self.rtol, self.atol = float(rtol), float(atol)
        self.min_step, self.max_step = float(min_step), float(max_step)
        self.n_rejected = 0
        self.n_state_saves = 0
        self.n_state_restores = 0
        self._saved = None
        self._c = [None] * self.nc                  # each controller's outputs at t_k
        sc = system.sc
        self._V = sc.V
        if sc.line.rigid:
            self._supports = np.zeros(0)
        else:
            n_sup = sc.line.n_girders * sc.girder.n_spans + 1
            self._supports = np.arange(n_sup) * sc.girder.span_m
        # the scales of the estimate: the absolute part (atol of the nominal current, force
        # and gap) and the nominal values the relative part measures the deviation from
        self._L0 = float(np.max(sc.op.L0))
        self._abs = self.atol * np.concatenate([self.i0, self.F0, np.full(self.nm, self.z0)])
        self._nom = np.concatenate([self.i0, self.F0, np.full(self.nm, self.z0)])
        self._store = [self._gw_u, self.r, self.rd, self.mid, self.gap, self.gapd, self.cur,
                       self.v, self.vr, self._hpa]

    def initialize(self):
        super().initialize()
        S = self.sys
        for k in range(self.nc):
            S.ctrl_in[k].set(self._ctrl_y[k])
            self._c[k] = S.ctrl_out[k].get()

    def next_event(self, t):
        if not self._supports.size:
            return math.inf
        # time to the next support ahead of every magnet (positions at t, speed V). The step
        # ends EVENT_LEAD s before the magnet reaches it: the surface rate read at the step's
        # end is then the slope before the kink (at the kink itself it would be the slope
        # after it, wrong for the cubic of the step that arrives), and the next step crosses
        # the kink over V * EVENT_LEAD (3 um at 110 km/h) only
        dt = (self._supports[None, :] - self.pos[:, None]) / self._V
        ahead = dt[dt > 2.0 * self.EVENT_LEAD]
        return t + float(ahead.min()) - self.EVENT_LEAD if ahead.size else math.inf

    #: how long before a magnet reaches a support the step ends [s]
    EVENT_LEAD = 1e-7

    def try_step(self, t, h, *, force: bool = False, reject: bool = False) -> StepReport:
        """One step from ``t`` of size ``h`` [s], accepted or rolled back (see the class
        docstring). ``force=True`` accepts it whatever its error (the smallest step: the
        execution's gap check then reports a contact); ``reject=True`` rolls it back
        whatever its error (to test the rollback)."""
        S = self.sys
        nm, nc = self.nm, self.nc
        insts = S.instances
        if self._saved is None:
            self._saved = [i.get_state() for i in insts]
            self.n_state_saves += len(insts)
        start = [a.copy() for a in self._store]
        start_a = self._r_start.copy()
        start_y = list(self._ctrl_y)
        c0 = self._c
        # the extrapolations the FMUs are given over the step
        v_lin = np.concatenate([c[self._ko_v] for c in c0])
        vrate = S.has_vrate and self.rates
        vr0 = np.concatenate([c[self._ko_vr] for c in c0]) if vrate else np.zeros(nm)
        pred = np.concatenate([v_lin + h * vr0, self.F + h * self.Fr, self.gap + h * self.gapd])
        # (pred's parts: voltage, force, gap)
        o, acc, jerk = self._guideway_step(t, h, True)
        c1 = [None] * nc
        for k in range(nc):
            S.ctrls[k].do_step(t, h)
            self._car_step(k, t, h, c0[k], vrate, acc, jerk)
            # the car's outputs at t_k+1 to its controller, its voltage there read at once
            S.ctrl_in[k].set(self._ctrl_y[k])
            c1[k] = S.ctrl_out[k].get()
        v1 = np.concatenate([c[self._ko_v] for c in c1])
        # the voltage's defect as the current error it drives through the coil over the step
        # (L0 di' = dv: a defect growing over the step to dv integrates to about h dv / (2 L0))
        d_i = np.abs(v1 - pred[:nm]) * (0.5 * h / self._L0)
        d_f = np.abs(self.F - pred[nm:2 * nm])
        d_z = np.abs(self.gap - pred[2 * nm:])
        scale = self._abs + self.rtol * np.abs(np.concatenate([self.cur, self.F, self.gap])
                                               - self._nom)
        ratio = np.concatenate([d_i, d_f, d_z]) / scale
        err = float(ratio.max())
        self.last_ratio = ratio
        # the current's measure is h times a defect: O(h^3) along a voltage rate, O(h^2) for a
        # held voltage; the force's and gap's O(h^2)
        order = (2 if not vrate else 3) if int(ratio.argmax()) < nm else 2
        g = self.gap
        if not (g.min() > 0.0 and g.max() < 2.0 * self.z0) or not math.isfinite(err):
            err = math.inf
        if (err <= 1.0 or force) and not reject:
            for inst, s in zip(insts, self._saved):
                inst.free_state(s)
            self._saved = None
            self._take_guideway_step(o)
            self._c = c1
            for k in range(nc):
                self._take_voltages(k, c1[k])
            self.n_steps += 1
            return StepReport(True, err, order)
        # rollback: every FMU to its saved state, the store to the step's start
        for inst, s in zip(insts, self._saved):
            inst.set_state(s)
        self.n_state_restores += len(insts)
        for dst, src in zip(self._store, start):
            dst[...] = src
        self._r_start[:] = start_a
        self._ctrl_y = start_y
        self.n_rejected += 1
        return StepReport(False, err, order)

    def release(self):
        """Free a state still saved (a run that stops between a rejection and its retry)."""
        if self._saved is not None:
            for inst, s in zip(self.sys.instances, self._saved):
                try:
                    inst.free_state(s)
                except Exception:       # a failed FMU may refuse; nothing is lost
                    pass
            self._saved = None


#: the master algorithms by name (scipy's ``METHODS``): each declares its options and its
#: default step (``docs/orchestrator.md``)
ALGORITHMS = {"jacobi": Jacobi, "gauss-seidel": GaussSeidel, "iterative": Iterative,
              "multirate": Multirate, "controlled": Controlled}

#: default communication step of each fixed-step method [s]: the largest below which every step
#: meets the accuracy bounds on the baseline (docs/orchestrator.md, tests/test_master.py); the
#: controlled method's is its first step
DEFAULT_STEP = {name: cls.default_step for name, cls in ALGORITHMS.items()}
#: the method of ``run`` without ``--step``
DEFAULT_METHOD = "controlled"
#: the method of ``run --step H`` without ``--method``
DEFAULT_FIXED_METHOD = "gauss-seidel"


def make_master(method: str, system, h: float | None = None, **kw) -> Master:
    """The master ``method`` (one of :data:`ALGORITHMS`) at step ``h`` (default: the method's).

    ``kw``: ``rates``, ``progress`` and the method's own :attr:`Master.options`; an option
    the method does not take is ignored with a warning (scipy's ``solve_ivp`` does the same).
    """
    check_choice("cosim.method", method, tuple(ALGORITHMS))
    cls = ALGORITHMS[method]
    common = {"rates", "progress"}
    extra = sorted(k for k in kw if k not in common and k not in cls.options)
    if extra:
        warnings.warn(f"the {method} method takes no option {', '.join(extra)}; ignored",
                      stacklevel=2)
        for k in extra:
            kw.pop(k)
    return cls(system, h or cls.default_step, **kw)
