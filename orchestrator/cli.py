"""Command line: ``python -m orchestrator COMMAND [CONFIG.toml] [--set KEY=VALUE ...] [--out DIR]``.

Commands
--------
reference   monolithic reference solve of the configured run
run         co-simulation of the FMUs (builds them first if they are missing)
build       build the three FMUs into a folder
export-ssp  write the system as an SSP 1.0 file
study       run a parametric study of the paper on Dask (``orchestrator.study``)
criterion   smallest deflection ratio for a max-gap limit (``orchestrator.criterion``)

Exit codes: 0 success, 1 the run failed midway (results so far are written), 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from maglev.errors import MaglevError, SimulationError


def _common(p: argparse.ArgumentParser, out_default: str):
    p.add_argument("config", nargs="?", help="TOML configuration (default: the paper's baseline)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one configuration key, e.g. train.speed_kmh=80 (repeatable)")
    p.add_argument("--out", default=out_default, help=f"output folder (default {out_default})")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m orchestrator",
                                 description="Maglev train on flexible guideway girders: FMI co-simulation.")
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("reference", help="monolithic reference solve")
    _common(p, "results/reference")
    p = sub.add_parser("run", help="co-simulate the FMUs")
    _common(p, "results/run")
    p.add_argument("--controller", help="controller FMU to use for every car instead of the LQG")
    p.add_argument("--method", help="master algorithm (see docs/orchestrator.md)")
    p.add_argument("--step", type=float, help="communication step [s]")
    p.add_argument("--fmus", default="build/fmus", help="folder of the built FMUs (default build/fmus)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p = sub.add_parser("build", help="build the FMUs")
    p.add_argument("--out", default="build/fmus", help="output folder (default build/fmus)")
    p = sub.add_parser("export-ssp", help="write the system as an SSP 1.0 file")
    p.add_argument("config", nargs="?")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", default="build/system.ssp", help="output .ssp file (default build/system.ssp)")
    p.add_argument("--fmus", default="build/fmus", help="folder of the built FMUs (built if missing)")
    from . import criterion, study
    study.add_parser(sub)
    criterion.add_parser(sub)
    return ap


def cmd_reference(args) -> int:
    from maglev import config, scenario
    from maglev.metrics import summarize
    from maglev.reference import solve_reference

    cfg = config.load(args.config, args.set)
    wall0 = time.perf_counter()
    sc = scenario.build(cfg)
    res = solve_reference(sc)
    wall = time.perf_counter() - wall0
    summary = summarize(sc, res, wall)
    summary["method"] = "monolithic"
    return finish(sc, res, summary, Path(args.out), f"reference, V = {sc.V*3.6:.0f} km/h")


def finish(sc, res, summary, out: Path, title: str) -> int:
    """Write the run's files, print the figures; exit code 1 if the run failed midway."""
    from maglev.report import write_all

    _report(summary, write_all(sc, res, summary, out, title=title))
    if res.status != "ok":
        print(f"error: {res.message}; results up to t = {summary['simulated_time_s']:.3f} s "
              f"written to {out}", file=sys.stderr)
        h = summary.get("step_s")
        if h and ("touched the rail" in res.message or "opened beyond" in res.message):
            # a coupling that is unstable at this step looks the same as a real contact
            print(f"note: a co-simulation that is unstable at its step ends the same way; "
                  f"rerun with --step {h / 2:g} to tell the two apart", file=sys.stderr)
        return 1
    return 0


def _report(summary, paths):
    dmf = summary.get("dmf_max")
    print(f"max air-gap fluctuation on the girders {summary['airgap_max_mm']:.3f} mm "
          f"(whole run {summary['airgap_max_run_mm']:.3f} mm), "
          f"DMF max {'n/a' if dmf is None else f'{dmf:.4f}'}, "
          f"simulated {summary['simulated_time_s']:.2f} s in {summary['wall_time_s']:.2f} s"
          + (f" ({summary['stepping_wall_time_s']:.2f} s stepping the FMUs, "
             f"{summary['realtime_factor']:.1f}x real time)"
             if summary.get("stepping_wall_time_s") else ""))
    for p in paths:
        print(f"wrote {p}")


def cmd_run(args) -> int:
    from .run import cmd_run as run
    return run(args)


def cmd_build(args) -> int:
    from .build import cmd_build as build
    return build(args)


def cmd_export_ssp(args) -> int:
    from .ssp import cmd_export_ssp as export
    return export(args)


def cmd_study(args) -> int:
    from .study import cmd_study as study
    return study(args)


def cmd_criterion(args) -> int:
    from .criterion import cmd_criterion as criterion
    return criterion(args)


COMMANDS = {"reference": cmd_reference, "run": cmd_run, "build": cmd_build,
            "export-ssp": cmd_export_ssp, "study": cmd_study, "criterion": cmd_criterion}


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except SimulationError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except MaglevError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
