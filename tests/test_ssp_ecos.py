"""The exported SSP in a second foreign host, Ecos (ecospy 0.7.2), beside libcosim and the
orchestrator's own ``jacobi`` at the same step.

Ecos applies only the parameter set whose name ``init`` is given (none without a name). The
package used to give each component's set its own name (``guideway_parameters``,
``car1_parameters``, ...): whichever name a user chose, the other components kept their FMU
defaults, and car 2 started at car 1's default position and ran on top of it (DMF 1.69, no
warning). Every set is now named :data:`orchestrator.fmu.ssp.PARAMETER_SET`.

ecospy's library links oneTBB (``libtbb.so.12``, the PyPI package ``tbb``, which installs it in
``<prefix>/lib`` of the Python environment, not beside ecospy), and the loader reads
``LD_LIBRARY_PATH`` once, when a process starts: Ecos runs in a subprocess
(``tests/ecos_runner.py``) started with that folder on it.

Figures measured when the tests were written, short scenario (2 cars, 1 girder, 20 m lead-in,
2.48 s) at 1 ms, against jacobi: forces 8e-8 N of 9e4 N, heave and midspan 4e-15 m (Ecos'
clock adds h at each step: t ends 1.6e-13 s early); libcosim: gaps 2e-16 m, forces 2e-10 N.
Gaps: Ecos reads an output after it has passed the new inputs (``apply_sets`` after the
transfer), so its gap at t_k+1 uses the guideway's surface at t_k+1 where jacobi and libcosim
read it with the surface extrapolated over the step: max error against the monolithic
reference 0.037 mm (Ecos) against 0.058 mm (jacobi, libcosim).
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from maglev import config, scenario
from orchestrator.fmu import ssp

SETS = ["guideway.girders=1", "guideway.lead_in_m=20"]
H = 1e-3                                    # the step of all three hosts [s]
RUNNER = Path(__file__).with_name("ecos_runner.py")


def tbb_lib_dir() -> Path | None:
    """The folder of oneTBB's ``libtbb.so.12`` as pip installed the ``tbb`` package (the
    environment's ``lib/``: ``sys.prefix/lib`` for a venv and for pyenv's Python alike), or
    None."""
    from importlib import metadata
    try:
        files = metadata.files("tbb") or []
    except metadata.PackageNotFoundError:
        return None
    for f in files:
        if f.name.startswith("libtbb.so.12"):
            return Path(f.locate()).resolve().parent
    return None


def run_ecos(spec: dict, tmp_path: Path) -> dict:
    """Run ``tests/ecos_runner.py`` on ``spec`` in a subprocess with oneTBB on the loader's
    path; its output (``time``, ``values``, ``read``, ``error``)."""
    if importlib.util.find_spec("ecospy") is None:
        pytest.skip("ecospy not installed (pip install -e '.[test]')")
    lib = tbb_lib_dir()
    if lib is None:
        pytest.skip("tbb (oneTBB, ecospy's runtime library) not installed")
    spec_file, out_file = tmp_path / "ecos_spec.json", tmp_path / "ecos_out.json"
    spec_file.write_text(json.dumps(spec))
    env = dict(os.environ)
    # Ecos unpacks the package into an ecos_ssp_* folder of the temporary folder and leaves
    # it there (measured: 3 MB a run): the test's own
    (tmp_path / "tmp").mkdir(exist_ok=True)
    env["TMPDIR"] = str(tmp_path / "tmp")
    env["LD_LIBRARY_PATH"] = os.pathsep.join(
        [str(lib)] + [p for p in env.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p])
    r = subprocess.run([sys.executable, str(RUNNER), str(spec_file), str(out_file)], env=env,
                       capture_output=True, text=True, timeout=600)
    assert out_file.is_file(), f"Ecos runner exited {r.returncode}: {r.stderr[-3000:]}"
    return json.loads(out_file.read_text())


@pytest.fixture(scope="module")
def sc():
    return scenario.build(config.load(None, SETS))


@pytest.fixture(scope="module")
def ssp_file(sc, fmus, tmp_path_factory):
    return ssp.export_ssp(sc, fmus, tmp_path_factory.mktemp("ssp") / "system.ssp")


def _names(nc):
    """Real variables recorded at every step, by kind."""
    return {
        "gap": [f"car{k + 1}::airgap_{j}" for k in range(nc) for j in (1, 2, 3)],
        "force": [f"car{k + 1}::force_{j}" for k in range(nc) for j in (1, 2, 3)],
        "pos": [f"car{k + 1}::position_{j}" for k in range(nc) for j in (1, 2, 3)],
        "heave": [f"car{k + 1}::heave" for k in range(nc)],
        "pitch": [f"car{k + 1}::pitch" for k in range(nc)],
    }


def test_every_parameter_set_has_the_one_name(ssp_file):
    with zipfile.ZipFile(ssp_file) as z:
        root = ET.fromstring(z.read(ssp.SSD_NAME))
    sets = root.findall(".//{%s}ParameterSet" % ssp.NS["ssv"])
    assert len(sets) == 5                               # guideway, 2 cars, 2 controllers
    assert {s.get("name") for s in sets} == {ssp.PARAMETER_SET}


def _libcosim_run(path, sc, n_steps, names):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy._internal import get_last_error_message
    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_ssp_file(str(path), step_size=round(H * 1e9))
    assert ex is not None, get_last_error_message()
    idx = {s.name.decode(): s.index for s in ex.slave_infos()}
    vr = {n: {v.name.decode(): v.reference for v in ex.slave_variables(i)}
          for n, i in idx.items()}
    obs = CosimObserver.create_last_value()
    assert ex.add_observer(obs)
    rec = [n for kind in names.values() for n in kind]
    out = np.full((n_steps + 1, len(rec)), np.nan)
    for i in range(1, n_steps + 1):
        assert ex.step(), f"libcosim step {i}: {get_last_error_message()}"
        for c, name in enumerate(rec):
            inst, var = name.split("::")
            out[i, c] = obs.last_real_values(idx[inst], [vr[inst][var]])[0]
    return out


def _columns(values, names):
    out, c = {}, 0
    for kind, ids in names.items():
        out[kind] = values[:, c:c + len(ids)]
        c += len(ids)
    return out


def test_ecos_and_libcosim_run_the_ssp_as_jacobi(sc, fmus, ssp_file, tmp_path):
    """The exported package in Ecos (``init(parameter_set="run")``) and in libcosim at 1 ms,
    beside ``run --method jacobi --step 0.001`` with the same FMUs and the monolithic
    reference.

    Ecos applies every bound parameter (read back), the magnets move where the scenario puts
    them (car 2 13.5 m behind car 1), and the outputs a step cannot see through an input
    (forces, heave, pitch, midspan: no feedthrough) are jacobi's to 1e-9 of their peaks
    (measured 1e-12: the clock's round-off); libcosim's are jacobi's to 1e-12 of the peaks
    (measured 2e-15). The gaps, read by Ecos with the new surface passed, are no farther from
    the reference than jacobi's (0.037 against 0.058 mm).
    """
    from maglev.reference import solve_reference
    from orchestrator.cosim.run import cosimulate

    nc = sc.train.n_cars
    n = int(round(sc.t_end / H))
    names = _names(nc)
    names["mid"] = ["guideway::midspan_1"]
    table = ssp.component_table(sc)
    kinds = {"Real": "real", "Integer": "integer", "Boolean": "bool", "String": "string"}
    classes = ssp._classes()
    read, expected = {k: [] for k in kinds.values()}, {}
    for inst, kind, params in table:
        ports = {p.name: p for p in classes[kind].PARAMETERS}
        for pname, value in params.items():
            read[kinds[ports[pname].type]].append(f"{inst}::{pname}")
            expected[f"{inst}::{pname}"] = value
    spec = {"ssp": str(ssp_file), "step": H, "n_steps": n, "parameter_set": ssp.PARAMETER_SET,
            "record": [v for kind in names.values() for v in kind], "read": read}
    eco = run_ecos(spec, tmp_path)
    assert eco["error"] is None, eco["error"]
    assert len(eco["time"]) == n + 1
    np.testing.assert_allclose(eco["time"], H * np.arange(n + 1), rtol=0, atol=1e-12)
    for ident, value in expected.items():               # every binding reached its instance
        assert eco["read"][ident] == value, (ident, eco["read"][ident], value)

    e = _columns(np.array(eco["values"]), names)
    jac, _, _ = cosimulate(sc, fmus=fmus, method="jacobi", step=H)
    assert jac.status == "ok" and len(jac.time) == n + 1
    lc = _columns(_libcosim_run(ssp_file, sc, n, names), names)
    t = jac.time
    np.testing.assert_allclose(e["pos"], sc.positions(t), rtol=0, atol=1e-9)
    np.testing.assert_allclose(lc["pos"][1:], sc.positions(t[1:]), rtol=0, atol=1e-9)
    z0 = sc.train.car.z0
    jv = {"force": jac.force, "heave": jac.heave, "pitch": jac.pitch, "mid": jac.midspan}
    for kind, ref_ in jv.items():
        peak = np.abs(ref_).max()
        d_e = np.abs(e[kind] - ref_).max()
        d_l = np.abs(lc[kind][1:] - ref_[1:]).max()
        print(f"\n{kind}: Ecos - jacobi {d_e:.3g}, libcosim - jacobi {d_l:.3g} (peak {peak:.3g})")
        assert d_e <= 1e-9 * peak, kind
        assert d_l <= 1e-12 * peak, kind
    np.testing.assert_allclose(lc["gap"][1:] - z0, jac.gap[1:], rtol=0, atol=1e-12)

    ref = solve_reference(sc, rtol=1e-7, atol=1e-10, sample_step=H)
    assert ref.status == "ok" and len(ref.time) == n + 1
    err_e = np.abs(e["gap"][1:] - z0 - ref.gap[1:]).max()
    err_j = np.abs(jac.gap[1:] - ref.gap[1:]).max()
    print(f"gap error against the reference: Ecos {err_e * 1e3:.4f} mm, jacobi "
          f"{err_j * 1e3:.4f} mm (peak {np.abs(ref.gap).max() * 1e3:.3f} mm)")
    assert err_e <= err_j
    # the girder under the train as the reference has it (car 2 on car 1 gave DMF 1.69)
    peak_mid = np.abs(ref.midspan).max()
    assert np.abs(e["mid"] - ref.midspan).max() < 0.01 * peak_mid


def test_libcosim_is_bit_identical_with_one_set_name_or_one_per_component(sc, ssp_file,
                                                                         tmp_path):
    """libcosim applies every binding whatever its set's name: the package with one name per
    component (as exported before) and with the one name give the same numbers to the bit."""
    legacy = tmp_path / "legacy.ssp"
    with zipfile.ZipFile(ssp_file) as z, zipfile.ZipFile(legacy, "w") as out:
        for item in z.infolist():
            data = z.read(item)
            if item.filename == ssp.SSD_NAME:
                root = ET.fromstring(data)
                for comp in root.iter("{%s}Component" % ssp.NS["ssd"]):
                    for s in comp.iter("{%s}ParameterSet" % ssp.NS["ssv"]):
                        s.set("name", f"{comp.get('name')}_parameters")
                data = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
            out.writestr(item, data)
    names = _names(sc.train.n_cars)
    names["mid"] = ["guideway::midspan_1"]
    n = int(round(sc.t_end / H))
    a = _libcosim_run(ssp_file, sc, n, names)
    b = _libcosim_run(legacy, sc, n, names)
    np.testing.assert_array_equal(a, b)
