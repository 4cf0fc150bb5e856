"""The Python API: one run, one parametric study, the DR criterion, the coupling stability.

Each function is what the command of the same name computes (``python -m orchestrator run``,
``study``, ``criterion``, ``stability``; the commands are thin wrappers over them), with the
configuration given as a TOML file and overrides, and one result object back:

* :func:`simulate` -> :class:`Outcome` (the summary as attributes and a dict, the time series
  as arrays, ``.write(out)``, ``.figure()``);
* :func:`run_study` -> :class:`StudyResult` (the rows as a table, ``.aggregate()``,
  ``.findings``, ``.report(out)``), on a LocalCluster it starts or on a ``client`` of yours;
* :func:`criterion` -> dict (the smallest deflection ratio for a max-gap limit);
* :func:`stability` -> dict (the largest stable step of each fixed-step method).

Bad input raises :class:`~maglev.errors.MaglevError` (a ``ConfigError`` or
``ParameterError`` naming the parameter and its allowed range); a run that fails midway is an
:class:`Outcome` whose ``status`` is ``"failed"`` (as :func:`scipy.integrate.solve_ivp`
reports ``success``). The library sets no global state of its caller: the one-BLAS-thread
setting that the small matrices here need holds only around the library's own work
(threadpoolctl), and the workers of a LocalCluster it starts get it through their environment.
Everything is in SI inside; km/h and mm only in the configuration keys and summary names that
say so.
"""

from __future__ import annotations

import contextlib
import math
import time
import warnings
from pathlib import Path

__all__ = ["simulate", "run_study", "criterion", "stability", "Outcome", "StudyResult",
           "IN_PROCESS", "ENGINES"]

from .cosim.run import IN_PROCESS  # noqa: E402  (fmus=IN_PROCESS: the plain-Python components)
#: where the FMUs are built when ``fmus`` is not given (as the commands' ``--fmus`` default)
DEFAULT_FMUS = "build/fmus"
ENGINES = ("cosim", "reference")


@contextlib.contextmanager
def one_blas_thread():
    """One BLAS thread inside the block, the caller's setting restored after it.

    Every matrix here is small (4x4 to 100x100) and OpenBLAS's threads spin-wait on a busy
    machine: one ``scipy.linalg.expm`` of a batch of 36 4x4 blocks took 1.4 s with the default
    threads against 1.4 ms with one (``orchestrator/__main__.py``). Through threadpoolctl, so
    that a notebook's own numpy keeps its threads outside the block.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        yield


def _set_items(overrides) -> list[str]:
    """``set`` as ``KEY=VALUE`` strings: a mapping ``{"train.speed_kmh": 80}``, one string or
    a sequence of strings (the command line's ``--set``)."""
    if overrides is None:
        return []
    if isinstance(overrides, str):
        return [overrides]
    if isinstance(overrides, dict):
        return [f"{k}={_toml(v)}" for k, v in overrides.items()]
    return [str(s) for s in overrides]


def _toml(v) -> str:
    """A Python value as the TOML literal that :func:`maglev.config.parse_set` reads back."""
    import json
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    raise _config_error(f"set: the value {v!r} is not a number, string, bool or list")


def _config_error(msg):
    from maglev.errors import ConfigError
    return ConfigError(msg)


def _warn(note: str) -> None:
    warnings.warn(note, RuntimeWarning, stacklevel=3)


def _fmu_paths(fmus) -> tuple[dict | None, Path | None]:
    """``fmus`` as ``(paths, folder)``: a folder (built when missing, checked first), a dict of
    paths as given, or :data:`IN_PROCESS` ``(None, None)``."""
    from maglev.report import check_output_dir

    from .fmu.build import fmu_paths, stale_fmus

    if isinstance(fmus, str) and fmus == IN_PROCESS:
        return None, None
    if isinstance(fmus, dict):
        return {k: Path(v) for k, v in fmus.items()}, Path(next(iter(fmus.values()))).parent
    folder = DEFAULT_FMUS if fmus is None else fmus
    if not str(folder).strip():
        raise _config_error("--fmus is empty; give the folder of the built FMUs")
    if stale_fmus(folder):
        check_output_dir(folder, option="--fmus")
    return fmu_paths(folder), Path(folder)


def _controller(cfg: dict, controller) -> None:
    """``controller`` (lqg, pid or a controller FMU's path) into ``cfg["controller"]["kind"]``."""
    from maglev import config

    from .cosim.instances import check_fmu_file

    if controller is None:
        return
    kind = str(controller)
    if not kind.strip():
        from maglev.control import registry as controllers
        raise _config_error(f"--controller is empty; give {', '.join(controllers.CONTROLLERS)} "
                            f"or the path of a controller FMU")
    if kind not in config.CONTROLLER_KINDS:
        check_fmu_file(Path(kind), what="--controller FMU")
        kind = str(Path(kind).resolve())
    cfg["controller"]["kind"] = kind


# ------------------------------------------------------------------------------------ a run
class Outcome:
    """The result of one run (:func:`simulate`).

    Attributes
    ----------
    summary : dict
        What ``summary.json`` holds: ``airgap_max_mm`` [mm], ``dmf_max``, ``method``,
        ``step_s`` [s], ``wall_time_s`` [s], ... (``README.md``); each key is also an
        attribute: ``outcome.airgap_max_mm``.
    result : maglev.results.RunResult
        The time series as arrays, in SI: ``time`` [s], ``gap`` [m] (car 1's bogies),
        ``heave`` [m], ``pitch`` [rad], ``heave_accel`` [m/s^2], ``current`` [A],
        ``voltage`` [V], ``force`` [N], ``midspan`` [m] (every span); each is also an
        attribute: ``outcome.time``, ``outcome.gap``.
    scenario : maglev.scenario.Scenario
        The configuration as it ran (``scenario.config``).
    status : str
        ``"ok"``, ``"failed"`` (the run stopped midway: ``message`` says where and why) or
        ``"interrupted"``.
    notes : list of str
        What the run had to say (a step beyond the stability limit, a controller that cannot
        save its state, ...).
    paths : list of pathlib.Path
        The files written by ``simulate(out=...)`` or the last :meth:`write`.
    """

    def __init__(self, scenario, result, summary: dict, title: str = "", notes=()):
        self.scenario, self.result, self.summary = scenario, result, summary
        self.title = title
        self.notes = list(notes)
        self.paths: list[Path] = []

    @property
    def status(self) -> str:
        return self.result.status

    @property
    def message(self) -> str:
        return self.result.message

    @property
    def ok(self) -> bool:
        return self.result.status == "ok"

    def __getattr__(self, name):
        if name.startswith("_") or name in ("summary", "result", "scenario"):
            raise AttributeError(name)
        if name in self.summary:
            return self.summary[name]
        if hasattr(self.result, name):
            return getattr(self.result, name)
        raise AttributeError(f"{type(self).__name__} has no {name!r}: neither a summary key "
                             f"nor a time series")

    def __dir__(self):
        return sorted(set(super().__dir__()) | set(self.summary)
                      | {k for k in vars(self.result) if not k.startswith("_")})

    def __repr__(self):
        s = self.summary
        return (f"<Outcome {self.status}: max gap {s.get('airgap_max_mm')} mm, DMF "
                f"{s.get('dmf_max')}, method {s.get('method')}, {len(self.result.time)} samples>")

    def write(self, out) -> list[Path]:
        """Write ``summary.json``, ``timeseries.csv`` and ``fig5.png`` into the folder ``out``
        (each file atomically; the folder's earlier result set replaced), as ``run`` does;
        returns the paths (none for a run interrupted before its second sample).

        Examples
        --------
        >>> import orchestrator
        >>> o = orchestrator.simulate(set={"train.cars": 1, "guideway.girders": 2},
        ...                           fmus="in-process")           # doctest: +SKIP
        >>> [p.name for p in o.write("results/run")]                 # doctest: +SKIP
        ['timeseries.csv', 'fig5.png', 'summary.json']
        """
        from maglev.report import check_output_dir, write_all

        out = check_output_dir(out)
        if self.status == "interrupted" and len(self.result.time) < 2:
            self.paths = []
        else:
            self.paths = write_all(self.scenario, self.result, self.summary, out,
                                   title=self.title)
        return self.paths

    def figure(self):
        """The paper's Fig. 5 of this run (heave and pitch, car 1's gaps, midspan deflections,
        the step of a variable-step run) as a matplotlib ``Figure`` (its own Agg canvas: no
        pyplot, the caller's backend untouched; in a notebook it shows as the cell's value).

        Examples
        --------
        >>> fig = o.figure()                                         # doctest: +SKIP
        >>> fig.savefig("fig5.png")                                  # doctest: +SKIP
        """
        from maglev.report import fig5
        return fig5(self.scenario, self.result, self.title)


def simulate(config=None, *, set=(), fmus=None, controller=None, method=None, step=None,
             engine: str = "cosim", progress=None, out=None, stability_check: bool = True,
             fmu_timeout=None, isolate: bool = True, notes=None, step_finished=None) -> Outcome:
    """Co-simulate the configured run (or solve its monolithic reference); one result.

    Parameters
    ----------
    config : str or path, optional
        A TOML configuration (``README.md``, "Configuration"); default the paper's baseline.
    set : dict or sequence of str, optional
        Overrides of single keys: ``{"train.speed_kmh": 80}`` or ``["train.speed_kmh=80"]``
        (the command line's ``--set``).
    fmus : str, path, dict or ``"in-process"``, optional
        The folder of the built FMUs (built there when missing; default ``build/fmus``), a
        dict ``{"vehicle": path, "guideway": path, "controller": path, "pid": path}``, or
        :data:`IN_PROCESS` for the plain-Python components (the FMUs' own code without FMI;
        only when asked by this name).
    controller : str, optional
        ``"lqg"``, ``"pid"`` or a controller FMU's path (``controller.kind``).
    method : str, optional
        The master algorithm (``docs/orchestrator.md``); default ``cosim.method`` (``loop``),
        or ``gauss-seidel`` with ``step``.
    step : float, optional
        A fixed communication step [s], in (0, 0.1].
    engine : {"cosim", "reference"}
        ``"reference"``: the monolithic reference solve (no FMUs, no master).
    progress : bool, optional
        A progress bar on stderr (default none).
    out : str or path, optional
        A folder to write the result set into (checked before anything is computed), as
        ``python -m orchestrator run --out``; else write later with :meth:`Outcome.write`.
    stability_check : bool
        With ``step``: check first that the step is stable (about 1 s, cached in the FMU
        folder) and add a note when it is not.
    fmu_timeout : float, optional
        Time limit of one FMU call [s], in (0, 86400] (``cosim.fmu_timeout_s``).
    isolate : bool
        Run the FMUs in a supervised child process (default), so that an FMU that crashes
        or hangs fails the run with its samples instead of ending this process.
    notes : callable, optional
        Called with each note as it comes (default: :func:`warnings.warn`).
    step_finished : callable, optional
        ``step_finished(t, values)``, as :func:`fmpy.simulate_fmu`'s: called in this process
        after every accepted communication step, in order, with the time the step ended at
        ``t`` [s] (the recorded samples after t = 0: ``outcome.time[1:]``; the last is the
        run's end) and ``values``, a read-only mapping of read-only arrays of that step, by
        the connections' names: ``"airgap"`` (every magnet's air gap [m]) and ``"current"``
        (its current [A]), both as deviations from the operating point and ordered as
        ``outcome.airgap`` (car by car, magnets 1-3), and ``"midspan"`` (every span's midspan
        deflection [m]). A false return value (``False``, ``0``; not ``None``, so a function
        that only collects need not return anything) stops the run after that step: the
        outcome's ``status`` is ``"interrupted"``, its ``message`` "stopped by step_finished
        at t = ... s", its samples are those up to ``t`` (:meth:`Outcome.write` writes them,
        ``out`` too). An exception it raises ends the run and is raised here; an interrupt
        (Ctrl-C) while it runs is acted upon when it has returned, as between two steps. The FMUs step
        in a child process (``isolate``): each step's values come to this process through a
        pipe and the child waits for the answer (about 0.1 ms per step on the baseline,
        ``docs/api.md``; nothing without a callback). ``engine="cosim"`` only: the reference samples its dense output
        a chunk of steps at a time, and is refused with a callback.

    Raises
    ------
    maglev.errors.MaglevError
        Bad input (a ``ConfigError``, ``ParameterError``, ``FMUError`` or ``OutputError``
        naming the parameter and its allowed range), before anything is computed.

    Examples
    --------
    >>> import orchestrator
    >>> o = orchestrator.simulate(set={"train.speed_kmh": 80})     # doctest: +SKIP
    >>> round(o.airgap_max_mm, 3), o.method                        # doctest: +SKIP
    (..., 'loop')
    >>> o.airgap.shape[1]                                             # doctest: +SKIP
    3

    A callback collects the air gaps as the run goes, and stops it at t = 1 s:

    >>> gaps = []
    >>> def watch(t, values):
    ...     gaps.append((t, values["airgap"].max()))
    ...     return t < 1.0
    >>> o = orchestrator.simulate(set={"train.cars": 1, "guideway.girders": 1},
    ...                           step_finished=watch)                # doctest: +SKIP
    >>> o.status, o.message                                         # doctest: +SKIP
    ('interrupted', 'stopped by step_finished at t = 1.0... s')
    >>> gaps[-1][0] == o.time[-1]                                    # doctest: +SKIP
    True
    """
    from maglev import config as mconfig
    from maglev import interrupt
    from maglev.report import check_output_dir

    say = notes or _warn
    if engine not in ENGINES:
        raise _config_error(f"engine = {engine!r} is unknown; allowed: {', '.join(ENGINES)}")
    if step_finished is not None and not callable(step_finished):
        raise _config_error(f"step_finished = {step_finished!r} is not callable; allowed: a "
                            f"function (t, values) -> bool, or None")
    if step_finished is not None and engine == "reference":
        raise _config_error("step_finished applies to engine='cosim' only (the reference "
                            "samples its dense output a chunk of steps at a time); leave it "
                            "out or use engine='cosim'")
    cfg = mconfig.load(config, _set_items(set))
    from maglev.girder_table import girders_of_config
    girders_of_config(cfg)                # a bad girder table: refused before a build
    if engine == "reference":
        return _reference(cfg, controller=controller, method=method, step=step, out=out,
                          progress=progress)
    from maglev import scenario
    from maglev.errors import Interrupted, ParameterError

    from .cosim.run import (ALGORITHMS, check_controlled, check_step, cosim_summary,
                            cosimulate, resolve_method)

    # the order of the checks is the command's (tests/test_cli_input.py)
    if method is not None and method not in ALGORITHMS:
        raise _config_error(f"--method {method!r} is unknown; valid methods: "
                            f"{', '.join(ALGORITHMS)}")
    if step is not None and not (math.isfinite(step) and step > 0):
        raise ParameterError(f"--step = {step:g} s is out of range; allowed (0, 0.1] s "
                             f"(leave --step out for the error-controlled default)")
    if fmu_timeout is not None:
        if not (math.isfinite(fmu_timeout) and 0 < fmu_timeout <= 86400):
            raise ParameterError(f"--fmu-timeout = {fmu_timeout:g} s is out of range; allowed "
                                 f"(0, 86400] s (the time limit of one FMU call)")
        cfg["cosim"]["fmu_timeout_s"] = float(fmu_timeout)
    method, h = resolve_method(cfg["cosim"], method, step)
    cfg["cosim"]["method"] = method
    if ALGORITHMS[method].variable_step:
        check_controlled(cfg["cosim"])
    if step is not None:
        cfg["cosim"]["step_s"] = step
    # every location and file is checked before any computing (a build included)
    out = check_output_dir(out) if out is not None else None
    _controller(cfg, controller)
    paths, folder = _fmu_paths(fmus)     # a build, if needed, is not part of the run's time
    wall0 = time.perf_counter()
    sc = scenario.build(cfg)
    if ALGORITHMS[method].variable_step:
        check_controlled(cfg["cosim"])
    else:
        check_step(sc, method, h, cfg["cosim"]["controller_period_s"])
    said = []

    def note(text):
        said.append(text)
        say(text)

    with one_blas_thread(), interrupt.deferred():   # signals act between steps, never in a call
        if step is not None and stability_check and paths is not None:
            from .analysis.stability import check_step_stability    # (docs/stability.md: ~1 s)
            from .cosim import isolation
            tc = time.perf_counter()
            try:                        # its FMUs in a child too: one may crash or hang
                warning = isolation.call(
                    lambda: check_step_stability(cfg, cfg["cosim"]["method"], step,
                                                 fmus=paths, cache_dir=folder),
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
                note(warning)
            wall0 += time.perf_counter() - tc   # the check is not part of the run's time
        t0 = time.perf_counter()
        # the figure's matplotlib imports and font caches (about 0.5 s) while the FMUs run
        from maglev.report import prepare_figures
        res, m, _ = cosimulate(sc, fmus=IN_PROCESS if paths is None else paths,
                               progress=bool(progress), isolate=isolate and paths is not None,
                               meanwhile=prepare_figures if out is not None else None,
                               step_finished=step_finished)
        t_cosim = time.perf_counter() - t0  # loading the FMUs, initialising and stepping them
        for n in res.info.get("notes", []):
            note(f"note: {n}")
        summary = cosim_summary(sc, res, m, time.perf_counter() - wall0, t_cosim)
        if m.n_cap_hits:
            note(f"note: the iteration cap ({m.max_iterations}) was hit in {m.n_cap_hits} of "
                 f"{m.n_steps} steps")
        if m.variable_step:
            title = (f"{m.name}, rtol {m.rtol:g}, atol {m.atol:g}, {m.n_steps} steps, "
                     f"V = {sc.V*3.6:.0f} km/h")
        else:
            title = f"{m.name}, h = {m.h*1e3:g} ms, V = {sc.V*3.6:.0f} km/h"
        o = Outcome(sc, res, summary, title, notes=said)
        if out is not None:
            o.write(out)
    return o


def _reference(cfg, *, controller, method, step, out, progress=None) -> Outcome:
    from maglev import interrupt, scenario
    from maglev.metrics import summarize
    from maglev.reference import solve_reference
    from maglev.report import check_output_dir

    for name, v in (("method", method), ("step", step)):
        if v is not None:
            raise _config_error(f"{name} = {v!r} applies to engine='cosim' only (the reference "
                                f"integrates the whole system as one ODE)")
    out = check_output_dir(out) if out is not None else None
    _controller(cfg, controller)
    wall0 = time.perf_counter()
    sc = scenario.build(cfg)
    bar = None
    if progress:
        from .progress import TimeBar
        bar = TimeBar(sc.t_end)
    with one_blas_thread(), interrupt.deferred():   # the solve stops at a safe point
        try:
            res = solve_reference(sc, progress=bar.update if bar is not None else None)
            if bar is not None and res.time.size:
                bar.update(res.time[-1])
        finally:
            if bar is not None:
                bar.close()
        summary = summarize(sc, res, time.perf_counter() - wall0)
        summary["method"] = "monolithic"
        o = Outcome(sc, res, summary, f"reference, V = {sc.V*3.6:.0f} km/h")
        if out is not None:
            o.write(out)
    return o


# ---------------------------------------------------------------------------------- a study
class StudyResult:
    """The result of a parametric study (:func:`run_study`).

    Attributes
    ----------
    name : str
        The study (``orchestrator.studies.cases.STUDIES``, or ``all``).
    out : pathlib.Path
        Its folder: the result store ``cases/`` and the files written.
    rows : list of dict
        One row per case and seed, the columns of ``results.csv`` (``study``, ``series``,
        ``x``, ``seed``, ``status``, ``airgap_max_mm`` [mm], ``dmf_max``, ...).
    checks : list of dict
        With ``check=K``: the co-simulation's errors against the reference on K cases.
    paths : list of pathlib.Path
        The files written (``results.csv``, ``aggregate.csv``, the figures, ``report.md``).
    n_computed, compute_wall_s : int, float
        Cases computed in this call (the others were on disk) and the time they took [s].
    """

    def __init__(self, name, out, cases, rows, checks, tables, seeds, store, *,
                 n_computed=0, compute_wall_s=0.0, wall_s=0.0):
        self.name, self.out, self.cases, self.rows = name, Path(out), cases, rows
        self.checks, self.tables, self.seeds, self.store = list(checks), tables, seeds, store
        self.n_computed, self.compute_wall_s, self.wall_s = n_computed, compute_wall_s, wall_s
        self.paths: list[Path] = []

    def __repr__(self):
        return (f"<StudyResult {self.name}: {len(self.rows)} rows, {len(self.failed)} failed, "
                f"{len(self.contacts)} in contact, {len(self.opened)} opened, in {self.out}>")

    @property
    def columns(self) -> list[str]:
        """The column names of :attr:`rows` (``results.csv``'s header)."""
        return list(dict.fromkeys(k for r in self.rows for k in r))

    def column(self, name: str):
        """One column of :attr:`rows` as a numpy array (``None`` where a row has no value)."""
        import numpy as np
        return np.array([r.get(name) for r in self.rows])

    @property
    def failed(self) -> list[dict]:
        """The rows whose case could not be computed (status ``failed`` or ``error``)."""
        from .studies.store import RESULTS
        return [r for r in self.rows if r["status"] not in RESULTS]

    @property
    def contacts(self) -> list[dict]:
        """The rows in which a magnet touched the rail (a result: status ``contact``)."""
        return [r for r in self.rows if r["status"] == "contact"]

    @property
    def opened(self) -> list[dict]:
        """The rows in which a magnet's gap opened beyond twice the nominal gap, where the
        linearised magnet ends (a result: status ``opened``)."""
        return [r for r in self.rows if r["status"] == "opened"]

    def metrics(self) -> list[str]:
        """The aggregated metrics: the common ones and every table's plotted ones."""
        from .studies.store import AGGREGATED
        return list(dict.fromkeys([*AGGREGATED, *(m for t in self.tables.values()
                                                  for m in t["metrics"])]))

    def aggregate(self, metrics=None) -> list[dict]:
        """Per study, series, x and metric: the mean over the seeds and its 95 % band
        (``aggregate.csv``); ``metrics`` default :meth:`metrics`."""
        from .studies.store import aggregate
        return aggregate(self.rows, self.metrics() if metrics is None else list(metrics))

    def _energy(self):
        for c in self.cases:
            t = self.tables.get(c["study"], {})
            if "energy" in t.get("timeseries", []):
                return self.store.energy(c["key"])
        return None

    @property
    def findings(self) -> list[dict]:
        """Each finding of the paper beside the measured numbers (what ``report.md`` states)."""
        from .studies.report import findings
        return findings(self.aggregate(), self.rows, self._energy())

    def report(self, out=None) -> list[Path]:
        """Write ``results.csv``, ``aggregate.csv`` (and ``check.csv``), one PNG per figure and
        ``report.md`` into ``out`` (default :attr:`out`); returns the paths."""
        from maglev.report import check_output_dir

        from .studies.report import write_outputs
        from .studies.store import write_csv

        out = self.out if out is None else check_output_dir(out)
        out.mkdir(parents=True, exist_ok=True)
        write_csv(out / "results.csv", self.rows)
        agg = self.aggregate()
        write_csv(out / "aggregate.csv", agg)
        if self.checks:
            write_csv(out / "check.csv", self.checks)
        figs = write_outputs(out, self.name, self.cases, self.rows, agg, self.store,
                             checks=self.checks, seeds=self.seeds, tables=self.tables)
        self.paths = [out / "results.csv", out / "aggregate.csv", *figs]
        return self.paths


def run_study(name: str, config=None, *, set=(), seeds=None, engine=None, workers=None,
              scheduler=None, client=None, out=None, fmus=DEFAULT_FMUS, check: int = 0,
              retry_failed: bool = False, worker_timeout=None, progress=None,
              quiet: bool = True, write: bool = True, tables=None) -> StudyResult:
    """Run one of the paper's parametric studies on Dask; one result.

    Every case is one run at its defaults (:func:`simulate`'s), computed on the workers and
    stored in ``out/cases/`` as it finishes: a study run again reuses every case on disk that
    the same code, FMU files and libraries computed (an interrupted study resumes).

    Parameters
    ----------
    name : str
        ``speed``, ``roughness``, ``deflection-ratio``, ``span-length``, ``continuity``,
        ``damping``, ``energy``, ``calibrate``, ``controllers`` or ``all``
        (``docs/studies.md``).
    config : str or path, optional
        A TOML configuration: the base of every case, and its ``[study]`` /
        ``[study.NAME]`` tables.
    set : dict or sequence of str, optional
        Overrides of single keys (as :func:`simulate`'s), e.g. ``{"study.seeds": 1}``.
    seeds : int, optional
        Every case over N roughness seeds from ``roughness.seed``, N in [1, 1000] (default
        ``[study] seeds`` of the configuration, 4; 1: the configured profile alone).
    engine : {"cosim", "reference"}, optional
        Default: each table's (the co-simulation).
    workers : int, optional
        Worker processes of the LocalCluster started here, in [1, 256] (default one per core;
        they get one BLAS thread each through their environment).
    scheduler : str, optional
        The address of a running Dask scheduler (``tcp://HOST:PORT``) instead.
    client : distributed.Client, optional
        A Client you made (on any cluster); used as it is and left open.
    out : str or path, optional
        The study's folder (default ``results/study/NAME``).
    fmus : str or path
        The folder of the built FMUs (built when missing; default ``build/fmus``).
    check : int
        Rerun K cases, in [0, 1000], with the reference and report the errors.
    retry_failed : bool
        Compute the cases stored as failed again.
    worker_timeout : float, optional
        With ``scheduler``: how long to wait for a worker [s], in (0, 3600] (default 60).
    progress : bool, optional
        A progress bar on stderr (default none).
    quiet : bool
        No lines on stdout (the cluster's address, the count of cases on disk).
    write : bool
        Write ``results.csv``, ``aggregate.csv``, the figures and ``report.md`` into ``out``
        (else call :meth:`StudyResult.report`).
    tables : dict, optional
        ``{NAME: {key: value}}``: overrides of the study tables, as the ``[study.NAME]``
        tables of ``config`` (``x_values``, ``series``, ``title``, ``metrics``, ...), over them.

    Returns
    -------
    StudyResult

    Raises
    ------
    maglev.errors.MaglevError
        Bad input, refused before the cluster starts or anything is written.
    maglev.errors.Interrupted
        A signal while the cases ran (``written`` says how many are on disk).

    Examples
    --------
    >>> from distributed import Client
    >>> import orchestrator
    >>> with Client(n_workers=2, threads_per_worker=1) as client:   # doctest: +SKIP
    ...     r = orchestrator.run_study("speed", set={"study.seeds": 1}, client=client)
    >>> r.column("airgap_max_mm")                                   # doctest: +SKIP
    """
    from maglev import interrupt
    from maglev.errors import ConfigError, Interrupted, OutputError
    from maglev.report import check_output_dir

    from .studies import cases as S
    from .studies.plan import default_seeds, load_config, plan
    from .studies.session import WorkersLost, quiet_close
    from .studies.store import rows_of, write_csv
    from .studies.study import check as check_cases, on_disk_note, open_session

    if seeds is not None and not (1 <= seeds <= 1000):
        raise ConfigError(f"--seeds = {seeds} is out of range; allowed [1, 1000]")
    if check is not None and not (0 <= check <= 1000):
        raise ConfigError(f"--check = {check} is out of range; allowed [0, 1000]")
    base, over = load_config(config, _set_items(set))
    if tables:
        over = {**over, **{k: {**over.get(k, {}), **v} for k, v in tables.items()}}
    if seeds is None:
        seeds = default_seeds(config, _set_items(set))
    cases = plan(name, base, over, seeds=seeds, engine=engine)
    tables = dict(S.resolve(name, over))
    out = check_output_dir(out if out is not None else f"results/study/{name}")
    session = open_session(out, workers=workers, scheduler=scheduler, client=client, fmus=fmus,
                           need_fmus=any(c["engine"] == "cosim" for c in cases) or bool(check),
                           progress=bool(progress), retry_failed=retry_failed, quiet=quiet,
                           worker_timeout=worker_timeout)
    session.prepare()                   # a build, if needed: an interrupt stops it at once
    t0 = time.perf_counter()
    rest = "rerun the same command to compute the rest"
    with one_blas_thread(), interrupt.deferred():   # a signal is acted upon between two looks
        try:
            with session:
                session.say(f"study {name}: {len(cases)} rows in {len(tables)} "
                            f"stud{'ies' if len(tables) > 1 else 'y'}, results in {out}")

                def on_case(_s):
                    if write:
                        write_csv(out / "results.csv", rows_of(cases, session.store))

                results = session.run(cases, on_case=on_case)
                checks = check_cases(session, cases, results, check) if check else []
        except Interrupted as e:
            quiet_close(session)
            raise on_disk_note(e, session, cases, rest)
        except (OutputError, WorkersLost) as e:
            if session.store is None:   # before any case: a refusal
                raise
            quiet_close(session)
            raise on_disk_note(e, session, cases, rest)
        r = StudyResult(name, out, cases, rows_of(cases, session.store), checks, tables, seeds,
                        session.store, n_computed=session.n_computed,
                        compute_wall_s=session.compute_wall_s, wall_s=time.perf_counter() - t0)
        if write:
            try:
                r.report()
            except OutputError as e:    # a full disk: the cases stay, the summary files do not
                e.written = (f"{session.on_disk(cases)} cases are on disk in {out}; rerun the "
                             f"same command to write the tables and figures")
                raise
    return r


# ------------------------------------------------------------------------------- criterion
def criterion(config=None, *, max_gap_mm: float, speed_kmh: float, set=(), seeds=None,
              quantile=None, dr_min: float = 1000.0, dr_max: float = 3000.0, workers=None,
              scheduler=None, client=None, out="results/criterion", fmus=DEFAULT_FMUS,
              worker_timeout=None, notes=None) -> dict:
    """The smallest deflection ratio that keeps the max gap within a limit at a speed.

    The paper's design criterion (section 4.3: 4 mm at 110 km/h): the root of ``g(DR) -
    max_gap_mm``, ``g`` the max air-gap fluctuation on the girders (over ``seeds``: its mean,
    or its ``quantile``), bracketed from ``[dr_min, dr_max]`` and closed with Brent's method
    on log DR to 1 % (:func:`orchestrator.studies.criterion.solve`). Every probe is one run
    per seed on Dask, stored like a study's cases in ``out`` (a rerun reuses them).

    Parameters
    ----------
    config : str or path, optional
        A TOML configuration (default the paper's baseline); ``set`` overrides single keys.
    max_gap_mm : float
        The gap limit [mm], in (0, 100].
    speed_kmh : float
        The speed [km/h], in (0, 500].
    seeds : int, optional
        Judge over N roughness seeds from ``roughness.seed``, N in [1, 1000] (default
        ``[study] seeds`` of the configuration, 4; 1: the configured profile alone).
    quantile : float, optional
        Judge the Q quantile over the seeds, Q in [0, 1] (default: the mean).
    dr_min, dr_max : float
        The starting bracket, 100 <= dr_min < dr_max <= 20000 (widened by factors of 2).
    workers, scheduler, client, fmus, worker_timeout
        The cluster and the FMUs, as :func:`run_study`'s.
    out : str or path
        The folder of the probe runs and ``criterion.json``.
    notes : callable, optional
        Called with one line per probe as it finishes.

    Returns
    -------
    dict
        ``criterion.json``: ``deflection_ratio`` (the answer, a DR that was run and keeps the
        gap within the limit), ``deflection_ratio_lower``, ``EI_N_m2`` [N m^2],
        ``first_frequency_hz`` [Hz], ``mass_per_length_kg_m`` [kg/m], ``probes``,
        ``failed_probes``, ``wall_time_s`` [s].

    Raises
    ------
    maglev.errors.ParameterError
        A parameter out of range, or no DR in [100, 20000] meets the limit.

    Examples
    --------
    >>> import orchestrator
    >>> r = orchestrator.criterion(max_gap_mm=4, speed_kmh=110, workers=2)   # doctest: +SKIP
    >>> round(r["deflection_ratio"])                                       # doctest: +SKIP
    """
    import json

    import numpy as np

    from maglev import config as mconfig
    from maglev import interrupt
    from maglev.errors import ConfigError, Interrupted, OutputError
    from maglev.report import atomic_write, check_output_dir, json_default

    from .studies.criterion import DR_RANGE, girder_figures, probe_entry, solve
    from .studies.plan import case_key, default_seeds, load_config
    from .studies.plan import seed_list as seeds_from
    from .studies.session import WorkersLost, quiet_close
    from .studies.study import open_session

    say = notes or (lambda _line: None)
    if not (0 < max_gap_mm <= 100):
        raise ConfigError(f"--max-gap-mm = {max_gap_mm:g} mm is out of range; allowed (0, 100] mm")
    if not (0 < speed_kmh <= 500):
        raise ConfigError(f"--speed-kmh = {speed_kmh:g} km/h is out of range; allowed (0, 500] km/h")
    if seeds is not None and not (1 <= seeds <= 1000):
        raise ConfigError(f"--seeds = {seeds} is out of range; allowed [1, 1000]")
    if quantile is not None and not (0 <= quantile <= 1):
        raise ConfigError(f"--quantile = {quantile:g} is out of range; allowed [0, 1]")
    lo, hi = dr_min, dr_max
    if not (DR_RANGE[0] <= lo < hi <= DR_RANGE[1]):
        raise ConfigError(f"--dr-min {lo:g} / --dr-max {hi:g}: allowed {DR_RANGE[0]:g} <= "
                          f"--dr-min < --dr-max <= {DR_RANGE[1]:g}")
    base, _ = load_config(config, _set_items(set))
    base = mconfig.merge(base, {"train": {"speed_kmh": speed_kmh}, "guideway": {"rigid": False}})
    seed_list = seeds_from(base, seeds if seeds is not None
                           else default_seeds(config, _set_items(set)))
    out = check_output_dir(out)             # before the cluster starts or a probe runs
    session = open_session(out, workers=workers, scheduler=scheduler, client=client, fmus=fmus,
                           need_fmus=True, progress=False, retry_failed=False, quiet=notes is None,
                           worker_timeout=worker_timeout)
    failures, detail, probed = [], {}, []
    t0 = time.perf_counter()

    # a girder table: every girder of it at the probed deflection ratio
    dr_key = "table_deflection_ratio" if mconfig.has_table(base) else "deflection_ratio"

    def gap_of(dr):
        cases = []
        for s in seed_list:
            cfg = mconfig.merge(base, {"guideway": {dr_key: float(dr)},
                                       "roughness": {"seed": s}})
            cases.append({"key": case_key(cfg, "cosim", session.version), "study": "criterion",
                          "series": f"DR {dr:.6g}", "x": speed_kmh, "seed": s,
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
        v = float(np.quantile(a, quantile)) if quantile is not None else float(a.mean())
        detail[float(dr)] = gaps
        say(f"probe DR {dr:8.1f}: max gap {'; '.join(f'{g:.3f}' for g in gaps)} mm"
            + (f" -> {'q' + format(quantile, 'g') if quantile is not None else 'mean'}"
               f" {v:.3f} mm" if len(gaps) > 1 else ""))
        return v

    def runs_on_disk():
        n = session.on_disk(probed)
        return f"{n} finished probe run{'s' if n != 1 else ''} on disk in {out}"

    session.prepare()                   # a build, if needed: an interrupt stops it at once
    with one_blas_thread(), interrupt.deferred():   # a signal is acted upon between two looks
        try:
            with session:
                sol = solve(gap_of, max_gap_mm, lo, hi, rtol=0.01)
        except Interrupted as e:
            quiet_close(session)
            e.written = f"{runs_on_disk()}; rerun the same command to resume"
            raise
        except (OutputError, WorkersLost) as e:
            if session.store is None:       # before any probe: a refusal
                raise
            e.written = f"{runs_on_disk()}; rerun the same command to resume"
            raise
        fig = girder_figures(base, sol["dr"])
        result = {"max_gap_mm": max_gap_mm, "speed_kmh": speed_kmh, "seeds": seed_list,
                  "statistic": "quantile" if quantile is not None else "mean",
                  "quantile": quantile, "deflection_ratio": sol["dr"],
                  "deflection_ratio_lower": sol["dr_lo"], **fig,
                  "probes": [probe_entry(d, g, detail.get(d)) for d, g in sol["probes"]],
                  "failed_probes": failures, "wall_time_s": time.perf_counter() - t0}
        text = json.dumps(result, indent=2, allow_nan=False, default=json_default) + "\n"
        try:
            atomic_write(out / "criterion.json", lambda fh: fh.write(text))
        except OutputError as e:
            e.written = (f"the probe runs are on disk in {out}; rerun the same command to "
                         f"write criterion.json (nothing is recomputed)")
            raise
    return result


# ------------------------------------------------------------------------------- stability
def stability(config=None, *, set=(), controller=None, method=None, fmus=DEFAULT_FMUS,
              out=None, progress=None) -> dict:
    """The coupling stability of the fixed-step masters: for each method the spectral radius
    of the one-step map against the communication step, and the largest stable step, for a
    car on rigid track, the train standing on the girders and the train crossing them
    (``docs/stability.md``).

    Parameters
    ----------
    config : str or path, optional
        A TOML configuration (default the paper's baseline); ``set`` overrides single keys.
    controller : str, optional
        ``"lqg"``, ``"pid"`` or a controller FMU's path (analysed through FMI, in a
        supervised child process).
    method : str, optional
        One master algorithm (default ``jacobi``, ``gauss-seidel`` and ``multirate``).
    fmus : str or path
        The folder of the built FMUs, used (and built when missing) with a foreign controller.
    out : str or path, optional
        A folder to write ``stability.json`` and ``stability.png`` into (checked first).
    progress : callable, optional
        Called as ``progress(loop, method, limit_s)`` after each loop and method.

    Returns
    -------
    dict
        ``loops`` (per loop its ``mode``, per method ``limit_s`` [s] and ``points``:
        [step [s], radius] pairs), ``limit_s`` (per method the largest stable step of a run
        [s]), ``controller``, ``wall_time_s`` [s], ``config``.

    Examples
    --------
    >>> import orchestrator
    >>> r = orchestrator.stability(method="gauss-seidel")           # doctest: +SKIP
    >>> r["limit_s"]["gauss-seidel"]                                # doctest: +SKIP
    """
    import json

    from maglev import config as mconfig
    from maglev import interrupt
    from maglev.report import atomic_write, check_output_dir, json_default

    from .analysis.stability import METHODS, analyze, plot
    from .cosim.master import ALGORITHMS
    from .fmu.build import fmu_paths

    cfg = mconfig.load(config, _set_items(set))
    if mconfig.has_table(cfg):
        raise _config_error("stability analyses loops of girders of the uniform line (it sets "
                            "guideway.girders of each loop), and a girder table (guideway.table "
                            "/ guideway.groups) fixes every girder; analyse the uniform line")
    methods = METHODS
    if method is not None:
        if method not in ALGORITHMS:
            raise _config_error(f"--method {method!r} is unknown; valid methods: "
                                f"{', '.join(ALGORITHMS)}")
        methods = (method,)
    _controller(cfg, controller)
    out = check_output_dir(out) if out is not None else None
    if not str(fmus).strip():           # refused even where unused: an empty option is a slip
        raise _config_error("--fmus is empty; give the folder of the built FMUs")
    foreign = cfg["controller"]["kind"] not in mconfig.CONTROLLER_KINDS
    paths = fmu_paths(fmus) if foreign else None
    t0 = time.perf_counter()
    with one_blas_thread(), interrupt.deferred():
        if paths is None:               # in-process components only
            res = analyze(cfg, methods=methods, fmus=paths, progress=progress)
        else:                           # a foreign FMU may crash or hang: in a child
            from maglev.errors import FMUError, Interrupted, SimulationError

            from .cosim import isolation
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
        from maglev.control import registry as controllers
        res["controller"] = cfg["controller"]["kind"] if foreign else (
            controllers.get(cfg["controller"]["kind"]).short_name(cfg["controller"]))
        res["wall_time_s"] = time.perf_counter() - t0
        res["config"] = cfg
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            atomic_write(out / "stability.json",
                         lambda fh: json.dump(res, fh, indent=1, default=json_default))
            plot(res, out / "stability.png",
                 title=f"coupling stability, controller {res['controller']}")
    return res
