"""Allowed values that cannot work, and what is printed about them (issue 19, items 10 and 13).

* the step stability check of ``run --step`` is bounded in cost: ``iterative`` beyond
  ``CHECK_MAX_ITERATIONS`` iterations per step is not checked, with a note;
* a roughness file has at most ``FILE_POINTS_MAX`` points, x and z in a usable range;
* a speed at which the run would last beyond ``RUN_TIME_MAX_S`` is refused with the speed
  that fits;
* numbers far beyond any physical value print in %g style, not with 300 digits;
* numpy's RuntimeWarnings do not reach the user (their causes are refused or caught);
* an FMU that returns NaN by itself is not reported as an unstable step;
* a UTF-8 byte order mark at the start of a roughness or modal file is accepted.
"""

import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from maglev import config, roughness, scenario
from maglev.errors import DataFileError, ParameterError, fixed_or_g, gap_error
from orchestrator.analysis import stability as st

SHORT = ["guideway.girders=1", "guideway.lead_in_m=20", "train.cars=1"]


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


def refused(proc, *words):
    """Exit 2, one line on stderr naming ``words``, no traceback, no warning."""
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and "Warning" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def huge_fmu(tmp_path_factory):
    """A foreign controller whose voltage_1 jumps to ``value`` (1e300 V) at ``fault_time``."""
    from pythonfmu.builder import FmuBuilder
    script = Path(__file__).parent / "foreign" / "huge_controller_fmu.py"
    out = tmp_path_factory.mktemp("huge")
    return Path(FmuBuilder.build_FMU(script, dest=out / "HugeController.fmu",
                                     needsExecutionTool=False, canGetAndSetFMUstate=True))


# -- item 10: bounded costs ------------------------------------------------------------------
def test_the_step_check_of_many_iterations_is_skipped_with_a_note(fmus):
    """iterative at 1000 iterations per step (tolerance 1e-14): the check of run --step would
    step each loop 1000 times per step (minutes); it says so in one line and checks nothing."""
    cfg = config.load(None, ["cosim.max_iterations=1000", "cosim.tolerance=1e-14"])
    line = st.check_step_stability(cfg, "iterative", 0.006, fmus=fmus)
    assert line.startswith("note: --step 0.006 s is not checked for stability")
    assert "cosim.max_iterations = 1000" in line and f"up to {st.CHECK_MAX_ITERATIONS}" in line
    assert "\n" not in line
    cfg = config.load(None, [f"cosim.max_iterations={st.CHECK_MAX_ITERATIONS + 1}"])
    assert st.check_step_stability(cfg, "iterative", 0.006, fmus=fmus).startswith("note:")


def _write_profile(path, n, bom=False, header=True):
    x = -100.0 + np.arange(n) * (500.0 / max(n - 1, 1))
    z = 1e-3 * np.sin(x / 3.0)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(("\ufeff" if bom else "") + ("x_m,z_m\n" if header else ""))
        np.savetxt(fh, np.c_[x, z], delimiter=",", fmt="%.17g")
    return x, z


def test_a_roughness_file_beyond_the_point_limit_is_refused(tmp_path, monkeypatch):
    """At most FILE_POINTS_MAX points: the command refuses the next one with its line (the
    header is line 1), exit 2; exactly the limit is read."""
    big = tmp_path / "big.csv"
    _write_profile(big, roughness.FILE_POINTS_MAX + 1)
    line = refused(cli("reference", "--set", f"roughness.file='{big}'", *sum(
        (["--set", s] for s in SHORT), []), "--out", tmp_path / "out"),
        "big.csv", f"line {roughness.FILE_POINTS_MAX + 2}",
        f"at most {roughness.FILE_POINTS_MAX:,}")
    assert "data points" in line
    assert not (tmp_path / "out").exists()
    monkeypatch.setattr(roughness, "FILE_POINTS_MAX", 10)
    f = tmp_path / "ten.csv"
    x, _ = _write_profile(f, 10)
    assert np.array_equal(roughness.read_profile_csv(f)[0], x)
    _write_profile(f, 11)
    with pytest.raises(DataFileError, match=r"line 12: more than 10 data points"):
        roughness.read_profile_csv(f)


# -- item 13: speeds that cannot work ------------------------------------------------------------
@pytest.mark.parametrize("sets", [[], ["guideway.lead_out_m=10000"], ["guideway.lead_in_m=500"]])
def test_a_crawling_train_is_refused_with_the_speed_that_fits(sets):
    """1e-6 km/h (the baseline would run 8e8 s: a 179 GiB array) is refused naming the lowest
    speed; that speed builds a run of at most RUN_TIME_MAX_S, 1 % below it is refused (with an
    automatic lead-in, which grows with the speed, and with a fixed one)."""
    with pytest.raises(ParameterError, match=r"train.speed_kmh = 1e-06 km/h is too slow") as e:
        scenario.build(config.load(None, sets + ["train.speed_kmh=1e-6"]))
    kmh = float(re.search(r"allowed >= ([0-9.e+-]+) km/h", str(e.value)).group(1))
    sc = scenario.build(config.load(None, sets + [f"train.speed_kmh={kmh!r}"]))
    assert sc.t_end <= scenario.RUN_TIME_MAX_S
    assert sc.t_end > 0.99 * scenario.RUN_TIME_MAX_S          # the bound is tight (3 digits)
    with pytest.raises(ParameterError, match="too slow"):      # (rounded up to 3 digits)
        scenario.build(config.load(None, sets + [f"train.speed_kmh={kmh * 0.99!r}"]))


def test_the_cli_refuses_a_crawling_train_in_one_line(tmp_path, fmus):
    folder = Path(fmus["vehicle"]).parent
    for cmd in (["reference"], ["run", "--fmus", folder]):
        refused(cli(*cmd, "--set", "train.speed_kmh=1e-6", "--out", tmp_path / "o"),
                "train.speed_kmh = 1e-06 km/h", "allowed >= 0.795 km/h")


# -- item 13: no 300-digit numbers ---------------------------------------------------------------
def test_huge_numbers_print_in_g_style(tmp_path, fmus):
    line = refused(cli("run", "--step", "1e-300", "--fmus", Path(fmus["vehicle"]).parent,
                       "--out", tmp_path / "o"), "--step", "9.914e+300 steps")
    assert len(line) < 200
    assert fixed_or_g(-10.0) == "-10.00" and fixed_or_g(-4.647e297) == "-4.647e+297"
    msg = str(gap_error(1, 0.104, -16.82, -4.647e294, car=1))
    assert msg == ("car 1 magnet 1 touched the rail at t = 0.1040 s, x = -16.82 m (gap "
                   "fluctuation -4.647e+297 mm)")


@pytest.mark.parametrize("value", ["1e300", "1.7e308", "1e100"])
def test_a_controller_returning_huge_voltages(tmp_path, fmus, huge_fmu, value):
    """A controller FMU whose voltage jumps to 1e300 V (1.7e308, 1e100) at 0.1 s: the run
    fails (exit 1) with one short line (no 300 digits), no numpy RuntimeWarning. Beyond 1e150
    a value is refused where it appears (instance and variable named); below, the gap leaves
    its range and the message gives it in %g style."""
    folder = Path(fmus["vehicle"]).parent
    r = cli("run", *sum((["--set", s] for s in SHORT), []), "--set",
            f"controller.parameters.value={value}", "--controller", huge_fmu, "--fmus", folder,
            "--method", "gauss-seidel", "--step", "0.002", "--no-stability-check",
            "--out", tmp_path / "o")
    assert r.returncode == 1, r.stderr
    assert "Warning" not in r.stderr and "Traceback" not in r.stderr, r.stderr
    err = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and len(err[0]) < 300, r.stderr
    if float(value) > 1e150:
        assert "instance 'ctrl1' failed at t = 0.1" in err[0]
        assert f"voltage_1 = {float(value):g} is not finite in practice" in err[0]
    else:
        assert re.search(r"gap fluctuation -\d\.\d+e\+\d+ mm", err[0]), err[0]
    assert (tmp_path / "o" / "summary.json").is_file()


# -- item 13: RuntimeWarnings: their causes refused ----------------------------------------------
@pytest.mark.parametrize("rows, words", [
    ([(-200, 0), (0, 1e-3), (1e-300, 0), (100, 1e-3), (300, 0)], ("line 4", "spacing >= 1e-06 m")),
    ([(-1e300, 0), (0, 1e-3), (100, 0), (1e300, 1e-3)], ("line 2", "x_m = -1e+300 m is out of range")),
    ([(-200, 1.7e308), (0, -1.7e308), (100, 1.7e308), (300, 0)], ("line 2", "z_m = 1.7e+308 m is out of range")),
])
def test_roughness_files_whose_spline_overflows_are_refused(tmp_path, rows, words):
    """Points 1e-300 m apart, x of 1e300 m, z near the largest double: scipy's spline
    overflowed (RuntimeWarnings on the user's terminal, a NaN profile); refused, exit 2."""
    f = tmp_path / "r.csv"
    f.write_text("x_m,z_m\n" + "".join(f"{x!r},{z!r}\n" for x, z in rows))
    for level in ("", "--set=roughness.level='normal'"):
        args = ["reference", "--set", f"roughness.file='{f}'", *sum(
            (["--set", s] for s in SHORT), []), "--out", tmp_path / "o"] + ([level] if level else [])
        refused(cli(*args), "r.csv", *words)


def _modal_file(tmp_path):
    from maglev.modes import girder_modes, write_modes_file
    from maglev.parameters import GirderParams
    g = GirderParams(span_m=25.0, n_spans=1, deflection_ratio=1500.0)
    modes = girder_modes(25.0, 1, g.EI, g.mass_per_length, 3)
    f = tmp_path / "m.csv"
    write_modes_file(modes, f, n_samples=11)
    return f


def test_modal_samples_too_close_are_refused(tmp_path):
    from maglev.modes import read_modes_file
    f = _modal_file(tmp_path)
    lines = f.read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("frequency_hz")) + 1
    assert float(lines[i].split(",")[0]) == 0.0                   # the first sample, x = 0
    lines.insert(i + 1, ",".join(["1e-300"] + lines[i].split(",")[1:]))
    f.write_text("\n".join(lines) + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")              # no RuntimeWarning on the way
        with pytest.raises(DataFileError, match=r"line \d+: x = .* allowed a spacing >= 1e-06 m"):
            read_modes_file(f)


# -- item 13: NaN is not instability -----------------------------------------------------------
def test_an_fmu_returning_nan_is_no_unstable_step(fmus, faulty_fmu):
    """The faulty controller's voltage turns NaN at 0.1 s whatever its inputs: the check of run
    --step used to read that as a perturbation grown without bound ("unstable"); it now says
    that the FMU returned NaN by itself, in one note line."""
    cfg = config.load(None, SHORT + [f"controller.kind='{faulty_fmu}'",
                                     "controller.parameters.fault=1"])
    line = st.check_step_stability(cfg, "gauss-seidel", 0.006, fmus=fmus)
    assert line.startswith("note: the stability check of --step 0.006 s stopped"), line
    assert "voltage_1 = nan is not finite" in line and "no sign of an unstable step" in line
    assert "warning" not in line and "grows" not in line


# -- item 13: a byte order mark ----------------------------------------------------------------
@pytest.mark.parametrize("header", [True, False])
def test_a_roughness_file_with_a_bom_is_read(tmp_path, header):
    plain, bom = tmp_path / "plain.csv", tmp_path / "bom.csv"
    x, z = _write_profile(plain, 20, header=header)
    _write_profile(bom, 20, bom=True, header=header)
    assert bom.read_bytes().startswith(b"\xef\xbb\xbf")
    a, b = roughness.read_profile_csv(plain), roughness.read_profile_csv(bom)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert np.array_equal(b[0], x)
    # a comment line first, behind the mark
    c = tmp_path / "comment.csv"
    c.write_bytes(b"\xef\xbb\xbf# measured\n" + plain.read_bytes())
    assert np.array_equal(roughness.read_profile_csv(c)[1], a[1])


def test_a_modal_file_with_a_bom_is_read(tmp_path):
    from maglev.modes import read_modes_file
    f = _modal_file(tmp_path)
    g = tmp_path / "bom.csv"
    g.write_bytes(b"\xef\xbb\xbf" + f.read_bytes())
    a, b = read_modes_file(f), read_modes_file(g)
    s = np.linspace(0.0, 25.0, 26)
    assert np.array_equal(a.phi(s), b.phi(s)) and np.array_equal(a.omega, b.omega)


def test_a_perturbation_grown_huge_gives_no_runtime_warning(fmus):
    """At 0.1 s jacobi's car-controller loop grows a perturbation by orders of magnitude per
    step, up to 1e156 in the scaled norm before a value leaves the usable range: its norm
    squared overflowed in np.linalg.norm (a RuntimeWarning on the user's terminal). The check
    warns, and nothing else is said."""
    assert st._norm(np.array([1e156, -1e156, 1.0])) == pytest.approx(1e156 * 2 ** 0.5)
    assert st._norm(np.zeros(3)) == 0.0
    cfg = config.load(None, SHORT)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        line = st.check_step_stability(cfg, "jacobi", 0.1, fmus=fmus)
    assert [str(w.message) for w in seen if issubclass(w.category, RuntimeWarning)] == []
    assert line.startswith("warning: --step 0.1 s is beyond the largest stable step of jacobi")


def test_export_ssp_refuses_a_step_that_cannot_give_the_run(tmp_path):
    """cosim.step_s = 1e-300 s went into the OSP annotation as it was (a host would take
    9.9e300 steps); refused like run's step, before any FMU is built, one line."""
    line = refused(cli("export-ssp", "--set", "cosim.step_s=1e-300", "--fmus", tmp_path / "f",
                       "--out", tmp_path / "s.ssp"), "cosim.step_s = 1e-300 s",
                   "9.914e+300 steps", "at most 1,000,000")
    assert len(line) < 200
    assert not (tmp_path / "f").exists() and not (tmp_path / "s.ssp").exists()


def test_a_mode_too_slow_is_refused(tmp_path):
    """A mode of 1e-300 Hz: omega^2 underflowed to zero and the modal stiffness divided by it
    (numpy's RuntimeWarnings, NaN deflections); refused with the range, exit 2."""
    f = _modal_file(tmp_path)
    lines = f.read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("frequency_hz"))
    lines[i] = "frequency_hz,1e-300," + ",".join(lines[i].split(",")[2:])
    f.write_text("\n".join(lines) + "\n")
    refused(cli("reference", "--set", f"guideway.modes_file='{f}'", *sum(
        (["--set", s] for s in SHORT), []), "--out", tmp_path / "o"),
        "m.csv", f"line {i + 1}", "mode_1 = 1e-300 Hz is out of range; allowed [0.001, 100000] Hz")
