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
5      the FMU sends SIGINT to its own process from inside its step (a Ctrl-C that lands
       while an FMU's code runs)
6      the same from inside fmi2ExitInitializationMode (while the FMUs are loading)
====== ==========================================================================

The environment variable ``FAULTY_CONTROLLER_SETUP_FAILS=1`` makes fmi2SetupExperiment fail
(it runs before any parameter is set). Written with plain pythonfmu, none of the project's code.
"""

import math
import os
import signal

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real

V0 = 12.8 * 13.608362067125142


class FaultyController(Fmi2Slave):
    author = "tests"
    description = "Holds R i0; faults on demand (test FMU)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.fault = 0
        self.fault_time = 0.1
        self.t = 0.0
        self.register_variable(Integer("fault", causality=Fmi2Causality.parameter,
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
            os.kill(os.getpid(), signal.SIGINT)

    def _get_fmu_state(self):
        if self.fault == 3:
            raise RuntimeError("state cannot be saved")
        return super()._get_fmu_state()

    def do_step(self, current_time, step_size):
        self.t = current_time + step_size
        if self.fault == 5 and current_time >= self.fault_time - 1e-12 and not getattr(self, "_sent", False):
            self._sent = True
            os.kill(os.getpid(), signal.SIGINT)
        return True
