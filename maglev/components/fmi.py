"""FMI glue without pythonfmu: value references, caching, state, modelDescription additions.

What a pythonfmu slave script (``fmus/``) needs to serve a component as an FMI 2.0
co-simulation slave; nothing here imports pythonfmu or fmpy.
"""

from __future__ import annotations

import math

import numpy as np


#: SI units of the ports as FMI 2.0 UnitDefinitions (exponents of the base units)
UNITS = {
    "m": {"m": 1}, "m/s": {"m": 1, "s": -1}, "m/s2": {"m": 1, "s": -2}, "m/s3": {"m": 1, "s": -3},
    "m2": {"m": 2},
    "s": {"s": 1}, "kg": {"kg": 1}, "kg.m2": {"kg": 1, "m": 2}, "kg/m": {"kg": 1, "m": -1},
    "rad": {"rad": 1}, "rad/s2": {"rad": 1, "s": -2}, "A": {"A": 1}, "N": {"kg": 1, "m": 1, "s": -2},
    "N/s": {"kg": 1, "m": 1, "s": -3}, "N/m": {"kg": 1, "s": -2}, "N.s/m": {"kg": 1, "s": -1},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1}, "V/s": {"kg": 1, "m": 2, "s": -4, "A": -1},
    "Ohm": {"kg": 1, "m": 2, "s": -3, "A": -2},
    "A/m": {"A": 1, "m": -1}, "A.s/m": {"A": 1, "m": -1, "s": 1},
    "A/(m.s)": {"A": 1, "m": -1, "s": -1}, "V/A": {"kg": 1, "m": 2, "s": -3, "A": -2},
}


class FmuAdapter:
    """Everything an FMI 2.0 co-simulation slave of a component needs, without pythonfmu.

    The variables are the component's ``PARAMETERS + INPUTS + OUTPUTS`` in that order; a
    variable's value reference is its index in :attr:`ports`. Parameters, and inputs set
    before the component exists, live in one list (:attr:`values`); once the component is
    initialised an input goes straight to it (it holds the inputs as set) and the outputs
    are its output vector (computed once after each step or input change, all of them in
    one product), served from there.

    pythonfmu 0.7 hands ``fmi2SetReal`` / ``fmi2GetReal`` to the slave as Python lists (the
    value references as a new list of ints at every call, the values as a list of floats)
    and wants a list back; so the fast paths compare the list of value references with the
    last one seen (a C loop over ints, no tuple or hash) and then do one numpy copy
    (``set_inputs`` of the whole list) or one ``tolist`` of the outputs.

    Parameters are held until :meth:`initialize` builds the component from them (the FMU
    calls it in ``exit_initialization_mode``); afterwards a tunable parameter is passed to
    :meth:`Component.set_parameter` and a fixed one is refused with a logged error.

    Parameters
    ----------
    cls : type
        The component class.
    log : callable, optional
        ``log(message, level)`` with level ``"warning"`` or ``"error"``.
    """

    def __init__(self, cls, log=None):
        self.cls = cls
        self.ports = tuple(cls.PARAMETERS) + tuple(cls.INPUTS) + tuple(cls.OUTPUTS)
        self.n_par = len(cls.PARAMETERS)
        self.i0 = self.n_par
        self.o0 = self.i0 + len(cls.INPUTS)
        self.o1 = self.o0 + len(cls.OUTPUTS)
        self.values = [p.start for p in self.ports[:self.o0]]
        self.index = {p.name: i for i, p in enumerate(self.ports)}
        self._plans = {}
        self._set_memo = self._get_memo = (None, None)   # (the last vrs list, its plan)
        self._pending = set()           # inputs set since the last push (input indices)
        self.comp = None
        self.start_time = 0.0
        self.initialized = False
        self._inputs_dirty = True
        self._outputs_dirty = True
        self._params_dirty = True
        self._warned = set()
        self.log = log or (lambda msg, level: None)

    @property
    def _live(self) -> bool:
        """Inputs go straight to the component (built, initialised, nothing pending)."""
        return (self.initialized and self.comp is not None and not self._inputs_dirty
                and not self._params_dirty)

    # --- values -------------------------------------------------------------------------
    def parameters(self) -> dict:
        return {p.name: self.values[i] for i, p in enumerate(self.ports[:self.n_par])}

    def get(self, vr: int):
        """Value of one variable (outputs refreshed first; an input as it was set)."""
        if vr >= self.o0:
            if self._outputs_dirty:
                self.refresh()
            return float(self._outv[vr - self.o0])
        if vr >= self.i0 and self._live:
            return float(self.comp.u_set[vr - self.i0])
        return self.values[vr]

    def _runs(self, vrs):
        """The plan of a list of value references: ``(kind, index)`` with kind ``"outputs"``
        (index: their output indices), ``"inputs"`` (their input indices: None for all of
        them in order, else a slice or an index array) or None (mixed: one by one). Cached
        by the list: a master asks for the same few lists every step."""
        key = tuple(vrs)
        plan = self._plans.get(key)
        if plan is None:
            kind, index = None, None
            n_in = self.o0 - self.i0
            if key and all(self.o0 <= vr < self.o1 for vr in key):
                kind = "outputs"
                index = np.array([vr - self.o0 for vr in key], dtype=np.intp)
                if key == tuple(range(key[0], key[-1] + 1)):
                    index = slice(key[0] - self.o0, key[-1] + 1 - self.o0)
            elif key and all(self.i0 <= vr < self.o0 for vr in key) and len(set(key)) == len(key):
                kind = "inputs"
                idx = [vr - self.i0 for vr in key]
                if idx == list(range(n_in)):
                    index = None
                elif idx == list(range(idx[0], idx[-1] + 1)):
                    index = slice(idx[0], idx[-1] + 1)
                else:
                    index = np.array(idx, dtype=np.intp)
            plan = (kind, index)
            if len(self._plans) < 1024:
                self._plans[key] = plan
        return plan

    def get_many(self, vrs):
        """Values of several variables, as a list: the fast path of fmi2GetReal."""
        if self._outputs_dirty:
            self.refresh()
        memo = self._get_memo
        if type(vrs) is list and vrs == memo[0]:      # (pythonfmu's: a list)
            plan = memo[1]
        else:
            plan = self._runs(vrs)
            self._get_memo = (list(vrs), plan)
        if plan[0] != "outputs":
            return [self.get(vr) for vr in vrs]
        return self._outv[plan[1]].tolist()

    def set_many(self, vrs, values):
        """Set several variables: the fast path of fmi2SetReal."""
        memo = self._set_memo
        if type(vrs) is list and vrs == memo[0]:      # (pythonfmu's: a list)
            plan = memo[1]
        else:
            plan = self._runs(vrs)
            self._set_memo = (list(vrs), plan)
        if plan[0] != "inputs":
            for vr, value in zip(vrs, values):
                self.set(vr, value)
            return
        if self._live:                              # straight to the component
            self.comp.set_inputs(values, index=plan[1])
            self._outputs_dirty = True
            return
        v = self.values
        for vr, value in zip(vrs, values):          # held until the component is built
            v[vr] = value
            self._pending.add(vr - self.i0)
        self._inputs_dirty = self._outputs_dirty = True

    def set(self, vr: int, value) -> None:
        """Set one parameter or input (outputs cannot be set)."""
        port = self.ports[vr]
        if vr >= self.o0:
            self.log(f"{port.name} is an output and cannot be set", "error")
            return
        if vr >= self.i0:
            if self._live:              # the component holds the inputs: take them back
                self.values[self.i0:self.o0] = self.comp.u_set.tolist()
            self.values[vr] = value
            self._pending.add(vr - self.i0)
            self._inputs_dirty = self._outputs_dirty = True
            return
        if not self.initialized:
            self.values[vr] = value
            self._params_dirty = self._outputs_dirty = True
            return
        if port.name not in self.cls.TUNABLE:
            self.log(f"parameter {port.name} is fixed after initialisation; the new value "
                     f"{value!r} is ignored", "error")
            return
        try:
            self.comp.set_parameter(port.name, value)
        except Exception as e:          # keep the instance alive: report and keep the old value
            self.log(f"{port.name} = {value!r} refused: {e}", "error")
            return
        self.values[vr] = value
        self._outputs_dirty = True

    # --- life cycle ---------------------------------------------------------------------
    def build(self):
        """(Re)build the component from the parameter values (raises on bad parameters)."""
        if self._live:                  # a rebuild starts from the inputs as they are
            self.values[self.i0:self.o0] = self.comp.u_set.tolist()
        self.comp = self.cls(self.parameters(), start_time=self.start_time)
        self._params_dirty = False
        self._pending = set(range(self.o0 - self.i0))       # a new component: every input
        self._inputs_dirty = self._outputs_dirty = True

    def initialize(self):
        """Build the component if needed (``exit_initialization_mode``); raises with a clear message."""
        if self.comp is None or self._params_dirty:
            self.build()
        self.initialized = True
        self.refresh()

    def _push_inputs(self):
        # only what was set since the last push (the guideway moves the positions not set again)
        idx = sorted(self._pending)
        if idx:
            self.comp.set_inputs([self.values[self.i0 + i] for i in idx], index=idx)
        self._pending.clear()
        self._inputs_dirty = False

    def refresh(self):
        """Recompute all outputs from the component's state and the current inputs."""
        if self.comp is None or self._params_dirty:
            try:                        # outputs asked for in initialization mode
                self.build()
            except Exception as e:
                self.log(f"outputs not available: {e}", "error")
                self._outv = np.full(self.o1 - self.o0, math.nan)
                self._outputs_dirty = False
                return
        if self._inputs_dirty:
            self._push_inputs()
        self._outv = self.comp.output_vector()
        self._outputs_dirty = False

    def do_step(self, t: float, h: float) -> bool:
        """One step; False (with a logged error) if the component refuses it."""
        comp = self.comp
        if comp is None or not self.initialized:
            self.log("do_step called before exit_initialization_mode", "error")
            return False
        if self._inputs_dirty:
            self._push_inputs()
        try:
            comp.do_step(t, h)
        except Exception as e:
            self.log(str(e), "error")
            return False
        self._outputs_dirty = True
        if comp.status != "ok" and comp.status not in self._warned:
            self._warned.add(comp.status)
            self.log(comp.message, "warning")
        return True

    # --- FMU state ----------------------------------------------------------------------
    def get_state(self) -> tuple:
        """Everything needed to come back here bit for bit: the component's state and, of
        the value list, what the component does not hold (the parameters; the inputs too
        while they are not the component's)."""
        live = self._live
        values = self.values[:self.i0] if live else list(self.values)
        return (values, self.initialized, self.start_time, self._params_dirty,
                None if self.comp is None else self.comp.get_state(),
                None if live else frozenset(self._pending))

    def set_state(self, s: tuple) -> None:
        values, initialized, start_time, params_dirty, comp, pending = s
        self.values[:len(values)] = values
        self.initialized = initialized
        self.start_time = start_time
        if comp is not None:
            if self.comp is None:
                self.build()
            self.comp.set_state(comp)
        self._params_dirty = params_dirty
        self._pending = set(pending or ())
        self._inputs_dirty = pending is not None
        self._outputs_dirty = True

    # --- model description ----------------------------------------------------------------
    def dependencies(self) -> dict:
        """1-based variable index of each output -> 1-based indices of its feedthrough inputs."""
        ft = self.cls.FEEDTHROUGH
        return {i + 1: [self.index[n] + 1 for n in ft.get(p.name, ())]
                for i, p in enumerate(self.ports) if p.causality == "output"}


def annotate_model_description(root, cls) -> None:
    """Complete a pythonfmu modelDescription (an ``xml.etree`` root) for component ``cls``.

    Adds the UnitDefinitions of the units used and the ``unit`` of every Real variable
    (pythonfmu 0.7 has no units), the direct-feedthrough ``dependencies`` of each output
    in ModelStructure/Outputs (pythonfmu writes none, which means "depends on everything")
    and ModelStructure/InitialUnknowns (required by FMI 2.0 for calculated outputs).
    """
    from xml.etree.ElementTree import Element, SubElement

    ports = {p.name: p for p in tuple(cls.PARAMETERS) + tuple(cls.INPUTS) + tuple(cls.OUTPUTS)}
    used = []
    for sv in root.iter("ScalarVariable"):
        p = ports.get(sv.get("name"))
        real = sv.find("Real")
        if p is None or real is None or not p.unit:
            continue
        if p.unit not in UNITS:
            raise ValueError(f"unit {p.unit!r} of {p.name} has no UnitDefinition")
        real.set("unit", p.unit)
        if p.unit not in used:
            used.append(p.unit)
    if used:
        ud = Element("UnitDefinitions")
        for u in used:
            SubElement(SubElement(ud, "Unit", name=u), "BaseUnit",
                       {k: str(v) for k, v in UNITS[u].items()})
        children = list(root)
        pos = next((i + 1 for i, c in enumerate(children) if c.tag in ("CoSimulation",
                                                                        "ModelExchange")), 0)
        root.insert(pos, ud)
    order = [sv.get("name") for sv in root.iter("ScalarVariable")]
    index = {n: i + 1 for i, n in enumerate(order)}
    ft = cls.FEEDTHROUGH
    structure = root.find("ModelStructure")
    outputs = structure.find("Outputs") if structure is not None else None
    if outputs is not None:
        for unk in outputs.findall("Unknown"):
            name = order[int(unk.get("index")) - 1]
            unk.set("dependencies", " ".join(str(index[n]) for n in ft.get(name, ())))
        # every output is initial="calculated": FMI 2.0 wants them as InitialUnknowns too
        # (no dependencies attribute: may depend on every parameter and input)
        if structure.find("InitialUnknowns") is None:
            init = SubElement(structure, "InitialUnknowns")
            for unk in outputs.findall("Unknown"):
                SubElement(init, "Unknown", index=unk.get("index"))
