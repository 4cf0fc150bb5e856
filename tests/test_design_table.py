"""The LQG design table: gains designed at FMU build time, reused bit for bit, so that a run
with the default parameters never imports python-control."""

import subprocess
import sys

import numpy as np

import maglev.control.lqg as mc
from maglev.control.lqg import LQGWeights, design_lqg, write_design_table
from maglev.parameters import VehicleParams


def test_stored_designs_are_the_python_control_designs(tmp_path, monkeypatch):
    """A design taken from the table is the one python-control makes, to the last bit (the
    table stores floats with 17 digits); a problem not in the table (another gap_ref) is
    designed with python-control and is stable."""
    path = write_design_table(tmp_path / "designs.json", loads=("full",),
                              presets=("paper", "robust"))
    monkeypatch.setattr(mc, "DESIGN_TABLE", path)
    monkeypatch.setattr(mc, "_designs", None)
    for load in ("full",):
        for preset in ("paper", "robust"):
            car, w = VehicleParams.for_load(load), LQGWeights.preset(preset)
            (_, _, _, *problem), key = mc._design_problem(car, w)
            assert key in mc._table()
            G, L = mc._solve_design(*problem)
            got = design_lqg(car, w)
            assert np.array_equal(got.G, G) and np.array_equal(got.L, L)
    other = design_lqg(VehicleParams.for_load("normal"), LQGWeights.preset("paper", gap_ref=3e-3))
    assert other.is_stable()


def test_a_default_design_imports_no_python_control(fmus):
    """After a build (the ``fmus`` fixture), a fresh process designs the default LQG (every
    load, both presets) without importing python-control (a changed weight designs with it:
    the test above)."""
    code = ("import sys\n"
            "from maglev.control.lqg import LQGWeights, design_lqg\n"
            "from maglev.parameters import VehicleParams\n"
            "for load in ('empty', 'normal', 'full'):\n"
            "    for p in ('paper', 'robust'):\n"
            "        design_lqg(VehicleParams.for_load(load), LQGWeights.preset(p))\n"
            "print('control' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, check=True).stdout.split()
    assert out == ["False"]
