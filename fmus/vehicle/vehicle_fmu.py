"""FMI 2.0 co-simulation slave ``MaglevVehicle``: one maglev car (5 dof, 3 magnets).

:class:`maglev.components.vehicle.VehicleComponent` as a pythonfmu slave, by the class
decorator of ``fmus/maglev_fmu_slave.py`` (its module docstring says why the class is declared
so); ports: ``docs/fmus.md`` §1.1.
"""

from maglev.components.vehicle import VehicleComponent
from maglev_fmu_slave import Fmi2Slave, slave


@slave(VehicleComponent)
class MaglevVehicle(Fmi2Slave):
    """Maglev car on a guideway (Lee et al., J. Sound Vib. 328, 2009): cabin heave and pitch,
    three bogies on secondary suspensions, three voltage-driven electromagnets, linearised at
    the static-load operating point or nonlinear (parameter magnet). Inputs: guideway surface
    under each magnet and its rate (and optional second and third derivatives), coil voltages
    (and their slopes); outputs: air gaps, currents, magnet forces on the guideway and their
    rates, magnet positions, cabin motion. Exact discretisation (with the nonlinear magnet:
    exact for the linear part, fourth order for the remainder); an input follows its Taylor
    polynomial in its derivative inputs from when it was set (the surface a cubic, the voltage
    a line)."""
