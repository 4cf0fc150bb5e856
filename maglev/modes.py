"""Mass-normalised bending modes of one guideway girder (docs/model.md §4).

A girder is ``n_spans`` (1, 2 or 3) equal spans of length ``span_m``, Euler-Bernoulli with
uniform bending stiffness ``EI`` [N m^2] and mass per length ``m`` [kg/m], simply supported at
every support (``w = 0`` at the ends and at the inner supports, moment-free ends) and continuous
over the inner supports. Its modes are described in the girder's local coordinate
``s`` in ``[0, length]``, ``length = n_spans * span_m``, and are mass-normalised:

    integral_0^length m phi_k(s) phi_l(s) ds = delta_kl

so that the modal equations are ``q_l'' + 2 zeta omega_l q_l' + omega_l^2 q_l = sum_j phi_l(s_j) F_j``
and the deflection is ``w(s, t) = sum_l phi_l(s) q_l(t)``. Displacements and forces are positive
downward. ``phi_l`` has the unit 1/sqrt(kg) (m per unit of q, q in sqrt(kg) m).

Three sources of modes, all returned as a :class:`ModeSet`:

* :func:`simple_span_modes`: the analytic modes of one simple span,
  ``phi_k = sqrt(2/(m L)) sin(k pi s/L)``, ``omega_k = (k pi/L)^2 sqrt(EI/m)``.
* :func:`continuous_span_modes`: Hermite cubic beam finite elements with consistent mass, the
  supports imposed as constraints, solved by ``scipy.linalg.eigh``. Shapes and slopes between
  nodes are the element's Hermite interpolation, i.e. exactly the FE solution.
* :func:`read_modes_file`: frequencies and sampled shapes from an FE program (the paper took its
  modes from ABAQUS), interpolated by a cubic spline.

Modal-data file format
----------------------
A plain-text CSV file (UTF-8; a byte order mark at its start is accepted), written by :func:`write_modes_file` and read by
:func:`read_modes_file`::

    # maglev modal data: mass-normalised bending modes of one girder
    # mass_per_length_kg_m = 2840
    # span_m = 25
    # n_spans = 1
    x_m,mode_1,mode_2,mode_3
    frequency_hz,3.9494,15.798,35.545
    0.0,0.0,0.0,0.0
    0.125,0.00083,0.00166,0.00249
    ...
    25.0,0.0,0.0,0.0

* Lines whose first non-blank character is ``#`` are comments, blank lines are ignored; both
  may appear anywhere. A comment of the form ``# key = value`` sets a girder property; the keys
  understood are ``mass_per_length_kg_m`` (mass per length m [kg/m]), ``span_m`` (span length
  [m]) and ``n_spans`` (number of equal spans, 1 to 3). Other comments are ignored.
* The first data line is the header: ``x_m`` (or ``x``) followed by one name per mode (the
  names are only used in messages; ``mode_1 ... mode_n`` by convention).
* The second data line starts with ``frequency_hz`` followed by the natural frequency of each
  mode [Hz], each in [MODE_FREQUENCY_MIN_HZ, MODE_FREQUENCY_MAX_HZ] (1e-3 .. 1e5 Hz). Modes
  out of ascending order are sorted by frequency.
* Every further line is ``x, phi_1(x), ..., phi_n(x)``: the position along the girder [m],
  strictly increasing by at least SAMPLE_DX_MIN_M (1 um), from the girder start to its end,
  and the shape values. At least 4 rows.
  If the first ``x`` is not 0 (an export in track coordinates), the samples are shifted so that
  the girder starts at ``s = 0``; the girder length is ``x_last - x_first``.
* Shapes may be in any scale (displacements from an FE export are fine): each is re-normalised
  so that ``integral m phi^2 ds = 1``. The mass per length is therefore required: from the
  ``mass_per_length_kg_m`` comment or the ``mass_per_length`` argument (the argument wins).
  ``n_spans`` defaults to 1 and ``span_m`` to ``length / n_spans``; arguments again win over the
  file, and ``n_spans * span_m`` must equal the sampled length.
* Between samples the shapes are a cubic spline with moment-free (natural) ends; the slope is
  the spline's derivative. A shape must vanish at every support (within 1 % of its largest
  value): that catches a wrong ``span_m``/``n_spans``.

Every defect (missing file, non-numeric value, wrong column count, fewer than 4 rows,
non-increasing x, non-positive frequency, unknown mass) raises
:class:`~maglev.errors.DataFileError` with a one-line message naming the file and, where it
helps, the line.
"""

from __future__ import annotations

import math
import os
import re

import numpy as np

from .errors import DataFileError, ParameterError, check_int, check_range
from .splines import hermite_coefficients

#: Highest mode frequency a modal-data file may give [Hz]. The 60th bending mode of a short
#: stiff span is near 20 kHz (f grows as n^2); far beyond that omega^2 overflows (a 1e300 Hz
#: mode) and such a mode carries nothing a train can excite.
MODE_FREQUENCY_MAX_HZ = 1e5
#: Lowest mode frequency a modal-data file may give [Hz]: a period of 17 minutes, far below any
#: girder's first mode (Hz); at 1e-300 Hz omega^2 underflows to zero and the modal stiffness
#: divides by it (numpy warned, the deflections were NaN).
MODE_FREQUENCY_MIN_HZ = 1e-3

__all__ = [
    "ModeSet",
    "simple_span_modes",
    "continuous_span_modes",
    "girder_modes",
    "read_modes_file",
    "write_modes_file",
    "static_influence",
    "MAX_MODES",
]

#: Upper limit on the number of modes of one girder (the parameters allow 60 per span).
MAX_MODES = 500


# --------------------------------------------------------------------------------------------
# shape evaluators (private): each maps a 1-d array s to (phi, dphi), zero off the girder
# --------------------------------------------------------------------------------------------

class _SineShapes:
    """phi_k = a sin(k pi s / L): the exact modes of one simple span."""

    def __init__(self, length: float, mass_per_length: float, k: np.ndarray):
        self.length = length
        self.mass_per_length = mass_per_length
        self.k = np.asarray(k, dtype=float)
        self.amp = math.sqrt(2.0 / (mass_per_length * length))
        self.wavenumber = self.k * math.pi / length
        self.slope_amp = self.amp * self.wavenumber

    def inside(self, s: np.ndarray):
        """The shapes at points known to lie on the girder (no masking)."""
        arg = np.multiply.outer(s, self.wavenumber)
        return self.amp * np.sin(arg), self.slope_amp * np.cos(arg)

    def __call__(self, s: np.ndarray):
        phi, dphi = self.inside(s)
        if s.size and (s.min() < 0.0 or s.max() > self.length):
            off = (s < 0.0) | (s > self.length)
            phi[off] = 0.0
            dphi[off] = 0.0
        return phi, dphi

    def take(self, n: int) -> "_SineShapes":
        return _SineShapes(self.length, self.mass_per_length, self.k[:n])


class _PiecewiseCubic:
    """Piecewise cubic in every mode on breakpoints ``x_0 = 0 < ... < x_N = length``.

    Interval ``i`` holds ``phi_l(s) = sum_p c[i, p, l] (s - x_i)^(3 - p)``. The guideway calls
    this at every time step, so the evaluation is one ``searchsorted``, one gather and one
    batched matrix product that yields value and slope together. Two all-zero sentinel
    intervals, before 0 and after the length, make points off the girder give zero without a
    mask; the search grid ends one ulp beyond the length so that ``s = length`` itself still
    falls in the last real interval.
    """

    # powers and factors of (s - x_i) for the value row and the slope row
    _POW = np.array([[3.0, 2.0, 1.0, 0.0], [2.0, 1.0, 0.0, 0.0]])
    _FAC = np.array([[1.0, 1.0, 1.0, 1.0], [3.0, 2.0, 1.0, 0.0]])

    def __init__(self, x: np.ndarray, c: np.ndarray):
        x = np.asarray(x, dtype=float)
        c = np.asarray(c, dtype=float)                      # (N, 4, n_modes)
        self.x = x
        self.c = c
        n_int, _, n_modes = c.shape
        self._c_ext = np.zeros((n_int + 2, 4, n_modes))
        self._c_ext[1:-1] = c
        self._search = x.copy()
        self._search[-1] = np.nextafter(x[-1], np.inf)
        self._origin = np.concatenate([[0.0], x[:-1], [0.0]])

    @classmethod
    def from_ppoly(cls, pp) -> "_PiecewiseCubic":
        # scipy stores c[power, interval, mode]; the hot path wants the interval axis first
        return cls(pp.x, np.moveaxis(pp.c, 1, 0))

    def inside(self, s: np.ndarray):
        return self(s)

    def __call__(self, s: np.ndarray):
        i = np.searchsorted(self._search, s, side="right")
        d = s - self._origin[i]
        basis = (d[:, None, None] ** self._POW) * self._FAC          # (k, 2, 4)
        r = basis @ self._c_ext[i]                                    # (k, 2, n_modes)
        return r[:, 0], r[:, 1]

    def take(self, n: int) -> "_PiecewiseCubic":
        return _PiecewiseCubic(self.x, self.c[:, :, :n])


# --------------------------------------------------------------------------------------------
# ModeSet
# --------------------------------------------------------------------------------------------

class ModeSet:
    """Natural frequencies and mass-normalised bending modes of one girder.

    The girder occupies the local coordinate ``0 <= s <= length``; shapes and slopes are zero
    outside it, so a force off the girder has no modal force.

    Attributes
    ----------
    length : float
        Girder length ``n_spans * span_m`` [m].
    span_m : float
        Length of each of the equal spans [m].
    n_spans : int
        Number of spans (1, 2 or 3).
    mass_per_length : float
        Mass per length ``m`` used for the normalisation [kg/m].
    omega : numpy.ndarray
        Circular natural frequencies ``omega_l`` [rad/s], shape ``(n_modes,)``, ascending
        (read-only).
    source : str
        Where the modes came from (``"analytic"``, ``"FE, 48 elements/span"``, a file name).

    Notes
    -----
    Build instances with :func:`simple_span_modes`, :func:`continuous_span_modes`,
    :func:`girder_modes`, :func:`read_modes_file` or :meth:`from_piecewise_cubic`.
    """

    def __init__(self, length, span_m, n_spans, omega, mass_per_length, shapes, source=""):
        self.length = float(length)
        self.span_m = float(span_m)
        self.n_spans = int(n_spans)
        self.mass_per_length = float(mass_per_length)
        omega = np.array(omega, dtype=float)
        omega.setflags(write=False)
        self.omega = omega
        self._shapes = shapes
        self.source = str(source)

    @classmethod
    def from_piecewise_cubic(cls, breakpoints, coefficients, omega, span_m, n_spans,
                             mass_per_length, source="") -> "ModeSet":
        """Mode set from piecewise-cubic shapes (as :class:`scipy.interpolate.PPoly` stores them).

        Parameters
        ----------
        breakpoints : array_like, shape (n_int + 1,)
            Increasing breakpoints from 0 to the girder length [m].
        coefficients : array_like, shape (4, n_int, n_modes)
            ``coefficients[p, i, l]`` multiplies ``(s - breakpoints[i])^(3 - p)`` in mode ``l``.
            The shapes must already be mass-normalised.
        omega : array_like, shape (n_modes,)
            Circular frequencies [rad/s], ascending.
        span_m, n_spans, mass_per_length
            Girder description (see the class attributes).
        """
        x = np.asarray(breakpoints, dtype=float)
        c = np.asarray(coefficients, dtype=float)
        if c.ndim != 3 or c.shape[0] != 4 or c.shape[1] != len(x) - 1:
            raise ParameterError(f"coefficients must have shape (4, {len(x) - 1}, n_modes), "
                                 f"got {c.shape}")
        return cls(x[-1] - x[0], span_m, n_spans, omega, mass_per_length,
                   _PiecewiseCubic(x - x[0], np.moveaxis(c, 1, 0)), source)

    # --- simple properties ---------------------------------------------------------------
    @property
    def n_modes(self) -> int:
        """Number of modes."""
        return len(self.omega)

    @property
    def frequencies_hz(self) -> np.ndarray:
        """Natural frequencies ``f_l = omega_l / (2 pi)`` [Hz]."""
        return self.omega / (2.0 * math.pi)

    def midspan_positions(self) -> np.ndarray:
        """Local coordinate of each span's midspan, ``(k + 1/2) span_m`` [m], shape (n_spans,)."""
        return (np.arange(self.n_spans) + 0.5) * self.span_m

    def support_positions(self) -> np.ndarray:
        """Local coordinate of every support, ``k span_m`` for k = 0..n_spans [m]."""
        return np.arange(self.n_spans + 1) * self.span_m

    def truncated(self, n: int) -> "ModeSet":
        """The first ``n`` modes (1 <= n <= n_modes) as a new :class:`ModeSet`."""
        n = check_int("n_modes", n, 1, self.n_modes)
        return ModeSet(self.length, self.span_m, self.n_spans, self.omega[:n],
                       self.mass_per_length, self._shapes.take(n), self.source)

    # --- evaluation ----------------------------------------------------------------------
    def phi_dphi(self, s):
        """Mode shapes and slopes at the local coordinates ``s``, in one pass.

        Parameters
        ----------
        s : float or array_like, shape (k,)
            Local coordinate(s) [m]; points outside ``[0, length]`` give zero.

        Returns
        -------
        phi : numpy.ndarray, shape (k, n_modes) (``(n_modes,)`` for scalar ``s``)
            ``phi_l(s)`` [1/sqrt(kg)].
        dphi : numpy.ndarray, same shape
            Slopes ``d phi_l / ds`` [1/(m sqrt(kg))].
        """
        s_arr = np.asarray(s, dtype=float)
        scalar = s_arr.ndim == 0
        if s_arr.ndim > 1:
            raise ParameterError(f"s must be a scalar or 1-d array, got shape {s_arr.shape}")
        phi, dphi = self._shapes(s_arr.reshape(-1))
        if scalar:
            return phi[0], dphi[0]
        return phi, dphi

    def phi_dphi_on(self, s: np.ndarray):
        """:meth:`phi_dphi` for a 1-d float array ``s`` already within ``[0, length]`` (the
        guideway's hot path: no checks)."""
        return self._shapes.inside(s)

    def phi(self, s) -> np.ndarray:
        """Mode shapes ``phi_l(s)`` [1/sqrt(kg)]: shape (len(s), n_modes), 0 off the girder.

        A scalar ``s`` gives shape ``(n_modes,)``. See :meth:`phi_dphi`.
        """
        return self.phi_dphi(s)[0]

    def dphi(self, s) -> np.ndarray:
        """Mode slopes ``d phi_l/ds`` [1/(m sqrt(kg))]: shape (len(s), n_modes), 0 off the girder.

        A scalar ``s`` gives shape ``(n_modes,)``. See :meth:`phi_dphi`.
        """
        return self.phi_dphi(s)[1]

    def __repr__(self) -> str:
        f = ", ".join(f"{v:.4g}" for v in self.frequencies_hz[:4])
        more = ", ..." if self.n_modes > 4 else ""
        return (f"ModeSet({self.n_spans} x {self.span_m:g} m, m = {self.mass_per_length:g} kg/m, "
                f"{self.n_modes} modes, f = [{f}{more}] Hz, {self.source})")


# --------------------------------------------------------------------------------------------
# input checks shared by the constructors
# --------------------------------------------------------------------------------------------

def _check_girder(span_m, EI, mass_per_length, n_modes):
    span_m = check_range("span_m", span_m, 0.0, None, unit="m", lo_open=True)
    EI = check_range("EI", EI, 0.0, None, unit="N m^2", lo_open=True)
    m = check_range("mass_per_length", mass_per_length, 0.0, None, unit="kg/m", lo_open=True)
    n_modes = check_int("n_modes", n_modes, 1, MAX_MODES)
    return span_m, EI, m, n_modes


# --------------------------------------------------------------------------------------------
# analytic simple span
# --------------------------------------------------------------------------------------------

def simple_span_modes(span_m, EI, mass_per_length, n_modes) -> ModeSet:
    """Exact modes of one simply supported span.

    ``phi_k(s) = sqrt(2 / (m L)) sin(k pi s / L)`` and ``omega_k = (k pi / L)^2 sqrt(EI / m)``,
    k = 1..n_modes, with ``L = span_m``.

    Parameters
    ----------
    span_m : float
        Span length L [m], > 0.
    EI : float
        Bending stiffness [N m^2], > 0.
    mass_per_length : float
        Mass per length m [kg/m], > 0.
    n_modes : int
        Number of modes, 1..MAX_MODES.
    """
    L, EI, m, n = _check_girder(span_m, EI, mass_per_length, n_modes)
    k = np.arange(1, n + 1, dtype=float)
    omega = (k * math.pi / L) ** 2 * math.sqrt(EI / m)
    return ModeSet(L, L, 1, omega, m, _SineShapes(L, m, k), "analytic")


# --------------------------------------------------------------------------------------------
# Hermite beam finite elements
# --------------------------------------------------------------------------------------------

#: Largest number of free FE DOFs solved by the dense ``scipy.linalg.eigh``.
_DENSE_LIMIT = 400


def _default_elements_per_span(n_modes: int, n_spans: int) -> int:
    # Mode k of n equal spans has about ceil(k / n) half-waves per span; 8 cubic elements per
    # half-wave put the frequency error of the highest mode near 2e-5 (it falls as h^4), and
    # the lowest modes far below. More elements buy nothing: the roundoff of the eigensolver
    # grows with the mesh (the condition number of K rises as h^-4).
    half_waves = -(-n_modes // n_spans)
    return max(24, 8 * half_waves)


def _beam_matrices(n_elements: int, h: float, EI: float, m: float):
    """Assembled stiffness and consistent mass of a uniform Hermite beam, DOFs (w_i, theta_i)."""
    ke = (EI / h ** 3) * np.array([[12.0, 6 * h, -12.0, 6 * h],
                                   [6 * h, 4 * h * h, -6 * h, 2 * h * h],
                                   [-12.0, -6 * h, 12.0, -6 * h],
                                   [6 * h, 2 * h * h, -6 * h, 4 * h * h]])
    me = (m * h / 420.0) * np.array([[156.0, 22 * h, 54.0, -13 * h],
                                     [22 * h, 4 * h * h, 13 * h, -3 * h * h],
                                     [54.0, 13 * h, 156.0, -22 * h],
                                     [-13 * h, -3 * h * h, -22 * h, 4 * h * h]])
    nd = 2 * (n_elements + 1)
    dofs = 2 * np.arange(n_elements)[:, None] + np.arange(4)[None, :]      # (ne, 4)
    rows = np.repeat(dofs, 4, axis=1).ravel()
    cols = np.tile(dofs, (1, 4)).ravel()
    K = np.zeros((nd, nd))
    M = np.zeros((nd, nd))
    np.add.at(K, (rows, cols), np.tile(ke.ravel(), n_elements))
    np.add.at(M, (rows, cols), np.tile(me.ravel(), n_elements))
    return K, M


def continuous_span_modes(span_m, n_spans, EI, mass_per_length, n_modes,
                          elements_per_span=None) -> ModeSet:
    """Modes of ``n_spans`` equal continuous spans by Hermite cubic beam finite elements.

    Each span is divided into ``elements_per_span`` equal Euler-Bernoulli elements (cubic
    Hermite shape functions, consistent mass matrix ``m h / 420 [...]``); ``w = 0`` is imposed
    at every support by removing that DOF, the rotations stay free (moment-free ends,
    continuity over inner supports). The generalised symmetric problem is solved by
    ``scipy.linalg.eigh`` in its flexibility form ``M v = mu K v`` with ``mu = 1 / omega^2``,
    whose largest eigenvalues (the lowest modes) are far better conditioned than the smallest
    of ``K v = omega^2 M v``. Above 400 free DOFs (e.g. more than 8 modes per span) the banded
    matrices go to sparse shift-invert Lanczos about 0 (``scipy.sparse.linalg.eigsh``), which
    is several times faster there, and no less accurate (the dense reduction's roundoff grows
    with the condition number of K, ~h^-4).
    The eigenvectors are scaled to ``v^T M v = 1``: the Hermite interpolant of each is then
    exactly mass-normalised, because the consistent mass matrix integrates ``m phi_k phi_l``
    of that interpolant exactly.

    Signs: every mode has a positive slope at ``s = 0``.

    Parameters
    ----------
    span_m : float
        Length of each span [m], > 0.
    n_spans : int
        Number of equal spans, 1..3.
    EI : float
        Bending stiffness [N m^2], > 0.
    mass_per_length : float
        Mass per length [kg/m], > 0.
    n_modes : int
        Number of modes, 1..MAX_MODES and at most the number of free DOFs.
    elements_per_span : int, optional
        Mesh; default ``max(24, 8 ceil(n_modes / n_spans))``, which converges the requested
        frequencies to about 2e-5 relative (0.002 %) or better.
    """
    L, EI, m, n = _check_girder(span_m, EI, mass_per_length, n_modes)
    ns = check_int("n_spans", n_spans, 1, 3)
    if elements_per_span is None:
        eps = _default_elements_per_span(n, ns)
    else:
        eps = check_int("elements_per_span", elements_per_span, 1, 5000)
    ne = ns * eps
    h = L / eps
    K, M = _beam_matrices(ne, h, EI, m)
    fixed = 2 * eps * np.arange(ns + 1)                    # w at every support
    free = np.setdiff1d(np.arange(K.shape[0]), fixed)
    nf = len(free)
    if n > nf:
        raise ParameterError(f"n_modes = {n} is out of range; allowed [1, {nf}] with "
                             f"elements_per_span = {eps}")
    Kf = K[np.ix_(free, free)]
    Mf = M[np.ix_(free, free)]
    if nf <= _DENSE_LIMIT:
        import scipy.linalg     # here: a run on simple spans does not need it (0.3 s)
        mu, v = scipy.linalg.eigh(Mf, Kf, subset_by_index=[nf - n, nf - 1])
        omega2 = 1.0 / mu
    else:
        # the dense reduction costs O(nf^3) (seconds at 60 modes per span, worse with
        # oversubscribed BLAS threads); a sparse LU of the banded K costs O(nf)
        from scipy.sparse import csc_matrix
        from scipy.sparse.linalg import eigsh
        omega2, v = eigsh(csc_matrix(Kf), k=n, M=csc_matrix(Mf), sigma=0.0, which="LM")
    order = np.argsort(omega2)
    omega = np.sqrt(omega2[order])
    v = v[:, order]
    v /= np.sqrt(np.sum(v * (Mf @ v), axis=0))[None, :]
    full = np.zeros((K.shape[0], n))
    full[free] = v
    w_nodes = full[0::2]
    t_nodes = full[1::2]
    # deterministic sign: slope at s = 0 positive (it vanishes only if the first span were at
    # rest, which equal spans never are; the fallback keeps the choice defined anyway)
    ref = t_nodes[0].copy()
    weak = np.abs(ref) < 1e-9 * np.abs(t_nodes).max(axis=0)
    if weak.any():
        big = np.abs(w_nodes).argmax(axis=0)
        ref[weak] = w_nodes[big, np.arange(n)][weak]
    sign = np.where(ref < 0.0, -1.0, 1.0)
    w_nodes *= sign
    t_nodes *= sign
    x = np.linspace(0.0, ns * L, ne + 1)
    # the Hermite interpolant of the nodal values and slopes (maglev.splines: the formulas
    # of scipy's CubicHermiteSpline, without importing scipy.interpolate on a run's path)
    c = hermite_coefficients(x, w_nodes, t_nodes)
    return ModeSet(ns * L, L, ns, omega, m, _PiecewiseCubic(x, np.moveaxis(c, 1, 0)),
                   f"FE, {eps} elements/span")


def girder_modes(span_m, n_spans, EI, mass_per_length, n_modes) -> ModeSet:
    """Modes of one girder: analytic for a simple span, Hermite FE for 2 or 3 continuous spans.

    Parameters as in :func:`continuous_span_modes`.
    """
    ns = check_int("n_spans", n_spans, 1, 3)
    if ns == 1:
        return simple_span_modes(span_m, EI, mass_per_length, n_modes)
    return continuous_span_modes(span_m, ns, EI, mass_per_length, n_modes)


# --------------------------------------------------------------------------------------------
# static influence
# --------------------------------------------------------------------------------------------

def static_influence(modes: ModeSet, s_load, s_eval) -> np.ndarray:
    """Modal static deflection under unit downward loads.

    ``G[i, j] = sum_l phi_l(s_eval[i]) phi_l(s_load[j]) / omega_l^2`` [m/N]: the deflection at
    ``s_eval[i]`` under a unit force at ``s_load[j]``, truncated to the modes of ``modes``.
    With all the modes of an FE mode set it equals the FE static solution ``K^-1``.

    Parameters
    ----------
    modes : ModeSet
    s_load, s_eval : float or array_like
        Local coordinates of the loads and of the evaluation points [m].

    Returns
    -------
    numpy.ndarray, shape (len(s_eval), len(s_load))
        A scalar argument drops its axis.
    """
    pe = modes.phi(s_eval)
    pl = modes.phi(s_load)
    return (pe / modes.omega ** 2) @ pl.T


# --------------------------------------------------------------------------------------------
# modal-data files
# --------------------------------------------------------------------------------------------

#: [m] the least spacing of the samples of a modal-data file (a micrometre: far below any
#: measured or computed shape's)
SAMPLE_DX_MIN_M = 1e-6
_KEY_RE = re.compile(r"^#\s*([A-Za-z_][A-Za-z0-9_]*)\s*=\s*(.*?)\s*$")
_KEYS = ("mass_per_length_kg_m", "span_m", "n_spans")


def _gauss_mass_integrals(pp, m: float) -> np.ndarray:
    """``integral m phi_l^2 ds`` of a piecewise cubic, exactly (4-point Gauss per interval)."""
    g, wg = np.polynomial.legendre.leggauss(4)             # exact to degree 7 >= 6
    a, b = pp.x[:-1], pp.x[1:]
    half = 0.5 * (b - a)
    pts = (0.5 * (a + b))[:, None] + half[:, None] * g[None, :]
    vals = pp(pts.ravel())                                 # (n_int * 4, n_modes)
    weights = (half[:, None] * wg[None, :]).ravel()
    return m * np.einsum("i,il->l", weights, vals ** 2)


def read_modes_file(path, span_m=None, n_spans=None, mass_per_length=None) -> ModeSet:
    """Read frequencies and sampled mode shapes from a modal-data CSV file.

    The format is described in the module docstring. Each shape is interpolated with a
    natural cubic spline and re-normalised so that ``integral m phi^2 ds = 1``.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    span_m : float, optional
        Span length [m]; overrides the file's ``span_m``. Default: file, else length/n_spans.
    n_spans : int, optional
        Number of equal spans 1..3; overrides the file's ``n_spans``. Default: file, else 1.
    mass_per_length : float, optional
        Mass per length [kg/m]; overrides the file's ``mass_per_length_kg_m``. Required if the
        file does not give it.

    Raises
    ------
    DataFileError
        Missing or malformed file, or no mass per length known.
    ParameterError
        An argument is out of range.
    """
    name = os.fspath(path)
    if mass_per_length is not None:
        mass_per_length = check_range("mass_per_length", mass_per_length, 0.0, None,
                                      unit="kg/m", lo_open=True)
    if span_m is not None:
        span_m = check_range("span_m", span_m, 0.0, None, unit="m", lo_open=True)
    if n_spans is not None:
        n_spans = check_int("n_spans", n_spans, 1, 3)

    def fail(msg, line=None):
        where = f", line {line}" if line is not None else ""
        return DataFileError(f"modal data file {name}{where}: {msg}")

    def number(text, line, what):
        try:
            v = float(text)
        except ValueError:
            raise fail(f"{what} {text.strip()!r} is not a number", line) from None
        if not math.isfinite(v):
            raise fail(f"{what} {text.strip()!r} is not finite", line)
        return v

    try:
        # utf-8-sig: a byte order mark (spreadsheet exports) is no part of the first line
        with open(name, encoding="utf-8-sig") as fh:
            lines = fh.readlines()
    except OSError as e:
        raise fail(f"cannot be read ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise fail("is not a UTF-8 text file") from None

    meta = {}
    header = None
    freq = None
    rows = []
    row_lines = []
    for lineno, raw in enumerate(lines, start=1):
        text = raw.strip()
        if not text:
            continue
        if text.startswith("#"):
            mt = _KEY_RE.match(text)
            if mt and mt.group(1) in _KEYS:
                meta[mt.group(1)] = (number(mt.group(2), lineno, mt.group(1)), lineno)
            continue
        fields = [f.strip() for f in text.split(",")]
        if header is None:
            if fields[0].lower() not in ("x_m", "x"):
                raise fail(f"expected the header 'x_m,mode_1,...', got {text[:40]!r}", lineno)
            if len(fields) < 2:
                raise fail("the header names no mode column", lineno)
            header = fields
            continue
        if len(fields) != len(header):
            raise fail(f"{len(fields)} columns, the header has {len(header)}", lineno)
        if freq is None:
            if fields[0].lower() != "frequency_hz":
                raise fail(f"expected the row 'frequency_hz,f_1,...', got {text[:40]!r}", lineno)
            freq = np.array([number(f, lineno, "frequency") for f in fields[1:]])
            bad = np.nonzero(freq <= 0.0)[0]
            if bad.size:
                raise fail(f"frequency of {header[1 + bad[0]]} = {freq[bad[0]]:g} Hz "
                           "must be > 0", lineno)
            bad = np.nonzero((freq > MODE_FREQUENCY_MAX_HZ) | (freq < MODE_FREQUENCY_MIN_HZ))[0]
            if bad.size:
                raise fail(f"frequency of {header[1 + bad[0]]} = {freq[bad[0]]:g} Hz is out of "
                           f"range; allowed [{MODE_FREQUENCY_MIN_HZ:g}, "
                           f"{MODE_FREQUENCY_MAX_HZ:g}] Hz", lineno)
            continue
        rows.append([number(f, lineno, "value") for f in fields])
        row_lines.append(lineno)

    if header is None:
        raise fail("no header line 'x_m,mode_1,...'")
    if freq is None:
        raise fail("no 'frequency_hz' row")
    if len(rows) < 4:
        raise fail(f"{len(rows)} sample rows; at least 4 are needed")
    data = np.array(rows)
    x = data[:, 0]
    dx = np.diff(x)
    if (dx <= 0.0).any():
        k = int(np.nonzero(dx <= 0.0)[0][0]) + 1
        raise fail(f"x = {x[k]:g} m does not increase", row_lines[k])
    if (dx < SAMPLE_DX_MIN_M).any():
        # a spline through samples 1e-300 m apart overflows (numpy warned, the shape was NaN)
        k = int(np.nonzero(dx < SAMPLE_DX_MIN_M)[0][0]) + 1
        raise fail(f"x = {x[k]:.10g} m is {dx[k - 1]:.3g} m after the previous sample; "
                   f"allowed a spacing >= {SAMPLE_DX_MIN_M:g} m", row_lines[k])
    x = x - x[0]
    length = float(x[-1])
    shapes = data[:, 1:]

    if mass_per_length is None:
        if "mass_per_length_kg_m" not in meta:
            raise fail("mass per length unknown: add '# mass_per_length_kg_m = ...' or pass "
                       "mass_per_length")
        mass_per_length, ln = meta["mass_per_length_kg_m"]
        if mass_per_length <= 0.0:
            raise fail(f"mass_per_length_kg_m = {mass_per_length:g} must be > 0", ln)
    if n_spans is None:
        if "n_spans" in meta:
            v, ln = meta["n_spans"]
            if v not in (1.0, 2.0, 3.0):
                raise fail(f"n_spans = {v:g} is out of range; allowed 1, 2 or 3", ln)
            n_spans = int(v)
        else:
            n_spans = 1
    if span_m is None:
        if "span_m" in meta:
            span_m, ln = meta["span_m"]
            if span_m <= 0.0:
                raise fail(f"span_m = {span_m:g} must be > 0", ln)
        else:
            span_m = length / n_spans
    if abs(span_m * n_spans - length) > 1e-6 * length:
        raise fail(f"n_spans * span_m = {n_spans} x {span_m:g} m does not match the sampled "
                   f"length {length:g} m")

    order = np.argsort(freq, kind="stable")
    freq = freq[order]
    shapes = shapes[:, order]
    names = [header[1 + i] for i in order]

    # each shape divided by its largest sample first: the mass integral of a shape given at
    # 1e300 would overflow to inf and normalise it to zero (a silently rigid girder)
    amp = np.abs(shapes).max(axis=0)
    zero = np.nonzero(amp == 0.0)[0]
    if zero.size:
        raise fail(f"mode {names[zero[0]]} is zero everywhere")
    shapes = shapes / amp[None, :]
    from scipy.interpolate import CubicSpline   # (a modes file only: not on a default run)
    pp = CubicSpline(x, shapes, axis=0, bc_type="natural")
    mass = _gauss_mass_integrals(pp, mass_per_length)
    zero = np.nonzero(~(mass > 0.0) | ~np.isfinite(mass))[0]
    if zero.size:
        raise fail(f"mode {names[zero[0]]} is zero everywhere")
    scale = 1.0 / np.sqrt(mass)
    supports = np.arange(n_spans + 1) * span_m
    at_support = np.abs(pp(supports)) * scale               # normalised values
    peak = np.abs(pp(np.linspace(0.0, length, 20 * len(x)))).max(axis=0) * scale
    bad = np.argwhere(at_support > 0.01 * peak[None, :])
    if bad.size:
        i, l = bad[0]
        raise fail(f"mode {names[l]} is not zero at the support s = {supports[i]:g} m "
                   f"(check span_m and n_spans)")
    pp = CubicSpline(x, shapes * scale[None, :], axis=0, bc_type="natural")
    return ModeSet(length, span_m, n_spans, 2.0 * math.pi * freq, mass_per_length,
                   _PiecewiseCubic.from_ppoly(pp), f"file {os.path.basename(name)}")


def write_modes_file(modes: ModeSet, path, n_samples=201) -> None:
    """Write ``modes`` in the modal-data CSV format (see the module docstring).

    The shapes are sampled uniformly from 0 to the girder length; the number of samples is
    rounded up so that every support is a sample (``n_spans * ceil((n_samples - 1) / n_spans)
    + 1`` rows). Values are written with 17 significant digits.

    Parameters
    ----------
    modes : ModeSet
    path : str or os.PathLike
    n_samples : int
        Number of sample positions, 4..1e6.
    """
    n_samples = check_int("n_samples", n_samples, 4, 1_000_000)
    per_span = -(-(n_samples - 1) // modes.n_spans)
    x = np.linspace(0.0, modes.length, modes.n_spans * per_span + 1)
    phi = modes.phi(x)
    names = [f"mode_{k + 1}" for k in range(modes.n_modes)]
    out = [
        "# maglev modal data: mass-normalised bending modes of one girder",
        "# x_m: local coordinate from the girder start [m]; mode_k: shape phi_k [1/sqrt(kg)],",
        "# integral m phi_k phi_l dx = delta_kl; displacements positive downward",
        f"# source: {modes.source}",
        f"# mass_per_length_kg_m = {modes.mass_per_length:.17g}",
        f"# span_m = {modes.span_m:.17g}",
        f"# n_spans = {modes.n_spans}",
        "x_m," + ",".join(names),
        "frequency_hz," + ",".join(f"{f:.17g}" for f in modes.frequencies_hz),
    ]
    for xi, row in zip(x, phi):
        out.append(f"{xi:.17g}," + ",".join(f"{v:.17g}" for v in row))
    try:
        with open(os.fspath(path), "w", encoding="utf-8", newline="\n") as fh:
            fh.write("\n".join(out) + "\n")
    except OSError as e:
        raise DataFileError(f"modal data file {os.fspath(path)}: cannot be written "
                            f"({e.strerror or e})") from None
