"""``python -m orchestrator run`` end to end with the real FMUs: a swapped controller, runs that
fail midway, and the summary it writes."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from maglev import config, scenario
from maglev.control.lqg import LinearController
from maglev.reference import solve_reference
from orchestrator.analysis.convergence import errors
from orchestrator.cosim.run import cosimulate

SHORT = ["guideway.girders=1", "guideway.lead_in_m=20", "guideway.lead_out_m=2"]


def run_cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "orchestrator", *args], capture_output=True,
                          text=True, timeout=600, env=None if env is None else {**os.environ, **env})


def pd_law(kp=3400.0, kd=32.0, kc=3000.0, R=12.8) -> LinearController:
    """The foreign FMU's control law as a LinearController for the reference solve:
    dv = (R + kc)(kp dz + kd dz') - kc di (no state)."""
    I = np.eye(3)
    return LinearController(Ac=np.zeros((0, 0)), Bc=np.zeros((0, 9)), Cc=np.zeros((3, 0)),
                            Dc=np.hstack([(R + kc) * kp * I, (R + kc) * kd * I, -kc * I]))


def test_foreign_controller_converges_to_its_reference(fmus, pd_fmu):
    """The PD FMU drives the vehicle FMUs without a change to the project's code, and the
    co-simulation (gauss-seidel) converges to the monolithic reference solved with the same
    law. Its current loop (gain 3000 V/A, time constant L0/(R + kc) = 2.9 ms) closes through
    the coupling and it has no voltage rate output, so its voltage is held over the step and
    the coupling is first order: the error must halve with the step (ratio > 1.7; measured
    1.90) and be below 3 % of the peak gap at 1 ms (measured 2.1 %). It uses the gap rate as a
    measurement, so the car's gap rate at t_k+1 must be exact: with the surface as a secant
    over the step instead of the cubic it was 5.7 % at 1 ms."""
    sc = scenario.build(config.load(None, SHORT))
    ref = solve_reference(sc, pd_law())
    errs = []
    for h in (0.002, 0.001):
        res, m, system = cosimulate(sc, fmus=fmus, controller_fmu=pd_fmu, method="gauss-seidel", step=h)
        assert res.status == "ok", res.message
        errs.append(errors(sc, res, ref))
    assert system.notes == []                    # it declares every contract input
    assert not system.has_vrate
    assert errs[0]["gap"] / errs[1]["gap"] > 1.7
    assert errs[1]["gap"] < 0.03
    assert errs[1]["midspan"] < 0.001


def test_controller_parameters_are_set_and_refused_by_name(fmus, pd_fmu, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[controller.parameters]\nkp = 3000.0\n")
    ok = run_cli("run", str(cfg), *sum((["--set", s] for s in SHORT), []), "--controller", str(pd_fmu),
                 "--fmus", str(fmus["vehicle"].parent), "--out", str(tmp_path / "ok"), "--step", "0.002")
    assert ok.returncode == 0, ok.stderr
    s = json.loads((tmp_path / "ok" / "summary.json").read_text())
    assert s["config"]["controller"]["parameters"] == {"kp": 3000.0}
    assert s["method"] and s["n_steps"] > 0 and s["fmu_calls"] > s["n_steps"]
    cfg.write_text("[controller.parameters]\nkq = 3000.0\n")
    bad = run_cli("run", str(cfg), "--controller", str(pd_fmu), "--fmus", str(fmus["vehicle"].parent),
                  "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2 and "kq" in bad.stderr and "Traceback" not in bad.stderr


def test_gap_closing_midway_keeps_the_results(fmus, tmp_path):
    """A far too soft girder at high speed: the magnet touches the rail; the run stops with a
    message naming the car, the magnet, the time and x, exits 1 and leaves what it computed."""
    out = tmp_path / "fail"
    p = run_cli("run", "--set", "guideway.deflection_ratio=150", "--set", "train.speed_kmh=300",
                "--set", "guideway.girders=2", "--set", "train.cars=1", "--set", "guideway.lead_in_m=20",
                "--fmus", str(fmus["vehicle"].parent), "--out", str(out), "--step", "0.002")
    assert p.returncode == 1
    assert "Traceback" not in p.stderr
    assert "car 1 magnet" in p.stderr and "t = " in p.stderr and "x = " in p.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and "magnet" in s["message"]
    rows = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1)
    assert rows.shape[0] > 10
    assert rows[-1, 0] == pytest.approx(s["simulated_time_s"])


def test_fmu_error_midway_names_instance_time_and_cause(fmus, failing_fmu, tmp_path):
    """An FMU that fails its step at t = 0.2 s: the run stops with a message naming the
    instance, the time and the cause the FMU logged, exits 1 and keeps the samples before;
    the contract inputs the FMU does not declare are reported, not silently left open."""
    out = tmp_path / "err"
    # Python's debug allocator turns a use of the failed slave's released objects into a crash
    # (pythonfmu releases them when it reports the exception): it caught the orchestrator
    # calling fmi2Terminate and fmi2FreeInstance on the failed instance (exit -11, not 1)
    p = run_cli("run", *sum((["--set", s] for s in SHORT), []), "--set", "controller.parameters.fail_time=0.2",
                "--controller", str(failing_fmu), "--fmus", str(fmus["vehicle"].parent),
                "--out", str(out), "--step", "0.002", env={"PYTHONMALLOC": "debug"})
    assert p.returncode == 1, p.stderr
    assert "Traceback" not in p.stderr
    assert "ctrl1" in p.stderr and "t = 0.2" in p.stderr and "sensor bus lost" in p.stderr
    assert "airgap_rate_1" in p.stderr and "not connected" in p.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and "ctrl1" in s["message"]
    rows = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1)
    assert rows[-1, 0] == pytest.approx(0.2, abs=1e-9)      # every step before the failure


# --------------------------------------------------------------------------------------------
# the PID controller FMU and the controller comparison
# --------------------------------------------------------------------------------------------

PID = ['controller.kind="pid"']
#: the short run with one car and the PID (shared with tests/test_ssp_libcosim.py, one
#: reference per session)
PID_SHORT = PID + SHORT + ["train.cars=1"]
#: its reference's tolerance: at rtol 1e-7 the gap histories agree with the default 1e-8 to
#: 5e-5 of their peak (measured), 80 times below the smallest error checked against it (the
#: 0.41 % max-gap error, the same to 3 digits with either), at 0.8 of the cost
PID_RTOL = 1e-7


def test_pid_cosimulation_converges_to_its_reference(fmus, reference_cache):
    """The PID FMU at the default method and step (gauss-seidel, 6 ms) against the monolithic
    reference of the same law, on the short run with one car (one girder; the reference of
    the PID costs most of this test). Measured: max-gap error 0.41 %, DMF error 0.003 %, gap
    histories 0.98 % of the peak; the bounds are the baseline's (max gap 0.5 %, DMF 0.2 %)
    and twice the measured history error. Second order: at 3 ms the history error falls by
    more than 3 (measured 3.96)."""
    sc, ref = reference_cache(*PID_SHORT, rtol=PID_RTOL)
    errs = {}
    for h in (0.006, 0.003):
        res, m, system = cosimulate(sc, fmus=fmus, method="gauss-seidel", step=h)
        assert res.status == "ok", res.message
        errs[h] = errors(sc, res, ref)
    assert system.controller_kind == "pid" and system.has_vrate and system.notes == []
    e = errs[0.006]
    assert e["max_gap"] < 0.005 and e["dmf"] < 0.002
    assert e["gap"] < 0.02
    assert errs[0.006]["gap"] / errs[0.003]["gap"] > 3.0


@pytest.mark.slow
def test_pid_cosimulation_converges_on_the_baseline(fmus, reference_cache):
    """The acceptance bound on the baseline with the PID at the defaults of run (the loop
    method): max-gap error < 0.5 % and DMF error < 0.2 % against the reference of the same
    law. (Gauss-seidel at 6 ms met it before the calibration, 0.33 % and 0.082 %; at the
    calibrated defaults its step is 4 ms and its error on the LQG baseline 0.73 %.)"""
    from orchestrator.cosim.master import DEFAULT_METHOD
    sc, ref = reference_cache(*PID)
    from maglev.metrics import dmf, max_gap
    res, m, _ = cosimulate(sc, fmus=fmus)
    assert m.name == DEFAULT_METHOD and res.status == "ok", res.message
    assert abs(max_gap(sc, res) / max_gap(sc, ref) - 1) < 0.005
    assert abs(dmf(sc, res).max() / dmf(sc, ref).max() - 1) < 0.002


def test_run_and_compare_controllers_cli(fmus, tmp_path):
    """``run --controller pid`` and ``compare-controllers`` on a one-case grid of the short
    run with one car: the summary carries the margins of maglev.control.margins for the car and its law, the
    comparison has one row per controller with the same figures as a run of it."""
    from maglev.control.margins import stability_margins
    from maglev.parameters import VehicleParams
    from maglev.control.pid import PIDGains, pid_law

    folder = str(fmus["vehicle"].parent)
    sets = sum((["--set", s] for s in SHORT + ["train.cars=1"]), [])
    p = run_cli("run", *sets, "--controller", "pid", "--fmus", folder, "--out",
                str(tmp_path / "pid"))
    assert p.returncode == 0, p.stderr
    s = json.loads((tmp_path / "pid" / "summary.json").read_text())
    assert s["controller"].startswith("MaglevPIDController")
    assert s["config"]["controller"]["kind"] == "pid"
    want = stability_margins(VehicleParams(), pid_law(PIDGains(), VehicleParams()))
    assert set(s["stability_margins"]) == {"gain_margin_db", "gain_reduction_margin_db",
                                           "phase_margin_deg"}
    for k, v in want.items():
        assert s["stability_margins"][k] == (None if v is None else pytest.approx(v, rel=1e-9))

    p = run_cli("compare-controllers", *sets, "--speeds", "110", "--deflection-ratios", "1500",
                "--fmus", folder, "--out", str(tmp_path / "cmp"))
    assert p.returncode == 0, p.stderr
    import csv
    rows = list(csv.DictReader((tmp_path / "cmp" / "compare.csv").open()))
    assert [r["controller"] for r in rows] == ["LQG paper", "LQG robust", "PID"]
    pid = rows[2]
    assert float(pid["airgap_max_mm"]) == pytest.approx(s["airgap_max_mm"], rel=1e-3)
    assert float(pid["current_peak_A"]) == pytest.approx(s["current_peak_A"], rel=1e-3)
    assert float(pid["phase_margin_deg"]) == pytest.approx(want["phase_margin_deg"], rel=1e-3)
    assert pid["gain_margin_db"] == "" and rows[0]["gain_margin_db"] != ""
    assert all(r["status"] == "ok" for r in rows)
    md = (tmp_path / "cmp" / "compare.md").read_text()
    assert sum(line.startswith("| ") for line in md.splitlines()) == 4     # header + 3 rows
    assert "| PID | 110 | 1500 | ok |" in md
    for png in ("compare_airgap.png", "compare_peaks.png"):
        assert (tmp_path / "cmp" / png).stat().st_size > 1000


def test_controller_choice_is_checked(fmus, tmp_path):
    """A bad --controller or comparison grid: one line naming it, exit 2, no traceback."""
    folder = str(fmus["vehicle"].parent)
    for args, word in ((["run", "--controller", "fuzzy"], "--controller"),
                       (["run", "--set", "controller.kind=\"pid\"", "--set",
                         "controller.parameters.kq=1"], "kq"),
                       (["compare-controllers", "--speeds", "fast"], "--speeds"),
                       (["compare-controllers", "--speeds", "900"], "train.speed_kmh")):
        p = run_cli(*args, "--fmus", folder, "--out", str(tmp_path / "x"))
        assert p.returncode == 2, (args, p.stderr)
        assert "Traceback" not in p.stderr and word in p.stderr
        assert len(p.stderr.strip().splitlines()) == 1
