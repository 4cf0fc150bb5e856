"""A foreign levitation controller for the tests: a PD law on the gap with a current loop.

Written against the controller contract (docs/fmus.md §8) only, without any of the
project's code, to show that any FMU honouring it can replace the LQG::

    i_ref_j = i0 + kp (airgap_j - z0) + kd airgap_rate_j        (gap opens -> more current)
    v_j     = R i_ref_j + kc (i_ref_j - current_j)              (current loop, R i0 at nominal)

It has no state: the voltages follow the inputs directly (feedthrough).
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class PDController(Fmi2Slave):
    author = "tests"
    description = "PD gap controller with a proportional current loop (foreign test controller)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.kp, self.kd, self.kc = 3400.0, 32.0, 3000.0
        self.R, self.i0, self.z0 = 12.8, 13.608362067125142, 0.010
        for name, desc in (("kp", "gap gain [A/m]"), ("kd", "gap-rate gain [A s/m]"),
                           ("kc", "current-loop gain [V/A]"), ("R", "coil resistance [ohm]"),
                           ("i0", "nominal current [A]"), ("z0", "nominal gap [m]")):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable, description=desc))
        for j in (1, 2, 3):
            setattr(self, f"airgap_{j}", 0.010)
            setattr(self, f"airgap_rate_{j}", 0.0)
            setattr(self, f"current_{j}", self.i0)
            setattr(self, f"voltage_{j}", self.R * self.i0)
            for n in (f"airgap_{j}", f"airgap_rate_{j}", f"current_{j}"):
                self.register_variable(Real(n, causality=Fmi2Causality.input))
            self.register_variable(Real(f"voltage_{j}", causality=Fmi2Causality.output,
                                        getter=lambda j=j: self._voltage(j)))

    def _voltage(self, j):
        i_ref = (self.i0 + self.kp * (getattr(self, f"airgap_{j}") - self.z0)
                 + self.kd * getattr(self, f"airgap_rate_{j}"))
        return self.R * i_ref + self.kc * (i_ref - getattr(self, f"current_{j}"))

    def do_step(self, current_time, step_size):
        return True
