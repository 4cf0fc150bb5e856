"""The frame every command shares: its option groups, defined once, and its stderr lines.

A command (``cli/<name>.py``) declares its options with these groups and calls one function of
:mod:`orchestrator.api`, which checks every input and output location before it computes,
computes inside :func:`maglev.interrupt.deferred` and writes each file through
:func:`maglev.report.atomic_write`; :func:`orchestrator.cli.main` turns a
:class:`~maglev.errors.MaglevError` into its one line and exit code (2 bad input, 1 failed
midway, 130 interrupted).
"""

from __future__ import annotations

import sys

#: the default folder of the built FMUs (``--fmus``)
FMUS_DEFAULT = "build/fmus"


def say(line: str) -> None:
    """One line on stderr (a note or a warning of a run)."""
    print(line, file=sys.stderr, flush=True)


def on_cluster(compute):
    """``(compute(), None)`` for a computation on Dask (a study, a criterion), or ``(None,
    code)`` once some of its cases are stored: an interrupt (130) or a failure midway (1),
    with its line on stderr saying what stays on disk (the exception's ``written``). An error
    before anything is stored goes on to :func:`orchestrator.cli.main` (exit 2 or 130)."""
    from maglev.errors import Interrupted, OutputError

    from ..studies.session import WorkersLost

    try:
        return compute(), None
    except Interrupted as e:
        if getattr(e, "written", None) is None:     # before the cluster: nothing written
            raise
        say(f"interrupted by {e.signal_name}: {e.written}")
        return None, 130
    except (OutputError, WorkersLost) as e:
        if getattr(e, "written", None) is None:     # a refusal (exit 2)
            raise
        say(f"error: {e}; {e.written}")
        return None, 1


def add_config(p) -> None:
    p.add_argument("config", nargs="?", help="TOML configuration (default: the paper's baseline)")


def add_set(p) -> None:
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one configuration key, e.g. train.speed_kmh=80 (repeatable)")


def add_out(p, default: str | None, what: str = "output folder") -> None:
    p.add_argument("--out", default=default,
                   help=f"{what} (default {default})" if default else what)


def add_fmus(p, help: str = "folder of the built FMUs (built if missing)") -> None:
    p.add_argument("--fmus", default=FMUS_DEFAULT, help=help)


def add_controller(p) -> None:
    from maglev.control import registry as controllers
    kinds = list(controllers.CONTROLLERS)       # the shipped ones, from the one registry
    shown = [f"{k} (default)" if k == controllers.DEFAULT_KIND else k for k in kinds]
    p.add_argument("--controller", metavar="|".join(kinds + ["FMU"]),
                   help=f"controller of every car: {', '.join(shown)}, or the path of a "
                        f"controller FMU (sets controller.kind)")


def add_method(p, help: str = "master algorithm (see docs/orchestrator.md)") -> None:
    p.add_argument("--method", help=help)


def add_seeds(p, help: str = "N roughness seeds from roughness.seed (default [study] seeds, "
                              "4; 1: the configured profile)") -> None:
    p.add_argument("--seeds", type=int, help=help)


def add_progress(p) -> None:
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_cluster(p) -> None:
    """``--set``, ``--workers`` / ``--scheduler``, ``--worker-timeout``, ``--fmus`` and
    ``--no-progress``: the options of a command that runs cases on Dask."""
    from ..studies.session import WORKER_TIMEOUT_S

    add_set(p)
    p.add_argument("--workers", type=int, help="LocalCluster worker processes (default: cores)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="submit to a running Dask scheduler (tcp://HOST:PORT) instead")
    p.add_argument("--worker-timeout", type=float, default=WORKER_TIMEOUT_S, metavar="SECONDS",
                   help=f"with --scheduler: how long to wait for a worker when it has none "
                        f"(default {WORKER_TIMEOUT_S:g} s)")
    add_fmus(p)
    add_progress(p)


def add_run(p, out_default: str) -> None:
    """CONFIG, ``--set`` and ``--out``: the options of every command that runs a configuration."""
    add_config(p)
    add_set(p)
    add_out(p, out_default)
