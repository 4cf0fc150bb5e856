"""Benchmark of the co-simulation's cost per step against the length of the line (not a test).

For each number of girders, the baseline (2 cars, 25 m simple spans, normal roughness,
110 km/h) is run through the FMUs with one fixed-step method (default gauss-seidel at 4 ms)
over the same simulated time (default 10 s: lead-in and the first girders, the same work on
every line but the girders' count). All the lines are stepped in lock step in one process
(the execution's fixed-step loop: step, gap check, record), ``--chunk`` steps of one, then
of the next, so that every line is timed under the same load of a shared machine; the whole
run is repeated ``--repeat`` times. Printed per line: steps, CPU microseconds per step
(``time.process_time``; min and median over all chunks of all repeats, the FMUs' loading
excluded) and the ratio of the median to the first line's. ``--whole`` times whole runs
one after the other instead (the execution's own loop). ``--full N`` also runs the whole line of N
girders once (the per-step cost with every girder behind the train vibrating) and prints its
peak memory (``ru_maxrss`` of this process: the FMUs and the recorded signals included), with
the median cost per step on the first girders (4-10 s) and in the last tenth of the run.

A line may also be a configuration file (an entry of ``--girders`` that is not a number,
e.g. ``6,examples/line_6km/line_6km.toml``: a girder table), run at the same step; ``--full``
takes one too.

Usage: ``python benchmarks/line_cost.py [--girders 1,6,20,200,500] [--repeat 5] [--t-end 10]
[--method gauss-seidel] [--step 0.004] [--fmus build/fmus] [--full 500]``
"""

from __future__ import annotations

import argparse
import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

from maglev import config, scenario
from orchestrator.fmu.build import fmu_paths
from orchestrator.cosim.master import make_master
from orchestrator.cosim.run import method_options
from orchestrator.cosim.system import CosimSystem


def line_config(line) -> dict:
    """The configuration of a line: a number of the baseline's girders, or a TOML file."""
    if str(line).isdigit():
        return config.load(None, [f"guideway.girders={int(line)}"])
    return config.load(line)


def loop_cost(n_girders, fmus: dict, method: str, step: float, t_end: float | None):
    """(steps, CPU seconds of the loop, simulated seconds) of one run."""
    cfg = line_config(n_girders)
    sc = scenario.build(cfg)
    t1 = sc.t_end if t_end is None else min(t_end, sc.t_end)
    system = CosimSystem(sc, fmus)
    try:
        m = make_master(method, system, step, **method_options(method, cfg["cosim"]))
        c0 = time.process_time()
        res = m.run(t1)
        cpu = time.process_time() - c0
    finally:
        system.terminate()
    if res.status != "ok":
        raise SystemExit(f"{n_girders} girders: {res.status}: {res.message}")
    return m.n_steps, cpu, t1


def lockstep(lines, fmus, method, step, t_end, chunk):
    """Per-step CPU times [us] of every line, chunk by chunk, the lines stepped in turn."""
    import math

    from orchestrator.cosim.recorder import Recorder

    runs = []
    for n in lines:
        cfg = line_config(n)
        sc = scenario.build(cfg)
        system = CosimSystem(sc, fmus)
        m = make_master(method, system, step, **method_options(method, cfg["cosim"]))
        t1 = min(t_end, sc.t_end)
        k = int(math.floor(t1 / step + 1e-9))
        rec = Recorder(m.signals, k + 1, sc.girder.n_spans)
        m.initialize()
        rec.record(0.0)
        runs.append([n, system, m, rec, k, 0, []])
    try:
        while any(r[5] < r[4] for r in runs):
            for r in runs:
                n, system, m, rec, k, i, times = r
                j = min(k, i + chunk)
                if j == i:
                    continue
                c0 = time.process_time()
                for s in range(i + 1, j + 1):
                    m.try_step((s - 1) * step, step)
                    m.check_gaps(s * step)
                    rec.record(s * step)
                times.append(1e6 * (time.process_time() - c0) / (j - i))
                r[5] = j
    finally:
        for r in runs:
            r[1].terminate()
    return {r[0]: (r[4], r[6]) for r in runs}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--girders", default="1,6,20,200,500")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--t-end", type=float, default=10.0)
    ap.add_argument("--method", default="gauss-seidel")
    ap.add_argument("--step", type=float, default=0.004)
    ap.add_argument("--fmus", default="build/fmus")
    ap.add_argument("--chunk", type=int, default=25)
    ap.add_argument("--whole", action="store_true")
    ap.add_argument("--full", default="",
                    help="also run the whole line of this many girders (or this configuration) "
                         "once (in a subprocess)")
    ap.add_argument("--one", default="", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    fmus = fmu_paths(Path(a.fmus), names=("vehicle", "guideway", "controller"))
    if a.one:
        (n, times), = lockstep([a.one], fmus, a.method, a.step, 1e9, a.chunk).values()
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        k = len(times)
        # the chunks from 4 s (the train on the first girders) to 10 s, and the last tenth
        # of the run (every girder but the last few behind the train, vibrating)
        c0, c1 = int(4.0 / (a.step * a.chunk)), int(10.0 / (a.step * a.chunk))
        early = statistics.median(times[c0:c1])
        late = statistics.median(times[k - k // 10:])
        print(f"whole line of {a.one} (girders): {n} steps, {sum(times) * a.chunk * 1e-6:.1f} s "
              f"CPU, median us per step {statistics.median(times):.0f} (4-10 s: {early:.0f}, the "
              f"last tenth: {late:.0f}), peak memory {rss:.0f} MB")
        return 0
    lines = [s.strip() for s in a.girders.split(",")]
    print(os.popen("uptime").read().strip())
    cost = {n: [] for n in lines}
    steps = {}
    for r in range(a.repeat):
        if a.whole:
            for n in lines:
                k, cpu, _ = loop_cost(n, fmus, a.method, a.step, a.t_end)
                steps[n] = k
                cost[n].append(1e6 * cpu / k)
        else:
            for n, (k, times) in lockstep(lines, fmus, a.method, a.step, a.t_end,
                                          a.chunk).items():
                steps[n] = k
                cost[n] += times
    base = statistics.median(cost[lines[0]])
    how = "whole runs in turn" if a.whole else f"in lock step, chunks of {a.chunk} steps"
    print(f"{a.method} {1e3 * a.step:g} ms, {a.t_end:g} s simulated, {a.repeat} runs, {how}")
    print("| girders | steps | us/step min | us/step median | median / first |")
    print("|---|---|---|---|---|")
    for n in lines:
        med = statistics.median(cost[n])
        print(f"| {n} | {steps[n]} | {min(cost[n]):.0f} | {med:.0f} | {med / base:.2f} |")
    print(os.popen("uptime").read().strip())
    if a.full:
        out = subprocess.run([sys.executable, __file__, "--one", str(a.full), "--fmus", a.fmus,
                              "--method", a.method, "--step", str(a.step)],
                             capture_output=True, text=True)
        print(out.stdout.strip() or out.stderr.strip())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
