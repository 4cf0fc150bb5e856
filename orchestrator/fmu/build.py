"""Build the FMUs (pythonfmu 0.7) with the ``maglev`` package in their resources.

``build_fmus(out_dir)`` writes ``MaglevVehicle.fmu``, ``MaglevGuideway.fmu``,
``MaglevLQGController.fmu`` and ``MaglevPIDController.fmu``. Each FMU carries its slave script,
the shared slave module ``fmus/maglev_fmu_slave.py``, pythonfmu's Python part and a copy of the
``maglev`` package in ``resources/``, so that a host needs only a Python with numpy, scipy and
python-control (see ``docs/fmus.md``). Before packing any FMU, every shipped controller's
``prepare`` runs (:mod:`maglev.control.registry`): the LQG is designed for the
default parameters (every load, both presets) into ``maglev/control/lqg_designs.json``
(:func:`maglev.control.lqg.write_design_table`) unless that table is current, so that every FMU
of a build carries the same resources and a controller instance with those parameters starts
without importing python-control. The modelDescription gets units,
feedthrough dependencies and InitialUnknowns from
:func:`maglev.components.fmi.annotate_model_description` while pythonfmu writes it.

Command line: ``python -m orchestrator build [--out DIR]`` (:mod:`orchestrator.cli.build`).
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

from maglev.control import registry as controllers

ROOT = Path(__file__).resolve().parents[2]
MAGLEV_DIR = ROOT / "maglev"
#: the shared slave factory every script uses (``fmus/maglev_fmu_slave.py``), shipped beside it
SLAVE_MODULE = ROOT / "fmus" / "maglev_fmu_slave.py"

#: name -> (slave script, model identifier): the vehicle, the guideway and every shipped
#: controller of :mod:`maglev.control.registry` (by its ``fmu_key``)
FMUS = {
    "vehicle": (ROOT / "fmus" / "vehicle" / "vehicle_fmu.py", "MaglevVehicle"),
    "guideway": (ROOT / "fmus" / "guideway" / "guideway_fmu.py", "MaglevGuideway"),
    **{s.fmu_key: (ROOT / s.slave_script, s.model_name) for s in controllers.CONTROLLERS.values()},
}

#: CoSimulation capability flags written into every modelDescription
OPTIONS = dict(
    needsExecutionTool=False,          # the model runs in-process; no external tool
    canHandleVariableCommunicationStepSize=True,
    canInterpolateInputs=False,        # rates are ordinary inputs, not fmi2SetRealInputDerivatives
    canBeInstantiatedOnlyOncePerProcess=False,
    canGetAndSetFMUstate=True,
    canSerializeFMUstate=True,
)


#: the folder ``run``, ``study`` and ``export-ssp`` build into and load from by default
DEFAULT_DIR = "build/fmus"

#: a build's stamp beside the FMUs: the digest of the sources each FMU was built from
STAMP = ".maglev-build.json"


def source_digest() -> str:
    """SHA-256 (16 hex digits) of what goes into the FMUs: the ``maglev`` package, the slave
    scripts, their shared slave module and the pythonfmu version. A folder of FMUs whose stamp differs was built from
    other sources (an older checkout) and is rebuilt by :func:`fmu_paths`."""
    import hashlib

    import pythonfmu

    h = hashlib.sha256(pythonfmu.__version__.encode())
    files = (sorted(MAGLEV_DIR.rglob("*.py")) + sorted(s for s, _ in FMUS.values())
             + [SLAVE_MODULE])
    for f in files:
        h.update(str(f.relative_to(ROOT)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _read_stamp(folder: Path) -> dict:
    import json
    try:
        return json.loads((folder / STAMP).read_text())
    except (OSError, ValueError):
        return {}


def _write_stamp(folder: Path, built: dict) -> None:
    import json

    from maglev.report import atomic_write

    stamp = _read_stamp(folder)
    stamp.update({FMUS[n][1]: source_digest() for n in built})
    atomic_write(folder / STAMP, lambda f: json.dump(stamp, f, indent=1, sort_keys=True))


def stale_fmus(folder, names=None) -> list[str]:
    """Names of the FMUs in ``folder`` that must be (re)built: missing, or stamped with other
    sources. An FMU without a stamp counts as current, except in :data:`DEFAULT_DIR` (which
    only the project writes, so no stamp there means an older version built it)."""
    folder = Path(folder)
    stamp = _read_stamp(folder)
    default = folder.resolve() == Path(DEFAULT_DIR).resolve()
    digest = None
    out = []
    for name in (FMUS if names is None else names):
        ident = FMUS[name][1]
        if not (folder / f"{ident}.fmu").is_file():
            out.append(name)
            continue
        if ident in stamp or default:
            digest = digest or source_digest()
            if stamp.get(ident) != digest:
                out.append(name)
    return out


def build_fmus(out_dir=DEFAULT_DIR, names=None, **options) -> dict:
    """Build the FMUs into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Destination folder (created if missing); existing FMUs are overwritten.
    names : iterable of str, optional
        A subset of the keys of :data:`FMUS` (``"vehicle"``, ``"guideway"``, ``"controller"``
        (the LQG), ``"pid"``; default: all).
    **options
        Overrides of :data:`OPTIONS` (e.g. ``needsExecutionTool=True`` for a host that wants it).

    Returns
    -------
    dict
        ``{name: Path of the .fmu}``.
    """
    from pythonfmu.builder import FmuBuilder

    from maglev.errors import OutputError
    from maglev.report import check_output_dir

    out = check_output_dir(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot create the folder {out}: {e.strerror or e}") from None
    opts = {**OPTIONS, **options}
    names = list(FMUS) if names is None else list(names)
    unknown = [n for n in names if n not in FMUS]
    if unknown:
        raise ValueError(f"unknown FMU name(s) {unknown}; valid: {', '.join(FMUS)}")
    # what a controller precomputes (the LQG: designed for the FMU's defaults, every load,
    # both presets) is packed with maglev into every FMU, not only the controller's: the FMUs
    # of one build carry the same resources whatever is built first (a host that loads the
    # vehicle first would otherwise meet a package without the table), and a controller
    # instance (and the run's own summary) starts without importing python-control unless
    # its parameters differ
    for spec in controllers.CONTROLLERS.values():
        if spec.prepare is not None:
            try:
                spec.prepare()
            except OSError:
                pass    # a read-only package: the FMUs design at initialisation, as before
    paths = {}
    for name in names:
        script, ident = FMUS[name]
        before = set(sys.path)
        # the script imports the shared slave module, which sits in fmus/ in the checkout (in
        # the FMU beside the script, in resources/, which pythonfmu's binary puts on the path)
        if str(SLAVE_MODULE.parent) not in sys.path:
            sys.path.insert(0, str(SLAVE_MODULE.parent))
        # built in a temporary folder beside the destination and renamed into place, so that
        # an interrupt or a failure never leaves a half-written .fmu (an older one stays)
        tmp = Path(tempfile.mkdtemp(prefix=f".{ident}.", suffix=".part", dir=out))
        try:
            built = FmuBuilder.build_FMU(script, dest=tmp / f"{ident}.fmu",
                                         project_files=[MAGLEV_DIR, SLAVE_MODULE], **opts)
            os.replace(built, out / f"{ident}.fmu")
        except OSError as e:
            raise OutputError(f"cannot write {out / (ident + '.fmu')}: {e.strerror or e}") from None
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
            # pythonfmu imports the script from its folder (and leaves it on sys.path and in
            # sys.modules); drop both so that a later load of the FMU in this process imports
            # the slave from the FMU's own resources
            sys.modules.pop(script.stem, None)
            sys.modules.pop(SLAVE_MODULE.stem, None)
            for p in set(sys.path) - before:
                sys.path.remove(p)
        paths[name] = out / f"{ident}.fmu"
        _write_stamp(out, [name])
    return paths


def fmu_paths(folder, build_if_missing: bool = True, names=None) -> dict:
    """Paths of the FMUs in ``folder`` by name (the keys of :data:`FMUS`: ``"vehicle"``,
    ``"guideway"``, ``"controller"``, ``"pid"``), those of ``names`` (default: all) (re)built there first
    if missing or built from other sources than this checkout's (:func:`stale_fmus`).

    Raises
    ------
    ConfigError
        With ``build_if_missing=False``, for a missing or out-of-date FMU.
    """
    from maglev.errors import ConfigError

    folder = Path(folder)
    paths = {name: folder / f"{ident}.fmu" for name, (_, ident) in FMUS.items()}
    stale = stale_fmus(folder, names)
    if stale:
        if not build_if_missing:
            raise ConfigError(f"FMU(s) {', '.join(stale)} missing or out of date in {folder}; "
                              f"run: python -m orchestrator build --out {folder}")
        missing = [n for n in stale if not paths[n].is_file()]
        why = "missing" if len(missing) == len(stale) else "out of date with the sources"
        print(f"building the FMUs ({', '.join(stale)}: {why}) into {folder} ...", file=sys.stderr)
        paths.update(build_fmus(folder, names=stale))
    return paths
