"""Every FMU of one build carries the same resources, on a clean checkout too.

The LQG design table (``maglev/control/lqg_designs.json``) is not in the repository: the build writes
it. It used to be written only when the controller FMU was built, and ``build`` packs the
vehicle and the guideway first, so a first build on a clean checkout packed them without it.
"""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _resources(fmu: Path) -> dict:
    with zipfile.ZipFile(fmu) as z:
        return {n: z.read(n) for n in z.namelist()
                if n.startswith("resources/maglev/")}


def test_a_first_build_on_a_clean_checkout_packs_one_set_of_resources(tmp_path):
    """A copy of the checkout without the design table, built into an empty folder by the
    command line: the four FMUs hold the same ``maglev`` package byte for byte, the table
    included."""
    src = tmp_path / "checkout"
    ignore = shutil.ignore_patterns("__pycache__", "lqg_designs.json", "*.part")
    for d in ("maglev", "fmus", "orchestrator"):
        shutil.copytree(ROOT / d, src / d, ignore=ignore)
    assert not (src / "maglev" / "control" / "lqg_designs.json").exists()
    out = tmp_path / "fmus"
    r = subprocess.run([sys.executable, "-m", "orchestrator", "build", "--out", str(out)],
                       cwd=src, env={**_env(), "PYTHONPATH": str(src)}, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    fmus = sorted(out.glob("*.fmu"))
    assert [f.name for f in fmus] == ["MaglevGuideway.fmu", "MaglevLQGController.fmu",
                                      "MaglevPIDController.fmu", "MaglevVehicle.fmu"]
    res = {f.name: _resources(f) for f in fmus}
    first = res["MaglevVehicle.fmu"]          # built first
    assert "resources/maglev/control/lqg_designs.json" in first
    assert "resources/maglev/control/lqg.py" in first
    for name, r_ in res.items():
        assert sorted(r_) == sorted(first), name
        for n in first:
            assert r_[n] == first[n], (name, n)
    # a second build finds the table current and leaves it as it is
    table = src / "maglev" / "control" / "lqg_designs.json"
    before = table.stat().st_mtime_ns
    r = subprocess.run([sys.executable, "-m", "orchestrator", "build", "--out", str(out)],
                       cwd=src, env={**_env(), "PYTHONPATH": str(src)}, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert table.stat().st_mtime_ns == before


def _env():
    return {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
