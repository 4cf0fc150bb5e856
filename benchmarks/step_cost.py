"""What one step of a co-simulation costs, part by part (not a test: it prints figures).

The baseline at the default method (``loop``; ``--method`` for another, ``--step`` for a fixed
step), stepped ``--repeat`` times three ways, interleaved, and timed in CPU time of this thread
(``time.thread_time``, which pythonfmu's calls run in: what a shared machine's other processes
take is not counted, so the figures hold under load):

- ``fmu``: the FMUs through fmpy, as ``run`` steps them (in this process, not supervised);
- ``fmu, calls timed``: the same with every FMI call timed (``time.thread_time`` around it;
  its own cost, measured on an empty call, is taken off);
- ``in process``: the same components without FMI (:class:`~orchestrator.instances.ComponentInstance`),
  with every component call timed the same way.

From them, per accepted step [us]: the whole loop; the FMI calls (pythonfmu's dispatch, the
slave glue, the components' numpy work inside them); the components alone (in process); the
FMI layer (the calls minus the components); the master and the execution (the rest), and the
calls per step by FMI function. Prints min and median over the repeats and ``uptime``.

Usage: ``python benchmarks/step_cost.py [--fmus build/fmus] [--repeat 5] [--method NAME]
[--step H] [--set KEY=VALUE ...]``
"""

from __future__ import annotations

import argparse
import collections
import os
import statistics
import subprocess
import time

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

from maglev import config, scenario                      # noqa: E402
from orchestrator.cosim import instances                       # noqa: E402
from orchestrator.fmu.build import fmu_paths                  # noqa: E402
from orchestrator.cosim.execution import Execution              # noqa: E402
from orchestrator.cosim.run import cosimulate                   # noqa: E402

_FUNCS = ("port_group", "do_step", "get_state", "set_state", "free_state")


class Timed:
    """Wrap the calls of ``cls`` (FMUInstance or ComponentInstance) to sum their wall time and
    count them by function; ``remove()`` restores the class."""

    def __init__(self, cls):
        self.cls, self.t, self.n = cls, 0.0, collections.Counter()
        self.saved = {n: getattr(cls, n) for n in _FUNCS}
        pc, acc = time.thread_time, self

        def timed(f, name):
            def w(*a):
                t0 = pc()
                r = f(*a)
                acc.t += pc() - t0
                acc.n[name] += 1
                return r
            return w

        orig_pg = self.saved["port_group"]

        def port_group(inst, names):
            g = orig_pg(inst, names)
            if g.n:
                g.set, g.get = timed(g._set, "set"), timed(g._get, "get")
                g.read = timed(g._read, "get")      # the unchecked read (PortGroup.read)
            return g
        cls.port_group = port_group
        for name in _FUNCS[1:]:
            f = self.saved[name]
            setattr(cls, name, (lambda f, name: lambda inst, *a: timed(f, name)(inst, *a))(f, name))

    def remove(self):
        for n, f in self.saved.items():
            setattr(self.cls, n, f)


def wrapper_cost(n=20000) -> float:
    """The timing wrapper's own CPU time per call [s] (an empty call, timed the same way)."""
    pc, acc = time.thread_time, [0.0]

    def f():
        return None

    def w():
        t0 = pc()
        r = f()
        acc[0] += pc() - t0
        return r
    t0 = time.thread_time()
    for _ in range(n):
        w()
    t1 = time.thread_time()
    for _ in range(n):
        f()
    return max((t1 - t0) - (time.thread_time() - t1), 0.0) / n


def one(sc, fmus, method, step, mode):
    """CPU seconds of the stepping loop, its wall seconds, steps, timed seconds and call counts
    of one run."""
    timer = None
    if mode == "fmu-timed":
        timer = Timed(instances.FMUInstance)
    elif mode == "in-process":
        timer = Timed(instances.ComponentInstance)
    cpu = [0.0]
    saved = {n: getattr(Execution, n) for n in ("_run_fixed", "_run_variable")}

    def loop_timed(f):
        def w(self, *a):
            t0 = time.thread_time()
            try:
                return f(self, *a)
            finally:
                cpu[0] += time.thread_time() - t0
        return w
    for n, f in saved.items():
        setattr(Execution, n, loop_timed(f))
    try:
        res, m, _ = cosimulate(sc, fmus=fmus, method=method, step=step,
                               in_process=(mode == "in-process"))
    finally:
        for n, f in saved.items():
            setattr(Execution, n, f)
        if timer is not None:
            timer.remove()
    info = res.info
    return dict(cpu=cpu[0], wall=info["wall_time_s"], steps=m.n_steps,
                timed=timer.t if timer else 0.0, counts=dict(timer.n) if timer else {},
                calls=info["fmu_calls"], status=res.status)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmus", default="build/fmus")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--method", default=None)
    ap.add_argument("--step", type=float, default=None)
    ap.add_argument("--set", action="append", default=[])
    args = ap.parse_args()
    sc = scenario.build(config.load(None, args.set))
    fmus = fmu_paths(args.fmus)
    print(subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    one(sc, fmus, args.method, args.step, "fmu")            # the pilot's cache, warm-up
    w = wrapper_cost()
    runs = collections.defaultdict(list)
    for _ in range(args.repeat):
        for mode in ("fmu", "fmu-timed", "in-process"):
            runs[mode].append(one(sc, fmus, args.method, args.step, mode))
    print(subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    n = runs["fmu"][0]["steps"]
    steps = {r["steps"] for rs in runs.values() for r in rs}
    us = 1e6 / n
    wall = [us * r["wall"] for r in runs["fmu"]]
    loop = [us * r["cpu"] for r in runs["fmu"]]
    calls = [us * (r["timed"] - w * sum(r["counts"].values())) for r in runs["fmu-timed"]]
    loop_t = [us * r["cpu"] for r in runs["fmu-timed"]]
    comp = [us * (r["timed"] - w * sum(r["counts"].values())) for r in runs["in-process"]]
    loop_ip = [us * r["cpu"] for r in runs["in-process"]]

    def mm(xs):
        return f"{min(xs):7.0f} {statistics.median(xs):7.0f}"

    print(f"{n} accepted steps per run (every run: {sorted(steps)}); timing wrapper "
          f"{1e6 * w:.2f} us a call, taken off; CPU us per accepted step, min and median of "
          f"{args.repeat} runs")
    print(f"{'part':62s} {'min':>7s} {'median':>7s}")
    print(f"{'whole loop, FMUs (wall, for reference)':62s} {mm(wall)}")
    print(f"{'whole loop, FMUs':62s} {mm(loop)}")
    print(f"{'  the FMI calls (timed run)':62s} {mm(calls)}")
    print(f"{'  master + execution + recorder (timed run: loop - calls)':62s} "
          f"{mm([a - b - w * sum(r['counts'].values()) * us for a, b, r in zip(loop_t, calls, runs['fmu-timed'])])}")
    print(f"{'whole loop, components in process (no FMI)':62s} {mm(loop_ip)}")
    print(f"{'  the components (set, step, outputs, state)':62s} {mm(comp)}")
    print(f"{'  master + execution + recorder (in process)':62s} "
          f"{mm([a - b - w * sum(r['counts'].values()) * us for a, b, r in zip(loop_ip, comp, runs['in-process'])])}")
    print(f"{'FMI layer (FMI calls - components: pythonfmu, slave glue, ctypes)':62s} "
          f"{mm([a - b for a, b in zip(calls, comp)])}")
    c = runs["fmu-timed"][0]["counts"]
    print("FMI calls per step: " + ", ".join(f"{k} {v / n:.1f}" for k, v in sorted(c.items()))
          + f" (total {sum(c.values()) / n:.1f})")


if __name__ == "__main__":
    main()
    os._exit(0)             # pythonfmu 0.7's teardown (tests/conftest.py)
