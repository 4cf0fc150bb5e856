"""FMI 2.0 co-simulation slave ``MaglevGuideway``: girders, rigid lead-in/out and roughness.

The slave of :class:`maglev.components.guideway.GuidewayComponent`, made by
:func:`maglev_fmu_slave.slave`. 12 magnet ports (4 cars x 3 magnets) and 60 midspan outputs. The ports, the input model over a step and the state
handling: ``docs/fmus.md``. Build with ``python -m orchestrator build``.
"""

import os
import sys

# in the FMU this file sits in resources/ beside maglev_fmu_slave.py and the maglev package, in
# a checkout one folder below maglev_fmu_slave.py: both first on the path, the FMU's own first
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [p for p in (_HERE, os.path.dirname(_HERE)) if p not in sys.path]

from maglev.components.guideway import GuidewayComponent  # noqa: E402
from maglev_fmu_slave import slave  # noqa: E402
from pythonfmu import Fmi2Slave  # noqa: E402


# the literal line "class MaglevGuideway(Fmi2Slave):" is how pythonfmu's binary finds the class
@slave(GuidewayComponent,
       description=("Maglev guideway (Lee et al., J. Sound Vib. 328, 2009): a line of Euler-"
                    "Bernoulli girders of 1-3 continuous spans on rigid piers (mass-normalised "
                    "modes, computed or read from a file), rigid lead-in and lead-out, and the "
                    "reaction-plate roughness. 12 magnet ports: inputs force, force rate (slope) "
                    "and position; outputs the surface under each port and its rate, and the "
                    "deflection at every midspan. Modal oscillators integrated exactly with the "
                    "modal forces linear over each step."))
class MaglevGuideway(Fmi2Slave):
    """Line of flexible girders (modal model) with rigid lead-in/out and reaction-plate roughness."""
