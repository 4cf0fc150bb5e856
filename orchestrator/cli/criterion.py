"""``python -m orchestrator criterion``."""

from __future__ import annotations

import json
import math
import sys
import time

import numpy as np

from maglev import config as mconfig
from maglev.errors import ConfigError

from ..studies.criterion import DR_RANGE, girder_figures, probe_entry, solve


def cmd_criterion(args) -> int:
    """CLI hook of ``python -m orchestrator criterion``: exit 0 (a probe that failed, a
    magnet touching the rail, counts as beyond the limit and is listed), 2 bad input or no DR
    in range meets the limit, 130 interrupted."""
    from maglev import interrupt
    from maglev.errors import Interrupted, OutputError
    from maglev.report import atomic_write, check_output_dir, json_default

    from ..studies.study import WorkersLost, case_key, load_config, quiet_close

    from .study import session_of

    if not (0 < args.max_gap_mm <= 100):
        raise ConfigError(f"--max-gap-mm = {args.max_gap_mm:g} mm is out of range; allowed (0, 100] mm")
    if not (0 < args.speed_kmh <= 500):
        raise ConfigError(f"--speed-kmh = {args.speed_kmh:g} km/h is out of range; allowed (0, 500] km/h")
    if args.seeds is not None and not (1 <= args.seeds <= 1000):
        raise ConfigError(f"--seeds = {args.seeds} is out of range; allowed [1, 1000]")
    if args.quantile is not None and not (0 <= args.quantile <= 1):
        raise ConfigError(f"--quantile = {args.quantile:g} is out of range; allowed [0, 1]")
    lo, hi = args.dr_min, args.dr_max
    if not (DR_RANGE[0] <= lo < hi <= DR_RANGE[1]):
        raise ConfigError(f"--dr-min {lo:g} / --dr-max {hi:g}: allowed {DR_RANGE[0]:g} <= "
                          f"--dr-min < --dr-max <= {DR_RANGE[1]:g}")
    base, _ = load_config(args.config, args.set)
    base = mconfig.merge(base, {"train": {"speed_kmh": args.speed_kmh},
                                "guideway": {"rigid": False}})
    seeds = [base["roughness"]["seed"]] if args.seeds is None else list(range(1, args.seeds + 1))
    out = check_output_dir(args.out)             # before the cluster starts or a probe runs
    session = session_of(args, out, need_fmus=True)
    failures = []
    detail = {}
    probed: list[dict] = []
    t0 = time.perf_counter()

    def gap_of(dr):
        cases = []
        for s in seeds:
            cfg = mconfig.merge(base, {"guideway": {"deflection_ratio": float(dr)},
                                       "roughness": {"seed": s}})
            cases.append({"key": case_key(cfg, "cosim", session.version), "study": "criterion",
                          "series": f"DR {dr:.6g}", "x": args.speed_kmh, "seed": s,
                          "engine": "cosim", "config": cfg, "timeseries": []})
        probed.extend(cases)
        res = session.run(cases, announce=False)
        gaps = []
        for c in cases:
            s = res[c["key"]]
            if s.get("status") != "ok":
                # a run that failed (a magnet touched the rail) is beyond any gap limit
                failures.append(f"DR {dr:.6g}, seed {c['seed']}: {s.get('message')}")
                gaps.append(math.inf)
            else:
                gaps.append(float(s["airgap_max_mm"]))
        a = np.array(gaps)
        v = float(np.quantile(a, args.quantile)) if args.quantile is not None else float(a.mean())
        detail[float(dr)] = gaps
        print(f"probe DR {dr:8.1f}: max gap {'; '.join(f'{g:.3f}' for g in gaps)} mm"
              + (f" -> {'q' + format(args.quantile, 'g') if args.quantile is not None else 'mean'}"
                 f" {v:.3f} mm" if len(gaps) > 1 else ""), flush=True)
        return v

    session.prepare()                   # a build, if needed: an interrupt stops it at once
    with interrupt.deferred():          # a signal is acted upon between two looks (study.POLL_S)
        try:
            with session:
                sol = solve(gap_of, args.max_gap_mm, lo, hi, rtol=0.01)
        except Interrupted as e:
            quiet_close(session)
            n = session.on_disk(probed)
            print(f"interrupted by {e.signal_name}: {n} finished probe run{'s' if n != 1 else ''} "
                  f"on disk in {out}; rerun the same command to resume", file=sys.stderr)
            return 130
        except (OutputError, WorkersLost) as e:
            if session.store is None:       # before any probe: a refusal (exit 2)
                raise
            n = session.on_disk(probed)
            print(f"error: {e}; {n} finished probe run{'s' if n != 1 else ''} on disk in {out}; "
                  f"rerun the same command to resume", file=sys.stderr)
            return 1
        fig = girder_figures(base, sol["dr"])
        stat = (f"the {args.quantile:g} quantile" if args.quantile is not None else "the mean") \
            if len(seeds) > 1 else "seed " + str(seeds[0])
        result = {"max_gap_mm": args.max_gap_mm, "speed_kmh": args.speed_kmh, "seeds": seeds,
                  "statistic": "quantile" if args.quantile is not None else "mean",
                  "quantile": args.quantile, "deflection_ratio": sol["dr"],
                  "deflection_ratio_lower": sol["dr_lo"], **fig,
                  "probes": [probe_entry(d, g, detail.get(d)) for d, g in sol["probes"]],
                  "failed_probes": failures, "wall_time_s": time.perf_counter() - t0}
        text = json.dumps(result, indent=2, allow_nan=False, default=json_default) + "\n"
        try:
            p = atomic_write(out / "criterion.json", lambda fh: fh.write(text))
        except OutputError as e:
            print(f"error: {e}; the probe runs are on disk in {out}; rerun the same command to "
                  f"write criterion.json (nothing is recomputed)", file=sys.stderr)
            return 1
    lower = f" (DR {sol['dr_lo']:.0f} exceeds it)" if sol["dr_lo"] else " (the smallest DR allowed)"
    print(f"smallest deflection ratio for a max gap <= {args.max_gap_mm:g} mm at "
          f"{args.speed_kmh:g} km/h ({stat}): DR {sol['dr']:.0f}{lower}; EI {fig['EI_N_m2']:.4g} N m^2, "
          f"first frequency {fig['first_frequency_hz']:.3f} Hz; {len(sol['probes'])} probes")
    print(f"wrote {p}")
    if interrupt.pending():
        print(f"interrupted by {interrupt.pending()} while writing; the criterion had finished "
              f"and {p} is complete", file=sys.stderr)
        return 130
    return 0


def add_parser(sub) -> None:
    from .study import add_cluster_args
    p = sub.add_parser("criterion", help="smallest deflection ratio for a max-gap limit at a speed")
    p.add_argument("config", nargs="?", help="TOML configuration (default: the paper's baseline)")
    p.add_argument("--max-gap-mm", type=float, required=True, help="the gap limit [mm]")
    p.add_argument("--speed-kmh", type=float, required=True, help="the speed [km/h]")
    p.add_argument("--seeds", type=int, help="roughness seeds 1..N (default: the configured seed)")
    p.add_argument("--quantile", type=float, help="judge the Q quantile over the seeds (default: the mean)")
    p.add_argument("--dr-min", type=float, default=1000.0, help="start of the DR bracket (default 1000)")
    p.add_argument("--dr-max", type=float, default=3000.0, help="end of the DR bracket (default 3000)")
    add_cluster_args(p)
    p.add_argument("--out", default="results/criterion", help="output folder (default results/criterion)")
