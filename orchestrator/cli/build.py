"""``python -m orchestrator build``."""

from __future__ import annotations

from ..fmu.build import build_fmus, FMUS


def cmd_build(args) -> int:
    """CLI hook: ``python -m orchestrator build [--out DIR]``; prints the paths. Exit code 0.

    ``--out`` is checked before building (:func:`maglev.report.check_output_dir`); each FMU is
    written whole or not at all, so an interrupt keeps the FMUs completed before it.
    """
    from maglev.errors import Interrupted

    out = args.out if getattr(args, "out", None) is not None else "build/fmus"
    done = []
    try:
        for name in FMUS:           # one at a time, so an interrupt can say what is complete
            p = build_fmus(out, names=[name])[name]
            done.append(p)
            print(f"{name}: {p}")
    except Interrupted as e:
        e.written = (f"complete FMUs kept: {', '.join(str(p) for p in done)}" if done
                     else "nothing written")
        raise
    return 0
