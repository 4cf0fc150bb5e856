"""``python -m orchestrator run``."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from maglev.errors import ConfigError, Interrupted, ParameterError

from ..cosim.run import (ALGORITHMS, check_controlled, check_step, cosim_summary, cosimulate,
                         resolve_method)
from ..fmu.build import fmu_paths


def cmd_run(args) -> int:
    from maglev import config, interrupt, scenario
    from maglev.report import check_output_dir

    from ..fmu.build import stale_fmus
    from ..cosim.instances import check_fmu_file

    cfg = config.load(args.config, args.set)
    if args.method is not None and args.method not in ALGORITHMS:
        raise ConfigError(f"--method {args.method!r} is unknown; valid methods: "
                          f"{', '.join(ALGORITHMS)}")
    if args.step is not None:
        if not (math.isfinite(args.step) and args.step > 0):
            raise ParameterError(f"--step = {args.step:g} s is out of range; allowed (0, 0.1] s "
                                 f"(leave --step out for the error-controlled default)")
    timeout = getattr(args, "fmu_timeout", None)
    if timeout is not None:
        if not (math.isfinite(timeout) and 0 < timeout <= 86400):
            raise ParameterError(f"--fmu-timeout = {timeout:g} s is out of range; allowed "
                                 f"(0, 86400] s (the time limit of one FMU call)")
        cfg["cosim"]["fmu_timeout_s"] = float(timeout)
    method, h = resolve_method(cfg["cosim"], args.method, args.step)
    cfg["cosim"]["method"] = method
    if ALGORITHMS[method].variable_step:
        check_controlled(cfg["cosim"])
    if args.step is not None:
        cfg["cosim"]["step_s"] = args.step
    # every location and file is checked before any computing (a build included)
    out = check_output_dir(args.out)
    if args.controller is not None:
        kind = args.controller
        if not kind.strip():
            raise ConfigError("--controller is empty; give lqg, pid or the path of a "
                              "controller FMU")
        if kind not in config.CONTROLLER_KINDS:
            check_fmu_file(Path(kind), what="--controller FMU")
            kind = str(Path(kind).resolve())
        cfg["controller"]["kind"] = kind
    if not str(args.fmus).strip():
        raise ConfigError("--fmus is empty; give the folder of the built FMUs")
    if stale_fmus(args.fmus):
        check_output_dir(args.fmus, option="--fmus")
    paths = fmu_paths(args.fmus)          # a build, if needed, is not part of the run's time
    wall0 = time.perf_counter()
    sc = scenario.build(cfg)
    if ALGORITHMS[method].variable_step:
        check_controlled(cfg["cosim"])
    else:
        check_step(sc, method, h, cfg["cosim"]["controller_period_s"])
    progress = (not args.no_progress) and sys.stderr.isatty()
    with interrupt.deferred():     # signals act between steps, never inside an FMU's call
        if args.step is not None and not getattr(args, "no_stability_check", False):
            from ..cosim import isolation
            from ..analysis.stability import check_step_stability    # (docs/stability.md: about 1 s)
            tc = time.perf_counter()
            try:                        # its FMUs in a child too: one may crash or hang
                warning = isolation.call(
                    lambda: check_step_stability(cfg, cfg["cosim"]["method"], args.step,
                                                 fmus=paths, cache_dir=args.fmus),
                    timeout_s=cfg["cosim"]["fmu_timeout_s"],
                    extract=list(paths.values()) + ([cfg["controller"]["kind"]]
                                                    if sc.controller_kind == "fmu" else []))
            except isolation.Crash as c:
                if c.interrupted:
                    raise Interrupted(c.interrupted) from None
                # the run meets the same FMU and says where it stopped, with its samples
                warning = (f"note: the stability check of --step stopped ({c}); the run goes "
                           f"on without it")
            if warning:
                print(warning, file=sys.stderr)
            wall0 += time.perf_counter() - tc   # the check is not part of the run's time
        t0 = time.perf_counter()
        res, m, _ = cosimulate(sc, fmus=paths, progress=progress, isolate=True)
        t_cosim = time.perf_counter() - t0  # loading the FMUs, initialising and stepping them
        for note in res.info.get("notes", []):
            print(f"note: {note}", file=sys.stderr)
        wall = time.perf_counter() - wall0
        summary = cosim_summary(sc, res, m, wall, t_cosim)
        if m.n_cap_hits:
            print(f"note: the iteration cap ({m.max_iterations}) was hit in {m.n_cap_hits} of "
                  f"{m.n_steps} steps", file=sys.stderr)
        from ..cosim.outcome import finish
        if m.variable_step:
            title = (f"{m.name}, rtol {m.rtol:g}, atol {m.atol:g}, {m.n_steps} steps, "
                     f"V = {sc.V*3.6:.0f} km/h")
        else:
            title = f"{m.name}, h = {m.h*1e3:g} ms, V = {sc.V*3.6:.0f} km/h"
        return finish(sc, res, summary, out, title)
