"""The port schema of the components: :class:`Port`, the port constructors, the
dimensions of the FMUs' port sets, the car parameters every car-related component shares and
the start values of the paper's baseline run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import config as _config
from ..errors import ParameterError, check_choice, check_int, check_range
from ..parameters import LOAD_CASES, OperatingPoint, VehicleParams

N_MAGNETS = 3                 #: magnets per car
N_PORTS = 12                  #: magnet ports of the guideway (4 cars x 3 magnets)
# build-time maxima of girders, spans per girder and spans (the guideway's midspan outputs:
# girders * spans <= MAX_SPANS), from the configuration's ranges
MAX_GIRDERS = _config.MAX_GIRDERS
MAX_SPANS_PER_GIRDER = _config.MAX_SPANS_PER_GIRDER
MAX_SPANS = _config.MAX_SPANS
UNUSED_POSITION = -1.0e6      #: position of an unused guideway port [m] (zero surface, no force)
MAGNET_MODELS = ("linear", "nonlinear")   #: the vehicle's ``magnet`` parameter


@dataclass(frozen=True)
class Port:
    """One variable of a component (and of its FMU).

    Attributes
    ----------
    name : str
    causality : str
        ``"parameter"``, ``"input"`` or ``"output"``.
    type : str
        ``"Real"``, ``"Integer"``, ``"Boolean"`` or ``"String"``.
    unit : str
        SI unit ("" for dimensionless and non-Real variables); ``1`` is written as ``""``.
    description : str
    start : object
        Start value (parameters, inputs); None for outputs.
    variability : str
        ``"fixed"`` or ``"tunable"`` for parameters, ``"continuous"`` for Real inputs and
        outputs.
    """

    name: str
    causality: str
    type: str
    unit: str
    description: str
    start: object = None
    variability: str = "continuous"


def param_port(name, typ, unit, start, desc, tunable=False):
    return Port(name, "parameter", typ, unit, desc, start, "tunable" if tunable else "fixed")


def input_port(name, unit, start, desc):
    return Port(name, "input", "Real", unit, desc, start, "continuous")


def output_port(name, unit, desc):
    return Port(name, "output", "Real", unit, desc, None, "continuous")


def numbered(fmt, n=N_MAGNETS):
    return [fmt.format(j=j) for j in range(1, n + 1)]


# defaults of the paper's baseline run (maglev.config.defaults()), so that an FMU left at its
# start values is that run's component: 110 km/h, lead-in 4 s of travel, 6 girders of 25 m,
# lead-out 10 m, 2 cars of 7.2 m magnet base at 13.5 m (train 20.7 m long)
V_DEFAULT = 110.0 / 3.6
LEAD_IN_DEFAULT = max(40.0, V_DEFAULT * 4.0)
X_START_DEFAULT = -LEAD_IN_DEFAULT
X_END_DEFAULT = 6 * 25.0 + 10.0 + 20.7 + 1.0
FADE_DEFAULT = 0.25 * LEAD_IN_DEFAULT
BASELINE_CAR = VehicleParams()
BASELINE_OP = OperatingPoint.of(BASELINE_CAR)


def car_ports():
    c = BASELINE_CAR
    return [
        param_port("load", "String", "", "normal",
             "Load case of the car, sets the cabin mass (Table 1): empty 12.1 t, normal 15.5 t, "
             "full 20.0 t"),
        param_port("cabin_mass", "Real", "kg", 0.0, "Cabin mass m_c; 0 = from the load case"),
        param_port("cabin_inertia", "Real", "kg.m2", c.I_c, "Cabin pitch inertia I_c"),
        param_port("bogie_mass", "Real", "kg", c.m_b, "Mass of each bogie m_b"),
        *[param_port(f"bogie_position_{j}", "Real", "m", c.a[j - 1],
               f"Position a_{j} of bogie {j} from the cabin centre, positive forward "
               f"(front bogie first)") for j in range(1, 4)],
        param_port("suspension_stiffness", "Real", "N/m", c.k_s, "Secondary suspension stiffness k_s per bogie"),
        param_port("suspension_damping", "Real", "N.s/m", c.c_s, "Secondary suspension damping c_s per bogie"),
        param_port("coil_resistance", "Real", "Ohm", c.R, "Circuit resistance R per magnet"),
        param_port("coil_turns", "Real", "", c.N, "Number of turns N of each magnet coil"),
        param_port("pole_area", "Real", "m2", c.A, "Pole area A of each magnet"),
        param_port("nominal_gap", "Real", "m", c.z0, "Nominal air gap z_0"),
    ]


CAR_KEYS = ("load", "cabin_mass", "cabin_inertia", "bogie_mass", "bogie_position_1",
             "bogie_position_2", "bogie_position_3", "suspension_stiffness",
             "suspension_damping", "coil_resistance", "coil_turns", "pole_area", "nominal_gap")


def car_params(p: dict) -> VehicleParams:
    """The :class:`~maglev.parameters.VehicleParams` of a vehicle or controller parameter dict."""
    load = check_choice("load", p["load"], tuple(LOAD_CASES))
    m_c = check_range("cabin_mass", p["cabin_mass"], 0.0, 1e6, unit="kg")
    return VehicleParams(
        m_c=m_c if m_c > 0.0 else LOAD_CASES[load], I_c=p["cabin_inertia"], m_b=p["bogie_mass"],
        a=(p["bogie_position_1"], p["bogie_position_2"], p["bogie_position_3"]),
        k_s=p["suspension_stiffness"], c_s=p["suspension_damping"], R=p["coil_resistance"],
        N=p["coil_turns"], A=p["pole_area"], z0=p["nominal_gap"])


def car_dict(car: VehicleParams, load: str) -> dict:
    return {"load": load, "cabin_mass": float(car.m_c), "cabin_inertia": car.I_c,
            "bogie_mass": car.m_b, "bogie_position_1": car.a[0], "bogie_position_2": car.a[1],
            "bogie_position_3": car.a[2], "suspension_stiffness": car.k_s,
            "suspension_damping": car.c_s, "coil_resistance": car.R, "coil_turns": car.N,
            "pole_area": car.A, "nominal_gap": car.z0}



def coerce(model, port: Port, value):
    name = f"{model}.{port.name}" if model else port.name
    if port.type == "Real":
        return check_range(name, value, unit=port.unit)
    if port.type == "Integer":
        return check_int(name, value)
    if port.type == "Boolean":
        if isinstance(value, (bool, np.bool_)) or value in (0, 1):
            return bool(value)
        raise ParameterError(f"{name} must be true or false, got {value!r}")
    if port.type == "String":
        if not isinstance(value, str):
            raise ParameterError(f"{name} must be a string, got {value!r}")
        return value
    raise AssertionError(port.type)
