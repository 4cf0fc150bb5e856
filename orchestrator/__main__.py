import os
import sys

# One BLAS thread (unless the caller chose): every matrix here is small (4x4 to 100x100), and
# OpenBLAS's threads spin-wait on a busy machine: measured on the shared 2 cores, one
# scipy.linalg.expm of a batch of 36 4x4 blocks took 1.4 s with the default threads against
# 1.4 ms with one. Set before numpy is first imported (below).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from .cli import main  # noqa: E402

# The guard matters: the worker processes of a study's LocalCluster are spawned, and a spawned
# process imports the parent's main module (this file, as ``__mp_main__``) before it runs its
# task; without it every worker would start the command again.
if __name__ == "__main__":
    code = main()
    # the extracted FMU copies of this run (os._exit skips the atexit hook that removes them)
    _inst = sys.modules.get("orchestrator.cosim.instances")
    if _inst is not None:
        _inst.remove_extracted()
    # Leave without the interpreter's teardown once everything is written and printed: with
    # pythonfmu 0.7 FMUs loaded, glibc sometimes reports heap corruption while the libraries and
    # the embedded slaves are torn down at exit (about one run in ten to twenty here, after every
    # FMI call had returned OK), which would turn a finished run's exit code into 134.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
