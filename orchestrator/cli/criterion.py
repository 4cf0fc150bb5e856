"""``python -m orchestrator criterion``: :func:`orchestrator.api.criterion` with the command's
options, a line per probe, the answer, its exit code."""

from __future__ import annotations

import sys
from pathlib import Path

from . import frame


def cmd_criterion(args) -> int:
    """CLI hook of ``python -m orchestrator criterion``: exit 0 (a probe that failed, a
    magnet touching the rail, counts as beyond the limit and is listed), 2 bad input or no DR
    in range meets the limit, 130 interrupted."""
    from maglev import interrupt

    from ..api import criterion

    r, code = frame.on_cluster(lambda: criterion(
        args.config, set=args.set, max_gap_mm=args.max_gap_mm, speed_kmh=args.speed_kmh,
        seeds=args.seeds, quantile=args.quantile, dr_min=args.dr_min, dr_max=args.dr_max,
        workers=args.workers, scheduler=args.scheduler, out=args.out, fmus=args.fmus,
        worker_timeout=args.worker_timeout, notes=lambda line: print(line, flush=True)))
    if code is not None:
        return code
    seeds, q = r["seeds"], r["quantile"]
    stat = (f"the {q:g} quantile" if q is not None else "the mean") if len(seeds) > 1 \
        else "seed " + str(seeds[0])
    lower = (f" (DR {r['deflection_ratio_lower']:.0f} exceeds it)" if r["deflection_ratio_lower"]
             else " (the smallest DR allowed)")
    p = Path(args.out) / "criterion.json"
    print(f"smallest deflection ratio for a max gap <= {args.max_gap_mm:g} mm at "
          f"{args.speed_kmh:g} km/h ({stat}): DR {r['deflection_ratio']:.0f}{lower}; EI "
          f"{r['EI_N_m2']:.4g} N m^2, first frequency {r['first_frequency_hz']:.3f} Hz; "
          f"{len(r['probes'])} probes")
    print(f"wrote {p}")
    if interrupt.pending():
        print(f"interrupted by {interrupt.pending()} while writing; the criterion had finished "
              f"and {p} is complete", file=sys.stderr)
        return 130
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("criterion", help="smallest deflection ratio for a max-gap limit at a speed")
    frame.add_config(p)
    p.add_argument("--max-gap-mm", type=float, required=True, help="the gap limit [mm]")
    p.add_argument("--speed-kmh", type=float, required=True, help="the speed [km/h]")
    frame.add_seeds(p)
    p.add_argument("--quantile", type=float, help="judge the Q quantile over the seeds (default: the mean)")
    p.add_argument("--dr-min", type=float, default=1000.0, help="start of the DR bracket (default 1000)")
    p.add_argument("--dr-max", type=float, default=3000.0, help="end of the DR bracket (default 3000)")
    frame.add_cluster(p)
    frame.add_out(p, "results/criterion")
