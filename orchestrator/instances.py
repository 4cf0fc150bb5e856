"""Instances the master steps: an FMU loaded with fmpy, or a component in process.

Both offer the same small interface, so that the master algorithms can be tested directly on
the plain-Python components (no build) and run unchanged on real FMUs:

``port_group(names) -> PortGroup``
    Resolve variable names to value references once; ``group.set(values)`` and
    ``group.get() -> array`` then transfer all of them in one FMI call.
``do_step(t, h)``, ``get_state()``, ``set_state(s)``, ``free_state(s)``, ``terminate()``
    ``do_step`` raises :class:`StepError` naming the instance, the time and the cause.
``calls``
    Number of FMI calls made (the benchmark reports it).

:class:`FMUInstance` calls the FMI C functions that fmpy loaded (``fmi2SetReal`` and friends)
with value-reference arrays and value buffers built once, so a transfer costs one C call.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from maglev.errors import ConfigError, SimulationError


class StepError(SimulationError):
    """An instance failed a step (FMU error status or a component exception)."""

    def __init__(self, instance: str, t: float, cause: str):
        super().__init__(f"instance {instance!r} failed at t = {t:.6g} s: {cause}")
        self.instance, self.t, self.cause = instance, t, cause


class PortGroup:
    """A fixed list of Real variables of one instance, transferred in one call."""

    def __init__(self, inst, names, setter, getter):
        self.inst = inst
        self.names = tuple(names)
        self.n = len(self.names)
        self._set, self._get = setter, getter
        if self.n:                      # the hot path: no extra frame per transfer
            self.set, self.get = setter, getter

    def set(self, values):
        """Set the group's variables to ``values`` (one FMI call)."""

    def get(self) -> np.ndarray:
        """The group's values (one FMI call)."""
        return np.zeros(0)


# --------------------------------------------------------------------------------------------
class FMUInstance:
    """One instance of an FMU 2.0 for co-simulation, loaded with fmpy.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    name : str
        Instance name (used in messages).
    parameters : dict
        Start values by variable name (Real, Integer, Boolean, String), set before
        initialisation; a name the FMU does not declare as a parameter is refused.
    unzipdir : str, optional
        An already extracted copy (several instances of one FMU share it).
    """

    def __init__(self, path, name: str, parameters: dict | None = None, *, unzipdir=None,
                 start_time: float = 0.0, logger=None):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        self.name = name
        self.path = str(path)
        self.md = read_model_description(self.path)
        if self.md.coSimulation is None:
            raise ConfigError(f"{path}: not a co-simulation FMU")
        self.unzipdir = unzipdir or extract(self.path)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=name)
        self.calls = 0
        self.last_log = ""
        self.failed = False
        self.fmu.instantiate(loggingOn=True, callbacks=self._callbacks())
        self.fmu.setupExperiment(startTime=start_time)
        try:
            self._apply_parameters(parameters or {})
        except ConfigError:             # refused before the FMU saw it: safe to free
            self.fmu.freeInstance()
            raise
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.calls += 4
        f = self.fmu._functions
        self._c_set = f["fmi2SetReal"]
        self._c_get = f["fmi2GetReal"]
        self._c_step = f["fmi2DoStep"]
        self._comp = self.fmu.component

    def _callbacks(self):
        """FMI callbacks whose logger keeps the FMU's last warning or error for the messages."""
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

        def logger(component, instance_name, status, category, message):
            if status >= 1:                       # warning and worse
                self.last_log = " ".join(message.decode("utf-8", "replace").split())

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._cb = cb                             # the FMU keeps a pointer: keep it alive
        return cb

    @property
    def input_names(self):
        return [v.name for v in self.md.modelVariables if v.causality == "input"]

    @property
    def output_names(self):
        return [v.name for v in self.md.modelVariables if v.causality == "output"]

    @property
    def parameter_names(self):
        return [v.name for v in self.md.modelVariables if v.causality == "parameter"]

    def _apply_parameters(self, params: dict):
        for key, value in params.items():
            v = self.vars.get(key)
            if v is None or v.causality != "parameter":
                valid = ", ".join(self.parameter_names)
                raise ConfigError(f"{Path(self.path).name} ({self.name}) has no parameter {key!r}; "
                                  f"its parameters: {valid}")
            vr = [v.valueReference]
            if v.type == "Real":
                self.fmu.setReal(vr, [float(value)])
            elif v.type in ("Integer", "Enumeration"):
                self.fmu.setInteger(vr, [int(value)])
            elif v.type == "Boolean":
                self.fmu.setBoolean(vr, [bool(value)])
            elif v.type == "String":
                self.fmu.setString(vr, [str(value)])
            self.calls += 1

    def port_group(self, names) -> PortGroup:
        names = list(names)
        for n in names:
            if n not in self.vars:
                raise ConfigError(f"{Path(self.path).name} ({self.name}) has no variable {n!r}")
        n = len(names)
        vr = (ctypes.c_uint * max(n, 1))(*[self.vars[k].valueReference for k in names])
        buf = np.zeros(max(n, 1))
        ptr = buf.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        comp, c_set, c_get = self._comp, self._c_set, self._c_get

        def setter(values):
            buf[:n] = values
            self.calls += 1
            status = c_set(comp, vr, n, ptr)
            if status > 1:
                self._transfer_failed("fmi2SetReal", names, status)

        def getter():
            self.calls += 1
            status = c_get(comp, vr, n, ptr)
            if status > 1:
                self._transfer_failed("fmi2GetReal", names, status)
            return buf[:n].copy()

        return PortGroup(self, names, setter, getter)

    def do_step(self, t: float, h: float):
        self.calls += 1
        status = self._c_step(self._comp, t, h, 1)
        if status > 1:
            self._note_status(status)
            raise StepError(self.name, t, f"fmi2DoStep returned status {status} "
                            f"({_STATUS.get(status, '?')}){self._last_message()}")

    def _last_message(self):
        # pythonfmu logs the exception text through the logger callback
        return f": {self.last_log}" if self.last_log else ""

    def _transfer_failed(self, function, names, status):
        self._note_status(status)
        raise StepError(self.name, float("nan"), f"{function}({', '.join(names)}) returned "
                        f"{_STATUS.get(status, '?')}{self._last_message()}")

    def _note_status(self, status: int):
        if status >= 3:                 # error or fatal: the instance is unusable
            self.failed = True

    def _call(self, f, *args):
        from fmpy.fmi1 import FMICallException
        self.calls += 1
        try:
            return f(*args)
        except FMICallException as e:
            self._note_status(e.status)
            raise

    def get_state(self):
        return self._call(self.fmu.getFMUstate)

    def set_state(self, s):
        self._call(self.fmu.setFMUstate, s)

    def free_state(self, s):
        self._call(self.fmu.freeFMUstate, s)

    def terminate(self):
        """Terminate and free the instance; an instance that reported an error is left alone.

        FMI allows ``fmi2FreeInstance`` after ``fmi2Error``, but pythonfmu 0.7 releases the
        slave's Python objects when it reports an exception and again in ``fmi2FreeInstance``
        (and ``fmi2Terminate`` would call into the released object): the double release
        corrupts the heap of the process. Leaving a failed instance loaded costs its memory.
        """
        if self.failed:
            return
        try:
            self._call(self.fmu.terminate)
        finally:
            if not self.failed:
                self.fmu.freeInstance()


_STATUS = {2: "discard", 3: "error", 4: "fatal", 5: "pending"}


# --------------------------------------------------------------------------------------------
class ComponentInstance:
    """A :mod:`maglev.components` component driven through the same interface as an FMU."""

    def __init__(self, component, name: str):
        self.comp = component
        self.name = name
        self.calls = 0
        self.vars = set(component.input_names()) | set(component.output_names())

    @property
    def input_names(self):
        return list(self.comp.input_names())

    @property
    def output_names(self):
        return list(self.comp.output_names())

    @property
    def parameter_names(self):
        return list(self.comp.parameter_names())

    def port_group(self, names) -> PortGroup:
        names = list(names)
        c = self.comp
        ins = [c._in_index.get(n) for n in names]
        outs = [c._out_index.get(n) for n in names]
        if any(i is None and o is None for i, o in zip(ins, outs)):
            bad = [n for n, i, o in zip(names, ins, outs) if i is None and o is None]
            raise ConfigError(f"{self.name} has no variable {bad[0]!r}")
        in_idx = np.array([i if i is not None else -1 for i in ins])
        out_idx = np.array([o if o is not None else -1 for o in outs])

        def setter(values):
            self.calls += 1
            c.set_inputs(values, index=in_idx)

        def getter():
            self.calls += 1
            return c.output_vector()[out_idx].copy()

        return PortGroup(self, names, setter, getter)

    def do_step(self, t, h):
        self.calls += 1
        try:
            self.comp.do_step(t, h)
        except Exception as e:              # a component error is an instance failure
            raise StepError(self.name, t, str(e)) from None
        if self.comp.status != "ok":
            raise StepError(self.name, t, self.comp.message or self.comp.status)

    def get_state(self):
        self.calls += 1
        return self.comp.get_state()

    def set_state(self, s):
        self.calls += 1
        self.comp.set_state(s)

    def free_state(self, s):
        pass

    def terminate(self):
        pass
