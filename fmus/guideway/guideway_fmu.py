"""FMI 2.0 co-simulation slave ``MaglevGuideway``: girders, rigid lead-in/out and roughness.

:class:`maglev.components.guideway.GuidewayComponent` as a pythonfmu slave, by the class
decorator of ``fmus/maglev_fmu_slave.py`` (its module docstring says why the class is declared
so); ports: ``docs/fmus.md`` §1.2.
"""

from maglev.components.guideway import GuidewayComponent
from maglev_fmu_slave import Fmi2Slave, slave


@slave(GuidewayComponent)
class MaglevGuideway(Fmi2Slave):
    """Maglev guideway (Lee et al., J. Sound Vib. 328, 2009): a line of Euler-Bernoulli girders of
    1-3 continuous spans on rigid piers (mass-normalised modes, computed or read from a file),
    rigid lead-in and lead-out, and the reaction-plate roughness. 12 magnet ports: inputs
    force, force rate (slope) and position; outputs the surface under each port and its rate,
    and the deflection at every midspan. Modal oscillators integrated exactly with the modal
    forces linear over each step."""
