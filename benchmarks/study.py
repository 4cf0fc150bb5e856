"""Cases per minute of ``python -m orchestrator study`` with 1 and 2 LocalCluster workers.

    python benchmarks/study.py [NAME] [--workers 1 2] [--seeds N] [--set KEY=VALUE ...]

Runs study NAME (default ``all``: the cases of Figs. 6-12; ``continuity`` has 15
baseline-sized cases for a quicker look) from nothing on disk, into a fresh temporary folder
for each worker count in turn, and prints the command's own figure: cases computed per minute
of the case loop (the cluster's start and the figures are not in it), and the whole command's
wall time, with ``uptime`` before and after. ``--seeds N`` is passed on (default: the study's,
``[study] seeds``, 4 realisations per case; ``--seeds 1`` for the single profile, issue 18's
3-minute target). Not a test: on a shared machine the figures move with the load (run it on
an idle one).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("name", nargs="?", default="all")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--seeds", type=int, help="roughness seeds per case (default: the study's)")
    args = ap.parse_args()
    for n in args.workers:
        print(subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip(), flush=True)
        with tempfile.TemporaryDirectory() as out:
            cmd = [sys.executable, "-m", "orchestrator", "study", args.name, "--workers", str(n),
                   "--out", out, "--no-progress", *sum((["--set", s] for s in args.set), []),
                   *(["--seeds", str(args.seeds)] if args.seeds else [])]
            t0 = time.perf_counter()
            p = subprocess.run(cmd, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            m = re.search(r"(\d+) computed in ([\d.]+) s, ([\d.]+) cases per minute", p.stdout)
            if p.returncode not in (0, 1) or not m:
                print(p.stdout + p.stderr, file=sys.stderr)
                return 1
            print(f"{args.name}, {n} worker(s): {m.group(1)} cases in {m.group(2)} s, "
                  f"{m.group(3)} cases per minute; command {wall:.1f} s", flush=True)
    print(subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
