"""``python -m orchestrator reference``."""

from __future__ import annotations

import time

from maglev import interrupt

from ..cosim.outcome import finish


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
