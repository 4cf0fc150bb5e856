"""The controller registry (maglev/control/registry.py) is the one list of the shipped
controllers: no other source file names a kind, and an entry added here flows through the
configuration, the scenario, the components' parameters, the co-simulated system, the SSP
export, the run summary, the cache keys and the stability analysis without another edit."""

import ast
import dataclasses
import io
import re
import tokenize
from pathlib import Path

import numpy as np
import pytest

from maglev import config, scenario
from maglev.components.mapping import component_parameters
from maglev.control import registry
from maglev.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]

#: the files allowed to name a shipped controller: the registry, each controller's own law,
#: component and slave script, and the components' package that exports the classes
OWN = {"maglev/control/registry.py", "maglev/control/lqg.py", "maglev/control/pid.py",
       "maglev/components/controller.py", "maglev/components/__init__.py",
       "fmus/controller/controller_fmu.py", "fmus/pid/pid_fmu.py"}


def _named(path: Path, words: set, names: set) -> list[str]:
    """Where ``path``'s code names a shipped controller: a string literal that is one of
    ``words`` (or quotes one inside an f-string), a name that is one of ``names``. Comments
    and docstrings are prose, not lists of kinds: only code tokens count."""
    hits = []
    quoted = re.compile("|".join(rf"[\"']{re.escape(w)}[\"']" for w in words))
    for tok in tokenize.generate_tokens(io.StringIO(path.read_text()).readline):
        if tok.type == tokenize.STRING:
            try:
                value = ast.literal_eval(tok.string)
            except (ValueError, SyntaxError):          # an f-string: its quoted pieces
                value = None
            if value in words or (value is None and quoted.search(tok.string)):
                hits.append(f"{path.relative_to(ROOT)}:{tok.start[0]}: {tok.string[:60]}")
        elif tok.type == tokenize.NAME and tok.string in names:
            hits.append(f"{path.relative_to(ROOT)}:{tok.start[0]}: {tok.string}")
    return hits


def test_the_registry_is_the_only_list_of_the_controllers():
    specs = registry.CONTROLLERS.values()
    # the kinds, the model names and the FMU keys ("controller", the LQG's, is every
    # controller's word too, and is left out)
    words = ({s.kind for s in specs} | {s.model_name for s in specs}
             | {s.fmu_key for s in specs if s.fmu_key != "controller"})
    names = {s.component.partition(":")[2] for s in specs}
    assert {"lqg", "pid", "MaglevPIDController"} <= words                 # the scan is armed
    files = [f for top in ("maglev", "orchestrator", "fmus") for f in sorted((ROOT / top).rglob("*.py"))]
    assert _named(ROOT / "maglev/control/registry.py", words, names)    # and finds them
    hits = [h for f in files if f.relative_to(ROOT).as_posix() not in OWN
            for h in _named(f, words, names)]
    assert not hits, "\n".join(hits)


@pytest.mark.parametrize("kind", sorted(registry.CONTROLLERS))
def test_a_shipped_entry_matches_its_component_and_slave_script(kind):
    spec = registry.get(kind)
    cls = spec.component_class()
    assert cls.MODEL_NAME == spec.model_name
    script = ROOT / spec.slave_script
    # the slave declares the class of the model's name over the component (fmus/maglev_fmu_slave.py)
    text = script.read_text()
    assert f"class {spec.model_name}(Fmi2Slave)" in text and f"@slave({cls.__name__}" in text


def test_register_refuses_a_kind_that_is_taken_or_a_path():
    lqg = registry.get("lqg")
    for kind in ("lqg", "fmu", "my.fmu", "a/b", ""):
        with pytest.raises(ValueError):
            registry.register(dataclasses.replace(lqg, kind=kind, fmu_key="other"))
    with pytest.raises(ValueError, match="FMU key"):
        registry.register(dataclasses.replace(lqg, kind="other", fmu_key="vehicle"))
    assert "other" not in registry.CONTROLLERS


@pytest.fixture
def toy():
    """A third shipped controller: the LQG's law and component under another name."""
    spec = registry.register(dataclasses.replace(
        registry.get("lqg"), kind="toy", label="Toy", fmu_key="toy",
        model_name="MaglevToyController", slave_script="fmus/toy/toy_fmu.py", comparisons=()))
    try:
        yield spec
    finally:
        registry.CONTROLLERS.pop("toy")


def _scenario(kind):
    sets = [f'controller.kind="{kind}"', "guideway.girders=1", "train.cars=1"]
    return scenario.build(config.load(None, sets))


def test_a_registered_controller_flows_through_config_scenario_and_components(toy):
    assert "toy" in config.CONTROLLER_KINDS                  # what run/stability --controller check
    with pytest.raises(ConfigError, match='"toy"'):          # named among the allowed kinds
        config.controller_kind(config.load(None, ['controller.kind="nothing"']))
    sc, ref = _scenario("toy"), _scenario("lqg")
    assert sc.controller_kind == "toy" and sc.controller_settings is None
    with pytest.raises(ConfigError, match="LQG takes"):     # its parameters are the LQG's
        scenario.build(config.load(None, ['controller.kind="toy"', "controller.parameters.kp=1"]))
    law, law_ref = sc.controller_law(), ref.controller_law()
    for a in ("Ac", "Bc", "Cc", "Dc"):                       # the same design, exactly
        np.testing.assert_array_equal(getattr(law, a), getattr(law_ref, a))
    assert component_parameters(sc)["controller"] == component_parameters(ref)["controller"]


def test_a_registered_controller_flows_through_system_ssp_summary_and_keys(toy):
    from maglev.components.controller import ControllerComponent
    from orchestrator.cosim.run import controller_name
    from orchestrator.cosim.system import CosimSystem
    from orchestrator.fmu.keys import fmu_files
    from orchestrator.fmu.ssp import build_ssd, component_table

    sc = _scenario("toy")
    system = CosimSystem(sc)                                 # the in-process components
    assert system.controller_kind == "toy"
    assert all(type(c.comp) is ControllerComponent for c in system.ctrls)
    assert system.ctrl_inputs == CosimSystem(_scenario("lqg")).ctrl_inputs
    system.terminate()

    table = component_table(sc)
    assert [(name, kind) for name, kind, _ in table] == [
        ("guideway", "guideway"), ("car1", "vehicle"), ("ctrl1", "toy")]
    assert table[2][2] == component_parameters(sc)["controller"][0]
    files = {"guideway": "MaglevGuideway.fmu", "vehicle": "MaglevVehicle.fmu",
             "toy": "MaglevToyController.fmu"}
    root = build_ssd(sc, files).getroot()
    assert "Toy controller" in root.get("description")
    ctrl = [e for e in root.iter() if e.tag.endswith("}Component") and e.get("name") == "ctrl1"]
    assert ctrl[0].get("source") == "resources/MaglevToyController.fmu"
    ports = {c.get("name") for c in ctrl[0].iter() if c.tag.endswith("}Connector")}
    assert {"preset", "softness", "airgap_1", "voltage_1"} <= ports

    assert controller_name(sc) == "MaglevToyController (Toy, preset paper)"
    assert fmu_files({}, "toy") == []                        # a shipped kind is no file
    assert ("Toy", {"controller.kind": "toy"}) in registry.comparison_series()


def test_a_registered_controller_is_analysed_in_process(toy):
    from orchestrator.analysis import stability as st

    cfg = config.load(None, ['controller.kind="toy"'])
    ref = config.load(None, [])
    loop, loop_ref = st.Loop(cfg, "car-controller"), st.Loop(ref, "car-controller")
    try:
        assert loop.mode == "matrix"
        # the same component and parameters: the same one-step map, to rounding
        assert loop.radius("gauss-seidel", 0.006) == pytest.approx(
            loop_ref.radius("gauss-seidel", 0.006), rel=1e-12)
    finally:
        loop.close()
        loop_ref.close()
