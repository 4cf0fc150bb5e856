"""The scripts of examples/ run as a user runs them (a fresh interpreter, the FMUs of the test
session) and print what they say; the study's on a Client the script made, left open."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_example(name, fmus, tmp_path, timeout=600):
    env = dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS="1")
    p = subprocess.run([sys.executable, str(ROOT / "examples" / name),
                        str(fmus["vehicle"].parent), str(tmp_path / "out")],
                       cwd=tmp_path, capture_output=True, text=True, timeout=timeout, env=env)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "Traceback" not in p.stderr, p.stderr
    return p.stdout


def test_every_example_is_tested():
    assert {p.name for p in (ROOT / "examples").glob("*.py")} == {
        "run.py", "compare_controllers.py", "study_on_client.py", "criterion.py"}


def test_example_run(fmus, tmp_path):
    out = run_example("run.py", fmus, tmp_path)
    assert "<Outcome ok" in out and "wrote" in out and "Figure" in out
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert f"watched {s['n_steps']} steps, the last at t = {s['simulated_time_s']:.3f} s" in out
    assert (tmp_path / "out" / "summary.json").is_file()


def test_example_compare_controllers(fmus, tmp_path):
    out = run_example("compare_controllers.py", fmus, tmp_path)
    lines = [ln.split() for ln in out.splitlines()[1:]]
    assert [ln[:2] for ln in lines] == [["lqg", "60"], ["lqg", "110"], ["pid", "60"],
                                        ["pid", "110"]]


def test_example_study_on_a_client(fmus, tmp_path):
    out = run_example("study_on_client.py", fmus, tmp_path)
    assert "<StudyResult speed: 3 rows, 0 failed" in out, out
    assert "the client is still yours: running" in out, out
    assert (tmp_path / "out" / "report.md").is_file()


@pytest.mark.slow
def test_example_criterion(fmus, tmp_path):
    out = run_example("criterion.py", fmus, tmp_path, timeout=1200)
    assert "smallest DR" in out
    assert (tmp_path / "out" / "criterion.json").is_file()
