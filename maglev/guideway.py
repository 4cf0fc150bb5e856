"""A line of girders on rigid piers, with rigid lead-in and lead-out, plus roughness.

The girders follow each other without gaps from x = 0: girder ``g`` (0-based) occupies
``starts[g] <= x < starts[g + 1]``; x < 0 is the rigid lead-in, x >= ``total_length`` the
rigid lead-out. Every girder is one of a few *types* (span, spans per girder, EI, mass per
length, damping ratio, modes per span: one :class:`~maglev.modes.ModeSet` each): the uniform
line of the ``[guideway]`` keys has one type, a line from a girder table
(:mod:`maglev.girder_table`) as many as it has different girders. The modal coordinates of
all girders are stacked girder by girder, each girder with its own modes: ``q = [q_(0,1..n_0),
q_(1,1..n_1), ...]``, so that for magnets at positions ``x_j``::

    z_g(x_j)  = Phi(x) q,                    Phi[j, off_g + l] = phi_(g,l)(x_j - starts[g])
    r_j       = Phi q + z_r(x_j)
    r_j'      = Phi q' + V (dPhi q + z_r'(x_j))
    q''       = -Omega^2 q - 2 Zeta Omega q' + Phi^T F     (F: downward magnet forces)

(docs/model.md §4, paper Eq. 6). ``Phi`` is (n_magnets, n_q) and rebuilt at each evaluation
from the vectorised mode-shape evaluation of each type's :class:`ModeSet`.
"""

from __future__ import annotations

import numpy as np

from .errors import ParameterError
from .modes import ModeSet, girder_modes, read_modes_file


class GuidewayLine:
    """Modal model of a line of girders; ``types`` empty (and ``modes`` None) for rigid ground.

    Parameters
    ----------
    types : sequence of (ModeSet, float)
        The girder types: the modes of one girder and its modal damping ratio [-].
    type_of : sequence of int
        The type of every girder, in order along the track.
    lengths : sequence of float, optional
        The girders' lengths [m] (rigid ground only: there are no types to take them from).
    n_spans : int or sequence of int, optional
        Spans per girder (rigid ground only).

    Attributes
    ----------
    n_girders : int
    starts : numpy.ndarray, (n_girders + 1,)
        Where each girder begins, and the end of the last [m].
    spans_of : numpy.ndarray of int, (n_girders,)
        Spans per girder.
    span_offsets : numpy.ndarray of int, (n_girders + 1,)
        The index of each girder's first span among all the spans (midspans), and their count.
    q_offsets : numpy.ndarray of int, (n_girders + 1,)
        The index of each girder's first mode in ``q``, and ``n_q``.
    omega, stiffness, damping : numpy.ndarray, (n_q,)
        ``omega_l`` [rad/s], ``omega_l^2`` and ``2 zeta omega_l`` [1/s] of every mode.
    modes, girder_length, n_spans, n_modes, damping_ratio
        The first girder's (its :class:`ModeSet`, length [m], spans, modes, damping ratio):
        those of every girder on a uniform line. ``n_modes`` is the largest count of any
        girder.
    """

    def __init__(self, types, type_of, *, lengths=None, n_spans=1):
        self.types = [(m, float(z)) for m, z in types]
        self.type_of = np.asarray(type_of, dtype=np.intp)
        self.n_girders = G = int(self.type_of.size)
        if self.types:
            lengths = np.array([self.types[t][0].length for t in self.type_of])
            spans = np.array([self.types[t][0].n_spans for t in self.type_of], dtype=np.intp)
            nm = np.array([self.types[t][0].n_modes for t in self.type_of], dtype=np.intp)
        else:
            lengths = np.broadcast_to(np.asarray(lengths, dtype=float), (G,)).copy()
            spans = np.broadcast_to(np.asarray(n_spans, dtype=np.intp), (G,)).copy()
            nm = np.zeros(G, dtype=np.intp)
        self.lengths = lengths
        self.starts = np.concatenate([[0.0], np.cumsum(lengths)])
        self.spans_of = spans
        self.span_offsets = np.concatenate([[0], np.cumsum(spans)]).astype(np.intp)
        self.q_offsets = np.concatenate([[0], np.cumsum(nm)]).astype(np.intp)
        self.modes_of = nm
        self.n_q = int(self.q_offsets[-1])
        # one type (and, on rigid ground, one length): located by floor((x - starts[0]) / L)
        self.uniform = bool(len(set(self.type_of.tolist())) <= 1 and np.all(lengths == lengths[0]))
        if self.types:
            t0 = self.type_of[0]
            self.modes, self.damping_ratio = self.types[t0]
            self.n_modes = int(nm.max())
            self.omega = np.concatenate([self.types[t][0].omega for t in self.type_of])
            zeta = np.concatenate([np.full(self.types[t][0].n_modes, self.types[t][1])
                                   for t in self.type_of])
        else:
            self.modes, self.damping_ratio, self.n_modes = None, 0.0, 0
            self.omega = zeta = np.zeros(0)
        self.girder_length = float(lengths[0])
        self.n_spans = int(spans[0])
        self.stiffness = self.omega ** 2
        self.damping = 2.0 * zeta * self.omega
        self._arange = np.arange(64)
        self._inv_length = 1.0 / self.girder_length
        # each type's mode shapes at its midspans (n_spans, n_modes): the girders are
        # independent, so the line's midspan map is block diagonal (never stored dense: it
        # would be n_girders^2 n_spans n_modes numbers)
        self._mid_types = [m.phi_dphi(m.midspan_positions())[0] for m, _ in self.types]
        self._mid_local = self._mid_types[self.type_of[0]] if self.types else np.zeros((1, 0))
        # the girders of each type and where their modes and midspans are
        self._by_type = []
        for t, (m, _) in enumerate(self.types):
            g = np.flatnonzero(self.type_of == t)
            cols = self.q_offsets[g][:, None] + np.arange(m.n_modes)[None, :]
            rows = self.span_offsets[g][:, None] + np.arange(m.n_spans)[None, :]
            self._by_type.append((g, cols, rows))

    @property
    def rigid(self) -> bool:
        return self.n_q == 0

    @property
    def total_length(self) -> float:
        return float(self.starts[-1])

    @property
    def n_spans_total(self) -> int:
        return int(self.span_offsets[-1])

    def girder_modes(self, g: int) -> ModeSet:
        """The modes of girder ``g``."""
        return self.types[self.type_of[g]][0]

    def girder_damping(self, g: int) -> float:
        return self.types[self.type_of[g]][1]

    def midspan_positions(self) -> np.ndarray:
        """Global x of every span's midspan, girder by girder [m]."""
        span = self.lengths / self.spans_of
        return np.concatenate([self.starts[g] + (np.arange(self.spans_of[g]) + 0.5) * span[g]
                               for g in range(self.n_girders)])

    def support_positions(self) -> np.ndarray:
        """Global x of every pier and inner support, in order [m]."""
        span = self.lengths / self.spans_of
        x = np.concatenate([self.starts[g] + np.arange(self.spans_of[g]) * span[g]
                            for g in range(self.n_girders)] + [self.starts[-1:]])
        return x

    def mode_breaks(self) -> np.ndarray:
        """Global x of the break points of the mode shapes (the supports, and the element
        ends of piecewise cubic modes) [m]."""
        out = [self.support_positions()]
        for t, (m, _) in enumerate(self.types):
            xe = getattr(m._shapes, "x", None)
            if xe is not None:
                g = self._by_type[t][0]
                out.append((self.starts[g][:, None] + np.asarray(xe)[None, :]).ravel())
        return np.unique(np.concatenate(out))

    def locate(self, x):
        """(girder index, local coordinate, on-girder mask) of the points ``x``."""
        x = np.asarray(x, dtype=float)
        if self.uniform:
            g = np.floor((x - self.starts[0]) / self.girder_length).astype(int)
            s = x - self.starts[0] - g * self.girder_length
        else:
            g = np.searchsorted(self.starts, x, side="right") - 1
            s = x - self.starts[np.clip(g, 0, self.n_girders)]
        on = (g >= 0) & (g < self.n_girders)
        return g, s, on

    def Phi_dPhi(self, x):
        """Mode shapes and slopes of the whole line at the points ``x``: two (len(x), n_q) arrays."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        k = x.size
        if self.n_q == 0:
            z = np.zeros((k, 0))
            return z, z
        ar = self._arange[:k] if k <= len(self._arange) else np.arange(k)
        if self.uniform:
            # Points off the line are mapped to the nearest girder with a local coordinate
            # outside [0, length], where the mode shapes are zero: no mask needed.
            x = x - self.starts[0] if self.starts[0] else x
            g = np.floor(x * self._inv_length).astype(np.intp)
            np.clip(g, 0, self.n_girders - 1, out=g)
            p, dp = self.modes.phi_dphi(x - g * self.girder_length)
            Phi = np.zeros((k, self.n_girders, self.n_modes))
            dPhi = np.zeros((k, self.n_girders, self.n_modes))
            Phi[ar, g] = p
            dPhi[ar, g] = dp
            return Phi.reshape(k, -1), dPhi.reshape(k, -1)
        g = np.searchsorted(self.starts, x, side="right") - 1
        np.clip(g, 0, self.n_girders - 1, out=g)
        s = x - self.starts[g]                 # outside [0, length] off the line: zero shapes
        Phi = np.zeros((k, self.n_q))
        dPhi = np.zeros((k, self.n_q))
        tg = self.type_of[g]
        for t, (m, _) in enumerate(self.types):
            sel = np.flatnonzero(tg == t)
            if not sel.size:
                continue
            p, dp = m.phi_dphi(s[sel])
            cols = self.q_offsets[g[sel]][:, None] + np.arange(m.n_modes)[None, :]
            Phi[sel[:, None], cols] = p
            dPhi[sel[:, None], cols] = dp
        return Phi, dPhi

    def Phi(self, x):
        return self.Phi_dPhi(x)[0]

    def midspan_deflection(self, q) -> np.ndarray:
        """Deflection at every span's midspan [m] for modal coordinates ``q`` ((n_q,) or (n_q, k))."""
        q = np.asarray(q, dtype=float)
        if self.n_q == 0:
            return np.zeros((self.n_spans_total,) + q.shape[1:])
        if self.uniform:
            Q = q.reshape((self.n_girders, self.n_modes) + q.shape[1:])
            mid = np.einsum("sl,gl...->gs...", self._mid_local, Q)
            return mid.reshape((self.n_spans_total,) + q.shape[1:])
        out = np.zeros((self.n_spans_total,) + q.shape[1:])
        for (g, cols, rows), Pm in zip(self._by_type, self._mid_types):
            if g.size:
                out[rows] = np.einsum("sl,gl...->gs...", Pm, q[cols])
        return out

    def girder_of_span(self) -> np.ndarray:
        return np.repeat(np.arange(self.n_girders), self.spans_of)

    def window(self, g0: int, k: int) -> "GuidewayLine":
        """The girders ``g0 .. g0 + k - 1`` as a line of their own, in the same global x
        (its ``starts`` from ``starts[g0]``): the model of only these girders."""
        sub = GuidewayLine(self.types, self.type_of[g0:g0 + k])
        sub.starts = sub.starts + self.starts[g0]
        return sub

    def static_midspan_envelope(self, offsets, forces, x_front, V=None):
        """Largest |static midspan deflection| of every span under the train crawling across [m].

        The train's static forces ``forces`` (N, downward) at ``x_front + offsets`` are swept
        over ``x_front`` (an array of front-magnet positions) and the quasi-static modal
        response q_l = sum_j phi_l(x_j) F_j / omega_l^2 is evaluated with the same modes as the
        dynamic run, so that the DMF tends to 1 as V tends to 0.
        """
        if self.n_q == 0:
            return np.zeros(self.n_spans_total)
        G = self.n_girders
        ns = int(self.spans_of.max())
        env = np.zeros((G, ns))
        offsets = np.asarray(offsets)
        forces = np.asarray(forces)
        nj = len(offsets)
        # influence of a unit force at s on the midspans of its own girder (modes -> spans),
        # per type, padded to the most spans: each force loads only the girder it stands on
        infl = [np.pad(Pm / m.omega ** 2, ((0, ns - m.n_spans), (0, 0)))
                for Pm, (m, _) in zip(self._mid_types, self.types)]
        for chunk in np.array_split(np.asarray(x_front), max(1, len(x_front) // 2000)):
            xs = (chunk[:, None] + offsets[None, :]).ravel()
            g, s, on = self.locate(xs)
            gc = np.clip(g, 0, G - 1)
            d = np.zeros((xs.size, ns))
            tg = self.type_of[gc]
            for t, (m, _) in enumerate(self.types):
                sel = np.flatnonzero(on & (tg == t))
                if sel.size:
                    d[sel] = m.phi_dphi(s[sel])[0] @ infl[t].T
            d *= np.tile(forces, len(chunk))[:, None]                    # (k nj, ns)
            # the forces on one girder at one instant add up: one row per (instant, girder)
            key = np.repeat(np.arange(len(chunk)), nj) * G + gc
            uk, inv = np.unique(key[on], return_inverse=True)
            tot = np.zeros((uk.size, ns))
            np.add.at(tot, inv, d[on])
            np.maximum.at(env, uk % G, np.abs(tot))
        return env[np.arange(ns)[None, :] < self.spans_of[:, None]]

    def static_envelope(self, offsets, forces, train_length: float, dx: float = 0.02):
        """:meth:`static_midspan_envelope` of the train crawling over the whole line, the
        front magnet every ``dx`` [m] from x = 0 (each girder's envelope only depends on
        its type, so a line of one type is swept over one girder and repeated)."""
        if self.n_q == 0:
            return np.zeros(self.n_spans_total)
        if self.uniform:
            one = GuidewayLine(self.types, [self.type_of[0]])
            xf = np.arange(0.0, one.total_length + train_length + dx, dx)
            return np.tile(one.static_midspan_envelope(offsets, forces, xf), self.n_girders)
        xf = np.arange(0.0, self.total_length + train_length + dx, dx)
        return self.static_midspan_envelope(offsets, forces, xf)


def _modes_of(girder, *, modes_file: str = "", mass_per_length=None, where="guideway",
              length_keys="spans_per_girder x span_m") -> ModeSet:
    if modes_file:
        modes = read_modes_file(modes_file, span_m=girder.span_m, n_spans=girder.n_spans,
                                mass_per_length=mass_per_length)
        if abs(modes.length - girder.length_m) > 1e-6 * girder.length_m:
            raise ParameterError(
                f"{where}.modes_file describes a girder of {modes.length:g} m but {length_keys} "
                f"= {girder.length_m:g} m")
        return modes
    return girder_modes(girder.span_m, girder.n_spans, girder.EI, girder.mass_per_length,
                        girder.n_modes)


def build_line(girder, n_girders: int, *, rigid: bool, modes_file: str = "",
               mass_per_length: float | None = None, where: str = "guideway",
               length_keys: str = "spans_per_girder x span_m") -> GuidewayLine:
    """The uniform line of a run (the scenario's and the guideway component's, built alike).

    Parameters
    ----------
    girder : maglev.parameters.GirderParams
        One girder: spans, span length [m], damping ratio [-], modes per span.
    n_girders : int
        Number of girders.
    rigid : bool
        Rigid ground (no modes).
    modes_file : str
        A modal-data CSV (:func:`maglev.modes.read_modes_file`); '' = the girder's own modes.
    mass_per_length : float or None
        Mass per length given for the modes file [kg/m] (None: the file's or the girder's).
    where, length_keys : str
        The configuration's names of the modes file's section and of the girder length, for
        the message of a file that describes another girder.

    Raises
    ------
    ParameterError
        The modes file describes a girder of another length.
    """
    if rigid:
        return GuidewayLine((), np.zeros(n_girders, dtype=np.intp), lengths=girder.length_m,
                            n_spans=girder.n_spans)
    modes = _modes_of(girder, modes_file=modes_file, mass_per_length=mass_per_length,
                      where=where, length_keys=length_keys)
    return GuidewayLine([(modes, girder.damping_ratio)], np.zeros(n_girders, dtype=np.intp))


def build_table_line(girders, *, rigid: bool = False) -> GuidewayLine:
    """The line of a girder table: ``girders`` (GirderParams, in order along the track),
    one type per distinct girder (its modes computed once)."""
    kinds: dict = {}
    type_of = [kinds.setdefault(g, len(kinds)) for g in girders]
    if rigid:
        return GuidewayLine((), type_of, lengths=[g.length_m for g in girders],
                            n_spans=[g.n_spans for g in girders])
    types = [(_modes_of(g), g.damping_ratio) for g in kinds]
    return GuidewayLine(types, type_of)
