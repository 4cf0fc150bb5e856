"""Benchmark of the baseline co-simulation (not a test: it prints figures).

2 cars, normal load, six simple 25 m girders, DR 1500, normal roughness, 110 km/h. Prints:

- the monolithic reference's wall time;
- for each master algorithm at its default step (and any --steps given; by default the
  previous default ``controlled``, the default ``loop`` and ``gauss-seidel`` at its 4 ms, side
  by side, ``--repeat`` rounds of all of them interleaved): the stepping loop's wall time (best
  and median of the rounds), us per step and its real-time factor (simulated / best wall), the
  whole call's wall time (loading and initialising the FMUs included), steps, FMU calls, time
  per step in FMU calls versus in the master (from one more run with every FMI call timed,
  which itself costs about 1 us per call), and the errors of max gap and DMF against the
  reference;
- libcosim (libcosimpy) running the same FMUs from the exported SSP at the default method's
  step and at jacobi's (libcosim's fixed-step algorithm is jacobi), with its max-gap error.

Usage: ``python benchmarks/baseline.py [--fmus build/fmus] [--methods jacobi,iterative]
[--steps 0.005,0.0025] [--set KEY=VALUE ...]``
"""

from __future__ import annotations

import argparse
import os
import subprocess
import time

# one BLAS thread: every matrix is small and threads spin-wait on a busy machine
# (docs/orchestrator.md, "BLAS threads"); set before numpy is imported
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
from pathlib import Path

import numpy as np

from maglev import config, scenario
from maglev.metrics import dmf, max_gap
from maglev.reference import solve_reference
from maglev.results import RunResult
from orchestrator.cosim import instances
from orchestrator.fmu.build import fmu_paths
from orchestrator.cosim.master import ALGORITHMS, DEFAULT_FIXED_METHOD, DEFAULT_STEP
from orchestrator.cosim.run import cosimulate


def timed_fmu_calls():
    """Wrap FMUInstance's C calls to accumulate the time spent inside FMI calls; returns the
    accumulator and a function that removes the wrappers."""
    acc = {"t": 0.0}
    saved = {n: getattr(instances.FMUInstance, n)
             for n in ("port_group", "do_step", "get_state", "set_state", "free_state")}
    orig_pg, orig_step = instances.FMUInstance.port_group, instances.FMUInstance.do_step

    def port_group(self, names):
        g = orig_pg(self, names)
        s, gt, rd = g._set, g._get, g._read

        def ts(v):
            t0 = time.perf_counter(); s(v); acc["t"] += time.perf_counter() - t0

        def tg():
            t0 = time.perf_counter(); r = gt(); acc["t"] += time.perf_counter() - t0
            return r

        def tr():
            t0 = time.perf_counter(); r = rd(); acc["t"] += time.perf_counter() - t0
            return r
        g._set, g._get, g._read = ts, tg, tr
        if g.n:
            g.set, g.get, g.read = ts, tg, tr
        return g

    def do_step(self, t, h):
        t0 = time.perf_counter(); orig_step(self, t, h); acc["t"] += time.perf_counter() - t0

    for name in ("get_state", "set_state", "free_state"):
        f = getattr(instances.FMUInstance, name)

        def wrapped(self, *a, f=f):
            t0 = time.perf_counter(); r = f(self, *a); acc["t"] += time.perf_counter() - t0
            return r
        setattr(instances.FMUInstance, name, wrapped)
    instances.FMUInstance.port_group, instances.FMUInstance.do_step = port_group, do_step

    def remove():
        for n, f in saved.items():
            setattr(instances.FMUInstance, n, f)
    return acc, remove


def libcosim_time(sc, fmus, h):
    """libcosim running the exported SSP at step h: (set-up s, simulation s, finished, reached
    time s, result for the metrics or None), or an error text."""
    try:
        from libcosimpy.CosimEnums import CosimVariableType
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimObserver import CosimObserver
        from orchestrator.fmu.ssp import export_ssp
    except ImportError as e:
        return None, f"libcosim not available ({e})"
    import tempfile

    from orchestrator.cosim.instances import loadable_path
    if not loadable_path(tempfile.gettempdir()):
        # libcosim unzips the FMUs into TMPDIR itself, and pythonfmu's fmi2Instantiate
        # crashes (SIGSEGV) on such a folder (orchestrator.cosim.instances.extraction_root)
        return None, (f"libcosim skipped: TMPDIR {tempfile.gettempdir()!r} has characters "
                      f"other than ASCII letters, digits, _ . - / (libcosim would crash in "
                      f"fmi2Instantiate); set TMPDIR to such a folder")
    log_output_level(CosimLogLevel.ERROR)
    ssp = Path("build") / "benchmark_system.ssp"
    export_ssp(sc, fmus, ssp)
    t0 = time.perf_counter()
    ex = CosimExecution.from_ssp_file(str(ssp), step_size=int(round(h * 1e9)))
    # the gaps, their rates and the front magnet's position, recorded inside libcosim
    idx = {s.name.decode(): s.index for s in ex.slave_infos()}
    vr = {n: {v.name.decode(): v.reference for v in ex.slave_variables(i)} for n, i in idx.items()}
    n = int(round(sc.t_end / h)) + 2
    obs = CosimObserver.create_time_series(buffer_size=n)
    ex.add_observer(obs)
    watched = [(f"car{k + 1}", f"{q}_{j}") for k in range(sc.train.n_cars)
               for q in ("airgap", "airgap_rate") for j in (1, 2, 3)] + [("car1", "position_1")]
    for car, var in watched:
        obs.start_time_series(idx[car], vr[car][var], CosimVariableType.REAL)
    t1 = time.perf_counter()
    ok = ex.simulate_until(int(round(sc.t_end * 1e9)))
    t2 = time.perf_counter()
    reached = ex.status().current_time * 1e-9
    series, times = {}, None
    for w in watched:                     # (time points [ns], step numbers, values)
        tp, _, values = obs.time_series_real_samples(idx[w[0]], vr[w[0]][w[1]], 0, n)
        series[w] = np.array(values)
        times = np.array(tp) * 1e-9 if times is None else times
    del ex                                # frees the FMU instances now, not at exit
    m = min(len(v) for v in series.values())
    nm = 3 * sc.train.n_cars
    gap = np.column_stack([series[(f"car{k + 1}", f"airgap_{j}")][:m]
                           for k in range(sc.train.n_cars) for j in (1, 2, 3)]) - sc.train.car.z0
    rate = np.column_stack([series[(f"car{k + 1}", f"airgap_rate_{j}")][:m]
                            for k in range(sc.train.n_cars) for j in (1, 2, 3)])
    z = np.zeros((m, nm))
    res = RunResult(time=times[:m], x_front=series[("car1", "position_1")][:m],
                    heave=np.zeros((m, sc.train.n_cars)), pitch=np.zeros((m, sc.train.n_cars)),
                    heave_accel=np.zeros((m, sc.train.n_cars)), airgap=gap, airgap_rate=rate,
                    current=z, voltage=z, force=z, midspan=np.zeros((m, 0)))
    return (t1 - t0, t2 - t1, bool(ok), reached, res), None


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmus", default="build/fmus")
    ap.add_argument("--methods", default="controlled,loop,gauss-seidel",
                    help="comma separated (default: the previous default, the default and "
                         "gauss-seidel at its 4 ms); all: " + ",".join(ALGORITHMS))
    ap.add_argument("--steps", default="", help="extra steps [s] to time, comma separated")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--no-libcosim", action="store_true")
    ap.add_argument("--repeat", type=int, default=3, help="untimed runs per method (best)")
    args = ap.parse_args()
    sc = scenario.build(config.load(None, args.set))
    fmus = fmu_paths(args.fmus)
    t0 = time.perf_counter()
    ref = solve_reference(sc)
    t_ref = time.perf_counter() - t0
    T = sc.t_end
    g0, d0 = max_gap(sc, ref), dmf(sc, ref).max()
    print(f"baseline: {T:.2f} s simulated; reference (monolithic, {ref.info['method']}): "
          f"{t_ref:.1f} s wall, max gap {1e3*g0:.4f} mm, DMF {d0:.5f}")
    print(subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    print(f"{'method':13s} {'step ms':>8s} {'loop s':>7s} {'median':>7s} {'us/step':>7s} "
          f"{'x real':>7s} {'call s':>7s} {'pilot s':>7s} "
          f"{'steps':>6s} {'calls':>7s} {'us/step FMU':>11s} {'us/step master':>14s} {'gap err':>8s} "
          f"{'DMF err':>8s}")
    extra = [float(s) for s in args.steps.split(",") if s]
    # every (method, step) once per round, the rounds interleaved: the machine's load then
    # falls on all of them alike (the first round also measures the pilot; later rounds use
    # its cache)
    cases = [(method, h) for method in args.methods.split(",")
             for h in ([None] if ALGORITHMS[method].variable_step
                       else [DEFAULT_STEP[method], *extra])]
    runs = {c: [] for c in cases}
    for _ in range(max(args.repeat, 1)):
        for method, h in cases:
            if runs[(method, h)] and runs[(method, h)][-1][0].status != "ok":
                continue
            t0 = time.perf_counter()
            res, m, _ = cosimulate(sc, fmus=fmus, method=method, step=h)
            runs[(method, h)].append((res, m, time.perf_counter() - t0))
    for method, h in cases:
        done = runs[(method, h)]
        res, m, _ = done[-1]
        if res.status != "ok":
            print(f"{method:13s} {'auto' if h is None else f'{1e3*h:8.3f}'} failed: {res.message}")
            continue
        loops = [r.info["wall_time_s"] for r, _, _ in done]
        walls = [w for _, _, w in done]
        pilots = [r.info["loop_bound"].wall_s if r.info.get("loop_bound") is not None else 0.0
                  for r, _, _ in done]
        acc, remove = timed_fmu_calls()
        try:
            res_t, _, _ = cosimulate(sc, fmus=fmus, method=method, step=h)
        finally:
            remove()
        loop_t = res_t.info["wall_time_s"]
        eg = max_gap(sc, res) / g0 - 1
        ed = dmf(sc, res).max() / d0 - 1
        n = max(m.n_steps, 1)
        loop = min(loops)
        med = float(np.median(loops))
        hs = f"{'median':>4s}{1e3*res.info['step_median_s']:4.1f}" if h is None else f"{1e3*h:8.3f}"
        pilot_s = max(pilots)           # the first run's (the later ones are cached)
        print(f"{method:13s} {hs:>8s} {loop:7.3f} {med:7.3f} {1e6*loop/n:7.0f} {T/loop:7.1f} "
              f"{min(walls):7.2f} {pilot_s:7.2f} {m.n_steps:6d} "
              f"{res.info['fmu_calls']:7d} {1e6*acc['t']/n:11.1f} "
              f"{1e6*(loop_t-acc['t'])/n:14.1f} {100*eg:+7.3f}% {100*ed:+7.3f}%")
    # libcosim at the default method's step, and at jacobi's, which is its own algorithm
    for h in ([] if args.no_libcosim else sorted({DEFAULT_STEP[DEFAULT_FIXED_METHOD], DEFAULT_STEP["jacobi"]})):
        times, err = libcosim_time(sc, fmus, h)
        if err:
            print(err)
        else:
            setup, wall, ok, reached, res = times
            eg = max_gap(sc, res) / g0 - 1
            print(f"libcosim (from_ssp_file, fixed step {1e3*h:g} ms): set-up {setup:.2f} s, "
                  f"simulation {wall:.2f} s to t = {reached:.3f} s ({reached/wall:.1f} x real "
                  f"time{'' if ok else ', stopped: a step failed'}); "
                  f"{1e6*wall/max(round(reached/h), 1):.0f} us/step; max-gap error {100*eg:+.3f} % "
                  f"(its algorithm is jacobi)")


if __name__ == "__main__":
    main()
