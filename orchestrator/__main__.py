import os
import sys

from .cli import main

# The guard matters: the worker processes of a study's LocalCluster are spawned, and a spawned
# process imports the parent's main module (this file, as ``__mp_main__``) before it runs its
# task; without it every worker would start the command again.
if __name__ == "__main__":
    code = main()
    # the extracted FMU copies of this run (os._exit skips the atexit hook that removes them)
    _inst = sys.modules.get("orchestrator.instances")
    if _inst is not None:
        _inst.remove_extracted()
    # Leave without the interpreter's teardown once everything is written and printed: with
    # pythonfmu 0.7 FMUs loaded, glibc sometimes reports heap corruption while the libraries and
    # the embedded slaves are torn down at exit (about one run in ten to twenty here, after every
    # FMI call had returned OK), which would turn a finished run's exit code into 134.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
