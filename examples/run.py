"""One co-simulation from Python: the summary, a time series, the files, the figure, and a
callback that watches every step as the run goes.

    python examples/run.py [FMU_FOLDER] [OUT]

The overrides make a short line (one car, one girder) that runs in a few seconds; leave `set`
out for the paper's baseline (2 cars, six 25 m girders, 110 km/h).
"""
import sys

import orchestrator

fmus = sys.argv[1] if len(sys.argv) > 1 else "build/fmus"      # built there when missing
out = sys.argv[2] if len(sys.argv) > 2 else "results/example-run"

watched = []                            # (t [s], the largest |air gap deviation| [m])


def watch(t, values):
    """Called in this process after every step; a False return would stop the run there."""
    watched.append((t, abs(values["airgap"]).max()))


o = orchestrator.simulate(set={"train.cars": 1, "guideway.girders": 1,
                               "guideway.lead_in_m": 20, "guideway.lead_out_m": 2,
                               "train.speed_kmh": 80}, fmus=fmus, step_finished=watch)
print(o)
print(f"watched {len(watched)} steps, the last at t = {watched[-1][0]:.3f} s")
print(f"max gap {o.airgap_max_mm:.3f} mm, DMF {o.dmf_max:.4f}, {o.n_steps} steps of {o.method}")
# the time series are arrays in SI: car 1's three bogie gaps [m] against time [s]
print(f"{len(o.time)} samples, largest gap excursion {1e3 * abs(o.airgap).max():.3f} mm")
for p in o.write(out):                  # summary.json, timeseries.csv, fig5.png
    print("wrote", p)
fig = o.figure()                        # a matplotlib Figure: fig.savefig(...) or show it
print(type(fig).__name__, len(fig.axes), "axes")
