"""A parametric study on a Dask Client that you made (here a LocalCluster of two worker
processes; a Client of a remote cluster works the same): the paper's speed study on a short
line, three speeds, one roughness seed.

    python examples/study_on_client.py [FMU_FOLDER] [OUT]
"""
import sys

from distributed import Client, LocalCluster

import orchestrator

fmus = sys.argv[1] if len(sys.argv) > 1 else "build/fmus"
out = sys.argv[2] if len(sys.argv) > 2 else "results/example-study"

if __name__ == "__main__":      # the workers are spawned processes: they import this file
    # one thread per worker and one BLAS thread in it: the matrices here are small
    env = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    with LocalCluster(n_workers=2, threads_per_worker=1, env=env) as cluster, \
            Client(cluster) as client:
        r = orchestrator.run_study(
            "speed", set={"train.cars": 1, "guideway.girders": 1, "guideway.lead_in_m": 20,
                          "guideway.lead_out_m": 2, "guideway.modes_per_span": 2},
            tables={"speed": {"x_values": [110, 90, 70],
                              "series": [{"label": "normal load", "set": {}}]}},
            seeds=1, client=client, out=out, fmus=fmus)
        print(r)
        for row in r.aggregate(["airgap_max_mm"]):
            print(f"{row['series']:>12} {row['x']:>5} km/h: max gap {row['mean']:.3f} mm")
        print("the client is still yours:", client.status)
    for p in r.paths:
        print("wrote", p)
