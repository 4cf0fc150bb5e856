"""The paper's design criterion from Python: the smallest deflection ratio that keeps the max
air-gap fluctuation within a limit at a speed, on a short line (one car, one girder).

    python examples/criterion.py [FMU_FOLDER] [OUT]
"""
import sys

import orchestrator

fmus = sys.argv[1] if len(sys.argv) > 1 else "build/fmus"
out = sys.argv[2] if len(sys.argv) > 2 else "results/example-criterion"

if __name__ == "__main__":      # the LocalCluster's workers are spawned processes
    r = orchestrator.criterion(set={"train.cars": 1, "guideway.girders": 1,
                                    "guideway.lead_in_m": 20, "guideway.lead_out_m": 2,
                                    "guideway.modes_per_span": 2},
                               max_gap_mm=3.5, speed_kmh=110, workers=2, out=out, fmus=fmus,
                               notes=print)
    print(f"smallest DR {r['deflection_ratio']:.0f} (EI {r['EI_N_m2']:.4g} N m^2, first "
          f"frequency {r['first_frequency_hz']:.2f} Hz) after {len(r['probes'])} probes")
