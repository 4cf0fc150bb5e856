"""A foreign controller whose voltage_1 output jumps to ``value`` (default 1e300 V) from
``fault_time`` on, the others holding the nominal voltage R i0: numbers far beyond any
physical range, for the tests of what the tools print (no 300-digit numbers). Written with
plain pythonfmu, none of the project's code."""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

V0 = 12.8 * 13.608362067125142


class HugeController(Fmi2Slave):
    author = "tests"
    description = "Holds R i0; voltage_1 = value from fault_time on (test FMU)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.value = 1e300
        self.fault_time = 0.1
        self.t = 0.0
        self.register_variable(Real("value", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        self.register_variable(Real("fault_time", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        for j in (1, 2, 3):
            setattr(self, f"airgap_{j}", 0.010)
            self.register_variable(Real(f"airgap_{j}", causality=Fmi2Causality.input))
            self.register_variable(Real(f"voltage_{j}", causality=Fmi2Causality.output,
                                        getter=lambda j=j: self._voltage(j)))

    def _voltage(self, j):
        if j == 1 and self.t >= self.fault_time - 1e-12:
            return self.value
        return V0

    def do_step(self, current_time, step_size):
        self.t = current_time + step_size
        return True
