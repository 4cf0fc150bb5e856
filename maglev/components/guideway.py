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
#: the free girders' reference time moves on when the fastest mode has decayed by e^-REBASE
#: since it (|c| then stays within e^REBASE of the amplitude at T_ref: no overflow)
REBASE = 30.0


class GuidewayComponent(Component):
    """A line of girders on rigid piers with rigid lead-in/out, plus roughness, 12 magnet ports.

    Built by the same functions as :func:`maglev.scenario.build` builds the guideway and the
    roughness of a run with the same configuration: :func:`maglev.guideway.build_line` (girder
    parameters, modes computed or read from ``modes_file``) and
    :func:`maglev.roughness.run_profile` (zero before ``roughness_start``, the profile over
    ``[roughness_start, roughness_end]`` with ``fade_in_length``). A non-empty ``girder_table``
    (:func:`maglev.girder_table.encode`) gives the girders one by one instead
    (:func:`maglev.guideway.build_table_line`): girders of several types, each stepped with
    its own modes and damping, held padded to the most modes of any (the padding at rest),
    their midspans girder by girder, span by span (docs/model.md §4.1).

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

    Cost independent of the line's length: only the girders some port is on at the start or
    the end of a step (the *active* ones, a handful) are stepped, and the mode shapes are
    evaluated only at the ports, for the girder each port is on. Every other girder is in free
    vibration, kept exactly as complex modal amplitudes ``c`` with ``q(t) = Re(c e^(lambda (t
    - T_ref)))``, ``lambda = -zeta w + i w sqrt(1 - zeta^2)`` (the exact exponential of the
    mode over any elapsed time), so it costs nothing until it is needed: when a port arrives
    its ``(q, q')`` are taken from ``c`` at that time, when the last port leaves they go back
    into ``c``. The midspan outputs of all the free girders are one real product
    ``[Re c, Im c] @ [Re W; -Im W]`` with ``W = Phi_mid^T e^(lambda (t - T_ref))``, over the
    girders the train has left (those ahead are exactly at rest), computed when the outputs
    are read.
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
        param_port("girder_table", "String", "", "",
             "Girders in order along the track, one row per run of equal girders: count,"
             "span_m,spans_per_girder,deflection_ratio,EI_Nm2,mass_per_length_kg_m,"
             "damping_ratio,modes_per_span, rows separated by ';'; '' = girders identical "
             "girders of the parameters above (which a table replaces; rigid applies)"),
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
        from ..girder_table import decode
        from ..guideway import build_line, build_table_line
        from ..parameters import GirderParams
        from ..roughness import run_profile

        p, name = self.params, self.MODEL_NAME
        table = decode(p.get("girder_table", "") or "", where=f"{name}.girder_table")
        if table:
            self.girder = table[0]
            self.line = build_table_line(table, rigid=p["rigid"])
        else:
            ng = check_int(f"{name}.girders", p["girders"], 1, MAX_GIRDERS)
            ns = check_int(f"{name}.spans_per_girder", p["spans_per_girder"], 1,
                           MAX_SPANS_PER_GIRDER)
            if ng * ns > MAX_SPANS:
                raise ParameterError(
                    f"{name}: girders * spans_per_girder = {ng} * {ns} = {ng * ns} spans exceeds "
                    f"the {MAX_SPANS} midspan outputs of this FMU (at most {MAX_SPANS // ns} "
                    f"girders of {ns} spans)")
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
        ln = self.line
        n = ln.n_modes                  # the most modes of any girder; the others padded
        ng = ln.n_girders
        ns = int(ln.spans_of.max())
        self._n_mid = ln.n_spans_total
        self._uniform = ln.uniform
        self._Lg = ln.girder_length
        self._inv_Lg = 1.0 / ln.girder_length
        self._starts = ln.starts
        self._lengths = ln.lengths
        self._ng = ng
        self._ns = ns
        self._loc = None
        # the girders' types (one on a uniform line), and each type's girders in order
        self._tg = ln.type_of
        self._types = [m for m, _ in ln.types]
        self._type_rows = [np.flatnonzero(self._tg == t) for t in range(len(self._types))]
        # the padded (girder, mode) slots that are modes, girder by girder (q's order)
        self._valid = np.arange(n)[None, :] < ln.modes_of[:, None]
        # the padded (girder, span) slots that are spans
        self._span_valid = np.arange(ns)[None, :] < ln.spans_of[:, None]
        # the active girders (sorted indices) and their [q, q'] at self.t, (n_act, n, 2)
        self._act = np.zeros(0, dtype=np.intp)
        self._Za = np.zeros((0, n, 2))
        # the free girders' amplitudes [Re c | Im c] (n_girders, 2 n) at T_ref; never changed
        # in place (a new array on every change), so that a saved state can share it; rows of
        # girders outside [lo, hi) are zero (never loaded, or loaded and at rest again)
        self._C = np.zeros((ng, 2 * n))
        self._T_ref = self.t
        self._lohi = (0, 0)
        self._rest = np.zeros((N_PORTS, n, 2))
        # each type's shapes at its midspans, padded to (n, ns)
        self._mid_t = np.zeros((len(self._types), n, ns))
        for t, mt in enumerate(self._types):
            self._mid_t[t, :mt.n_modes, :mt.n_spans] = mt.phi_dphi(mt.midspan_positions())[0].T
        if n:
            self._mid_shapes = self._mid_t[0]                                    # (n, ns)
            self._mid_shapes2 = np.vstack([self._mid_shapes, self._mid_shapes])
            self._mid_t2 = np.concatenate([self._mid_t, self._mid_t], axis=1)    # (T, 2n, ns)
            if not self._uniform:
                # every type's shapes at its own midspans against [Re c | Im c], side by
                # side (2n, K columns: type 0's spans, type 1's, ...), and for every span of
                # the line its girder and its column: the free midspans are one product
                st = [mt.n_spans for mt in self._types]
                first = np.concatenate([[0], np.cumsum(st)]).astype(np.intp)
                self._K = int(first[-1])
                self._Wbase = np.concatenate([self._mid_t2[t, :, :st[t]]
                                              for t in range(len(st))], axis=1)
                self._tcol = np.repeat(np.arange(len(st)), st)
                gos = ln.girder_of_span()
                self._span_girder = gos
                self._span_col = first[self._tg[gos]] + (np.arange(self._n_mid)
                                                         - ln.span_offsets[gos])
                self._mid_own = [self._mid_t[t, :, :st[t]] for t in range(len(st))]
        self._zeta_t = np.array([z for _, z in ln.types], dtype=float)
        self.zeta = float(self.girder.damping_ratio)
        self._set_lambda()

    def _set_lambda(self):
        """The modes' eigenvalues lambda = sigma + i w_d for the current damping ratios: per
        type (T, n) and per girder (n_girders, n); a type's padding modes repeat its last
        frequency (their shapes, forces and states are zero, so they stay at rest)."""
        n = self.line.n_modes
        T = len(self._types)
        w = np.ones((T, n))
        for t, mt in enumerate(self._types):
            w[t, :mt.n_modes] = mt.omega
            w[t, mt.n_modes:] = mt.omega[-1]
        zeta = self._zeta_t[:, None]
        self._w_t = w
        self._sigma_t = -zeta * w
        self._wd_t = w * np.sqrt(1.0 - zeta ** 2)
        self._lam_t = self._sigma_t + 1j * self._wd_t
        # per girder (the free girders' amplitudes are encoded with their girder's)
        tg = self._tg if T else np.zeros(0, dtype=np.intp)       # rigid ground: no types
        self._lam_g = self._lam_t[tg]
        self._sigma_g = self._sigma_t[tg]
        self._wd_g = self._wd_t[tg]
        # the uniform line's (the first type's), the hot path of the free midspans
        self._w = w[0] if T else np.zeros(0)
        self._sigma = self._sigma_t[0] if T else np.zeros(0)
        self._wd = self._wd_t[0] if T else np.zeros(0)
        self._lam = self._sigma + 1j * self._wd
        # [Re e, -Im e] = e^(sigma d) cos(w_d d + [0, pi/2]) for the midspans' product
        self._sigma2_t = np.concatenate([self._sigma_t, self._sigma_t], axis=1)
        self._wd2_t = np.concatenate([self._wd_t, self._wd_t], axis=1)
        self._sigma2 = self._sigma2_t[0] if T else np.zeros(0)
        self._wd2 = self._wd2_t[0] if T else np.zeros(0)
        self._shift2 = np.repeat([0.0, 0.5 * np.pi], n)
        # T_ref is moved on (and c rescaled) before |e^(lambda (t - T_ref))| leaves
        # [e^-REBASE, 1], far from overflow and underflow (|c| grows as e^(-sigma (t_free - T_ref)))
        smax = float((-self._sigma_t).max()) if T and n else 0.0
        self._rebase_dt = REBASE / smax if smax > 0.0 else np.inf

    # --- the free girders ----------------------------------------------------------------
    def _growth(self, t, idx):
        """e^(lambda (t - T_ref)) of the girders ``idx``, (len(idx), n) complex."""
        return np.exp(self._lam_g[idx] * (t - self._T_ref))

    def _free_state(self, idx, t):
        """(q, q') (len(idx), n) each, of the free girders ``idx`` at time ``t``."""
        n = self._w.size
        C = self._C[idx]
        w = (C[:, :n] + 1j * C[:, n:]) * self._growth(t, idx)
        return w.real, (self._lam_g[idx] * w).real

    def _encode(self, q, qd, t, idx):
        """[Re c | Im c] of the girders ``idx`` in the state (q, q') at time ``t`` (the
        inverse of :meth:`_free_state`): c' = q + i (sigma q - q') / w_d is the amplitude at t."""
        w = (q + 1j * ((self._sigma_g[idx] * q - qd) / self._wd_g[idx])) / self._growth(t, idx)
        return np.concatenate([w.real, w.imag], axis=-1)

    def _rebase(self, t):
        """Move T_ref to ``t``: c <- c e^(lambda (t - T_ref)); amplitudes below 1e-250 (a
        mode decayed by e^-560 and more) become 0 so that no subnormal numbers slow the
        products down."""
        n = self._w.size
        lo, hi = self._lohi
        C = self._C.copy()
        w = (C[lo:hi, :n] + 1j * C[lo:hi, n:]) * self._growth(t, slice(lo, hi))
        C[lo:hi, :n], C[lo:hi, n:] = w.real, w.imag
        C[lo:hi][np.abs(C[lo:hi]) < 1e-250] = 0.0
        self._C, self._T_ref = C, t

    def _regroup(self, need, t):
        """Make ``need`` (sorted girder indices) the active set at time ``t``: the girders
        leaving it go into free vibration, those joining it are taken from it."""
        act, Za = self._act, self._Za
        keep = np.isin(act, need)
        join = need[~np.isin(need, act)]
        C = self._C
        if join.size or not keep.all():
            C = C.copy()
        Z = np.empty((need.size, self._w.size, 2))
        if keep.any():
            Z[np.searchsorted(need, act[keep])] = Za[keep]
        if join.size:
            q, qd = self._free_state(join, t)
            k = np.searchsorted(need, join)
            Z[k, :, 0], Z[k, :, 1] = q, qd
            C[join] = 0.0
        if not keep.all():
            leave = act[~keep]
            C[leave] = self._encode(Za[~keep, :, 0], Za[~keep, :, 1], t, leave)
            lo, hi = self._lohi
            a, b = int(leave[0]), int(leave[-1]) + 1
            self._lohi = (a, b) if hi == lo else (min(lo, a), max(hi, b))
        self._C, self._act, self._Za = C, need, Z

    # --- mode shapes under the ports ---------------------------------------------------------
    def _local(self, x):
        """:class:`_Ports` for the port positions ``x``: the girder under each port, whether
        it is on one, the mode shapes and slopes there.

        Cached for the last positions evaluated: positions within ``POSITION_MATCH`` of them
        reuse the evaluation. In a step the shapes are needed at x and x + V h, for the
        outputs at the positions the cars report at t + h, which equal x + V h but for the
        last bits (the cars compute x_0 + V t); so one evaluation per step serves all three.
        """
        loc = self._loc
        if loc is not None and abs(x - loc[0]).max() <= POSITION_MATCH:
            return loc[1]
        ln = self.line
        if self._uniform:
            gi = np.floor(x * self._inv_Lg)
            s = x - gi * self._Lg                     # in [0, L_g): no masking in the shapes
            on = (gi >= 0.0) & (gi < self._ng)
            p, dp = ln.modes.phi_dphi_on(s)
            PD = np.empty((x.size, 2, p.shape[1]))
            onf = on[:, None]
            np.multiply(p, onf, out=PD[:, 0])
            np.multiply(dp, onf, out=PD[:, 1])
            g = np.minimum(np.maximum(gi, 0.0), self._ng - 1.0).astype(np.intp)
        else:
            # girders of several types: each port's shapes from its girder's type, padded
            gi = np.searchsorted(self._starts, x, side="right") - 1
            on = (gi >= 0) & (gi < self._ng)
            g = np.minimum(np.maximum(gi, 0), self._ng - 1)
            s = np.minimum(np.maximum(x - self._starts[g], 0.0), self._lengths[g])
            PD = np.zeros((x.size, 2, ln.n_modes))
            tg = self._tg[g]
            for t in set(tg[on].tolist()):
                sel = np.flatnonzero(on & (tg == t))
                mt = self._types[t]
                p, dp = mt.phi_dphi_on(s[sel])
                PD[sel, 0, :mt.n_modes] = p
                PD[sel, 1, :mt.n_modes] = dp
        prev = None if loc is None else loc[1]
        self._loc = (x.copy(), _Ports(g, on, PD, prev))
        return self._loc[1]

    def _make_step(self, h):
        # [q, q']+ = Ad [q, q'] + G0 Q0 + G1 (Q1 - Q0) / h per mode: one (2, 4) block on
        # [q, q', Q0, Q1] (the modal forces at the step's start and end); one set per type
        out = []
        for t in range(len(self._types)):
            Ad, G0, G1 = oscillator_foh_matrices(self._w_t[t], self._zeta_t[t], h)
            out.append(np.concatenate([Ad, G0 - G1 / h, G1 / h], axis=2))
        return out[0] if self._uniform else np.stack(out)

    def _full(self, col):
        """q (col 0) or q' (col 1) of the whole line at self.t, (n_q,), girder by girder."""
        n = self._w.size
        out = self._free_state(np.arange(self._ng), self.t)[col]
        out[self._act] = self._Za[:, :, col]
        return out.reshape(self._ng * n) if self._uniform else out[self._valid]

    @property
    def q(self) -> np.ndarray:
        """Modal coordinates q [sqrt(kg) m] of the whole line at the component's time (a
        new array)."""
        return self._full(0) if self.line.n_q else np.zeros(0)

    @property
    def qd(self) -> np.ndarray:
        """Modal velocities q' of the whole line at the component's time (a new array)."""
        return self._full(1) if self.line.n_q else np.zeros(0)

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
        P0, P1 = self._local(x), self._local(x1)
        need = P0.girders
        if P1.girders is not need:
            need = _sorted_union(need, P1.girders)
        if t - self._T_ref > self._rebase_dt:
            self._rebase(t)
        act = self._act
        if need is not act and (need.size != act.size or (need != act).any()):
            self._regroup(need, t)
        act = self._act
        na = act.size
        if na == 0:
            return
        # modal forces per active girder at the step's start and end: each port's row of
        # shapes goes to its girder's
        Y = np.empty((na, self._w.size, 4))
        Y[:, :, 0:2] = self._Za
        np.matmul(P0.select(act), P0.PD[:, 0] * F[:, None], out=Y[:, :, 2])
        np.matmul(P1.select(act), P1.PD[:, 0] * (F + Fr * h)[:, None], out=Y[:, :, 3])
        M = self._cache.get_or_make(h, self._make_step)
        if not self._uniform:
            M = M[self._tg[act]]                    # (n_act, n, 2, 4): each girder's type
        self._Za = np.matmul(M, Y[:, :, :, None])[:, :, :, 0]

    def _outputs(self):
        x = self.u[24:36]
        out = np.zeros(2 * N_PORTS + MAX_SPANS)
        zr, zs = self.roughness.z_slope_array(x)
        if not self.line.n_q:
            out[0:12] = zr
            out[12:24] = self.V * zs
            return out
        P = self._local(x)
        act, Za = self._act, self._Za
        slot, all_active = P.slots(act)
        if all_active:
            # (ports, n, [q, q']); no port on a girder: any rows (the shapes are zero)
            Zp = Za[slot] if act.size else self._rest
        else:                               # a port on a free girder (set there, not stepped)
            Zp = np.stack(self._free_state(P.g, self.t), axis=2)
            if act.size:
                is_act = P.on & (act[slot] == P.g)
                Zp[is_act] = Za[slot[is_act]]
        # [[p q, p q'], [dp q, dp q']] per port (p and dp are zero for ports off the girders)
        R = np.matmul(P.PD, Zp)
        out[0:12] = R[:, 0, 0] + zr
        out[12:24] = R[:, 0, 1] + self.V * (R[:, 1, 0] + zs)
        lo, hi = self._lohi
        if not self._uniform:
            out[24:24 + self._n_mid] = self._mixed_midspans(act, Za, lo, hi)
            return out
        mid = out[24:24 + self._n_mid].reshape(self._ng, self._ns)
        Phm = self._mid_shapes
        if hi > lo:
            # Re(c e Phm) = [Re c | Im c] @ [Re e Phm; -Im e Phm], e = e^(lambda (t - T_ref))
            d = self.t - self._T_ref
            e = np.exp(self._sigma2 * d)
            e *= np.cos(self._wd2 * d + self._shift2)
            mid[lo:hi] = self._C[lo:hi] @ (self._mid_shapes2 * e[:, None])
        if act.size:
            mid[act] = Za[:, :, 0] @ Phm
        return out

    def _mixed_midspans(self, act, Za, lo, hi):
        """The midspans of a line of several girder types (girder by girder, span by span):
        the free girders' product of :meth:`_outputs` type by type, the active ones' from
        their state."""
        mid = np.zeros(self._n_mid)
        if hi > lo:
            d = self.t - self._T_ref
            e = np.exp(self._sigma2_t * d)                         # (T, 2n): each type's
            e *= np.cos(self._wd2_t * d + self._shift2)
            R = self._C[lo:hi] @ (self._Wbase * e[self._tcol].T)       # (girders, K)
            so = self.line.span_offsets
            a, b = so[lo], so[hi]
            mid[a:b] = R.ravel()[(self._span_girder[a:b] - lo) * self._K + self._span_col[a:b]]
        so = self.line.span_offsets
        for i, g in enumerate(act.tolist()):
            Phm = self._mid_own[self._tg[g]]
            mid[so[g]:so[g] + Phm.shape[1]] = Za[i, :, 0] @ Phm
        return mid

    def midspan(self) -> np.ndarray:
        """Deflection at every existing span's midspan [m] (girder by girder)."""
        return self.output_vector()[24:24 + self._n_mid].copy()

    def _tune(self, name, value):
        if name == "speed":
            self.V = check_range(f"{self.MODEL_NAME}.speed", value, 0.0, 500.0 / 3.6,
                                 unit="m/s", lo_open=True)
        else:
            # every girder's damping ratio (a girder table's too) becomes the value
            zeta = check_range(f"{self.MODEL_NAME}.damping_ratio", value, 0.0, 0.5)
            if self.line.n_q:
                # the free girders' amplitudes are those of the old eigenvalues: re-encoded
                lo, hi = self._lohi
                idx = np.arange(lo, hi)
                q, qd = self._free_state(idx, self.t)
                self.zeta = zeta
                self._zeta_t = np.full(len(self._types), zeta)
                self._set_lambda()
                self._T_ref = self.t
                C = self._C.copy()
                C[idx] = self._encode(q, qd, self.t, idx)
                C[self._act] = 0.0
                self._C = C
            self.zeta = zeta
            self._zeta_t = np.full(len(self._types), zeta)
            self._set_lambda()
            self._cache.clear()
        self.params[name] = value

    def _state(self):
        # the shape cache too: a restored instance must reuse exactly what it would have;
        # _C, _act and the cache are never changed in place (shared, not copied)
        return {"Za": self._Za, "act": self._act, "C": self._C, "T_ref": self._T_ref,
                "lohi": self._lohi, "V": self.V, "zeta": self.zeta, "zeta_t": self._zeta_t,
                "loc": self._loc}

    def _restore(self, s):
        self._Za, self._act, self._C = s["Za"], s["act"], s["C"]
        self._T_ref, self._lohi = s["T_ref"], s["lohi"]
        self._loc = s["loc"]
        self.V = s["V"]
        if s["zeta"] != self.zeta or not np.array_equal(s["zeta_t"], self._zeta_t):
            self.zeta = s["zeta"]
            self._zeta_t = s["zeta_t"]
            self.params["damping_ratio"] = s["zeta"]
            self._set_lambda()
            self._cache.clear()


def _sorted_union(a, b):
    """The sorted union of two short sorted index arrays."""
    if a.size == b.size and (a == b).all():
        return a
    return np.array(sorted(set(a.tolist()) | set(b.tolist())), dtype=np.intp)


class _Ports:
    """The ports at some positions: ``g`` the girder under each (clipped to the line), ``on``
    whether it is on one, ``PD`` (n_ports, 2, n) the shapes and slopes of that girder there
    (zero for a port off the girders), ``girders`` the sorted girders some port is on; and,
    per active set, the matrices that gather the ports' rows girder by girder (a pure
    function of the positions and the set, memoised: it is the same every step between two
    girder crossings)."""

    __slots__ = ("g", "on", "PD", "girders", "_memo")

    def __init__(self, g, on, PD, prev=None):
        self.g, self.on, self.PD = g, on, PD
        if prev is not None and (g == prev.g).all() and (on == prev.on).all():
            # the same ports on the same girders as the last positions (the common case
            # between two girder crossings): the same girders and gathers
            self.girders, self._memo = prev.girders, prev._memo
        else:
            self.girders = np.array(sorted(set(g[on].tolist())), dtype=np.intp)
            self._memo = {}

    def _entry(self, act):
        key = act.tobytes()
        e = self._memo.get(key)
        if e is None:
            na = act.size
            slot = np.minimum(np.searchsorted(act, self.g), max(na - 1, 0))
            hit = self.on & (act[slot] == self.g) if na else np.zeros_like(self.on)
            O = ((slot[None, :] == np.arange(na)[:, None]) & hit[None, :]).astype(float)
            e = self._memo[key] = (slot, bool((hit == self.on).all()), O)
        return e

    def select(self, act):
        """(n_act, n_ports): 1 where a port is on the active girder of that row."""
        return self._entry(act)[2]

    def slots(self, act):
        """(the row of each port's girder in ``act``, whether every port on a girder is on an
        active one: true too when no port is on a girder)."""
        e = self._entry(act)
        return e[0], e[1]
