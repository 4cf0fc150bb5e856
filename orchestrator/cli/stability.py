"""``python -m orchestrator stability``: :func:`orchestrator.api.stability` with the command's
options, its table, its files."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..analysis.stability import METHODS, fmt_limit, table
from . import frame


def add_parser(sub) -> None:
    p = sub.add_parser("stability", help="coupling stability: spectral radius against the step "
                                         "and the largest stable step of each fixed-step method")
    frame.add_config(p)
    frame.add_set(p)
    frame.add_controller(p)
    frame.add_method(p, f"one master algorithm (default: {', '.join(METHODS)})")
    frame.add_fmus(p, "folder of the built FMUs (a foreign controller is analysed with them; "
                      "built if missing)")
    frame.add_out(p, "results/stability")


def cmd_stability(args) -> int:
    """``python -m orchestrator stability``: print the table, write ``stability.json`` and
    ``stability.png`` to ``--out``."""
    from ..api import stability

    t0 = time.perf_counter()

    def progress(loop, method, limit):
        what = ("not below the car-controller loop's" if loop == "moving" and limit is None
                else fmt_limit(limit))
        print(f"{loop}, {method}: largest stable step {what} "
              f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

    res = stability(args.config, set=args.set, controller=args.controller, method=args.method,
                    fmus=args.fmus, out=args.out, progress=progress)
    out = Path(args.out)
    print(table(res))
    print(f"wrote {out / 'stability.json'}\nwrote {out / 'stability.png'}")
    return 0
