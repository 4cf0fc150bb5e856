"""Cost of ``orchestrator.simulate(step_finished=...)`` (not a test: it prints figures).

- the round trip of :func:`orchestrator.cosim.isolation.ask` alone: a supervised child that
  asks 5000 times with the baseline's step values (2 cars: 6 magnets, 6 spans), the
  parent answering; us per step, min and median of 3;
- the same inside a step's work: a child that computes 600 us per step (a busy loop, the
  baseline's stepping on an idle machine), 1500 steps, without and with the ask after each,
  4 rounds interleaved: the difference is the relay's cost in a run, without the FMUs'
  noise;
- the baseline run (2 cars, six girders, the default ``loop`` method) without a callback and
  with one that collects the times, ``--repeat`` rounds interleaved: the stepping's us per
  step (``stepping_wall_time_s / n_steps``) and the whole call's wall time, min and median.

Usage: ``python benchmarks/step_finished.py [--fmus build/fmus] [--repeat 6]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")      # every matrix is small (docs/orchestrator.md)


def round_trip(n: int = 5000, rounds: int = 3) -> list[float]:
    """Seconds per ask of a child asking ``n`` times, ``rounds`` times."""
    from types import MappingProxyType

    import numpy as np

    from orchestrator.cosim import isolation
    from orchestrator.cosim.recorder import pack_step, unpack_step

    values = MappingProxyType({k: np.zeros(6) for k in ("airgap", "current", "midspan")})

    def child():
        t0 = time.perf_counter()
        for i in range(n):
            isolation.ask(pack_step(i * 1e-3, values))
        return (time.perf_counter() - t0) / n

    def answer(msg):
        unpack_step(msg)
        return b"\x01"
    return [isolation.call(child, timeout_s=60, on_message=answer) for _ in range(rounds)]


def busy_steps(ask: bool, n: int = 1500, work_s: float = 600e-6) -> float:
    """Seconds per step of a child computing ``work_s`` per step (and asking after each)."""
    from types import MappingProxyType

    import numpy as np

    from orchestrator.cosim import isolation
    from orchestrator.cosim.recorder import pack_step, unpack_step

    values = MappingProxyType({k: np.zeros(6) for k in ("airgap", "current", "midspan")})

    def child():
        t0 = time.perf_counter()
        for i in range(n):
            end = time.perf_counter() + work_s
            while time.perf_counter() < end:
                pass
            if ask:
                isolation.ask(pack_step(i * 1e-3, values))
        return (time.perf_counter() - t0) / n

    def answer(msg):
        unpack_step(msg)
        return b"\x01"
    return isolation.call(child, timeout_s=60, on_message=answer if ask else None)


def main(argv=None) -> None:
    import orchestrator

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--fmus", default="build/fmus")
    p.add_argument("--repeat", type=int, default=6)
    a = p.parse_args(argv)
    rt = [1e6 * x for x in round_trip()]
    print(f"ask round trip: {min(rt):.1f} us min, {statistics.median(rt):.1f} us median")
    busy = {False: [], True: []}
    for _ in range(4):
        for ask in busy:
            busy[ask].append(1e6 * busy_steps(ask))
    for ask, v in busy.items():
        print(f"600 us steps {'with' if ask else 'without'} the ask: {min(v):.0f} us min, "
              f"{statistics.median(v):.0f} us median")
    runs = {"without": [], "with": []}
    for _ in range(a.repeat):
        for kind in runs:
            seen = []
            o = orchestrator.simulate(fmus=a.fmus, step_finished=(
                None if kind == "without" else lambda t, v: seen.append(t)))
            s = o.summary
            runs[kind].append((1e6 * s["stepping_wall_time_s"] / s["n_steps"],
                               s["wall_time_s"], s["n_steps"]))
    for kind, r in runs.items():
        per, wall = [x[0] for x in r], [x[1] for x in r]
        print(f"{kind:7s} a callback, {r[0][2]} steps: stepping {min(per):.0f} us/step min, "
              f"{statistics.median(per):.0f} median; wall {min(wall):.2f} s min, "
              f"{statistics.median(wall):.2f} s median")


if __name__ == "__main__":
    main()
