"""Which step bound of the ``loop`` method costs what (issue 18; not a test: it prints a table).

The loop method's largest step is the least of three bounds (docs/orchestrator.md, "The loop
method"): the roughness's (``LoopCoupled.WAVELENGTH_STEPS``), the girders'
(``LoopCoupled.GIRDER_STEPS`` steps per period of the slowest girder mode) and the loop
pilot's (``cosim.loop_rtol``, 0: off). Every case of the acceptance matrix
(``benchmarks/acceptance.py``, its cached references) is run at the defaults of ``run`` with
``GIRDER_STEPS`` and ``loop_rtol`` set as given (``--fixed H``: the loop method held at step
H, no pilot), and the table gives its steps, its max-gap and DMF errors against the
monolithic reference, the worst girder's DMF error and, as ``sampling``, the DMF error of the
reference's own midspan deflection sampled at the run's step ends (linear between the
reference's 1 ms samples): the part of the DMF error that is the sampling of the midspan
peak, not the coupling (the co-simulation records the midspan at its step ends only, and
``maglev.metrics.dmf`` takes the largest sample); ``between`` is the DMF error (the worst
girder's in parentheses) with the peak of run and reference alike found between the samples
(:func:`peak_between`).

Usage: ``python benchmarks/bounds.py [--cases baseline,2-span] [--girder-steps 30,20,15]
[--loop-rtol 0.002,0.004,0.008,0] [--fixed 0.008,0.004] [--set cosim.rtol=0.2 ...]
[--cache results/acceptance] [--fmus build/fmus]``; the case ``24x12.5`` is the 24 girders of 12.5 m of
``tests/test_line.py`` (f_1 = 9.0 Hz), beside the matrix's.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

# one BLAS thread (docs/orchestrator.md, "BLAS threads"); set before numpy is imported
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import acceptance as A  # noqa: E402

#: the short, stiff girders named in the girder bound's comment (tests/test_line.py)
A.CASES.setdefault("24x12.5", (("guideway.girders=24", "guideway.span_m=12.5", "train.cars=1",
                                "guideway.lead_in_m=20"), "own"))


def _floats(text):
    return [float(x) for x in text.split(",") if x.strip()]


def sampled_dmf(sc, ref, t):
    """The DMF of every girder from the reference's midspan deflection at the times ``t`` [s]."""
    mid = np.column_stack([np.interp(t, ref.time, ref.midspan[:, j])
                           for j in range(ref.midspan.shape[1])])
    per_span = np.abs(mid).max(axis=0) / sc.static_envelope()
    return np.maximum.reduceat(per_span, sc.line.span_offsets[:-1])


def peak_between(t, y):
    """Largest ``|y|`` of every column [same unit], the peak found between the samples: the
    parabola through the largest sample and its two neighbours (times ``t`` [s]), where it
    has a maximum."""
    a = np.abs(y)
    out = a.max(axis=0)
    for j, k in enumerate(a.argmax(axis=0)):
        if 0 < k < len(t) - 1:
            c = np.polyfit(t[k - 1:k + 2] - t[k], a[k - 1:k + 2, j], 2)
            if c[0] < 0.0:
                out[j] = max(out[j], c[2] - c[1] ** 2 / (4.0 * c[0]))
    return out


def _dmf_between(sc, res):
    per_span = peak_between(res.time, res.midspan) / sc.static_envelope()
    return np.maximum.reduceat(per_span, sc.line.span_offsets[:-1])


def run(name, gs, loop_rtol, h, *, cache, fmus, pd, extra=()):
    """One case with ``GIRDER_STEPS = gs``, ``cosim.loop_rtol = loop_rtol`` (or held at step
    ``h`` [s] without the pilot); a dict of its figures."""
    from maglev.metrics import dmf, max_gap
    from orchestrator.cosim.master import LoopCoupled
    from orchestrator.cosim.run import cosimulate

    sets = list(extra) + [f"cosim.loop_rtol={loop_rtol}"]
    if h:
        sets = list(extra) + [f"cosim.min_step_s={h}", f"cosim.max_step_s={h}",
                              "cosim.loop_rtol=0"]
    saved = LoopCoupled.GIRDER_STEPS
    LoopCoupled.GIRDER_STEPS = gs
    try:
        sc = A.case_scenario(name, sets)
        ref = A.reference(name, cache)
        res, m, _ = cosimulate(sc, fmus=fmus, controller_fmu=pd.get(A.CASES[name][1]))
        girder_step = LoopCoupled.girder_step_bound(sc)
    finally:
        LoopCoupled.GIRDER_STEPS = saved
    lb = res.info.get("loop_bound")
    row = dict(case=name, gs=gs, loop_rtol=0.0 if h else loop_rtol, fixed=h,
               steps=m.n_steps, rejected=m.n_rejected, status=res.status,
               gap_err=max_gap(sc, res) / max_gap(sc, ref) - 1.0,
               girder_ms=1e3 * girder_step, pilot_ms=1e3 * lb.step_s if lb and lb.step_s else None,
               wall_s=res.info["wall_time_s"])
    if not sc.line.rigid and res.status == "ok":
        d_res, d_ref = dmf(sc, res), dmf(sc, ref)
        d_smp = sampled_dmf(sc, ref, res.time)
        b_res, b_ref = _dmf_between(sc, res), _dmf_between(sc, ref)
        row.update(dmf_err=d_res.max() / d_ref.max() - 1.0,
                   dmf_worst=float(np.abs(d_res / d_ref - 1.0).max()),
                   sampling=d_smp.max() / d_ref.max() - 1.0,
                   between=b_res.max() / b_ref.max() - 1.0,
                   between_worst=float(np.abs(b_res / b_ref - 1.0).max()))
    return row


def main(argv=None) -> int:
    from orchestrator.fmu.build import fmu_paths

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="baseline,2-span,3-span,3 cars 3-span,1 car,20 km/h,"
                                       "DR 3000,24x12.5")
    ap.add_argument("--girder-steps", default="30,20,15")
    ap.add_argument("--loop-rtol", default="0.002,0.004,0.008,0")
    ap.add_argument("--fixed", default="", help="steps H [s] to hold the loop method at "
                                                "(no pilot), instead of the loop-rtol sweep")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an override for every run (not its reference), e.g. cosim.rtol=0.2")
    ap.add_argument("--cache", default="results/acceptance")
    ap.add_argument("--fmus", default="build/fmus")
    args = ap.parse_args(argv)
    cache = Path(args.cache)
    fmus = fmu_paths(args.fmus)
    pd = {"pd": A.build_pd_fmu(cache / "pd"), "pd-stateless": A.build_pd_fmu(cache / "pd", False)}
    fixed = _floats(args.fixed)
    print("| case | GIRDER_STEPS | loop_rtol (fixed h) | girder / pilot bound [ms] | steps "
          "(rejected) | max-gap error | DMF error | worst girder | sampling | between | stepping [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in [n.strip() for n in args.cases.split(",") if n.strip()]:
        for gs in _floats(args.girder_steps):
            for lr, h in ([(0.0, h) for h in fixed] or
                          [(lr, None) for lr in _floats(args.loop_rtol)]):
                e = run(name, gs, lr, h, cache=cache, fmus=fmus, pd=pd, extra=args.set)
                pilot = f"{e['pilot_ms']:.2f}" if e["pilot_ms"] else "-"
                d = (f"{100 * e['dmf_err']:+.3f} % | {100 * e['dmf_worst']:.3f} % | "
                     f"{100 * e['sampling']:+.3f} % | {100 * e['between']:+.3f} % "
                     f"({100 * e['between_worst']:.3f} %)") if "dmf_err" in e else "- | - | - | -"
                lab = f"({1e3 * h:g} ms)" if h else (f"{lr:g}" if lr else "off")
                print(f"| {name} | {gs:g} | {lab} | {e['girder_ms']:.2f} / {pilot} | "
                      f"{e['steps']} ({e['rejected']}) | {100 * e['gap_err']:+.3f} % | {d} | "
                      f"{e['wall_s']:.2f} |" + ("" if e["status"] == "ok" else f" {e['status']}"),
                      flush=True)
    return 0


if __name__ == "__main__":
    rc = main()
    sys.stdout.flush()
    os._exit(rc)            # pythonfmu 0.7's teardown (tests/conftest.py)
