"""FMUs that crash or hang their host, and paths an FMU cannot be loaded from (issue 19, items
7 and 8): ``orchestrator.cosim.isolation`` runs the FMUs in a supervised child process, and
``orchestrator.cosim.instances`` extracts them under an ASCII-only folder.

The misbehaving FMU is real: ``tests/foreign/crashing_controller_fmu.py`` built with plain
pythonfmu, whose step aborts, reads address 0, calls ``os._exit(3)``, sleeps for an hour or
loops for ever from ``fault_time`` on. The commands run as the user runs them (``python -m
orchestrator`` in a subprocess, each with its own TMPDIR, so that the folders it leaves there
are seen); a study runs on its own LocalCluster of one worker.
"""

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cosim.master import DEFAULT_METHOD

SHORT = ["guideway.girders=1", "train.cars=1", "guideway.lead_in_m=20", "guideway.lead_out_m=2",
         "guideway.modes_per_span=2"]
FIXED = ["--method", "gauss-seidel", "--step", "0.006", "--no-stability-check"]
#: the first step that ends at or after the FMU's fault_time 0.1 s starts at 16 x 6 ms
T_FAULT = 0.096


def sets(*extra):
    return [a for s in SHORT + list(extra) for a in ("--set", s)]


@pytest.fixture(scope="module")
def crashing_fmu(tmp_path_factory):
    from pythonfmu.builder import FmuBuilder

    script = Path(__file__).parent / "foreign" / "crashing_controller_fmu.py"
    out = tmp_path_factory.mktemp("crashing")
    return Path(FmuBuilder.build_FMU(script, dest=out / "CrashingController.fmu",
                                     needsExecutionTool=False, canGetAndSetFMUstate=True))


def env_with_tmp(tmp_path: Path, name: str = "tmp", **extra) -> tuple[dict, Path]:
    tmp = tmp_path / name
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp), **extra}
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    return env, tmp


def orchestrator(*args, env, timeout=300):
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)],
                          capture_output=True, text=True, env=env, timeout=timeout)


def error_line(err: str) -> str:
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("note:")]
    assert len(lines) == 1, err
    return lines[0]


def written(out: Path, status: str) -> tuple[dict, np.ndarray]:
    """The result set on disk: its summary and a CSV without NaN that ends at the time reached."""
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == status, s.get("message")
    rows = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1, ndmin=2)
    assert np.isfinite(rows).all()
    assert rows[-1, 0] == pytest.approx(s["simulated_time_s"], abs=1e-9)
    assert not list(out.rglob("*.part"))
    return s, rows


def nothing_left(tmp: Path):
    """No extraction folder, no supervision folder left in TMPDIR."""
    assert not [p.name for p in tmp.iterdir() if p.name.startswith("maglev-")]


@pytest.mark.parametrize("fault, words", [(1, ["killed its process with SIGABRT"]),
                                          (2, ["killed its process with SIGSEGV"]),
                                          (3, ["ended its process with exit code 3"])],
                         ids=["abort", "segfault", "exit"])
def test_a_crashing_controller_fails_the_run_with_its_samples(fmus, crashing_fmu, tmp_path,
                                                             fault, words):
    """rc 134 / 139 / 3 with nothing on stderr and nothing written, before: now exit 1, one
    line naming the instance, its file, fmi2DoStep and the time, and the samples up to the
    start of the step that crashed (t = 0.096 s)."""
    env, tmp = env_with_tmp(tmp_path)
    out = tmp_path / "out"
    p = orchestrator("run", "--fmus", fmus["vehicle"].parent, "--controller", crashing_fmu,
                     *sets(f"controller.parameters.fault={fault}"), *FIXED, "--out", out,
                     "--no-progress", env=env)
    assert p.returncode == 1, p.stdout + p.stderr
    line = error_line(p.stderr)
    for w in ["instance 'ctrl1' failed at t = 0.096 s: fmi2DoStep", str(crashing_fmu),
              f"results up to t = {T_FAULT:.3f} s written to {out}", *words]:
        assert w in line, line
    s, rows = written(out, "failed")
    assert s["simulated_time_s"] == pytest.approx(T_FAULT, abs=1e-12)
    assert len(rows) == 17                           # t = 0, 6 ms, ..., 96 ms
    assert s["message"] in line and s["fmu_calls"] is None      # what only the child knew
    nothing_left(tmp)


# the busy loop (which ignores SIGINT and SIGTERM) in the default run, the sleep with -m slow
BOTH_HANGS = [pytest.param(4, marks=pytest.mark.slow), 5]


def test_a_crash_in_the_loop_pilot_leaves_the_run_to_meet_it(fmus, crashing_fmu, tmp_path):
    """The default method's loop pilot steps the controller first (in its own child): its
    crash is no bound, and the run meets the FMU where it writes its samples."""
    env, tmp = env_with_tmp(tmp_path)
    out = tmp_path / "out"
    p = orchestrator("run", "--fmus", fmus["vehicle"].parent, "--controller", crashing_fmu,
                     *sets("controller.parameters.fault=2"), "--out", out, "--no-progress",
                     env=env)
    assert p.returncode == 1, p.stdout + p.stderr
    line = error_line(p.stderr)
    assert "instance 'ctrl1' failed at t = 0.09" in line and "fmi2DoStep killed its process " \
        "with SIGSEGV" in line and f"written to {out}" in line
    s, _ = written(out, "failed")
    assert s["method"] == DEFAULT_METHOD and 0.09 < s["simulated_time_s"] < 0.1
    nothing_left(tmp)


@pytest.mark.parametrize("fault", BOTH_HANGS, ids=["sleep", "busy-loop"])
def test_a_hanging_controller_is_stopped_at_the_time_limit(fmus, crashing_fmu, tmp_path, fault):
    """A sleeping FMU held the run for its hour, a busy loop for ever (SIGINT and SIGTERM
    ignored): ``--fmu-timeout`` stops it, the same failure as a crash."""
    env, tmp = env_with_tmp(tmp_path)
    out = tmp_path / "out"
    p = orchestrator("run", "--fmus", fmus["vehicle"].parent, "--controller", crashing_fmu,
                     *sets(f"controller.parameters.fault={fault}"), *FIXED, "--out", out,
                     "--fmu-timeout", 4, "--no-progress", env=env)
    assert p.returncode == 1, p.stdout + p.stderr
    line = error_line(p.stderr)
    assert ("instance 'ctrl1' failed at t = 0.096 s: fmi2DoStep did not return within the "
            "time limit of 4 s (cosim.fmu_timeout_s, --fmu-timeout) and was stopped") in line
    s, _ = written(out, "failed")
    assert s["simulated_time_s"] == pytest.approx(T_FAULT, abs=1e-12)
    assert s["config"]["cosim"]["fmu_timeout_s"] == 4.0
    nothing_left(tmp)


def test_a_hang_while_loading_is_a_bad_fmu(fmus, crashing_fmu, tmp_path):
    """A hang in fmi2ExitInitializationMode: refused as an FMU that cannot work (exit 2),
    nothing written."""
    env, tmp = env_with_tmp(tmp_path)
    out = tmp_path / "out"
    p = orchestrator("run", "--fmus", fmus["vehicle"].parent, "--controller", crashing_fmu,
                     *sets("controller.parameters.fault=6"), *FIXED, "--out", out,
                     "--fmu-timeout", 4, env=env)
    assert p.returncode == 2, p.stdout + p.stderr
    assert error_line(p.stderr) == (
        f"error: --controller FMU {crashing_fmu}: fmi2ExitInitializationMode did not return "
        f"within the time limit of 4 s (cosim.fmu_timeout_s, --fmu-timeout) and was stopped")
    assert not out.exists() or not list(out.iterdir())
    nothing_left(tmp)


@pytest.mark.parametrize("fault", BOTH_HANGS, ids=["sleep", "busy-loop"])
def test_ctrl_c_during_a_hung_call_stops_and_keeps_the_samples(fmus, crashing_fmu, tmp_path,
                                                              fault):
    """SIGINT once the FMU reports that it is inside its hanging call: exit 130 (not the
    hour of the sleep, not for ever), the samples up to the last step written, marked
    interrupted, with the call that was stopped."""
    flag = tmp_path / "in-the-call"
    env, tmp = env_with_tmp(tmp_path, CRASHING_CONTROLLER_FLAG=str(flag))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator", "run", "--fmus",
                             str(fmus["vehicle"].parent), "--controller", str(crashing_fmu),
                             *sets(f"controller.parameters.fault={fault}"), *FIXED,
                             "--out", str(out), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        t0 = time.monotonic()
        while not flag.exists():            # a condition, bounded against a hang
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() - t0 < 240, "the FMU never entered its hanging call"
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stdout + stderr
    line = error_line(stderr)
    assert line == (f"interrupted by SIGINT at t = 0.096 s (instance 'ctrl1' was inside "
                    f"fmi2DoStep at t = 0.096 s and was stopped); results up to t = 0.096 s "
                    f"written to {out}")
    s, _ = written(out, "interrupted")
    assert s["simulated_time_s"] == pytest.approx(T_FAULT, abs=1e-12)
    nothing_left(tmp)


STUDY = """
[study]
seeds = 1                # these tests check the machinery on one roughness profile
[train]
cars = 1
[guideway]
girders = 1
lead_in_m = 20
lead_out_m = 2
modes_per_span = 2
[cosim]
method = "gauss-seidel"
step_s = 0.006
[study.speed]
x_values = [110]
series = [{{ label = "lqg", set = {{}} }},
          {{ label = "abort", set = {{ "controller.kind" = "{fmu}", "controller.parameters" = {{ fault = 1 }} }} }},
          {{ label = "hang", set = {{ "controller.kind" = "{fmu}", "controller.parameters" = {{ fault = 5 }}, "cosim.fmu_timeout_s" = 4 }} }}]
"""


def test_crash_and_hang_in_a_study_fail_their_cases_only(fmus, crashing_fmu, tmp_path):
    """On a worker the same: the aborting case and the hanging one are failed with their
    messages, the LQG case is computed, the study ends (exit 1: cases failed) with its files."""
    env, tmp = env_with_tmp(tmp_path)
    cfg = tmp_path / "study.toml"
    cfg.write_text(STUDY.format(fmu=crashing_fmu))
    out = tmp_path / "out"
    p = orchestrator("study", "speed", cfg, "--fmus", fmus["vehicle"].parent, "--out", out,
                     "--workers", 1, env=env)
    assert p.returncode == 1, p.stdout + p.stderr
    assert "Traceback" not in p.stderr, p.stderr
    with open(out / "results.csv") as f:
        r = {x["series"]: x for x in csv.DictReader(f)}
    assert r["lqg"]["status"] == "ok" and float(r["lqg"]["airgap_max_mm"]) > 0.5
    assert r["abort"]["status"] == "failed"
    assert ("instance 'ctrl1' failed at t = 0.096 s: fmi2DoStep killed its process with SIGABRT"
            in r["abort"]["message"]) and str(crashing_fmu) in r["abort"]["message"]
    assert r["hang"]["status"] == "failed"
    assert "fmi2DoStep did not return within the time limit of 4 s" in r["hang"]["message"]
    assert (out / "report.md").is_file()


def test_non_ascii_tmpdir_fmu_folder_controller_and_out(fmus, tmp_path):
    """SIGSEGV in fmi2Instantiate before: TMPDIR, the FMU folder, the controller FMU's own name
    and the output folder with non-ASCII letters (and a space, a '+'); the run finishes."""
    env, tmp = env_with_tmp(tmp_path, "x é+ü")
    folder = tmp_path / "fmüs é"
    folder.mkdir()
    for f in fmus.values():
        shutil.copy2(f, folder / f.name)
    ctrl = folder / "régulateur é+.fmu"          # the PID as a foreign FMU
    shutil.copy2(fmus["pid"], ctrl)
    out = tmp_path / "résultats ü"
    p = orchestrator("run", "--fmus", folder, "--controller", ctrl, *sets(), *FIXED,
                     "--out", out, "--no-progress", env=env)
    assert p.returncode == 0, p.stdout + p.stderr
    s, rows = written(out, "ok")
    assert Path(s["controller"]).resolve() == ctrl.resolve() and rows[-1, 0] > 1.0
    nothing_left(tmp)        # extracted elsewhere (an ASCII folder), and removed


def test_extraction_root_and_folder_names_are_ascii(tmp_path, monkeypatch, crashing_fmu):
    import tempfile

    from orchestrator.cosim.instances import (extracted, extraction_root, loadable_path,
                                        remove_extracted)
    bad = tmp_path / "x é"
    bad.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(bad))
    root = extraction_root()
    assert loadable_path(root) and root != str(bad)
    copy = tmp_path / "é+ü.fmu"
    shutil.copy2(crashing_fmu, copy)
    d = extracted(copy)
    assert loadable_path(d) and Path(d).parent == Path(root) and "_" in Path(d).name
    remove_extracted()
    assert not os.path.exists(d)
    assert not loadable_path("/tmp/x y") and not loadable_path("/tmp/a+b")


def test_stability_with_a_controller_that_raises_names_its_error(fmus, failing_fmu, tmp_path):
    """It restored the saved state of the instance that had returned fatal: SIGSEGV. Now the
    FMU's own error, exit 1."""
    env, tmp = env_with_tmp(tmp_path)
    p = orchestrator("stability", *sets("controller.parameters.fail_time=0.05"), "--controller",
                     failing_fmu, "--method", "gauss-seidel", "--fmus", fmus["vehicle"].parent,
                     "--out", tmp_path / "out", env=env)
    assert p.returncode == 1, p.stdout + p.stderr
    line = error_line(p.stderr)
    assert "instance 'ctrl1' failed at t = 0.05 s: fmi2DoStep returned status 4 (fatal)" in line
    assert "sensor bus lost" in line
    nothing_left(tmp)


# -- the supervisor itself ---------------------------------------------------------------------
def test_call_hands_back_values_exceptions_and_exits():
    from orchestrator.cosim import isolation
    from orchestrator.cosim.instances import StepError

    assert isolation.call(lambda: (os.getpid(), np.arange(3)), timeout_s=10)[0] != os.getpid()

    def fails():
        raise StepError("ctrl1", 0.25, "fmi2DoStep returned fatal")
    with pytest.raises(StepError) as e:
        isolation.call(fails, timeout_s=10)
    assert (e.value.instance, e.value.t) == ("ctrl1", 0.25)

    def bug():
        return 1 / 0
    with pytest.raises(ZeroDivisionError) as e:
        isolation.call(bug, timeout_s=10)
    assert "in the supervised child process" in "".join(getattr(e.value, "__notes__", []))

    with pytest.raises(isolation.Crash) as e:
        isolation.call(lambda: os._exit(5), timeout_s=10)
    assert str(e.value) == ("the co-simulation's process ended with exit code 5 without a "
                            "result, outside any FMU call")
    assert e.value.partial is None and not e.value.loading


def test_meanwhile_runs_here_while_the_child_works_and_is_joined():
    """``meanwhile`` (run: matplotlib's imports for the figure) runs in this process, in a
    thread started after the fork, at the same time as the child (a pipe written by it is read
    by the child), and is done when ``call`` returns, also when the child raises; its own
    exception is ignored."""
    import threading

    from orchestrator.cosim import isolation

    r, w = os.pipe()
    seen = []

    def meanwhile():
        seen.append(threading.current_thread() is not threading.main_thread())
        os.write(w, b"x")

    def child():
        return os.read(r, 1)                # waits for meanwhile, so both run at once

    assert isolation.call(child, timeout_s=10, meanwhile=meanwhile) == b"x"
    assert seen == [True]
    done = threading.Event()

    def slow():
        time.sleep(0.3)
        done.set()

    def fails():
        raise ValueError("child")
    with pytest.raises(ValueError):
        isolation.call(fails, timeout_s=10, meanwhile=slow)
    assert done.is_set()

    def bad():
        raise RuntimeError("meanwhile")
    assert isolation.call(lambda: 7, timeout_s=10, meanwhile=bad) == 7
    os.close(r)
    os.close(w)


def test_the_child_asks_and_the_parent_answers_in_order():
    """``ask`` from the child, ``on_message`` in the parent: every message answered in
    order, the parent's own state changed (a callback runs in the caller's process); an
    exception of ``on_message`` ends the child and is raised by ``call``; ``ask`` without
    ``on_message`` is refused."""
    from maglev.errors import SimulationError
    from orchestrator.cosim import isolation

    parent = os.getpid()
    got = []

    def answer(msg):
        got.append((os.getpid(), msg))
        return msg[::-1]

    def child():
        return [isolation.ask(b"%d-x" % i) for i in range(200)], os.getpid()

    replies, pid = isolation.call(child, timeout_s=10, on_message=answer)
    assert pid != parent and replies == [(b"%d-x" % i)[::-1] for i in range(200)]
    assert got == [(parent, b"%d-x" % i) for i in range(200)]

    class Refused(Exception):
        pass

    def refuse(msg):
        raise Refused(msg.decode())

    with pytest.raises(Refused, match="0-x"):
        isolation.call(child, timeout_s=10, on_message=refuse)
    with pytest.raises(SimulationError, match="has no on_message"):
        isolation.call(lambda: isolation.ask(b"?"), timeout_s=10)
