"""Master algorithms: co-simulation of the train, its controllers and the guideway, at fixed
steps (``jacobi``, ``gauss-seidel``, ...) or error-controlled ones (``loop``, ``controlled``).

Every method works on a :class:`~orchestrator.cosim.system.CosimSystem` and follows the stepper
contract of scipy.integrate: ``Master(system, h, ...)``, ``initialize()``, then ``try_step(t,
h)``, one step of any size reported with a :class:`StepReport`; ``status`` ("running",
"finished", "failed"), the counters of :attr:`Master.COUNTERS` and ``stats()``, ``state()`` /
``restore()``, ``release()`` (the contract, declared on :class:`Master`). The execution
(:class:`~orchestrator.cosim.execution.Execution`, through ``run(t_end)``, which returns a
:class:`~maglev.results.RunResult`) drives every method so: it owns the clock (a fixed
step's time is ``k * h`` with an integer step count ``k``), checks the gaps after each
accepted step and handles the failures. ``step()`` is ``try_step(k h, h)`` and the gap
check, for the analyses that step a master outside an execution.

The signals' positions in the transfer vectors (one per FMU and direction) come from the
system's layouts (:mod:`orchestrator.cosim.connections`); nothing here names a port.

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
    the step controller are the execution's (:mod:`orchestrator.cosim.execution`).
``rates = False`` (any method) holds the voltages and forces constant over the step and the
surface along its rate at t_k (the classic zero-order-hold coupling), first order whatever the
iteration.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from maglev.components.discretisation import hermite_derivatives
from maglev.errors import ParameterError, check_choice, gap_error
from maglev.results import RunResult

from .instances import check_values
from .recorder import SignalStore


class Master:
    """Base of the master algorithms (see the module docstring).

    The contract between a master and what drives it (the execution, the pilot, the stability
    analysis) is declared here, as scipy's ``OdeSolver`` declares its own:

    - :attr:`COUNTERS`: what every master counts, each an attribute set to 0 here and the key
      it has in :meth:`stats` (the run's ``info`` and ``summary.json``); :meth:`stats` gives
      them in one dict with the FMI call count and the method's :attr:`FIGURES`;
    - :attr:`options`: the method's own options and their defaults (``make_master`` refuses
      another, and a value out of :attr:`OPTION_RANGES`, naming it); :attr:`COMMON_OPTIONS`
      are every method's;
    - :meth:`state` / :meth:`restore`: the master's own state between two steps (the signal
      store and what a step starts from, :attr:`STATE`), which the rollback of a rejected
      step (``controlled``; ``loop`` writes the store only on acceptance) and the stability
      analysis save and set back; :meth:`state_fixed` names the
      entries that are no dynamic state (the magnets' positions);
    - :meth:`release`: free what a run that stops early leaves (saved FMU states); the
      execution calls it whatever the outcome.
    """

    name = ""
    order = 1
    #: the options this method takes (``make_master`` keyword -> default) and their config keys
    options: dict = {}
    #: the options every method takes (keyword -> default): ``rates`` (the exchanged rates as
    #: the inputs' slopes), ``progress`` (a progress bar), ``gap_check`` (the gap check after
    #: each step, :meth:`check_gaps`; off for a linearised model, whose absolute gap is no
    #: limit: the stability analysis)
    COMMON_OPTIONS = {"rates": True, "progress": False, "gap_check": True}
    #: the allowed range of each numeric option, ``(low, high, low_inclusive)``
    OPTION_RANGES = {"tolerance": (0.0, math.inf, True), "max_iterations": (1, 1000, True),
                     "controller_period": (0.0, math.inf, True),
                     "rtol": (0.0, math.inf, False), "atol": (0.0, math.inf, False),
                     "min_step": (0.0, math.inf, False), "max_step": (0.0, math.inf, False)}
    #: the counters of every master: attribute -> its key in :meth:`stats`. Accepted steps;
    #: iterations and the steps that hit the cap (iterative); rejected steps, FMU states
    #: saved and restored (controlled, loop); re-steps of a car beyond the first (loop, a
    #: nonlinear FMU), perturbed steps that measured the Jacobians, accepted steps above the
    #: tolerance (loop without rollback)
    COUNTERS = {"n_steps": "n_steps", "n_iterations": "iterations",
                "n_cap_hits": "iteration_cap_hits", "n_rejected": "rejected_steps",
                "n_state_saves": "fmu_state_saves", "n_state_restores": "fmu_state_restores",
                "n_loop_iterations": "loop_iterations", "n_probes": "jacobian_probes",
                "n_over_tolerance": "steps_over_tolerance"}
    #: the method's other figures in :meth:`stats` (attribute -> key; None where not measured)
    FIGURES = {"max_final_change": "max_final_change"}
    #: the attributes of :meth:`state`: float arrays (written in place: the signal store and
    #: the views of its parts, ``position``, ``force``, ``force_rate``, ``heave``..., stay
    #: valid) and lists of arrays (each rebound, never written in place, so a saved list keeps
    #: its values); in this order the coordinates of the stability analysis' map (one order:
    #: the same radii). The signals are named as their ports (connections.SIGNALS)
    STATE = ("_ctrl_y", "_gw_u", "_hpa", "current", "airgap", "airgap_rate", "midspan",
             "surface", "surface_rate", "voltage", "voltage_rate")
    #: default communication step [s] (the initial step of a variable-step method)
    default_step = 0.006
    #: whether the execution chooses the step (from the error estimate of ``try_step``)
    variable_step = False
    #: the coupling whose loop pilot bounds the step (orchestrator/cosim/pilot.py), or None, and
    #: the pilot's peak-gap error (``cosim.loop_rtol``'s default)
    pilot_method = None
    pilot_rtol = 0.0
    #: the iteration cap (the iterative method's option; 1 for the others)
    max_iterations = 1
    max_final_change = None

    def __init__(self, system, h: float, *, rates: bool = True, progress: bool = False,
                 gap_check: bool = True):
        if not (h > 0 and math.isfinite(h)):
            raise ParameterError(f"cosim.step_s = {h!r} must be > 0")
        self.sys = system
        self.h = float(h)
        self.rates = rates
        self.progress = progress
        self.gap_check = bool(gap_check)
        self.k = 0
        for counter in self.COUNTERS:
            setattr(self, counter, 0)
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
        # one array whose parts are position, force and force_rate; each car's inputs one array
        # [surface, its rate, voltage, its slope, the surface's second and third derivatives]
        z = np.zeros
        # the positions of every signal in the transfer vectors, from the system's layouts
        # (orchestrator.cosim.connections): guideway inputs gi and outputs go, car inputs ci and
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
        self.position, self.force, self.force_rate = (self._gw_u[part] for part in self._gi)
        self.surface, self.surface_rate, self.midspan = z(nm), z(nm), z(ns)
        self.airgap, self.airgap_rate, self.current = z(nm), z(nm), z(nm)
        self.voltage, self.voltage_rate = self.v0.copy(), z(nm)
        self._hpa = z((nc, 4))             # heave, pitch, their accelerations, of every car
        self.heave, self.pitch = self._hpa[:, 0], self._hpa[:, 1]
        self.heave_accel, self.pitch_accel = self._hpa[:, 2], self._hpa[:, 3]
        # each car's inputs, a row of one array (the loop method sets them for all cars at once)
        self._CU = z((nc, len(ci)))
        self._car_u = list(self._CU)
        self._ctrl_y = [None] * nc         # each controller's inputs (from its car's outputs)
        # what the observers read: the same arrays, written in place by the exchange
        self.signals = SignalStore(position=self.position, airgap=self.airgap,
                                   airgap_rate=self.airgap_rate, current=self.current,
                                   voltage=self.voltage, force=self.force, midspan=self.midspan,
                                   motion=self._hpa, z0=self.z0, i0=self.i0, v0=self.v0)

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
            self.position[3 * k:3 * k + 3] = S.car_pos[k].get()
        S.gw_pos.set(self.position)
        self._take_guideway_outputs(S.gw_out.get())
        for k in range(self.nc):
            sl = slice(3 * k, 3 * k + 3)
            S.car_surf[k].set(np.concatenate([self.surface[sl], self.surface_rate[sl]]))
            S.ctrl_in[k].set(S.car_out[k].get()[S.ctrl_src])
            c = S.ctrl_out[k].get()
            S.car_volt[k].set(np.concatenate([c[self._ko_v], np.zeros(3)]))
            self._take_car_outputs(k, S.car_out[k].get())
            self._take_voltages(k, c)
        S.gw_force.set(np.concatenate([self.force, self.force_rate]))

    def _take_guideway_outputs(self, o):
        self.surface[:] = o[self._go_r]
        self.surface_rate[:] = o[self._go_rd]
        self.midspan[:] = o[self._go_mid]

    def _take_car_outputs(self, k, y):
        sl = slice(3 * k, 3 * k + 3)
        gap, gapd, cur, F, motion, Fr, pos = self._co
        self.airgap[sl], self.airgap_rate[sl] = y[gap], y[gapd]
        self.current[sl], self.force[sl] = y[cur], y[F]
        self._hpa[k] = y[motion]
        self.force_rate[sl] = y[Fr] if self.rates else 0.0
        self.position[sl] = y[pos]
        self._ctrl_y[k] = y[self.sys.ctrl_src]

    def _take_voltages(self, k, c):
        sl = slice(3 * k, 3 * k + 3)
        self.voltage[sl] = c[self._ko_v]
        self.voltage_rate[sl] = c[self._ko_vr] if (self.sys.has_vrate and self.rates) else 0.0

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
            cu[self._ci_r], cu[self._ci_rd] = self.surface[sl], self.surface_rate[sl]
            cu[self._ci_v], cu[self._ci_vr] = self.voltage[sl], self.voltage_rate[sl]
            cu[self._ci_acc] = cu[self._ci_jerk] = 0.0
            S.car_in[k].set(cu)

    def _step_all(self, t, h):
        for inst in self.sys.instances:
            inst.do_step(t, h)

    def _advance(self, t, h):
        raise NotImplementedError

    # -- the contract ---------------------------------------------------------------------
    def state(self, into: dict | None = None) -> dict:
        """The master's own state between two steps: a copy of every attribute of
        :attr:`STATE` and the step count ``k`` of :meth:`step` (name -> value).

        ``into``: a state from an earlier call, whose arrays are overwritten (no allocation:
        the controlled methods save their start at every step). The instances' states are
        not part of it (``get_state`` of each, saved by who rolls them back)."""
        if into is None:
            into = {}
            for name in self.STATE:
                v = getattr(self, name)
                into[name] = list(v) if isinstance(v, list) else v.copy()
        else:
            for name in self.STATE:
                v = getattr(self, name)
                if isinstance(v, list):
                    into[name] = list(v)
                else:
                    np.copyto(into[name], v)
        into["k"] = self.k
        return into

    def restore(self, state: dict) -> None:
        """Set the master back to ``state`` (from :meth:`state`): the arrays in place, the
        lists and ``k`` rebound; ``status`` is "running" again."""
        for name in self.STATE:
            v = state[name]
            if isinstance(v, list):
                setattr(self, name, list(v))
            else:
                getattr(self, name)[...] = v
        self.k = state["k"]
        self.status = "running"

    def state_fixed(self) -> dict:
        """The entries of :meth:`state`'s arrays that are no dynamic state (name -> boolean
        mask): the magnets' positions in the guideway's inputs, which move at the train speed
        whatever the coupling (the stability analysis perturbs the rest)."""
        mask = np.zeros(self._gw_u.size, dtype=bool)
        mask[self._gi[0]] = True
        return {"_gw_u": mask}

    def stats(self) -> dict:
        """The run's figures in one dict (the keys of :attr:`COUNTERS` and :attr:`FIGURES`,
        and ``fmu_calls``: every FMI call of every instance)."""
        out = {key: getattr(self, attr) for attr, key in self.COUNTERS.items()}
        out["fmu_calls"] = sum(i.calls for i in self.sys.instances)
        out.update({key: getattr(self, attr) for attr, key in self.FIGURES.items()})
        return out

    def release(self) -> None:
        """Free what a run that stops early leaves behind (nothing for a method that saves
        no state; the execution calls it whatever the outcome)."""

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
        (the execution calls it after every accepted step); nothing with ``gap_check`` off."""
        if not self.gap_check:
            return
        g = self.airgap
        if g.min() > 0.0 and g.max() < 2.0 * self.z0:
            return
        dz = g - self.z0
        m = int(np.argmax(np.abs(dz)))
        if abs(dz[m]) >= self.z0:
            car, mag = divmod(m, 3)
            raise gap_error(mag + 1, t, self.position[m], dz[m], car=car + 1)

    def run(self, t_end: float) -> RunResult:
        """Step to ``t_end`` with :class:`~orchestrator.cosim.execution.Execution` (which owns the
        clock, the recorder and the failure handling); see there."""
        from .execution import Execution
        return Execution(self, t_end, progress=self.progress).run()

    # -- the algorithm's side of the execution ------------------------------------------
    def try_step(self, t: float, h: float, **kw) -> "StepReport":
        """One communication step from ``t`` [s] of size ``h`` [s]: every algorithm's one
        entry point, called by the execution (which owns the clock, the gap check and the
        failure handling). A fixed-step method always accepts the step (it has no error
        estimate); a failing FMU raises :class:`~orchestrator.cosim.instances.StepError`."""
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
    STATE = Master.STATE[:3] + ("_r_start",) + Master.STATE[3:]

    def initialize(self):
        super().initialize()
        # the surface and its rate at t_k
        self._r_start = np.concatenate([self.surface, self.surface_rate])

    def _guideway_step(self, t, h, cubic: bool, force_offset=None):
        """The guideway's step and outputs; the surface under every magnet over the step as
        the cubic through its values and rates at t_k and t_k+1 (Hermite, ``cubic``; else a
        line): ``r0 + d0 tau + acc tau^2 / 2 + jerk tau^3 / 6``. ``force_offset`` [N] is
        added to every force over the step. Returns ``(o, acc, jerk)``."""
        S = self.sys
        # the forces at t_k along their rates, the positions at t_k (which it moves at the
        # train speed), so its outputs are at the magnets' places at t_k+1
        if force_offset is None:
            S.gw_in.set(self._gw_u)
        else:
            u = self._gw_u.copy()
            u[self._gi[1]] += force_offset
            S.gw_in.set(u)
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
            self.voltage[3 * k:3 * k + 3] = cu[self._ci_v] + h * cu[self._ci_vr]
        self._take_guideway_step(o)


class Iterative(Master):
    name = "iterative"
    order = 2
    # the largest 1 ms step meeting max-gap error < 1 % and DMF error < 0.5 % on the
    # baseline at the calibrated defaults (6 ms: 1.17 %, 5 ms: 0.75 %, 4 ms: 0.50 %); it was
    # 10 ms (0.87 %) with the softer pre-calibration preset
    default_step = 0.005
    options = {"tolerance": 1e-6, "max_iterations": 10}
    #: largest scaled change of the interface signals in the last iteration of any step
    max_final_change = 0.0

    def __init__(self, system, h, *, tolerance: float = 1e-6, max_iterations: int = 10, **kw):
        super().__init__(system, h, **kw)
        self.tolerance = tolerance
        self.max_iterations = int(max_iterations)
        self._require_fmu_state("repeats steps", "use another method")

    def _scaled(self):
        z0, F0, v0 = self.z0, self.F0, self.v0
        tau = 0.1                     # rates are scaled by nominal value / 0.1 s
        return np.concatenate([self.surface / z0, self.surface_rate * tau / z0, self.airgap / z0,
                               self.force / F0, self.voltage / v0])

    def _advance(self, t, h):
        S = self.sys
        insts = S.instances
        states = [i.get_state() for i in insts]
        start = {k: getattr(self, k).copy()
                 for k in ("position", "surface", "surface_rate", "force", "voltage", "airgap",
                           "airgap_rate", "current")}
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
        f_sl = (self.force - s["force"]) / h if rates else np.zeros(self.nm)
        gw_u = np.empty_like(self._gw_u)
        for part, values in zip(self._gi, (s["position"], s["force"], f_sl)):
            gw_u[part] = values
        S.gw_in.set(gw_u)
        if rates:
            acc, jerk = hermite_derivatives(s["surface"], s["surface_rate"], self.surface,
                                            self.surface_rate, h)
        else:
            acc = jerk = np.zeros(self.nm)
        gap, gapd, cur = self._co[:3]
        for k in range(self.nc):
            sl = slice(3 * k, 3 * k + 3)
            v_sl = (self.voltage[sl] - s["voltage"][sl]) / h if rates else np.zeros(3)
            cu = np.empty_like(self._car_u[k])
            cu[self._ci_r], cu[self._ci_rd] = s["surface"][sl], s["surface_rate"][sl]
            cu[self._ci_v] = s["voltage"][sl]
            cu[self._ci_vr], cu[self._ci_acc], cu[self._ci_jerk] = v_sl, acc[sl], jerk[sl]
            S.car_in[k].set(cu)
            # the controller's gap rate is the slope of its gap input: the secant too
            g_sl = (self.airgap[sl] - s["airgap"][sl]) / h if rates else s["airgap_rate"][sl]
            y = np.zeros(self._co_len)              # as the car's outputs, for ctrl_src
            y[gap], y[gapd], y[cur] = s["airgap"][sl], g_sl, s["current"][sl]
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
                self.voltage[3 * k:3 * k + 3] = c
            self.voltage_rate[:] = 0.0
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
    pilot_method = "gauss-seidel"
    pilot_rtol = 0.004
    options = {"rtol": 0.03, "atol": 0.003, "min_step": 1e-5, "max_step": 0.05}

    def __init__(self, system, h, *, rtol: float = 0.03, atol: float = 0.003,
                 min_step: float = 1e-5, max_step: float = 0.05, **kw):
        super().__init__(system, h, **kw)
        self._require_fmu_state("rolls back rejected steps", "use --step H (a fixed step)")
        self._setup_control(rtol, atol, min_step, max_step)

    def _setup_control(self, rtol, atol, min_step, max_step):
        """The step control's settings, counters, the supports (the events) and the scales of
        the estimate (shared with :class:`LoopCoupled`)."""
        self.rtol, self.atol = float(rtol), float(atol)
        self.min_step, self.max_step = float(min_step), float(max_step)
        self._saved = None
        self._c = [None] * self.nc                  # each controller's outputs at t_k
        sc = self.sys.sc
        self._V = sc.V
        if sc.line.rigid:
            self._supports = np.zeros(0)
        else:
            # the piers and inner supports of every girder (a girder table's mixed spans)
            self._supports = sc.line.support_positions()
        # the scales of the estimate: the absolute part (atol of the nominal current, force
        # and gap) and the nominal values the relative part measures the deviation from
        self._L0 = float(np.max(sc.op.L0))
        self._abs = self.atol * np.concatenate([self.i0, self.F0, np.full(self.nm, self.z0)])
        self._nom = np.concatenate([self.i0, self.F0, np.full(self.nm, self.z0)])
        # the instances whose states a step saves (all; the loop method's without a
        # controller that cannot save its own)
        self._saving = self.sys.instances
        # the master's state at a step's start (Master.state), overwritten at every step
        self._start = None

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
        dt = (self._supports[None, :] - self.position[:, None]) / self._V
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
        self._save_start(insts)
        c0 = self._c
        # the extrapolations the FMUs are given over the step
        v_lin = np.concatenate([c[self._ko_v] for c in c0])
        vrate = S.has_vrate and self.rates
        vr0 = np.concatenate([c[self._ko_vr] for c in c0]) if vrate else np.zeros(nm)
        pred = np.concatenate([v_lin + h * vr0, self.force + h * self.force_rate,
                               self.airgap + h * self.airgap_rate])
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
        d_f = np.abs(self.force - pred[nm:2 * nm])
        d_z = np.abs(self.airgap - pred[2 * nm:])
        scale = self._abs + self.rtol * np.abs(
            np.concatenate([self.current, self.force, self.airgap]) - self._nom)
        ratio = np.concatenate([d_i, d_f, d_z]) / scale
        err = float(ratio.max())
        self.last_ratio = ratio
        # the current's measure is h times a defect: O(h^3) along a voltage rate, O(h^2) for a
        # held voltage; the force's and gap's O(h^2)
        order = (2 if not vrate else 3) if int(ratio.argmax()) < nm else 2
        g = self.airgap
        if not (g.min() > 0.0 and g.max() < 2.0 * self.z0) or not math.isfinite(err):
            err = math.inf
        if (err <= 1.0 or force) and not reject:
            self._accept(insts, o, c1)
            return StepReport(True, err, order)
        self._roll_back(insts)
        return StepReport(False, err, order)

    def _accept(self, insts, o, c1):
        """Accept the step: free the saved states, take the guideway's outputs ``o`` and the
        controllers' outputs ``c1`` at t_k+1."""
        for inst, s in zip(insts, self._saved):
            inst.free_state(s)
        self._saved = None
        self._take_guideway_step(o)
        self._c = c1
        for k in range(self.nc):
            self._take_voltages(k, c1[k])
        self.n_steps += 1

    STATE = GaussSeidel.STATE + ("_c",)

    def _save_start(self, insts):
        """Save the states of ``insts`` (once per step: a retry reuses them) and the master's
        at the step's start (:meth:`state`, into the buffers of the previous step's)."""
        if self._saved is None:
            self._saved = [i.get_state() for i in insts]
            self.n_state_saves += len(insts)
        self._start = self.state(self._start)

    def _roll_back(self, insts):
        """Every FMU of ``insts`` to its saved state, the master to the step's start."""
        for inst, s in zip(insts, self._saved):
            inst.set_state(s)
        self.n_state_restores += len(insts)
        self.restore(self._start)
        self.n_rejected += 1

    def release(self):
        """Free a state still saved (a run that stops between a rejection and its retry)."""
        if self._saved is not None:
            for inst, s in zip(self._saving, self._saved):
                try:
                    inst.free_state(s)
                except Exception:       # a failed FMU may refuse; nothing is lost
                    pass
            self._saved = None



class LoopCoupled(Controlled):
    """The levitation loops solved at every step's end (``loop``): each car and its
    controller coupled through their probed interface Jacobians, with Hermite-consistent
    input slopes.

    Every FMU takes an input with a paired rate as a straight line over the step. Within a
    car's levitation loop (vehicle <-> controller) the two lines are the unknowns: the car's
    voltage slope ``s_v`` and the controller's gap slope ``s_g``. For each, the line is chosen
    with the integral of the Hermite cubic through the consistent values and rates at both
    ends of the step::

        s = (u_1 - u_0) / h + (u'_0 - u'_1) / 6

    where ``u_0, u'_0`` are the consistent values at t_k (the previous step's) and ``u_1,
    u'_1`` the values the FMUs reach at t_k+1 with those slopes. For a linear car and
    controller the end values are affine in the slopes (and the controller's outputs, with
    direct feedthrough, in the inputs set at t_k+1)::

        y_1 = y_g + J (s_v - s_v,g)                  car: gap, gap rate, current
        c_1 = c_g + K (s_g - s_g,g) + F (y_1 - y_g)  controller: voltage, voltage rate

    so one step with guessed slopes (the rates at t_k, gauss-seidel's), a 6x6 solve per car
    and one more step from the saved state (fmi2SetFMUstate) with the solved slopes give the
    consistent end values; the loop is then exact up to the shape of its inputs over the step
    (a line instead of the cubic). ``J``, ``K`` and ``F`` are probed per car and step size
    (perturbed steps from the saved state, set-and-read for ``F``) and cached: the components
    are linear time-invariant, so they are the same at every step of that size. With the
    nonlinear magnet (or any FMU whose sensitivities change) the solve is repeated with the
    same Jacobians (quasi-Newton) until the slopes are consistent to ``LOOP_TOL`` of the
    tolerance (at most ``MAX_LOOP_ITERATIONS`` re-steps; what is left enters the estimate).

    The cars are solved together: every car's guess steps, then one stacked residual and
    solve (the cars' inverses as one ``(nc, 6, 6)`` array), the re-steps (per car, of the cars
    still above the tolerance), the estimate and the store over all cars at once; the store
    is written only when the step is accepted. For a controller declared linear
    (``ControllerSpec.linear`` of :mod:`maglev.control.registry`: the LQG, the PID) the end
    outputs after a re-step are computed by the second line above instead of read; with a
    linear car too the re-step's residual (rounding) is not evaluated (``CHECK_EXACT_LOOP``).

    The guideway takes the forces along their rates at t_k and gives the surface under the
    magnets as the Hermite cubic over the step, as in gauss-seidel; the impulse that its
    extrapolated forces missed (against the Hermite cubic of the forces) is added to the next
    step's forces.

    Estimate (scaled as :class:`Controlled`'s): the force defect ``|F_1 - F_0 - h F'_0|``
    (the guideway's input), and per loop the distance of the solved line's end from the
    consistent end value, ``h |u'_0 - u'_1| / 6`` (the cubic's curvature that the line does
    not follow: the difference from the secant coupling, which ends on ``u_1``) for the gap
    and, as the current error it drives through the coil, ``h |v'_0 - v'_1| / 6 * h / (2
    L_0)`` for the voltage (a controller without voltage rates has the secant, whose shape
    error the loop pilot bounds). Order 2 (force, gap), 3 (current).

    A controller FMU that cannot save its state (``canGetAndSetFMUstate = false``) is
    stepped once per step: the car first with the guessed voltage slope (its state saved),
    then the controller with the gap slope from the car's end values, then the car's loop
    solved with the controller's slope fixed and the car re-stepped. Such a system cannot be
    rolled back, so no step is rejected: the step controller works from an estimate
    multiplied by ``NO_ROLLBACK_SAFETY`` (steps at a fraction of the tolerance), and steps
    whose estimate exceeded the tolerance are counted (``n_over_tolerance``).
    """

    name = "loop"
    order = 2
    default_step = 0.004
    variable_step = True
    options = {"rtol": 0.1, "atol": 0.01, "min_step": 1e-5, "max_step": 0.05}
    #: the levitation loop's pilot (orchestrator/cosim/pilot.py) runs this method's own exchange
    pilot_method = "loop"
    #: half of controlled's: the pilot sees the loop on rigid track, and the girders add to
    #: its error (one car on the baseline line: -0.49 % at 0.004, -0.17 % at 0.002). It is
    #: what bounds the baseline's step (7.2 ms, 1414 steps; off: 1297) and what keeps the
    #: 2-span max gap within 0.5 % (-0.37 %; 0.004: -0.61 %; 20 km/h at 0.008: -0.57 %):
    #: benchmarks/bounds.py, docs/orchestrator.md "Which bound costs what"
    pilot_rtol = 0.002
    #: the slopes are solved again until their residual is below this fraction of the estimate's scale
    LOOP_TOL = 0.05
    MAX_LOOP_ITERATIONS = 3
    #: evaluate the residual after the re-step also when the car and the controller are
    #: linear (it is then rounding: a check of the method, not needed to step)
    CHECK_EXACT_LOOP = False
    NO_ROLLBACK_SAFETY = 2.0
    STATE = Controlled.STATE + ("_impulse",)

    def __init__(self, system, h, **kw):
        # the cars and the guideway must save their state; a controller may not
        Master.__init__(self, system, h, **{k: v for k, v in kw.items()
                                            if k not in self.options})
        for inst in [system.guideway, *system.cars]:
            if not getattr(inst, "can_get_and_set_state", True):
                raise ParameterError(f"--method {self.name} re-steps the cars from saved states, "
                                     f"but {Path(inst.path).name} ({inst.name}) declares "
                                     f"canGetAndSetFMUstate = false")
        o = {**self.options, **{k: v for k, v in kw.items() if k in self.options}}
        self._setup_control(o["rtol"], o["atol"], o["min_step"], o["max_step"])
        #: the largest step the roughness allows: the surface under a magnet over a step is
        #: the cubic through its ends, which must follow the shortest roughness wavelength
        #: (maglev.roughness.WAVELENGTH_MIN_M, read now) in WAVELENGTH_STEPS steps
        self.roughness_step = self.roughness_step_bound(system.sc)
        #: and the girders: their slowest mode must take GIRDER_STEPS steps a period (see
        #: there: what the bound guards is mostly the DMF's sampling of the midspan peak)
        self.girder_step = self.girder_step_bound(system.sc)
        self.max_step = max(min(self.max_step, self.roughness_step, self.girder_step),
                            self.min_step)
        #: the largest residual of the solved slopes after a car's last re-step, as a fraction
        #: of the estimate's scale (rounding for linear FMUs; the nonlinear magnet's remainder)
        self.max_loop_residual = 0.0
        self.ctrl_stateful = all(getattr(c, "can_get_and_set_state", True) for c in system.ctrls)
        self._rollback = self.ctrl_stateful
        # the state-saving instances: all of them, or (a controller that cannot save its
        # state, so no step is ever rolled back) the cars alone, which the loop re-steps
        self._saving = system.instances if self.ctrl_stateful else list(system.cars)
        nc = self.nc
        self._i_car = [1 + k for k in range(nc)] if self.ctrl_stateful else list(range(nc))
        self._i_ctrl = [1 + nc + k for k in range(nc)] if self.ctrl_stateful else [None] * nc
        #: whether a re-stepped controller's end outputs come from its probed sensitivities
        #: (a shipped controller declared linear, maglev.control.registry) instead of a read
        self._ctrl_linear = bool(getattr(system, "ctrl_linear", False)) and self.ctrl_stateful
        #: and whether the car is linear too (the linearised magnet): then one re-step makes
        #: the loop consistent to rounding by construction, and its residual is not evaluated
        #: (CHECK_EXACT_LOOP: the tests evaluate it, tests/test_loop.py)
        self._loop_exact = (self._ctrl_linear
                            and system.sc.config["vehicle"]["magnet"] == "linear")
        # each car's FMI calls as bound methods, resolved once; the outputs read unchecked
        # and every car's checked at once (instances.check_values) before any is passed on
        self._fns = [(system.car_in[k].set, system.car_out[k].read, system.cars[k].do_step,
                      system.cars[k].set_state, system.ctrl_in[k].set, system.ctrl_out[k].read,
                      system.ctrls[k].do_step, system.ctrls[k].set_state) for k in range(nc)]
        L = system.layouts
        ki = L["ctrl_in"]
        self._ki_g = ki["airgap"] if "airgap" in ki else None
        self._ki_gr = ki["airgap_rate"] if "airgap_rate" in ki else None
        self._jac: dict = {}                # (car, h) -> (J, K) ; car -> F
        self._minv: dict = {}               # (car, h) -> the loop system's inverse
        self._feed: dict = {}
        self._stack: dict = {}              # h -> every car's inverse, [K F] (_stacked)
        # the car outputs' gap, gap rate and current (F's columns) as an index array
        ar = np.arange(self._co_len)
        self._y_sub = np.concatenate([ar[p] for p in self._co[:3]])
        # the flat positions in the cars' outputs (a row per car) of the store's currents,
        # forces and gaps, its gap rates, force rates and positions (magnets in store order)
        rows = ar[None, :] + self._co_len * np.arange(nc)[:, None]
        gap, gapd, cur, force, _, fr, pos = self._co
        self._flat_cfg = np.concatenate([rows[:, cur].ravel(), rows[:, force].ravel(),
                                         rows[:, gap].ravel()])
        self._flat_gapd, self._flat_fr, self._flat_pos = (rows[:, p].ravel()
                                                          for p in (gapd, fr, pos))
        self._cars = list(range(nc))
        self._zeros = np.zeros((nc, 3))
        self._R = np.zeros((nc, 6))         # the cars' slope residuals (voltage, gap)
        self._w_res = np.ones(6)            # their weights (the voltage's set per step)
        self._impulse = np.zeros(self.nm)   # the force impulse the guideway has missed
        self._impulse_h = 0.0               # the step it was missed over [s]
        self._carry = np.zeros(self.nm)

    def jacobians(self, k: int, h: float):
        """``(J, K, F)`` probed for car ``k`` at step ``h`` [s] (None where not probed yet):
        ``J`` (9, 3) the car's gaps, gap rates and currents per voltage slope; ``K`` (6, 3)
        the controller's voltages and voltage rates per gap slope (zeros for a controller
        that cannot save its state); ``F`` (6, 9) the controller outputs' direct feedthrough
        from its gap, gap rate and current inputs."""
        J, K = self._jac.get((k, h), (None, None))
        return J, K, self._feed.get(k)

    # -- probing --------------------------------------------------------------------------
    def _car_outputs(self, y):
        gap, gapd, cur = self._co[:3]
        return np.concatenate([y[gap], y[gapd], y[cur]])

    def _ctrl_outputs(self, c):
        v = c[self._ko_v]
        vr = c[self._ko_vr] if self.sys.has_vrate else np.zeros(3)
        return np.concatenate([v, vr])

    def _step_car(self, k, t, h, cu, s_v):
        S = self.sys
        cu[self._ci_vr] = s_v
        S.car_in[k].set(cu)
        S.cars[k].do_step(t, h)
        return S.car_out[k].get()

    def _step_ctrl(self, k, t, h, u):
        S = self.sys
        S.ctrl_in[k].set(u)
        S.ctrls[k].do_step(t, h)

    def _read_ctrl(self, k, y):
        """The controller's outputs with its inputs set from the car's outputs ``y`` (the
        consistent end values, the rates as measured)."""
        S = self.sys
        S.ctrl_in[k].set(y[S.ctrl_src])
        return S.ctrl_out[k].get()

    def _feedthrough(self, k, y):
        """``F``: the controller outputs' sensitivity to its inputs set after a step (the
        direct feedthrough; set-and-read, no step), probed once per car."""
        F = self._feed.get(k)
        if F is None:
            S = self.sys
            base = self._ctrl_outputs(self._read_ctrl(k, y))
            yc = self._car_outputs(y)
            F = np.zeros((6, yc.size))
            gap, gapd, cur = self._co[:3]
            parts = (gap, gapd, cur)
            scale = (self.z0, 0.1, float(np.max(self.i0)))
            for p, (part, d0) in enumerate(zip(parts, scale)):
                for j in range(3):
                    yp = y.copy()
                    d = 1e-4 * d0
                    idx = np.arange(y.size)[part][j]
                    yp[idx] += d
                    F[:, 3 * p + j] = (self._ctrl_outputs(self._read_ctrl(k, yp)) - base) / d
            S.ctrl_in[k].set(y[S.ctrl_src])
            self._feed[k] = F
        return F

    def _probe(self, k, t, h, cu, s_v0, y_g, u_c, c_g, i_car, i_ctrl):
        """``J`` (car: gap, gap rate, current per voltage slope) and ``K`` (controller:
        voltage, voltage rate per gap slope, at the end inputs ``y_g``), by perturbed steps
        from the saved states; cached per car and step size."""
        key = (k, h)
        got = self._jac.get(key)
        if got is not None:
            return got
        S = self.sys
        car, ctrl = S.cars[k], S.ctrls[k]
        s_car, s_ctrl = self._saved[i_car], (self._saved[i_ctrl] if i_ctrl is not None else None)
        yb = self._car_outputs(y_g)
        dv = 1e-3 * float(np.max(np.abs(self.v0))) / h
        J = np.zeros((9, 3))
        for j in range(3):
            car.set_state(s_car)
            sv = s_v0.copy()
            sv[j] += dv
            J[:, j] = (self._car_outputs(self._step_car(k, t, h, cu, sv)) - yb) / dv
            self.n_probes += 1
        K = np.zeros((6, 3))
        if s_ctrl is not None and self._ki_gr is not None:
            cb = self._ctrl_outputs(c_g)
            dg = 1e-3 * self.z0 / h
            for j in range(3):
                ctrl.set_state(s_ctrl)
                u = u_c.copy()
                u[self._ki_gr] = u[self._ki_gr] + dg * np.eye(3)[j]
                self._step_ctrl(k, t, h, u)
                K[:, j] = (self._ctrl_outputs(self._read_ctrl(k, y_g)) - cb) / dg
                self.n_probes += 1
        self.n_state_restores += 3 * (2 if s_ctrl is not None else 1)
        self._jac[key] = (J, K)
        return J, K

    def _solver(self, k, h, vrate, t, cu, s_vg, y_g, u_c, c_g, i_car, i_ctrl):
        """The inverse of the loop's linear system for car ``k`` at step ``h`` (probed and
        cached per car and step size): the slopes' correction is ``Minv @ r``, ``r`` the
        residual of the Hermite-consistent slopes (voltage, then gap with a controller that
        can save its state; voltage alone otherwise)."""
        Minv = self._minv.get((k, h))
        if Minv is None:
            F = self._feedthrough(k, y_g)
            J, K = self._probe(k, t, h, cu, s_vg, y_g, u_c, c_g, i_car, i_ctrl)
            I3 = np.eye(3)
            # the slopes as functions of the end values: s = P [u_1, u'_1] + b
            Pv = np.hstack([I3 / h, -I3 / 6.0 if vrate else np.zeros((3, 3))])
            Pg = np.hstack([I3 / h, -I3 / 6.0, np.zeros((3, 3))])
            if i_ctrl is None:
                M = I3 - Pv @ F @ J
            else:
                M = np.block([[I3 - Pv @ F @ J, -Pv @ K], [-Pg @ J, I3]])
            Minv = self._minv[(k, h)] = np.linalg.inv(M)
        return Minv

    # -- the step -------------------------------------------------------------------------
    # The per-step work of the master is many operations on arrays of three to twelve numbers,
    # so what costs is their count (about 1 us each), not their size: every car's loop is one
    # stacked array (a row per car, ``(nc, ...)``), so that the operations of a step do not
    # grow with the cars; only the FMI calls are per car (docs/orchestrator.md, "Speed").

    def _slopes_v(self, C, h, BV):
        """The Hermite-consistent voltage slopes of every car (nc, 3) from the controllers'
        end outputs ``C`` (nc, outputs)."""
        if self.sys.has_vrate:
            return C[:, self._ko_v] / h - C[:, self._ko_vr] / 6.0 + BV
        return C[:, self._ko_v] / h + BV

    def _slopes_g(self, Y, h, BG):
        """The Hermite-consistent gap slopes of every car (nc, 3) from its end outputs ``Y``."""
        return Y[:, self._co[0]] / h - Y[:, self._co[1]] / 6.0 + BG

    def _residual_scales(self, h):
        """The scales of the loop's residual (current, gap) at t_k, a row per car, and its
        weights: the residual of the slopes (voltage, gap) is weighted by the current error
        the voltage's drives (h * h / (2 L_0)) and by h for the gap's."""
        nm, nc, rtol = self.nm, self.nc, self.rtol
        s_res = np.concatenate([
            (self._abs[:nm] + rtol * np.abs(self.current - self.i0)).reshape(nc, 3),
            (self._abs[2 * nm:] + rtol * np.abs(self.airgap - self.z0)).reshape(nc, 3)], axis=1)
        w_res = self._w_res
        w_res[:3] = 0.5 * h / self._L0
        return s_res, w_res

    def _loop_stop(self, R, h, w_res, s_res, it, resid, active):
        """The cars of ``active`` whose quasi-Newton re-steps go on after iteration ``it`` (>=
        1), and ``resid``: a car stops when its residual ``R[k]`` (slopes) is within LOOP_TOL
        of its scale, or at the last iteration (its residual then kept in ``resid``, the
        step's worst)."""
        res = (np.abs(R) * h * w_res / s_res).max(axis=1).tolist()
        self.max_loop_residual = max(self.max_loop_residual, max(res[k] for k in active))
        going = [k for k in active if not res[k] <= self.LOOP_TOL]
        if it == self.MAX_LOOP_ITERATIONS:
            for k in going:
                resid = max(resid, res[k])
            return [], resid
        self.n_loop_iterations += len(going)
        return going, resid

    def _stacked(self, h, stateful, t, CU, S_vg, Yg, U_c, Cg):
        """Every car's loop inverse at step ``h`` as one ``(nc, n, n)`` array (probed now for
        a new step size, :meth:`_solver`), and ``[K F]`` ``(nc, 6, 12)`` for a linear
        controller (None otherwise): the stacked operands of one step's solves."""
        got = self._stack.get(h)
        if got is None:
            vrate = self.sys.has_vrate
            for k in range(self.nc):
                i_car, i_ctrl = self._i_car[k], self._i_ctrl[k]
                if stateful:
                    self._solver(k, h, vrate, t, CU[k], S_vg[k], Yg[k], U_c[k], Cg[k],
                                 i_car, i_ctrl)
                else:
                    self._solver(k, h, vrate, t, CU[k], S_vg[k], Yg[k], None, None, i_car, None)
            Minv = np.array([self._minv[(k, h)] for k in range(self.nc)])
            KF = None
            if self._ctrl_linear:
                KF = np.array([np.hstack([self._jac[(k, h)][1], self._feed[k]])
                               for k in range(self.nc)])
            got = self._stack[h] = (Minv, KF)
        return got

    def try_step(self, t, h, *, force: bool = False, reject: bool = False) -> StepReport:
        S = self.sys
        nm, nc = self.nm, self.nc
        insts = self._saving
        self._save_start(insts)
        F_pred = self.force + h * self.force_rate
        # the impulse the guideway missed so far, spread over at least the step it was missed
        # in (never a large force over a short step)
        self._carry = self._impulse / max(h, self._impulse_h)
        o, acc, jerk = self._guideway_step(t, h, True, self._carry)
        vrate = S.has_vrate
        rtol = self.rtol
        gapd = self._co[1]
        k_v, k_vr, ki_gr = self._ko_v, self._ko_vr, self._ki_gr
        # every car's values at t_k, (nc, 3) each: voltage, its rate, gap, its rate (views:
        # the store is written only when the step is accepted, after their last use)
        C0 = np.array(self._c)
        V0 = C0[:, k_v]
        VD0 = C0[:, k_vr] if vrate else self._zeros
        G0 = self.airgap.reshape(nc, 3)
        GD0 = self.airgap_rate.reshape(nc, 3)
        # the cars' inputs: the surface's cubic, the voltage from t_k along the slope s_v
        a = self._r_start
        CU = self._CU
        CU[:, self._ci_r], CU[:, self._ci_rd] = a[:nm].reshape(nc, 3), a[nm:].reshape(nc, 3)
        CU[:, self._ci_v] = V0
        CU[:, self._ci_acc], CU[:, self._ci_jerk] = acc.reshape(nc, 3), jerk.reshape(nc, 3)
        S_vg = VD0.copy() if vrate else np.zeros((nc, 3))
        S_gg = GD0
        CU[:, self._ci_vr] = S_vg
        # Hermite-consistent slopes: s = P y_end + b
        BV = -V0 / h + (VD0 / 6.0 if vrate else 0.0)
        BG = -G0 / h + GD0 / 6.0
        # the controllers' inputs: their car's outputs at t_k, the gap along the slope s_g
        U_c = np.array(self._ctrl_y)
        fns = self._fns
        ctrl_src = S.ctrl_src
        stateful = self.ctrl_stateful
        saved = self._saved
        ys = []
        if stateful:
            if ki_gr is not None:
                U_c[:, ki_gr] = S_gg
            for k in range(nc):
                car_in, car_out, car_step, _, ctrl_in, _, ctrl_step, _ = fns[k]
                ctrl_in(U_c[k])
                ctrl_step(t, h)
                car_in(CU[k])
                car_step(t, h)
                ys.append(car_out())
            Yg = np.array(ys)
            check_values(S.car_out, Yg)
        else:
            # the controller cannot be rolled back: the cars first (guess), each controller
            # once with the gap slope of its car's end, then the cars' loops alone
            for k in range(nc):
                car_in, car_out, car_step = fns[k][:3]
                car_in(CU[k])
                car_step(t, h)
                ys.append(car_out())
            Yg = np.array(ys)
            check_values(S.car_out, Yg)
            if ki_gr is not None:
                U_c[:, ki_gr] = self._slopes_g(Yg, h, BG)
            for k in range(nc):
                fns[k][4](U_c[k])
                fns[k][6](t, h)
        # the controllers' outputs with their inputs at the cars' end values
        X = Yg[:, ctrl_src]
        cs = []
        for k in range(nc):
            fns[k][4](X[k])
            cs.append(fns[k][5]())
        Cg = np.array(cs)
        check_values(S.ctrl_out, Cg)
        Minv, KF = self._stacked(h, stateful, t, CU, S_vg, Yg, U_c, Cg)
        S_v, S_g = S_vg, S_gg
        Y1, C1 = Yg.copy(), Cg.copy()
        R = self._R
        if not stateful:
            R[:, 3:] = 0.0
        resid = 0.0
        active = self._cars
        y_sub = self._y_sub
        s_res = None
        exact = self._loop_exact and not self.CHECK_EXACT_LOOP
        for it in range(self.MAX_LOOP_ITERATIONS + 1):
            if it and exact:
                break               # one re-step is consistent to rounding (_loop_exact)
            R[:, :3] = self._slopes_v(C1, h, BV) - S_v
            if stateful:
                R[:, 3:] = self._slopes_g(Y1, h, BG) - S_g
            if it:
                if s_res is None:
                    s_res, w_res = self._residual_scales(h)
                active, resid = self._loop_stop(R, h, w_res, s_res, it, resid, active)
                if not active:
                    break
            if stateful:
                D = np.matmul(Minv, R[:, :, None])[:, :, 0]
                if len(active) == nc:
                    S_v, S_g = S_v + D[:, :3], S_g + D[:, 3:]
                else:
                    S_v, S_g = S_v.copy(), S_g.copy()
                    S_v[active] += D[active, :3]
                    S_g[active] += D[active, 3:]
                if ki_gr is not None:
                    U_c[:, ki_gr] = S_g
            else:
                D = np.matmul(Minv, R[:, :3, None])[:, :, 0]
                if len(active) == nc:
                    S_v = S_v + D
                else:
                    S_v = S_v.copy()
                    S_v[active] += D[active]
            CU[:, self._ci_vr] = S_v
            for k in active:
                car_in, car_out, car_step, car_set, ctrl_in, _, ctrl_step, ctrl_set = fns[k]
                car_set(saved[self._i_car[k]])
                if stateful:
                    ctrl_set(saved[self._i_ctrl[k]])
                    ctrl_in(U_c[k])
                    ctrl_step(t, h)
                car_in(CU[k])
                car_step(t, h)
                Y1[k] = car_out()
            check_values(S.car_out, Y1)
            self.n_state_restores += (2 if stateful else 1) * len(active)
            if KF is not None:
                # a linear controller: its end outputs from the guess's through the probed
                # sensitivities, c_1 = c_g + K (s_g - s_g,g) + F (y_1 - y_g), exact to
                # rounding; no set-and-read (its inputs are set again before its next step)
                dX = np.concatenate([S_g - S_gg, Y1[:, y_sub] - Yg[:, y_sub]], axis=1)
                dC = np.matmul(KF, dX[:, :, None])[:, :, 0]
                C1 = Cg.copy()
                C1[:, k_v] += dC[:, :3]
                if k_vr is not None:
                    C1[:, k_vr] += dC[:, 3:]
            else:
                X = Y1[:, ctrl_src]
                for k in active:
                    fns[k][4](X[k])
                    C1[k] = fns[k][5]()
                check_values(S.ctrl_out, C1)
        # the estimate: how far the lines end from the consistent end values (gap; the
        # voltage's as the current error it drives); without voltage rates the voltage's line
        # is the secant between consistent values: its shape error is the loop's, which the
        # pilot bounds
        e_gap = (h * np.abs(GD0 - Y1[:, gapd]) / 6.0).ravel()
        if vrate:
            e_cur = (h * np.abs(VD0 - C1[:, k_vr]) / 6.0 * (0.5 * h / self._L0)).ravel()
        else:
            e_cur = np.zeros(nm)
        # the cars' current, force and gap at t_k+1 (magnets in the store's order), taken
        # into the store only when the step is accepted (a rejected step leaves it as it was)
        cfg = Y1.take(self._flat_cfg)
        d_f = np.abs(cfg[nm:2 * nm] - F_pred)
        scale = self._abs + rtol * np.abs(cfg - self._nom)
        ratio = np.concatenate([e_cur, d_f, e_gap]) / scale
        err = float(ratio.max()) + resid
        self.last_ratio = ratio
        order = 3 if int(ratio.argmax()) < nm else 2
        g = cfg[2 * nm:]
        if not (g.min() > 0.0 and g.max() < 2.0 * self.z0) or not math.isfinite(err):
            err = math.inf
        if not self._rollback:
            force, reject = True, False
            if err > 1.0:
                self.n_over_tolerance += 1
            err_report = err * self.NO_ROLLBACK_SAFETY
        else:
            err_report = err
        if (err <= 1.0 or force) and not reject:
            F0, Fr0 = self.force.copy(), self.force_rate.copy()
            self._take_cars(Y1, cfg)
            self._accept_loop(insts, o, C1)
            # the impulse still missing: the Hermite cubic's integral of the forces over the
            # step minus that of the line the guideway was given (carry included)
            got = 0.5 * h * (F0 + self.force) + h * h / 12.0 * (Fr0 - self.force_rate)
            given = h * (F0 + self._carry) + 0.5 * h * h * Fr0
            self._impulse = self._impulse + got - given
            self._impulse_h = h
            return StepReport(True, err_report, order)
        self._roll_back(insts)
        return StepReport(False, err_report, order)

    def _take_cars(self, Y, cfg):
        """Every car's outputs at t_k+1 (``Y``, a row per car; ``cfg`` its currents, forces
        and gaps in the store's order) into the signal store."""
        nm = self.nm
        self.current[:], self.force[:], self.airgap[:] = cfg[:nm], cfg[nm:2 * nm], cfg[2 * nm:]
        self.airgap_rate[:] = Y.take(self._flat_gapd)
        self._hpa[:] = Y[:, self._co[4]]
        self.force_rate[:] = Y.take(self._flat_fr) if self.rates else 0.0
        self.position[:] = Y.take(self._flat_pos)
        self._ctrl_y = list(Y[:, self.sys.ctrl_src])

    def _accept_loop(self, insts, o, C):
        """Accept the step: free the saved states, take the guideway's outputs ``o`` and the
        controllers' outputs ``C`` (a row per car) at t_k+1."""
        for inst, s in zip(insts, self._saved):
            inst.free_state(s)
        self._saved = None
        self._take_guideway_step(o)
        self._c = list(C)
        self.voltage[:] = C[:, self._ko_v].ravel()
        if self.sys.has_vrate and self.rates:
            self.voltage_rate[:] = C[:, self._ko_vr].ravel()
        else:
            self.voltage_rate[:] = 0.0
        self.n_steps += 1

    def _save_start(self, insts):
        """Save the states of ``insts`` (once per step: a retry reuses them). The master's
        own state needs no copy: a step writes the store only when it is accepted."""
        if self._saved is None:
            self._saved = [i.get_state() for i in insts]
            self.n_state_saves += len(insts)

    def _roll_back(self, insts):
        """Every FMU of ``insts`` to its saved state (the store is as the step found it)."""
        for inst, s in zip(insts, self._saved):
            inst.set_state(s)
        self.n_state_restores += len(insts)
        self.n_rejected += 1

    #: steps per shortest roughness wavelength at the train speed (the largest step)
    WAVELENGTH_STEPS = 4.0
    #: steps per period of the girders' slowest mode (the largest step). Measured on 24
    #: girders of 12.5 m (f_1 = 9.0 Hz, tests/test_line.py), worst girder's DMF error: 30
    #: 0.12 % (3019 steps), 20 0.29 %, 15 0.40 % (1856). Of the max DMF's error at 15
    #: (-0.40 %) -0.32 % is the sampling of the midspan peak at the step ends (the reference's
    #: own midspan sampled at the run's times), the coupling's own -0.08 %; the line the forces
    #: take (along their rates, or with the previous step's curvature) moves it by 0.01-0.02 %
    #: (benchmarks/bounds.py, docs/orchestrator.md "Which bound costs what")
    GIRDER_STEPS = 30.0

    @classmethod
    def girder_step_bound(cls, sc) -> float:
        """The largest step [s] the girders allow: ``1 / (GIRDER_STEPS f_1)``, ``f_1`` the
        line's lowest modal frequency (inf on rigid track)."""
        if sc.line.rigid:
            return math.inf
        w = np.asarray(sc.line.omega, dtype=float)
        w = w[w > 0.0]
        return 2.0 * math.pi / (cls.GIRDER_STEPS * float(w.min())) if w.size else math.inf

    @classmethod
    def roughness_step_bound(cls, sc) -> float:
        """The largest step [s] the roughness allows: ``WAVELENGTH_MIN_M / (WAVELENGTH_STEPS
        V)`` (inf without roughness)."""
        from maglev import roughness
        if sc.config["roughness"].get("level") == "none" or sc.V <= 0.0:
            return math.inf
        return roughness.WAVELENGTH_MIN_M / (cls.WAVELENGTH_STEPS * sc.V)


#: the master algorithms by name (scipy's ``METHODS``): each declares its options and its
#: default step (``docs/orchestrator.md``)
ALGORITHMS = {"jacobi": Jacobi, "gauss-seidel": GaussSeidel, "iterative": Iterative,
              "multirate": Multirate, "controlled": Controlled, "loop": LoopCoupled}

#: default communication step of each fixed-step method [s]: the largest below which every step
#: meets the accuracy bounds on the baseline (docs/orchestrator.md, tests/test_master.py); the
#: controlled method's is its first step
DEFAULT_STEP = {name: cls.default_step for name, cls in ALGORITHMS.items()}
#: the method of ``run`` without ``--step``
DEFAULT_METHOD = "loop"
#: the method of ``run --step H`` without ``--method``
DEFAULT_FIXED_METHOD = "gauss-seidel"


def check_option(method: str, name: str, value) -> None:
    """Raise :class:`~maglev.errors.ParameterError` naming option ``name`` of ``method`` if
    ``value`` is out of :attr:`Master.OPTION_RANGES` (or not a number)."""
    rng = Master.OPTION_RANGES.get(name)
    if rng is None:
        return
    lo, hi, closed = rng
    ok = (not isinstance(value, bool) and isinstance(value, (int, float))
          and math.isfinite(value) and (value >= lo if closed else value > lo) and value <= hi)
    if name == "max_iterations" and ok:
        ok = float(value).is_integer()
    if not ok:
        low = "[" if closed else "("
        high = "]" if math.isfinite(hi) else ")"
        kind = "a whole number in" if name == "max_iterations" else "allowed"
        raise ParameterError(f"the {method} method's option {name} = {value!r} is out of "
                             f"range; {kind} {low}{lo:g}, {hi:g}{high}")


def make_master(method: str, system, h: float | None = None, **kw) -> Master:
    """The master ``method`` (one of :data:`ALGORITHMS`) at step ``h`` (default: the method's).

    ``kw``: the options every method takes (:attr:`Master.COMMON_OPTIONS`) and the method's
    own (:attr:`Master.options`), each checked against :attr:`Master.OPTION_RANGES`; an option
    the method does not take raises :class:`~maglev.errors.ParameterError` naming it and the
    ones it takes.
    """
    check_choice("cosim.method", method, tuple(ALGORITHMS))
    cls = ALGORITHMS[method]
    extra = sorted(k for k in kw if k not in Master.COMMON_OPTIONS and k not in cls.options)
    if extra:
        takes = ", ".join(sorted(cls.options)) or "none of its own"
        raise ParameterError(f"the {method} method takes no option {extra[0]}; its options: "
                             f"{takes} (and {', '.join(Master.COMMON_OPTIONS)})")
    for name, value in kw.items():
        check_option(method, name, value)
    return cls(system, h or cls.default_step, **kw)
