"""``python -m orchestrator run``: co-simulate the FMUs of a configured run and report.

Builds the FMUs into ``--fmus`` (default ``build/fmus``) when they are missing, connects one
guideway, and per car one vehicle and one controller (``--controller FMU`` swaps the
controller of every car), steps them with the master of ``--method`` at ``--step``, and writes
``summary.json``, ``timeseries.csv`` and ``fig5.png`` like the reference command, with the
method, step, number of steps and FMU calls in ``summary.json``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from maglev.errors import ConfigError

from .build import FMUS, build_fmus
from .master import ALGORITHMS, DEFAULT_METHOD, DEFAULT_STEP, make_master


def fmu_paths(folder, build_if_missing: bool = True) -> dict:
    """Paths of the three FMUs in ``folder``, built there first if any is missing."""
    folder = Path(folder)
    paths = {name: folder / f"{ident}.fmu" for name, (_, ident) in FMUS.items()}
    missing = [n for n, p in paths.items() if not p.is_file()]
    if missing:
        if not build_if_missing:
            raise ConfigError(f"FMU(s) {', '.join(missing)} missing in {folder}; "
                              f"run: python -m orchestrator build --out {folder}")
        print(f"building the FMUs into {folder} ...", file=sys.stderr)
        paths = build_fmus(folder)
    return paths


def cosimulate(sc, *, fmus=None, controller_fmu=None, method=None, step=None, progress=False,
               in_process=False):
    """Run the co-simulation of scenario ``sc``; returns (RunResult, master, system).

    ``in_process=True`` steps the plain-Python components instead of the FMUs (the same
    models without FMI: for direct tests of the master algorithms).
    """
    from .system import CosimSystem

    cs = sc.config["cosim"]
    method = method or cs["method"] or DEFAULT_METHOD
    if method not in ALGORITHMS:
        raise ConfigError(f"cosim.method = {method!r} is unknown; valid methods: {', '.join(ALGORITHMS)}")
    h = step or cs["step_s"] or DEFAULT_STEP[method]
    if not (0 < h <= 0.1):
        raise ConfigError(f"--step / cosim.step_s = {h!r} s is out of range; allowed (0, 0.1] s")
    params = sc.config["controller"]["parameters"]
    if params and controller_fmu is None:
        raise ConfigError("[controller.parameters] are for a foreign controller FMU "
                          "(--controller); the LQG takes controller.preset and softness")
    system = CosimSystem(sc, None if in_process else fmus, controller_fmu=controller_fmu,
                         controller_parameters=params)
    try:
        m = make_master(method, system, h, tolerance=cs["tolerance"],
                        max_iterations=cs["max_iterations"],
                        controller_period=cs["controller_period_s"], progress=progress)
        res = m.run(sc.t_end)
    finally:
        system.terminate()
    res.info["notes"] = list(system.notes)
    return res, m, system


def cosim_summary(sc, res, m, wall_time_s: float, cosim_wall_time_s: float,
                  controller_fmu=None) -> dict:
    """The ``summary.json`` content of a co-simulation: :func:`maglev.metrics.summarize` plus
    the master's figures (method, step, steps, FMU calls, iterations, wall and real-time
    figures [s]); what ``run`` writes and what ``study`` records per case."""
    from maglev.metrics import summarize

    summary = summarize(sc, res, wall_time_s)
    summary.update(method=m.name, step_s=m.h, n_steps=m.n_steps, fmu_calls=res.info["fmu_calls"],
                   iterations=m.n_iterations, iteration_cap_hits=m.n_cap_hits,
                   controller=str(controller_fmu) if controller_fmu else "MaglevLQGController (LQG)",
                   cosim_wall_time_s=cosim_wall_time_s,
                   stepping_wall_time_s=res.info["wall_time_s"],
                   realtime_factor=summary["simulated_time_s"] / res.info["wall_time_s"],
                   realtime_factor_with_loading=summary["simulated_time_s"] / cosim_wall_time_s,
                   notes=res.info.get("notes", []))
    return summary


def cmd_run(args) -> int:
    from maglev import config, scenario

    cfg = config.load(args.config, args.set)
    if args.method:
        cfg["cosim"]["method"] = args.method
    if args.step is not None:
        cfg["cosim"]["step_s"] = args.step
    paths = fmu_paths(args.fmus)          # a build, if needed, is not part of the run's time
    wall0 = time.perf_counter()
    sc = scenario.build(cfg)
    ctrl = None
    if args.controller:
        ctrl = Path(args.controller)
        if not ctrl.is_file():
            raise ConfigError(f"--controller {args.controller!r}: no such FMU file")
    progress = (not args.no_progress) and sys.stderr.isatty()
    t0 = time.perf_counter()
    res, m, system = cosimulate(sc, fmus=paths, controller_fmu=ctrl, progress=progress)
    t_cosim = time.perf_counter() - t0      # loading the FMUs, initialising and stepping them
    for note in res.info.get("notes", []):
        print(f"note: {note}", file=sys.stderr)
    wall = time.perf_counter() - wall0
    summary = cosim_summary(sc, res, m, wall, t_cosim, ctrl)
    if m.n_cap_hits:
        print(f"note: the iteration cap ({m.max_iterations}) was hit in {m.n_cap_hits} of "
              f"{m.n_steps} steps", file=sys.stderr)
    from .cli import finish
    return finish(sc, res, summary, Path(args.out),
                  f"{m.name}, h = {m.h*1e3:g} ms, V = {sc.V*3.6:.0f} km/h")
