"""``python -m orchestrator run``: :func:`orchestrator.api.simulate` with the command's options,
its notes on stderr, its files and figures through :func:`~orchestrator.cosim.outcome.finish`."""

from __future__ import annotations

from pathlib import Path

import sys

from .frame import say


def cmd_run(args) -> int:
    from ..api import simulate
    from ..cosim.outcome import finish

    o = simulate(args.config, set=args.set, fmus=args.fmus, controller=args.controller,
                 method=args.method, step=args.step, out=args.out,
                 progress=(not args.no_progress) and sys.stderr.isatty(),
                 stability_check=not getattr(args, "no_stability_check", False),
                 fmu_timeout=getattr(args, "fmu_timeout", None), notes=say)
    return finish(o.scenario, o.result, o.summary, Path(args.out), o.title, written=o.paths)
