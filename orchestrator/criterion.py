"""``python -m orchestrator criterion``: the smallest deflection ratio that keeps the max gap
within a limit at a speed (the paper's design criterion, section 4.3: +-4 mm at 110 km/h).

The max air-gap fluctuation on the girders falls as the girder stiffens, so the criterion is
the root of ``g(DR) - limit`` with ``g`` the max gap (its mean, or its ``--quantile Q``, over
``--seeds N`` roughness seeds from ``roughness.seed``; default ``[study] seeds``, 4).
:func:`solve` brackets it (from ``[--dr-min, --dr-max]``, widened by factors of 2 within the
configuration's range [100, 20000]) and closes the bracket with Brent's method on log DR (scipy's ``brentq``) until
its ends are within 1 % of each other; the answer is the bracket's upper end, a DR that was
run and keeps the gap within the limit. Every probe is one run per seed on the Dask cluster
of :class:`orchestrator.study.Session`, stored like a study's cases (a rerun reuses them).

It prints the DR, the girder's flexural stiffness ``EI = P L^2 DR / 48`` (P = 359 kN) and
its first frequency, and writes ``criterion.json`` with every probe.
"""

from __future__ import annotations

import json
import math
import sys
import time

import numpy as np

from maglev import config as mconfig
from maglev.errors import ConfigError, ParameterError

DR_RANGE = (100.0, 20000.0)      # guideway.deflection_ratio's allowed range


class NoBracket(ParameterError):
    """The limit is not crossed inside the allowed DR range."""


def solve(gap_of, limit: float, lo: float, hi: float, rtol: float = 0.01,
          dr_range=DR_RANGE) -> dict:
    """Smallest DR with ``gap_of(DR) <= limit``, ``gap_of`` decreasing in DR.

    Parameters
    ----------
    gap_of : callable
        DR -> max gap [mm] (one probe).
    limit : float
        The gap limit [mm].
    lo, hi : float
        The starting bracket of DR [-]; widened by factors of 2 within ``dr_range``.
    rtol : float
        Relative width of the final bracket (0.01: 1 % in DR).

    Returns
    -------
    dict
        ``dr`` (the upper end of the final bracket: within the limit), ``dr_lo`` (the lower
        end, beyond it, or None when the limit holds at the bottom of the range), ``probes``
        (list of ``(DR, gap)`` in the order run).
    """
    probes: list[tuple[float, float]] = []
    memo: dict[float, float] = {}

    def f(dr):
        # 9 digits: Brent evaluates its bracket's ends again, through exp(log(DR)), and must
        # find the same DR (and its probe) again
        dr = float(f"{dr:.9g}")
        if dr not in memo:
            g = float(gap_of(dr))
            probes.append((dr, g))
            memo[dr] = g - limit
        return memo[dr]

    lo, hi = max(lo, dr_range[0]), min(hi, dr_range[1])
    f_hi = f(hi)
    while f_hi > 0:                       # still beyond the limit: stiffer
        if hi >= dr_range[1]:
            raise NoBracket(f"--max-gap-mm {limit:g}: the max gap is {f_hi + limit:.3f} mm even at "
                            f"DR {hi:g}; the allowed range of guideway.deflection_ratio is "
                            f"[{dr_range[0]:g}, {dr_range[1]:g}]")
        lo, hi = hi, min(2 * hi, dr_range[1])
        f_hi = f(hi)
    f_lo = f(lo)
    while f_lo <= 0:                      # already within: softer
        if lo <= dr_range[0]:
            return {"dr": lo, "dr_lo": None, "probes": probes}
        hi, f_hi = lo, f_lo
        lo = max(lo / 2, dr_range[0])
        f_lo = f(lo)
    # Brent on log DR between a DR beyond the limit (lo) and one within it (hi)
    from scipy.optimize import brentq

    state = {"lo": lo, "hi": hi}

    def g(u):
        dr = float(f"{math.exp(u):.9g}")
        v = f(dr)
        if v > 0:
            state["lo"] = max(state["lo"], dr)
        else:
            state["hi"] = min(state["hi"], dr)
        return v

    xtol = 0.5 * math.log1p(rtol)
    try:
        brentq(g, math.log(lo), math.log(hi), xtol=xtol, rtol=4 * np.finfo(float).eps, maxiter=60)
    except ValueError:                    # not monotone inside the bracket: keep what was found
        pass
    # close the bracket to rtol with bisection if Brent's last points left it wider
    while state["hi"] / state["lo"] > 1 + rtol:
        g(0.5 * (math.log(state["lo"]) + math.log(state["hi"])))
    return {"dr": state["hi"], "dr_lo": state["lo"], "probes": probes}


def girder_figures(cfg: dict, dr: float) -> dict:
    """EI [N m^2] and first frequency [Hz] of the configured girder at deflection ratio ``dr``."""
    from maglev import scenario
    c = mconfig.merge(cfg, {"guideway": {"deflection_ratio": float(dr), "rigid": False}})
    sc = scenario.build(c)
    return {"EI_N_m2": float(sc.girder.EI),
            "first_frequency_hz": float(sc.line.modes.frequencies_hz[0]),
            "mass_per_length_kg_m": float(sc.girder.mass_per_length)}


def cmd_criterion(args) -> int:
    """CLI hook of ``python -m orchestrator criterion``: exit 0 (a probe that failed, a
    magnet touching the rail, counts as beyond the limit and is listed), 2 bad input or no DR
    in range meets the limit, 130 interrupted."""
    from maglev import interrupt
    from maglev.errors import Interrupted, OutputError
    from maglev.report import atomic_write, check_output_dir, json_default

    from .study import (WorkersLost, case_key, default_seeds, load_config, quiet_close,
                        seed_list, session_of)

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
    seeds = seed_list(base, args.seeds if args.seeds is not None
                      else default_seeds(args.config, args.set))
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
                  "probes": [_probe_entry(d, g, detail.get(d)) for d, g in sol["probes"]],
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


#: why a probe's gap is null in criterion.json (JSON has no infinity)
FAILED_GAP_NOTE = ("null: a run of this probe failed (its gap left the model's range: see "
                   "failed_probes); the solver counts it as beyond any gap limit")


def _probe_entry(dr: float, gap: float, per_seed) -> dict:
    """One probe of criterion.json: a gap that is not finite (a failed run) is null, with why."""
    def num(v):
        return float(v) if v is not None and math.isfinite(v) else None
    e = {"deflection_ratio": dr, "airgap_max_mm": num(gap),
         "airgap_max_mm_per_seed": None if per_seed is None else [num(g) for g in per_seed]}
    if e["airgap_max_mm"] is None or None in (e["airgap_max_mm_per_seed"] or []):
        e["note"] = FAILED_GAP_NOTE
    return e


def add_parser(sub) -> None:
    from .study import add_cluster_args
    p = sub.add_parser("criterion", help="smallest deflection ratio for a max-gap limit at a speed")
    p.add_argument("config", nargs="?", help="TOML configuration (default: the paper's baseline)")
    p.add_argument("--max-gap-mm", type=float, required=True, help="the gap limit [mm]")
    p.add_argument("--speed-kmh", type=float, required=True, help="the speed [km/h]")
    p.add_argument("--seeds", type=int, help="N roughness seeds from roughness.seed (default "
                   "[study] seeds, 4; 1: the configured profile)")
    p.add_argument("--quantile", type=float, help="judge the Q quantile over the seeds (default: the mean)")
    p.add_argument("--dr-min", type=float, default=1000.0, help="start of the DR bracket (default 1000)")
    p.add_argument("--dr-max", type=float, default=3000.0, help="end of the DR bracket (default 3000)")
    add_cluster_args(p)
    p.add_argument("--out", default="results/criterion", help="output folder (default results/criterion)")
