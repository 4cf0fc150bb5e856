"""Measure the four calibration targets (issue 10, item 5) for the defaults or a candidate.

    python benchmarks/calibrate.py [--patch maglev.MODULE.NAME=VALUE ...] [--set KEY=VALUE ...]
                                   [--quick] [--seeds N] [--engine cosim|reference]
                                   [--workers N] [--scheduler ADDRESS] [--out DIR]

Runs the cases of the ``calibrate`` study (orchestrator/studies/cases.py) on Dask with the study
machinery (:class:`orchestrator.studies.session.Session`, results per case on disk, a rerun reuses
them) and prints the targets of :mod:`orchestrator.studies.calibration` as a table.

Without ``--patch`` the cases are the ``calibrate`` study's at the defaults (the FMUs, as
``python -m orchestrator study calibrate`` runs them). A candidate is a set of module
constants of the physics, e.g. ``--patch maglev.roughness.FRA_WHITE_ABOVE=0.2 --patch
"maglev.control.lqg._VREF=(3000.0, 30.0)"`` (VALUE a Python literal): its cases run in process
(the plain-Python components, which are the FMUs' models; the FMUs carry their own copy of
``maglev`` and do not see the constants) on the workers, with the constants set for the case
and restored after it. ``--quick`` runs fewer cases (rigid track at 20, 60 and 120 km/h, the
DMF case at 40 km/h only) for a first look. ``--seeds N`` runs every case over the roughness
seeds 1..N (default ``[study] seeds``, 4) and judges the targets on the means
(:mod:`orchestrator.studies.calibration`);
``--engine reference`` runs the monolithic reference instead of the co-simulation (a
candidate's constants are set for it the same way): about 25 s of 2 cores per candidate and
seed, against 2-4 minutes of one core with the co-simulation (``--quick``: half). Not a test.
Example, a band of 1.25-120 m (the key ``maglev.roughness.WAVELENGTH_MAX_M``)::

    python benchmarks/calibrate.py --engine reference --seeds 4 --workers 2 \
        --patch maglev.roughness.WAVELENGTH_MAX_M=120.0 --set controller.softness=0.65
"""

from __future__ import annotations

import argparse
import ast
import hashlib
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from maglev.errors import MaglevError  # noqa: E402


def _patch(items) -> dict:
    out = {}
    for it in items:
        k, sep, v = it.partition("=")
        if not sep or not k.startswith("maglev."):
            raise SystemExit(f"--patch {it!r}: expected maglev.MODULE.NAME=VALUE")
        try:
            out[k.strip()] = ast.literal_eval(v.strip())
        except (ValueError, SyntaxError):
            raise SystemExit(f"--patch {it!r}: VALUE must be a Python literal") from None
    return out


def main() -> int:
    from orchestrator.studies import calibration, plan, store
    from orchestrator.studies import cases as S
    from orchestrator.studies.session import Session

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--patch", action="append", default=[], metavar="maglev.MODULE.NAME=VALUE")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--quick", action="store_true", help="fewer cases (a first look)")
    ap.add_argument("--seeds", type=int, help="roughness seeds 1..N (the targets on the means; "
                    "default [study] seeds, 4)")
    ap.add_argument("--engine", choices=("cosim", "reference"), default="cosim")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--scheduler")
    ap.add_argument("--fmus", default="build/fmus")
    ap.add_argument("--out", help="results folder (default results/calibrate/CANDIDATE)")
    args = ap.parse_args()
    patch = _patch(args.patch)
    try:
        base, _ = plan.load_config(None, args.set)
        if args.seeds is None:          # the study's default: [study] seeds (4)
            args.seeds = plan.default_seeds(None, args.set)
        over = None
        if args.quick:
            t = S.STUDIES["calibrate"]
            series = [dict(s) for s in t["series"]]
            for s in series:
                if s["label"] == "roughness only":
                    s["x_values"] = [20, 60, 120]
                elif s["label"] == "DR 3000":
                    s["x_values"] = [40]
            over = {"calibrate": {"series": series}}
        cases = plan.plan("calibrate", base, over, seeds=args.seeds,
                          engine="reference" if args.engine == "reference" else None)
    except MaglevError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    tag = hashlib.sha256(json.dumps([patch, args.set, args.seeds, args.engine],
                                    sort_keys=True).encode()).hexdigest()[:10]
    if patch:
        for c in cases:
            c["patch"] = patch
            # the reference sees the constants as it is; the co-simulation only in process
            c["in_process"] = c["engine"] != "reference"
            how = "reference" if c["engine"] == "reference" else "cosim in process"
            # the candidate is part of what decides the numbers, hence of the key
            c["key"] = plan.case_key(c["config"], f"{how} {json.dumps(patch, sort_keys=True)}",
                                     plan.project_version())
    out = Path(args.out or f"results/calibrate/{tag}")
    # --workers sizes the LocalCluster only (Session refuses it beside a scheduler)
    workers = None if args.scheduler else args.workers
    with Session(out, workers=workers, scheduler=args.scheduler, fmus_dir=args.fmus,
                 need_fmus=not patch and args.engine == "cosim", quiet=True) as session:
        session.run(cases)
        rows = store.rows_of(cases, session.store)
    store.write_csv(out / "results.csv", rows)
    targets = calibration.evaluate(rows)
    used = sorted({c["seed"] for c in cases})
    head = f"candidate {json.dumps(patch) if patch else 'the defaults'}" + \
        (f", --set {' '.join(args.set)}" if args.set else "") + \
        (f", seeds {min(used)}-{max(used)}" if len(used) > 1 else f", seed {used[0]}") + \
        f", engine {args.engine}"
    text = "\n".join([head, "", *calibration.markdown(targets)])
    (out / "targets.md").write_text(text + "\n")
    print(text, flush=True)
    bad = [r for r in rows if r["status"] != "ok"]
    for r in bad:
        print(f"  {r['status']}: {r['series']} / {r['x']} km/h: {r['message']}")
    print(f"wrote {out / 'targets.md'}", flush=True)
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    os._exit(code)       # pythonfmu 0.7: no interpreter teardown after FMUs were loaded
