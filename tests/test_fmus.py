"""Tests of the built FMUs (pythonfmu 0.7) loaded with fmpy: description, physics, state."""

import os
import subprocess
import sys
import textwrap
from ctypes import byref

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE,  # noqa: E402
                       fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE, free)
from fmpy.validation import validate_fmu  # noqa: E402

from maglev.components import (ControllerComponent, GuidewayComponent,  # noqa: E402
                               PIDControllerComponent, VehicleComponent)
from maglev.modes import simple_span_modes  # noqa: E402
from maglev.moving_force import modal_moving_forces  # noqa: E402
from maglev.parameters import (GirderParams, OperatingPoint, VehicleParams)  # noqa: E402

NAMES = ("vehicle", "guideway", "controller", "pid")
COMPONENT = {"vehicle": VehicleComponent, "guideway": GuidewayComponent,
             "controller": ControllerComponent, "pid": PIDControllerComponent}
IDENT = {"vehicle": "MaglevVehicle", "guideway": "MaglevGuideway",
         "controller": "MaglevLQGController", "pid": "MaglevPIDController"}


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def unzipped(fmus, tmp_path_factory):
    """Each FMU extracted once: {name: (model description, folder)}."""
    out = {}
    for name, path in fmus.items():
        out[name] = (read_model_description(str(path)),
                     extract(str(path), str(tmp_path_factory.mktemp(name))))
    return out


class Slave:
    """An fmpy FMU2Slave with its log captured and variables by name."""

    def __init__(self, unzipped, name, instance="a", params=None, start_time=0.0):
        self.md, folder = unzipped[name]
        self.messages = []

        def log(component, instance_name, status, category, message):
            self.messages.append((status, message.decode("utf-8", "replace")))
        self._log = fmi2CallbackLoggerTYPE(log)          # keep the ctypes callbacks alive
        cb = fmi2CallbackFunctions()
        cb.logger = self._log
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(cb))
        except Exception:       # pragma: no cover - older fmpy: messages come unformatted
            pass
        self._cb = cb
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.var = {v.name: v for v in self.md.modelVariables}
        self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]
        self.s = FMU2Slave(guid=self.md.guid, unzipDirectory=folder,
                           modelIdentifier=self.md.coSimulation.modelIdentifier,
                           instanceName=instance)
        self.s.instantiate(callbacks=cb, loggingOn=True)
        self.s.setupExperiment(startTime=start_time)
        self.s.enterInitializationMode()
        for k, v in (params or {}).items():
            self.set(k, v)
        self.t = start_time

    def set(self, name, value):
        typ = self.var[name].type
        setter = {"Real": self.s.setReal, "Integer": self.s.setInteger,
                  "Boolean": self.s.setBoolean, "String": self.s.setString}[typ]
        setter([self.vr[name]], [value])

    def set_many(self, values: dict):
        self.s.setReal([self.vr[k] for k in values], list(values.values()))

    def init(self):
        self.s.exitInitializationMode()
        return self

    def get(self, names=None):
        names = self.outputs if names is None else names
        return np.array(self.s.getReal([self.vr[n] for n in names]))

    def step(self, h):
        self.s.doStep(self.t, h)
        self.t += h

    def close(self):
        self.s.terminate()
        self.s.freeInstance()


# --------------------------------------------------------------------------------------------
# model descriptions
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", NAMES)
def test_model_description_is_valid(fmus, name):
    problems = validate_fmu(str(fmus[name]))
    assert problems == []


@pytest.mark.parametrize("name", NAMES)
def test_model_description_ports_units_and_flags(fmus, name):
    md = read_model_description(str(fmus[name]))
    cls = COMPONENT[name]
    assert md.modelName == IDENT[name] and md.description
    cs = md.coSimulation
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate and not cs.needsExecutionTool
    assert float(md.defaultExperiment.stepSize) == pytest.approx(1e-3)
    units = {u.name for u in md.unitDefinitions}
    by_name = {v.name: v for v in md.modelVariables}
    # exactly the component's ports, in order, with causality, unit and start
    ports = tuple(cls.PARAMETERS) + tuple(cls.INPUTS) + tuple(cls.OUTPUTS)
    assert [v.name for v in md.modelVariables] == [p.name for p in ports]
    for p in ports:
        v = by_name[p.name]
        assert v.causality == p.causality and v.type == p.type and v.description
        assert v.variability == p.variability
        if p.type == "Real":
            assert (v.unit or "") == p.unit
            if p.unit:
                assert p.unit in units
        if p.causality == "output":
            assert v.start is None
        else:
            assert v.start is not None
    # the controller contract (docs/fmus.md §8): these names, causalities and units
    if name in ("controller", "pid"):
        for j in (1, 2, 3):
            assert (by_name[f"airgap_{j}"].causality, by_name[f"airgap_{j}"].unit) == ("input", "m")
            assert by_name[f"airgap_rate_{j}"].unit == "m/s"
            assert by_name[f"current_{j}"].unit == "A"
            assert (by_name[f"voltage_{j}"].causality, by_name[f"voltage_{j}"].unit) == ("output", "V")
    # feedthrough written as dependencies, exactly the component's table
    out = {u.variable.name: u for u in md.outputs}
    for o in cls.OUTPUTS:
        assert [d.name for d in out[o.name].dependencies] == list(cls.FEEDTHROUGH.get(o.name, ()))
    if name == "vehicle":
        assert [d.name for d in out["airgap_1"].dependencies] == ["surface_1"]
        assert out["force_1"].dependencies == []


# --------------------------------------------------------------------------------------------
# each FMU alone under fmpy.simulate_fmu
# --------------------------------------------------------------------------------------------

def test_guideway_fmu_moving_constant_forces(fmus):
    """Constant forces crossing 2 girders at constant speed: the moving-force solution."""
    V, h, T = 30.0, 1e-3, 2.0
    F = np.array([8.1e4, 8.1e4, 8.1e4])
    off = np.array([-1.0, -4.6, -8.2])
    sig = np.zeros(2, dtype=[("time", float)] + [(f"force_{k}", float) for k in (1, 2, 3)]
                   + [(f"position_{k}", float) for k in (1, 2, 3)])
    sig["time"] = [0.0, T]
    for k in range(3):
        sig[f"force_{k + 1}"] = F[k]
        sig[f"position_{k + 1}"] = [off[k], off[k] + V * T]     # linear: exact at every step
    res = fmpy.simulate_fmu(str(fmus["guideway"]), stop_time=T, step_size=h, output_interval=h,
                            input=sig, output=["midspan_1", "midspan_2", "midspan_3"],
                            start_values={"girders": 2, "roughness_level": "none",
                                          "speed": V, "damping_ratio": 0.02})
    gp = GirderParams()
    modes = simple_span_modes(25.0, gp.EI, gp.mass_per_length, gp.n_modes)
    ref1 = modal_moving_forces(modes, F, off, V, res["time"], [12.5], 0.02)[:, 0]
    ref2 = modal_moving_forces(modes, F, off, V, res["time"], [12.5], 0.02, x0=25.0)[:, 0]
    scale = np.abs(ref1).max()
    # the FOH step error (see test_components): 5e-6 of the peak measured at 1 ms
    np.testing.assert_allclose(res["midspan_1"], ref1, rtol=0, atol=2e-5 * scale)
    np.testing.assert_allclose(res["midspan_2"], ref2, rtol=0, atol=2e-5 * scale)
    assert np.all(res["midspan_3"] == 0.0) and np.abs(ref2).max() > 0.5 * scale


@pytest.mark.parametrize("load", ["normal", "full"])
def test_vehicle_fmu_at_equilibrium(fmus, load):
    """Nominal voltages on rigid smooth track (surface 0): gaps stay at 10 mm."""
    op = OperatingPoint.of(VehicleParams.for_load(load))
    T = 1.0
    # the voltages as start values of the inputs, not as an input signal: fmpy interpolates
    # signals as v0 (1 - w) + v1 w, which is off R i0 by an ulp, and the open-loop magnet
    # (unstable at +17 rad/s) would amplify that ulp over the second
    start = {"load": load, **{f"voltage_{j + 1}": float(op.v0[j]) for j in range(3)}}
    res = fmpy.simulate_fmu(str(fmus["vehicle"]), stop_time=T, step_size=1e-3,
                            output_interval=1e-3, start_values=start,
                            output=["airgap_1", "airgap_2", "airgap_3", "force_1", "heave"])
    assert len(res) == 1001
    for j in (1, 2, 3):
        # exactly R i0 in, so exactly 10 mm out: round-off would be 1e-18 m, there is none
        assert np.abs(res[f"airgap_{j}"] - 0.010).max() <= 1e-15
    np.testing.assert_allclose(res["force_1"], op.F0[0], rtol=1e-15)
    assert np.all(res["heave"] == 0.0)


def test_vehicle_fmu_reacts_to_the_surface(fmus):
    """The same car over a 1 mm dip: the gap moves (so the test above can fail)."""
    sig = np.zeros(3, dtype=[("time", float), ("surface_1", float)])
    sig["time"] = [0.0, 0.5, 1.0]
    sig["surface_1"] = [0.0, 1e-3, 1e-3]
    res = fmpy.simulate_fmu(str(fmus["vehicle"]), stop_time=1.0, step_size=1e-3,
                            output_interval=1e-3, input=sig, output=["airgap_1", "airgap_3"])
    assert np.abs(res["airgap_1"] - 0.010).max() > 1e-4
    assert np.abs(res["airgap_3"] - 0.010).max() > 0    # coupled through the cabin


@pytest.mark.parametrize("name", ["controller", "pid"])
def test_controller_fmu_outputs_R_i0_at_nominal(fmus, name):
    """Gap z0, rate 0, current i0 (the PID's current start value is the normal-load i0, so
    it is set for the other loads), any load: R i0 at every step."""
    for load in ("empty", "full"):
        op = OperatingPoint.of(VehicleParams.for_load(load))
        start = {"load": load}
        if name == "pid":
            start.update({f"current_{j}": float(op.i0[j - 1]) for j in (1, 2, 3)})
        res = fmpy.simulate_fmu(str(fmus[name]), stop_time=0.5, step_size=1e-3,
                                output_interval=1e-3, start_values=start,
                                output=["voltage_1", "voltage_2", "voltage_3", "voltage_rate_1"])
        for j in (1, 2, 3):
            assert np.all(res[f"voltage_{j}"] == float(op.R * op.i0[j - 1]))
        assert np.all(res["voltage_rate_1"] == 0.0)


def _drive_both(sl, c, t, h, inputs):
    """Step the FMU slave ``sl`` and the component ``c`` side by side under the input signals
    ``inputs`` (name -> values at ``t``); their outputs before every step, as two arrays."""
    got, want = [], []
    for k in range(len(t)):
        u = {name: v[k] for name, v in inputs.items()}
        sl.set_many(u)
        for name, v in u.items():
            c.set_input(name, v)
        got.append(sl.get())
        want.append(c.output_vector().copy())
        sl.step(h)
        c.do_step(t[k], h)
    return np.array(got), np.array(want)


def test_controller_fmu_equals_component(unzipped):
    """Under a prescribed gap signal the FMU gives bit for bit the component's outputs."""
    h, n = 1e-3, 400
    t = np.arange(n) * h
    gap = 0.010 + 1e-3 * np.sin(2 * np.pi * 4 * t)
    rate = 1e-3 * 2 * np.pi * 4 * np.cos(2 * np.pi * 4 * t)
    sl = Slave(unzipped, "controller", params={"preset": "robust"}).init()
    c = ControllerComponent(preset="robust")
    got, want = _drive_both(sl, c, t, h, {"airgap_1": gap, "airgap_rate_1": rate})
    assert np.array_equal(got, want)
    assert np.abs(got[:, 0] - c.v0[0]).max() > 1.0
    sl.close()


def test_pid_fmu_equals_component(unzipped):
    """Under prescribed gap and current signals the PID FMU gives bit for bit the component's
    outputs, with gains set by name."""
    h, n = 1e-3, 400
    t = np.arange(n) * h
    gap = 0.010 + 1e-3 * np.sin(2 * np.pi * 4 * t)
    rate = 1e-3 * 2 * np.pi * 4 * np.cos(2 * np.pi * 4 * t)
    cur = 13.6 + 0.5 * np.sin(2 * np.pi * 3 * t)
    gains = {"kp": 1800.0, "ki": 1000.0}
    sl = Slave(unzipped, "pid", params=gains).init()
    c = PIDControllerComponent(gains)
    got, want = _drive_both(sl, c, t, h, {"airgap_1": gap, "airgap_rate_1": rate,
                                          "current_2": cur})
    assert np.array_equal(got, want)
    assert np.abs(got[:, 0] - c.v0[0]).max() > 1.0 and np.abs(got[:, 1] - c.v0[1]).max() > 1.0
    sl.close()


# --------------------------------------------------------------------------------------------
# state round trip, several instances, errors
# --------------------------------------------------------------------------------------------

def _drive(slave, name, k):
    rng = np.random.default_rng(k)
    if name == "vehicle":
        slave.set_many({"surface_1": 1e-4 * rng.normal(), "surface_rate_2": 1e-3 * rng.normal(),
                        "voltage_3": 174.0 + rng.normal()})
    elif name == "controller":
        slave.set_many({"airgap_1": 0.01 + 1e-4 * rng.normal(),
                        "airgap_rate_2": 1e-3 * rng.normal()})
    elif name == "pid":
        slave.set_many({"airgap_1": 0.01 + 1e-4 * rng.normal(),
                        "airgap_rate_2": 1e-3 * rng.normal(), "current_3": 13.6 + rng.normal()})
    else:
        x = 5.0 + 30.0 * slave.t
        slave.set_many({"force_1": 8e4 + 1e3 * rng.normal(), "position_1": x,
                        "force_2": 8e4, "position_2": x - 3.6, "force_rate_1": 1e4 * rng.normal()})


@pytest.mark.parametrize("name", NAMES)
def test_fmu_state_round_trip_bit_for_bit(unzipped, name):
    sl = Slave(unzipped, name, params={"roughness_level": "normal"} if name == "guideway" else {})
    sl.init()
    h = 1e-3
    for k in range(10):
        _drive(sl, name, k)
        sl.step(h)
    state = sl.s.getFMUstate()
    t_saved = sl.t

    def run():
        out = []
        for k in range(10, 30):
            _drive(sl, name, k)
            sl.step(h)
            out.append(sl.get())
        return np.array(out)
    a = run()
    sl.s.setFMUstate(state)
    sl.t = t_saved
    b = run()
    blob = sl.s.serializeFMUstate(state)            # and through bytes
    state2 = sl.s.deSerializeFMUstate(blob)
    sl.s.setFMUstate(state2)
    sl.t = t_saved
    c = run()
    sl.s.freeFMUstate(state)
    sl.s.freeFMUstate(state2)
    assert np.abs(a).max() > 0 and np.abs(np.diff(a, axis=0)).max() > 0
    assert np.array_equal(a, b) and np.array_equal(a, c)
    sl.close()


def test_several_instances_in_one_process(unzipped):
    """Two vehicle instances (different loads) interleaved: independent and each as if alone."""
    def series(sl, n, surface):
        out = []
        for k in range(n):
            sl.set("surface_1", surface)
            sl.step(1e-3)
            out.append(sl.get(["airgap_1", "force_1"]))
        return np.array(out)
    alone = Slave(unzipped, "vehicle", "alone", {"load": "full"}).init()
    ref = series(alone, 50, 2e-4)
    alone.close()
    a = Slave(unzipped, "vehicle", "a", {"load": "full"}).init()
    b = Slave(unzipped, "vehicle", "b", {"load": "empty"}).init()
    ga = Slave(unzipped, "guideway", "g1").init()      # other FMUs in the same process too
    ca = Slave(unzipped, "controller", "c1").init()
    out_a, out_b = [], []
    for k in range(50):
        out_a.append(series(a, 1, 2e-4)[0])
        out_b.append(series(b, 1, -3e-4)[0])
        ga.step(1e-3)
        ca.step(1e-3)
    assert np.array_equal(np.array(out_a), ref)
    # b is the empty car's own run: the component with the same inputs, bit for bit
    comp = VehicleComponent(load="empty")
    want_b = []
    for k in range(50):
        comp.set_input("surface_1", -3e-4)
        comp.do_step(k * 1e-3, 1e-3)
        want_b.append([comp.output("airgap_1"), comp.output("force_1")])
    assert np.array_equal(np.array(out_b), np.array(want_b))
    assert not np.allclose(np.array(out_a)[:, 1], np.array(out_b)[:, 1], rtol=0.1)
    for s in (a, b, ga, ca):
        s.close()


def test_bad_parameter_fails_initialisation_clearly(unzipped):
    sl = Slave(unzipped, "guideway", params={"girders": 201, "spans_per_girder": 3})
    with pytest.raises(FMICallException):
        sl.s.exitInitializationMode()
    text = " ".join(m for _, m in sl.messages)
    assert "603 spans exceeds the 600 midspan outputs" in text


def test_step_beyond_roughness_end_is_discarded(unzipped):
    """A port beyond the profile: fmi2Discard with a message; the instance stays usable."""
    sl = Slave(unzipped, "guideway", params={"roughness_end": 50.0, "roughness_start": -20.0,
                                              "fade_in_length": 5.0}).init()
    sl.set_many({"position_1": 49.0, "force_1": 1e5})
    sl.step(1e-3)
    state = sl.s.getFMUstate()
    sl.set_many({"position_1": 50.5})
    with pytest.raises(FMICallException) as e:
        sl.s.doStep(sl.t, 1e-3)
    assert e.value.status == 2                         # fmi2Discard
    assert any("port 1" in m and "roughness_end" in m for _, m in sl.messages)
    sl.s.setFMUstate(state)
    sl.set_many({"position_1": 49.03})
    sl.step(1e-3)                                      # fine again
    assert np.isfinite(sl.get(["surface_1"])).all()
    sl.s.freeFMUstate(state)
    sl.close()


def test_fmu_imports_maglev_from_its_resources(fmus, tmp_path):
    """In a process that cannot see the working tree, the FMU runs on its own maglev copy."""
    script = textwrap.dedent(f"""
        import sys
        sys.meta_path[:] = [f for f in sys.meta_path if 'editable' not in repr(f).lower()]
        sys.path[:] = [p for p in sys.path if p not in ('', {str(os.getcwd())!r})]
        try:
            import maglev
            raise SystemExit('maglev visible before loading the FMU: ' + maglev.__file__)
        except ImportError:
            pass
        import fmpy
        res = fmpy.simulate_fmu({str(fmus['controller'])!r}, stop_time=0.01, step_size=1e-3,
                                output=['voltage_1'])
        import maglev
        print(maglev.__file__)
        print(res['voltage_1'][-1])
        # end without interpreter teardown, as the CLI does: pythonfmu 0.7 sometimes corrupts
        # the heap at exit (docs/fmus.md), after all the work is done
        sys.stdout.flush()
        import os
        os._exit(0)
    """)
    p = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr + p.stdout
    lines = p.stdout.strip().splitlines()
    path = lines[-2]
    assert os.sep + "resources" + os.sep + "maglev" + os.sep in path
    v0 = OperatingPoint.of(VehicleParams()).v0[0]
    assert float(lines[-1]) == pytest.approx(v0, rel=1e-12)
