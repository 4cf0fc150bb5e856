"""FMI 2.0 co-simulation slave ``MaglevVehicle``: one maglev car (5 dof, 3 magnets).

The slave of :class:`maglev.components.vehicle.VehicleComponent`, made by
:func:`maglev_fmu_slave.slave`. The ports, the input model over a step and the state
handling: ``docs/fmus.md``. Build with ``python -m orchestrator build``.
"""

import os
import sys

# in the FMU this file sits in resources/ beside maglev_fmu_slave.py and the maglev package, in
# a checkout one folder below maglev_fmu_slave.py: both first on the path, the FMU's own first
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [p for p in (_HERE, os.path.dirname(_HERE)) if p not in sys.path]

from maglev.components.vehicle import VehicleComponent  # noqa: E402
from maglev_fmu_slave import slave  # noqa: E402
from pythonfmu import Fmi2Slave  # noqa: E402


# the literal line "class MaglevVehicle(Fmi2Slave):" is how pythonfmu's binary finds the class
@slave(VehicleComponent,
       description=("Maglev car on a guideway (Lee et al., J. Sound Vib. 328, 2009): cabin heave "
                    "and pitch, three bogies on secondary suspensions, three voltage-driven "
                    "electromagnets, linearised at the static-load operating point or nonlinear "
                    "(parameter magnet). Inputs: guideway "
                    "surface under each magnet and its rate (and optional second and third "
                    "derivatives), coil voltages (and their slopes); outputs: air gaps, currents, "
                    "magnet forces on the guideway and their rates, magnet positions, cabin "
                    "motion. Exact discretisation (with the nonlinear magnet: exact for the linear "
                    "part, fourth order for the remainder); an input follows its Taylor polynomial in its "
                    "derivative inputs from when it was set (the surface a cubic, the voltage a "
                    "line)."))
class MaglevVehicle(Fmi2Slave):
    """One car of the maglev train: cabin heave/pitch, 3 bogies, 3 magnets (linearised or
    nonlinear, parameter ``magnet``)."""
