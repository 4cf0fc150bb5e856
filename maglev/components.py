"""The three co-simulation components as plain Python discrete-time steppers.

Each class here is the whole behaviour of one FMU (``fmus/*/..._fmu.py`` are thin pythonfmu
wrappers around them); nothing in this module imports pythonfmu or fmpy, so the components can
be tested, profiled and used by a Python master directly.

* :class:`VehicleComponent`: one car (5 dof plus 3 magnets, :class:`~maglev.vehicle.CarModel`).
* :class:`GuidewayComponent`: a line of girders with rigid lead-in/out and roughness
  (:class:`~maglev.guideway.GuidewayLine`), 12 magnet ports.
* :class:`ControllerComponent`: the LQG of one car (:func:`~maglev.controller.design_lqg`).
* :class:`PIDControllerComponent`: the PID of one car (:func:`~maglev.pid.pid_law`).

Common contract
---------------
``comp = VehicleComponent(params, start_time=0.0, **more_params)``
    Parameters are SI values by name (see ``PARAMETERS``); unknown names and out-of-range
    values raise :class:`~maglev.errors.ParameterError`.
``comp.set_input(name, value)`` / ``comp.set_inputs(vector[, index])``
    Inputs (``INPUTS`` gives names, order, units) follow the input model below from where
    and when they were set until they are set again: an input with derivative inputs (a rate,
    and for the vehicle's surface also its second and third derivatives: ``DERIVATIVES``)
    moves on its Taylor polynomial, the guideway's ``position_k`` at the train speed, the
    others are held.
``comp.do_step(t, h)``
    Advances from ``t`` to ``t + h`` with the input model below; ``comp.t`` becomes ``t + h``
    and ``comp.n_steps`` is incremented. The component trusts the master's ``t``.
``comp.output_vector()`` / ``comp.outputs()`` / ``comp.output(name)``
    Outputs computed on demand from the state **and the current inputs** (so direct
    feedthrough, e.g. ``airgap = z_0 + z_b - surface``, is right as soon as the master has set
    new inputs), cached until an input, the state or a parameter changes.
``comp.get_state()`` / ``comp.set_state(s)``
    A deep copy of everything that evolves (state vectors, time, counters, inputs, tunable
    parameters, status); a restore reproduces the following steps bit for bit.
``comp.status`` / ``comp.message``
    ``"ok"`` or a short code (``"gap_closed"`` for the vehicle) and a human-readable message.

Input model over a step
-----------------------
Every input ``u`` that has derivative inputs is taken as its Taylor polynomial over
``0 <= tau <= h``: the straight line ``u(t + tau) = u + u_rate * tau`` for the vehicle's
``voltage_j`` (with ``voltage_rate_j``), the guideway's ``force_k`` (``force_rate_k``) and the
controller's ``airgap_j`` (``airgap_rate_j``); the cubic ``r + r' tau + r'' tau^2 / 2 +
r''' tau^3 / 6`` for the vehicle's ``surface_j`` (``surface_rate_j``, ``surface_accel_j``,
``surface_jerk_j``; a master that sets only the rate gets a line). After the step the inputs
are the polynomials' end values (so the outputs after a step are those at the step end, and
the next step continues the polynomials if the master sets nothing); inputs without
derivatives are held constant. A master that sets the rates consistently therefore
gets a first-order-hold (second-order accurate) coupling; one that leaves them at zero gets a
zero-order hold. Where the model itself has the rate as an input (the surface rate ``r'`` in
the magnet current equation, the gap rate as a measurement of the observer), it is the slope
of the straight line, i.e. held over the step; the integrated states are chosen so that it
drops out of the integration (the magnet flux instead of the current, ``xi = x_hat - L_r dz``
instead of x_hat), so that correcting an extrapolated input at the next communication point
moves the current, the gap and x_hat at once, as in the continuous system, instead of leaving
the extrapolation error in the states (which would make an explicit master first order).

The linear ODE ``x' = A x + B u(tau)`` with ``u(tau) = u0 + u1 tau`` is then integrated exactly::

    x(t + h) = Ad x + G0 u0 + G1 u1,
    expm([[A, B, 0], [0, 0, I], [0, 0, 0]] h) = [[Ad, G0, G1], [0, I, h I], [0, 0, I]]

(:func:`foh_matrices`, one ``scipy.linalg.expm`` of the augmented matrix), with the matrices
cached per step size ``h``; a step is a few matrix-vector products, without Python loops
over modes or magnets.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .controller import LQGWeights, design_lqg
from .errors import ParameterError, SimulationError, check_choice, check_int, check_range
from .pid import GAIN_NAMES, PIDGains, pid_law
from .parameters import LOAD_CASES, OperatingPoint, VehicleParams
from .vehicle import CarModel

__all__ = [
    "Port", "foh_matrices", "hold_matrices", "hermite_derivatives", "VehicleComponent",
    "GuidewayComponent", "ControllerComponent", "PIDControllerComponent", "component_parameters", "car_params", "N_MAGNETS", "N_PORTS", "MAX_SPANS",
    "MAX_GIRDERS", "MAX_SPANS_PER_GIRDER", "UNUSED_POSITION", "FmuAdapter", "UNITS",
    "annotate_model_description", "MAGNET_MODELS",
]

N_MAGNETS = 3                 #: magnets per car
N_PORTS = 12                  #: magnet ports of the guideway (4 cars x 3 magnets)
MAX_GIRDERS = 20              #: build-time maximum of girders with midspan outputs ...
MAX_SPANS_PER_GIRDER = 3      #: ... and of spans per girder
MAX_SPANS = 60                #: midspan outputs of the guideway (girders * spans <= 60)
UNUSED_POSITION = -1.0e6      #: position of an unused guideway port [m] (zero surface, no force)
_CACHE_SIZE = 32              #: step sizes whose discretisations are kept
MAGNET_MODELS = ("linear", "nonlinear")   #: the vehicle's ``magnet`` parameter


# --------------------------------------------------------------------------------------------
# discretisation
# --------------------------------------------------------------------------------------------

def hold_matrices(A, B, h, order=1):
    """Exact discretisation of ``x' = A x + B u(tau)`` for a polynomial input
    ``u(tau) = sum_j u_j tau^j / j!`` (``u_j`` the j-th derivative at the step start).

    Parameters
    ----------
    A : array_like, shape (..., n, n)
        System matrix (a stack of systems is allowed: every leading axis is a batch axis).
    B : array_like, shape (..., n, m)
        Input matrix.
    h : float
        Step size [s], > 0.
    order : int
        Degree of the input polynomial (1: a straight line).

    Returns
    -------
    Ad, G : numpy.ndarray (..., n, n) and a list of ``order + 1`` arrays (..., n, m)
        ``x(h) = Ad x(0) + sum_j G[j] u_j``, i.e. ``Ad = e^{A h}`` and
        ``G[j] = int_0^h e^{A (h - s)} B s^j / j! ds``, from one matrix exponential of the
        augmented matrix ``[[A, B, 0, ..], [0, 0, I, ..], .., [0, .., 0]] h`` (the input and
        its derivatives as a chain of integrators).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, m = A.shape[-1], B.shape[-1]
    k = int(order) + 1
    batch = np.broadcast_shapes(A.shape[:-2], B.shape[:-2])
    M = np.zeros(batch + (n + k * m, n + k * m))
    M[..., :n, :n] = A
    M[..., :n, n:n + m] = B
    for j in range(1, k):
        M[..., n + (j - 1) * m:n + j * m, n + j * m:n + (j + 1) * m] = np.eye(m)
    E = scipy.linalg.expm(M * h)
    return E[..., :n, :n], [E[..., :n, n + j * m:n + (j + 1) * m] for j in range(k)]


def foh_matrices(A, B, h):
    """:func:`hold_matrices` for a straight-line input ``u0 + u1 tau``: ``(Ad, G0, G1)``."""
    Ad, (G0, G1) = hold_matrices(A, B, h, 1)
    return Ad, G0, G1


def hermite_derivatives(z0, d0, z1, d1, h):
    """Second and third derivatives at tau = 0 of the cubic through the values ``z0``, ``z1``
    and rates ``d0``, ``d1`` at tau = 0 and tau = h (Hermite):
    ``z(tau) = z0 + d0 tau + z'' tau^2 / 2 + z''' tau^3 / 6`` (the vehicle's surface input)."""
    inv_h = 1.0 / h
    sec = (z1 - z0) * inv_h
    return ((6.0 * sec - 4.0 * d0 - 2.0 * d1) * inv_h,
            (6.0 * (d0 + d1) - 12.0 * sec) * (inv_h * inv_h))


class _StepCache(dict):
    """Discretisations per step size, at most ``_CACHE_SIZE`` of them (oldest dropped)."""

    def get_or_make(self, h, make):
        m = self.get(h)
        if m is None:
            if len(self) >= _CACHE_SIZE:
                del self[next(iter(self))]
            m = self[h] = make(h)
        return m


# --------------------------------------------------------------------------------------------
# ports
# --------------------------------------------------------------------------------------------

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


def _par(name, typ, unit, start, desc, tunable=False):
    return Port(name, "parameter", typ, unit, desc, start, "tunable" if tunable else "fixed")


def _inp(name, unit, start, desc):
    return Port(name, "input", "Real", unit, desc, start, "continuous")


def _out(name, unit, desc):
    return Port(name, "output", "Real", unit, desc, None, "continuous")


def _j(fmt, n=N_MAGNETS):
    return [fmt.format(j=j) for j in range(1, n + 1)]


# defaults of the paper's baseline run (maglev.config.defaults()), so that an FMU left at its
# start values is that run's component: 110 km/h, lead-in 4 s of travel, 6 girders of 25 m,
# lead-out 10 m, 2 cars of 7.2 m magnet base at 13.5 m (train 20.7 m long)
_V_DEFAULT = 110.0 / 3.6
_LEAD_IN_DEFAULT = max(40.0, _V_DEFAULT * 4.0)
_X_START_DEFAULT = -_LEAD_IN_DEFAULT
_X_END_DEFAULT = 6 * 25.0 + 10.0 + 20.7 + 1.0
_FADE_DEFAULT = 0.25 * _LEAD_IN_DEFAULT
_CAR0 = VehicleParams()
_OP0 = OperatingPoint.of(_CAR0)


def _car_ports():
    c = _CAR0
    return [
        _par("load", "String", "", "normal",
             "Load case of the car, sets the cabin mass (Table 1): empty 12.1 t, normal 15.5 t, "
             "full 20.0 t"),
        _par("cabin_mass", "Real", "kg", 0.0, "Cabin mass m_c; 0 = from the load case"),
        _par("cabin_inertia", "Real", "kg.m2", c.I_c, "Cabin pitch inertia I_c"),
        _par("bogie_mass", "Real", "kg", c.m_b, "Mass of each bogie m_b"),
        *[_par(f"bogie_position_{j}", "Real", "m", c.a[j - 1],
               f"Position a_{j} of bogie {j} from the cabin centre, positive forward "
               f"(front bogie first)") for j in range(1, 4)],
        _par("suspension_stiffness", "Real", "N/m", c.k_s, "Secondary suspension stiffness k_s per bogie"),
        _par("suspension_damping", "Real", "N.s/m", c.c_s, "Secondary suspension damping c_s per bogie"),
        _par("coil_resistance", "Real", "Ohm", c.R, "Circuit resistance R per magnet"),
        _par("coil_turns", "Real", "", c.N, "Number of turns N of each magnet coil"),
        _par("pole_area", "Real", "m2", c.A, "Pole area A of each magnet"),
        _par("nominal_gap", "Real", "m", c.z0, "Nominal air gap z_0"),
    ]


_CAR_KEYS = ("load", "cabin_mass", "cabin_inertia", "bogie_mass", "bogie_position_1",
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


def _car_dict(car: VehicleParams, load: str) -> dict:
    return {"load": load, "cabin_mass": float(car.m_c), "cabin_inertia": car.I_c,
            "bogie_mass": car.m_b, "bogie_position_1": car.a[0], "bogie_position_2": car.a[1],
            "bogie_position_3": car.a[2], "suspension_stiffness": car.k_s,
            "suspension_damping": car.c_s, "coil_resistance": car.R, "coil_turns": car.N,
            "pole_area": car.A, "nominal_gap": car.z0}


# --------------------------------------------------------------------------------------------
# base class
# --------------------------------------------------------------------------------------------

class Component:
    """Base of the three components (see the module docstring for the contract).

    Class attributes ``PARAMETERS``, ``INPUTS``, ``OUTPUTS`` are tuples of :class:`Port`;
    ``TUNABLE`` names the parameters that :meth:`set_parameter` accepts after construction.
    """

    PARAMETERS: tuple = ()
    INPUTS: tuple = ()
    OUTPUTS: tuple = ()
    MODEL_NAME = ""

    def __init__(self, params: dict | None = None, *, start_time: float = 0.0, **kwargs):
        given = dict(params or {})
        given.update(kwargs)
        self.params = self.resolve_parameters(given)
        self.t = check_range("start_time", start_time, unit="s")
        self.n_steps = 0
        self.status = "ok"
        self.message = ""
        self._in_index = {p.name: i for i, p in enumerate(self.INPUTS)}
        self._out_index = {p.name: i for i, p in enumerate(self.OUTPUTS)}
        self.u_set = np.array([p.start for p in self.INPUTS], dtype=float)
        self._u, self._u_stale = self.u_set, False
        self.t_set = np.full(self.u_set.size, self.t)     # when each input was last set
        self._taylor_setup()
        self._out = None
        self._cache = _StepCache()
        self._setup()

    # --- parameters ---------------------------------------------------------------------
    @classmethod
    def parameter_names(cls):
        return tuple(p.name for p in cls.PARAMETERS)

    @classmethod
    def input_names(cls):
        return tuple(p.name for p in cls.INPUTS)

    @classmethod
    def output_names(cls):
        return tuple(p.name for p in cls.OUTPUTS)

    @classmethod
    def defaults(cls) -> dict:
        return {p.name: p.start for p in cls.PARAMETERS}

    @classmethod
    def resolve_parameters(cls, given: dict) -> dict:
        """Defaults updated by ``given``; names and types checked (ranges: by the model)."""
        out = cls.defaults()
        ports = {p.name: p for p in cls.PARAMETERS}
        for name, value in given.items():
            if name not in ports:
                raise ParameterError(f"{cls.MODEL_NAME}: unknown parameter {name!r}; valid: "
                                     f"{', '.join(ports)}")
            out[name] = _coerce(cls.MODEL_NAME, ports[name], value)
        return out

    TUNABLE: tuple = ()
    #: chains (input, its rate, its second derivative, ...) of input names: from when the
    #: input was set it follows its Taylor polynomial in the chain's values as set
    DERIVATIVES: tuple = ()
    #: direct feedthrough: output name -> names of the inputs it depends on within a step
    #: (outputs not listed depend on the state only)
    FEEDTHROUGH: dict = {}

    def set_parameter(self, name: str, value) -> None:
        """Change a tunable parameter between steps (``TUNABLE``); others are refused."""
        if name not in self.TUNABLE:
            raise ParameterError(f"{self.MODEL_NAME}: parameter {name!r} is fixed after "
                                 f"initialisation (tunable: {', '.join(self.TUNABLE) or 'none'})")
        port = next(p for p in self.PARAMETERS if p.name == name)
        self._tune(name, _coerce(self.MODEL_NAME, port, value))
        self._out = None

    def _tune(self, name, value):   # pragma: no cover - overridden where TUNABLE is non-empty
        raise NotImplementedError

    # --- inputs -------------------------------------------------------------------------
    def set_input(self, name: str, value: float) -> None:
        """Set one input by name (SI)."""
        try:
            i = self._in_index[name]
        except KeyError:
            raise ParameterError(f"{self.MODEL_NAME}: unknown input {name!r}; valid: "
                                 f"{', '.join(self._in_index)}") from None
        self.u_set[i] = value
        self._inputs_set(i)

    def set_inputs(self, values, index=None) -> None:
        """Set the inputs at the component's time: all of them (``values`` in the order of
        ``INPUTS``) or those at ``index`` (input indices, ``values`` one per index)."""
        if index is None:
            v = np.asarray(values, dtype=float)
            if v.shape != self.u_set.shape:
                raise ParameterError(f"{self.MODEL_NAME}: set_inputs needs {self.u_set.size} "
                                     f"values, got shape {v.shape}")
            self.u_set[:] = v
            index = slice(None)
        else:
            self.u_set[index] = values
        self._inputs_set(index)

    def _inputs_set(self, index):
        """The inputs at ``index`` were just set: note when, and take them."""
        self.t_set[index] = self.t
        n = self.u_set.size
        every = (index.indices(n) == (0, n, 1) if isinstance(index, slice)
                 else np.size(index) == n)      # (indices of a set are distinct)
        if every:                       # all set now: one time for all (the hot path)
            self._t_all = self.t
            self._u, self._u_stale, self._out = self.u_set, False, None
        else:
            self._t_all = None
            self._move_inputs()

    def _taylor_setup(self):
        # u(t) = u_set + sum_p (T_p u_set) dt^p, dt per input = t - t_set of its chain's head:
        # T_p[chain[i], chain[i + p]] = 1 / p! (the chains of DERIVATIVES)
        n = self.u_set.size
        root = np.arange(n)
        deg = max((len(c) - 1 for c in self.DERIVATIVES), default=0)
        T = np.zeros((deg, n, n))
        for chain in self.DERIVATIVES:
            idx = [self._in_index[name] for name in chain]
            root[idx] = idx[0]
            for i in range(len(idx)):
                for p in range(1, len(idx) - i):
                    T[p - 1, idx[i], idx[i + p]] = 1.0 / math.factorial(p)
        self._taylor, self._root = T, root
        self._E, self._E_dt = None, 0.0      # E(dt) = I + sum_p T_p dt^p for the last dt
        self._t_all = self.t            # the time every input was set at, or None

    def _move_inputs(self):
        """The time or the inputs changed: ``u`` is recomputed when next used."""
        self._u_stale = True
        self._out = None

    @property
    def u(self) -> np.ndarray:
        """The inputs at the component's time (see :meth:`_inputs_now`; do not modify)."""
        if self._u_stale:
            self._u = self._inputs_now()
            self._u_stale = False
        return self._u

    def _inputs_now(self) -> np.ndarray:
        """Each input of a chain of ``DERIVATIVES`` on its Taylor polynomial from when the
        chain's head was set, the others as set."""
        us = self.u_set
        deg = self._taylor.shape[0]
        if not deg:
            return us
        if self._t_all is not None:     # one time for all inputs: u = E(dt) u_set
            dt = self.t - self._t_all
            if dt == 0.0:
                return us
            E = self._E
            if E is None or abs(dt - self._E_dt) > 1e-9 * dt:    # (dt: h but for the last bits)
                E = np.eye(us.size)
                for p in range(deg):
                    E += dt ** (p + 1) * self._taylor[p]
                self._E, self._E_dt = E, dt
            return E @ us
        dt = self.t - self.t_set[self._root]
        if not dt.any():
            return us
        u = us.copy()
        dtp = dt
        for T in self._taylor:
            u += (T @ us) * dtp
            dtp = dtp * dt
        return u

    def inputs(self) -> dict:
        return dict(zip(self._in_index, self.u.tolist()))

    # --- outputs ------------------------------------------------------------------------
    def output_vector(self) -> np.ndarray:
        """All outputs in the order of ``OUTPUTS`` (a cached array: do not modify it)."""
        if self._out is None:
            self._out = self._outputs()
        return self._out

    def outputs(self) -> dict:
        return dict(zip(self._out_index, self.output_vector().tolist()))

    def output(self, name: str) -> float:
        return float(self.output_vector()[self._out_index[name]])

    # --- stepping -----------------------------------------------------------------------
    def do_step(self, t: float, h: float) -> None:
        """Advance from ``t`` to ``t + h`` [s] with the input model of the module docstring.

        Raises
        ------
        ParameterError
            For a step size that is not a finite positive number.
        SimulationError
            If the step cannot be taken (the guideway: a port beyond the roughness profile);
            the state is then unchanged.
        """
        if not (h > 0.0 and math.isfinite(h)):
            raise ParameterError(f"{self.MODEL_NAME}: step size h = {h!r} s must be finite and > 0")
        self._advance(float(t), float(h))
        self.t = float(t) + float(h)
        self.n_steps += 1
        self._move_inputs()

    # --- state --------------------------------------------------------------------------
    def get_state(self) -> dict:
        """Deep copy of everything that evolves (numpy arrays copied)."""
        s = {"t": self.t, "n_steps": self.n_steps, "u_set": self.u_set.copy(),
             "t_set": self.t_set.copy(), "t_all": self._t_all, "status": self.status,
             "message": self.message}
        s.update(copy.deepcopy(self._state()))
        return s

    def set_state(self, s: dict) -> None:
        """Restore a state from :meth:`get_state` (copied: ``s`` may be reused)."""
        self.t = float(s["t"])
        self.n_steps = int(s["n_steps"])
        self.u_set[:] = s["u_set"]
        self.t_set[:] = s["t_set"]
        self._t_all = s["t_all"]
        self.status = s["status"]
        self.message = s["message"]
        self._restore(copy.deepcopy({k: v for k, v in s.items()
                                     if k not in _BASE_STATE}))
        self._move_inputs()

    # hooks
    def _setup(self):
        raise NotImplementedError

    def _advance(self, t, h):
        raise NotImplementedError

    def _outputs(self):
        raise NotImplementedError

    def _state(self) -> dict:
        raise NotImplementedError

    def _restore(self, s: dict):
        raise NotImplementedError

    def __repr__(self):
        return f"{type(self).__name__}(t={self.t:.6g} s, n_steps={self.n_steps}, status={self.status!r})"


_BASE_STATE = ("t", "n_steps", "u_set", "t_set", "t_all", "status", "message")


def _coerce(model, port: Port, value):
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


# --------------------------------------------------------------------------------------------
# vehicle
# --------------------------------------------------------------------------------------------

class VehicleComponent(Component):
    """One car: cabin heave and pitch, three bogies, three magnets (:class:`~maglev.vehicle.CarModel`).

    Inputs (``INPUTS``): ``surface_j`` r_j [m] and ``surface_rate_j`` r_j' [m/s] under magnet j
    (girder deflection plus roughness, positive downward), ``voltage_j`` [V] absolute coil
    voltage and ``voltage_rate_j`` [V/s] its slope (default 0), ``surface_accel_j`` [m/s^2] and
    ``surface_jerk_j`` [m/s^3] the surface's second and third derivatives (default 0). Over a
    step ``r(tau) = r + r' tau + r'' tau^2 / 2 + r''' tau^3 / 6`` (so ``r'`` is the surface
    rate in the current equation) and ``v(tau) = v + v' tau``, from where and when they were
    set until set again (the outputs after a step are at the end of these polynomials);
    ``dv = v - R i_0``.

    Outputs (``OUTPUTS``): absolute ``airgap_j = z_0 + z_bj - r_j``, ``airgap_rate_j``,
    ``current_j = i_0 + di_j``, total magnet force ``force_j = F0_j + dF_j`` on the guideway
    (downward), its rate ``force_rate_j = dF_j'`` (exact, with the current inputs),
    ``position_j = x_c(t) + a_j`` (``x_c(t) = initial_position + V t``), ``heave`` z_c,
    ``pitch`` theta_c (nose-up), ``heave_accel`` z_c'', ``pitch_accel`` theta_c'' and
    ``bogie_j`` z_bj.

    State (starts at zero, static equilibrium): the 10 mechanical deviations of
    :mod:`maglev.vehicle` and, for each magnet, instead of the current the flux deviation::

        phi_j = di_j - (i_0 / z_0) dz_j,     dF_j = k_i phi_j  (k_i i_0 / z_0 = k_z)
        L_0 phi_j' = dv_j - R di_j,          di_j = phi_j + (i_0 / z_0)(z_bj - r_j)

    (the current equation of :mod:`maglev.vehicle` rewritten: the same model). The flux, and so
    the force, is what stays continuous when the master sets a surface that differs from the
    end of the previous step's straight line; the current and the gap follow the new surface at
    once, as in a real magnet. The surface rate then enters only as the slope of r, so that even
    a master that extrapolates with the instantaneous rates couples to second order. Direct
    feedthrough: airgap and current from the surface, airgap_rate from the surface rate,
    force_rate from the voltage and the surface; the force depends on the state only.

    Nonlinear magnet (``magnet = "nonlinear"``): force mu0 N^2 A i^2 / (4 z^2) and inductance
    L(z) = mu0 N^2 A / (2 z) at gap z = z_0 + dz_j, from the same operating point. The same
    state is then the exact flux, L(z) i = L_0 (i_0 + phi_j), so that::

        F_j = F0_j (1 + phi_j / i_0)^2 = F0_j + k_i phi_j + F0_j phi_j^2 / i_0^2
        di_j = phi_j + (i_0 / z_0) dz_j + phi_j dz_j / z_0,     L_0 phi_j' = dv_j - R di_j

    (no singularity at z = 0: the force depends on the flux only), the linear model plus the
    remainder ``E n``, n = [phi_j dz_j / z_0, phi_j^2]. A step is the linear magnet's exact
    step plus the remainder integrated through the same matrix exponentials as the quadratic
    through its values at tau = 0, h/2, h (those from the corrected states, three fixed-point
    passes): fourth order in h, 1.3e-7 of the gap swing at 6 ms (``tests/test_magnet.py``).

    After every step the gap is checked at the step end: ``z_0 + dz_j <= 0`` sets
    ``status = "gap_closed"`` and a message naming the magnet, the time and x (the model is
    linear and keeps going; the master decides).
    """

    MODEL_NAME = "MaglevVehicle"
    PARAMETERS = tuple(_car_ports() + [
        _par("speed", "Real", "m/s", _V_DEFAULT, "Train speed V (constant)", tunable=True),
        _par("initial_position", "Real", "m", _X_START_DEFAULT - _CAR0.a[0],
             "Track position x_c of the car centre at t = 0 (the default puts the front magnet "
             "of the baseline run's first car at the lead-in start)"),
        _par("magnet", "String", "", "linear",
             "Magnet model: 'linear' (linearised at the static-load operating point, exact "
             "discretisation) or 'nonlinear' (force mu0 N^2 A i^2 / (4 z^2), inductance "
             "mu0 N^2 A / (2 z), from the same operating point)"),
    ])
    INPUTS = tuple(
        [_inp(n, "m", 0.0, f"Guideway surface under magnet {j} (girder deflection + roughness), "
                           f"positive downward") for j, n in enumerate(_j("surface_{j}"), 1)]
        + [_inp(n, "m/s", 0.0, f"Rate of surface_{j}, used as its slope over the step")
           for j, n in enumerate(_j("surface_rate_{j}"), 1)]
        + [_inp(n, "V", float(_OP0.v0[j - 1]),
                f"Absolute coil voltage of magnet {j} (start: R i_0 of the normal-load car)")
           for j, n in enumerate(_j("voltage_{j}"), 1)]
        + [_inp(n, "V/s", 0.0, f"Slope of voltage_{j} over the step (optional)")
           for j, n in enumerate(_j("voltage_rate_{j}"), 1)]
        + [_inp(n, "m/s2", 0.0, f"Second derivative of surface_{j} (optional)")
           for j, n in enumerate(_j("surface_accel_{j}"), 1)]
        + [_inp(n, "m/s3", 0.0, f"Third derivative of surface_{j} (optional)")
           for j, n in enumerate(_j("surface_jerk_{j}"), 1)])
    OUTPUTS = tuple(
        [_out(n, "m", f"Air gap of magnet {j}, absolute (z_0 at equilibrium)")
         for j, n in enumerate(_j("airgap_{j}"), 1)]
        + [_out(n, "m/s", f"Rate of airgap_{j}") for j, n in enumerate(_j("airgap_rate_{j}"), 1)]
        + [_out(n, "A", f"Coil current of magnet {j}, absolute (i_0 + di)")
           for j, n in enumerate(_j("current_{j}"), 1)]
        + [_out(n, "N", f"Total force of magnet {j} on the guideway (F0 + dF), downward")
           for j, n in enumerate(_j("force_{j}"), 1)]
        + [_out(n, "N/s", f"Rate of force_{j} (exact, from the state derivative)")
           for j, n in enumerate(_j("force_rate_{j}"), 1)]
        + [_out(n, "m", f"Track position x_j of magnet {j} (front bogie is 1)")
           for j, n in enumerate(_j("position_{j}"), 1)]
        + [_out("heave", "m", "Cabin heave z_c from equilibrium, positive downward"),
           _out("pitch", "rad", "Cabin pitch theta_c, positive nose-up"),
           _out("heave_accel", "m/s2", "Cabin heave acceleration z_c''"),
           _out("pitch_accel", "rad/s2", "Cabin pitch acceleration theta_c''")]
        + [_out(n, "m", f"Bogie {j} displacement z_b{j} from equilibrium, positive downward")
           for j, n in enumerate(_j("bogie_{j}"), 1)])
    TUNABLE = ("speed",)
    DERIVATIVES = (tuple((f"surface_{j}", f"surface_rate_{j}", f"surface_accel_{j}",
                          f"surface_jerk_{j}") for j in (1, 2, 3))
                   + tuple((f"voltage_{j}", f"voltage_rate_{j}") for j in (1, 2, 3)))
    #: direct feedthrough: output -> the inputs it depends on without delay
    FEEDTHROUGH = {
        **{f"airgap_{j}": (f"surface_{j}",) for j in range(1, 4)},
        **{f"airgap_rate_{j}": (f"surface_rate_{j}",) for j in range(1, 4)},
        **{f"current_{j}": (f"surface_{j}",) for j in range(1, 4)},
        **{f"force_rate_{j}": (f"surface_{j}", f"voltage_{j}") for j in range(1, 4)},
    }

    def _setup(self):
        p = self.params
        self.car = car = CarModel.of(car_params(p))
        self.op = op = car.op
        self.v0 = op.v0.copy()
        self.V = check_range(f"{self.MODEL_NAME}.speed", p["speed"], 0.0, 500.0 / 3.6, unit="m/s")
        self.a = np.asarray(car.params.a)
        # z = [xf (13), r, r', dv, v', r'', r'''] that the step and output matrices act on,
        # with xf = [z_c, theta_c, z_b (3), their rates (5), phi (3)] a view of it
        self._zu = np.zeros(31)
        # position x_c(t) = x_ref + V (t - t_ref); (x_ref, t_ref) move when V is tuned
        self.x_ref = check_range(f"{self.MODEL_NAME}.initial_position", p["initial_position"],
                                 unit="m")
        self.t_ref = 0.0
        # physical state x = P xf - Eg r (di = phi + g (z_b - r)); xf' without r'
        g = np.diag(op.i0 / op.z0)
        Eg = np.zeros((13, 3))
        Eg[10:13] = g
        P = np.eye(13)
        P[10:13, 2:5] = g
        Pi = np.eye(13)
        Pi[10:13, 2:5] = -g
        A = car.A
        self._Af = Pi @ A @ P
        self._Bf = np.hstack([Pi @ car.Bv, Pi @ (car.Br - A @ Eg)])      # inputs [dv, r]
        # z = [xf (13), r (3), r' (3), dv (3), v' (3), r'' (3), r''' (3)]; Tx z = physical x
        nz = 31
        S = np.eye(nz)
        Tx = np.hstack([P, -Eg, np.zeros((13, 15))])
        self._D = A @ Tx + np.hstack([np.zeros((13, 13)), car.Br, car.Brd, car.Bv,
                                      np.zeros((13, 9))])               # x' = D z
        zb, zbd, phi = S[2:5], S[7:10], S[10:13]
        r, rd, dv = S[13:16], S[16:19], S[19:22]
        kz, ki = np.diag(op.k_z), np.diag(op.k_i)
        di = phi + g @ (zb - r)
        rows = [zb - r, zbd - rd, di, ki @ phi, ki @ (dv - op.R * di) / op.L0,
                np.zeros((3, nz)), S[0:1], S[1:2], self._D[5:7], zb]
        self._C = np.vstack(rows)
        self._c0 = np.concatenate([np.full(3, op.z0), np.zeros(3), op.i0, op.F0, np.zeros(3),
                                   self.a, np.zeros(7)])
        self._pos = slice(15, 18)
        self._P, self._Pi, self._Eg = P, Pi, Eg
        self.nonlinear = check_choice(f"{self.MODEL_NAME}.magnet", p["magnet"],
                                      MAGNET_MODELS) == "nonlinear"
        # the nonlinear magnet's remainder enters xf' as E n, n = [phi dz / z0, phi^2] (6):
        # in L0 phi' = dv - R di (di = phi + g dz + phi dz / z0) and in m_b z_b'' = f - dF
        # (dF = k_i phi + F0 phi^2 / i0^2); see the class docstring
        E = np.zeros((13, 6))
        E[10:13, 0:3] = -op.R / op.L0 * np.eye(3)
        E[7:10, 3:6] = np.diag(-op.F0 / (car.params.m_b * op.i0 ** 2))
        self._E = E
        self._F0_i02 = op.F0 / op.i0 ** 2

    def _make_step(self, h):
        # inputs over the step: dv(tau) = dv + v' tau, r(tau) = r + r' tau + r'' tau^2 / 2
        # + r''' tau^3 / 6; rows: xf(h) = M z, then the gap fluctuation at the step end,
        # z_b(h) - r(h)
        Ad, G = hold_matrices(self._Af, self._Bf, h, 3)
        r, v = slice(3, 6), slice(0, 3)
        M = np.hstack([Ad, G[0][:, r], G[1][:, r], G[0][:, v], G[1][:, v], G[2][:, r],
                       G[3][:, r]])
        S = np.zeros((3, 31))
        I3 = np.eye(3)
        S[:, 13:16], S[:, 16:19] = -I3, -h * I3
        S[:, 25:28], S[:, 28:31] = -h * h / 2 * I3, -h ** 3 / 6 * I3
        return np.vstack([M, M[2:5] + S])

    @property
    def xf(self) -> np.ndarray:
        """The state vector (a view; see the class docstring)."""
        return self._zu[:13]

    @xf.setter
    def xf(self, value):
        self._zu[:13] = value

    def _z(self):
        # filled in place (the hot path); dv by subtraction, so that v = R i0 gives exactly 0
        z, u = self._zu, self.u
        z[13:19] = u[0:6]
        np.subtract(u[6:9], self.v0, out=z[19:22])
        z[22:31] = u[9:18]
        return z

    @property
    def x(self) -> np.ndarray:
        """Physical state of :mod:`maglev.vehicle` (13,), currents with the current surface input."""
        x = self._P @ self.xf - self._Eg @ self.u[0:3]
        if self.nonlinear:
            x[10:13] += self.xf[10:13] * (x[2:5] - self.u[0:3]) / self.op.z0
        return x

    def set_physical_state(self, x) -> None:
        """Set the state from the physical state of :mod:`maglev.vehicle` (with the current inputs)."""
        x = np.asarray(x, dtype=float)
        xf = self._Pi @ (x + self._Eg @ self.u[0:3])
        if self.nonlinear:
            xf[10:13] /= 1.0 + (x[2:5] - self.u[0:3]) / self.op.z0
        self.xf = xf
        self._out = None

    def _make_step_nonlinear(self, h):
        # the linear step to h and to h / 2 (rows of _make_step) and the weights of the
        # remainder n(s) = n0 + n1 s + n2 s^2 / 2 over the step, int e^{A (t - s)} E s^j / j! ds
        half = self._make_step(0.5 * h)[:13]
        full = self._make_step(h)[:13]
        _, Gh = hold_matrices(self._Af, self._E, 0.5 * h, 2)
        _, Gf = hold_matrices(self._Af, self._E, h, 2)
        return full, half, np.hstack(Gf), np.hstack(Gh)

    def _remainder(self, xf, r):
        """n = [phi dz / z0, phi^2] of the nonlinear magnet at state ``xf`` and surface ``r``."""
        phi = xf[10:13]
        return np.concatenate([phi * (xf[2:5] - r) / self.op.z0, phi * phi])

    def _advance_nonlinear(self, t, h):
        # exponential integrator: the linear part exactly (as the linear magnet), the
        # remainder n (quadratic in the deviations) as the quadratic through its values at
        # tau = 0, h/2, h, those at h/2 and h from the corrected states (fixed point, 3 passes)
        full, half, Gf, Gh = self._cache.get_or_make(h, self._make_step_nonlinear)
        z = self._z()
        r0, r1, r2, r3 = z[13:16], z[16:19], z[25:28], z[28:31]

        def surf(s):
            return r0 + s * (r1 + s * (r2 / 2.0 + s * r3 / 6.0))
        rh, rf = surf(0.5 * h), surf(h)
        xh_lin, xf_lin = half @ z, full @ z
        n0 = self._remainder(z[:13], r0)
        xh, xe = xh_lin, xf_lin
        for _ in range(3):
            nh, nf = self._remainder(xh, rh), self._remainder(xe, rf)
            c = np.concatenate([n0, (4.0 * nh - 3.0 * n0 - nf) / h,
                                4.0 * (n0 - 2.0 * nh + nf) / (h * h)])
            xh, xe = xh_lin + Gh @ c, xf_lin + Gf @ c
        return xe, xe[2:5] - rf

    def _advance(self, t, h):
        if self.nonlinear:
            self.xf, dz = self._advance_nonlinear(t, h)
            dz = dz.tolist()
        else:
            res = self._cache.get_or_make(h, self._make_step) @ self._z()
            self.xf = res[:13]
            dz = res[13:].tolist()
        if self.status == "ok":
            if min(dz) <= -self.op.z0:
                j = dz.index(min(dz))
                te = t + h
                self.status = "gap_closed"
                self.message = (f"magnet {j + 1} touched the rail at t = {te:.4f} s, x = "
                                f"{self._xc(te) + self.a[j]:.2f} m (gap fluctuation "
                                f"{dz[j] * 1e3:.3f} mm)")

    def _xc(self, t):
        return self.x_ref + self.V * (t - self.t_ref)

    def _outputs(self):
        z = self._z()
        out = self._C @ z + self._c0
        out[self._pos] += self._xc(self.t)
        if self.nonlinear:
            op, phi = self.op, z[10:13]
            dz = z[2:5] - z[13:16]
            out[6:9] += phi * dz / op.z0                       # di = phi + g dz + phi dz / z0
            out[9:12] += self._F0_i02 * phi * phi              # dF = k_i phi + F0 phi^2 / i0^2
            di = out[6:9] - op.i0
            out[12:15] = (op.k_i + 2.0 * self._F0_i02 * phi) * (z[19:22] - op.R * di) / op.L0
        return out

    def derivative(self) -> np.ndarray:
        """State derivative x' (13,) with the current inputs (the physical state of
        :mod:`maglev.vehicle`; with the nonlinear magnet its di_j' and z_bj'')."""
        z = self._z()
        xd = self._D @ z
        if self.nonlinear:
            op, phi = self.op, z[10:13]
            dz, dzd = z[2:5] - z[13:16], z[7:10] - z[16:19]
            xd[7:10] -= self._F0_i02 * phi * phi / self.car.params.m_b
            di = phi + (op.i0 / op.z0) * dz + phi * dz / op.z0
            phid = (z[19:22] - op.R * di) / op.L0
            xd[10:13] = phid * (1.0 + dz / op.z0) + (op.i0 + phi) * dzd / op.z0
        return xd

    def _tune(self, name, value):
        V = check_range(f"{self.MODEL_NAME}.speed", value, 0.0, 500.0 / 3.6, unit="m/s")
        self.x_ref, self.t_ref, self.V = self._xc(self.t), self.t, V

    def _state(self):
        return {"xf": self.xf.copy(), "V": self.V, "x_ref": self.x_ref, "t_ref": self.t_ref}

    def _restore(self, s):
        self.xf = np.array(s["xf"], dtype=float)
        self.V, self.x_ref, self.t_ref = s["V"], s["x_ref"], s["t_ref"]


# --------------------------------------------------------------------------------------------
# controller
# --------------------------------------------------------------------------------------------

class _LinearController(Component):
    """What the LQG and the PID components share: a linear law stepped exactly.

    A subclass's ``_design`` sets the step matrices (``_make_step``), the output map ``_C``,
    ``_c0`` and the state ``xi``; ``_z`` gathers ``[xi, inputs]``. Changing a tunable
    parameter re-designs the law and keeps the state (a failed re-design restores the old
    parameters), and the tuned values travel with the FMU state.
    """

    def _advance(self, t, h):
        self.xi = self._cache.get_or_make(h, self._make_step) @ self._z()

    def _outputs(self):
        return self._C @ self._z() + self._c0

    def _tune(self, name, value):
        old = dict(self.params)
        self.params[name] = value
        try:
            self._design()
        except Exception:
            self.params = old
            self._design()
            raise

    def _state(self):
        return {"xi": self.xi.copy(), "tuned": {k: self.params[k] for k in self.TUNABLE}}

    def _restore(self, s):
        tuned = s["tuned"]
        if any(self.params[k] != tuned[k] for k in self.TUNABLE):
            self.params.update(tuned)
            self._design()
        self.xi = np.array(s["xi"], dtype=float)


class ControllerComponent(_LinearController):
    """The LQG levitation controller of one car (paper section 3.1, spec section 6).

    Designed at construction with :func:`~maglev.controller.design_lqg` for the car of its own
    parameters (the same names as the vehicle's, so it is designed for the same operating
    point) and the weights of ``preset``/``softness``/``gap_ref``/``accel_ref``.

    Inputs per the controller contract (``interfaces.md``): ``airgap_j`` [m],
    ``airgap_rate_j`` [m/s], ``current_j`` [A] (declared, unused by the LQG). Over a step the gap
    is taken as ``airgap + airgap_rate tau`` (from where and when it was set, until set again)
    and the rate held. Observer::

        x_hat' = (A - B G - L C) x_hat + L y,   y = [dz_1, dz_1', dz_2, dz_2', dz_3, dz_3']

    with ``dz_j = airgap_j - z_0``. Outputs: ``voltage_j = R i_0 + u_j``, ``u = -G x_hat``, and
    ``voltage_rate_j = -G x_hat'`` (exact, with the current inputs). At the nominal point (gap
    z_0, no motion) the state stays zero and the output is R i_0.

    State: ``xi = x_hat - L_r dz`` (``L_r`` the columns of L on the gap rates), which obeys
    ``xi' = Ac xi + (Ac L_r + L_z) dz`` (the same observer, the rate measurement integrated
    once). It stays continuous when the master sets a gap that differs from the end of the
    previous step's straight line: x_hat then moves with the measured gap at once, as the
    observer's response to that gap change (whose rate is an impulse) is. So the held rate never
    enters the integration, which keeps an extrapolating master second order. Direct
    feedthrough: ``voltage_j`` from every airgap, ``voltage_rate_j`` from every airgap and
    airgap rate.

    ``preset``, ``softness``, ``gap_ref`` and ``accel_ref`` are tunable: changing one re-designs
    the gains and keeps x_hat.
    """

    MODEL_NAME = "MaglevLQGController"
    PARAMETERS = tuple(_car_ports() + [
        _par("preset", "String", "", "paper",
             "LQG tuning preset: 'paper' (soft loop, section 8 of the paper) or 'robust'",
             tunable=True),
        _par("softness", "Real", "", -1.0,
             "Tuning between robust (0) and the softest (1; paper: 0.55), log-linear; "
             "-1 = the preset's", tunable=True),
        _par("gap_ref", "Real", "m", LQGWeights().gap_ref,
             "LQR weight: gap fluctuation that costs as much as voltage_ref", tunable=True),
        _par("accel_ref", "Real", "m/s2", LQGWeights().accel_ref,
             "LQR weight: cabin heave acceleration of the same cost", tunable=True),
    ])
    INPUTS = tuple(
        [_inp(n, "m", _CAR0.z0, f"Air gap of magnet {j} (z_0 at nominal)")
         for j, n in enumerate(_j("airgap_{j}"), 1)]
        + [_inp(n, "m/s", 0.0, f"Time derivative of airgap_{j}")
           for j, n in enumerate(_j("airgap_rate_{j}"), 1)]
        + [_inp(n, "A", float(_OP0.i0[j - 1]),
                f"Coil current of magnet {j} (not used by the LQG)")
           for j, n in enumerate(_j("current_{j}"), 1)])
    OUTPUTS = tuple(
        [_out(n, "V", f"Coil voltage commanded to magnet {j} (R i_0 at nominal)")
         for j, n in enumerate(_j("voltage_{j}"), 1)]
        + [_out(n, "V/s", f"Rate of voltage_{j} (exact, from the observer derivative)")
           for j, n in enumerate(_j("voltage_rate_{j}"), 1)])
    TUNABLE = ("preset", "softness", "gap_ref", "accel_ref")
    DERIVATIVES = tuple((f"airgap_{j}", f"airgap_rate_{j}") for j in (1, 2, 3))
    FEEDTHROUGH = {**{f"voltage_{j}": tuple(_j("airgap_{j}")) for j in range(1, 4)},
                   **{f"voltage_rate_{j}": tuple(_j("airgap_{j}") + _j("airgap_rate_{j}"))
                      for j in range(1, 4)}}

    def _setup(self):
        self.car_params = car_params(self.params)
        self.xi = None
        self._design()

    def weights(self) -> LQGWeights:
        p = self.params
        check_choice(f"{self.MODEL_NAME}.preset", p["preset"], ("paper", "robust"))
        s = check_range(f"{self.MODEL_NAME}.softness", p["softness"], -1.0, 1.0)
        kw = dict(gap_ref=p["gap_ref"], accel_ref=p["accel_ref"])
        return LQGWeights.preset(p["preset"], **kw) if s < 0 else LQGWeights.from_softness(s, **kw)

    def _design(self):
        xh = None if self.xi is None else self.xh          # kept through a re-design
        self.lqg = lqg = design_lqg(self.car_params, self.weights())
        self.op = op = lqg.plant.op
        self.z0 = op.z0
        self.v0 = op.v0.copy()
        Ac, L, G = lqg.Ac, lqg.L, lqg.G
        n = Ac.shape[0]
        Lz, Lr = L[:, 0::2], L[:, 1::2]                    # y = [dz1, dz1', dz2, ...]
        self._Lr = Lr
        self._Bxi = Ac @ Lr + Lz                           # xi' = Ac xi + Bxi dz
        # z = [xi (n), dz (3), dz' (3)]; x_hat = xi + Lr dz; x_hat' = Ac xi + Bxi dz + Lr dz'
        Xh = np.hstack([np.eye(n), Lr, np.zeros((n, 3))])
        Xhd = np.hstack([Ac, self._Bxi, Lr])
        self._C = np.vstack([-G @ Xh, -G @ Xhd])
        self._c0 = np.concatenate([self.v0, np.zeros(3)])
        self._Xh = Xh
        self._cache.clear()
        if getattr(self, "_zu", None) is None or self._zu.size != n + 6:
            # z = [xi (n), dz, dz'] that the step and output matrices act on (xi a view)
            self._zu, self._n = np.zeros(n + 6), n
        self.xi = np.zeros(n) if xh is None else xh - Lr @ (self.u[0:3] - self.z0)

    @property
    def xi(self):
        """Observer state xi = x_hat - L_r dz (a view; see the class docstring)."""
        zu = getattr(self, "_zu", None)
        return None if zu is None else zu[:self._n]

    @xi.setter
    def xi(self, value):
        if value is not None:
            self._zu[:self._n] = value

    @property
    def xh(self) -> np.ndarray:
        """Observer state x_hat (with the current gap inputs)."""
        return self._Xh @ self._z()

    def set_observer_state(self, xh) -> None:
        """Set x_hat (with the current gap inputs)."""
        self.xi = np.asarray(xh, dtype=float) - self._Lr @ (self.u[0:3] - self.z0)
        self._out = None

    def _make_step(self, h):
        # dz(tau) = dz + dz' tau: xi+ = Ad xi + G0 dz + G1 dz'
        Ad, G0, G1 = foh_matrices(self.lqg.Ac, self._Bxi, h)
        return np.hstack([Ad, G0, G1])

    def _z(self):
        # filled in place (the hot path); dz by subtraction: exactly 0 at the nominal gap
        z, u, n = self._zu, self.u, self._n
        np.subtract(u[0:3], self.z0, out=z[n:n + 3])
        z[n + 3:] = u[3:6]
        return z


class PIDControllerComponent(_LinearController):
    """The PID levitation controller of one car (:mod:`maglev.pid`): decentralised, per
    magnet an outer gap loop (PID on the gap and gap rate), an inner current loop, a voltage
    amplifier lag and the feed-forward of the nominal voltage R i_0.

    Parameters: the car's (the same names as the vehicle's: R, i_0 and z_0 come from them)
    and the gains ``kp`` [A/m], ``kd`` [A s/m], ``ki`` [A/(m s)], ``kc`` [V/A], ``tau_a`` [s]
    (:class:`~maglev.pid.PIDGains`), all gains tunable between steps (the state is kept).

    Inputs per the controller contract (``interfaces.md``): ``airgap_j`` [m],
    ``airgap_rate_j`` [m/s], ``current_j`` [A]. Over a step the gap is taken as
    ``airgap + airgap_rate tau`` and the current held (the contract has no current rate).
    Outputs: ``voltage_j = R i_0 + dv_j`` and ``voltage_rate_j = dv_j'`` (exact, with the
    current inputs: the law has no direct feedthrough, its voltage is a state).

    State: the law's ``xc = [eta (3), dv (3)]`` of :func:`~maglev.pid.pid_law` as
    ``xi = xc - B_d dz`` (``B_d`` its columns on the gap rates), which obeys
    ``xi' = Ac xi + (Ac B_d + B_z) dz + B_i di``: the gap rate enters only as the slope of the
    gap, as in the LQG's observer, so the held rate never enters the integration. Direct
    feedthrough: ``voltage_j`` from ``airgap_j`` (through ``B_d dz``), ``voltage_rate_j`` from
    the gap, gap rate and current of magnet j.
    """

    MODEL_NAME = "MaglevPIDController"
    PARAMETERS = tuple(_car_ports() + [
        _par("kp", "Real", "A/m", PIDGains().kp,
             "Gap gain: reference current per metre of gap opening; 0 = KP_RATIO i_0 / z_0 of "
             "the car (scheduled on the load)", tunable=True),
        _par("kd", "Real", "A.s/m", PIDGains().kd, "Gap-rate gain", tunable=True),
        _par("ki", "Real", "A/(m.s)", PIDGains().ki,
             "Integral gain on the gap (0: a PD)", tunable=True),
        _par("kc", "Real", "V/A", PIDGains().kc, "Current-loop gain", tunable=True),
        _par("tau_a", "Real", "s", PIDGains().tau_a,
             "Time constant of the voltage amplifier", tunable=True),
    ])
    INPUTS = ControllerComponent.INPUTS[:6] + tuple(
        _inp(n, "A", float(_OP0.i0[j - 1]), f"Coil current of magnet {j}")
        for j, n in enumerate(_j("current_{j}"), 1))
    OUTPUTS = tuple(
        [_out(n, "V", f"Coil voltage commanded to magnet {j} (R i_0 at nominal)")
         for j, n in enumerate(_j("voltage_{j}"), 1)]
        + [_out(n, "V/s", f"Rate of voltage_{j} (exact, from the controller state derivative)")
           for j, n in enumerate(_j("voltage_rate_{j}"), 1)])
    TUNABLE = GAIN_NAMES
    DERIVATIVES = tuple((f"airgap_{j}", f"airgap_rate_{j}") for j in (1, 2, 3))
    FEEDTHROUGH = {**{f"voltage_{j}": (f"airgap_{j}",) for j in range(1, 4)},
                   **{f"voltage_rate_{j}": (f"airgap_{j}", f"airgap_rate_{j}", f"current_{j}")
                      for j in range(1, 4)}}

    def _setup(self):
        self.car_params = car_params(self.params)
        self.op = op = OperatingPoint.of(self.car_params)
        self.z0, self.i0, self.v0 = op.z0, op.i0.copy(), op.v0.copy()
        self.xi = None
        self._design()

    def gains(self) -> PIDGains:
        return PIDGains(**{k: self.params[k] for k in GAIN_NAMES})

    def _design(self):
        xc = None if self.xi is None else self.xc            # kept through a change of gains
        self.law = law = pid_law(self.gains(), self.car_params)
        Ac, Bc, Cc = law.Ac, law.Bc, law.Cc
        Bz, Bd, Bi = Bc[:, 0:3], Bc[:, 3:6], Bc[:, 6:9]
        self._Bd = Bd
        self._Bxi = np.hstack([Ac @ Bd + Bz, Bi])          # xi' = Ac xi + Bxi [dz, di]
        # z = [xi (6), dz (3), dz' (3), di (3)]; xc = xi + Bd dz; xc' = Ac xc + Bc y
        Xc = np.hstack([np.eye(6), Bd, np.zeros((6, 6))])
        Xcd = np.hstack([Ac, Ac @ Bd + Bz, Bd, Bi])
        self._C = np.vstack([Cc @ Xc, Cc @ Xcd])
        self._c0 = np.concatenate([self.v0, np.zeros(3)])
        self._Xc = Xc
        # the current's rate over a step, from the coil equation with the controller's own
        # voltage: L_0 di' = dv - R di + L_0 (i_0 / z_0) dz' (the contract has no current rate;
        # holding the current would make the current loop's link first order)
        op = self.op
        Di = np.zeros((3, 15))
        Di += Cc @ Xc / op.L0
        Di[:, 12:15] -= np.eye(3) * op.R / op.L0
        Di[:, 9:12] += np.diag(op.i0 / op.z0)
        self._Di = Di
        self._cache.clear()
        if getattr(self, "_zu", None) is None:
            self._zu = np.zeros(15)
        self.xi = np.zeros(6) if xc is None else xc - Bd @ (self.u[0:3] - self.z0)

    @property
    def xi(self):
        """Controller state xi = xc - B_d dz (a view; see the class docstring)."""
        zu = getattr(self, "_zu", None)
        return None if zu is None else zu[:6]

    @xi.setter
    def xi(self, value):
        if value is not None:
            self._zu[:6] = value

    @property
    def xc(self) -> np.ndarray:
        """The law's state [eta (3) m s, dv (3) V] (with the current gap inputs)."""
        return self._Xc @ self._z()

    def _make_step(self, h):
        # dz(tau) = dz + dz' tau, di(tau) = di + di' tau with di' = D z from the coil
        # equation: xi+ = Ad xi + G0 [dz, di] + G1 [dz', D z]
        Ad, G0, G1 = foh_matrices(self.law.Ac, self._Bxi, h)
        M = np.hstack([Ad, G0[:, 0:3], G1[:, 0:3], G0[:, 3:6]])
        return M + G1[:, 3:6] @ self._Di

    def _z(self):
        # filled in place; deviations by subtraction: exactly 0 at the nominal point
        z, u = self._zu, self.u
        np.subtract(u[0:3], self.z0, out=z[6:9])
        z[9:12] = u[3:6]
        np.subtract(u[6:9], self.i0, out=z[12:15])
        return z


# --------------------------------------------------------------------------------------------
# guideway
# --------------------------------------------------------------------------------------------

#: [m] positions closer than this to the last evaluated ones share its mode shapes (1e-10 m
#: moves a shape by 1e-10 of its largest slope times its amplitude: far below any output's
#: accuracy, and 10^4 times the round-off of x = x_0 + V t at x ~ 300 m)
POSITION_MATCH = 1e-10
_UNUSED_HALF = UNUSED_POSITION / 2          # below it a port is unused


class GuidewayComponent(Component):
    """A line of girders on rigid piers with rigid lead-in/out, plus roughness, 12 magnet ports.

    Built exactly as :func:`maglev.scenario.build` builds the guideway and the roughness of a
    run with the same configuration (girder parameters, modes computed or read from
    ``modes_file``, roughness zero before ``roughness_start`` and :func:`~maglev.roughness.make_profile`
    over ``[roughness_start, roughness_end]`` with ``fade_in_length``).

    Ports k = 1..12 (car c, magnet j: k = 3 (c - 1) + j). Inputs: ``force_k`` [N] downward on
    the girder, ``force_rate_k`` [N/s] its slope (default 0), ``position_k`` [m]. An unused port
    keeps force 0 and position -1e6 m: zero surface, no force, no error. A used port moves on
    at ``speed`` from where and when it was set (``x + V (t - t_set)``) until it is set again,
    so the outputs after a step are at the magnets' positions at the step end.

    Outputs: ``surface_k = Phi(x_k) q + z_r(x_k)``, ``surface_rate_k = Phi q' + V (dPhi q +
    z_r'(x_k))``, and ``midspan_m`` (m = 1..60, girder by girder, span by span) the deflection
    at each span's midspan (0 for spans that do not exist).

    Step: the modal oscillators ``q'' + 2 xi w q' + w^2 q = Q(t)`` with ``Q`` linear in time
    between ``Q(0) = Phi(x)^T F`` and ``Q(h) = Phi(x + V h)^T (F + F' h)`` (the forces move at
    speed V over the step), integrated exactly per mode (vectorised 2x2 blocks). A port beyond
    ``roughness_end`` makes :meth:`do_step` raise :class:`~maglev.errors.SimulationError`
    naming the port and x.
    """

    MODEL_NAME = "MaglevGuideway"
    PARAMETERS = (
        _par("girders", "Integer", "", 6,
             f"Number of girders (girders * spans_per_girder <= {MAX_SPANS})"),
        _par("spans_per_girder", "Integer", "", 1,
             "Equal spans per girder: 1 simply supported, 2 or 3 continuous"),
        _par("span_length", "Real", "m", 25.0, "Span length L"),
        _par("deflection_ratio", "Real", "", 1500.0,
             "Deflection ratio L/delta under 359 kN at midspan of one simple span (sets EI)"),
        _par("damping_ratio", "Real", "", 0.01, "Modal damping ratio xi of every mode",
             tunable=True),
        _par("rigid", "Boolean", "", False, "Rigid ground: no girder deflection"),
        _par("modes_file", "String", "", "",
             "Modal data file (frequencies and sampled shapes); '' = computed modes"),
        _par("modes_per_span", "Integer", "", 6, "Modes per span of a computed girder"),
        _par("mass_per_length", "Real", "kg/m", 0.0, "Girder mass per length; 0 = Table 2"),
        _par("roughness_level", "String", "", "normal",
             "Roughness level: none, fair (2.1 mm), normal (4.1 mm), poor (6.1 mm), "
             "file (roughness_file as given)"),
        _par("roughness_seed", "Integer", "", 1, "Seed of the synthetic roughness profile"),
        _par("roughness_file", "String", "", "", "Roughness CSV (x_m, z_m); '' = synthetic"),
        _par("roughness_psd", "String", "", "fra-white",
             "PSD shape of the synthetic profile: fra-white or fra"),
        _par("speed", "Real", "m/s", _V_DEFAULT, "Train speed V (constant)", tunable=True),
        _par("roughness_start", "Real", "m", _X_START_DEFAULT,
             "Track position where the roughness fades in from zero (0 before it)"),
        _par("roughness_end", "Real", "m", _X_END_DEFAULT,
             "End of the roughness profile; a port beyond it is an error"),
        _par("fade_in_length", "Real", "m", _FADE_DEFAULT,
             "Length of the roughness fade-in from roughness_start"),
    )
    INPUTS = tuple(
        [_inp(f"force_{k}", "N", 0.0, f"Force of magnet port {k} on the girder, downward")
         for k in range(1, N_PORTS + 1)]
        + [_inp(f"force_rate_{k}", "N/s", 0.0, f"Slope of force_{k} over the step (optional)")
           for k in range(1, N_PORTS + 1)]
        + [_inp(f"position_{k}", "m", UNUSED_POSITION,
                f"Track position of magnet port {k} (-1e6 = unused)")
           for k in range(1, N_PORTS + 1)])
    OUTPUTS = tuple(
        [_out(f"surface_{k}", "m", f"Guideway surface under port {k}: girder deflection + "
                                   f"roughness, positive downward") for k in range(1, N_PORTS + 1)]
        + [_out(f"surface_rate_{k}", "m/s", f"Rate of surface_{k} seen by the moving magnet")
           for k in range(1, N_PORTS + 1)]
        + [_out(f"midspan_{m}", "m", f"Deflection at midspan of span {m} (girder by girder; "
                                     f"0 if the span does not exist)")
           for m in range(1, MAX_SPANS + 1)])
    TUNABLE = ("speed", "damping_ratio")
    DERIVATIVES = tuple((f"force_{k}", f"force_rate_{k}") for k in range(1, N_PORTS + 1))
    FEEDTHROUGH = {**{f"surface_{k}": (f"position_{k}",) for k in range(1, N_PORTS + 1)},
                   **{f"surface_rate_{k}": (f"position_{k}",) for k in range(1, N_PORTS + 1)}}

    def _setup(self):
        from .guideway import GuidewayLine
        from .modes import girder_modes, read_modes_file
        from .parameters import GirderParams
        from .roughness import make_profile
        from .scenario import _ZeroBefore

        p, name = self.params, self.MODEL_NAME
        ng = check_int(f"{name}.girders", p["girders"], 1, None)
        ns = check_int(f"{name}.spans_per_girder", p["spans_per_girder"], 1, MAX_SPANS_PER_GIRDER)
        if ng * ns > MAX_SPANS:
            raise ParameterError(
                f"{name}: girders * spans_per_girder = {ng} * {ns} = {ng * ns} spans exceeds the "
                f"{MAX_SPANS} midspan outputs of this FMU (at most {MAX_GIRDERS} girders of "
                f"{MAX_SPANS_PER_GIRDER} spans)")
        m = p["mass_per_length"]
        girder = GirderParams(span_m=p["span_length"], n_spans=ns,
                              deflection_ratio=p["deflection_ratio"],
                              damping_ratio=p["damping_ratio"], mass_per_length=m or None,
                              modes_per_span=p["modes_per_span"])
        if p["rigid"]:
            modes = None
        elif p["modes_file"]:
            modes = read_modes_file(p["modes_file"], span_m=girder.span_m, n_spans=ns,
                                    mass_per_length=m or None)
            if abs(modes.length - girder.length_m) > 1e-6 * girder.length_m:
                raise ParameterError(
                    f"{name}.modes_file describes a girder of {modes.length:g} m but "
                    f"spans_per_girder x span_length = {girder.length_m:g} m")
        else:
            modes = girder_modes(girder.span_m, ns, girder.EI, girder.mass_per_length,
                                 girder.n_modes)
        self.girder = girder
        self.line = GuidewayLine(modes, ng, girder.length_m, girder.damping_ratio, ns)
        self.V = check_range(f"{name}.speed", p["speed"], 0.0, 500.0 / 3.6, unit="m/s",
                             lo_open=True)
        x0, x1 = p["roughness_start"], p["roughness_end"]
        level = p["roughness_level"]
        profile = make_profile(level=level, seed=p["roughness_seed"],
                               file=p["roughness_file"] or None, x_start=x0, x_end=x1,
                               fade_in_m=p["fade_in_length"], psd_shape=p["roughness_psd"])
        self.roughness = _ZeroBefore(profile, x0)
        z0, s0 = profile.z_slope(np.array([float(x0)]))
        self._rough_within = None
        if not (z0[0] == 0.0 and s0[0] == 0.0):
            # no fade-in: clipping to x0 (what the scenario does, exact with its fade-in)
            # would continue the profile's start value; zero before x0 is what is promised
            self.roughness = _MaskedBefore(profile, x0)
        else:
            # clipped into the stretch, the profile without its checks (x <= roughness_end
            # is checked in the step)
            self._rough_within = (float(x0), float(profile.x_end), profile.z_slope_within)
        self.x_end = float(x1)
        nq = self.line.n_q
        # columns: q, q' (the state), then the step's Q(0) and Q' (one batched product)
        self._Z = np.zeros((nq, 4))
        self.xi = float(girder.damping_ratio)
        self._n_mid = ng * ns
        self._inv_Lg = 1.0 / self.line.girder_length
        self._mode_index = np.arange(self.line.n_modes)
        self._port_rows = np.arange(N_PORTS)[:, None]
        self._loc = None

    # mode shapes under the ports: for port k on girder g, the n modes of that girder are the
    # columns cols[k] = g n + (0..n-1) of the line's Phi; off the girders the shapes are zero
    def _local(self, x):
        """(P, dP), each (n_ports, n_q), for positions ``x``: row k holds the mode shapes
        (slopes) of the girder under port k in that girder's columns of the line's modal
        coordinates, zero elsewhere and off the girders; so ``P q`` is the deflection under
        the ports and ``P^T F`` the modal force.

        Cached for the last positions evaluated: positions within ``POSITION_MATCH`` of them
        reuse the evaluation. In a step the shapes are needed at x and x + V h, for the
        outputs at the positions the cars report at t + h, which equal x + V h but for the
        last bits (the cars compute x_0 + V t); so one evaluation per step serves all three.
        """
        loc = self._loc
        if loc is not None and abs(x - loc[0]).max() <= POSITION_MATCH:
            return loc[1]
        ln = self.line
        gi = np.floor(x * self._inv_Lg)
        s = x - gi * ln.girder_length                 # in [0, L_g): no masking in the shapes
        on = ((gi >= 0.0) & (gi < ln.n_girders))[:, None]
        p, dp = ln.modes.phi_dphi_on(s)
        p = p * on
        dp = dp * on
        gc = np.minimum(np.maximum(gi, 0.0), ln.n_girders - 1.0).astype(np.intp)
        cols = gc[:, None] * ln.n_modes + self._mode_index
        P = np.zeros((x.size, ln.n_q))
        dP = np.zeros((x.size, ln.n_q))
        rows = self._port_rows[:x.size]
        P[rows, cols] = p
        dP[rows, cols] = dp
        self._loc = (x.copy(), (P, dP))
        return self._loc[1]

    def _make_step(self, h):
        w = self.line.omega
        n = w.size
        A = np.zeros((n, 2, 2))
        A[:, 0, 1] = 1.0
        A[:, 1, 0] = -w ** 2
        A[:, 1, 1] = -2.0 * self.xi * w
        B = np.zeros((n, 2, 1))
        B[:, 1, 0] = 1.0
        Ad, G0, G1 = foh_matrices(A, B, h)
        # [q, q']+ = Ad [q, q'] + G0 Q0 + G1 Qs per mode: one (2, 4) block on [q, q', Q0, Qs]
        return np.concatenate([Ad, G0, G1], axis=2)

    @property
    def q(self) -> np.ndarray:
        """Modal coordinates q [sqrt(kg) m] (a view)."""
        return self._Z[:, 0]

    @q.setter
    def q(self, value):
        self._Z[:, 0] = value

    @property
    def qd(self) -> np.ndarray:
        """Modal velocities q' (a view)."""
        return self._Z[:, 1]

    @qd.setter
    def qd(self, value):
        self._Z[:, 1] = value

    def _inputs_now(self):
        # the forces along their rates (base class); a port moves at the train speed from where
        # and when it was last set (an unused port stays put), so that the outputs after a step
        # are those at the magnets' new places
        u = super()._inputs_now()
        if self._t_all is not None:
            dt = self.t - self._t_all
            if dt == 0.0:
                return u
        else:
            dt = self.t - self.t_set[2 * N_PORTS:]
            if not dt.any():
                return u
        u = u.copy() if u is self.u_set else u
        pos = u[2 * N_PORTS:]
        pos += (pos > _UNUSED_HALF) * (self.V * dt)
        return u

    def _modal_force(self, x, F):
        """Q = Phi(x)^T F (n_q,)."""
        return F @ self._local(x)[0]

    def _advance(self, t, h):
        u = self.u
        F, Fr, x = u[0:12], u[12:24], u[24:36]
        x1 = np.where(x > UNUSED_POSITION / 2, x + self.V * h, x)    # unused ports stay put
        if x1.max() > self.x_end:
            k = int(np.argmax(x1))
            raise SimulationError(
                f"{self.MODEL_NAME}: port {k + 1} at x = {x[k]:.3f} m reaches x = {x1[k]:.3f} m in "
                f"the step from t = {t:.6g} s, beyond roughness_end = {self.x_end:g} m")
        if self.line.n_q == 0:
            return
        Z = self._Z
        Q0 = Z[:, 2]
        Q0[:] = self._modal_force(x, F)
        np.subtract(self._modal_force(x1, F + Fr * h), Q0, out=Z[:, 3])
        Z[:, 3] /= h
        M = self._cache.get_or_make(h, self._make_step)
        Z[:, 0:2] = np.matmul(M, Z[:, :, None])[:, :, 0]

    def _roughness(self, x):
        if self._rough_within is None:
            return self.roughness.z_slope(x)
        x0, x1, within = self._rough_within
        return within(np.minimum(np.maximum(x, x0), x1))

    def _outputs(self):
        x = self.u[24:36]
        out = np.zeros(2 * N_PORTS + MAX_SPANS)
        zr, zs = self._roughness(x)
        if self.line.n_q:
            P, dP = self._local(x)
            Z = self._Z
            w = P @ Z[:, 0:2]                   # deflection and its time rate under the ports
            out[0:12] = w[:, 0] + zr
            out[12:24] = w[:, 1] + self.V * (dP @ Z[:, 0] + zs)
            out[24:24 + self._n_mid] = self.line.midspan_deflection(Z[:, 0])
        else:
            out[0:12] = zr
            out[12:24] = self.V * zs
        return out

    def midspan(self) -> np.ndarray:
        """Deflection at every existing span's midspan [m] (girder by girder)."""
        return self.output_vector()[24:24 + self._n_mid].copy()

    def _tune(self, name, value):
        if name == "speed":
            self.V = check_range(f"{self.MODEL_NAME}.speed", value, 0.0, 500.0 / 3.6,
                                 unit="m/s", lo_open=True)
        else:
            self.xi = check_range(f"{self.MODEL_NAME}.damping_ratio", value, 0.0, 0.5)
            self._cache.clear()
        self.params[name] = value

    def _state(self):
        # the shape cache too: a restored instance must reuse exactly what it would have
        return {"q": self.q.copy(), "qd": self.qd.copy(), "V": self.V, "xi": self.xi,
                "loc": self._loc}

    def _restore(self, s):
        self.q = np.array(s["q"], dtype=float)
        self.qd = np.array(s["qd"], dtype=float)
        self._loc = s["loc"]
        self.V = s["V"]
        if s["xi"] != self.xi:
            self.xi = s["xi"]
            self.params["damping_ratio"] = s["xi"]
            self._cache.clear()


class _MaskedBefore:
    """Roughness exactly zero before ``x0`` for a profile that does not start from zero there."""

    def __init__(self, profile, x0):
        self.profile, self.x0, self.x_end = profile, float(x0), profile.x_end

    def z_slope(self, x):
        x = np.asarray(x, dtype=float)
        z, s = self.profile.z_slope(np.clip(x, self.x0, self.x_end))
        before = x < self.x0
        return np.where(before, 0.0, z), np.where(before, 0.0, s)

    def z(self, x):
        return self.z_slope(x)[0]

    def slope(self, x):
        return self.z_slope(x)[1]


# --------------------------------------------------------------------------------------------
# parameters of a run
# --------------------------------------------------------------------------------------------

def component_parameters(sc) -> dict:
    """Parameter dicts of the components of a :class:`~maglev.scenario.Scenario`.

    Returns
    -------
    dict
        ``{"guideway": {...}, "vehicle": [{...} per car], "controller": [{...} per car]}``,
        every value by its parameter name in SI, so that the orchestrator and the SSP export
        set the same values and the components reproduce the scenario (the same girders and
        roughness as :func:`maglev.scenario.build`, magnet positions
        ``x_front0 + V t + offsets``). The controller's are those of the run's
        ``controller.kind``: the LQG's, the PID's (the car and its gains) or a foreign FMU's
        ``[controller.parameters]``.
    """
    cfg = sc.config
    g, r, c, t = cfg["guideway"], cfg["roughness"], cfg["controller"], cfg["train"]
    nc = sc.train.n_cars
    if nc * N_MAGNETS > N_PORTS:
        raise ParameterError(f"train.cars = {nc}: the guideway FMU has {N_PORTS} magnet ports "
                             f"({N_PORTS // N_MAGNETS} cars)")
    from .scenario import FADE_FRACTION
    guideway = {
        "girders": int(g["girders"]), "spans_per_girder": int(g["spans_per_girder"]),
        "span_length": float(g["span_m"]), "deflection_ratio": float(g["deflection_ratio"]),
        "damping_ratio": float(g["damping_ratio"]), "rigid": bool(g["rigid"]),
        "modes_file": str(g["modes_file"]), "modes_per_span": int(g["modes_per_span"]),
        "mass_per_length": float(g["mass_per_length_kg_m"]),
        "roughness_level": str(r["level"]), "roughness_seed": int(r["seed"]),
        "roughness_file": str(r["file"]), "roughness_psd": str(r["psd"]),
        "speed": float(sc.V), "roughness_start": float(sc.x_front0),
        "roughness_end": float(sc.roughness.x_end),
        "fade_in_length": float(FADE_FRACTION * sc.lead_in_m),
    }
    car = sc.train.car
    base = _car_dict(car, t["load"])
    base["cabin_mass"] = 0.0 if car.m_c == LOAD_CASES[t["load"]] else float(car.m_c)
    a1 = car.a[0]
    vehicles = []
    for k in range(nc):
        v = dict(base)
        v["speed"] = float(sc.V)
        v["initial_position"] = float(sc.x_front0 + sc.offsets[N_MAGNETS * k] - a1)
        v["magnet"] = str(cfg.get("vehicle", {}).get("magnet", "linear"))
        vehicles.append(v)
    w = sc.weights
    ctrl = dict(base)
    if sc.controller_kind == "pid":                 # the PID FMU: the car and the gains
        ctrl.update(sc.pid_gains.as_dict())
    elif sc.controller_kind == "fmu":               # a foreign FMU: its own parameters only
        ctrl = dict(c["parameters"])
    else:
        ctrl.update(preset=str(c["preset"]), softness=float(c["softness"]),
                    gap_ref=float(w.gap_ref), accel_ref=float(w.accel_ref))
    return {"guideway": guideway, "vehicle": vehicles,
            "controller": [dict(ctrl) for _ in range(nc)]}


# --------------------------------------------------------------------------------------------
# FMI glue without pythonfmu: value references, caching, state, modelDescription additions
# --------------------------------------------------------------------------------------------

#: SI units of the ports as FMI 2.0 UnitDefinitions (exponents of the base units)
UNITS = {
    "m": {"m": 1}, "m/s": {"m": 1, "s": -1}, "m/s2": {"m": 1, "s": -2}, "m/s3": {"m": 1, "s": -3},
    "m2": {"m": 2},
    "s": {"s": 1}, "kg": {"kg": 1}, "kg.m2": {"kg": 1, "m": 2}, "kg/m": {"kg": 1, "m": -1},
    "rad": {"rad": 1}, "rad/s2": {"rad": 1, "s": -2}, "A": {"A": 1}, "N": {"kg": 1, "m": 1, "s": -2},
    "N/s": {"kg": 1, "m": 1, "s": -3}, "N/m": {"kg": 1, "s": -2}, "N.s/m": {"kg": 1, "s": -1},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1}, "V/s": {"kg": 1, "m": 2, "s": -4, "A": -1},
    "Ohm": {"kg": 1, "m": 2, "s": -3, "A": -2},
    "A/m": {"A": 1, "m": -1}, "A.s/m": {"A": 1, "m": -1, "s": 1},
    "A/(m.s)": {"A": 1, "m": -1, "s": -1}, "V/A": {"kg": 1, "m": 2, "s": -3, "A": -2},
}


class FmuAdapter:
    """Everything an FMI 2.0 co-simulation slave of a component needs, without pythonfmu.

    The variables are the component's ``PARAMETERS + INPUTS + OUTPUTS`` in that order; a
    variable's value reference is its index in :attr:`ports`. Values live in one list
    (:attr:`values`) so that a get is a list lookup: outputs are recomputed once after each
    step or input change (all of them, one matrix product) and then served from the list.

    Parameters are held until :meth:`initialize` builds the component from them (the FMU
    calls it in ``exit_initialization_mode``); afterwards a tunable parameter is passed to
    :meth:`Component.set_parameter` and a fixed one is refused with a logged error.

    Parameters
    ----------
    cls : type
        The component class.
    log : callable, optional
        ``log(message, level)`` with level ``"warning"`` or ``"error"``.
    """

    def __init__(self, cls, log=None):
        self.cls = cls
        self.ports = tuple(cls.PARAMETERS) + tuple(cls.INPUTS) + tuple(cls.OUTPUTS)
        self.n_par = len(cls.PARAMETERS)
        self.i0 = self.n_par
        self.o0 = self.i0 + len(cls.INPUTS)
        self.o1 = self.o0 + len(cls.OUTPUTS)
        self.values = [p.start for p in self.ports[:self.o0]] + [0.0] * len(cls.OUTPUTS)
        self.index = {p.name: i for i, p in enumerate(self.ports)}
        self._plans = {}
        self._pending = set()           # inputs set since the last push (input indices)
        self.comp = None
        self.start_time = 0.0
        self.initialized = False
        self._inputs_dirty = True
        self._outputs_dirty = True
        self._params_dirty = True
        self._warned = set()
        self.log = log or (lambda msg, level: None)

    # --- values -------------------------------------------------------------------------
    def parameters(self) -> dict:
        return {p.name: self.values[i] for i, p in enumerate(self.ports[:self.n_par])}

    def get(self, vr: int):
        """Value of one variable (outputs refreshed first)."""
        if vr >= self.o0:
            if self._outputs_dirty:
                self.refresh()
            return float(self._outv[vr - self.o0])
        return self.values[vr]

    def _runs(self, vrs):
        """Value references as runs ``(first, end, offset)`` of consecutive ones (cached by the
        list: a master asks for the same few lists every step) and, if all are inputs, their
        input indices."""
        key = tuple(vrs)
        plan = self._plans.get(key)
        if plan is None:
            runs, k = [], 0
            while k < len(key):
                j = k
                while j + 1 < len(key) and key[j + 1] == key[j] + 1:
                    j += 1
                runs.append((key[k], key[j] + 1, k))
                k = j + 1
            inputs = None
            if key and all(self.o0 <= vr < self.o1 for vr in key):
                inputs = "outputs"
            elif key and all(self.i0 <= vr < self.o0 for vr in key):
                idx = [vr - self.i0 for vr in key]        # input indices, for the component
                inputs = (frozenset(idx), slice(idx[0], idx[-1] + 1) if len(runs) == 1
                          else np.array(idx, dtype=np.intp))
            plan = (tuple(runs), inputs)
            if len(self._plans) < 1024:
                self._plans[key] = plan
        return plan

    def get_many(self, vrs):
        """Values of several variables: the fast path of fmi2GetReal."""
        if self._outputs_dirty:
            self.refresh()
        runs, kind = self._runs(vrs)
        if kind != "outputs":
            return [self.get(vr) for vr in vrs]
        ov, o0 = self._outv, self.o0
        if len(runs) == 1:
            a, b, _ = runs[0]
            return ov[a - o0:b - o0].tolist()
        out = []
        for a, b, _ in runs:
            out += ov[a - o0:b - o0].tolist()
        return out

    def set_many(self, vrs, values):
        """Set several variables: the fast path of fmi2SetReal."""
        runs, inputs = self._runs(vrs)
        if inputs and inputs != "outputs":
            v = self.values
            for a, b, k in runs:
                v[a:b] = values[k:k + b - a]
            if self._inputs_dirty or self.comp is None or not self.initialized:
                self._pending |= inputs[0]          # pushed with the others later
                self._inputs_dirty = True
            else:                                   # straight to the component
                self.comp.set_inputs(values, index=inputs[1])
            self._outputs_dirty = True
            return
        for vr, value in zip(vrs, values):
            self.set(vr, value)

    def set(self, vr: int, value) -> None:
        """Set one parameter or input (outputs cannot be set)."""
        port = self.ports[vr]
        if vr >= self.o0:
            self.log(f"{port.name} is an output and cannot be set", "error")
            return
        if vr >= self.i0:
            self.values[vr] = value
            self._pending.add(vr - self.i0)
            self._inputs_dirty = self._outputs_dirty = True
            return
        if not self.initialized:
            self.values[vr] = value
            self._params_dirty = self._outputs_dirty = True
            return
        if port.name not in self.cls.TUNABLE:
            self.log(f"parameter {port.name} is fixed after initialisation; the new value "
                     f"{value!r} is ignored", "error")
            return
        try:
            self.comp.set_parameter(port.name, value)
        except Exception as e:          # keep the instance alive: report and keep the old value
            self.log(f"{port.name} = {value!r} refused: {e}", "error")
            return
        self.values[vr] = value
        self._outputs_dirty = True

    # --- life cycle ---------------------------------------------------------------------
    def build(self):
        """(Re)build the component from the parameter values (raises on bad parameters)."""
        self.comp = self.cls(self.parameters(), start_time=self.start_time)
        self._params_dirty = False
        self._pending = set(range(self.o0 - self.i0))       # a new component: every input
        self._inputs_dirty = self._outputs_dirty = True

    def initialize(self):
        """Build the component if needed (``exit_initialization_mode``); raises with a clear message."""
        if self.comp is None or self._params_dirty:
            self.build()
        self.initialized = True
        self.refresh()

    def _push_inputs(self):
        # only what was set since the last push (the guideway moves the positions not set again)
        idx = sorted(self._pending)
        self.comp.set_inputs([self.values[self.i0 + i] for i in idx], index=idx)
        self._pending.clear()
        self._inputs_dirty = False

    def refresh(self):
        """Recompute all outputs from the component's state and the current inputs."""
        if self.comp is None or self._params_dirty:
            try:                        # outputs asked for in initialization mode
                self.build()
            except Exception as e:
                self.log(f"outputs not available: {e}", "error")
                self._outv = np.full(self.o1 - self.o0, math.nan)
                self._outputs_dirty = False
                return
        if self._inputs_dirty:
            self._push_inputs()
        self._outv = self.comp.output_vector()
        self._outputs_dirty = False

    def do_step(self, t: float, h: float) -> bool:
        """One step; False (with a logged error) if the component refuses it."""
        comp = self.comp
        if comp is None or not self.initialized:
            self.log("do_step called before exit_initialization_mode", "error")
            return False
        if self._inputs_dirty:
            self._push_inputs()
        try:
            comp.do_step(t, h)
        except Exception as e:
            self.log(str(e), "error")
            return False
        self._outputs_dirty = True
        if comp.status != "ok" and comp.status not in self._warned:
            self._warned.add(comp.status)
            self.log(comp.message, "warning")
        return True

    # --- FMU state ----------------------------------------------------------------------
    def get_state(self) -> dict:
        """Everything needed to come back here bit for bit (deep copies)."""
        return {"values": list(self.values), "initialized": self.initialized,
                "start_time": self.start_time, "params_dirty": self._params_dirty,
                "comp": None if self.comp is None else self.comp.get_state()}

    def set_state(self, s: dict) -> None:
        self.values = list(s["values"])
        self.initialized = s["initialized"]
        self.start_time = s["start_time"]
        if s["comp"] is not None:
            if self.comp is None:
                self.build()
            self.comp.set_state(s["comp"])
        self._params_dirty = s["params_dirty"]
        self._pending.clear()           # the restored component has its own inputs
        self._inputs_dirty = s["comp"] is None
        self._outputs_dirty = True

    # --- model description ----------------------------------------------------------------
    def dependencies(self) -> dict:
        """1-based variable index of each output -> 1-based indices of its feedthrough inputs."""
        ft = self.cls.FEEDTHROUGH
        return {i + 1: [self.index[n] + 1 for n in ft.get(p.name, ())]
                for i, p in enumerate(self.ports) if p.causality == "output"}


def annotate_model_description(root, cls) -> None:
    """Complete a pythonfmu modelDescription (an ``xml.etree`` root) for component ``cls``.

    Adds the UnitDefinitions of the units used and the ``unit`` of every Real variable
    (pythonfmu 0.7 has no units), the direct-feedthrough ``dependencies`` of each output
    in ModelStructure/Outputs (pythonfmu writes none, which means "depends on everything")
    and ModelStructure/InitialUnknowns (required by FMI 2.0 for calculated outputs).
    """
    from xml.etree.ElementTree import Element, SubElement

    ports = {p.name: p for p in tuple(cls.PARAMETERS) + tuple(cls.INPUTS) + tuple(cls.OUTPUTS)}
    used = []
    for sv in root.iter("ScalarVariable"):
        p = ports.get(sv.get("name"))
        real = sv.find("Real")
        if p is None or real is None or not p.unit:
            continue
        if p.unit not in UNITS:
            raise ValueError(f"unit {p.unit!r} of {p.name} has no UnitDefinition")
        real.set("unit", p.unit)
        if p.unit not in used:
            used.append(p.unit)
    if used:
        ud = Element("UnitDefinitions")
        for u in used:
            SubElement(SubElement(ud, "Unit", name=u), "BaseUnit",
                       {k: str(v) for k, v in UNITS[u].items()})
        children = list(root)
        pos = next((i + 1 for i, c in enumerate(children) if c.tag in ("CoSimulation",
                                                                        "ModelExchange")), 0)
        root.insert(pos, ud)
    order = [sv.get("name") for sv in root.iter("ScalarVariable")]
    index = {n: i + 1 for i, n in enumerate(order)}
    ft = cls.FEEDTHROUGH
    structure = root.find("ModelStructure")
    outputs = structure.find("Outputs") if structure is not None else None
    if outputs is not None:
        for unk in outputs.findall("Unknown"):
            name = order[int(unk.get("index")) - 1]
            unk.set("dependencies", " ".join(str(index[n]) for n in ft.get(name, ())))
        # every output is initial="calculated": FMI 2.0 wants them as InitialUnknowns too
        # (no dependencies attribute: may depend on every parameter and input)
        if structure.find("InitialUnknowns") is None:
            init = SubElement(structure, "InitialUnknowns")
            for unk in outputs.findall("Unknown"):
                SubElement(init, "Unknown", index=unk.get("index"))
