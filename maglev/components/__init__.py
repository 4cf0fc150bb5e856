"""The co-simulation components as plain Python discrete-time steppers, one topic a module.

Each component class is the whole behaviour of one FMU (the slave scripts under ``fmus/`` are
thin pythonfmu wrappers around them); nothing in this package imports pythonfmu or fmpy, so
the components can be tested, profiled and used by a Python master directly.

* :mod:`~maglev.components.discretisation`: exact discretisation with polynomial inputs.
* :mod:`~maglev.components.ports`: the port schema, the shared car parameters, the baseline's
  start values.
* :mod:`~maglev.components.base`: :class:`Component`, the common contract and input model.
* :mod:`~maglev.components.vehicle`: :class:`VehicleComponent`, one car (5 dof plus 3 magnets,
  :class:`~maglev.vehicle.CarModel`).
* :mod:`~maglev.components.controller`: :class:`ControllerComponent`, the LQG of one car
  (:func:`~maglev.control.lqg.design_lqg`), and :class:`PIDControllerComponent`, the PID
  (:func:`~maglev.control.pid.pid_law`).
* :mod:`~maglev.components.guideway`: :class:`GuidewayComponent`, a line of girders with rigid
  lead-in/out and roughness (:class:`~maglev.guideway.GuidewayLine`), 12 magnet ports.
* :mod:`~maglev.components.mapping`: :func:`component_parameters`, the components' parameters
  of a configured run.
* :mod:`~maglev.components.fmi`: :class:`FmuAdapter` and :func:`annotate_model_description`,
  the FMI glue without pythonfmu.

Every name is re-exported here (``from maglev.components import VehicleComponent``); code inside
the project imports the module it needs.
"""

from .base import Component
from .controller import ControllerComponent, PIDControllerComponent
from .discretisation import foh_matrices, hermite_derivatives, hold_matrices
from .fmi import UNITS, FmuAdapter, annotate_model_description
from .guideway import POSITION_MATCH, GuidewayComponent
from .mapping import component_parameters
from .ports import (MAGNET_MODELS, MAX_GIRDERS, MAX_SPANS, MAX_SPANS_PER_GIRDER, N_MAGNETS,
                    N_PORTS, UNUSED_POSITION, Port, car_params)
from .vehicle import VehicleComponent

__all__ = [
    "Port", "foh_matrices", "hold_matrices", "hermite_derivatives", "VehicleComponent",
    "GuidewayComponent", "ControllerComponent", "PIDControllerComponent", "component_parameters",
    "car_params", "N_MAGNETS", "N_PORTS", "MAX_SPANS", "MAX_GIRDERS", "MAX_SPANS_PER_GIRDER",
    "UNUSED_POSITION", "FmuAdapter", "UNITS", "annotate_model_description", "MAGNET_MODELS",
    "Component", "POSITION_MATCH",
]
