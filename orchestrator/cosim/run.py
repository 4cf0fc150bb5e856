"""``python -m orchestrator run``: co-simulate the FMUs of a configured run and report.

Builds the FMUs into ``--fmus`` (default ``build/fmus``) when they are missing, connects one
guideway, and per car one vehicle and one controller (``--controller lqg|pid|FMU``, i.e.
``controller.kind``: the LQG, the PID or a controller FMU's path), steps them with the master
of ``--method`` (default ``controlled``: error-controlled steps for ``[cosim] rtol`` / ``atol``;
``--step H``: a fixed step, gauss-seidel unless ``--method`` says otherwise), and writes
``summary.json``, ``timeseries.csv`` and ``fig5.png`` like the reference command, with the
method, step, number of steps (accepted, rejected, their min / median / max), FMU calls and
FMU state saves and restores in ``summary.json``.
"""

from __future__ import annotations

import math
from pathlib import Path

from maglev.errors import ConfigError, ParameterError

from .master import ALGORITHMS, DEFAULT_FIXED_METHOD, DEFAULT_STEP, make_master
from .recorder import Recorder


#: ``fmus=IN_PROCESS``: the plain-Python components instead of the FMUs (only by this name)
IN_PROCESS = "in-process"

#: Most communication steps a run may take: the recorder holds every step's signals (about
#: 1 kB per step for four cars on twenty girders) and a step costs about 0.5 ms of stepping.
MAX_STEPS = 1_000_000


def check_step(sc, method: str, h: float, controller_period: float = 0.0) -> int:
    """Refuse a communication step that cannot give the run asked for; returns the step count.

    The step must lie in (0, 0.1] s; the run (``sc.t_end``) must take at most
    :data:`MAX_STEPS` steps; the last whole step (the run ends at ``floor(t_end / h) h``) must
    not end before the last magnet has left the girders, so a coarse step never drops part of
    the crossing silently; ``controller_period`` is only for ``multirate``.

    Raises
    ------
    ParameterError
        One line naming the step, the run's length and what would work.
    """
    if not (isinstance(h, (int, float)) and math.isfinite(h) and 0 < h <= 0.1):
        raise ParameterError(f"--step / cosim.step_s = {h!r} s is out of range; allowed (0, 0.1] s")
    t_end = sc.t_end
    n = int(math.floor(t_end / h + 1e-9))
    if n > MAX_STEPS:
        count = f"{n:,}" if n < 10 ** 15 else f"{float(n):.4g}"    # not 300 digits
        raise ParameterError(f"--step / cosim.step_s = {h:g} s would take {count} steps for the "
                             f"{t_end:.4g} s run; allowed at most {MAX_STEPS:,} steps "
                             f"(a step >= {t_end / MAX_STEPS:.3g} s)")
    if n < 1:
        raise ParameterError(f"--step / cosim.step_s = {h:g} s is longer than the run "
                             f"({t_end:.4g} s)")
    t_leave = (sc.line.total_length - sc.x_front0 - float(sc.offsets.min())) / sc.V
    t_stop = n * h
    if t_stop < t_leave - 1e-9:
        raise ParameterError(
            f"--step / cosim.step_s = {h:g} s: the run would stop at its last whole step, "
            f"t = {t_stop:.6g} s, before the last magnet leaves the girders at t = {t_leave:.6g} s "
            f"(run {t_end:.6g} s); use a step <= {max(t_end - t_leave, 0.0):.3g} s or a longer "
            f"guideway.lead_out_m (>= {sc.V * h:.3g} m)")
    if controller_period and method != "multirate":
        raise ParameterError(f"cosim.controller_period_s = {controller_period:g} s is used by the "
                             f"multirate method only, not by {method}; set it to 0 or use "
                             f"--method multirate")
    return n


def resolve_method(cs: dict, method=None, step=None) -> tuple[str, float]:
    """The method and (first) step of a run: ``method`` / ``step`` (explicit) over
    ``cosim.method`` / ``cosim.step_s``.

    A fixed step (``step`` or ``cosim.step_s`` > 0) with the configured ``controlled`` method
    runs the fixed-step :data:`~orchestrator.cosim.master.DEFAULT_FIXED_METHOD` (``--step H`` alone
    is a fixed-step gauss-seidel run, as before the controlled default); an explicit
    ``controlled`` with a step is refused (it chooses its own steps).

    Raises
    ------
    ConfigError
        An unknown method.
    ParameterError
        ``controlled`` asked for together with a fixed step.
    """
    explicit = method is not None
    method = cs["method"] if method is None else method
    if method not in ALGORITHMS:
        raise ConfigError(f"--method / cosim.method = {method!r} is unknown; valid methods: "
                          f"{', '.join(ALGORITHMS)}")
    h = step if step is not None else cs["step_s"]
    if ALGORITHMS[method].variable_step and h:
        if explicit:
            raise ParameterError(f"--step / cosim.step_s = {h:g} s is a fixed step, but the "
                                 f"{method} method chooses its own steps (cosim.rtol, atol, "
                                 f"min_step_s, max_step_s); leave --step out or use --method "
                                 f"{DEFAULT_FIXED_METHOD}")
        method = DEFAULT_FIXED_METHOD
    return method, (h or DEFAULT_STEP[method])


def method_options(method: str, cs: dict) -> dict:
    """The options ``method`` takes (:attr:`~orchestrator.cosim.master.Master.options`), from the
    ``[cosim]`` table."""
    key = {"tolerance": "tolerance", "max_iterations": "max_iterations",
           "controller_period": "controller_period_s", "rtol": "rtol", "atol": "atol",
           "min_step": "min_step_s", "max_step": "max_step_s"}
    own = ALGORITHMS[method].options
    # a tolerance of 0 is the method's own default (each estimate has its own scale)
    return {k: (cs[key[k]] if cs[key[k]] or k not in ("rtol", "atol") else own[k]) for k in own}


def check_controlled(cs: dict) -> None:
    """Refuse a smallest step above the largest (the controlled method's range), and a
    controller period (the multirate method's option)."""
    if cs.get("controller_period_s"):
        raise ParameterError(f"cosim.controller_period_s = {cs['controller_period_s']:g} s is "
                             f"used by the multirate method only, not by {cs['method']}; set it "
                             f"to 0 or use --method multirate")
    if cs["min_step_s"] > cs["max_step_s"]:
        raise ParameterError(f"cosim.min_step_s = {cs['min_step_s']:g} s must be <= "
                             f"cosim.max_step_s = {cs['max_step_s']:g} s")


class RunFigures:
    """A master's figures after its run (name, h, n_steps, n_iterations, n_cap_hits,
    max_iterations, variable_step, rtol, atol): what :func:`cosim_summary` and the commands
    read, for a run whose master stayed in the process that ran it."""

    def __init__(self, m=None, **figures):
        if m is not None:
            figures = dict(name=m.name, h=m.h, n_steps=m.n_steps, n_iterations=m.n_iterations,
                           n_cap_hits=m.n_cap_hits, max_iterations=m.max_iterations,
                           variable_step=bool(m.variable_step), rtol=getattr(m, "rtol", None),
                           atol=getattr(m, "atol", None))
        self.__dict__.update(figures)


def cosimulate(sc, *, fmus=None, controller_fmu=None, method=None, step=None, progress=False,
               in_process=False, isolate=False, meanwhile=None, step_finished=None):
    """Run the co-simulation of scenario ``sc``; returns (RunResult, master, system).

    ``fmus``: the FMU paths (:func:`orchestrator.fmu.build.fmu_paths`), or ``"in-process"``
    (as ``in_process=True``) for the plain-Python components instead of the FMUs (the same
    models without FMI: for direct tests of the master algorithms); only by that name, never
    for a missing ``fmus``. ``method`` and ``step``
    default to ``cosim.method`` and ``cosim.step_s`` (:func:`resolve_method`: the default is
    the error-controlled ``loop`` method; a step makes it fixed-step gauss-seidel); a
    fixed step is checked by :func:`check_step`. A foreign FMU that fails to load or
    initialise raises :class:`~maglev.errors.FMUError`.

    ``isolate=True`` runs it all (the loop pilot, loading, stepping) in a child process
    (:mod:`orchestrator.cosim.isolation`): an FMU that crashes the process, or stays in one call
    longer than ``cosim.fmu_timeout_s``, fails the run with a message naming the instance, its
    file, the FMI function and the time, and the samples up to then; an interrupt the child
    cannot act upon (an FMU call that does not return) keeps them too. Then ``master`` is a
    :class:`RunFigures` and ``system`` None; ``meanwhile`` (a callable) runs in this process
    while the child works (:func:`orchestrator.cosim.isolation.call`).

    ``step_finished(t, values)`` is called in this process after every accepted step
    (:class:`~orchestrator.cosim.execution.Execution`; ``values``:
    :func:`~orchestrator.cosim.recorder.step_values`); with ``isolate`` the child hands each
    step's values over a pipe and waits for the answer (:func:`orchestrator.cosim.isolation.ask`).
    """
    if isinstance(fmus, str) and fmus == IN_PROCESS:
        fmus, in_process = None, True
    if fmus is None and not in_process:
        raise ConfigError("cosimulate: fmus is not given; pass the FMU paths "
                          "(orchestrator.fmu.build.fmu_paths) or fmus='in-process' for the "
                          "plain-Python components")
    if isolate and not in_process:
        return _isolated(sc, fmus=fmus, controller_fmu=controller_fmu, method=method,
                         step=step, progress=progress, meanwhile=meanwhile,
                         step_finished=step_finished)
    from .system import CosimSystem

    cs = sc.config["cosim"]
    method, h = resolve_method(cs, method, step)
    if ALGORITHMS[method].variable_step:
        check_controlled(cs)
    else:
        check_step(sc, method, h, cs["controller_period_s"])
    params = sc.config["controller"]["parameters"]
    options = method_options(method, cs)
    bound = None
    cls = ALGORITHMS[method]
    loop_rtol = cls.pilot_rtol if cs["loop_rtol"] < 0 else cs["loop_rtol"]
    if cls.variable_step and loop_rtol > 0.0 and cls.pilot_method:
        # the levitation loop's own bound (orchestrator/cosim/pilot.py: what the step's estimate
        # does not see); measured before the FMUs of the run are loaded
        from . import isolation
        from .pilot import LoopBound, cached_loop_bound, loop_bound
        use = None if in_process else fmus
        cache = None if use is None else Path(use["vehicle"]).parent
        kw = dict(fmus=use, rtol=loop_rtol, controller_fmu=controller_fmu,
                  controller_parameters=params, cache_dir=cache, method=cls.pilot_method)

        def pilot():
            return loop_bound(sc.config, **kw)
        if isolation.active() and use is not None:
            bound = cached_loop_bound(sc.config, **kw)
        if bound is not None:
            pass                        # from the cache: no FMU to run, so no child for it
        elif isolation.active() and use is not None:
            # its own child: an FMU that crashes the pilot leaves the run to meet it, where
            # the run says where it stopped and keeps its samples
            try:
                bound = isolation.call(pilot, timeout_s=cs["fmu_timeout_s"])
            except isolation.Crash as c:
                if c.interrupted:
                    from maglev.errors import Interrupted
                    raise Interrupted(c.interrupted) from None
                bound = LoopBound(None, loop_rtol, None, [], None, c.wall_s,
                                  f"the pilot stopped: {c}")
        else:
            bound = pilot()
        if bound.step_s is not None:
            options["max_step"] = min(options["max_step"], bound.step_s)
    system = CosimSystem(sc, None if in_process else fmus, controller_fmu=controller_fmu,
                         controller_parameters=params)
    try:
        m = make_master(method, system, h, progress=progress, **options)
        from . import isolation
        from .execution import Execution
        # in a supervised child the samples go where the supervising parent reads them
        res = Execution(m, sc.t_end, progress=progress, step_finished=step_finished,
                        recorder=isolation.SharedRecorder if isolation.active()
                        else Recorder).run()
    finally:
        system.terminate()
    res.info["notes"] = list(system.notes)
    if getattr(m, "n_over_tolerance", 0):
        res.info["notes"].append(f"the controller cannot save its state, so no step was rolled "
                                 f"back: {m.n_over_tolerance} of {m.n_steps} steps exceeded the "
                                 f"tolerance (the next step was chosen smaller)")
    if bound is not None:
        res.info["loop_bound"] = bound
        if bound.step_s is None:
            res.info["notes"].append(f"the loop pilot gave no step bound ({bound.note}): the "
                                     f"step is limited by the estimate alone")
    return res, m, system


def _relay(t, values) -> bool:
    """A supervised child's ``step_finished``: the step's values to the parent, its answer."""
    from . import isolation
    from .recorder import pack_step
    return isolation.ask(pack_step(t, values)) == b"\x01"


def _isolated(sc, *, method, step, meanwhile=None, step_finished=None, **kw):
    """:func:`cosimulate` in a supervised child process (``isolate=True``)."""
    import numpy as np

    from maglev.errors import FMUError, Interrupted, SimulationError

    from . import isolation
    from .recorder import unpack_step

    cs = sc.config["cosim"]
    name, h = resolve_method(cs, method, step)
    def answer(data: bytes) -> bytes:
        go = step_finished(*unpack_step(data))
        return b"\x00" if go is not None and not go else b"\x01"

    def child():
        res, m, _ = cosimulate(sc, method=method, step=step,
                               step_finished=_relay if step_finished is not None else None,
                               **kw)
        return res, RunFigures(m)

    files = [p for p in (kw.get("fmus") or {}).values()]
    foreign = kw.get("controller_fmu") or (sc.config["controller"]["kind"]
                                           if sc.controller_kind == "fmu" else None)
    if foreign:
        files.append(foreign)
    try:
        res, figures = isolation.call(child, timeout_s=cs["fmu_timeout_s"], extract=files,
                                      meanwhile=meanwhile,
                                      on_message=answer if step_finished is not None else None)
        return res, figures, None
    except isolation.Crash as c:
        res, wall = c.partial, c.wall_s
        if c.interrupted:
            if res is None or len(res.time) < 1:
                raise Interrupted(c.interrupted) from None
            res.status = "interrupted"
            res.message = (f"interrupted by {c.interrupted} at t = {res.time[-1]:.6g} s "
                           f"(instance {c.instance!r} was inside {c.function} at "
                           f"t = {c.t:.6g} s and was stopped)")
        else:
            if res is None:
                if c.loading:
                    raise FMUError(c.fmu_message) from None
                raise SimulationError(f"{c}, before the run's first sample; nothing "
                                      f"recorded") from None
            res.status, res.message = "failed", str(c)
            res.info["error"] = c
    n = max(len(res.time) - 1, 0)
    steps = np.diff(res.time)
    variable = ALGORITHMS[name].variable_step
    # what only the child knew (its FMU calls, rejected steps, state saves) is not known
    res.info.update(method=name, step_s=h, n_steps=n, fmu_calls=None, iterations=None,
                    iteration_cap_hits=None, wall_time_s=wall, variable_step=variable,
                    rejected_steps=None, fmu_state_saves=None, fmu_state_restores=None,
                    step_min_s=float(steps.min()) if steps.size else None,
                    step_median_s=float(np.median(steps)) if steps.size else None,
                    step_max_s=float(steps.max()) if steps.size else None, notes=[])
    opts = method_options(name, cs)
    return res, RunFigures(name=name, h=h, n_steps=n, n_iterations=None, n_cap_hits=0,
                           max_iterations=cs["max_iterations"], variable_step=variable,
                           rtol=opts.get("rtol"), atol=opts.get("atol")), None


def controller_name(sc) -> str:
    """The ``controller`` entry of ``summary.json``: the FMU that controlled the cars (a
    shipped controller's :meth:`~maglev.control.registry.ControllerSpec.summary_name`, a
    foreign FMU's path)."""
    from maglev.control import registry
    if registry.is_shipped(sc.controller_kind):
        return registry.get(sc.controller_kind).summary_name(sc.config["controller"])
    return sc.config["controller"]["kind"]


def cosim_summary(sc, res, m, wall_time_s: float, cosim_wall_time_s: float,
                  controller_fmu=None) -> dict:
    """The ``summary.json`` content of a co-simulation: :func:`maglev.metrics.summarize` plus
    the master's figures (method, step, steps, FMU calls, iterations, wall and real-time
    figures [s]); what ``run`` writes and what ``study`` records per case."""
    from maglev.metrics import summarize

    summary = summarize(sc, res, wall_time_s)
    stepping = res.info["wall_time_s"]
    info = res.info
    summary.update(method=m.name, step_s=m.h, n_steps=m.n_steps, fmu_calls=info["fmu_calls"],
                   rejected_steps=info.get("rejected_steps", 0),
                   step_min_s=info.get("step_min_s"), step_median_s=info.get("step_median_s"),
                   step_max_s=info.get("step_max_s"),
                   fmu_state_saves=info.get("fmu_state_saves", 0),
                   fmu_state_restores=info.get("fmu_state_restores", 0),
                   loop_iterations=info.get("loop_iterations", 0),
                   jacobian_probes=info.get("jacobian_probes", 0),
                   steps_over_tolerance=info.get("steps_over_tolerance", 0),
                   iterations=m.n_iterations, iteration_cap_hits=m.n_cap_hits,
                   controller=str(controller_fmu) if controller_fmu else controller_name(sc),
                   cosim_wall_time_s=cosim_wall_time_s,
                   stepping_wall_time_s=stepping,
                   realtime_factor=summary["simulated_time_s"] / stepping if stepping else None,
                   realtime_factor_with_loading=summary["simulated_time_s"] / cosim_wall_time_s,
                   notes=res.info.get("notes", []))
    lb = info.get("loop_bound")
    if lb is not None:
        summary.update(loop_step_s=lb.step_s, loop_order=lb.order, loop_rtol=lb.rtol,
                       loop_pilot_wall_s=lb.wall_s)
    return summary
