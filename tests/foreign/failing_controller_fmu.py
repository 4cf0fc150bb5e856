"""A foreign controller that fails: it holds the nominal voltage and raises in its step at
t >= fail_time (a broken FMU, to test that the orchestrator stops cleanly and says why)."""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class FailingController(Fmi2Slave):
    author = "tests"
    description = "Holds R i0 and fails at fail_time (test FMU)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.fail_time = 0.5
        self.register_variable(Real("fail_time", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        for j in (1, 2, 3):
            setattr(self, f"airgap_{j}", 0.010)
            setattr(self, f"voltage_{j}", 12.8 * 13.608362067125142)
            self.register_variable(Real(f"airgap_{j}", causality=Fmi2Causality.input))
            self.register_variable(Real(f"voltage_{j}", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        if current_time >= self.fail_time:
            raise RuntimeError(f"sensor bus lost at t = {current_time:.3f} s")
        return True
