"""Work-precision of the controlled method against fixed-step gauss-seidel (not a test).

For the baseline and the two-span case: max-gap error against the monolithic reference
(cached by ``benchmarks/acceptance.py``) versus the stepping loop's wall time, for
``controlled`` at several tolerances (atol, rtol = 10 atol, loop_rtol) and gauss-seidel at
several steps, with the FMUs. The controlled method's time is its stepping plus its loop pilot
(computed afresh for every run, not taken from the cache). Writes ``docs/figures/work_precision.png`` and prints a Markdown table.

Usage: ``python benchmarks/work_precision.py [--cache results/acceptance] [--fmus build/fmus]``
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

# one BLAS thread: every matrix is small and threads spin-wait on a busy machine
# (docs/orchestrator.md, "BLAS threads"); set before numpy is imported
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

sys.path.insert(0, str(Path(__file__).resolve().parent))

import acceptance  # noqa: E402

#: (atol, loop_rtol) of the controlled runs (rtol = 10 atol); the first is the default
TOLERANCES = ((3e-3, 0.004), (1e-3, 0.004), (1e-2, 0.01), (1e-2, 0.03))
STEPS = (0.0015, 0.002, 0.003, 0.004, 0.006)


def main(argv=None) -> int:
    from orchestrator.cosim import pilot
    from orchestrator.fmu.build import fmu_paths
    from orchestrator.cosim.run import cosimulate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", default="results/acceptance")
    ap.add_argument("--fmus", default="build/fmus")
    ap.add_argument("--out", default="docs/figures/work_precision.png")
    args = ap.parse_args(argv)
    cache = Path(args.cache)
    fmus = fmu_paths(args.fmus)
    rows = []
    print("| case | method | setting | steps | stepping [s] | pilot [s] | max-gap error | DMF error |")
    print("|---|---|---|---|---|---|---|---|")
    for name in ("baseline", "2-span"):
        ref = acceptance.reference(name, cache)
        runs = [("controlled", f"atol {a:g}, rtol {10 * a:g}, loop_rtol {lr:g}", (a, lr), None)
                for a, lr in TOLERANCES]
        runs += [("gauss-seidel", f"h = {1e3 * h:g} ms", None, h) for h in STEPS]
        for method, setting, tol, h in runs:
            sc = acceptance.case_scenario(name)
            if tol is not None:
                sc.config["cosim"].update(atol=tol[0], rtol=10 * tol[0], loop_rtol=tol[1])
            pilot._memo.clear()
            (Path(args.fmus) / pilot.CACHE).unlink(missing_ok=True)
            res, m, _ = cosimulate(sc, fmus=fmus, method=method, step=h)
            e = acceptance.compare(sc, res, ref)
            lb = res.info.get("loop_bound")
            pw = lb.wall_s if lb is not None else 0.0
            wall = res.info["wall_time_s"] + pw
            rows.append((name, method, setting, wall, abs(e["max_gap_err"])))
            print(f"| {name} | {method} | {setting} | {res.info['n_steps']} | "
                  f"{res.info['wall_time_s']:.2f} | {pw:.2f} | {100 * e['max_gap_err']:+.3f} % | "
                  f"{100 * e.get('dmf_err', 0.0):+.3f} % |", flush=True)
    from maglev.report import new_figure        # the object API: no pyplot, no global backend
    fig = new_figure(figsize=(6, 4.5))
    ax = fig.subplots()
    for name, ls in (("baseline", "-"), ("2-span", "--")):
        for method, mk in (("controlled", "o"), ("gauss-seidel", "s")):
            pts = sorted((w, err) for n, mt, _, w, err in rows if n == name and mt == method)
            if pts:
                ax.loglog([p[0] for p in pts], [100 * max(p[1], 1e-4) for p in pts], ls,
                          marker=mk, label=f"{name}, {method}")
    ax.axhline(1.0, color="0.6", lw=0.8)
    ax.set_xlabel("stepping (+ pilot) wall time [s] (baseline 9.9 s, 2-span 8.3 s simulated)")
    ax.set_ylabel("|max-gap error| [%]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    return 0


if __name__ == "__main__":
    rc = main()
    sys.stdout.flush()
    os._exit(rc)            # pythonfmu 0.7's teardown (tests/conftest.py)
