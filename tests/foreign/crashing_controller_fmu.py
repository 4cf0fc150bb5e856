"""A foreign controller that crashes or hangs its host, for the isolation tests.

It holds the nominal voltage R i0 and, in its first step that ends after ``fault_time``, does
what ``fault`` says:

====== ==========================================================================
fault  what the FMU does in fmi2DoStep
====== ==========================================================================
0      nothing (a working FMU)
1      ``os.abort()`` (SIGABRT)
2      reads memory at address 0 (``ctypes.string_at(0)``: SIGSEGV)
3      ``os._exit(3)``
4      sleeps for an hour
5      loops for ever without a call that could be interrupted
6      the same busy loop in fmi2ExitInitializationMode (while loading)
====== ==========================================================================

With the environment variable ``CRASHING_CONTROLLER_FLAG`` set to a path, the FMU creates that
file when it starts to hang (so a test knows the call is running). Written with plain
pythonfmu, none of the project's code.
"""

import ctypes
import os
import time

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real

V0 = 12.8 * 13.608362067125142


def _flag():
    path = os.environ.get("CRASHING_CONTROLLER_FLAG")
    if path:
        with open(path, "w") as f:
            f.write(str(os.getpid()))


def _spin():
    _flag()
    x = 0
    while True:
        x = (x + 1) % 1000003


class CrashingController(Fmi2Slave):
    author = "tests"
    description = "Holds R i0; crashes or hangs on demand (test FMU)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.fault = 0
        self.fault_time = 0.1
        self.register_variable(Integer("fault", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.tunable))
        self.register_variable(Real("fault_time", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        for j in (1, 2, 3):
            setattr(self, f"airgap_{j}", 0.010)
            setattr(self, f"voltage_{j}", V0)
            self.register_variable(Real(f"airgap_{j}", causality=Fmi2Causality.input))
            self.register_variable(Real(f"voltage_{j}", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        if self.fault == 6:
            _spin()

    def do_step(self, current_time, step_size):
        if current_time + step_size >= self.fault_time - 1e-12:
            if self.fault == 1:
                os.abort()
            elif self.fault == 2:
                ctypes.string_at(0)
            elif self.fault == 3:
                os._exit(3)
            elif self.fault == 4:
                _flag()
                time.sleep(3600)
            elif self.fault == 5:
                _spin()
        return True
