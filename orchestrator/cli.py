"""Command line: ``python -m orchestrator COMMAND [CONFIG.toml] [--set KEY=VALUE ...] [--out DIR]``.

Commands
--------
reference   monolithic reference solve of the configured run
run         co-simulation of the FMUs (builds them first if they are missing)
build       build the four FMUs into a folder
export-ssp  write the system as an SSP 1.0 file
compare-controllers  LQG paper, LQG robust and PID side by side over speeds and deflection ratios
study       run a parametric study of the paper on Dask (``orchestrator.study``)
criterion   smallest deflection ratio for a max-gap limit (``orchestrator.criterion``)

Exit codes: 0 success, 1 the run failed midway (results so far are written), 2 bad input
(one line naming the parameter, file or FMU and the cause), 130 interrupted (SIGINT or SIGTERM;
a run's results up to the time reached are written and marked ``interrupted``). The table of
every fault and its message is ``docs/faults.md``.

:func:`main` installs the interrupt handler (:mod:`maglev.interrupt`) and turns every
:class:`~maglev.errors.MaglevError` into its one line and exit code; a new command only has to
validate its outputs first (:func:`maglev.report.check_output_dir` / ``check_output_file``),
compute inside ``interrupt.deferred()`` with ``interrupt.check()`` at its safe points, and
write through :func:`maglev.report.atomic_write`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from maglev import interrupt
from maglev.errors import Interrupted, MaglevError, SimulationError

#: exit code of an interrupted command (128 + SIGINT, the shell's convention)
EXIT_INTERRUPTED = 130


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
    p.add_argument("--controller", metavar="lqg|pid|FMU",
                   help="controller of every car: lqg (default), pid, or the path of a "
                        "controller FMU (sets controller.kind)")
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
    p = sub.add_parser("compare-controllers",
                       help="LQG paper, LQG robust and PID over speeds and deflection ratios")
    _common(p, "results/compare")
    p.add_argument("--speeds", help="comma-separated speeds [km/h] (default 80,110,150)")
    p.add_argument("--deflection-ratios", help="comma-separated deflection ratios "
                   "(default 1000,1500)")
    p.add_argument("--fmus", default="build/fmus", help="folder of the built FMUs (built if missing)")
    from . import criterion, study
    study.add_parser(sub)
    criterion.add_parser(sub)
    return ap


def cmd_reference(args) -> int:
    from maglev import config, scenario
    from maglev.metrics import summarize
    from maglev.reference import solve_reference
    from maglev.report import check_output_dir

    cfg = config.load(args.config, args.set)
    out = check_output_dir(args.out)
    wall0 = time.perf_counter()
    sc = scenario.build(cfg)
    with interrupt.deferred():          # the solve stops at a safe point; the samples are kept
        res = solve_reference(sc)
        wall = time.perf_counter() - wall0
        summary = summarize(sc, res, wall)
        summary["method"] = "monolithic"
        return finish(sc, res, summary, out, f"reference, V = {sc.V*3.6:.0f} km/h")


def finish(sc, res, summary, out: Path, title: str) -> int:
    """Write the run's files, print the figures; the exit code.

    0: finished; 1: the run failed midway; 130: interrupted (a signal during the run, or while
    the complete result was being written). The files are written in every case, with
    ``status`` ``"ok"``, ``"failed"`` or ``"interrupted"`` in ``summary.json``, but for a run
    interrupted before it had two samples (then nothing is written).
    """
    from maglev.report import write_all

    if res.status == "interrupted" and len(res.time) < 2:
        # interrupted before the first step or reference segment was done: nothing to keep
        print(f"{res.message}; nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED
    _report(summary, write_all(sc, res, summary, out, title=title))
    reached = f"results up to t = {summary['simulated_time_s']:.3f} s written to {out}"
    if res.status == "interrupted":
        print(f"{res.message}; {reached}", file=sys.stderr)
        return EXIT_INTERRUPTED
    if res.status != "ok":
        print(f"error: {res.message}; {reached}", file=sys.stderr)
        h = summary.get("step_s")
        if (h and summary.get("method") != "controlled"
                and ("touched the rail" in res.message or "opened beyond" in res.message)):
            # (the controlled method rejects an unstable step and reports a contact only at
            # its smallest step)
            # a coupling that is unstable at this step looks the same as a real contact
            print(f"note: a co-simulation that is unstable at its step ends the same way; "
                  f"rerun with --step {h / 2:g} to tell the two apart", file=sys.stderr)
        return 1
    if interrupt.pending():
        print(f"interrupted by {interrupt.pending()} while writing; the run had finished and its "
              f"complete results are written to {out}", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


def _fmt(v, spec):
    return "n/a" if v is None else format(v, spec)


def _report(summary, paths):
    print(f"max air-gap fluctuation on the girders {_fmt(summary['airgap_max_mm'], '.3f')} mm "
          f"(whole run {_fmt(summary['airgap_max_run_mm'], '.3f')} mm), "
          f"DMF max {_fmt(summary.get('dmf_max'), '.4f')}, "
          f"simulated {summary['simulated_time_s']:.2f} s in {summary['wall_time_s']:.2f} s"
          + (f" ({summary['stepping_wall_time_s']:.2f} s stepping the FMUs, "
             f"{_fmt(summary.get('realtime_factor'), '.1f')}x real time)"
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


def cmd_compare(args) -> int:
    from .compare import cmd_compare as compare
    return compare(args)


def cmd_study(args) -> int:
    from .study import cmd_study as study
    return study(args)


def cmd_criterion(args) -> int:
    from .criterion import cmd_criterion as criterion
    return criterion(args)


COMMANDS = {"reference": cmd_reference, "run": cmd_run, "build": cmd_build,
            "export-ssp": cmd_export_ssp, "compare-controllers": cmd_compare,
            "study": cmd_study, "criterion": cmd_criterion}


def main(argv=None) -> int:
    """Run one command; returns its exit code (0, 1, 2 or 130), never raises for a user's
    mistake, a foreign FMU's fault or an interrupt."""
    interrupt.install()
    try:
        args = build_parser().parse_args(argv)
        code = COMMANDS[args.command](args)
        interrupt.settle()              # done: a signal from here on changes nothing
        return code
    # each handler first settles, so a second signal cannot interrupt the message itself
    except SimulationError as e:
        interrupt.settle()
        print(f"error: {e}", file=sys.stderr)
        return 1
    except Interrupted as e:
        interrupt.settle()
        print(f"{e}; {getattr(e, 'written', 'nothing written')}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except MaglevError as e:
        interrupt.settle()
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:           # before the handler was installed
        interrupt.settle()
        print("interrupted; nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED
