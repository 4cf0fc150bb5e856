"""Acceptance matrix of the error-controlled co-simulation (not a test: it prints a table).

Every case is co-simulated with the FMUs at the defaults of ``run`` (no ``--step``: the
``loop`` method, error-controlled at its own tolerances) and compared with the monolithic
reference (:func:`maglev.reference.solve_reference`; for the foreign PD controller the same
PD law as a :class:`~maglev.control.lqg.LinearController`). Bounds: max-gap error < 0.5 %, DMF
error < 0.2 %, the same contact outcome as the reference. The references take 30-300 s each,
so every one is solved once and cached (pickled RunResult) under ``--cache``.

Usage: ``python benchmarks/acceptance.py [--cache results/acceptance] [--cases a,b]
[--refs-only] [--fmus build/fmus] [--pd-fmu PDController.fmu]``
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import time
from pathlib import Path

# one BLAS thread: every matrix is small and threads spin-wait on a busy machine
# (docs/orchestrator.md, "BLAS threads"); set before numpy is imported
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np

from maglev import config, scenario
from maglev.control.lqg import LinearController
from maglev.metrics import dmf, max_gap

#: name -> (--set overrides, controller: "own" or "pd" (the foreign PD of tests/foreign))
CASES = {
    "baseline": ((), "own"),
    "robust": (("controller.preset=robust",), "own"),
    "2-span": (("guideway.girders=2", "guideway.spans_per_girder=2"), "own"),
    "3-span": (("guideway.girders=2", "guideway.spans_per_girder=3"), "own"),
    "DR 500": (("guideway.deflection_ratio=500",), "own"),
    "DR 3000": (("guideway.deflection_ratio=3000",), "own"),
    "20 km/h": (("train.speed_kmh=20",), "own"),
    "120 km/h": (("train.speed_kmh=120",), "own"),
    "rigid": (("guideway.rigid=true",), "own"),
    "empty": (("train.load=empty",), "own"),
    "full": (("train.load=full",), "own"),
    "1 car": (("train.cars=1",), "own"),
    "4 cars": (("train.cars=4",), "own"),
    "foreign PD": ((), "pd"),
    "nonlinear": (("vehicle.magnet=nonlinear",), "own"),
    "PD no state": ((), "pd-stateless"),
    "150 km/h": (("train.speed_kmh=150",), "own"),
    "3 cars 3-span": (("train.cars=3", "guideway.girders=2", "guideway.spans_per_girder=3"), "own"),
}


def pd_law(kp=3400.0, kd=32.0, kc=3000.0, R=12.8) -> LinearController:
    """The foreign PD FMU's law (``tests/foreign/pd_controller_fmu.py``) for the reference:
    dv = (R + kc)(kp dz + kd dz') - kc di, no state."""
    eye = np.eye(3)
    return LinearController(Ac=np.zeros((0, 0)), Bc=np.zeros((0, 9)), Cc=np.zeros((3, 0)),
                            Dc=np.hstack([(R + kc) * kp * eye, (R + kc) * kd * eye, -kc * eye]))


def case_scenario(name, extra=()):
    sets, _ = CASES[name]
    return scenario.build(config.load(None, list(sets) + list(extra)))


def reference(name, cache: Path):
    """The case's monolithic reference, solved once and kept in ``cache``."""
    from maglev.reference import solve_reference

    # the stateless PD is the same law as the PD: one reference
    key = "foreign PD" if CASES[name][1].startswith("pd") else name
    f = cache / (key.replace(" ", "_").replace("/", "") + ".pkl")
    if f.is_file():
        return pickle.loads(f.read_bytes())
    sc = case_scenario(name)
    t0 = time.perf_counter()
    ref = solve_reference(sc, pd_law() if CASES[name][1].startswith("pd") else None)
    ref.info["reference_wall_s"] = time.perf_counter() - t0
    cache.mkdir(parents=True, exist_ok=True)
    tmp = f.with_suffix(".tmp")
    tmp.write_bytes(pickle.dumps(ref))
    tmp.replace(f)
    return ref


def build_pd_fmu(out: Path, state: bool = True) -> Path:
    """The foreign PD controller FMU of the tests, built with plain pythonfmu (``state``:
    with fmi2GetFMUstate / fmi2SetFMUstate, ``--handle-state``; without: pythonfmu's
    default, ``canGetAndSetFMUstate = false``)."""
    from pythonfmu.builder import FmuBuilder

    script = Path(__file__).resolve().parents[1] / "tests" / "foreign" / "pd_controller_fmu.py"
    out = out / ("state" if state else "stateless")
    out.mkdir(parents=True, exist_ok=True)
    return Path(FmuBuilder.build_FMU(script, dest=out / "PDController.fmu",
                                     needsExecutionTool=False, canGetAndSetFMUstate=state))


def compare(sc, res, ref) -> dict:
    """Max-gap and DMF errors [-] of ``res`` against ``ref`` (each over its own samples)."""
    e = {"max_gap_mm": 1e3 * max_gap(sc, res), "max_gap_ref_mm": 1e3 * max_gap(sc, ref),
         "status": res.status, "ref_status": ref.status, "message": res.message}
    e["max_gap_err"] = e["max_gap_mm"] / e["max_gap_ref_mm"] - 1.0
    if not sc.line.rigid:
        e["dmf"], e["dmf_ref"] = float(dmf(sc, res).max()), float(dmf(sc, ref).max())
        e["dmf_err"] = e["dmf"] / e["dmf_ref"] - 1.0
    return e


def _contact(message):
    """(car, magnet, t [s]) of a "car K magnet J touched the rail at t = T s" message."""
    import re
    m = re.search(r"car (\d+) magnet (\d+) touched the rail at t = ([0-9.]+) s", message or "")
    return (int(m.group(1)), int(m.group(2)), float(m.group(3))) if m else None


def meets_bounds(e, sample_s=0.001) -> bool:
    """The acceptance bounds: the same outcome as the reference; for a run that ends in
    contact the same magnet within one reference sample of the same time, else max-gap
    error < 0.5 % and DMF error < 0.2 %."""
    if e["status"] != e["ref_status"]:
        return False
    if e["ref_status"] != "ok":
        a, b = _contact(e["message"]), _contact(e.get("ref_message"))
        return bool(a and b and a[:2] == b[:2] and abs(a[2] - b[2]) <= sample_s + 1e-4)
    return abs(e["max_gap_err"]) < 0.005 and abs(e.get("dmf_err", 0.0)) < 0.002


def run_case(name, cache, fmus, pd_fmu, sets=(), **kw):
    """One case at the defaults of ``run`` (and ``sets``); ``pd_fmu``: {"pd": FMU with state
    support, "pd-stateless": without}."""
    from orchestrator.cosim.run import cosimulate

    sc = case_scenario(name, sets)
    ref = reference(name, cache)
    ctrl = pd_fmu.get(CASES[name][1])
    res, m, _ = cosimulate(sc, fmus=fmus, controller_fmu=ctrl, **kw)
    e = compare(sc, res, ref)
    e.update(name=name, ref_message=ref.message, wall_s=res.info["wall_time_s"], n_steps=res.info["n_steps"],
             rejected=res.info.get("rejected_steps", 0), t_end=float(sc.t_end),
             ref_wall_s=ref.info.get("reference_wall_s"))
    return e


def main(argv=None) -> int:
    from orchestrator.fmu.build import fmu_paths

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", default="results/acceptance")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--refs-only", action="store_true")
    ap.add_argument("--fmus", default="build/fmus")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an override for every case's co-simulation (not its reference), "
                         "e.g. cosim.method=controlled for the previous default")
    args = ap.parse_args(argv)
    cache = Path(args.cache)
    names = [n.strip() for n in args.cases.split(",") if n.strip()]
    if args.refs_only:
        for n in names:
            t0 = time.perf_counter()
            ref = reference(n, cache)
            print(f"{n}: reference {ref.status}, {time.perf_counter() - t0:.1f} s", flush=True)
        return 0
    fmus = fmu_paths(args.fmus)
    pd = {"pd": build_pd_fmu(cache / "pd"), "pd-stateless": build_pd_fmu(cache / "pd", False)}
    print("| case | max gap [mm] (ref) | max-gap error | DMF (ref) | DMF error | steps (rejected) "
          "| stepping [s] | sim [s] |")
    print("|---|---|---|---|---|---|---|---|")
    ok = True
    for n in names:
        e = run_case(n, cache, fmus, pd, args.set)
        good = meets_bounds(e)
        ok &= good
        dm = (f"{e['dmf']:.4f} ({e['dmf_ref']:.4f}) | {100 * e['dmf_err']:+.3f} %"
              if "dmf" in e else "- | -")
        print(f"| {n} | {e['max_gap_mm']:.3f} ({e['max_gap_ref_mm']:.3f}) | "
              f"{100 * e['max_gap_err']:+.3f} % | {dm} | {e['n_steps']} ({e['rejected']}) | "
              f"{e['wall_s']:.2f} | {e['t_end']:.2f} |" + ("" if good else " FAIL"), flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    import os
    rc = main()
    sys.stdout.flush()
    os._exit(rc)            # pythonfmu 0.7's teardown (tests/conftest.py)
