"""The lowest fmpy that pyproject.toml allows runs the FMUs the way the master does.

orchestrator.instances calls the FMI C functions through ``FMU2Slave._functions``, which
appeared in fmpy 0.3.26; pyproject.toml's lower bound must be a version that has it.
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
    # 0.3.26 is the first fmpy with FMU2Slave._functions; an older bound would install one
    # that orchestrator.instances cannot drive
    assert tuple(int(v) for v in _lower_bound().split(".")) >= (0, 3, 26)


@pytest.mark.slow  # installs fmpy at the bound from the package index (about 20 s)
def test_the_lowest_fmpy_allowed_steps_an_fmu(fmus, tmp_path):
    """A vehicle FMU through orchestrator.instances.FMUInstance with fmpy at the bound: its
    outputs after two steps equal the component's bit for bit (the same model behind both)."""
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
        from orchestrator.instances import FMUInstance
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
        print("same" if got == want else f"differ {{got}} {{want}}")
        sys.stdout.flush()
        os._exit(0)        # no interpreter teardown after pythonfmu (tests/conftest.py)
    """)
    p = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "same"
