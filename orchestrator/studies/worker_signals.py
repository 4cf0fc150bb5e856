"""Preload of a study's LocalCluster workers (``LocalCluster(preload=[__name__])``): SIGINT
ignored.

A Ctrl-C at the terminal reaches every process of its group, the workers included; the
command alone acts on it (:mod:`maglev.interrupt`) and closes the workers, which must neither
die mid-case nor print a ``KeyboardInterrupt`` traceback each. The command's own disposition
is left alone (setting it to SIG_IGN while the workers are spawned, for them to inherit, would
lose an interrupt during the start). A worker imports this module as it starts, in its main
thread; a Ctrl-C before that (the first second of its start) still reaches it.
"""

import signal
import threading


def _ignore_sigint():
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


_ignore_sigint()                 # at import: as early as the worker lets a preload run


def dask_setup(worker):          # the preload hook (the import above did the work)
    _ignore_sigint()
