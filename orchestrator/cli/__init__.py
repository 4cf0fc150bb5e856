"""Command line: ``python -m orchestrator COMMAND [CONFIG.toml] [--set KEY=VALUE ...] [--out DIR]``.

Commands
--------
reference   monolithic reference solve of the configured run
run         co-simulation of the FMUs (builds them first if they are missing)
build       build the four FMUs into a folder
export-ssp  write the system as an SSP 1.0 file
compare-controllers  LQG paper, LQG robust and PID side by side over speeds and deflection ratios
study       run a parametric study of the paper on Dask (``orchestrator.studies``)
criterion   smallest deflection ratio for a max-gap limit (``orchestrator.studies.criterion``)
stability   coupling stability of the fixed-step masters (``orchestrator.analysis.stability``)

Exit codes: 0 success, 1 the run failed midway (results so far are written), 2 bad input
(one line naming the parameter, file or FMU and the cause), 130 interrupted (SIGINT or SIGTERM;
a run's results up to the time reached are written and marked ``interrupted``). The table of
every fault and its message is ``docs/faults.md``.

:func:`main` installs the interrupt handler (:mod:`maglev.interrupt`) and turns every
:class:`~maglev.errors.MaglevError` into its one line and exit code. Each command is a module
of this package (``cli/<name>.py``: ``cmd_<name>(args)``, its options from the groups of
:mod:`.frame`) and a thin wrapper over its function in :mod:`orchestrator.api`, which
validates the inputs and outputs first (:func:`maglev.report.check_output_dir` /
``check_output_file``), computes inside ``interrupt.deferred()`` with ``interrupt.check()`` at
its safe points, and writes through :func:`maglev.report.atomic_write`.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from maglev import interrupt
from maglev.errors import Interrupted, MaglevError, SimulationError

from ..cosim.outcome import EXIT_INTERRUPTED, finish
from . import frame

__all__ = ["main", "build_parser", "COMMANDS", "EXIT_INTERRUPTED", "finish"]


#: commands whose parsers live in their own modules (imported only when they are the command,
#: or for the full help: a short ``run`` then never pays for them)
_MODULE_COMMANDS = {"study": ("cli.study", "run a parametric study of the paper on Dask"),
                    "criterion": ("cli.criterion",
                                  "smallest deflection ratio for a max-gap limit at a speed"),
                    "stability": ("cli.stability",
                                  "coupling stability: spectral radius against the step")}


def build_parser(argv=None) -> argparse.ArgumentParser:
    """The argument parser; ``argv`` (default ``sys.argv[1:]``) only decides whether the
    ``study``, ``criterion`` and ``stability`` modules are imported for their full parsers (when
    one of them is the command, or no command is given) or stand as one-line entries."""
    ap = argparse.ArgumentParser(prog="python -m orchestrator",
                                 description="Maglev train on flexible guideway girders: FMI co-simulation.")
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("reference", help="monolithic reference solve")
    frame.add_run(p, "results/reference")
    p = sub.add_parser("run", help="co-simulate the FMUs")
    frame.add_run(p, "results/run")
    frame.add_controller(p)
    frame.add_method(p)
    p.add_argument("--step", type=float, help="communication step [s]")
    frame.add_fmus(p, "folder of the built FMUs (default build/fmus)")
    frame.add_progress(p)
    p.add_argument("--no-stability-check", action="store_true",
                   help="with --step: skip the check that the step is stable (about 1 s)")
    p.add_argument("--fmu-timeout", type=float, metavar="SECONDS",
                   help="time limit of one FMU call: beyond it the FMU is stopped and the run "
                        "fails (sets cosim.fmu_timeout_s, default 60)")
    p = sub.add_parser("build", help="build the FMUs")
    frame.add_out(p, "build/fmus")
    p = sub.add_parser("export-ssp", help="write the system as an SSP 1.0 file")
    frame.add_config(p)
    frame.add_set(p)
    frame.add_out(p, "build/system.ssp", "output .ssp file")
    frame.add_fmus(p)
    p = sub.add_parser("compare-controllers",
                       help="LQG paper, LQG robust and PID over speeds and deflection ratios")
    frame.add_run(p, "results/compare")
    p.add_argument("--speeds", help="comma-separated speeds [km/h] (default 80,110,150)")
    p.add_argument("--deflection-ratios", help="comma-separated deflection ratios "
                   "(default 1000,1500)")
    frame.add_fmus(p)
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, text) in _MODULE_COMMANDS.items():
        if command is None or command == name:
            importlib.import_module(f"orchestrator.{module}").add_parser(sub)
        else:
            sub.add_parser(name, help=text)
    return ap


def _deferred(module: str, function: str):
    """The command ``function`` of ``orchestrator.<module>``, imported when it runs (so that
    the parser and ``--help`` do not load fmpy, Dask or matplotlib)."""
    def command(args) -> int:
        return getattr(importlib.import_module(f"orchestrator.{module}"), function)(args)
    command.__name__ = function
    return command


COMMANDS = {"reference": _deferred("cli.reference", "cmd_reference"),
            "run": _deferred("cli.run", "cmd_run"),
            "build": _deferred("cli.build", "cmd_build"),
            "export-ssp": _deferred("cli.ssp", "cmd_export_ssp"),
            "compare-controllers": _deferred("cli.compare", "cmd_compare"),
            "study": _deferred("cli.study", "cmd_study"),
            "criterion": _deferred("cli.criterion", "cmd_criterion"),
            "stability": _deferred("cli.stability", "cmd_stability")}


def main(argv=None) -> int:
    """Run one command; returns its exit code (0, 1, 2 or 130), never raises for a user's
    mistake, a foreign FMU's fault or an interrupt."""
    interrupt.install()
    try:
        args = build_parser(argv).parse_args(argv)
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
