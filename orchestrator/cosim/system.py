"""The co-simulated system: instances of the three FMUs for a scenario, and their connections.

Roles: one ``guideway``, per car k a ``car{k}`` (vehicle) and a ``ctrl{k}`` (controller). The
connections are data (:mod:`orchestrator.cosim.connections`): the run's list (``connections``, the
one the SSP export writes) and, from the same table, one transfer vector per instance and
direction (``layouts``: the variable names and each signal's slice), resolved once, before
the loop, into port groups (one FMI call each). The controller's part follows what it
declares: the contract's inputs it has (the others unconnected, with a note), its voltages
and, when it has all three, their rates.

The components never know each other: every connection lives here, in the master's side.
"""

from __future__ import annotations


import numpy as np

from maglev.control import registry as controllers
from maglev.errors import ConfigError

from .connections import (CAR, CONTRACT_INPUTS, CONTRACT_OUTPUTS, CTRL, GUIDEWAY, N_MAG,
                          connections, controller_ports, instance_name, layout)

__all__ = ["CosimSystem", "CONTRACT_INPUTS", "CONTRACT_OUTPUTS", "N_MAG"]


class CosimSystem:
    """Instances and port groups of one run.

    Parameters
    ----------
    sc : maglev.scenario.Scenario
    fmus : dict or None
        The built FMUs by key (:func:`orchestrator.fmu.build.fmu_paths`: ``"vehicle"``,
        ``"guideway"`` and each shipped controller's ``fmu_key``, :mod:`maglev.control.registry`);
        None runs the plain-Python components in process (the same models without FMI, for
        direct tests).
    controller_fmu : path, optional
        A foreign controller FMU for every car (the contract of docs/fmus.md §8); default: the one of
        the scenario's ``controller.kind`` (a shipped controller's or a controller FMU's path).
    controller_parameters : dict, optional
        Its parameters by name (``[controller.parameters]`` of the configuration).
    """

    def __init__(self, sc, fmus: dict | None = None, controller_fmu=None,
                 controller_parameters: dict | None = None):
        from maglev.components import component_parameters
        self.sc = sc
        self.nc = nc = sc.train.n_cars
        self.nm = N_MAG * nc
        self.ns = sc.line.n_spans_total
        params = component_parameters(sc)
        self.notes: list[str] = []
        kind = sc.controller_kind
        if controller_fmu is not None:          # an explicit foreign FMU wins over the kind
            kind = "fmu"
            params["controller"] = [dict(controller_parameters or {}) for _ in range(nc)]
        elif kind == "fmu":
            controller_fmu = sc.config["controller"]["kind"]
        self.controller_kind = kind
        #: whether every controller is a shipped one declared linear time-invariant in its
        #: inputs (:attr:`maglev.control.registry.ControllerSpec.linear`); never a foreign FMU
        self.ctrl_linear = kind != "fmu" and controllers.get(kind).linear
        if fmus is None and kind != "fmu":
            from maglev.components import GuidewayComponent, VehicleComponent
            from .instances import ComponentInstance
            ccls = controllers.get(kind).component_class()
            self.guideway = ComponentInstance(GuidewayComponent(params["guideway"]), "guideway")
            self.cars = [ComponentInstance(VehicleComponent(p), f"car{k+1}")
                         for k, p in enumerate(params["vehicle"])]
            self.ctrls = [ComponentInstance(ccls(p), f"ctrl{k+1}")
                          for k, p in enumerate(params["controller"])]
        else:
            from maglev import interrupt
            from .instances import FMUInstance, check_fmu_file, extracted
            files = {k: fmus[k] for k in ("guideway", "vehicle")}
            files["controller"] = (controller_fmu if kind == "fmu"
                                   else fmus[controllers.get(kind).fmu_key])
            what = {k: f"{k} FMU" for k in files}
            if kind == "fmu":
                what["controller"] = "--controller FMU"
            md = {k: check_fmu_file(v, what=what[k]) for k, v in files.items()}
            unz = {k: extracted(v) for k, v in files.items()}
            loaded = []

            def load(kind, name, p):
                # an interrupt is acted upon between two loads (never inside an FMU's call)
                interrupt.check()
                inst = FMUInstance(files[kind], name, p, unzipdir=unz[kind], md=md[kind],
                                   what=what[kind])
                loaded.append(inst)
                return inst

            try:
                self.guideway = load("guideway", "guideway", params["guideway"])
                self.cars = [load("vehicle", f"car{k+1}", p) for k, p in enumerate(params["vehicle"])]
                self.ctrls = [load("controller", f"ctrl{k+1}", p)
                              for k, p in enumerate(params["controller"])]
                interrupt.check()
            except BaseException:
                for inst in loaded:
                    try:
                        inst.terminate()
                    except Exception:   # a failed instance may refuse; it is left alone
                        pass
                raise
        self._connect()

    @property
    def instances(self):
        return [self.guideway, *self.cars, *self.ctrls]

    def _connect(self):
        nm, ns = self.nm, self.ns
        gw = self.guideway
        # the controller: the contract's inputs it declares, its voltages, its rates if any
        c0 = self.ctrls[0]
        outs = set(c0.output_names)
        missing_out = [n for n in CONTRACT_OUTPUTS if n not in outs]
        if missing_out:
            src = f" {c0.path}" if getattr(c0, "path", None) else ""
            raise ConfigError(f"controller FMU{src} lacks the output(s) {', '.join(missing_out)} "
                              f"of the controller contract")
        ins = set(c0.input_names)
        self.ctrl_inputs, ctrl_outputs = controller_ports(ins, outs)
        unconnected = [n for n in CONTRACT_INPUTS if n not in ins]
        if unconnected:
            self.notes.append(f"the controller declares no input {', '.join(unconnected)}: "
                              f"not connected")
        extra = sorted(ins - set(CONTRACT_INPUTS))
        if extra:
            self.notes.append(f"controller input(s) {', '.join(extra)} are not part of the contract "
                              f"and stay at their start values")
        #: the run's connections (from_instance, from_variable, to_instance, to_variable)
        self.connections = connections(self.nc, controller_ports=self.ctrl_inputs + ctrl_outputs)
        #: every instance's transfer vectors (names, and the slice of each signal)
        L = self.layouts = {
            "gw_in": layout(GUIDEWAY, "in", n_magnets=nm),
            "gw_out": layout(GUIDEWAY, "out", n_magnets=nm, n_spans=ns),
            "car_in": layout(CAR, "in"),
            "car_out": layout(CAR, "out"),
            "ctrl_in": layout(CTRL, "in", declared=self.ctrl_inputs),
            "ctrl_out": layout(CTRL, "out", declared=ctrl_outputs),
        }
        #: whether the controller gives its voltages' rates (the LQG and the PID do)
        self.has_vrate = "voltage_rate" in L["ctrl_out"]
        # all the inputs and outputs of an FMU in one group each (the per-step transfers);
        # the guideway's inputs with its unused ports too (see _every_input)
        self.gw_in = _every_input(gw, L["gw_in"].names)
        self.gw_out = gw.port_group(L["gw_out"].names)
        self.car_in = [c.port_group(L["car_in"].names) for c in self.cars]
        self.car_out = [c.port_group(L["car_out"].names) for c in self.cars]
        self.ctrl_in = [c.port_group(L["ctrl_in"].names) for c in self.ctrls]
        self.ctrl_out = [c.port_group(L["ctrl_out"].names) for c in self.ctrls]
        # parts of them, for the initialisation in data-flow order and the multirate sample
        self.gw_pos = gw.port_group(L["gw_in"].of("position"))
        self.gw_force = gw.port_group(L["gw_in"].of("force", "force_rate"))
        self.car_pos = [c.port_group(L["car_out"].of("position")) for c in self.cars]
        self.car_surf = [c.port_group(L["car_in"].of("surface", "surface_rate")) for c in self.cars]
        self.car_volt = [c.port_group(L["car_in"].of("voltage", "voltage_rate")) for c in self.cars]
        self.ctrl_v = [c.port_group(L["ctrl_out"].of("voltage")) for c in self.ctrls]
        # what the controller's inputs take from its car's outputs (positions in car_out), as
        # the list connects them
        src = {c.to_variable: c.from_variable for c in self.connections
               if c.to_instance == instance_name(CTRL, 1)}
        names = L["car_out"].names
        self.ctrl_src = np.array([names.index(src[n]) for n in L["ctrl_in"].names], dtype=int)

    def terminate(self):
        for inst in self.instances:
            try:
                inst.terminate()
            except Exception:       # a failed FMU may refuse; nothing left to save
                pass


def _every_input(inst, names):
    """A port group of ``names`` that sets every input of ``inst`` in each call.

    The guideway has 12 magnet ports and a run uses 3 per car: setting only the used ones
    would make it take a partial set (each input moving on from when it was set), which
    costs it a Taylor update per input; setting all of them, the unused ones at their start
    values (no force, the position of an unused port, which never moves), is one copy.
    ``names`` keep their order in ``set``; ``get`` gives them back likewise.
    """
    from .instances import PortGroup

    every = list(inst.input_names)
    if list(names) == every or not set(names) <= set(every):
        return inst.port_group(names)
    full = inst.port_group(every)
    buf = np.array([_start(inst, n) for n in every], dtype=float)
    at = np.array([every.index(n) for n in names], dtype=np.intp)
    put, take = full.set, full.get

    def setter(values):
        buf[at] = values
        put(buf)

    def getter():
        return take()[at]

    return PortGroup(inst, names, setter, getter)


def _start(inst, name) -> float:
    """The start value of input ``name`` of an FMU or an in-process component."""
    comp = getattr(inst, "comp", None)
    if comp is not None:
        return float(comp.INPUTS[comp.input_index[name]].start)
    start = inst.vars[name].start
    return float(start) if start not in (None, "") else 0.0
