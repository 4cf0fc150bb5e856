from __future__ import annotations

import numpy as np

from ..errors import ParameterError, SimulationError, check_int, check_range
from .base import Component
from .discretisation import oscillator_foh_matrices
from .ports import (FADE_DEFAULT, MAX_GIRDERS, MAX_SPANS, MAX_SPANS_PER_GIRDER, N_PORTS,
                    UNUSED_POSITION, V_DEFAULT, X_END_DEFAULT, X_START_DEFAULT, input_port,
                    output_port, param_port)


#: [m] positions closer than this to the last evaluated ones share its mode shapes (1e-10 m
#: moves a shape by 1e-10 of its largest slope times its amplitude: far below any output's
#: accuracy, and 10^4 times the round-off of x = x_0 + V t at x ~ 300 m)
POSITION_MATCH = 1e-10
_UNUSED_HALF = UNUSED_POSITION / 2          # below it a port is unused


class GuidewayComponent(Component):
    """A line of girders on rigid piers with rigid lead-in/out, plus roughness, 12 magnet ports.

    Built by the same functions as :func:`maglev.scenario.build` builds the guideway and the
    roughness of a run with the same configuration: :func:`maglev.guideway.build_line` (girder
    parameters, modes computed or read from ``modes_file``) and
    :func:`maglev.roughness.run_profile` (zero before ``roughness_start``, the profile over
    ``[roughness_start, roughness_end]`` with ``fade_in_length``).

    Ports k = 1..12 (car c, magnet j: k = 3 (c - 1) + j). Inputs: ``force_k`` [N] downward on
    the girder, ``force_rate_k`` [N/s] its slope (default 0), ``position_k`` [m]. An unused port
    keeps force 0 and position -1e6 m: zero surface, no force, no error. A used port moves on
    at ``speed`` from where and when it was set (``x + V (t - t_set)``) until it is set again,
    so the outputs after a step are at the magnets' positions at the step end.

    Outputs: ``surface_k = Phi(x_k) q + z_r(x_k)``, ``surface_rate_k = Phi q' + V (dPhi q +
    z_r'(x_k))``, and ``midspan_m`` (m = 1..60, girder by girder, span by span) the deflection
    at each span's midspan (0 for spans that do not exist).

    Step: the modal oscillators ``q'' + 2 zeta w q' + w^2 q = Q(t)`` with ``Q`` linear in time
    between ``Q(0) = Phi(x)^T F`` and ``Q(h) = Phi(x + V h)^T (F + F' h)`` (the forces move at
    speed V over the step), integrated exactly per mode (vectorised 2x2 blocks). A port beyond
    ``roughness_end`` makes :meth:`do_step` raise :class:`~maglev.errors.SimulationError`
    naming the port and x.
    """

    MODEL_NAME = "MaglevGuideway"
    PARAMETERS = (
        param_port("girders", "Integer", "", 6,
             f"Number of girders (girders * spans_per_girder <= {MAX_SPANS})"),
        param_port("spans_per_girder", "Integer", "", 1,
             "Equal spans per girder: 1 simply supported, 2 or 3 continuous"),
        param_port("span_length", "Real", "m", 25.0, "Span length L"),
        param_port("deflection_ratio", "Real", "", 1500.0,
             "Deflection ratio L/delta under 359 kN at midspan of one simple span (sets EI)"),
        param_port("damping_ratio", "Real", "", 0.01, "Modal damping ratio zeta of every mode",
             tunable=True),
        param_port("rigid", "Boolean", "", False, "Rigid ground: no girder deflection"),
        param_port("modes_file", "String", "", "",
             "Modal data file (frequencies and sampled shapes); '' = computed modes"),
        param_port("modes_per_span", "Integer", "", 6, "Modes per span of a computed girder"),
        param_port("mass_per_length", "Real", "kg/m", 0.0, "Girder mass per length; 0 = Table 2"),
        param_port("roughness_level", "String", "", "normal",
             "Roughness level: none, fair (2.1 mm), normal (4.1 mm), poor (6.1 mm), "
             "file (roughness_file as given)"),
        param_port("roughness_seed", "Integer", "", 1, "Seed of the synthetic roughness profile"),
        param_port("roughness_file", "String", "", "", "Roughness CSV (x_m, z_m); '' = synthetic"),
        param_port("roughness_psd", "String", "", "fra-white",
             "PSD shape of the synthetic profile: fra-white or fra"),
        param_port("speed", "Real", "m/s", V_DEFAULT, "Train speed V (constant)", tunable=True),
        param_port("roughness_start", "Real", "m", X_START_DEFAULT,
             "Track position where the roughness fades in from zero (0 before it)"),
        param_port("roughness_end", "Real", "m", X_END_DEFAULT,
             "End of the roughness profile; a port beyond it is an error"),
        param_port("fade_in_length", "Real", "m", FADE_DEFAULT,
             "Length of the roughness fade-in from roughness_start"),
    )
    INPUTS = tuple(
        [input_port(f"force_{k}", "N", 0.0, f"Force of magnet port {k} on the girder, downward")
         for k in range(1, N_PORTS + 1)]
        + [input_port(f"force_rate_{k}", "N/s", 0.0, f"Slope of force_{k} over the step (optional)")
           for k in range(1, N_PORTS + 1)]
        + [input_port(f"position_{k}", "m", UNUSED_POSITION,
                f"Track position of magnet port {k} (-1e6 = unused)")
           for k in range(1, N_PORTS + 1)])
    OUTPUTS = tuple(
        [output_port(f"surface_{k}", "m", f"Guideway surface under port {k}: girder deflection + "
                                   f"roughness, positive downward") for k in range(1, N_PORTS + 1)]
        + [output_port(f"surface_rate_{k}", "m/s", f"Rate of surface_{k} seen by the moving magnet")
           for k in range(1, N_PORTS + 1)]
        + [output_port(f"midspan_{m}", "m", f"Deflection at midspan of span {m} (girder by girder; "
                                     f"0 if the span does not exist)")
           for m in range(1, MAX_SPANS + 1)])
    TUNABLE = ("speed", "damping_ratio")
    DERIVATIVES = tuple((f"force_{k}", f"force_rate_{k}") for k in range(1, N_PORTS + 1))
    FEEDTHROUGH = {**{f"surface_{k}": (f"position_{k}",) for k in range(1, N_PORTS + 1)},
                   **{f"surface_rate_{k}": (f"position_{k}",) for k in range(1, N_PORTS + 1)}}

    def _setup(self):
        from ..guideway import build_line
        from ..parameters import GirderParams
        from ..roughness import run_profile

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
        self.girder = girder
        self.line = build_line(girder, ng, rigid=p["rigid"], modes_file=p["modes_file"],
                               mass_per_length=m or None, where=name,
                               length_keys="spans_per_girder x span_length")
        self.V = check_range(f"{name}.speed", p["speed"], 0.0, 500.0 / 3.6, unit="m/s",
                             lo_open=True)
        x0, x1 = p["roughness_start"], p["roughness_end"]
        # zero before x0 (masked where the profile does not fade in from zero there)
        self.roughness = run_profile(level=p["roughness_level"], seed=p["roughness_seed"],
                                     file=p["roughness_file"] or None, x_start=x0, x_end=x1,
                                     fade_in_m=p["fade_in_length"], psd_shape=p["roughness_psd"])
        self.x_end = float(x1)
        nq = self.line.n_q
        # columns: q, q' (the state), then the step's Q(0) and Q' (one batched product)
        self._Z = np.zeros((nq, 4))
        self.zeta = float(girder.damping_ratio)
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
        Ad, G0, G1 = oscillator_foh_matrices(self.line.omega, self.zeta, h)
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

    def _outputs(self):
        x = self.u[24:36]
        out = np.zeros(2 * N_PORTS + MAX_SPANS)
        zr, zs = self.roughness.z_slope_array(x)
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
            self.zeta = check_range(f"{self.MODEL_NAME}.damping_ratio", value, 0.0, 0.5)
            self._cache.clear()
        self.params[name] = value

    def _state(self):
        # the shape cache too: a restored instance must reuse exactly what it would have
        return {"q": self.q.copy(), "qd": self.qd.copy(), "V": self.V, "zeta": self.zeta,
                "loc": self._loc}

    def _restore(self, s):
        self.q = np.array(s["q"], dtype=float)
        self.qd = np.array(s["qd"], dtype=float)
        self._loc = s["loc"]
        self.V = s["V"]
        if s["zeta"] != self.zeta:
            self.zeta = s["zeta"]
            self.params["damping_ratio"] = s["zeta"]
            self._cache.clear()

