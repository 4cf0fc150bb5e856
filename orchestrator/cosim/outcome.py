"""The end of a run: its files written, its figures printed, its exit code.

:func:`finish` is what ``reference`` and ``run`` (and any command that writes a run's result
set) end with; kept apart from the command line (:mod:`orchestrator.cli`) so that the commands
import it without importing the command line.
"""

from __future__ import annotations

import sys
from pathlib import Path

from maglev import interrupt
from maglev.errors import GapError

#: exit code of an interrupted command (128 + SIGINT, the shell's convention)
EXIT_INTERRUPTED = 130


def finish(sc, res, summary, out: Path, title: str, written=None) -> int:
    """Write the run's files (unless ``written``: the paths already written), print the
    figures; the exit code.

    0: finished; 1: the run failed midway; 130: interrupted (a signal during the run, or while
    the complete result was being written). The files are written in every case, with
    ``status`` ``"ok"``, ``"failed"`` or ``"interrupted"`` in ``summary.json``, but for a run
    interrupted before it had two samples (then nothing is written). A failure whose error
    (``res.info["error"]``) is a :class:`~maglev.errors.GapError` gets a note on how to tell
    a real contact from a coupling that is unstable at the step.
    """
    from maglev.report import write_all

    if res.status == "interrupted" and len(res.time) < 2:
        # interrupted before the first step or reference segment was done: nothing to keep
        print(f"{res.message}; nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED
    _report(summary, written if written is not None else
            write_all(sc, res, summary, out, title=title))
    reached = f"results up to t = {summary['simulated_time_s']:.3f} s written to {out}"
    if res.status == "interrupted":
        print(f"{res.message}; {reached}", file=sys.stderr)
        return EXIT_INTERRUPTED
    if res.status != "ok":
        print(f"error: {res.message}; {reached}", file=sys.stderr)
        h = summary.get("step_s")
        if (h and not res.info.get("variable_step")
                and isinstance(res.info.get("error"), GapError)):
            # a coupling that is unstable at its fixed step looks the same as a real contact
            # (a variable-step method rejects an unstable step, and reports a contact only at
            # its smallest step)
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
