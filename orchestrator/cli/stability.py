"""``python -m orchestrator stability``."""

from __future__ import annotations

import sys
import time

from maglev.errors import ConfigError

from ..analysis.stability import analyze, fmt_limit, METHODS, plot, table


def add_parser(sub) -> None:
    p = sub.add_parser("stability", help="coupling stability: spectral radius against the step "
                                         "and the largest stable step of each fixed-step method")
    p.add_argument("config", nargs="?", help="TOML configuration (default: the paper's baseline)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one configuration key (repeatable)")
    p.add_argument("--controller", metavar="lqg|pid|FMU",
                   help="controller of every car: lqg (default), pid, or a controller FMU's path")
    p.add_argument("--method", help=f"one master algorithm (default: {', '.join(METHODS)})")
    p.add_argument("--fmus", default="build/fmus",
                   help="folder of the built FMUs (a foreign controller is analysed with them; "
                        "built if missing)")
    p.add_argument("--out", default="results/stability",
                   help="output folder (default results/stability)")


def _resolve_controller(cfg, controller):
    from pathlib import Path

    from maglev import config

    from ..cosim.instances import check_fmu_file
    if controller is None:
        return
    if not controller.strip():
        raise ConfigError("--controller is empty; give lqg, pid or the path of a controller FMU")
    if controller not in config.CONTROLLER_KINDS:
        check_fmu_file(Path(controller), what="--controller FMU")
        controller = str(Path(controller).resolve())
    cfg["controller"]["kind"] = controller


def cmd_stability(args) -> int:
    """``python -m orchestrator stability``: print the table, write ``stability.json`` and
    ``stability.png`` to ``--out``."""
    import json

    from maglev import config, interrupt
    from maglev.report import atomic_write, check_output_dir, json_default

    from ..cosim.master import ALGORITHMS
    from ..fmu.build import fmu_paths

    cfg = config.load(args.config, args.set)
    methods = METHODS
    if args.method is not None:
        if args.method not in ALGORITHMS:
            raise ConfigError(f"--method {args.method!r} is unknown; valid methods: "
                              f"{', '.join(ALGORITHMS)}")
        methods = (args.method,)
    _resolve_controller(cfg, args.controller)
    out = check_output_dir(args.out)
    if not str(args.fmus).strip():      # refused even where unused: an empty option is a slip
        raise ConfigError("--fmus is empty; give the folder of the built FMUs")
    foreign = cfg["controller"]["kind"] not in config.CONTROLLER_KINDS
    paths = fmu_paths(args.fmus) if foreign else None
    t0 = time.perf_counter()

    def progress(loop, method, limit):
        what = ("not below the car-controller loop's" if loop == "moving" and limit is None
                else fmt_limit(limit))
        print(f"{loop}, {method}: largest stable step {what} "
              f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

    with interrupt.deferred():
        if paths is None:               # in-process components only
            res = analyze(cfg, methods=methods, fmus=paths, progress=progress)
        else:                           # a foreign FMU may crash or hang: in a child
            from maglev.errors import FMUError, Interrupted, SimulationError

            from ..cosim import isolation
            try:
                res = isolation.call(lambda: analyze(cfg, methods=methods, fmus=paths,
                                                     progress=progress),
                                     timeout_s=cfg["cosim"]["fmu_timeout_s"],
                                     extract=[*paths.values(), cfg["controller"]["kind"]])
            except isolation.Crash as c:
                if c.interrupted:
                    raise Interrupted(c.interrupted) from None
                if c.loading:
                    raise FMUError(c.fmu_message) from None
                raise SimulationError(f"{c}; nothing written") from None
        res["controller"] = cfg["controller"]["kind"] if foreign else (
            f"{cfg['controller']['kind']}" + (f" ({cfg['controller']['preset']})"
                                              if cfg["controller"]["kind"] == "lqg" else ""))
        res["wall_time_s"] = time.perf_counter() - t0
        res["config"] = cfg
        print(table(res))
        out.mkdir(parents=True, exist_ok=True)
        pj = atomic_write(out / "stability.json",
                          lambda fh: json.dump(res, fh, indent=1, default=json_default))
        pp = out / "stability.png"
        plot(res, pp, title=f"coupling stability, controller {res['controller']}")
        print(f"wrote {pj}\nwrote {pp}")
    return 0
