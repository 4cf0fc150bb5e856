"""``python -m orchestrator run`` end to end with the real FMUs: a swapped controller, runs that
fail midway, and the summary it writes."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from maglev import config, scenario
from maglev.controller import LinearController
from maglev.reference import solve_reference
from orchestrator.convergence import errors
from orchestrator.run import cosimulate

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
