"""The one pythonfmu slave of the maglev FMUs: the class decorator :func:`slave` makes a
script's class the FMI 2.0 co-simulation slave of a component of :mod:`maglev.components`.

Each script under ``fmus/`` is a few lines naming its component, with its modelDescription's
description as the class docstring;
this module declares the component's ports as FMI variables (value reference = port index of
:class:`~maglev.components.fmi.FmuAdapter`), routes the FMI calls to the adapter, serialises the
FMU state and completes the modelDescription (units, feedthrough dependencies,
InitialUnknowns: :func:`~maglev.components.fmi.annotate_model_description`).

Why a decorator and not a base class: pythonfmu 0.7's binary finds the slave class by reading
the script's source for a line ``class Name(Fmi2Slave):``; with a script that has no such line
(its class derives from a shared base class, or a factory function builds it) finds no class
(and the second ``fmi2Instantiate`` of the same FMU in one process crashes). So each script
declares ``class Name(Fmi2Slave)`` literally, and :func:`slave` adds the methods to that very
class (nothing between it and ``Fmi2Slave``).

:func:`orchestrator.fmu.build.build_fmus` ships this file in every FMU's ``resources/`` beside the
script and the ``maglev`` package, where pythonfmu's binary puts ``resources/`` first on the
path before it imports the script; the build puts ``fmus/`` there (``Fmi2Slave`` is re-exported
here, so that a script needs two imports).
"""

import abc
import pickle
import sys

from pythonfmu import (Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability,
                       Integer, Real, String)
from pythonfmu.enums import Fmi2Status

from maglev.components.fmi import FmuAdapter, annotate_model_description
from maglev.components.ports import V_DEFAULT, X_END_DEFAULT, X_START_DEFAULT

__all__ = ["Fmi2Slave", "slave", "register_ports"]

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}
_CAUSALITY = {"parameter": Fmi2Causality.parameter, "input": Fmi2Causality.input,
              "output": Fmi2Causality.output}
_VARIABILITY = {"fixed": Fmi2Variability.fixed, "tunable": Fmi2Variability.tunable,
                "continuous": Fmi2Variability.continuous}
_LEVEL = {"warning": Fmi2Status.warning, "error": Fmi2Status.error}

#: the globals of every scope a slave class statement ran in, one entry per run (see slave())
_PINNED = []

#: modelDescription attributes common to the four FMUs
AUTHOR, VERSION, LICENSE = "maglev-cosim", "0.1.0", "MIT"
#: [m] how far the baseline's roughness profile reaches beyond the front magnet's last
#: position (maglev.scenario.build: x_end = line + lead-out + train length + 1 m)
END_MARGIN = 1.0
#: [s] the end of the baseline run that the FMUs' start values make (the last magnet
#: lead_out_m past the last girder, 9.914 s; tests/test_fmus.py checks it against
#: maglev.scenario): a stop of 10 s took the front magnet past the guideway's roughness_end
#: (181.7 m) at 9.946 s, and the guideway refused the step (fmi2Discard)
STOP_TIME = (X_END_DEFAULT - END_MARGIN - X_START_DEFAULT) / V_DEFAULT
#: the default experiment of every FMU: the baseline run, 0 to STOP_TIME, step 1 ms
DEFAULT_EXPERIMENT = dict(start_time=0.0, stop_time=STOP_TIME, step_size=1e-3)


def register_ports(slave, adapter) -> None:
    """Declare the adapter's ports as the FMI variables of ``slave`` (value reference = port
    index); every getter and setter goes through ``adapter``."""
    for vr, p in enumerate(adapter.ports):
        kw = dict(causality=_CAUSALITY[p.causality], variability=_VARIABILITY[p.variability],
                  description=p.description, getter=lambda vr=vr: adapter.get(vr))
        if p.causality != "output":
            kw["setter"] = lambda value, vr=vr: adapter.set(vr, value)
            kw["start"] = p.start
        slave.register_variable(_TYPES[p.type](p.name, **kw))


def slave(component):
    """Class decorator: make the decorated ``class Name(Fmi2Slave)`` the FMI slave of
    ``component``; the class's docstring (its whitespace joined) is the modelDescription's
    ``description``.

    Parameters
    ----------
    component : type
        A :class:`maglev.components.base.Component` subclass; the class must be named
        ``component.MODEL_NAME`` (the FMU's model identifier).

    Returns
    -------
    callable
        The decorator: it adds the FMI methods below to the class itself (no base class in
        between, see the module docstring) and returns it.
    """

    def __init__(self, **kwargs):
        Fmi2Slave.__init__(self, **kwargs)
        a = self._a = FmuAdapter(component, log=self._log)
        register_ports(self, a)
        # the per-step calls straight to the adapter's bound methods (pythonfmu's binary
        # looks them up on the instance at every call): no frame of this module in between
        self.do_step, self.get_real, self.set_real = a.do_step, a.get_many, a.set_many
        self._get_fmu_state, self._set_fmu_state = a.get_state, a.set_state

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._a.start_time = float(start_time)

    def exit_initialization_mode(self):
        try:
            self._a.initialize()
        except Exception as e:
            msg = f"{self.modelName} {self.instance_name}: initialisation failed: {e}"
            self._log(msg, "error")
            raise RuntimeError(msg) from None

    # the class's own per-step calls (the instance binds the adapter's methods over them,
    # see __init__; these serve a caller that looks them up on the class)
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

    def _fmu_state_to_bytes(state):
        return pickle.dumps(state, protocol=4)

    def _fmu_state_from_bytes(data):
        return pickle.loads(data)

    def to_xml(self, model_options=dict()):
        root = Fmi2Slave.to_xml(self, model_options)
        annotate_model_description(root, component)
        return root

    def _log(self, msg, level):
        self.log(msg, _LEVEL.get(level, Fmi2Status.ok))

    members = dict(
        __init__=__init__, author=AUTHOR, version=VERSION, license=LICENSE,
        default_experiment=DefaultExperiment(**DEFAULT_EXPERIMENT),
        setup_experiment=setup_experiment, exit_initialization_mode=exit_initialization_mode,
        do_step=do_step, get_real=get_real, set_real=set_real, _get_fmu_state=_get_fmu_state,
        _set_fmu_state=_set_fmu_state, _fmu_state_to_bytes=staticmethod(_fmu_state_to_bytes),
        _fmu_state_from_bytes=staticmethod(_fmu_state_from_bytes), to_xml=to_xml, _log=_log)

    def decorate(cls):
        if cls.__bases__ != (Fmi2Slave,) or cls.__name__ != component.MODEL_NAME:
            raise TypeError(f"the slave of {component.__name__} must be declared as "
                            f"class {component.MODEL_NAME}(Fmi2Slave)")
        for name, value in members.items():
            setattr(cls, name, value)
        cls.description = " ".join((cls.__doc__ or "").split())
        abc.update_abstractmethods(cls)         # do_step is now defined
        # pythonfmu 0.7's binary, at every fmi2Instantiate, executes the script once more in
        # the module's globals (so runs this decorator) and then releases a reference to those
        # globals that it never took (a Py_DECREF of PyModule_GetDict's borrowed reference):
        # one reference kept per execution makes up for it; without it the script's globals
        # are freed after the first instance and the second fmi2Instantiate crashes
        _PINNED.append(sys._getframe(1).f_globals)
        return cls

    return decorate
