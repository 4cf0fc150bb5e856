"""FMI 2.0 co-simulation slave ``MaglevLQGController``: the LQG levitation controller of one car.

:class:`maglev.components.controller.ControllerComponent` as a pythonfmu slave, by the class
decorator of ``fmus/maglev_fmu_slave.py`` (its module docstring says why the class is declared
so); ports: ``docs/fmus.md`` §1.3; the controller contract: §8.
"""

from maglev.components.controller import ControllerComponent
from maglev_fmu_slave import Fmi2Slave, slave


@slave(ControllerComponent)
class MaglevLQGController(Fmi2Slave):
    """LQG levitation controller of one maglev car (Lee et al., J. Sound Vib. 328, 2009, section
    3.1): Kalman observer on the gaps and gap rates and LQR state feedback, designed at
    initialisation for the car given by the parameters (presets 'paper' and 'robust', softness
    between them). Inputs: air gaps, gap rates, coil currents (unused); outputs: absolute coil
    voltages (R i0 at the nominal point) and their rates. Exact discretisation, the gap taken
    along its rate from when it was set."""
