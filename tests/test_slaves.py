"""The slave scripts under fmus/ without a build: each is its component's pythonfmu class made
by ``fmus/maglev_fmu_slave.py``, declared so that pythonfmu 0.7's binary finds it.

The built FMUs (the same classes behind the FMI binary, two instances in one process, fmpy's
validation) are tested in ``tests/test_fmus.py``.
"""

import importlib.util
import re
import sys

import numpy as np
import pytest
from pythonfmu import Fmi2Slave

from maglev.components.controller import ControllerComponent, PIDControllerComponent
from maglev.components.guideway import GuidewayComponent
from maglev.components.vehicle import VehicleComponent
from orchestrator.fmu.build import FMUS, SLAVE_MODULE

COMPONENTS = {"vehicle": VehicleComponent, "guideway": GuidewayComponent,
              "controller": ControllerComponent, "pid": PIDControllerComponent}

#: what pythonfmu 0.7's binary looks for in a slave script (its PySlaveInstance.cpp)
BINARY_PATTERN = re.compile(r"^class (\w+)\(\s*Fmi2Slave\s*\)\s*:", re.M)


@pytest.fixture(scope="module")
def scripts():
    """Each script imported from the checkout under a name of its own (so that an FMU loaded
    later in this process imports its own copy); sys.path and the shared slave module are put
    back afterwards."""
    path, mods = list(sys.path), {}
    sys.path.insert(0, str(SLAVE_MODULE.parent))      # as the build does (docs/fmus.md)
    for name, (script, _) in FMUS.items():
        spec = importlib.util.spec_from_file_location(f"_checkout_{script.stem}", script)
        mods[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mods[name])
    yield mods
    sys.path[:] = path
    sys.modules.pop(SLAVE_MODULE.stem, None)


@pytest.mark.parametrize("name", sorted(FMUS))
def test_each_script_declares_its_class_for_the_binary(scripts, name):
    script, ident = FMUS[name]
    assert BINARY_PATTERN.findall(script.read_text()) == [ident]
    cls = getattr(scripts[name], ident)
    assert cls.__bases__ == (Fmi2Slave,)                 # nothing in between (module docstring)
    assert cls.__name__ == COMPONENTS[name].MODEL_NAME == ident
    assert not getattr(cls, "__abstractmethods__", None)
    assert len(script.read_text().splitlines()) <= 30     # a few lines naming the component
    assert cls.description == " ".join(cls.__doc__.split())     # the modelDescription's


def test_the_decorator_refuses_a_base_class_in_between():
    import maglev_fmu_slave

    class Base(Fmi2Slave):
        def do_step(self, current_time, step_size):
            return True

    with pytest.raises(TypeError, match=r"class MaglevVehicle\(Fmi2Slave\)"):
        @maglev_fmu_slave.slave(VehicleComponent)
        class MaglevVehicle(Base):
            pass


def test_two_vehicle_slaves_in_python_are_their_components(scripts):
    """Two instances of the vehicle slave class, stepped through the FMI methods pythonfmu
    calls: each equals its own component bit for bit (the same code path, so exact)."""
    cls = scripts["vehicle"].MaglevVehicle
    a, b = (cls(instance_name=n, resources=".") for n in ("a", "b"))
    names = [v.name for v in a.vars.values()]
    vr = {n: names.index(n) for n in names}
    assert len(names) == len(VehicleComponent.PARAMETERS + VehicleComponent.INPUTS
                             + VehicleComponent.OUTPUTS)
    a.vars[vr["load"]].setter("full")
    for s in (a, b):
        s.setup_experiment(0.0)
        s.enter_initialization_mode()
        s.exit_initialization_mode()
    comps = {"a": VehicleComponent(load="full"), "b": VehicleComponent()}
    surface = {"a": 2e-4, "b": -3e-4}
    out = ["airgap_1", "force_1", "heave"]
    for k in range(20):
        for key, s in (("a", a), ("b", b)):
            s.set_real([vr["surface_1"]], [surface[key]])
            assert s.do_step(k * 1e-3, 1e-3)
            c = comps[key]
            c.set_input("surface_1", surface[key])
            c.do_step(k * 1e-3, 1e-3)
            assert s.get_real([vr[n] for n in out]) == [c.output(n) for n in out]
    assert a.get_real([vr["force_1"]]) != b.get_real([vr["force_1"]])


def test_slave_state_round_trip_and_model_description(scripts):
    # the vehicle: the cheapest to build (the LQG's design takes seconds on a loaded machine)
    cls = scripts["vehicle"].MaglevVehicle
    s = cls(instance_name="v", resources=".")
    s.setup_experiment(0.0)
    s.exit_initialization_mode()
    names = [v.name for v in s.vars.values()]
    g, v = names.index("surface_1"), names.index("force_1")
    s.set_real([g], [5e-4])
    state = cls._fmu_state_from_bytes(cls._fmu_state_to_bytes(s._get_fmu_state()))
    first = []
    for k in range(5):
        s.do_step(k * 1e-3, 1e-3)
        first.append(s.get_real([v])[0])
    s._set_fmu_state(state)
    again = []
    for k in range(5):
        s.do_step(k * 1e-3, 1e-3)
        again.append(s.get_real([v])[0])
    assert again == first and not np.allclose(first, first[0])
    root = s.to_xml()
    assert root.get("modelName") == "MaglevVehicle"
    assert root.find("UnitDefinitions") is not None
    assert len(root.findall("ModelVariables/ScalarVariable")) == len(names)
    assert root.find("ModelStructure/InitialUnknowns") is not None
