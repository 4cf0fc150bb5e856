"""``python -m orchestrator study``."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from maglev.errors import ConfigError

from ..studies.study import aggregate, AGGREGATED, check, check_fmus_option, load_config, plan, quiet_close, RESULTS, rows_of, Session, WORKER_TIMEOUT_S, WorkersLost, write_csv
from ..studies import cases as S


def _check_args(args):
    if args.seeds is not None and not (1 <= args.seeds <= 1000):
        raise ConfigError(f"--seeds = {args.seeds} is out of range; allowed [1, 1000]")
    if getattr(args, "check", None) is not None and not (0 <= args.check <= 1000):
        raise ConfigError(f"--check = {args.check} is out of range; allowed [0, 1000]")


def session_of(args, out: Path, *, need_fmus: bool, progress: bool = False,
               retry_failed: bool = False) -> Session:
    """The :class:`Session` of a command's cluster options (``add_cluster_args``), every one
    checked before anything starts or is written."""
    if need_fmus:
        check_fmus_option(args.fmus)
    return Session(out, workers=args.workers, scheduler=args.scheduler, fmus_dir=args.fmus,
                   need_fmus=need_fmus, progress=progress, retry_failed=retry_failed,
                   worker_timeout=args.worker_timeout)


def interrupted_line(session: Session, cases: list[dict], signame: str) -> str:
    n_keys = len({c["key"] for c in cases})
    return (f"interrupted by {signame}: {session.on_disk(cases)} of {n_keys} cases are on disk "
            f"in {session.out}; rerun the same command to compute the rest")


def cmd_study(args) -> int:
    """CLI hook of ``python -m orchestrator study NAME``; exit 0 (every case computed: ok or
    contact), 1 if a case could not be computed (failed or error) or the results could not be
    written (a full disk), 2 bad input (refused before anything is written), 130 interrupted
    (every finished case stays on disk)."""
    from maglev import interrupt
    from maglev.errors import Interrupted, OutputError
    from maglev.report import check_output_dir

    from ..studies.studyreport import write_outputs

    _check_args(args)
    base, over = load_config(args.config, args.set)
    cases = plan(args.name, base, over, seeds=args.seeds, engine=args.engine)
    tables = dict(S.resolve(args.name, over))
    out = check_output_dir(args.out if args.out is not None else f"results/study/{args.name}")
    progress = (not args.no_progress) and sys.stderr.isatty()
    session = session_of(args, out, retry_failed=args.retry_failed,
                         need_fmus=any(c["engine"] == "cosim" for c in cases) or bool(args.check),
                         progress=progress)
    session.prepare()                   # a build, if needed: an interrupt stops it at once
    t0 = time.perf_counter()
    with interrupt.deferred():          # a signal is acted upon between two looks (POLL_S)
        try:
            with session:
                session.say(f"study {args.name}: {len(cases)} rows in {len(tables)} "
                            f"stud{'ies' if len(tables) > 1 else 'y'}, results in {out}")
                rows_path = out / "results.csv"

                def on_case(_s):
                    write_csv(rows_path, rows_of(cases, session.store))

                results = session.run(cases, on_case=on_case)
                checks = check(session, cases, results, args.check) if args.check else []
        except Interrupted as e:
            quiet_close(session)
            print(interrupted_line(session, cases, e.signal_name),
                  file=sys.stderr)
            return 130
        except (OutputError, WorkersLost) as e:
            if session.store is None:   # before any case: a refusal (exit 2)
                raise
            quiet_close(session)
            print(f"error: {e}; {session.on_disk(cases)} of {len({c['key'] for c in cases})} "
                  f"cases are on disk in {out}; rerun the same command to compute the rest",
                  file=sys.stderr)
            return 1
        wall = time.perf_counter() - t0
        try:
            rows = rows_of(cases, session.store)
            write_csv(out / "results.csv", rows)
            metrics = list(dict.fromkeys([*AGGREGATED, *(m for t in tables.values()
                                                         for m in t["metrics"])]))
            agg = aggregate(rows, metrics)
            write_csv(out / "aggregate.csv", agg)
            if checks:
                write_csv(out / "check.csv", checks)
            paths = write_outputs(out, args.name, cases, rows, agg, session.store, checks=checks,
                                  seeds=args.seeds, tables=tables)
        except OutputError as e:        # a full disk: the cases stay, the summary files do not
            print(f"error: {e}; {session.on_disk(cases)} cases are on disk in {out}; rerun the "
                  f"same command to write the tables and figures", file=sys.stderr)
            return 1
    for r in checks:
        e1, e2 = r["airgap_max_mm_rel_error"], r["dmf_max_rel_error"]
        print(f"check {r['study']} / {r['series']} / x = {r['x']} / seed {r['seed']}: "
              f"max gap error {'n/a' if e1 is None else f'{100 * e1:.2f} %'}, "
              f"DMF error {'n/a' if e2 is None else f'{100 * e2:.3f} %'}")
    bad = [r for r in rows if r["status"] not in RESULTS]
    contact = [r for r in rows if r["status"] == "contact"]
    n_keys = len({c["key"] for c in cases})
    rate = (f"; {session.n_computed} computed in {session.compute_wall_s:.1f} s, "
            f"{60 * session.n_computed / session.compute_wall_s:.1f} cases per minute"
            if session.compute_wall_s > 0 else "")
    print(f"{len(rows)} rows ({n_keys} distinct cases), {len(bad)} failed"
          f"{f', {len(contact)} ended in contact' if contact else ''}, in {wall:.1f} s{rate}")
    for r in (bad + contact)[:10]:
        print(f"  {r['status']}: {r['study']} / {r['series']} / x = {r['x']} / seed {r['seed']}: "
              f"{r['message']}")
    for p in [out / "results.csv", out / "aggregate.csv", *paths]:
        print(f"wrote {p}")
    if interrupt.pending():
        print(f"interrupted by {interrupt.pending()} while writing; the study had finished and "
              f"its complete results are written to {out}", file=sys.stderr)
        return 130
    return 1 if bad else 0


def add_parser(sub) -> None:
    """The ``study`` sub-command's arguments."""
    p = sub.add_parser("study", help="run a parametric study of the paper on Dask")
    p.add_argument("name", metavar="NAME", help=f"one of {', '.join(S.names())}")
    p.add_argument("config", nargs="?", help="TOML configuration (default: the paper's baseline)")
    add_cluster_args(p)
    p.add_argument("--seeds", type=int, help="run every case over the roughness seeds 1..N")
    p.add_argument("--engine", choices=S.ENGINES, help="cosim (default) or reference")
    p.add_argument("--check", type=int, default=0, metavar="K",
                   help="rerun K cases with the reference and report their co-simulation error")
    p.add_argument("--retry-failed", action="store_true", help="recompute the failed cases")
    p.add_argument("--out", help="output folder (default results/study/NAME)")


def add_cluster_args(p) -> None:
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one configuration key (repeatable)")
    p.add_argument("--workers", type=int, help="LocalCluster worker processes (default: cores)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="submit to a running Dask scheduler (tcp://HOST:PORT) instead")
    p.add_argument("--worker-timeout", type=float, default=WORKER_TIMEOUT_S, metavar="SECONDS",
                   help=f"with --scheduler: how long to wait for a worker when it has none "
                        f"(default {WORKER_TIMEOUT_S:g} s)")
    p.add_argument("--fmus", default="build/fmus", help="folder of the built FMUs (built if missing)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
