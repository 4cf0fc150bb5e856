"""``python -m orchestrator compare``."""

from __future__ import annotations

import sys

from ..analysis.compare import (compare, DEFLECTION_RATIOS, floats, plot, refuse_table,
                                SPEEDS_KMH, write_table)


def cmd_compare(args) -> int:
    """CLI hook of ``compare-controllers``; prints the table and the files written."""
    from maglev import interrupt
    from maglev.errors import Interrupted
    from maglev.report import check_output_dir

    from ..fmu.build import fmu_paths

    speeds = floats(args.speeds, "--speeds") if args.speeds is not None else SPEEDS_KMH
    drs = (floats(args.deflection_ratios, "--deflection-ratios")
           if args.deflection_ratios is not None else DEFLECTION_RATIOS)
    from maglev import config
    # a bad file or key, or a girder table: exit 2 before any build or run
    refuse_table(config.load(args.config, args.set))
    for v in speeds:
        config.load(None, [f"train.speed_kmh={v!r}"])
    for dr in drs:
        config.load(None, [f"guideway.deflection_ratio={dr!r}"])
    out = check_output_dir(args.out)             # before any building or computing
    from ..studies.study import check_fmus_option
    paths = fmu_paths(check_fmus_option(args.fmus))

    def log(msg):
        print(msg, file=sys.stderr)
    with interrupt.deferred():       # a signal stops the grid between two steps of a run
        rows = compare(args.config, args.set, speeds=speeds, deflection_ratios=drs, fmus=paths,
                       log=log)
        if interrupt.pending():
            files = write_table(rows, out) if rows else []
            e = Interrupted(interrupt.pending())
            e.written = (f"the {len(rows)} finished runs written to {files[0]}" if files
                         else "nothing written")
            raise e
        files = write_table(rows, out) + plot(rows, out)
    print(files[1].read_text(), end="")
    for p in files:
        print(f"wrote {p}")
    return 1 if any(r["status"] != "ok" for r in rows) else 0
