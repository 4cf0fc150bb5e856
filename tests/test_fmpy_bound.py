"""The lowest fmpy that pyproject.toml allows runs the FMUs the way the master does.

orchestrator.cosim.instances calls the FMI C functions of the library fmpy loaded (the public
``FMU2Slave.dll``, typed by fmpy) and fmpy's public API for the rest; pyproject.toml's lower
bound (0.3.20) is the lowest version the slow test below has run the FMUs with.
"""

import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _lower_bound() -> str:
    text = (ROOT / "pyproject.toml").read_text()
    m = re.search(r'"fmpy>=([0-9.]+)"', text)
    assert m, "pyproject.toml names no fmpy lower bound"
    return m.group(1)


def test_the_bound_is_one_the_code_can_use():
    # 0.3.20 is the lowest fmpy the slow test has run (set, step, get, save and restore the
    # state, terminate); a lower bound would allow a version nobody ran
    assert tuple(int(v) for v in _lower_bound().split(".")) >= (0, 3, 20)


@pytest.mark.slow  # installs fmpy at the bound from the package index (about 20 s)
def test_the_lowest_fmpy_allowed_steps_an_fmu(fmus, tmp_path):
    """A vehicle FMU through orchestrator.cosim.instances.FMUInstance with fmpy at the bound: its
    outputs after two steps equal the component's bit for bit (the same model behind both),
    and a step redone from a saved state (fmi2GetFMUstate / fmi2SetFMUstate) gives the same
    outputs again bit for bit."""
    bound = _lower_bound()
    target = tmp_path / "fmpy"
    p = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target",
                        str(target), f"fmpy=={bound}"], capture_output=True, text=True,
                       timeout=300)
    if p.returncode:
        pytest.skip(f"fmpy=={bound} cannot be installed here: {p.stderr.strip()[-200:]}")
    script = textwrap.dedent(f"""
        import os, sys
        sys.path.insert(0, {str(target)!r})
        import fmpy
        assert fmpy.__version__ == {bound!r}, fmpy.__version__
        from orchestrator.cosim.instances import FMUInstance
        from maglev.components.vehicle import VehicleComponent
        inst = FMUInstance({str(fmus["vehicle"])!r}, "car1")
        comp = VehicleComponent()
        surface, out = inst.port_group(["surface_1"]), inst.port_group(["airgap_1", "force_1"])
        for k in range(2):
            surface.set([1e-3])
            inst.do_step(k * 1e-3, 1e-3)
            comp.set_input("surface_1", 1e-3)
            comp.do_step(k * 1e-3, 1e-3)
        got = out.get().tolist()
        want = [comp.output("airgap_1"), comp.output("force_1")]
        # a step rolled back with the saved state and redone gives the same outputs
        s = inst.get_state()
        surface.set([2e-3])
        inst.do_step(2e-3, 1e-3)
        first = out.get().tolist()
        inst.set_state(s)
        inst.free_state(s)
        surface.set([2e-3])
        inst.do_step(2e-3, 1e-3)
        again = out.get().tolist()
        inst.terminate()
        ok = got == want and first == again
        print("same" if ok else f"differ {{got}} {{want}} {{first}} {{again}}")
        sys.stdout.flush()
        os._exit(0)        # no interpreter teardown after pythonfmu (tests/conftest.py)
    """)
    p = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "same"
