"""Cost of the components, the slave glue and the host's transfers, per step (not a test).

CPU time (``time.process_time``: what a shared machine's other processes take is not
counted), best of ``--repeat`` rounds, in microseconds:

- ``component``: one component in process, ``set_inputs`` (all) + ``do_step`` (4 ms) +
  ``output_vector``; its ``get_state`` and ``set_state``;
- ``adapter``: the slave glue (:class:`maglev.components.fmi.FmuAdapter`) around it, with the
  value-reference lists pythonfmu passes (the master's transfer vectors): ``set_many`` +
  ``do_step`` + ``get_many``; ``get_state`` and ``set_state``;
- ``fmu``: each FMU of the baseline through fmpy and the host's port groups
  (:mod:`orchestrator.cosim.instances`), pythonfmu's dispatch included: set + ``fmi2DoStep`` + get,
  ``fmi2GetFMUstate`` + ``fmi2FreeFMUstate``, ``fmi2SetFMUstate``;
- ``guideway input group``: the guideway set with only the 3 n_cars used ports against all
  36 inputs (``orchestrator.cosim.system``), + step + get.

Usage: ``python benchmarks/transfers.py [--fmus build/fmus] [--repeat 7]``; run it on the
trees to compare, interleaved, and compare the minima.
"""

from __future__ import annotations

import argparse
import os
import time

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

H = 0.004


def best(f, n, repeat):
    """Least CPU time per call of ``f`` [us] over ``repeat`` rounds of ``n`` calls."""
    out = []
    for _ in range(repeat):
        t0 = time.process_time()
        for _ in range(n):
            f()
        out.append((time.process_time() - t0) / n * 1e6)
    return min(out)


def components(repeat):
    from maglev.components import ControllerComponent, PIDControllerComponent, VehicleComponent
    from maglev.components.fmi import FmuAdapter
    from orchestrator.cosim.connections import CAR, CTRL, layout

    rows = []
    for name, cls in (("vehicle", VehicleComponent), ("lqg", ControllerComponent),
                      ("pid", PIDControllerComponent)):
        c = cls({})
        u = c.u_set.copy()
        t = [0.0]

        def step(c=c, u=u, t=t):
            c.set_inputs(u)
            c.do_step(t[0], H)
            t[0] += H
            c.output_vector()
        s = c.get_state()
        rows.append((f"component {name}: set + step + outputs", best(step, 2000, repeat)))
        rows.append((f"component {name}: get_state / set_state",
                     (best(c.get_state, 2000, repeat), best(lambda: c.set_state(s), 2000, repeat))))
    for name, cls, role in (("vehicle", VehicleComponent, CAR), ("lqg", ControllerComponent, CTRL)):
        a = FmuAdapter(cls)
        a.initialize()
        vin = [a.index[n] for n in layout(role, "in").names]
        vout = [a.index[n] for n in layout(role, "out").names if n in a.index]
        vals = [a.get(v) for v in vin]
        t = [0.0]

        def glue(a=a, vin=vin, vout=vout, vals=vals, t=t):
            a.set_many(list(vin), vals)         # pythonfmu builds new lists at every call
            a.do_step(t[0], H)
            t[0] += H
            a.get_many(list(vout))
        s = a.get_state()
        rows.append((f"adapter {name}: set_many + do_step + get_many", best(glue, 2000, repeat)))
        rows.append((f"adapter {name}: get_state / set_state",
                     (best(a.get_state, 2000, repeat), best(lambda: a.set_state(s), 2000, repeat))))
    return rows


def fmus(folder, repeat):
    from maglev import config, scenario
    from orchestrator.fmu.build import fmu_paths
    from orchestrator.cosim.master import make_master
    from orchestrator.cosim.system import CosimSystem

    sc = scenario.build(config.load(None, []))
    S = CosimSystem(sc, fmu_paths(folder))
    rows = []
    try:
        m = make_master("gauss-seidel", S, H)
        m.initialize()
        for name, inst, gi, go, u in (("guideway", S.guideway, S.gw_in, S.gw_out, m._gw_u.copy()),
                                      ("car", S.cars[0], S.car_in[0], S.car_out[0], None),
                                      ("controller", S.ctrls[0], S.ctrl_in[0], S.ctrl_out[0], None)):
            u = gi.get() if u is None else u
            t = [inst.t]

            def step(inst=inst, gi=gi, go=go, u=u, t=t):
                gi.set(u)
                inst.do_step(t[0], H)
                t[0] += H
                go.get()

            def save(inst=inst):
                inst.free_state(inst.get_state())
            s = inst.get_state()
            rows.append((f"fmu {name}: set + fmi2DoStep + get", best(step, 600, repeat)))
            rows.append((f"fmu {name}: get+free state / set state",
                         (best(save, 600, repeat), best(lambda: inst.set_state(s), 600, repeat))))
            inst.free_state(s)
        partial = S.guideway.port_group(S.layouts["gw_in"].names)
        u = m._gw_u.copy()
        t = [S.guideway.t]
        for label, g in (("used ports only", partial), ("all 36 inputs", S.gw_in)):
            def gstep(g=g):
                g.set(u)
                S.guideway.do_step(t[0], H)
                t[0] += H
                S.gw_out.get()
            rows.append((f"guideway input group, {label}: set + step + get", best(gstep, 600, repeat)))
    finally:
        S.terminate()
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmus", default="build/fmus")
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    for label, v in components(args.repeat) + fmus(args.fmus, args.repeat):
        shown = " / ".join(f"{x:7.2f}" for x in v) if isinstance(v, tuple) else f"{v:7.2f}"
        print(f"{label:60s} {shown} us")


if __name__ == "__main__":
    main()
