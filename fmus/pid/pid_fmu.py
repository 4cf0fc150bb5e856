"""FMI 2.0 co-simulation slave ``MaglevPIDController``: the PID levitation controller of one car.

:class:`maglev.components.controller.PIDControllerComponent` as a pythonfmu slave, by the class
decorator of ``fmus/maglev_fmu_slave.py`` (its module docstring says why the class is declared
so); ports: ``docs/fmus.md`` §1.4; the controller contract: §8.
"""

from maglev.components.controller import PIDControllerComponent
from maglev_fmu_slave import Fmi2Slave, slave


@slave(PIDControllerComponent)
class MaglevPIDController(Fmi2Slave):
    """PID levitation controller of one maglev car, decentralised per magnet: outer gap loop (PID
    on the gap and gap rate), inner current loop, voltage amplifier lag and feed-forward of the
    nominal voltage R i0; gains kp, kd, ki, kc, tau_a tunable. Inputs: air gaps, gap rates,
    coil currents; outputs: absolute coil voltages (R i0 at the nominal point) and their rates.
    Exact discretisation, the gap taken along its rate from when it was set, the current held."""
