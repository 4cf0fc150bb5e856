"""Build the four FMUs (pythonfmu 0.7) with the ``maglev`` package in their resources.

``build_fmus(out_dir)`` writes ``MaglevVehicle.fmu``, ``MaglevGuideway.fmu``,
``MaglevLQGController.fmu`` and ``MaglevPIDController.fmu``. Each FMU carries its slave script, pythonfmu's Python part and a
copy of the ``maglev`` package in ``resources/``, so that a host needs only a Python with
numpy, scipy and python-control (see ``docs/fmus.md``). The modelDescription gets units,
feedthrough dependencies and InitialUnknowns from
:func:`maglev.components.annotate_model_description` while pythonfmu writes it.

Command line: ``python -m orchestrator build [--out DIR]`` (:func:`cmd_build`).
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAGLEV_DIR = ROOT / "maglev"

#: name -> (slave script, model identifier)
FMUS = {
    "vehicle": (ROOT / "fmus" / "vehicle" / "vehicle_fmu.py", "MaglevVehicle"),
    "guideway": (ROOT / "fmus" / "guideway" / "guideway_fmu.py", "MaglevGuideway"),
    "controller": (ROOT / "fmus" / "controller" / "controller_fmu.py", "MaglevLQGController"),
    "pid": (ROOT / "fmus" / "pid" / "pid_fmu.py", "MaglevPIDController"),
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


def build_fmus(out_dir="build/fmus", names=None, **options) -> dict:
    """Build the FMUs into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Destination folder (created if missing); existing FMUs are overwritten.
    names : iterable of str, optional
        A subset of ``"vehicle"``, ``"guideway"``, ``"controller"`` (the LQG), ``"pid"``
        (default: all four).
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
    paths = {}
    for name in names:
        script, ident = FMUS[name]
        before = set(sys.path)
        # built in a temporary folder beside the destination and renamed into place, so that
        # an interrupt or a failure never leaves a half-written .fmu (an older one stays)
        tmp = Path(tempfile.mkdtemp(prefix=f".{ident}.", suffix=".part", dir=out))
        try:
            built = FmuBuilder.build_FMU(script, dest=tmp / f"{ident}.fmu",
                                         project_files=[MAGLEV_DIR], **opts)
            os.replace(built, out / f"{ident}.fmu")
        except OSError as e:
            raise OutputError(f"cannot write {out / (ident + '.fmu')}: {e.strerror or e}") from None
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
            # pythonfmu imports the script from its folder (and leaves it on sys.path and in
            # sys.modules); drop both so that a later load of the FMU in this process imports
            # the slave from the FMU's own resources
            sys.modules.pop(script.stem, None)
            for p in set(sys.path) - before:
                sys.path.remove(p)
        paths[name] = out / f"{ident}.fmu"
    return paths


def cmd_build(args) -> int:
    """CLI hook: ``python -m orchestrator build [--out DIR]``; prints the paths. Exit code 0.

    ``--out`` is checked before building (:func:`maglev.report.check_output_dir`); each FMU is
    written whole or not at all, so an interrupt keeps the FMUs completed before it.
    """
    from maglev.errors import Interrupted

    out = args.out if getattr(args, "out", None) is not None else "build/fmus"
    done = []
    try:
        for name in FMUS:           # one at a time, so an interrupt can say what is complete
            p = build_fmus(out, names=[name])[name]
            done.append(p)
            print(f"{name}: {p}")
    except Interrupted as e:
        e.written = (f"complete FMUs kept: {', '.join(str(p) for p in done)}" if done
                     else "nothing written")
        raise
    return 0


if __name__ == "__main__":          # python -m orchestrator.build [OUT]
    import argparse
    ap = argparse.ArgumentParser(description="Build the maglev FMUs")
    ap.add_argument("--out", default="build/fmus")
    raise SystemExit(cmd_build(ap.parse_args()))
