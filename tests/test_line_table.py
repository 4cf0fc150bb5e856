"""A line of girders from a table (issue 21, item 1), end to end.

A short mixed line (25 m and 30 m simple spans and one 2-span unit of 2 x 25 m with its own
damping) through every layer: the configuration (``[[guideway.groups]]`` or ``guideway.table``,
refused beside a uniform girder key), the line model against an independent assembly, the
guideway FMU (the table as its ``girder_table`` String parameter) against the component, the
lazily advanced mixed girders against always-stepped ones, the co-simulation against the
monolithic reference, the per-girder metrics and ``line.png``, and every command's acceptance
or refusal (exit 2, one line) of a table.
"""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from maglev import config, scenario
from maglev.components import GuidewayComponent
from maglev.components.mapping import component_parameters
from maglev.errors import ConfigError, DataFileError, ParameterError
from maglev.girder_table import decode, encode, girders_of_config
from maglev.modes import girder_modes
from maglev.parameters import GirderParams

from guideway_replay import replay_twice

GROUPS = """
[[guideway.groups]]
count = 2
span_m = 25.0
[[guideway.groups]]
count = 1
span_m = 30.0
[[guideway.groups]]
count = 1
span_m = 25.0
spans_per_girder = 2
damping_ratio = 0.02
"""
CSV_HEADER = "span_m,spans_per_girder,deflection_ratio,EI_Nm2,mass_per_length_kg_m,damping_ratio\n"
CSV_ROWS = "25,1,1500,,0,0.01\n" * 2 + "30,1,1500,,0,0.01\n25,2,1500,,0,0.02\n"


@pytest.fixture
def mixed_toml(tmp_path):
    f = tmp_path / "mixed.toml"
    f.write_text(GROUPS)
    return f


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "orchestrator", *args], capture_output=True,
                          text=True, timeout=300)


def assert_refused(proc, *words):
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip()
    assert "Traceback" not in proc.stderr
    assert len(err.splitlines()) == 1, err
    for w in words:
        assert w in err, err


# --- the configuration ----------------------------------------------------------------------

def test_groups_and_csv_give_the_same_line(tmp_path, mixed_toml):
    (tmp_path / "line.csv").write_text(CSV_HEADER + CSV_ROWS)
    c2 = tmp_path / "csv.toml"
    c2.write_text('[guideway]\ntable = "line.csv"\n')          # relative to the TOML file
    a = girders_of_config(config.load(mixed_toml))
    b = girders_of_config(config.load(c2))
    assert a == b and len(a) == 4
    assert a[2].span_m == 30.0 and a[3].n_spans == 2 and a[3].damping_ratio == 0.02
    assert girders_of_config(config.load(None)) is None
    # the FMU's text gives back exactly the same girders (numbers resolved and exact)
    assert decode(encode(a)) == a
    assert encode(a).count(";") == 2                              # runs of equal girders


@pytest.mark.parametrize("extra,words", [
    ("[guideway]\ngirders = 8\n", ["guideway.girders = 8", "guideway.groups"]),
    ("[guideway]\nspan_m = 30.0\n", ["guideway.span_m", "both describe the girders"]),
    ("[guideway]\ndamping_ratio = 0.02\n", ["guideway.damping_ratio"]),
    ('[guideway]\ntable = "x.csv"\n', ["guideway.table and guideway.groups"]),
])
def test_a_table_beside_a_uniform_key_is_refused(tmp_path, extra, words):
    f = tmp_path / "c.toml"
    f.write_text(extra + GROUPS)
    with pytest.raises(ConfigError) as e:
        config.load(f)
    for w in words:
        assert w in str(e.value)


def test_table_deflection_ratio_sets_every_girder(mixed_toml):
    g = girders_of_config(config.load(mixed_toml, ["guideway.table_deflection_ratio=2500"]))
    assert all(x.deflection_ratio == 2500.0 for x in g)
    assert g[2] == GirderParams(span_m=30.0, deflection_ratio=2500.0)   # EI and mass follow
    with pytest.raises(ConfigError, match="table_deflection_ratio is for a girder table"):
        config.load(None, ["guideway.table_deflection_ratio=2500"])


@pytest.mark.parametrize("text,words", [
    ("1,25.0,1,1500.0,7e9,2840.0,0.01", ["girder_table: row 1 has 7 fields"]),
    ("1,4.0,1,1500.0,7e9,2840.0,0.01,6", ["girder_table: row 1", "guideway.span_m"]),
    ("0,25.0,1,1500.0,7e9,2840.0,0.01,6", ["row 1: count = 0"]),
    ("1,x,1,1500.0,7e9,2840.0,0.01,6", ["not a number"]),
])
def test_the_fmu_refuses_a_bad_girder_table(text, words):
    with pytest.raises(ParameterError) as e:
        GuidewayComponent({"girder_table": text})
    for w in words:
        assert w in str(e.value)


# --- the line model --------------------------------------------------------------------------

def test_the_line_model_equals_an_independent_assembly(mixed_toml):
    """Phi, the midspans, the supports and the static envelope of the mixed line against
    the girders' own mode sets assembled here (block by block, by hand)."""
    sc = scenario.build(config.load(mixed_toml))
    line = sc.line
    gs = sc.girders
    ms = [girder_modes(g.span_m, g.n_spans, g.EI, g.mass_per_length, g.n_modes) for g in gs]
    starts = np.concatenate([[0.0], np.cumsum([g.length_m for g in gs])])
    np.testing.assert_array_equal(line.starts, starts)
    np.testing.assert_allclose(line.support_positions(),
                               [0, 25, 50, 80, 105, 130], rtol=0, atol=1e-12)
    x = np.linspace(-3.0, 133.0, 401)
    P, dP = line.Phi_dPhi(x)
    Pr = np.zeros_like(P)
    dPr = np.zeros_like(P)
    col = 0
    for g, m in enumerate(ms):
        p, dp = m.phi_dphi(x - starts[g])
        Pr[:, col:col + m.n_modes], dPr[:, col:col + m.n_modes] = p, dp
        col += m.n_modes
    assert col == line.n_q == 6 + 6 + 6 + 12
    np.testing.assert_array_equal(P, Pr)
    np.testing.assert_array_equal(dP, dPr)
    q = np.random.default_rng(1).normal(size=line.n_q)
    mids = line.midspan_positions()
    np.testing.assert_allclose(mids, [12.5, 37.5, 65.0, 92.5, 117.5])
    np.testing.assert_allclose(line.midspan_deflection(q), line.Phi(mids) @ q, rtol=1e-13,
                               atol=0)
    # the damping of every mode is its girder's
    zeta = line.damping / (2.0 * line.omega)
    np.testing.assert_allclose(zeta, [0.01] * 18 + [0.02] * 12, rtol=1e-14)
    # the static envelope of each span: the same girder alone gives the same (to the grid)
    env = sc.static_envelope()
    one = scenario.build(config.load(None, ["guideway.girders=1", "guideway.span_m=30"]))
    assert env[2] == pytest.approx(one.static_envelope()[0], rel=1e-9)
    assert env[0] == pytest.approx(env[1], rel=1e-12) and env[3] == pytest.approx(env[4], rel=1e-6)


# --- the guideway component and its FMU --------------------------------------------------------

def _inputs(t, xf, n_mag=3):
    F = 8e4 * (1.0 + 0.2 * np.sin(9.0 * t + np.arange(n_mag)))
    Fr = 8e4 * 1.8 * np.cos(9.0 * t + np.arange(n_mag))
    u = np.zeros(36)
    u[24:36] = -1e6
    u[0:n_mag], u[12:12 + n_mag] = F, Fr
    u[24:24 + n_mag] = xf - 2.4 * np.arange(n_mag)
    return u


def _table_params(**kw):
    gs = (GirderParams(span_m=25.0),) * 2 + (GirderParams(span_m=30.0, damping_ratio=0.05),
                                             GirderParams(span_m=25.0, n_spans=2,
                                                          damping_ratio=0.03))
    p = dict(girder_table=encode(gs), roughness_level="normal", speed=30.0,
             roughness_start=-50.0, roughness_end=400.0, fade_in_length=5.0)
    p.update(kw)
    return p


def test_lazily_advanced_mixed_girders_equal_the_stepped_ones():
    """Magnets cross the 25 m, 30 m and 2 x 25 m girders; in the lazy line each girder the
    magnets have left is advanced exactly, in its twin a port without force keeps every
    girder stepped at every step: midspans, modal state and the surface under a port set
    on a free girder agree to rounding (1e-11 of the peak over 6000 steps)."""
    lazy = GuidewayComponent(_table_params())
    stepped = GuidewayComponent(_table_params())
    assert not lazy._uniform and len(lazy._types) == 3
    H, n = 1e-3, 6000
    a = np.empty((n, 5))
    b = np.empty((n, 5))
    parks = np.array([12.5, 37.5, 65.0, 92.5, 117.5])     # a port on every girder (no force)
    for k in range(n):
        t = k * H
        xf = 5.0 + 30.0 * t
        for g, out, park in ((lazy, a, False), (stepped, b, True)):
            u = _inputs(t, xf)
            if park:
                u[27:32] = parks                    # stays put: unused ports do not move
            g.set_inputs(u)
            out[k] = g.output_vector()[24:29]
            g.do_step(t, H)
    assert lazy._lohi[1] > lazy._lohi[0] and stepped._lohi == (0, 0)
    peak = np.abs(b).max()
    assert np.abs(b[-1000:, 0]).max() > 0.01 * peak      # girder 1 vibrates freely by then
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-11 * peak)
    np.testing.assert_allclose(lazy.q, stepped.q, rtol=0, atol=1e-11 * np.abs(stepped.q).max())
    np.testing.assert_allclose(lazy.qd, stepped.qd, rtol=0,
                               atol=1e-11 * np.abs(stepped.qd).max())
    for g in (lazy, stepped):
        g.set_input("position_9", 70.0)               # on the free 30 m girder
    np.testing.assert_allclose(lazy.output("surface_9"), stepped.output("surface_9"), rtol=0,
                               atol=1e-11 * peak)


def test_restore_of_a_mixed_line_repeats_bit_for_bit():
    g = GuidewayComponent(_table_params())
    for k in range(1500):
        g.set_inputs(_inputs(g.t, 5.0 + 30.0 * g.t))
        g.do_step(g.t, 1e-3)
    s = g.get_state()
    # the damping ratio changed at step 500: every girder's
    runs = replay_twice(g, s, 1500, 1e-3, lambda t: _inputs(t, 5.0 + 30.0 * t), change_at=500)
    np.testing.assert_array_equal(runs[0], runs[1])


def test_the_table_through_the_fmu_equals_the_component(fmus, mixed_toml):
    """The guideway FMU loaded by fmpy, given the mixed line's parameters (the table as its
    girder_table String), steps exactly as the component built from the same parameters."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    sc = scenario.build(config.load(mixed_toml))
    p = component_parameters(sc)["guideway"]
    assert p["girder_table"] and p["girders"] == 6          # the uniform keys at default
    comp = GuidewayComponent(p)
    md = read_model_description(fmus["guideway"])
    vars_ = {v.name: v for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmus["guideway"]),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="gw")
    fmu.instantiate()
    try:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        for k, v in p.items():
            var = vars_[k]
            {"Real": fmu.setReal, "Integer": fmu.setInteger, "Boolean": fmu.setBoolean,
             "String": fmu.setString}[var.type]([var.valueReference], [v])
        fmu.exitInitializationMode()
        ins = [vars_[f"{n}_{k}"].valueReference for n in ("force", "force_rate", "position")
               for k in range(1, 13)]
        outs = [vars_[f"{n}_{k}"].valueReference for n, m in
                (("surface", 12), ("surface_rate", 12), ("midspan", sc.line.n_spans_total))
                for k in range(1, m + 1)]
        H = 2e-3
        V = sc.V
        worst = 0.0
        peak = 0.0
        for k in range(int(140.0 / V / H)):
            t = k * H
            u = _inputs(t, -3.0 + V * t)
            fmu.setReal(ins, list(u))
            comp.set_inputs(u)
            y_f = np.array(fmu.getReal(outs))
            y_c = comp.output_vector()[np.r_[0:24, 24:24 + sc.line.n_spans_total]]
            worst = max(worst, np.abs(y_f - y_c).max())
            peak = max(peak, np.abs(y_c[24:]).max())
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=H)
            comp.do_step(t, H)
        assert peak > 1e-3                                   # the girders do deflect
        assert worst == 0.0                                  # the same code, the same numbers
    finally:
        fmu.terminate()
        fmu.freeInstance()


# --- the co-simulation against the reference ---------------------------------------------------

@pytest.fixture(scope="module")
def mixed_runs(tmp_path_factory):
    """``run`` and ``reference`` of the mixed line through the command line (the FMUs built
    into the run's own folder)."""
    d = tmp_path_factory.mktemp("mixed")
    cfg = d / "mixed.toml"
    cfg.write_text(GROUPS)
    out = {}
    for cmd in ("reference", "run"):
        extra = ["--fmus", str(d / "fmus")] if cmd == "run" else []
        p = run_cli(cmd, str(cfg), "--out", str(d / cmd), *extra)
        assert p.returncode == 0, p.stderr
        out[cmd] = (json.loads((d / cmd / "summary.json").read_text()), d / cmd)
    return out


def test_mixed_line_cosimulation_agrees_with_the_reference(mixed_runs):
    """The default co-simulation (loop, error-controlled, its steps ending where a magnet
    reaches a support of the mixed spans) against the monolithic reference: max gap within
    0.5 %, DMF within 0.2 %, on the whole line and girder by girder (measured 0.23 % and
    0.005 %)."""
    ref, _ = mixed_runs["reference"]
    run, _ = mixed_runs["run"]
    assert run["airgap_max_mm"] == pytest.approx(ref["airgap_max_mm"], rel=5e-3)
    assert run["dmf_max"] == pytest.approx(ref["dmf_max"], rel=2e-3)
    assert len(ref["dmf"]) == len(run["dmf"]) == 4
    np.testing.assert_allclose(run["dmf"], ref["dmf"], rtol=2e-3)
    np.testing.assert_allclose(run["airgap_max_per_girder_mm"], ref["airgap_max_per_girder_mm"],
                               rtol=5e-3)
    assert max(ref["airgap_max_per_girder_mm"]) == pytest.approx(ref["airgap_max_mm"], rel=1e-12)
    assert ref["girder_start_m"] == [0.0, 25.0, 50.0, 80.0]


def test_the_summary_gives_every_girders_lowest_frequency(mixed_runs, mixed_toml):
    """``first_frequency_per_girder_hz`` against the closed form of a simply supported span,
    pi / (2 L^2) sqrt(EI / m): the single spans' sine modes to rounding (1e-9); the two-span
    girder's lowest mode is the antisymmetric one, whose middle support is a node, so it has
    the frequency of one of its spans, to its finite elements' discretisation (measured
    1.3e-8; 1e-6 allowed); ``girder_frequencies_hz`` stays the first girder's."""
    girders = girders_of_config(config.load(str(mixed_toml)))
    f1 = [math.pi / (2.0 * g.span_m ** 2) * math.sqrt(g.EI / g.mass_per_length) for g in girders]
    for cmd in ("run", "reference"):
        s, _ = mixed_runs[cmd]
        got = s["first_frequency_per_girder_hz"]
        np.testing.assert_allclose(got[:3], f1[:3], rtol=1e-9)
        assert got[3] == pytest.approx(f1[3], rel=1e-6)
        assert s["girder_frequencies_hz"][0] == pytest.approx(f1[0], rel=1e-9)


def test_run_and_reference_write_the_line_figure(mixed_runs):
    for cmd in ("run", "reference"):
        _, d = mixed_runs[cmd]
        assert (d / "line.png").stat().st_size > 10_000
        head = (d / "timeseries.csv").open().readline().strip().split(",")
        mids = [h for h in head if h.endswith("_midspan_mm")]
        assert mids[-2:] == ["girder4_span1_midspan_mm", "girder4_span2_midspan_mm"]


def test_the_uniform_line_writes_no_line_figure(tmp_path):
    p = run_cli("reference", "--set", "guideway.girders=1", "--set", "train.cars=1",
                "--set", "guideway.lead_in_m=20", "--set", "guideway.lead_out_m=2",
                "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    assert not (tmp_path / "line.png").exists()


# --- every command, and its refusals -----------------------------------------------------------

def test_export_ssp_carries_the_table(fmus, mixed_toml, tmp_path):
    import xml.etree.ElementTree as ET
    import zipfile

    from orchestrator.fmu import ssp
    out = tmp_path / "m.ssp"
    p = run_cli("export-ssp", str(mixed_toml), "--out", str(out), "--fmus",
                str(fmus["guideway"].parent))
    assert p.returncode == 0, p.stderr
    with zipfile.ZipFile(out) as z:
        root = ET.fromstring(z.read(ssp.SSD_NAME))
    vals = {e.get("name"): e for e in root.iter("{%s}Parameter" % ssp.NS["ssv"])}
    text = vals["girder_table"][0].get("value")
    assert decode(text) == girders_of_config(config.load(mixed_toml))


def test_study_plans_a_table_and_refuses_a_series_it_fixes(mixed_toml, tmp_path, capsys):
    from orchestrator.cli import main
    from orchestrator.studies.plan import load_config, plan
    base, over = load_config(str(mixed_toml), [])
    cases = plan("speed", base, over, version="x")
    assert cases and all(scenario.build(c["config"]).line.n_girders == 4 for c in cases
                         if not c["config"]["guideway"]["rigid"])
    out = tmp_path / "o"
    assert main(["study", "deflection-ratio", str(mixed_toml), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "guideway.deflection_ratio" in err, err
    assert "study deflection-ratio" in err and not out.exists()


def test_criterion_probes_every_girder_of_the_table(mixed_toml):
    from orchestrator.studies.criterion import girder_figures
    base = config.load(mixed_toml)
    f = girder_figures(base, 2000.0)
    assert f["EI_N_m2"] == pytest.approx(GirderParams(span_m=25.0, deflection_ratio=2000.0).EI)
    c = config.merge(base, {"guideway": {"table_deflection_ratio": 2000.0}})
    assert all(g.deflection_ratio == 2000.0 for g in scenario.build(c).girders)


@pytest.mark.parametrize("command", ["run", "reference", "export-ssp", "study", "criterion"])
def test_every_command_refuses_a_bad_table_with_one_line(tmp_path, command):
    (tmp_path / "line.csv").write_text(CSV_HEADER + CSV_ROWS + "25,4,1500,,0,0.01\n")
    cfg = tmp_path / "c.toml"
    cfg.write_text('[guideway]\ntable = "line.csv"\n')
    args = {"run": ["run", str(cfg), "--out", str(tmp_path / "o")],
            "reference": ["reference", str(cfg), "--out", str(tmp_path / "o")],
            "export-ssp": ["export-ssp", str(cfg), "--out", str(tmp_path / "o.ssp")],
            "study": ["study", "speed", str(cfg), "--out", str(tmp_path / "o")],
            "criterion": ["criterion", str(cfg), "--max-gap-mm", "4", "--speed-kmh", "110",
                          "--out", str(tmp_path / "o")]}[command]
    assert_refused(run_cli(*args), "line.csv: line 6", "spans_per_girder = 4",
                   "allowed [1, 3]")
    assert not (tmp_path / "o").exists()


def test_a_missing_table_and_a_conflict_are_refused_at_the_command_line(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[guideway]\ntable = "nope.csv"\n')
    assert_refused(run_cli("reference", str(cfg), "--out", str(tmp_path / "o")),
                   "nope.csv", "not found")
    cfg.write_text(GROUPS)
    assert_refused(run_cli("run", str(cfg), "--set", "guideway.girders=3", "--out",
                           str(tmp_path / "o")), "guideway.girders = 3", "guideway.groups")


@pytest.mark.parametrize("command,words", [
    ("compare-controllers", ("compare-controllers sets guideway.deflection_ratio",
                             "girder table")),
    ("stability", ("stability analyses loops of girders of the uniform line", "girder table"))])
def test_commands_that_vary_the_girders_refuse_a_table(tmp_path, command, words):
    """compare-controllers sets every case's deflection ratio and stability sets each loop's
    girder count: on a table they refuse it in one line that says why (not a line about a
    key the user did not set)."""
    (tmp_path / "line.csv").write_text(CSV_HEADER + CSV_ROWS)
    cfg = tmp_path / "c.toml"
    cfg.write_text('[guideway]\ntable = "line.csv"\n')
    # an FMU folder of its own, missing: the refusal comes before any build (a fresh clone
    # has no build/fmus either)
    assert_refused(run_cli(command, str(cfg), "--fmus", str(tmp_path / "fmus"), "--out",
                           str(tmp_path / "o")), *words)
    assert not (tmp_path / "o").exists() and not (tmp_path / "fmus").exists()
