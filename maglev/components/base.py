"""The base class of the co-simulation components: the common contract and the input model.

:class:`Component` is what the vehicle, guideway and controller components
(:mod:`maglev.components.vehicle`, :mod:`~maglev.components.guideway`,
:mod:`~maglev.components.controller`) share; nothing here imports pythonfmu or fmpy, so the
components can be tested, profiled and used by a Python master directly.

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

import math

import numpy as np

from ..errors import ParameterError, check_range
from .discretisation import StepCache
from .ports import coerce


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
        self._state_keys = None
        self._cache = StepCache()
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

    @property
    def input_index(self) -> dict:
        """Input name -> its index in ``INPUTS`` (do not modify)."""
        return self._in_index

    @property
    def output_index(self) -> dict:
        """Output name -> its index in ``OUTPUTS`` (do not modify)."""
        return self._out_index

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
            out[name] = coerce(cls.MODEL_NAME, ports[name], value)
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
        self._tune(name, coerce(self.MODEL_NAME, port, value))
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
            # the hot path (a master sets every input at once): one copy into u_set, no new
            # array, no loop; the times they were set at are one number (t_set is filled
            # from it only when a later set covers part of the inputs)
            u = self.u_set
            try:
                ok = len(values) == u.size
            except TypeError:
                ok = False
            if not ok:
                raise ParameterError(f"{self.MODEL_NAME}: set_inputs needs {u.size} values, "
                                     f"got shape {np.shape(values)}")
            u[:] = values
            self._t_all = self.t
            self._u, self._u_stale, self._out = u, False, None
            return
        self.u_set[index] = values
        self._inputs_set(index)

    def _inputs_set(self, index):
        """The inputs at ``index`` were just set: note when, and take them."""
        n = self.u_set.size
        every = (index.indices(n) == (0, n, 1) if isinstance(index, slice)
                 else np.size(index) == n)      # (indices of a set are distinct)
        if every:                       # all set now: one time for all (the hot path)
            self._t_all = self.t
            self._u, self._u_stale, self._out = self.u_set, False, None
            return
        if self._t_all is not None:     # t_set was not kept while one time held for all
            self.t_set.fill(self._t_all)
            self._t_all = None
        self.t_set[index] = self.t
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
        t, h = float(t), float(h)
        out = self._advance(t, h)
        self.t = t + h
        self.n_steps += 1
        # the inputs move on to their polynomials' end values (computed when next used); the
        # outputs at the step end are those the step gave, if it gave them (one product with
        # the state: the fused step of the linear components), else computed when asked for
        self._u_stale = True
        self._out = out

    # --- state --------------------------------------------------------------------------
    def get_state(self) -> dict:
        """A copy of everything that evolves (numpy arrays copied).

        No deep copy: :meth:`_state` returns copies of the arrays that evolve in place and
        values that are never changed in place (a controlled run saves every FMU's state at
        every step, so its cost counts)."""
        s = self._state()
        keys = self._state_keys
        if keys is None:                # the keys of _state's arrays (the same every time)
            keys = self._state_keys = tuple(k for k, v in s.items() if type(v) is np.ndarray)
        u = self.u_set.copy()
        if self._out is not None:
            # the outputs as they are (a fused step's, which a recomputation gives but for
            # the last bits), valid with exactly these arrays: a state whose arrays were
            # replaced (a perturbed copy, orchestrator.analysis.stability) recomputes them
            s["out"] = (self._out, u, keys, [s[k] for k in keys])
        s["t"], s["n_steps"], s["u_set"], s["t_set"] = self.t, self.n_steps, u, self.t_set.copy()
        s["t_all"], s["status"], s["message"] = self._t_all, self.status, self.message
        return s

    def set_state(self, s: dict) -> None:
        """Restore a state from :meth:`get_state` (copied: ``s`` may be reused)."""
        self.t = float(s["t"])
        self.n_steps = int(s["n_steps"])
        u = s["u_set"]
        self.u_set[:] = u
        self.t_set[:] = s["t_set"]
        self._t_all = s["t_all"]
        self.status = s["status"]
        self.message = s["message"]
        self._restore(s)
        self._u_stale = True
        self._out = None
        out = s.get("out")
        if out is not None and out[1] is u:
            for k, a in zip(out[2], out[3]):
                if s[k] is not a:
                    break
            else:
                self._out = out[0]

    # hooks
    def _setup(self):
        raise NotImplementedError

    def _advance(self, t, h):
        """Step the state from ``t`` to ``t + h``; may return the output vector at ``t + h``
        (with the inputs at their polynomials' end values) when the step computed it anyway,
        else None (the outputs are then computed when asked for)."""
        raise NotImplementedError

    def _outputs(self):
        raise NotImplementedError

    def _state(self) -> dict:
        """The component's own evolving state, a new dict: copies of the arrays it changes in
        place, other values as they are (never changed in place)."""
        raise NotImplementedError

    def _restore(self, s: dict):
        """Take the state of :meth:`_state` back, copying its arrays (``s`` may be reused)."""
        raise NotImplementedError

    def __repr__(self):
        return f"{type(self).__name__}(t={self.t:.6g} s, n_steps={self.n_steps}, status={self.status!r})"



