"""``python -m orchestrator ssp``."""

from __future__ import annotations

from pathlib import Path

from maglev.errors import ConfigError

from ..fmu.ssp import annotation_step, component_table, export_ssp


def cmd_export_ssp(args) -> int:
    """CLI hook of ``export-ssp``: ``args.config``, ``args.set``, ``args.out``, ``args.fmus``.

    Builds the FMUs into ``args.fmus`` (default ``build/fmus``) if any is missing, writes the
    package (default ``build/system.ssp``) and prints its path. Exit code 0.
    """
    from maglev import config, scenario
    from maglev.report import check_output_dir, check_output_file

    from ..fmu.build import FMUS, fmu_paths, stale_fmus

    cfg = config.load(getattr(args, "config", None), getattr(args, "set", None) or [])
    out_arg = args.out if getattr(args, "out", None) is not None else "build/system.ssp"
    check_output_file(out_arg, suffix=".ssp")          # before any building or computing
    fmus_arg = args.fmus if getattr(args, "fmus", None) is not None else "build/fmus"
    if not str(fmus_arg).strip():
        raise ConfigError("--fmus is empty; give the folder of the built FMUs")
    folder = Path(fmus_arg)
    sc = scenario.build(cfg)                 # light: which FMUs the system needs
    annotation_step(sc)                      # before any building
    kinds = {kind for _, kind, _ in component_table(sc)}
    needed = [k for k in FMUS if k in kinds]           # (a foreign controller is no build's)
    if stale_fmus(folder, needed):
        check_output_dir(folder, option="--fmus")
    fmus = fmu_paths(folder, names=needed)
    out = export_ssp(sc, fmus, out_arg)
    for key in (("guideway", "modes_file"), ("roughness", "file")):
        f = cfg[key[0]][key[1]]
        if f:
            print(f"note: {key[0]}.{key[1]} = {f} is referenced by its path, not packaged: it "
                  f"must exist there on the machine that runs the SSP")
    print(out)
    return 0
