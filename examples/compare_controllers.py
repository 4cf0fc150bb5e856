"""The LQG and the PID levitation controllers side by side on the same short line, at two
speeds (the command `compare-controllers` does the full grid).

    python examples/compare_controllers.py [FMU_FOLDER]
"""
import sys

import orchestrator

fmus = sys.argv[1] if len(sys.argv) > 1 else "build/fmus"
short = {"train.cars": 1, "guideway.girders": 1, "guideway.lead_in_m": 20,
         "guideway.lead_out_m": 2, "guideway.modes_per_span": 2}

print(f"{'controller':>10} {'km/h':>5} {'max gap [mm]':>13} {'DMF':>7} {'peak current [A]':>17}")
for controller in ("lqg", "pid"):
    for speed in (60, 110):
        o = orchestrator.simulate(set={**short, "train.speed_kmh": speed}, fmus=fmus,
                                  controller=controller)
        print(f"{controller:>10} {speed:>5} {o.airgap_max_mm:>13.3f} {o.dmf_max:>7.4f} "
              f"{o.current_peak_A:>17.2f}")
