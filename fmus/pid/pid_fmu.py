"""FMI 2.0 co-simulation slave ``MaglevPIDController``: the PID levitation controller of one car.

The slave of :class:`maglev.components.controller.PIDControllerComponent`, made by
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

from maglev.components.controller import PIDControllerComponent  # noqa: E402
from maglev_fmu_slave import slave  # noqa: E402
from pythonfmu import Fmi2Slave  # noqa: E402


# the literal line "class MaglevPIDController(Fmi2Slave):" is how pythonfmu's binary finds the class
@slave(PIDControllerComponent,
       description=("PID levitation controller of one maglev car, decentralised per magnet: outer "
                    "gap loop (PID on the gap and gap rate), inner current loop, voltage amplifier "
                    "lag and feed-forward of the nominal voltage R i0; gains kp, kd, ki, kc, "
                    "tau_a tunable. Inputs: air gaps, gap rates, coil currents; outputs: absolute "
                    "coil voltages (R i0 at the nominal point) and their rates. Exact "
                    "discretisation, the gap taken along its rate from when it was set, the "
                    "current held."))
class MaglevPIDController(Fmi2Slave):
    """PID levitation controller of one car: per magnet a gap loop and a current loop."""
