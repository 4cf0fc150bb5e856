"""FMI 2.0 co-simulation slave ``MaglevPIDController``: the PID levitation controller of one car.

A thin pythonfmu wrapper of :class:`maglev.components.PIDControllerComponent`, honouring the
controller contract of ``interfaces.md`` (inputs airgap_j, airgap_rate_j, current_j; outputs
voltage_j, absolute SI values; R i_0 at the nominal point) plus the extra outputs
voltage_rate_j; the law is :mod:`maglev.pid`, the ports, the input model over a step and the
state handling are documented in ``docs/fmus.md``.
Build with ``python -m orchestrator build`` (:func:`orchestrator.build.build_fmus`), which puts
the ``maglev`` package into the FMU's resources: the host needs only Python with numpy, scipy
and python-control.
"""

import os
import pickle
import sys

# Inside the FMU this file sits in resources/ next to the maglev package: put that folder
# first on the path so that the FMU's own copy of maglev is imported (pythonfmu also inserts
# it, but only when the slave is instantiated through the FMI binary).
_HERE = os.path.dirname(os.path.abspath(__file__))
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)

from pythonfmu import (Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave,  # noqa: E402
                       Fmi2Variability, Integer, Real, String)
from pythonfmu.enums import Fmi2Status  # noqa: E402

from maglev.components import FmuAdapter, PIDControllerComponent, annotate_model_description  # noqa: E402

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}
_CAUSALITY = {"parameter": Fmi2Causality.parameter, "input": Fmi2Causality.input,
              "output": Fmi2Causality.output}
_VARIABILITY = {"fixed": Fmi2Variability.fixed, "tunable": Fmi2Variability.tunable,
                "continuous": Fmi2Variability.continuous}
_LEVEL = {"warning": Fmi2Status.warning, "error": Fmi2Status.error}


class MaglevPIDController(Fmi2Slave):
    """PID levitation controller of one car: per magnet a gap loop and a current loop."""

    author = "maglev-cosim"
    version = "0.1.0"
    license = "MIT"
    description = ("PID levitation controller of one maglev car, decentralised per magnet: outer "
                   "gap loop (PID on the gap and gap rate), inner current loop, voltage amplifier "
                   "lag and feed-forward of the nominal voltage R i0; gains kp, kd, ki, kc, "
                   "tau_a tunable. Inputs: air gaps, gap rates, coil currents; outputs: absolute "
                   "coil voltages (R i0 at the nominal point) and their rates. Exact "
                   "discretisation, the gap taken along its rate from when it was set, the "
                   "current held.")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._a = FmuAdapter(PIDControllerComponent, log=self._log)
        _register(self, self._a)
        # the per-step calls go straight to the adapter (one Python frame less per call)
        self.do_step, self.get_real, self.set_real = (self._a.do_step, self._a.get_many,
                                                      self._a.set_many)

    # --- FMI calls --------------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._a.start_time = float(start_time)

    def exit_initialization_mode(self):
        try:
            self._a.initialize()
        except Exception as e:
            msg = f"{self.modelName} {self.instance_name}: initialisation failed: {e}"
            self._log(msg, "error")
            raise RuntimeError(msg) from None

    def do_step(self, current_time, step_size):
        return self._a.do_step(current_time, step_size)

    def get_real(self, vrs):
        return self._a.get_many(vrs)

    def set_real(self, vrs, values):
        self._a.set_many(vrs, values)

    def _get_fmu_state(self):
        return self._a.get_state()

    def _set_fmu_state(self, state):
        self._a.set_state(state)

    @staticmethod
    def _fmu_state_to_bytes(state):
        return pickle.dumps(state, protocol=4)

    @staticmethod
    def _fmu_state_from_bytes(data):
        return pickle.loads(data)

    def to_xml(self, model_options=dict()):
        root = super().to_xml(model_options)
        annotate_model_description(root, PIDControllerComponent)
        return root

    def _log(self, msg, level):
        self.log(msg, _LEVEL.get(level, Fmi2Status.ok))


def _register(slave, adapter):
    """Declare the adapter's ports as FMI variables (value reference = port index)."""
    for vr, p in enumerate(adapter.ports):
        kw = dict(causality=_CAUSALITY[p.causality], variability=_VARIABILITY[p.variability],
                  description=p.description,
                  getter=lambda vr=vr: adapter.get(vr))
        if p.causality != "output":
            kw["setter"] = lambda value, vr=vr: adapter.set(vr, value)
            kw["start"] = p.start
        slave.register_variable(_TYPES[p.type](p.name, **kw))
