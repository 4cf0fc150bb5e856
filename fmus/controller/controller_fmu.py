"""FMI 2.0 co-simulation slave ``MaglevLQGController``: the LQG levitation controller of one car.

The slave of :class:`maglev.components.controller.ControllerComponent`, made by
:func:`maglev_fmu_slave.slave`. It honours the controller contract (``docs/fmus.md``: inputs airgap_j, airgap_rate_j,
current_j; outputs voltage_j) plus the outputs voltage_rate_j. The ports, the input model over a step and the state
handling: ``docs/fmus.md``. Build with ``python -m orchestrator build``.
"""

import os
import sys

# in the FMU this file sits in resources/ beside maglev_fmu_slave.py and the maglev package, in
# a checkout one folder below maglev_fmu_slave.py: both first on the path, the FMU's own first
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [p for p in (_HERE, os.path.dirname(_HERE)) if p not in sys.path]

from maglev.components.controller import ControllerComponent  # noqa: E402
from maglev_fmu_slave import slave  # noqa: E402
from pythonfmu import Fmi2Slave  # noqa: E402


# the literal line "class MaglevLQGController(Fmi2Slave):" is how pythonfmu's binary finds the class
@slave(ControllerComponent,
       description=("LQG levitation controller of one maglev car (Lee et al., J. Sound Vib. 328, "
                    "2009, section 3.1): Kalman observer on the gaps and gap rates and LQR state "
                    "feedback, designed at initialisation for the car given by the parameters "
                    "(presets 'paper' and 'robust', softness between them). Inputs: air gaps, gap "
                    "rates, coil currents (unused); outputs: absolute coil voltages (R i0 at the "
                    "nominal point) and their rates. Exact discretisation, the gap taken along its "
                    "rate from when it was set."))
class MaglevLQGController(Fmi2Slave):
    """LQG levitation controller of one car (paper section 3.1, docs/model.md §6), designed at initialisation."""
