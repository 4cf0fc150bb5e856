"""A foreign controller with selectable faults, for the fault-injection tests.

It holds the nominal voltage R i0 (a PD law is not needed: every fault strikes before the
gap matters) and, from ``fault_time`` on, does what ``fault`` says:

====== ==========================================================================
fault  what the FMU does
====== ==========================================================================
0      nothing (a working FMU)
1      its voltage_1 output becomes NaN
2      fmi2ExitInitializationMode fails ("calibration table missing")
3      fmi2GetFMUstate fails ("state cannot be saved")
4      fmi2GetReal fails
5      the FMU sends a signal from inside its step (a Ctrl-C or a kill that lands while
       an FMU's code runs), once, in the first step from ``fault_time`` on
6      the same from inside fmi2ExitInitializationMode (while the FMUs are loading)
====== ==========================================================================

The signal of faults 5 and 6 is ``signal_number`` (default 2, SIGINT; 15 is SIGTERM), sent to
``signal_target``: 0 its own process (default), 1 its parent process (the supervisor of an
isolated run, which forwards it to the FMU's process: the FMU waits inside its call, up to
60 s, until the forwarded signal is there, so that it lands at the same moment as the
others), 2 its process group (what a terminal's Ctrl-C does: the command, its children and
the FMU's process at once; run the command in a session of its own).

The environment variable ``FAULTY_CONTROLLER_SETUP_FAILS=1`` makes fmi2SetupExperiment fail
(it runs before any parameter is set). Written with plain pythonfmu, none of the project's code.
"""

import math
import os
import signal
import time

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real

V0 = 12.8 * 13.608362067125142


class FaultyController(Fmi2Slave):
    author = "tests"
    description = "Holds R i0; faults on demand (test FMU)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.fault = 0
        self.fault_time = 0.1
        self.signal_number = int(signal.SIGINT)
        self.signal_target = 0
        self.t = 0.0
        self.register_variable(Integer("fault", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.tunable))
        for name in ("signal_number", "signal_target"):
            self.register_variable(Integer(name, causality=Fmi2Causality.parameter,
                                           variability=Fmi2Variability.tunable))
        self.register_variable(Real("fault_time", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        for j in (1, 2, 3):
            setattr(self, f"airgap_{j}", 0.010)
            self.register_variable(Real(f"airgap_{j}", causality=Fmi2Causality.input))
            self.register_variable(Real(f"voltage_{j}", causality=Fmi2Causality.output,
                                        getter=lambda j=j: self._voltage(j)))

    def _active(self, code):
        return self.fault == code and self.t >= self.fault_time - 1e-12

    def _voltage(self, j):
        if j == 1 and self._active(1):
            return math.nan
        if self._active(4):
            raise RuntimeError("voltage sensor read failed")
        return V0

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if os.environ.get("FAULTY_CONTROLLER_SETUP_FAILS") == "1":
            raise RuntimeError("no licence for this experiment")

    def exit_initialization_mode(self):
        if self.fault == 2:
            raise RuntimeError("calibration table missing")
        if self.fault == 6:
            self._send()

    def _get_fmu_state(self):
        if self.fault == 3:
            raise RuntimeError("state cannot be saved")
        return super()._get_fmu_state()

    def do_step(self, current_time, step_size):
        self.t = current_time + step_size
        if self.fault == 5 and current_time >= self.fault_time - 1e-12 and not getattr(self, "_sent", False):
            self._sent = True
            self._send()
        return True

    def _send(self):
        sig = signal.Signals(self.signal_number)
        if self.signal_target == 2:
            os.killpg(os.getpgrp(), sig)
        elif self.signal_target == 1:
            # blocked until it is pending here, then delivered as it came
            signal.pthread_sigmask(signal.SIG_BLOCK, {sig})
            try:
                os.kill(os.getppid(), sig)
                t0 = time.monotonic()
                while sig not in signal.sigpending() and time.monotonic() - t0 < 60.0:
                    time.sleep(0.001)
            finally:
                signal.pthread_sigmask(signal.SIG_UNBLOCK, {sig})
        else:
            os.kill(os.getpid(), sig)
