"""SSP 1.0 export (orchestrator.fmu.ssp) and its run in libcosim (libcosimpy), another FMI master.

The scenario is short for CI: one girder, a 20 m lead-in, 2 cars (so that two instances of the
vehicle FMU and two of the controller FMU run in one process): 2.48 s of travel at 110 km/h.

Figures measured when these tests were written (2-core machine), max |error| over all samples
and magnets against the monolithic reference (peak gap fluctuation 4.52 mm, peak midspan
deflection 14.14 mm); the 1 ms row is not run here:

=========  ============  ============  ================  ========
step       gap max [mm]  gap rms [mm]  midspan max [mm]  wall [s]
=========  ============  ============  ================  ========
1 ms       0.0566        0.0092        0.0060            2.7
0.5 ms     0.0198        0.0023        0.0015            4.6
0.25 ms    0.0027        0.0006        0.0004            8.8
=========  ============  ============  ================  ========

libcosim's fixed-step algorithm sets every FMU's inputs from the outputs of the others, steps
them all and reads them: the project's ``jacobi``, whose figures at 1 ms are the same (0.0566
mm). It is second order because the FMUs move every input along its derivative inputs over
and after a step, so that an output read after the step is the one at the step end with the
inputs extrapolated; with inputs held instead (FMUs of an earlier version) the same runs were
first order, 1.01 mm at 0.5 ms. The same system assembled with libcosimpy's API gives
bit-identical results to the SSP run.

``pytest -s tests/test_ssp_libcosim.py`` prints them again.
"""

from __future__ import annotations

import argparse
import copy
import math
import shutil
import time
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from maglev import config, scenario
from maglev.components import (ControllerComponent, GuidewayComponent, VehicleComponent,
                               component_parameters)
from maglev.errors import ConfigError, ParameterError
from orchestrator.fmu import ssp

SETS = ["guideway.girders=1", "guideway.lead_in_m=20"]
NS = ssp.NS
DT = 1e-3                          # comparison sample period = the reference's sample step [s]
STEPS = (5e-4, 2.5e-4)             # h and h/2: in the asymptotic range (below)
#: second-order error constants e(h) / h^2 measured in that range (the larger step):
#: max gap error 0.079 mm per ms^2, max midspan error 0.0061 mm per ms^2
C_GAP, C_MID = 0.0198e-3 / 0.5e-3 ** 2, 0.00153e-3 / 0.5e-3 ** 2
CLASSES = {"guideway": GuidewayComponent, "vehicle": VehicleComponent,
           "controller": ControllerComponent}


def q(prefix, tag):
    return f"{{{NS[prefix]}}}{tag}"


# --------------------------------------------------------------------------------------------
# fixtures
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def built(request, tmp_path_factory):
    """The three FMUs: the session fixture ``fmus`` of conftest.py if there is one, else built."""
    try:
        return request.getfixturevalue("fmus")
    except pytest.FixtureLookupError:
        from orchestrator.fmu.build import build_fmus
        return build_fmus(tmp_path_factory.mktemp("fmus"))


@pytest.fixture(scope="module")
def sc():
    return scenario.build(config.load(None, SETS))


@pytest.fixture(scope="module")
def ssp_file(sc, built, tmp_path_factory):
    return ssp.export_ssp(sc, built, tmp_path_factory.mktemp("ssp") / "system.ssp")


@pytest.fixture(scope="module")
def ssd_root(ssp_file):
    with zipfile.ZipFile(ssp_file) as z:
        return ET.fromstring(z.read(ssp.SSD_NAME))


@pytest.fixture(scope="module")
def reference(sc):
    from maglev.reference import solve_reference
    # rtol 1e-7: the gaps agree with the default rtol 1e-8 to 4e-4 mm (measured), a thousandth
    # of the smallest co-simulation error measured below (0.5 mm), at 2/3 of the cost
    t0 = time.perf_counter()
    ref = solve_reference(sc, rtol=1e-7, atol=1e-10, sample_step=DT)
    assert ref.status == "ok", ref.message
    ref.info["test_wall_s"] = time.perf_counter() - t0
    return ref


# --------------------------------------------------------------------------------------------
# the .ssd
# --------------------------------------------------------------------------------------------

def _expected_connections(sc):
    """(start element, start connector, end element, end connector) of orchestrator/cosim/system.py.

    Derived from the port groups of :class:`orchestrator.cosim.system.CosimSystem` (in-process
    components, the signals' positions in its layouts) and the data flow of the master's
    exchange, independently of :func:`orchestrator.cosim.connections.connections`.
    """
    from orchestrator.cosim.system import CosimSystem
    S = CosimSystem(sc)
    nc = S.nc
    go, gi, co = S.layouts["gw_out"], S.layouts["gw_in"], S.layouts["car_out"]
    out = set()
    for k in range(nc):
        car, ctrl = f"car{k + 1}", f"ctrl{k + 1}"
        sl = slice(3 * k, 3 * k + 3)
        # car positions -> guideway positions
        for a, b in zip(S.car_pos[k].names, S.gw_pos.names[sl]):
            out.add((car, a, "guideway", b))
        # guideway surface and rate -> car
        gw = S.gw_out.names
        src = list(gw[go["surface"]][sl]) + list(gw[go["surface_rate"]][sl])
        for a, b in zip(src, S.car_surf[k].names):
            out.add(("guideway", a, car, b))
        # car gaps, rates, currents -> controller (those it declares)
        for i, b in zip(S.ctrl_src, S.ctrl_in[k].names):
            out.add((car, S.car_out[k].names[i], ctrl, b))
        # controller voltages (and rates) -> car
        for a, b in zip(S.ctrl_out[k].names, S.car_volt[k].names):
            out.add((ctrl, a, car, b))
        # car forces and force rates -> guideway
        names = S.car_out[k].names
        src = list(names[co["force"]]) + list(names[co["force_rate"]])
        gwi = S.gw_in.names
        dst = list(gwi[gi["force"]][sl]) + list(gwi[gi["force_rate"]][sl])
        for a, b in zip(src, dst):
            out.add((car, a, "guideway", b))
    return out


def test_ssd_is_valid_ssp_1_0(ssd_root, ssp_file):
    """Well-formed XML in the SSP 1.0 namespaces, valid against the SSP 1.0 schemas."""
    assert ssd_root.tag == q("ssd", "SystemStructureDescription")
    assert ssd_root.get("version") == "1.0"
    with zipfile.ZipFile(ssp_file) as z:
        names = set(z.namelist())
        data = z.read(ssp.SSD_NAME)
        assert ssp.SSD_NAME in names                     # at the root of the archive
    # libcosim reads the prefixes literally (boost property_tree): they must be the standard's
    head = data[:1000].decode()
    for p in ("ssd", "ssc", "ssv"):
        assert f'xmlns:{p}="{NS[p]}"' in head
    lxml = pytest.importorskip("lxml.etree")             # fmpy depends on it
    import fmpy
    schema_dir = Path(fmpy.__file__).parent / "ssp" / "schema"
    if not (schema_dir / "SystemStructureDescription.xsd").is_file():
        pytest.skip(f"no SSP 1.0 schemas in {schema_dir}")
    assert "Version: 1.0" in (schema_dir / "SystemStructureDescription.xsd").read_text()
    root = lxml.fromstring(data)
    xsd = lxml.XMLSchema(file=str(schema_dir / "SystemStructureDescription.xsd"))
    assert xsd.validate(root), str(xsd.error_log)
    # the inline parameter sets are processContents="lax" in the SSD schema: validate each
    # against the ParameterValues schema on its own
    xsv = lxml.XMLSchema(file=str(schema_dir / "SystemStructureParameterValues.xsd"))
    sets = root.findall(".//{%s}ParameterSet" % NS["ssv"])
    assert len(sets) == 5
    for ps in sets:
        assert xsv.validate(lxml.ElementTree(copy.deepcopy(ps))), str(xsv.error_log)
    # and FMPy's SSP reader (which validates too) reads it
    from fmpy.ssp.ssd import read_ssd
    s = read_ssd(str(ssp_file))
    assert len(s.system.elements) == 5 and len(s.system.connections) == 60


def test_ssd_names_every_component_connection_and_parameter(sc, ssd_root, ssp_file, built):
    from fmpy import read_model_description
    system = ssd_root.find(q("ssd", "System"))
    comps = {c.get("name"): c for c in system.find(q("ssd", "Elements"))}
    kinds = {"guideway": "guideway", "car1": "vehicle", "car2": "vehicle",
             "ctrl1": "controller", "ctrl2": "controller"}
    assert set(comps) == set(kinds)
    with zipfile.ZipFile(ssp_file) as z:
        archive = set(z.namelist())
    units = {u.get("name") for u in ssd_root.find(q("ssd", "Units"))}
    params = component_parameters(sc)
    expected_params = {"guideway": params["guideway"], "car1": params["vehicle"][0],
                       "car2": params["vehicle"][1], "ctrl1": params["controller"][0],
                       "ctrl2": params["controller"][1]}
    connectors = {}
    for name, c in comps.items():
        kind = kinds[name]
        src = c.get("source")
        assert src == f"resources/{Path(built[kind]).name}" and src in archive
        # connectors: every variable of the FMU, with its causality, type and unit
        md = {v.name: v for v in read_model_description(str(built[kind])).modelVariables}
        conns = {}
        for con in c.find(q("ssd", "Connectors")):
            (t,) = list(con)
            conns[con.get("name")] = (con.get("kind"), t.tag.split("}")[1], t.get("unit"))
        assert set(conns) == set(md), name
        for n, (k, t, u) in conns.items():
            assert (k, t) == (md[n].causality, md[n].type), (name, n)
            assert (u or None) == (md[n].unit or None), (name, n)      # FMI unit == SSP unit
            assert u is None or u in units                             # defined in ssd:Units
        connectors[name] = conns
        # parameter binding: one inline set with every parameter of component_parameters
        (binding,) = c.find(q("ssd", "ParameterBindings"))
        assert binding.get("source") is None
        pset = binding.find(q("ssd", "ParameterValues")).find(q("ssv", "ParameterSet"))
        got = {}
        for p in pset.find(q("ssv", "Parameters")):
            (v,) = list(p)
            t, raw = v.tag.split("}")[1], v.get("value")
            assert conns[p.get("name")][:2] == ("parameter", t)
            got[p.get("name")] = {"Real": float, "Integer": int, "String": str,
                                  "Boolean": lambda s: s == "true"}[t](raw)
        assert got == expected_params[name]          # exact: reals written with repr
    # connections: exactly those of orchestrator/cosim/system.py, output -> input
    links = [(e.get("startElement"), e.get("startConnector"), e.get("endElement"),
              e.get("endConnector")) for e in system.find(q("ssd", "Connections"))]
    expected = _expected_connections(sc)
    nc = sc.train.n_cars
    # per car and magnet: position, surface, surface rate, gap, gap rate, current, voltage,
    # voltage rate, force, force rate = 10 links, 3 magnets
    assert len(expected) == 30 * nc == 60
    assert len(links) == len(set(links)) == len(expected)
    assert set(links) == expected
    ends = [(b, cb) for _, _, b, cb in links]
    assert len(ends) == len(set(ends))                 # one source per input
    for a, ca, b, cb in links:
        assert connectors[a][ca][0] == "output" and connectors[b][cb][0] == "input"
        assert connectors[a][ca][1:] == connectors[b][cb][1:]          # same type and unit
    exp = ssd_root.find(q("ssd", "DefaultExperiment"))
    assert float(exp.get("startTime")) == 0.0
    assert float(exp.get("stopTime")) == sc.t_end
    alg = exp.find(f"{q('ssd', 'Annotations')}/{q('ssc', 'Annotation')}/{q('osp', 'Algorithm')}")
    assert alg is not None and not alg.attrib          # libcosim reads each child as an algorithm
    assert [a.tag for a in alg] == [q("osp", "FixedStepAlgorithm")]


def test_export_refuses_what_ssp_cannot_carry(built, tmp_path):
    # FMI and SSP integers are 32-bit: the configuration already refuses a larger seed
    with pytest.raises(ParameterError, match="roughness.seed"):
        config.load(None, SETS + ["roughness.seed=3000000000"])
    small = scenario.build(config.load(None, SETS))
    with pytest.raises(ConfigError, match=r"\.ssp"):
        ssp.export_ssp(small, built, tmp_path / "a.zip")
    with pytest.raises(ConfigError, match="controller FMU"):
        ssp.export_ssp(small, {**built, "controller": tmp_path / "none.fmu"}, tmp_path / "a.ssp")
    # the vehicle FMU in the guideway's place: its ports do not match
    with pytest.raises(ConfigError, match="guideway FMU"):
        ssp.export_ssp(small, {**built, "guideway": built["vehicle"]}, tmp_path / "a.ssp")
    assert not list(tmp_path.glob("*.ssp"))


def test_cli_export_builds_missing_fmus(built, tmp_path, capsys):
    folder = tmp_path / "fmus"
    folder.mkdir()
    for k in ("vehicle", "guideway"):                  # the controller FMU is missing
        shutil.copy(built[k], folder)
    out = tmp_path / "out" / "system.ssp"
    args = argparse.Namespace(config=None, set=SETS + ["train.cars=1", "cosim.step_s=0.0005"],
                              out=str(out), fmus=str(folder))
    from orchestrator.cli.ssp import cmd_export_ssp
    assert cmd_export_ssp(args) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == str(out)
    assert (folder / "MaglevLQGController.fmu").is_file()
    with zipfile.ZipFile(out) as z:
        root = ET.fromstring(z.read(ssp.SSD_NAME))
    system = root.find(q("ssd", "System"))
    assert {c.get("name") for c in system.find(q("ssd", "Elements"))} == {"guideway", "car1",
                                                                           "ctrl1"}
    assert len(system.find(q("ssd", "Connections"))) == 30
    alg = root.find(f"{q('ssd', 'DefaultExperiment')}/{q('ssd', 'Annotations')}/"
                    f"{q('ssc', 'Annotation')}/{q('osp', 'Algorithm')}")
    assert float(alg[0].get("baseStepSize")) == 0.0005         # the run's cosim.step_s


# --------------------------------------------------------------------------------------------
# libcosim
# --------------------------------------------------------------------------------------------

def _libcosim():
    pytest.importorskip("libcosimpy")
    import tempfile

    from orchestrator.cosim.instances import loadable_path
    if not loadable_path(tempfile.gettempdir()):
        # libcosim unzips the FMUs into TMPDIR itself: pythonfmu's fmi2Instantiate crashes
        # (SIGSEGV) on such a path, and would take the test session with it
        pytest.skip(f"TMPDIR {tempfile.gettempdir()!r} has characters other than ASCII letters, "
                    f"digits, _ . - /: libcosim would crash in fmi2Instantiate")
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    log_output_level(CosimLogLevel.ERROR)
    from libcosimpy import CosimExecution, CosimObserver, CosimSlave
    from libcosimpy._internal import get_last_error_message
    return CosimExecution.CosimExecution, CosimObserver.CosimObserver, CosimSlave, \
        get_last_error_message


def _ns(seconds):
    n = round(seconds * 1e9)
    assert abs(n - seconds * 1e9) < 1e-3
    return n


def _run(ex, sc, h, n_samples):
    """Step ``ex`` at ``h`` and record gaps, midspan and positions every DT (samples 1..n-1)."""
    _, Observer, _, err = _libcosim()
    idx = {s.name.decode(): s.index for s in ex.slave_infos()}
    vr = {n: {v.name.decode(): v.reference for v in ex.slave_variables(i)}
          for n, i in idx.items()}
    obs = Observer.create_last_value()
    assert ex.add_observer(obs)
    nc = sc.train.n_cars
    per = round(DT / h)
    assert abs(per * h - DT) < 1e-15
    z0 = sc.train.car.z0
    gap = np.zeros((n_samples, 3 * nc))
    pos = np.zeros((n_samples, 3 * nc))
    mid = np.zeros((n_samples, sc.line.n_spans_total))
    gvr = [[vr[f"car{k + 1}"][f"airgap_{j}"] for j in (1, 2, 3)] for k in range(nc)]
    pvr = [[vr[f"car{k + 1}"][f"position_{j}"] for j in (1, 2, 3)] for k in range(nc)]
    mvr = [vr["guideway"][f"midspan_{m + 1}"] for m in range(mid.shape[1])]
    t0 = time.perf_counter()
    for i in range(1, n_samples):
        assert ex.step(per), f"libcosim step failed at sample {i}: {err()}"
        for k in range(nc):
            c = idx[f"car{k + 1}"]
            gap[i, 3 * k:3 * k + 3] = np.array(obs.last_real_values(c, gvr[k])) - z0
            pos[i, 3 * k:3 * k + 3] = obs.last_real_values(c, pvr[k])
        mid[i] = obs.last_real_values(idx["guideway"], mvr)
    wall = time.perf_counter() - t0
    status = ex.status()
    assert status.current_time == _ns((n_samples - 1) * DT)
    return {"gap": gap, "pos": pos, "mid": mid, "wall": wall, "obs": obs, "idx": idx, "vr": vr,
            "ex": ex}


@pytest.fixture(scope="module")
def ssp_runs(sc, ssp_file, reference):
    Execution, _, _, err = _libcosim()
    n = len(reference.time)
    out = {}
    for h in STEPS:
        ex = Execution.from_ssp_file(str(ssp_file), step_size=_ns(h))
        assert ex is not None, err()
        out[h] = _run(ex, sc, h, n)
    return out


def _errors(run, ref):
    s = slice(1, None)                # t = 0: both in static equilibrium, not sampled
    eg = run["gap"][s] - ref.gap[s]
    em = run["mid"][s] - ref.midspan[s]
    return {"gap_max": np.abs(eg).max(), "gap_rms": math.sqrt(np.mean(eg ** 2)),
            "mid_max": np.abs(em).max()}


@pytest.mark.slow  # minutes on 2 cores; CI runs a representative subset (-m slow runs it)
def test_libcosim_runs_the_ssp_second_order_in_the_step(sc, reference, ssp_runs):
    """libcosim's fixed-step master on these FMUs is second order: halving the step divides
    the error by four.

    Its algorithm steps every FMU from the values at t_k and transfers each output once after
    the step. The FMUs take every input with derivative inputs (the surface, voltage, force
    and gap rates, which the SSP connects too) as a polynomial from when it was set, and their
    outputs after the step are those at its end: an output read after the step is the one at
    t_k+1 with the inputs extrapolated along their rates, O(h^2) wrong, instead of one step
    late. So libcosim gets the project's jacobi.
    """
    ref = reference
    e = {h: _errors(ssp_runs[h], ref) for h in STEPS}
    peak_gap = np.abs(ref.gap).max()
    peak_mid = np.abs(ref.midspan).max()
    h1, h2 = STEPS
    print(f"\nreference: peak gap fluctuation {peak_gap * 1e3:.3f} mm, peak midspan "
          f"{peak_mid * 1e3:.3f} mm, {ref.info['test_wall_s']:.1f} s")
    for h in STEPS:
        print(f"libcosim SSP h = {h * 1e3:g} ms: gap max {e[h]['gap_max'] * 1e3:.4f} mm "
              f"({e[h]['gap_max'] / peak_gap:.1%} of peak), "
              f"gap rms {e[h]['gap_rms'] * 1e3:.4f} mm, "
              f"midspan max {e[h]['mid_max'] * 1e3:.5f} mm, wall {ssp_runs[h]['wall']:.1f} s")
    ratios = {k: e[h1][k] / e[h2][k] for k in e[h1]}
    print("error ratios h/(h/2): " + ", ".join(f"{k} {v:.2f}" for k, v in ratios.items()))
    # Richardson: for a second-order method y_h - y_{h/2} ~ 3 e(h/2), an error estimate that
    # needs no reference; it must agree with the measured error of the finer run
    d = ssp_runs[h1]["gap"][1:] - ssp_runs[h2]["gap"][1:]
    rich = math.sqrt(np.mean(d ** 2)) / 3.0
    print(f"Richardson estimate of the h/2 rms gap error {rich * 1e3:.5f} mm, measured "
          f"{e[h2]['gap_rms'] * 1e3:.5f} mm")

    # second order: e(h)/e(h/2) = 4 (1 + O(h)); measured 4.05 (gap rms) and 3.99 (midspan
    # max). The max norm of the gap error picks the worst of 2500 samples, whose place moves
    # with h (measured 7.4): only a loose bound. A first-order master gives 2.
    assert 3.2 < ratios["gap_rms"] < 4.8
    assert 3.2 < ratios["mid_max"] < 4.8
    assert ratios["gap_max"] > 2.8
    # exact second order gives 1 (measured 0.97); 30 % for the higher-order terms
    assert 0.7 < e[h2]["gap_rms"] / rich < 1.3
    # bounds from the measured second-order constants (C_GAP, C_MID at the top) with 30 %
    # margin: 0.08 mm per ms^2 is 1.8 % of the peak gap per ms^2
    for h in STEPS:
        assert e[h]["gap_max"] < 1.3 * C_GAP * h ** 2
        assert e[h]["mid_max"] < 1.3 * C_MID * h ** 2


def test_libcosim_takes_the_step_from_the_osp_annotation(ssp_file):
    """Without a step of its own, libcosim runs the fixed step written in the annotation."""
    Execution, _, _, err = _libcosim()
    ex = Execution.from_ssp_file(str(ssp_file))          # refuses a malformed annotation
    assert ex.step(3), err()
    assert ex.status().current_time == 3 * _ns(ssp.DEFAULT_STEP)


@pytest.mark.slow  # minutes on 2 cores; CI runs a representative subset (-m slow runs it)
def test_libcosim_applies_the_parameter_bindings(sc, ssp_runs, reference):
    """Every bound parameter reached its instance (libcosim only warns about a failed one)."""
    run = ssp_runs[STEPS[0]]
    obs, idx, vr = run["obs"], run["idx"], run["vr"]
    table = ssp.component_table(sc)
    assert set(idx) == {name for name, _, _ in table}
    for name, kind, params in table:
        ports = {p.name: p for p in CLASSES[kind].PARAMETERS}
        for pname, value in params.items():
            t = ports[pname].type
            ref_ = [vr[name][pname]]
            if t == "Real":
                got = obs.last_real_values(idx[name], ref_)[0]
            elif t == "Integer":
                got = obs.last_integer_values(idx[name], ref_)[0]
            elif t == "Boolean":
                got = bool(obs.last_boolean_values(idx[name], ref_)[0])
            else:
                got = obs.last_string_values(idx[name], ref_)[0].decode()
            assert got == value, (name, pname, got, value)
    # the magnets move where the scenario puts them (initial_position and speed of each car)
    t = reference.time
    np.testing.assert_allclose(run["pos"][1:], sc.positions(t[1:]), rtol=0, atol=1e-9)


def _add_system_by_api(ex, sc, built):
    """The system through libcosimpy's own API: slaves, initial values, connections."""
    _, _, Slave, err = _libcosim()
    idx, vr = {}, {}
    for name, kind, params in ssp.component_table(sc):
        i = ex.add_local_slave(Slave.CosimLocalSlave(str(built[kind]), name))
        assert i >= 0, err()
        idx[name] = i
        vr[name] = {v.name.decode(): v.reference for v in ex.slave_variables(i)}
        ports = {p.name: p for p in CLASSES[kind].PARAMETERS}
        for pname, value in params.items():
            t, r = ports[pname].type, vr[name][pname]
            ok = {"Real": lambda: ex.real_initial_value(i, r, float(value)),
                  "Integer": lambda: ex.integer_initial_value(i, r, int(value)),
                  "Boolean": lambda: ex.boolean_initial_value(i, r, bool(value)),
                  "String": lambda: ex.string_initial_value(i, r, str(value))}[t]()
            assert ok, f"{name}.{pname}: {err()}"
    for a, ca, b, cb in ssp.connections(sc.train.n_cars):
        rc = ex.connect_real_variables(idx[a], vr[a][ca], idx[b], vr[b][cb])
        assert rc == 0, f"{a}.{ca} -> {b}.{cb}: {err()}"


@pytest.mark.slow  # minutes on 2 cores; CI runs a representative subset (-m slow runs it)
def test_libcosimpy_api_system_matches_the_ssp_run(sc, built, reference, ssp_runs):
    Execution, _, _, err = _libcosim()
    h = STEPS[0]
    ex = Execution.from_step_size(_ns(h))
    _add_system_by_api(ex, sc, built)
    api = _run(ex, sc, h, len(reference.time))
    ssp_run = ssp_runs[h]
    d_gap = np.abs(api["gap"] - ssp_run["gap"]).max()
    d_mid = np.abs(api["mid"] - ssp_run["mid"]).max()
    print(f"\nlibcosimpy API vs SSP at h = {h * 1e3:g} ms: gap {d_gap:.3g} m, midspan "
          f"{d_mid:.3g} m, wall {api['wall']:.1f} s")
    # the same FMUs, parameters, connections and algorithm: the same arithmetic, so the runs
    # agree to round-off. 1e-12 m is 5e-8 of the 0.02 mm co-simulation error and 2e-10 of
    # the 4.5 mm peak gap; double round-off over 2500 steps is ~1e-16 m
    assert d_gap < 1e-12 and d_mid < 1e-12
    np.testing.assert_array_equal(api["pos"], ssp_run["pos"])


def test_libcosim_runs_the_baseline(built, reference_cache, tmp_path):
    """The paper's baseline (2 cars, six 25 m girders, the default lead-in) exported as SSP
    and run by libcosim at 0.5 ms: its gaps and midspan deflections agree with the
    monolithic reference within the second-order error the step explains, with the constants
    measured on the short scenario above (C_GAP, C_MID per ms^2) and a factor 2 for the longer
    run (seven girder joints and ends against two, where the extrapolated surface misses a
    change of slope, and the worst of 20000 samples; measured 1.6 and 0.9)."""
    Execution, _, _, err = _libcosim()
    sc_b, ref = reference_cache()
    h = 5e-4
    path = ssp.export_ssp(sc_b, built, tmp_path / "baseline.ssp")
    ex = Execution.from_ssp_file(str(path), step_size=_ns(h))
    assert ex is not None, err()
    run = _run(ex, sc_b, h, len(ref.time))
    e = _errors(run, ref)
    print(f"\nlibcosim baseline h = 0.5 ms: gap max {e['gap_max'] * 1e3:.4f} mm "
          f"({e['gap_max'] / np.abs(ref.gap).max():.1%} of peak), midspan max "
          f"{e['mid_max'] * 1e3:.5f} mm, wall {run['wall']:.1f} s")
    np.testing.assert_allclose(run["pos"][1:], sc_b.positions(ref.time[1:]), atol=1e-9)
    assert e["gap_max"] < 2.0 * C_GAP * h ** 2
    assert e["mid_max"] < 2.0 * C_MID * h ** 2


def test_libcosim_runs_the_pid_system(built, reference_cache, tmp_path):
    """With ``controller.kind = "pid"`` the export puts MaglevPIDController.fmu in the
    controllers' place with its gains bound, and libcosim runs it: at 1 ms (its jacobi) the
    gaps agree with the monolithic reference of the PID law as the orchestrator's own jacobi
    does at that step (the same algorithm: their errors agree to 2 %; measured 0.0474 mm
    both, 0.97 % of the peak gap; bound 2 % of the peak)."""
    from orchestrator.cosim.run import cosimulate

    Execution, _, _, err = _libcosim()
    # the PID run of tests/test_run_cli.py (one car, one girder): one reference per session
    sets = ['controller.kind="pid"', "guideway.girders=1", "guideway.lead_in_m=20",
            "guideway.lead_out_m=2", "train.cars=1"]
    sc_p, ref = reference_cache(*sets, rtol=1e-7)      # the tolerance of that test
    path = ssp.export_ssp(sc_p, built, tmp_path / "pid.ssp")
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read(ssp.SSD_NAME))
        assert "resources/MaglevPIDController.fmu" in z.namelist()
    comps = {c.get("name"): c for c in root.find(q("ssd", "System")).find(q("ssd", "Elements"))}
    assert comps["ctrl1"].get("source") == "resources/MaglevPIDController.fmu"
    bound = {p.get("name") for p in comps["ctrl1"].iter(q("ssv", "Parameter"))}
    assert {"kp", "kd", "ki", "kc", "tau_a", "load"} <= bound
    h = 1e-3
    ex = Execution.from_ssp_file(str(path), step_size=_ns(h))
    assert ex is not None, err()
    run = _run(ex, sc_p, h, len(ref.time))
    e = _errors(run, ref)
    jac, _, _ = cosimulate(sc_p, method="jacobi", step=h, in_process=True)
    ej = np.abs(jac.gap[1:] - ref.gap[1:]).max()
    peak = np.abs(ref.gap).max()
    print(f"\nlibcosim PID h = 1 ms: gap max error {e['gap_max'] * 1e3:.4f} mm "
          f"({e['gap_max'] / peak:.2%} of peak), orchestrator jacobi {ej * 1e3:.4f} mm")
    assert e["gap_max"] == pytest.approx(ej, rel=0.02)
    assert e["gap_max"] < 0.02 * peak


def test_libcosim_runs_a_line_from_a_girder_table(built, tmp_path):
    """A mixed line (25 m and 30 m simple spans, a 2 x 25 m unit with 2 % damping) exported
    with its table as the guideway's girder_table String parameter: libcosim at 0.5 ms
    gives the midspans of every span of it (five, not the uniform line's six) and agrees with
    the monolithic reference of that line within the second-order bounds of the baseline's
    test (C_GAP, C_MID, with its factor 2)."""
    from maglev import config as mconfig
    from maglev import scenario as mscenario
    from maglev.reference import solve_reference

    Execution, _, _, err = _libcosim()
    cfg = tmp_path / "mixed.toml"
    cfg.write_text("[train]\ncars = 1\n[guideway]\nlead_in_m = 20\nlead_out_m = 2\n"
                   "[[guideway.groups]]\ncount = 1\nspan_m = 25.0\n"
                   "[[guideway.groups]]\ncount = 1\nspan_m = 30.0\n"
                   "[[guideway.groups]]\ncount = 1\nspan_m = 25.0\nspans_per_girder = 2\n"
                   "damping_ratio = 0.02\n")
    sc_m = mscenario.build(mconfig.load(cfg))
    ref = solve_reference(sc_m)
    h = 5e-4
    path = ssp.export_ssp(sc_m, built, tmp_path / "mixed.ssp")
    ex = Execution.from_ssp_file(str(path), step_size=_ns(h))
    assert ex is not None, err()
    run = _run(ex, sc_m, h, len(ref.time))
    assert run["mid"].shape[1] == ref.midspan.shape[1] == 4
    e = _errors(run, ref)
    print(f"\nlibcosim mixed line h = 0.5 ms: gap max {e['gap_max'] * 1e3:.4f} mm, midspan max "
          f"{e['mid_max'] * 1e3:.5f} mm (peak {np.abs(ref.midspan).max() * 1e3:.3f} mm)")
    assert np.abs(ref.midspan).max() > 5e-3
    assert e["gap_max"] < 2.0 * C_GAP * h ** 2
    assert e["mid_max"] < 2.0 * C_MID * h ** 2
