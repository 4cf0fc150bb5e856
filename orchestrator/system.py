"""The co-simulated system: instances of the three FMUs for a scenario, and their connections.

Roles: one ``guideway``, per car k a ``car{k}`` (vehicle) and a ``ctrl{k}`` (controller).
Connections are resolved once, before the loop, into port groups (one FMI call each):

=====================================  =========================================
from                                   to
=====================================  =========================================
car{k}.position_j                      guideway.position_{3(k-1)+j}
guideway.surface_m, surface_rate_m     car{k}.surface_j, surface_rate_j
car{k}.airgap_j, airgap_rate_j,        ctrl{k}.airgap_j, airgap_rate_j, current_j
current_j                              (those the controller declares)
ctrl{k}.voltage_j [, voltage_rate_j]   car{k}.voltage_j [, voltage_rate_j]
car{k}.force_j, force_rate_j           guideway.force_m, force_rate_m
=====================================  =========================================

The components never know each other: every connection lives here, in the master's side.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from maglev.errors import ConfigError

N_MAG = 3
CONTRACT_INPUTS = [f"{p}_{j}" for p in ("airgap", "airgap_rate", "current") for j in (1, 2, 3)]
CONTRACT_OUTPUTS = [f"voltage_{j}" for j in (1, 2, 3)]


def _j(fmt):
    return [fmt.format(j=j) for j in (1, 2, 3)]


class CosimSystem:
    """Instances and port groups of one run.

    Parameters
    ----------
    sc : maglev.scenario.Scenario
    fmus : dict or None
        ``{"vehicle": path, "guideway": path, "controller": path, "pid": path}`` (the LQG
        and the PID controller FMUs); None runs the plain-Python components in process (the
        same models without FMI, for direct tests).
    controller_fmu : path, optional
        A foreign controller FMU for every car (the contract of docs/fmus.md §8); default: the one of
        the scenario's ``controller.kind`` (the LQG, the PID or a controller FMU's path).
    controller_parameters : dict, optional
        Its parameters by name (``[controller.parameters]`` of the configuration).
    """

    def __init__(self, sc, fmus: dict | None = None, controller_fmu=None,
                 controller_parameters: dict | None = None):
        from maglev.components import component_parameters
        self.sc = sc
        self.nc = nc = sc.train.n_cars
        self.nm = nm = N_MAG * nc
        self.ns = ns = sc.line.n_girders * sc.girder.n_spans
        params = component_parameters(sc)
        self.notes: list[str] = []
        kind = sc.controller_kind
        if controller_fmu is not None:          # an explicit foreign FMU wins over the kind
            kind = "fmu"
            params["controller"] = [dict(controller_parameters or {}) for _ in range(nc)]
        elif kind == "fmu":
            controller_fmu = sc.config["controller"]["kind"]
        self.controller_kind = kind
        if fmus is None and kind != "fmu":
            from maglev.components import (ControllerComponent, GuidewayComponent,
                                           PIDControllerComponent, VehicleComponent)
            from .instances import ComponentInstance
            ccls = PIDControllerComponent if kind == "pid" else ControllerComponent
            self.guideway = ComponentInstance(GuidewayComponent(params["guideway"]), "guideway")
            self.cars = [ComponentInstance(VehicleComponent(p), f"car{k+1}")
                         for k, p in enumerate(params["vehicle"])]
            self.ctrls = [ComponentInstance(ccls(p), f"ctrl{k+1}")
                          for k, p in enumerate(params["controller"])]
        else:
            from maglev import interrupt
            from .instances import FMUInstance, check_fmu_file, extracted
            ctrl_key = "pid" if kind == "pid" else "controller"
            files = {k: fmus[k] for k in ("guideway", "vehicle")}
            files["controller"] = controller_fmu if kind == "fmu" else fmus[ctrl_key]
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
        m = range(1, nm + 1)
        self.gw_pos = gw.port_group([f"position_{i}" for i in m])
        self.gw_out = gw.port_group([f"surface_{i}" for i in m] + [f"surface_rate_{i}" for i in m]
                                    + [f"midspan_{i}" for i in range(1, ns + 1)])
        self.gw_force = gw.port_group([f"force_{i}" for i in m] + [f"force_rate_{i}" for i in m])
        self.car_pos = [c.port_group(_j("position_{j}")) for c in self.cars]
        self.car_surf = [c.port_group(_j("surface_{j}") + _j("surface_rate_{j}")) for c in self.cars]
        self.car_out = [c.port_group(_j("airgap_{j}") + _j("airgap_rate_{j}") + _j("current_{j}")
                                     + _j("force_{j}")
                                     + ["heave", "pitch", "heave_accel", "pitch_accel"])
                        for c in self.cars]
        self.car_frate = [c.port_group(_j("force_rate_{j}")) for c in self.cars]
        # all the inputs and outputs of an FMU in one group each (the per-step transfers)
        self.gw_in = gw.port_group([f"position_{i}" for i in m] + [f"force_{i}" for i in m]
                                   + [f"force_rate_{i}" for i in m])
        self.car_all = [c.port_group(list(self.car_out[0].names) + _j("force_rate_{j}")
                                     + _j("position_{j}")) for c in self.cars]
        # the controller: the contract's inputs it declares, its voltages, its rates if any
        c0 = self.ctrls[0]
        outs = set(c0.output_names)
        missing_out = [n for n in CONTRACT_OUTPUTS if n not in outs]
        if missing_out:
            src = f" {c0.path}" if getattr(c0, "path", None) else ""
            raise ConfigError(f"controller FMU{src} lacks the output(s) {', '.join(missing_out)} "
                              f"of the controller contract")
        ins = set(c0.input_names)
        self.ctrl_inputs = [n for n in CONTRACT_INPUTS if n in ins]
        unconnected = [n for n in CONTRACT_INPUTS if n not in ins]
        if unconnected:
            self.notes.append(f"the controller declares no input {', '.join(unconnected)}: "
                              f"not connected")
        extra = sorted(ins - set(CONTRACT_INPUTS))
        if extra:
            self.notes.append(f"controller input(s) {', '.join(extra)} are not part of the contract "
                              f"and stay at their start values")
        self.has_vrate = all(f"voltage_rate_{j}" in outs for j in (1, 2, 3))
        vout = CONTRACT_OUTPUTS + (_j("voltage_rate_{j}") if self.has_vrate else [])
        self.ctrl_out = [c.port_group(vout) for c in self.ctrls]
        self.ctrl_v = [c.port_group(CONTRACT_OUTPUTS) for c in self.ctrls]   # voltages only
        self.ctrl_in = [c.port_group(self.ctrl_inputs) for c in self.ctrls]
        # what the controller's inputs take from the vehicle outputs (airgap, rate, current)
        names = self.car_out[0].names
        self.ctrl_src = np.array([names.index(n) for n in self.ctrl_inputs], dtype=int)
        self.car_volt = [c.port_group(_j("voltage_{j}") + _j("voltage_rate_{j}")) for c in self.cars]
        self.car_in = [c.port_group(list(self.car_surf[0].names) + list(self.car_volt[0].names)
                                    + _j("surface_accel_{j}") + _j("surface_jerk_{j}"))
                       for c in self.cars]

    def terminate(self):
        for inst in self.instances:
            try:
                inst.terminate()
            except Exception:       # a failed FMU may refuse; nothing left to save
                pass
