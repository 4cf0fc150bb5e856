"""``python -m orchestrator reference``: :func:`orchestrator.api.simulate` with
``engine="reference"``, its files and figures through :func:`~orchestrator.cosim.outcome.finish`."""

from __future__ import annotations

from pathlib import Path


def cmd_reference(args) -> int:
    from ..api import simulate
    from ..cosim.outcome import finish

    o = simulate(args.config, set=args.set, engine="reference", out=args.out)
    return finish(o.scenario, o.result, o.summary, Path(args.out), o.title, written=o.paths)
