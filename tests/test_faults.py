"""Fault injection (issue 12): every fault class of ``docs/faults.md`` provoked, with the exit
code, the one-line message and what is on disk asserted.

The faults come from real FMUs: the project's own (built once per session), a foreign
controller with selectable faults (``tests/foreign/faulty_controller_fmu.py``: NaN output,
failing initialisation, refused state, failing fmi2GetReal, a SIGINT from inside its own
step), and malformed copies of a built FMU (truncated, not a zip, no modelDescription.xml, no
binary for this platform, FMI 1.0, broken XML). Most cases call ``orchestrator.cli.main`` in
this process (the same code as ``python -m orchestrator`` without a process start, about 2 s
each under load); the interrupts from outside run the CLI in a subprocess.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from maglev import config, interrupt, scenario
from maglev.errors import DataFileError, FMUError, OutputError, ParameterError
from maglev.report import atomic_write, check_output_dir, check_output_file, write_all

SHORT = ["guideway.girders=1", "guideway.lead_in_m=20", "guideway.lead_out_m=2"]
# one car: three FMU instances to load instead of five (loading dominates these runs)
# the fault times below sit on gauss-seidel's 6 ms grid: the fixed step, not the controlled one
SETS = sum((["--set", s] for s in SHORT + ["train.cars=1", "cosim.method=gauss-seidel",
                                           "cosim.step_s=0.006"]), [])


@pytest.fixture
def cli(capsys):
    """``main(argv)`` in this process: (exit code, stdout, stderr). The signal handlers it
    installs are restored afterwards."""
    from orchestrator.cli import main

    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def run(*args):
        code = main([str(a) for a in args])
        out, err = capsys.readouterr()
        return code, out, err

    yield run
    for s, h in old.items():
        signal.signal(s, h)
    interrupt.reset()


def one_line(err, *words):
    """The stderr of a refused command: one line, no traceback, naming ``words``."""
    assert "Traceback" not in err
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("note:")]
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def no_part_files(folder):
    return not list(Path(folder).rglob("*.part"))


def assert_consistent(out: Path, status: str):
    """A written result set: the summary's status, a CSV without NaN whose last row is the
    time reached, no temporary file left."""
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == status, s.get("message")
    rows = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1, ndmin=2)
    assert np.isfinite(rows).all()
    assert rows[-1, 0] == pytest.approx(s["simulated_time_s"], abs=1e-9)
    assert no_part_files(out)
    return s, rows


def fmus_dir(fmus):
    return fmus["vehicle"].parent


# -- 1. a roughness file is used as given -------------------------------------------------------
def _profile_file(path, scale):
    x = np.arange(-200.0, 400.0, 1.25)
    z = scale * 1e-3 * np.sin(2 * np.pi * x / 30.0)          # 1 mm peak times scale
    path.write_text("x_m,z_m\n" + "\n".join(f"{a:.6f},{b:.17g}" for a, b in zip(x, z)) + "\n")
    return path


def test_roughness_file_used_as_given_and_rescaled_only_when_asked(tmp_path):
    f = _profile_file(tmp_path / "one_mm.csv", 1.0)
    sc = scenario.build(config.load(None, SHORT + [f"roughness.file='{f}'"]))
    assert sc.config["roughness"]["level"] == "file"
    # the peak of the spline through samples of a 1 mm sine (30 m wave, 1.25 m spacing) is
    # 1 mm to the spline's error (~(2 pi 1.25 / 30)^4 / 384 ~ 1e-4); fade-in only lowers it
    assert sc.roughness.peak() == pytest.approx(1e-3, rel=2e-3)
    sc2 = scenario.build(config.load(None, SHORT + [f"roughness.file='{f}'",
                                                    "roughness.level='normal'"]))
    assert sc2.roughness.peak() == pytest.approx(4.1e-3, rel=1e-12)   # exact after the rescale
    for scale, name in ((1000.0, "in_mm.csv"), (1e297, "huge.csv")):
        g = _profile_file(tmp_path / name, scale)
        with pytest.raises(DataFileError, match=name + r".*allowed <= 0.1 m"):
            scenario.build(config.load(None, SHORT + [f"roughness.file='{g}'"]))
    with pytest.raises(Exception, match="roughness.level = 'file'"):
        config.load(None, ["roughness.level='file'"])


def _result(sc, n):
    """A RunResult of ``n`` samples of the scenario at rest (zero deviations), 6 ms apart."""
    from maglev.results import RunResult
    nc, nm, ns = sc.train.n_cars, sc.n_magnets, sc.line.n_girders * sc.girder.n_spans
    t = 0.006 * np.arange(n)
    z = np.zeros
    return RunResult(time=t, x_front=sc.x_front0 + sc.V * t, heave=z((n, nc)), pitch=z((n, nc)),
                     heave_accel=z((n, nc)), airgap=z((n, nm)), airgap_rate=z((n, nm)),
                     current=z((n, nm)), voltage=z((n, nm)), force=z((n, nm)),
                     midspan=z((n, ns)), info={"spans_per_girder": sc.girder.n_spans})


def test_summary_states_the_roughness_peak_used(tmp_path):
    from maglev.metrics import summarize
    f = _profile_file(tmp_path / "p.csv", 2.0)
    sc = scenario.build(config.load(None, SHORT + [f"roughness.file='{f}'"]))
    s = summarize(sc, _result(sc, 3), 0.0)
    assert s["config"]["roughness"]["level"] == "file"
    assert s["roughness_peak_mm"] == pytest.approx(2.0, rel=2e-3)   # as above


# -- 2. interrupts --------------------------------------------------------------------------
# Every interrupt of a run or a solve below is raised at a chosen simulated time by the code
# it interrupts (the test FMU from inside its step, the reference's progress hook), so that
# what is kept is known exactly; only the build's is sent from outside (once its files appear).
@pytest.mark.parametrize("sig,target", [
    (signal.SIGINT, 0),         # to the FMU's own process: a Ctrl-C inside an FMU's code
    (signal.SIGTERM, 0),
    (signal.SIGINT, 1),         # to the supervising command, which forwards it
    (signal.SIGINT, 2),         # to the process group: a terminal's Ctrl-C
    pytest.param(signal.SIGTERM, 2, marks=pytest.mark.slow),   # a kill of the whole group
], ids=["SIGINT-own", "SIGTERM-own", "SIGINT-parent", "SIGINT-group", "SIGTERM-group"])
def test_signal_inside_an_fmu_step_keeps_a_consistent_partial_result(tmp_path, fmus, faulty_fmu,
                                                                     sig, target):
    """The FMU sends the signal from inside its own step at t = 0.102 s (the worst moment: its
    Python code runs in the run's process), to its own process, to the command that
    supervises it, or to the process group (the command in a session of its own). The run
    stops at the next step boundary: exit 130, one line, the samples up to there, marked
    interrupted, no FMU blamed."""
    out = tmp_path / "int"
    name = signal.Signals(sig).name
    p = subprocess.run([sys.executable, "-m", "orchestrator", "run", *SETS,
                        "--set", "controller.parameters.fault=5",
                        "--set", f"controller.parameters.signal_number={int(sig)}",
                        "--set", f"controller.parameters.signal_target={target}",
                        "--controller", faulty_fmu,
                        "--fmus", fmus_dir(fmus), "--out", out],
                       capture_output=True, text=True, timeout=300, start_new_session=True,
                       env={**os.environ, "TMPDIR": str(tmp_path)})
    assert p.returncode == 130, p.stderr
    line = one_line(p.stderr, f"interrupted by {name} at t = 0.108 s", "written to")
    assert "failed" not in line and "was stopped" not in line
    s, rows = assert_consistent(out, "interrupted")
    assert s["message"] == f"interrupted by {name} at t = 0.108 s"
    # the signal came during the step from t = 0.102 s (the first at or after 0.1 s, 6 ms
    # steps); that step completes, the next is not taken
    assert s["simulated_time_s"] == pytest.approx(0.108, abs=1e-9)
    assert rows.shape[0] == 19                              # t = 0, 6 ms, ..., 108 ms
    assert s["dmf"] == [None] and s["dmf_max"] is None      # the girder was never reached
    # 9. the run left no extracted FMU behind in its temporary folder
    assert not [d for d in os.listdir(tmp_path) if d.startswith("maglev-fmu-")]


def test_sigint_while_loading_writes_nothing(tmp_path, fmus, faulty_fmu, cli):
    out = tmp_path / "none"
    code, _, err = cli("run", *SETS, "--set", "controller.parameters.fault=6",
                       "--controller", faulty_fmu, "--fmus", fmus_dir(fmus), "--out", out)
    assert code == 130
    one_line(err, "interrupted by SIGINT", "nothing written")
    assert not out.exists()


# the reference command's path (orchestrator/cli/reference.py: simulate, then finish) with
# the solve's progress hook sending the signal at the first safe point at or after AT
_REFERENCE_SIGNAL = """
import os, signal, sys
from pathlib import Path
from maglev import config, interrupt, scenario
from maglev.metrics import summarize
from maglev.reference import solve_reference
from orchestrator.cosim.outcome import finish

sig, target, at, out = signal.Signals[sys.argv[1]], sys.argv[2], float(sys.argv[3]), Path(sys.argv[4])
interrupt.install()                         # as the command line does
sc = scenario.build(config.load(None, []))
sent = []

def progress(t):
    if t >= at and not sent:
        sent.append(t)
        os.killpg(0, sig) if target == "group" else os.kill(os.getpid(), sig)

with interrupt.deferred():
    res = solve_reference(sc, progress=progress)
    summary = summarize(sc, res, 0.0)
    summary["method"] = "monolithic"
    code = finish(sc, res, summary, out, "reference")
print(repr(sent[0]) if sent else "none")
sys.exit(code)
"""


@pytest.mark.parametrize("sig,target,at", [
    (signal.SIGINT, "own", 1.0),            # in the lead-in, before the girders
    # on the girders, at a window's first safe point (the window's first sample, its
    # initial state, is kept too)
    (signal.SIGTERM, "group", 6.0),
])
def test_signal_during_the_reference_at_a_chosen_time(tmp_path, sig, target, at):
    """The baseline's reference, a signal at the first safe point at or after ``at`` (the
    solve's own progress hook sends it): exit 130, one line, the samples up to the safe point
    written (every 1 ms sample at or before it), marked interrupted."""
    import math

    from maglev.reference import girder_windows
    out = tmp_path / "ref"
    p = subprocess.run([sys.executable, "-c", _REFERENCE_SIGNAL, signal.Signals(sig).name,
                        target, str(at), str(out)], capture_output=True, text=True,
                       timeout=600, start_new_session=True)
    name = signal.Signals(sig).name
    assert p.returncode == 130, p.stderr
    sent = float(p.stdout.strip().splitlines()[-1])
    assert at <= sent < at + 0.2                    # a safe point every 64 steps (<= 2 ms)
    if at > 4.0:                                    # the safe point opens a window
        sc = scenario.build(config.load(None, []))
        assert any(abs(sent - t0) < 1e-9 for t0, *_ in girder_windows(sc, sc.t_end))
    last = math.floor(sent / 1e-3 + 1e-9) * 1e-3
    one_line(p.stderr, f"interrupted by {name} at t = {last:.6g} s", "written to")
    s, rows = assert_consistent(out, "interrupted")
    assert s["simulated_time_s"] == pytest.approx(last, abs=1e-12)
    assert rows.shape[0] == round(last / 1e-3) + 1


def test_sigint_during_build_leaves_no_partial_fmu(tmp_path):
    out = tmp_path / "fmus"
    p = subprocess.Popen([sys.executable, "-m", "orchestrator", "build", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # wait for the build to start writing (its temporary folder appears), then interrupt
    t0 = time.monotonic()
    while time.monotonic() - t0 < 60 and not (out.exists() and any(out.iterdir())):
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode in (0, 130), err
    if p.returncode == 130:
        one_line(err, "interrupted by SIGINT")
    from orchestrator.fmu.build import STAMP
    left = sorted(f.name for f in out.iterdir())
    # the build's stamp (written atomically once the FMUs are packed, so a signal that lands
    # after them finds it) is the one dot file allowed, and it is whole JSON
    assert not [f for f in left if f != STAMP and (f.startswith(".") or f.endswith(".part"))], left
    if STAMP in left:
        json.loads((out / STAMP).read_text())
    for f in left:                      # every FMU there is whole
        if f != STAMP:
            assert zipfile.ZipFile(out / f).testzip() is None


# -- 3. non-finite values and failing transfers -----------------------------------------------
def test_nan_from_an_fmu_is_caught_where_it_appears(tmp_path, fmus, faulty_fmu, cli):
    out = tmp_path / "nan"
    code, _, err = cli("run", *SETS, "--set", "controller.parameters.fault=1",
                       "--controller", faulty_fmu, "--fmus", fmus_dir(fmus), "--out", out)
    assert code == 1
    one_line(err, "instance 'ctrl1'", "t = 0.102 s", "voltage_1 = nan is not finite")
    s, rows = assert_consistent(out, "failed")
    # the FMU's voltage turns NaN once it has stepped to t >= 0.1 s (0.102 s, 6 ms steps): the
    # sample at 0.102 s is the last good one, the NaN read then is not recorded
    assert rows[-1, 0] == pytest.approx(0.102, abs=1e-9)
    assert s["airgap_max_mm"] is None                           # no magnet reached the girder
    assert s["dmf"] == [None] and s["dmf_max"] is None


def test_failing_get_and_refused_state_name_instance_and_time(tmp_path, fmus, faulty_fmu, cli):
    code, _, err = cli("run", *SETS, "--set", "controller.parameters.fault=4",
                       "--controller", faulty_fmu, "--fmus", fmus_dir(fmus), "--out", tmp_path / "g")
    assert code == 1
    one_line(err, "instance 'ctrl1' failed at t = 0.102 s", "fmi2GetReal", "voltage sensor read failed")
    code, _, err = cli("run", *SETS, "--set", "controller.parameters.fault=3", "--method", "iterative",
                       "--controller", faulty_fmu, "--fmus", fmus_dir(fmus), "--out", tmp_path / "s")
    assert code == 1
    one_line(err, "instance 'ctrl1' failed at t = 0 s", "fmi2GetFMUstate", "state cannot be saved")


def test_iterative_refuses_an_fmu_without_state_save(tmp_path, fmus, cli):
    from pythonfmu.builder import FmuBuilder
    script = Path(__file__).parent / "foreign" / "faulty_controller_fmu.py"
    nostate = Path(FmuBuilder.build_FMU(script, dest=tmp_path / "NoState.fmu",
                                        needsExecutionTool=False, canGetAndSetFMUstate=False))
    code, _, err = cli("run", *SETS, "--method", "iterative", "--controller", nostate,
                       "--fmus", fmus_dir(fmus), "--out", tmp_path / "o")
    assert code == 2
    one_line(err, "--method iterative", "NoState.fmu (ctrl1)", "canGetAndSetFMUstate = false")
    assert not (tmp_path / "o").exists()


# -- 4. the output location, checked before any computing ---------------------------------------
def _bad_outs(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    return {"a file": a_file, "/dev/null": Path("/dev/null"), "under a file": a_file / "sub",
            "unwritable": Path("/proc/maglev-out"), "empty": ""}


def test_output_checks(tmp_path):
    for what, p in _bad_outs(tmp_path).items():
        with pytest.raises(OutputError, match="--out"):
            check_output_dir(p)
    assert check_output_dir(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()                    # checked, not created
    with pytest.raises(OutputError, match="must end in .ssp"):
        check_output_file(tmp_path / "x.zip", suffix=".ssp")
    with pytest.raises(OutputError, match="not a regular file"):
        check_output_file(tmp_path, suffix=None)


@pytest.mark.parametrize("command", ["run", "reference", "build", "export-ssp", "study",
                                     "criterion", "compare-controllers", "stability"])
def test_bad_out_refused_before_computing(tmp_path, fmus, cli, command, monkeypatch):
    """Every command checks ``--out`` before it computes: the scenario is never built, no FMU
    packed, no cluster started (each is made to fail loudly here), nothing written."""
    import distributed
    import pythonfmu.builder

    def computed(*a, **k):
        raise AssertionError(f"{command} computed before refusing its --out")
    monkeypatch.setattr(scenario, "build", computed)
    monkeypatch.setattr(pythonfmu.builder.FmuBuilder, "build_FMU", computed)
    monkeypatch.setattr(distributed, "LocalCluster", computed)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    extra = {"run": ["--fmus", fmus_dir(fmus)], "export-ssp": ["--fmus", fmus_dir(fmus)],
             "study": ["speed"], "criterion": ["--max-gap-mm", "4", "--speed-kmh", "110"]}
    before = sorted(tmp_path.rglob("*"))
    for out in (a_file / "sub" / ("s.ssp" if command == "export-ssp" else "r"), "/dev/null"):
        code, _, err = cli(command, *extra.get(command, []), "--out", out)
        assert code == 2, err
        one_line(err, "--out")
    assert a_file.read_text() == "x"
    assert sorted(tmp_path.rglob("*")) == before


def test_new_run_replaces_the_whole_set_and_writes_atomically(tmp_path):
    sc = scenario.build(config.load(None, SHORT))
    out = tmp_path / "set"
    out.mkdir()
    (out / "fig5.png").write_bytes(b"old figure")
    (out / "summary.json").write_text('{"status": "ok", "old": true}')
    one = _result(sc, 1)                          # one sample: no figure is drawn
    write_all(sc, one, {"status": "ok", "simulated_time_s": 0.0}, out)
    assert sorted(f.name for f in out.iterdir()) == ["summary.json", "timeseries.csv"]
    assert "old" not in json.loads((out / "summary.json").read_text())
    # a writer that fails half-way leaves the older file whole and no temporary file
    before = (out / "timeseries.csv").read_text()

    def broken(fh):
        fh.write("time_s,half")
        raise OSError(28, "No space left on device")
    with pytest.raises(OutputError, match="No space left"):
        atomic_write(out / "timeseries.csv", broken)
    assert (out / "timeseries.csv").read_text() == before
    assert no_part_files(out)


# -- 5. bad FMU files ------------------------------------------------------------------------
def _rezip(src: Path, dst: Path, drop=(), edit=None):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if any(item.filename.startswith(d) for d in drop):
                continue
            data = zin.read(item.filename)
            if edit and item.filename == "modelDescription.xml":
                data = edit(data)
            zout.writestr(item, data)
    return dst


def _malformed(tmp_path, good: Path):
    data = good.read_bytes()
    t = tmp_path / "truncated.fmu"
    t.write_bytes(data[: len(data) // 2])
    n = tmp_path / "text.fmu"
    n.write_text("not an FMU\n")
    return {
        "not a zip": n,
        "truncated": t,
        "no modelDescription.xml": _rezip(good, tmp_path / "nomd.fmu", drop=("modelDescription.xml",)),
        "no binary for this platform": _rezip(good, tmp_path / "nobin.fmu", drop=("binaries/",)),
        "FMI version 1.0": _rezip(good, tmp_path / "fmi1.fmu",
                                  edit=lambda d: d.replace(b'fmiVersion="2.0"', b'fmiVersion="1.0"')),
        "cannot be read": _rezip(good, tmp_path / "xml.fmu", edit=lambda d: d[: len(d) // 2]),
    }


def test_malformed_fmus_are_refused_naming_file_and_cause(tmp_path, faulty_fmu):
    from orchestrator.cosim.instances import check_fmu_file
    for cause, path in _malformed(tmp_path, faulty_fmu).items():
        with pytest.raises(FMUError) as e:
            check_fmu_file(path, what="--controller FMU")
        msg = str(e.value)
        assert path.name in msg and (cause in msg or cause.split()[0] in msg), msg
        assert "\n" not in msg


def test_bad_fmu_at_the_command_line_is_exit_2(tmp_path, fmus, faulty_fmu, cli):
    bad = _malformed(tmp_path, faulty_fmu)
    code, _, err = cli("run", *SETS, "--controller", bad["truncated"], "--fmus", fmus_dir(fmus),
                       "--out", tmp_path / "o1")
    assert code == 2
    one_line(err, "truncated.fmu", "not a zip")
    # a truncated FMU in --fmus (a build interrupted by an older version, a copy cut short)
    folder = tmp_path / "fmus"
    shutil.copytree(fmus_dir(fmus), folder)
    v = folder / "MaglevVehicle.fmu"
    v.write_bytes(v.read_bytes()[:100_000])
    code, _, err = cli("run", *SETS, "--fmus", folder, "--out", tmp_path / "o2")
    assert code == 2
    one_line(err, "MaglevVehicle.fmu", "not a zip")
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()


def test_fmu_failing_its_initialisation_is_exit_2_with_its_reason(tmp_path, fmus, faulty_fmu, cli,
                                                                  monkeypatch):
    code, _, err = cli("run", *SETS, "--set", "controller.parameters.fault=2",
                       "--controller", faulty_fmu, "--fmus", fmus_dir(fmus), "--out", tmp_path / "o")
    assert code == 2
    one_line(err, "FaultyController.fmu", "fmi2ExitInitializationMode", "calibration table missing")
    from orchestrator.cosim.instances import check_fmu
    monkeypatch.setenv("FAULTY_CONTROLLER_SETUP_FAILS", "1")   # read by the FMU itself
    with pytest.raises(FMUError, match="fmi2SetupExperiment.*no licence for this experiment"):
        check_fmu(faulty_fmu)
    assert not (tmp_path / "o").exists()


# -- 6. foreign parameters checked against the declared types ------------------------------------
@pytest.mark.parametrize("value,words", [("abc", "declares it Real"), ("[1,2]", "declares it Real"),
                                         ("true", "declares it Real"), ("nan", "not a finite"),
                                         ("inf", "not a finite")])
def test_foreign_real_parameter_types(tmp_path, pd_fmu, value, words):
    from orchestrator.cosim.instances import FMUInstance
    cfg = config.load(None, [f"controller.parameters.kp={value}"])
    with pytest.raises(ParameterError, match=words):
        FMUInstance(pd_fmu, "ctrl1", cfg["controller"]["parameters"])


def test_foreign_integer_parameter_type(faulty_fmu):
    from orchestrator.cosim.instances import FMUInstance
    for v, words in ((1.5, "whole number"), (2 ** 40, "32-bit"), (True, "whole number")):
        with pytest.raises(ParameterError, match=words):
            FMUInstance(faulty_fmu, "ctrl1", {"fault": v})


# -- 7. numbers that cannot work ---------------------------------------------------------------
def test_step_bounds_name_the_number_of_steps():
    from orchestrator.cosim.run import check_step
    sc = scenario.build(config.load(None, []))
    with pytest.raises(ParameterError, match=r"would take 9,913,818 steps .* at most 1,000,000"):
        check_step(sc, "gauss-seidel", 1e-6)
    with pytest.raises(ParameterError, match=r"9,913,818,181 steps"):
        check_step(sc, "gauss-seidel", 1e-9)
    short = scenario.build(config.load(None, ["guideway.girders=1", "guideway.lead_in_m=10",
                                              "guideway.lead_out_m=0", "guideway.span_m=5",
                                              "train.speed_kmh=500"]))
    with pytest.raises(ParameterError, match="before the last magnet leaves the girders"):
        check_step(short, "gauss-seidel", 0.1)
    with pytest.raises(ParameterError, match="multirate method only"):
        check_step(sc, "gauss-seidel", 0.006, controller_period=0.012)
    assert check_step(sc, "gauss-seidel", 0.006) == 1652       # floor(9.9138 / 0.006)


def test_modal_data_that_cannot_work(tmp_path):
    from maglev.modes import girder_modes, read_modes_file, write_modes_file
    from maglev.parameters import GirderParams
    g = GirderParams(span_m=25.0, n_spans=1, deflection_ratio=1500.0)
    modes = girder_modes(25.0, 1, g.EI, g.mass_per_length, 3)
    f = tmp_path / "m.csv"
    write_modes_file(modes, f)
    lines = f.read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("frequency_hz"))
    hot = lines.copy()
    hot[i] = "frequency_hz,1e300," + ",".join(lines[i].split(",")[2:])
    (tmp_path / "hot.csv").write_text("\n".join(hot) + "\n")
    with pytest.raises(DataFileError, match=r"1e\+300 Hz is out of range; allowed \[0.001, 100000\] Hz"):
        read_modes_file(tmp_path / "hot.csv")
    # shapes given at 1e300: normalised to the same modes (they used to overflow to zero)
    big = lines[: i + 1] + [",".join([r.split(",")[0]] + [f"{1e300 * float(v):.17g}" for v in
                                                         r.split(",")[1:]]) for r in lines[i + 1:]]
    (tmp_path / "big.csv").write_text("\n".join(big) + "\n")
    x = np.linspace(0, 25, 51)
    a, b = read_modes_file(f), read_modes_file(tmp_path / "big.csv")
    # the same shapes to rounding of the 17-digit file values (1e-12 of the peak)
    np.testing.assert_allclose(b.phi(x), a.phi(x), rtol=0, atol=1e-12 * np.abs(a.phi(x)).max())


# -- 8. values silently replaced or ignored --------------------------------------------------------
@pytest.mark.parametrize("args,words", [
    (["--step", "0"], ["--step = 0 s", "(0, 0.1]"]),
    (["--method", ""], ["--method ''", "valid methods"]),
    (["--out", ""], ["--out is empty"]),
    (["--set", "controller.softness=-0.5"], ["controller.softness = -0.5", "[0, 1], or -1"]),
    (["--set", "cosim.controller_period_s=0.012"], ["controller_period_s", "multirate method only"]),
])
def test_values_are_not_replaced_silently(tmp_path, fmus, cli, args, words):
    code, _, err = cli("run", "--fmus", fmus_dir(fmus), *(["--out", tmp_path / "o"]
                                                           if "--out" not in args else []), *args)
    assert code == 2, err
    one_line(err, *words)


# -- 10. messages ------------------------------------------------------------------------------
def test_messages_name_the_real_unit_and_range():
    with pytest.raises(ParameterError) as e:
        config.load(None, ["guideway.mass_per_length_kg_m=-1"])
    assert "kg/m" in str(e.value) and "[10, 1e+06] kg/m, or 0 (from Table 2)" in str(e.value)
    with pytest.raises(ParameterError) as e:
        config.load(None, ["train.cars=1e308"])
    assert str(e.value) == "train.cars = 1e+308 is out of range; allowed [1, 4]"


# -- 9. extracted FMUs --------------------------------------------------------------------------
def test_extraction_is_cached_per_file_and_removed(tmp_path, faulty_fmu):
    from orchestrator.cosim.instances import extracted, remove_extracted
    copy = tmp_path / "copy.fmu"
    shutil.copy(faulty_fmu, copy)
    a = extracted(copy)
    assert extracted(copy) == a                      # the same file: the same copy
    os.utime(copy, ns=(1, 1))                         # a changed file: extracted again
    b = extracted(copy)
    assert b != a and not os.path.exists(a)
    remove_extracted()
    assert not os.path.exists(b)
