"""``python -m orchestrator study NAME``: :func:`orchestrator.api.run_study` with the command's
options, its lines on stdout and stderr, its exit code."""

from __future__ import annotations

import sys

from ..studies import cases as S
from . import frame


def add_parser(sub) -> None:
    """The ``study`` sub-command's arguments."""
    p = sub.add_parser("study", help="run a parametric study of the paper on Dask")
    p.add_argument("name", metavar="NAME", help=f"one of {', '.join(S.names())}")
    frame.add_config(p)
    frame.add_cluster(p)
    frame.add_seeds(p)
    p.add_argument("--engine", choices=S.ENGINES, help="cosim (default) or reference")
    p.add_argument("--check", type=int, default=0, metavar="K",
                   help="rerun K cases with the reference and report their co-simulation error")
    p.add_argument("--retry-failed", action="store_true", help="recompute the failed cases")
    frame.add_out(p, None, "output folder (default results/study/NAME)")


def cmd_study(args) -> int:
    """CLI hook of ``python -m orchestrator study NAME``; exit 0 (every case computed: ok,
    contact or opened), 1 if a case could not be computed (failed or error) or the results could not be
    written (a full disk), 2 bad input (refused before anything is written), 130 interrupted
    (every finished case stays on disk)."""
    from maglev import interrupt

    from ..api import run_study

    r, code = frame.on_cluster(lambda: run_study(
        args.name, args.config, set=args.set, seeds=args.seeds, engine=args.engine,
        workers=args.workers, scheduler=args.scheduler, out=args.out, fmus=args.fmus,
        check=args.check, retry_failed=args.retry_failed, worker_timeout=args.worker_timeout,
        progress=(not args.no_progress) and sys.stderr.isatty(), quiet=False))
    if code is not None:
        return code
    for c in r.checks:
        e1, e2 = c["airgap_max_mm_rel_error"], c["dmf_max_rel_error"]
        print(f"check {c['study']} / {c['series']} / x = {c['x']} / seed {c['seed']}: "
              f"max gap error {'n/a' if e1 is None else f'{100 * e1:.2f} %'}, "
              f"DMF error {'n/a' if e2 is None else f'{100 * e2:.3f} %'}")
    bad, contact, opened = r.failed, r.contacts, r.opened
    n_keys = len({c["key"] for c in r.cases})
    rate = (f"; {r.n_computed} computed in {r.compute_wall_s:.1f} s, "
            f"{60 * r.n_computed / r.compute_wall_s:.1f} cases per minute"
            if r.compute_wall_s > 0 else "")
    print(f"{len(r.rows)} rows ({n_keys} distinct cases), {len(bad)} failed"
          f"{f', {len(contact)} ended in contact' if contact else ''}"
          f"{f', {len(opened)} with a gap opened beyond twice the nominal' if opened else ''}"
          f", in {r.wall_s:.1f} s{rate}")
    for row in (bad + contact + opened)[:10]:
        print(f"  {row['status']}: {row['study']} / {row['series']} / x = {row['x']} / seed "
              f"{row['seed']}: {row['message']}")
    for p in r.paths:
        print(f"wrote {p}")
    if interrupt.pending():
        print(f"interrupted by {interrupt.pending()} while writing; the study had finished and "
              f"its complete results are written to {r.out}", file=sys.stderr)
        return 130
    return 1 if bad else 0
