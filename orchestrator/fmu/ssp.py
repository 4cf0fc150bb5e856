"""Export the co-simulated system as an SSP 1.0 package (``.ssp``) for other co-simulation tools.

``export_ssp(sc, fmus, out_path)`` writes a zip archive with

* ``SystemStructure.ssd`` at its root: one ``ssd:System`` whose ``ssd:Elements`` are the
  components ``guideway``, ``car1..carN`` (the vehicle FMU) and ``ctrl1..ctrlN`` (the controller
  FMU of ``controller.kind``: the LQG or the PID), each with ``source="resources/<FMU file>"``, all its variables as ``ssd:Connectors``
  (kind ``parameter``/``input``/``output``, type ``ssc:Real``/``Integer``/``Boolean``/``String``,
  the SI unit of a Real where it has one, defined in ``ssd:Units``) and the parameter values of
  the run (:func:`maglev.components.component_parameters`) as one ``ssd:ParameterBinding`` with an
  inline ``ssv:ParameterSet``, named :data:`PARAMETER_SET` in every component; ``ssd:Connections`` are the list of
  :func:`orchestrator.cosim.connections.connections` for the run's cars, the same that
  :mod:`orchestrator.cosim.system` connects; ``ssd:DefaultExperiment`` runs from 0 to
  ``sc.t_end`` and carries an OSP annotation (``osp:FixedStepAlgorithm``) with the step, which
  libcosim/OSP uses and other tools ignore.
* ``resources/``: the three FMUs (instances of the same FMU share the file).

The archive uses only SSP 1.0 features (no signal dictionaries, no parameter mappings, no
transformations), so any SSP 1.0 importer can run it with its own master algorithm; see
``docs/ssp.md`` for libcosim and for the accuracy to expect from a plain fixed-step master.

Command line: ``python -m orchestrator export-ssp [CONFIG.toml] [--set K=V ...] [--out FILE.ssp]
[--fmus DIR]`` (:mod:`orchestrator.cli.ssp`).
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from maglev.control import registry as controllers
from maglev.errors import ConfigError, OutputError, ParameterError

from ..cosim.connections import connections

__all__ = ["NS", "SSD_NAME", "PARAMETER_SET", "connections", "component_table", "build_ssd", "export_ssp"]

#: XML namespaces of SSP 1.0 (and the OSP annotation); the prefixes are the standard's own,
#: which some importers (libcosim) rely on literally
NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
SSD_NAME = "SystemStructure.ssd"
#: the name of every component's parameter set. One name for all: a host that applies the
#: sets by name (Ecos: ``init(parameter_set=...)``, nothing without one) then applies the
#: whole run's with one call; with a name per component it could apply one component's only
#: and leave the others at their FMU defaults (car 2 on car 1's start position, without a
#: word). libcosim applies every binding whatever its name (bit-identical runs, tested).
PARAMETER_SET = "run"
SSP_VERSION = "1.0"
OSP_ANNOTATION = "com.opensimulationplatform"
#: fixed step of the OSP annotation when the run does not give one [s]: a plain fixed-step
#: master is the orchestrator's jacobi, second order with these FMUs; 1 ms is jacobi's default
#: step (0.5 % max-gap error on the baseline, docs/ssp.md)
DEFAULT_STEP = 1e-3
_INT_MIN, _INT_MAX = -2 ** 31, 2 ** 31 - 1     # xs:int and fmi2Integer

for _p, _uri in NS.items():
    ET.register_namespace(_p, _uri)


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


# --------------------------------------------------------------------------------------------
# the system: components, connections
# --------------------------------------------------------------------------------------------

def component_table(sc) -> list[tuple[str, str, dict]]:
    """``[(instance name, FMU kind, parameter dict), ...]`` of the run, guideway first.

    FMU kind is ``"guideway"``, ``"vehicle"`` or, for the controllers, the ``fmu_key`` of the
    run's ``controller.kind`` in :mod:`maglev.control.registry` (the keys of ``fmus``).

    Raises
    ------
    ConfigError
        For a foreign controller FMU (``controller.kind`` a path): the export carries the
        project's own FMUs only.
    """
    from maglev.components.mapping import component_parameters
    if not controllers.is_shipped(sc.controller_kind):
        raise ConfigError(f"export-ssp: controller.kind must be one of "
                          f"{controllers.allowed_text()} (a foreign controller FMU is not "
                          f"exported)")
    p = component_parameters(sc)
    nc = sc.train.n_cars
    ctrl = controllers.get(sc.controller_kind).fmu_key
    return ([("guideway", "guideway", p["guideway"])]
            + [(f"car{k + 1}", "vehicle", p["vehicle"][k]) for k in range(nc)]
            + [(f"ctrl{k + 1}", ctrl, p["controller"][k]) for k in range(nc)])


def _classes():
    """The component class of every FMU kind (read now: the registry may have grown)."""
    from maglev.components.guideway import GuidewayComponent
    from maglev.components.vehicle import VehicleComponent
    return {"guideway": GuidewayComponent, "vehicle": VehicleComponent,
            **{s.fmu_key: s.component_class() for s in controllers.CONTROLLERS.values()}}


def _ports(kind):
    cls = _classes()[kind]
    return tuple(cls.PARAMETERS) + tuple(cls.INPUTS) + tuple(cls.OUTPUTS)


def _check_fmu(kind: str, path: Path) -> None:
    """The FMU at ``path`` declares every port of its component with the same causality and type."""
    from ..cosim.instances import check_fmu_file
    md = check_fmu_file(path, what=f"{kind} FMU")
    have = {v.name: v for v in md.modelVariables}
    for p in _ports(kind):
        v = have.get(p.name)
        if v is None or v.causality != p.causality or v.type != p.type:
            got = "missing" if v is None else f"{v.causality} {v.type}"
            raise ConfigError(f"{path.name} is not the {kind} FMU of this version: variable "
                              f"{p.name!r} should be {p.causality} {p.type}, is {got} "
                              f"(rebuild with python -m orchestrator build)")


# --------------------------------------------------------------------------------------------
# XML
# --------------------------------------------------------------------------------------------

def _fmt_real(name: str, value) -> str:
    x = float(value)
    if not math.isfinite(x):
        raise ParameterError(f"{name} = {value!r} is not a finite number")
    return repr(x)           # shortest string that round-trips the double exactly


def _parameter_element(parent, instance: str, port, value):
    par = ET.SubElement(parent, _q("ssv", "Parameter"), name=port.name)
    full = f"{instance}.{port.name}"
    if port.type == "Real":
        attrs = {"value": _fmt_real(full, value)}
        if port.unit:
            attrs["unit"] = port.unit
        ET.SubElement(par, _q("ssv", "Real"), attrs)
    elif port.type == "Integer":
        if isinstance(value, bool) or int(value) != value:
            raise ParameterError(f"{full} = {value!r} must be an integer")
        v = int(value)
        if not _INT_MIN <= v <= _INT_MAX:
            raise ParameterError(f"{full} = {v} does not fit an FMI/SSP Integer; allowed "
                                 f"[{_INT_MIN}, {_INT_MAX}]")
        ET.SubElement(par, _q("ssv", "Integer"), value=str(v))
    elif port.type == "Boolean":
        ET.SubElement(par, _q("ssv", "Boolean"), value="true" if value else "false")
    elif port.type == "String":
        ET.SubElement(par, _q("ssv", "String"), value=str(value))
    else:                                            # pragma: no cover - components use the four
        raise AssertionError(port.type)


def _units_element(tag_prefix: str, parent, units) -> None:
    from maglev.components.fmi import UNITS
    el = ET.SubElement(parent, _q(tag_prefix, "Units"))
    for u in units:
        unit = ET.SubElement(el, _q("ssc", "Unit"), name=u)
        ET.SubElement(unit, _q("ssc", "BaseUnit"), {k: str(v) for k, v in UNITS[u].items()})


def annotation_step(sc, step_size: float | None = None) -> float:
    """The step of the OSP annotation [s]: ``step_size``, else ``cosim.step_s``, else
    :data:`DEFAULT_STEP`; refused (ParameterError) unless it gives the run as a fixed-step
    run would (:func:`orchestrator.cosim.run.check_step`: at most 1,000,000 steps, the last whole
    one past the girders; 1e-300 s used to be written as it was)."""
    from ..cosim.run import check_step

    cfg_step = float(sc.config.get("cosim", {}).get("step_s", 0.0) or 0.0)
    h = float(step_size or cfg_step or DEFAULT_STEP)
    if not (h > 0 and math.isfinite(h)):
        raise ParameterError(f"step_size = {step_size!r} s must be > 0")
    check_step(sc, "jacobi", h)
    return h


def build_ssd(sc, fmu_files: dict, *, step_size: float | None = None,
              name: str = "MaglevTrainOnGuideway") -> ET.ElementTree:
    """The SystemStructureDescription of the run as an ElementTree (nothing written).

    Parameters
    ----------
    sc : maglev.scenario.Scenario
    fmu_files : dict
        ``{"vehicle": file name, "guideway": ..., "controller": ...}`` inside ``resources/``.
    step_size : float, optional
        Step of the OSP fixed-step annotation [s]; default ``cosim.step_s`` of the run's
        configuration, or :data:`DEFAULT_STEP` (1 ms) if that is 0 (``docs/ssp.md`` on
        choosing it).
    name : str
        Name of the system structure and of its system.
    """
    table = component_table(sc)
    h = annotation_step(sc, step_size)
    t_end = float(sc.t_end)

    root = ET.Element(_q("ssd", "SystemStructureDescription"), {
        "version": SSP_VERSION, "name": name, "generationTool": "maglev-cosim",
        "description": (f"Maglev train of {sc.train.n_cars} car(s) at {sc.V * 3.6:g} km/h on "
                        f"{sc.line.n_girders} girder(s) of {sc.girder.n_spans} x "
                        f"{sc.girder.span_m:g} m: guideway, vehicle and "
                        f"{controllers.get(sc.controller_kind).label} controller FMUs")})
    system = ET.SubElement(root, _q("ssd", "System"), name=name,
                           description="guideway, car1..carN (vehicle), ctrl1..ctrlN (controller)")
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    used_units: list[str] = []
    for inst, kind, params in table:
        comp = ET.SubElement(elements, _q("ssd", "Component"), {
            "name": inst, "type": "application/x-fmu-sharedlibrary",
            "source": f"resources/{fmu_files[kind]}", "implementation": "CoSimulation"})
        conns = ET.SubElement(comp, _q("ssd", "Connectors"))
        ports = _ports(kind)
        for p in ports:
            c = ET.SubElement(conns, _q("ssd", "Connector"), name=p.name, kind=p.causality)
            if p.description:
                c.set("description", p.description)
            t = ET.SubElement(c, _q("ssc", p.type))
            if p.type == "Real" and p.unit:
                t.set("unit", p.unit)
                if p.unit not in used_units:
                    used_units.append(p.unit)
        unknown = sorted(set(params) - {p.name for p in ports if p.causality == "parameter"})
        if unknown:                                  # component_parameters and the ports disagree
            raise ConfigError(f"{inst}: no parameter(s) {', '.join(unknown)} in the {kind} FMU")
        bindings = ET.SubElement(comp, _q("ssd", "ParameterBindings"))
        binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"),
                                type="application/x-ssp-parameter-set")
        values = ET.SubElement(binding, _q("ssd", "ParameterValues"))
        pset = ET.SubElement(values, _q("ssv", "ParameterSet"), version=SSP_VERSION,
                             name=PARAMETER_SET)
        plist = ET.SubElement(pset, _q("ssv", "Parameters"))
        set_units = []
        for p in ports:
            if p.causality == "parameter" and p.name in params:
                _parameter_element(plist, inst, p, params[p.name])
                if p.type == "Real" and p.unit and p.unit not in set_units:
                    set_units.append(p.unit)
        if set_units:
            _units_element("ssv", pset, set_units)

    links = ET.SubElement(system, _q("ssd", "Connections"))
    for a, ca, b, cb in connections(sc.train.n_cars):
        ET.SubElement(links, _q("ssd", "Connection"), startElement=a, startConnector=ca,
                      endElement=b, endConnector=cb)

    if used_units:
        _units_element("ssd", root, used_units)
    exp = ET.SubElement(root, _q("ssd", "DefaultExperiment"), startTime="0.0",
                        stopTime=repr(t_end))
    # OSP/libcosim: the master algorithm. The osp:Algorithm element must carry no attribute
    # (libcosim reads each of its children as an algorithm), so the namespace is declared on
    # the root, which ElementTree does for every namespace used.
    ann = ET.SubElement(ET.SubElement(exp, _q("ssd", "Annotations")), _q("ssc", "Annotation"),
                        type=OSP_ANNOTATION)
    ET.SubElement(ET.SubElement(ann, _q("osp", "Algorithm")), _q("osp", "FixedStepAlgorithm"),
                  baseStepSize=repr(h))
    ET.indent(root, space="  ")
    return ET.ElementTree(root)


# --------------------------------------------------------------------------------------------
# package
# --------------------------------------------------------------------------------------------

def export_ssp(sc, fmus: dict, out_path, *, step_size: float | None = None) -> Path:
    """Write the system of scenario ``sc`` as an SSP 1.0 package.

    Parameters
    ----------
    sc : maglev.scenario.Scenario
    fmus : dict
        ``{"vehicle": path, "guideway": path, "controller": path}`` of the built FMUs
        (:func:`orchestrator.fmu.build.build_fmus`); each is checked to declare the ports of its
        component and copied into ``resources/`` under its own file name.
    out_path : str or Path
        The ``.ssp`` file to write (its folder is created).
    step_size : float, optional
        Step of the OSP fixed-step annotation (see :func:`build_ssd`).

    Returns
    -------
    Path
        ``out_path``.

    Raises
    ------
    ConfigError
        A missing or mismatched FMU, an output path that is not a ``.ssp``.
    ParameterError
        A parameter value SSP cannot carry (an Integer beyond 32 bits, a non-finite Real).
    """
    out = Path(out_path)
    if out.suffix.lower() != ".ssp":
        raise ConfigError(f"--out {str(out)!r}: an SSP package must end in .ssp")
    files = {}
    kinds = []
    for _, kind, _ in component_table(sc):
        if kind not in kinds:
            kinds.append(kind)
    for kind in kinds:
        if kind not in fmus:
            raise ConfigError(f"export_ssp: no {kind} FMU given (keys: vehicle, guideway, "
                              f"controller, pid)")
        p = Path(fmus[kind])
        if not p.is_file():
            raise ConfigError(f"{kind} FMU {str(p)!r} not found")
        _check_fmu(kind, p)
        files[kind] = p
    names = {k: p.name for k, p in files.items()}
    if len(set(names.values())) != len(names):
        raise ConfigError(f"the FMUs need distinct file names, got {names}")
    tree = build_ssd(sc, names, step_size=step_size)
    data = ET.tostring(tree.getroot(), encoding="UTF-8", xml_declaration=True)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot create the folder {out.parent}: {e.strerror or e}") from None
    # a temporary name and a rename: an interrupt or a full disk never leaves a partial .ssp
    tmp = out.with_name(out.name + ".part")
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as z:
            z.writestr(SSD_NAME, data)
            for p in files.values():
                # FMUs are zips already: store them as they are
                z.write(p, f"resources/{p.name}", compress_type=zipfile.ZIP_STORED)
        tmp.replace(out)
    except OSError as e:
        raise OutputError(f"cannot write {out}: {e.strerror or e}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return out
