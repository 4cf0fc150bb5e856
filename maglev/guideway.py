"""A line of identical girders on rigid piers, with rigid lead-in and lead-out, plus roughness.

Girder ``g`` (0-based) occupies ``g * L_g <= x < (g + 1) * L_g`` with ``L_g = n_spans * span``;
x < 0 is the rigid lead-in, x >= n_girders * L_g the rigid lead-out. The modal coordinates of
all girders are stacked girder by girder: ``q = [q_(0,1..n), q_(1,1..n), ...]``, so that for
magnets at positions ``x_j``::

    z_g(x_j)  = Phi(x) q,                    Phi[j, g*n + l] = phi_l(x_j - g L_g)
    r_j       = Phi q + z_r(x_j)
    r_j'      = Phi q' + V (dPhi q + z_r'(x_j))
    q''       = -Omega^2 q - 2 zeta Omega q' + Phi^T F     (F: downward magnet forces)

(docs/model.md §4, paper Eq. 6). ``Phi`` is (n_magnets, n_girders * n) and rebuilt at each
evaluation from the vectorised mode-shape evaluation of the one girder's :class:`ModeSet`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ParameterError
from .modes import ModeSet, girder_modes, read_modes_file


@dataclass
class GuidewayLine:
    """Modal model of ``n_girders`` identical girders; ``modes`` is None for rigid ground."""

    modes: ModeSet | None
    n_girders: int
    girder_length: float
    damping_ratio: float
    n_spans: int = 1

    def __post_init__(self):
        if self.modes is None:
            self.n_modes = 0
            self.omega = np.zeros(0)
        else:
            self.n_modes = self.modes.n_modes
            self.omega = np.tile(self.modes.omega, self.n_girders)
        self.n_q = self.n_modes * self.n_girders
        self._inv_length = 1.0 / self.girder_length
        self._arange = np.arange(64)
        self.stiffness = self.omega ** 2
        self.damping = 2.0 * self.damping_ratio * self.omega
        self._mid = self.midspan_positions()
        # one girder's mode shapes at its midspans (n_spans, n_modes): the girders are
        # independent, so the line's midspan map is block diagonal (never stored dense: it
        # would be n_girders^2 n_spans n_modes numbers)
        self._mid_local = (self.modes.phi_dphi(self.modes.midspan_positions())[0]
                           if self.n_q else np.zeros((self.n_spans, 0)))

    @property
    def rigid(self) -> bool:
        return self.n_q == 0

    @property
    def total_length(self) -> float:
        return self.n_girders * self.girder_length

    def midspan_positions(self) -> np.ndarray:
        """Global x of every span's midspan, girder by girder [m]."""
        span = self.girder_length / self.n_spans
        return np.array([g * self.girder_length + (k + 0.5) * span
                         for g in range(self.n_girders) for k in range(self.n_spans)])

    def locate(self, x):
        """(girder index, local coordinate, on-girder mask) of the points ``x``."""
        x = np.asarray(x, dtype=float)
        g = np.floor(x / self.girder_length).astype(int)
        on = (g >= 0) & (g < self.n_girders)
        s = x - g * self.girder_length
        return g, s, on

    def Phi_dPhi(self, x):
        """Mode shapes and slopes of the whole line at the points ``x``: two (len(x), n_q) arrays."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        k = x.size
        if self.n_q == 0:
            z = np.zeros((k, 0))
            return z, z
        # Points off the line are mapped to the nearest girder with a local coordinate
        # outside [0, length], where the mode shapes are zero: no mask needed.
        g = np.floor(x * self._inv_length).astype(np.intp)
        np.clip(g, 0, self.n_girders - 1, out=g)
        p, dp = self.modes.phi_dphi(x - g * self.girder_length)
        Phi = np.zeros((k, self.n_girders, self.n_modes))
        dPhi = np.zeros((k, self.n_girders, self.n_modes))
        ar = self._arange[:k] if k <= len(self._arange) else np.arange(k)
        Phi[ar, g] = p
        dPhi[ar, g] = dp
        return Phi.reshape(k, -1), dPhi.reshape(k, -1)

    def Phi(self, x):
        return self.Phi_dPhi(x)[0]

    def midspan_deflection(self, q) -> np.ndarray:
        """Deflection at every span's midspan [m] for modal coordinates ``q`` ((n_q,) or (n_q, k))."""
        q = np.asarray(q, dtype=float)
        if self.n_q == 0:
            return np.zeros((len(self._mid),) + q.shape[1:])
        Q = q.reshape((self.n_girders, self.n_modes) + q.shape[1:])
        mid = np.einsum("sl,gl...->gs...", self._mid_local, Q)
        return mid.reshape((len(self._mid),) + q.shape[1:])

    def girder_of_span(self) -> np.ndarray:
        return np.repeat(np.arange(self.n_girders), self.n_spans)

    def static_midspan_envelope(self, offsets, forces, x_front, V=None):
        """Largest |static midspan deflection| of every span under the train crawling across [m].

        The train's static forces ``forces`` (N, downward) at ``x_front + offsets`` are swept
        over ``x_front`` (an array of front-magnet positions) and the quasi-static modal
        response q_l = sum_j phi_l(x_j) F_j / omega_l^2 is evaluated with the same modes as the
        dynamic run, so that the DMF tends to 1 as V tends to 0.
        """
        if self.n_q == 0:
            return np.zeros(len(self._mid))
        ns = self.n_spans
        env = np.zeros((self.n_girders, ns))
        offsets = np.asarray(offsets)
        forces = np.asarray(forces)
        nj = len(offsets)
        # influence of a unit force at s on the midspans of its own girder (n_modes -> spans):
        # the girders are independent, so each force loads only the girder it stands on
        infl = self._mid_local / self.modes.omega ** 2
        for chunk in np.array_split(np.asarray(x_front), max(1, len(x_front) // 2000)):
            xs = (chunk[:, None] + offsets[None, :]).ravel()
            g, s, on = self.locate(xs)
            p = self.modes.phi_dphi(np.where(on, s, -1.0))[0]          # 0 off the girders
            d = (p @ infl.T) * np.tile(forces, len(chunk))[:, None]      # (k nj, ns)
            # the forces on one girder at one instant add up: one row per (instant, girder)
            key = np.repeat(np.arange(len(chunk)), nj) * self.n_girders + np.clip(
                g, 0, self.n_girders - 1)
            uk, inv = np.unique(key[on], return_inverse=True)
            tot = np.zeros((uk.size, ns))
            np.add.at(tot, inv, d[on])
            np.maximum.at(env, uk % self.n_girders, np.abs(tot))
        return env.ravel()


def build_line(girder, n_girders: int, *, rigid: bool, modes_file: str = "",
               mass_per_length: float | None = None, where: str = "guideway",
               length_keys: str = "spans_per_girder x span_m") -> GuidewayLine:
    """The line of a run (the scenario's and the guideway component's, built alike).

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
        modes = None
    elif modes_file:
        modes = read_modes_file(modes_file, span_m=girder.span_m, n_spans=girder.n_spans,
                                mass_per_length=mass_per_length)
        if abs(modes.length - girder.length_m) > 1e-6 * girder.length_m:
            raise ParameterError(
                f"{where}.modes_file describes a girder of {modes.length:g} m but {length_keys} "
                f"= {girder.length_m:g} m")
    else:
        modes = girder_modes(girder.span_m, girder.n_spans, girder.EI, girder.mass_per_length,
                             girder.n_modes)
    return GuidewayLine(modes, n_girders, girder.length_m, girder.damping_ratio, girder.n_spans)
