"""Vertical irregularity (roughness) of the guideway's reaction plate.

The roughness ``z_r(x)`` [m] is positive **downward** (the project's convention) and is a
function of the track coordinate ``x`` [m] only (x = 0 where the first girder begins; the
rigid lead-in lies at x < 0). A magnet at ``x_j`` moving at speed ``V`` sees the surface
``z_r(x_j)`` and the surface rate ``V z_r'(x_j)``.

Two sources of a profile (docs/model.md §5):

* a synthetic profile drawn from a guideway irregularity PSD by the spectral representation
  method (:func:`synthetic_profile`), default: the FRA shape held white above 0.2 cycles/m,
  wavelengths 1.25 m to 100 m, 1000 log-spaced frequencies, seed 1;
* a measured profile read from a CSV file of ``x_m,z_m`` (:func:`profile_from_csv`).

Either way the profile is a cubic spline (so ``z_r'`` exists everywhere), optionally faded in
from zero over the start of its stretch, and optionally rescaled so that its largest ``|z_r|``
over the stretch equals a named level (:data:`LEVELS_M`). :func:`make_profile` is the single
entry point a run uses.
"""

from __future__ import annotations

import math
import os
from typing import Callable

import numpy as np

from .errors import DataFileError, ParameterError, check_choice, check_int, check_range

__all__ = [
    "LEVELS_M", "PSD_SHAPES", "RoughnessProfile", "SpectralSum", "zero_profile", "psd",
    "synthetic_profile", "profile_from_csv", "read_profile_csv", "write_profile_csv",
    "FILE_POINTS_MAX", "make_profile", "smootherstep",
]

#: Peak ``|z_r|`` [m] over the stretch the train runs on, per named level (paper section 4:
#: fair and poor are the normal profile rescaled).
LEVELS_M = {"none": 0.0, "fair": 2.1e-3, "normal": 4.1e-3, "poor": 6.1e-3}

#: The level that uses a roughness file as given (no rescaling); the default with a file.
LEVEL_FILE = "file"

#: Largest peak |z_r| [m] of a file used as given. Guideway irregularities are millimetres
#: (the paper's levels are 2.1 to 6.1 mm against a 10 mm nominal gap); a peak beyond 0.1 m is
#: almost surely a file written in mm (1000x) or corrupt, and would only end in a closed gap.
FILE_PEAK_MAX_M = 0.1

#: Most data points of a roughness file: 1 cm spacing over 2 km, 25 cm over 50 km, where a
#: run covers a few hundred metres. The file is parsed in Python and splined through every
#: point: 10 million points took minutes and 5.5 GB with nothing printed; 1 million took 13 s
#: to read on the shared 2-core machine, this limit 3 s at most, and the file beyond it is
#: refused at its first extra point.
FILE_POINTS_MAX = 200_000
#: [m] the range of a file's x_m and the least spacing of its points: a spline through points
#: 1e-300 m apart, or over x of 1e300 m, overflows (scipy warned and the profile was NaN);
#: 10,000 km and a micrometre are far beyond any measured track
FILE_X_MAX_M = 1e7
FILE_DX_MIN_M = 1e-6
#: [m] the largest |z_m| of a file (as given it must stay within FILE_PEAK_MAX_M; a file
#: rescaled by a level may be in any unit up to nanometres): the spline of values near 1e308
#: overflows
FILE_Z_MAX_M = 1e9

#: FRA PSD break frequencies [cycles/m] and the frequency above which "fra-white" is flat.
#: FRA_WHITE_ABOVE is calibrated (docs/model.md, "Calibration") on the mean over roughness
#: seeds 1-4: 0.2 cycles/m (white below 5 m wavelength) with the LQG softness 0.6 keeps the
#: rigid-track gap flat over 20-120 km/h (max / min 1.17) and brings the roughness/deflection
#: crossover to 58 km/h; 0.18 with softness 0.55 (the calibration on seed 1 alone) put it at
#: 71 km/h on that mean.
FRA_W1 = 0.0233
FRA_W2 = 0.131
FRA_WHITE_ABOVE = 0.2

#: Default band of a synthetic profile [m] (the spec's 1.25-100 m: the measured record's
#: 1.25 m pitch to the longest wave that a 4.1 mm peak over a run's stretch leaves to the
#: shorter ones; a longer one takes the peak and lowers the gaps, docs/model.md §8.1).
WAVELENGTH_MIN_M = 1.25
WAVELENGTH_MAX_M = 100.0

#: Largest node spacing [m] of the spline through a synthetic profile. 0.05 m puts 25 nodes
#: on the shortest default wavelength (1.25 m): the spline's relative error is then about
#: (5/384)(2 pi h / lambda)^4 ~ 5e-5 in z and (1/24)(2 pi h / lambda)^3 ~ 7e-4 in z'.
SAMPLE_DX_M = 0.05
#: Nodes per shortest wavelength, when that wavelength is shorter than 25 * SAMPLE_DX_M.
_NODES_PER_WAVELENGTH = 25

#: Default number of frequencies of a synthetic profile.
N_FREQUENCIES = 1000


def _fra(W: np.ndarray) -> np.ndarray:
    W2sq = W * W
    return FRA_W2 ** 2 * (W2sq + FRA_W1 ** 2) / (W2sq * W2sq * (W2sq + FRA_W2 ** 2))


def _fra_white(W: np.ndarray) -> np.ndarray:
    # Short waves carry the speed-independent part of the gap on rigid track (docs/model.md §5):
    # the plain FRA shape falls as W^-2 there and would starve it.
    return _fra(np.minimum(W, FRA_WHITE_ABOVE))


_PSD_REGISTRY: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "fra-white": _fra_white,
    "fra": _fra,
}
#: Names of the available PSD shapes; the first is the default.
PSD_SHAPES = tuple(_PSD_REGISTRY)


def psd(W, shape: str = "fra-white") -> np.ndarray:
    """One-sided PSD shape of the guideway irregularity, arbitrary scale.

    .. math::

        S_{FRA}(W) = \\frac{W_2^2 (W^2 + W_1^2)}{W^4 (W^2 + W_2^2)}, \\qquad
        W_1 = 0.0233,\\; W_2 = 0.131 \\text{ cycles/m}

    ``"fra-white"`` (default) is :math:`S_{FRA}(\\min(W, 0.2))`: held flat (white) above
    W = FRA_WHITE_ABOVE = 0.2 cycles/m; ``"fra"`` is the plain shape. Only the shape matters
    because a profile is rescaled to a peak level.

    Parameters
    ----------
    W : float or array_like
        Spatial frequency [cycles/m], > 0.
    shape : str
        One of :data:`PSD_SHAPES`.

    Returns
    -------
    numpy.ndarray
        S(W) [m^2 / (cycles/m), up to a constant factor], same shape as ``W``.
    """
    check_choice("roughness.psd_shape", shape, PSD_SHAPES)
    Wa = np.asarray(W, dtype=float)
    if Wa.size and not np.all(Wa > 0.0):
        raise ParameterError("psd: spatial frequency W must be > 0 cycles/m (and finite)")
    return _PSD_REGISTRY[shape](Wa)


def smootherstep(u):
    """C2 ramp ``w(u) = 6u^5 - 15u^4 + 10u^3`` on [0, 1], 0 below, 1 above, and ``dw/du``.

    w, w' and w'' vanish at u = 0 and w' and w'' at u = 1, so a profile multiplied by w starts
    from zero value and slope and joins the unfaded profile with continuous curvature.

    Returns
    -------
    (w, dw_du) : tuple of numpy.ndarray
    """
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    w = u * u * u * (u * (6.0 * u - 15.0) + 10.0)
    dw = 30.0 * u * u * (u - 1.0) ** 2
    return w, dw


class SpectralSum:
    """Spectral representation sum, unscaled and without fade.

    .. math::

        z_s(x) = \\sum_k a_k \\cos(2\\pi W_k x + \\varphi_k), \\qquad a_k = \\sqrt{2 S(W_k) \\Delta W_k}

    evaluated at the absolute track coordinate ``x`` [m], so that a profile built on a longer
    stretch has the same ``z_s`` on the common part.

    Attributes
    ----------
    W : numpy.ndarray
        Frequencies W_k [cycles/m].
    amp : numpy.ndarray
        Amplitudes a_k [arbitrary units, scaled later].
    phi : numpy.ndarray
        Phases phi_k [rad].
    """

    def __init__(self, W, amp, phi):
        self.W = np.asarray(W, dtype=float)
        self.amp = np.asarray(amp, dtype=float)
        self.phi = np.asarray(phi, dtype=float)
        self._k = 2.0 * math.pi * self.W

    def _eval(self, x, deriv: bool) -> np.ndarray:
        xa = np.asarray(x, dtype=float)
        flat = xa.ravel()
        out = np.empty(flat.size)
        # Chunks bound the memory of the (points x frequencies) phase matrix.
        step = max(1, 2_000_000 // max(1, self.W.size))
        for s in range(0, flat.size, step):
            arg = np.outer(flat[s:s + step], self._k) + self.phi
            if deriv:
                out[s:s + step] = -(np.sin(arg) @ (self.amp * self._k))
            else:
                out[s:s + step] = np.cos(arg) @ self.amp
        return out.reshape(xa.shape)

    def __call__(self, x) -> np.ndarray:
        """z_s(x) [arbitrary units]."""
        return self._eval(x, False)

    def derivative(self, x) -> np.ndarray:
        """dz_s/dx = -sum_k a_k 2 pi W_k sin(2 pi W_k x + phi_k) [arbitrary units / m]."""
        return self._eval(x, True)

    def on_grid(self, i0: int, n: int, h: float) -> np.ndarray:
        """z_s at x = i h for the integers i = i0 .. i0+n-1, fast.

        Splits i = i0 + b M + m into blocks, so that
        ``exp(j 2 pi W (x_b + m h)) = exp(j 2 pi W m h) exp(j 2 pi W x_b)`` turns the sum over
        all nodes into one complex matrix product (BLAS) with only about 2 sqrt(n) N complex
        exponentials instead of n N cosines.
        """
        if n <= 0:
            return np.empty(0)
        M = int(min(max(16, round(math.sqrt(n))), n))
        B = -(-n // M)
        P = np.exp(1j * np.outer(np.arange(M) * h, self._k))                  # (M, N)
        xb = (i0 + np.arange(B) * M) * h
        Q = self.amp[:, None] * np.exp(1j * (np.outer(self._k, xb) + self.phi[:, None]))
        return (P @ Q).real.T.ravel()[:n]


class RoughnessProfile:
    """A roughness profile z_r(x) [m] as a piecewise cubic (a cubic spline) on [x_start, x_end].

    Within interval ``i`` (``breaks[i] <= x <= breaks[i+1]``), with ``t = x - breaks[i]``,

    .. math:: z_r = c_{0i} t^3 + c_{1i} t^2 + c_{2i} t + c_{3i}, \\qquad
              z_r' = 3 c_{0i} t^2 + 2 c_{1i} t + c_{2i}

    (scipy ``PPoly`` coefficient layout). Evaluation outside ``[x_start, x_end]`` is refused:
    a run checks the stretch it needs once with :meth:`check_covers`.

    Parameters
    ----------
    breaks : array_like, shape (n+1,)
        Strictly increasing break points [m].
    c : array_like, shape (4, n)
        Polynomial coefficients, highest power first [m / m^p].
    x_start, x_end : float, optional
        The stretch the profile is defined on [m]; default and maximum: the breaks' range.
    source : str, optional
        What the profile was made from (a file path, or a description), used in messages.
    scale : float
        Factor already applied to the coefficients to reach ``level`` (1 if none).
    level : str or None
        The named level the profile was scaled to, or None if used as given.
    spectral : SpectralSum or None
        For synthetic profiles, the unscaled, unfaded sum the spline was sampled from.
    fade_in_m : float
        Length of the fade-in at the start of the stretch [m].
    file_path : str or None
        The file the profile was read from (then :meth:`check_covers` raises DataFileError).
    end_value : float or None
        z at the last break, if known exactly (the last sample); else from the polynomial.

    Attributes
    ----------
    x_start, x_end : float
        The stretch [m].
    """

    def __init__(self, breaks, c, x_start=None, x_end=None, *, source: str = "roughness profile",
                 scale: float = 1.0, level: str | None = None,
                 spectral: SpectralSum | None = None, fade_in_m: float = 0.0,
                 file_path: str | None = None, end_value: float | None = None):
        b = np.ascontiguousarray(breaks, dtype=float)
        c = np.asarray(c, dtype=float)
        if b.ndim != 1 or b.size < 2 or c.shape != (4, b.size - 1):
            raise ParameterError("RoughnessProfile: need breaks of shape (n+1,) and c of shape "
                                 "(4, n)")
        if not np.all(np.diff(b) > 0):
            raise ParameterError("RoughnessProfile: breaks must increase strictly")
        self.breaks = b
        self.c = c
        self.x_start = float(b[0] if x_start is None else x_start)
        self.x_end = float(b[-1] if x_end is None else x_end)
        if not (b[0] <= self.x_start < self.x_end <= b[-1]):
            raise ParameterError(
                f"RoughnessProfile: stretch [{self.x_start:g}, {self.x_end:g}] m must lie within "
                f"the breaks [{b[0]:g}, {b[-1]:g}] m")
        self.source = source
        self.file_path = file_path
        self.scale = float(scale)
        self.level = level
        self.spectral = spectral
        self.fade_in_m = float(fade_in_m)
        self._peak = None
        # A float from e.g. x_c + a_j may land a rounding error outside the stretch.
        tol = 1e-9 * max(1.0, abs(self.x_start), abs(self.x_end))
        self._lo = self.x_start - tol
        self._hi = self.x_end + tol

        n = c.shape[1]
        # One gather per call: row i holds the break and everything the two polynomials need.
        tab = np.empty((n + 1, 7))
        tab[:n, 0] = b[:-1]
        tab[:n, 1:5] = c.T
        tab[:n, 5] = 3.0 * c[0]
        tab[:n, 6] = 2.0 * c[1]
        # Extra row at the last break: linear continuation with the end value and slope, so
        # that z(x_end) is the end value itself (a measured point) rather than a Horner sum.
        h_last = b[-1] - b[-2]
        c0, c1, c2, c3 = c[:, -1]
        d_end = (3.0 * c0 * h_last + 2.0 * c1) * h_last + c2
        z_end = (((c0 * h_last + c1) * h_last + c2) * h_last + c3 if end_value is None
                 else float(end_value))
        tab[n] = (b[-1], 0.0, 0.0, d_end, z_end, 0.0, 0.0)
        self.end_value = z_end
        self._tab = tab
        self._n = n
        self._grid = self._detect_grid()

    # -- evaluation ---------------------------------------------------------------------------
    def _detect_grid(self):
        """Set up the integer-division lookup if the interior breaks are equally spaced.

        Then row ``int((x - A) / h)`` of a padded copy of the coefficient table holds the
        interval of x: no binary search and no clipping. ``A`` lies a few intervals below the
        stretch so that the truncation is a floor; pad rows repeat the first interval before
        it and hold the extension row after the last break. The first and last intervals
        may be up to a few h long (beyond that, searchsorted).
        Returns (A, 1/h, table) or None; verified on probe points so that a grid that is
        only nearly uniform falls back to searchsorted.
        """
        b, n = self.breaks, self._n
        if n < 4:
            return None
        h = (b[-2] - b[1]) / (n - 2)
        if np.max(np.abs(np.diff(b[1:-1]) - h)) > 1e-9 * h:
            return None
        off = int(math.ceil((b[1] - self._lo) / h)) + 1
        if off > 8 or (self._hi - b[-2]) / h > 8:
            return None
        A = b[1] - off * h
        inv_h = 1.0 / h
        rows = int((self._hi - A) * inv_h) + 2
        interval = np.clip(np.arange(rows) - off + 1, 0, n - 1)
        # Rows that start at or after the last break hold the extension row (exact x_end).
        r_end = (b[-1] - A) * inv_h
        first_ext = int(r_end) if r_end - int(r_end) < 1e-9 else int(r_end) + 1
        interval[first_ext:] = n
        tab = self._tab[interval]
        lengths = np.diff(b)
        probe = np.concatenate([b[:-1] + 1e-6 * lengths, 0.5 * (b[:-1] + b[1:]),
                                b[1:] - 1e-6 * lengths])
        probe = probe[(probe >= self._lo) & (probe <= self._hi)]
        got = tab[((probe - A) * inv_h).astype(np.intp), 0]
        want = b[np.searchsorted(b, probe, side="right") - 1]
        if not np.array_equal(got, want):
            return None
        return A, inv_h, tab

    def _rows(self, flat):
        g = self._grid
        if g is None:
            i = np.searchsorted(self.breaks, flat, side="right") - 1
            return self._tab[np.clip(i, 0, self._n, out=i)]
        return g[2][((flat - g[0]) * g[1]).astype(np.intp)]

    def _refuse(self, flat):
        bad = flat[~((flat >= self._lo) & (flat <= self._hi))]
        v = float(bad[0]) if bad.size else float("nan")
        raise ParameterError(
            f"roughness: x = {v:.10g} m is outside the stretch "
            f"[{self.x_start:g}, {self.x_end:g}] m of {self.source}")

    def z_slope(self, x):
        """Elevation and slope in one pass (the hot path, called every time step).

        Parameters
        ----------
        x : float or array_like
            Track coordinates [m] within [x_start, x_end].

        Returns
        -------
        z : numpy.ndarray
            z_r(x) [m], positive downward, shape of ``x``.
        slope : numpy.ndarray
            dz_r/dx [-], shape of ``x``; a magnet at speed V sees the surface rate V*slope.
        """
        xa = np.asarray(x, dtype=float)
        flat = xa.reshape(-1)
        if flat.size and not (flat.min() >= self._lo and flat.max() <= self._hi):
            self._refuse(flat)
        z, s = self.z_slope_within(flat)
        return z.reshape(xa.shape), s.reshape(xa.shape)

    def z_slope_within(self, x: np.ndarray):
        """:meth:`z_slope` for a 1-d float array already within the stretch (no checks: the
        guideway's hot path, which checks its ports in the step)."""
        r = self._rows(x)
        t = x - r[:, 0]
        z = ((r[:, 1] * t + r[:, 2]) * t + r[:, 3]) * t + r[:, 4]
        s = (r[:, 5] * t + r[:, 6]) * t + r[:, 3]
        return z, s

    def z(self, x) -> np.ndarray:
        """Elevation z_r(x) [m], positive downward, shape of ``x``."""
        return self.z_slope(x)[0]

    def slope(self, x) -> np.ndarray:
        """Slope dz_r/dx [-], shape of ``x``."""
        return self.z_slope(x)[1]

    __call__ = z

    # -- properties of the whole profile ------------------------------------------------------
    def peak(self) -> float:
        """Largest |z_r| over [x_start, x_end] [m], exact for the spline.

        Each interval's cubic is checked at its ends (clipped to the stretch) and at the roots
        of its derivative that fall inside, so no sampling error enters.
        """
        if self._peak is None:
            self._peak = _spline_peak(self.breaks, self.c, self.x_start, self.x_end)
        return self._peak

    def check_covers(self, x0: float, x1: float) -> None:
        """Refuse if the profile does not cover [x0, x1] [m].

        Raises
        ------
        DataFileError
            For a profile read from a file (the message names the file, its range and the
            stretch needed).
        ParameterError
            For any other profile, or if x0 > x1.
        """
        x0 = check_range("roughness stretch start x0", x0, unit="m")
        x1 = check_range("roughness stretch end x1", x1, unit="m")
        if x1 < x0:
            raise ParameterError(f"roughness: stretch needed [{x0:g}, {x1:g}] m has its end "
                                 f"before its start")
        if x0 >= self._lo and x1 <= self._hi:
            return
        msg = (f"covers x = [{self.x_start:g}, {self.x_end:g}] m but the run needs "
               f"x = [{x0:g}, {x1:g}] m")
        if self.file_path is not None:
            raise DataFileError(f"roughness file {self.file_path}: {msg}")
        raise ParameterError(f"{self.source} {msg}")

    def samples(self, dx: float = 0.25):
        """Equally spaced samples for a CSV file or a plot.

        Parameters
        ----------
        dx : float
            Largest spacing [m]; the actual spacing is (x_end - x_start)/ceil(...) <= dx so
            that both ends are samples.

        Returns
        -------
        x, z : numpy.ndarray
            Coordinates [m] and z_r [m].
        """
        L = self.x_end - self.x_start
        dx = check_range("dx", dx, 0.0, None, unit="m", lo_open=True)
        n = max(1, int(math.ceil(L / dx - 1e-9)))
        x = np.linspace(self.x_start, self.x_end, n + 1)
        return x, self.z(x)

    def __repr__(self):
        lvl = "as given" if self.level is None else self.level
        return (f"RoughnessProfile({self.source}, x=[{self.x_start:g}, {self.x_end:g}] m, "
                f"{lvl}, peak={self.peak() * 1e3:.4g} mm)")


def _spline_peak(breaks, c, x0, x1) -> float:
    """max |piecewise cubic| over [x0, x1]; see RoughnessProfile.peak."""
    lo = np.maximum(breaks[:-1], x0)
    hi = np.minimum(breaks[1:], x1)
    keep = hi >= lo
    tl = (lo - breaks[:-1])[keep]
    th = (hi - breaks[:-1])[keep]
    c0, c1, c2, c3 = (ci[keep] for ci in c)

    def val(t):
        return ((c0 * t + c1) * t + c2) * t + c3

    best = np.maximum(np.abs(val(tl)), np.abs(val(th)))
    # Roots of 3 c0 t^2 + 2 c1 t + c2 by the cancellation-free formula.
    a, bq, cq = 3.0 * c0, 2.0 * c1, c2
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = bq * bq - 4.0 * a * cq
        sq = np.sqrt(np.where(disc >= 0.0, disc, np.nan))
        q = -0.5 * (bq + np.copysign(sq, bq))
        r1 = q / a
        r2 = cq / q
        lin = -cq / bq          # a == 0: the derivative is linear
        r1 = np.where(a == 0.0, lin, r1)
        for r in (r1, r2):
            ok = np.isfinite(r) & (r > tl) & (r < th)
            vr = np.abs(val(np.where(ok, r, tl)))
            best = np.where(ok, np.maximum(best, vr), best)
    return float(best.max()) if best.size else 0.0


def _from_spline(x, y, bc_type, **kw) -> RoughnessProfile:
    if isinstance(bc_type, tuple) and all(b[0] == 1 for b in bc_type):
        # clamped (the synthetic profiles, faded files): numpy alone, so that a run does not
        # import scipy.interpolate (maglev.splines)
        from .splines import clamped_coefficients
        c = clamped_coefficients(x, y, bc_type[0][1], bc_type[1][1])
        return RoughnessProfile(np.asarray(x, dtype=float), c, end_value=y[-1], **kw)
    from scipy.interpolate import CubicSpline
    cs = CubicSpline(x, y, bc_type=bc_type)
    return RoughnessProfile(cs.x, cs.c, end_value=y[-1], **kw)


def _scale_to(p: RoughnessProfile, level: str) -> RoughnessProfile:
    peak = p.peak()
    target = LEVELS_M[level]
    if not peak > 0.0:
        where = f"roughness file {p.file_path}" if p.file_path else p.source
        raise DataFileError(f"{where}: profile is zero over the stretch; cannot scale it to "
                            f"level {level!r} ({target * 1e3:g} mm)")
    s = target / peak
    q = RoughnessProfile(p.breaks, p.c * s, p.x_start, p.x_end, source=p.source,
                         scale=p.scale * s, level=level, spectral=p.spectral,
                         fade_in_m=p.fade_in_m, file_path=p.file_path,
                         end_value=p.end_value * s)
    return q


def _check_stretch(x_start, x_end, fade_in_m):
    x0 = check_range("roughness x_start", x_start, unit="m")
    x1 = check_range("roughness x_end", x_end, unit="m")
    if not x1 > x0:
        raise ParameterError(f"roughness x_end = {x1:g} m must be greater than x_start = {x0:g} m")
    f = check_range("roughness.fade_in_m", fade_in_m, 0.0, x1 - x0, unit="m")
    return x0, x1, f


def _check_level(level, allow_none: bool):
    """None (as given; only where ``allow_none``), or a key of :data:`LEVELS_M`; the level
    ``"file"`` is None where a file is given and refused otherwise."""
    if level == LEVEL_FILE and allow_none:
        return None
    if level is None and allow_none:
        return None
    if level == LEVEL_FILE:
        raise ParameterError("roughness.level = 'file' uses roughness.file as given, but no "
                             "roughness.file is set")
    return check_choice("roughness.level", level, tuple(LEVELS_M) + ((LEVEL_FILE,) if allow_none else ()))


def zero_profile(x_start: float, x_end: float) -> RoughnessProfile:
    """Level "none": z_r = z_r' = 0 on [x_start, x_end] [m]."""
    x0, x1, _ = _check_stretch(x_start, x_end, 0.0)
    return RoughnessProfile([x0, x1], np.zeros((4, 1)), source="zero roughness profile",
                            scale=0.0, level="none")


def _grid_nodes(x0: float, x1: float, h: float) -> tuple[np.ndarray, int]:
    """Nodes {x0} + {i h inside} + {x1}: interior nodes on absolute multiples of h.

    Absolute nodes make a profile on a longer stretch interpolate the same values at the same
    places on the common part. End intervals are kept between h/4 and 5h/4 long so that no
    near-degenerate interval spoils the spline.
    """
    i0 = int(math.ceil((x0 + 0.25 * h) / h))
    i1 = int(math.floor((x1 - 0.25 * h) / h))
    if i1 < i0:
        return np.array([x0, x1]), i0
    x = np.empty(i1 - i0 + 3)
    x[0], x[-1] = x0, x1
    x[1:-1] = np.arange(i0, i1 + 1) * h
    return x, i0


def synthetic_profile(x_start: float, x_end: float, level: str | None = "normal", seed: int = 1,
                      psd_shape: str = "fra-white", wavelength_min_m: float | None = None,
                      wavelength_max_m: float | None = None, n_frequencies: int = N_FREQUENCIES,
                      fade_in_m: float = 0.0) -> RoughnessProfile:
    """Synthetic profile by the spectral representation method, scaled to a level's peak.

    .. math::

        z_s(x) &= \\sum_{k=1}^{N} \\sqrt{2 S(W_k) \\Delta W_k}\\, \\cos(2 \\pi W_k x + \\varphi_k) \\\\
        z_r(x) &= s \\; w\\!\\left(\\frac{x - x_{start}}{L_{fade}}\\right) z_s(x), \\qquad
        s = \\frac{\\text{level}}{\\max_{[x_{start}, x_{end}]} |w z_s|}

    The band [1/wavelength_max_m, 1/wavelength_min_m] is cut into N bins of equal width in
    log W (the PSD spans decades; equal bins in W would put a large share of the variance into
    the lowest one or two cosines). Each W_k is drawn uniformly inside its bin (so the sum
    is not periodic over any stretch) and each phase uniformly in [0, 2 pi), both from
    ``numpy.random.default_rng(seed)``: jitter first, then phases. The sum is of the absolute
    x, so a longer stretch leaves z_s unchanged where they overlap. It is sampled at nodes
    on absolute multiples of h = min(0.05 m, wavelength_min_m/25) plus the two ends, faded by
    the smootherstep ``w`` and interpolated by a cubic spline clamped to the exact end slopes.
    The scale s makes the spline's exact peak equal the level.

    Parameters
    ----------
    x_start, x_end : float
        Stretch [m] (lead-in start to lead-out end).
    level : str or None
        Key of :data:`LEVELS_M`; None leaves the profile unscaled (``scale`` = 1).
    seed : int
        Seed (>= 0); the same seed gives the same profile on every machine.
    psd_shape : str
        One of :data:`PSD_SHAPES`.
    wavelength_min_m, wavelength_max_m : float, optional
        Band [m]; default :data:`WAVELENGTH_MIN_M`, :data:`WAVELENGTH_MAX_M` (1.25, 100 m).
    n_frequencies : int
        Number N of cosines.
    fade_in_m : float
        Length [m] over which z_r and z_r' rise from zero at x_start.

    Returns
    -------
    RoughnessProfile
        With ``spectral`` (the unscaled sum) and ``scale`` (s) set.
    """
    x0, x1, fade = _check_stretch(x_start, x_end, fade_in_m)
    level = _check_level(level, allow_none=True)
    seed = check_int("roughness.seed", seed, 0)
    check_choice("roughness.psd_shape", psd_shape, PSD_SHAPES)
    # read at call time, so that a calibration candidate can set the module's band
    wavelength_min_m = WAVELENGTH_MIN_M if wavelength_min_m is None else wavelength_min_m
    wavelength_max_m = WAVELENGTH_MAX_M if wavelength_max_m is None else wavelength_max_m
    lam_min = check_range("roughness.wavelength_min_m", wavelength_min_m, 0.0, None,
                          unit="m", lo_open=True)
    lam_max = check_range("roughness.wavelength_max_m", wavelength_max_m, lam_min, None,
                          unit="m", lo_open=True)
    n_f = check_int("roughness.n_frequencies", n_frequencies, 1, 1_000_000)
    if level == "none":
        return zero_profile(x0, x1)

    rng = np.random.default_rng(seed)
    W_lo, W_hi = 1.0 / lam_max, 1.0 / lam_min
    edges = W_lo * (W_hi / W_lo) ** (np.arange(n_f + 1) / n_f)
    edges[-1] = W_hi
    dW = np.diff(edges)
    W = edges[:-1] + rng.random(n_f) * dW
    phi = rng.uniform(0.0, 2.0 * math.pi, n_f)
    amp = np.sqrt(2.0 * psd(W, psd_shape) * dW)
    # Normalise for readable unscaled values (the level scaling removes it anyway).
    amp /= math.sqrt(np.sum(amp * amp) / 2.0)
    ss = SpectralSum(W, amp, phi)

    h = min(SAMPLE_DX_M, lam_min / _NODES_PER_WAVELENGTH)
    x, i0 = _grid_nodes(x0, x1, h)
    y = np.empty_like(x)
    y[1:-1] = ss.on_grid(i0, x.size - 2, h)
    ends = np.array([x0, x1])
    y[[0, -1]] = ss(ends)
    d_ends = ss.derivative(ends)
    if fade > 0.0:
        w, dw = smootherstep((x - x0) / fade)
        wE, dwE = smootherstep((ends - x0) / fade)
        d_ends = wE * d_ends + dwE / fade * y[[0, -1]]
        y *= w
    p = _from_spline(x, y, ((1, d_ends[0]), (1, d_ends[1])),
                     source=f"synthetic roughness profile (psd {psd_shape!r}, seed {seed})",
                     spectral=ss, fade_in_m=fade)
    return _scale_to(p, level) if level is not None else p


# -- files ------------------------------------------------------------------------------------
def read_profile_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """Read the points of a roughness file.

    Format: one point per line, ``x_m,z_m`` (track coordinate [m], z_r [m] positive
    downward); an optional header line whose entries are not numbers; blank lines and lines
    starting with '#' (or the part of a line after '#') are ignored; a UTF-8 byte order mark at
    the start is accepted. At most :data:`FILE_POINTS_MAX` points, |x_m| <=
    :data:`FILE_X_MAX_M`, a spacing >= :data:`FILE_DX_MIN_M`, |z_m| <= :data:`FILE_Z_MAX_M`.

    Returns
    -------
    x, z : numpy.ndarray
        The points, x strictly increasing, at least 4 of them.

    Raises
    ------
    DataFileError
        Missing/unreadable file, wrong column count, non-numeric or non-finite entry,
        non-increasing x, fewer than 4 points; the one-line message names the file and line.
    """
    name = os.fspath(path)
    where = f"roughness file {name}"
    try:
        # line by line, so that memory stays bounded and a file beyond the limit is refused
        # at its first extra point; utf-8-sig: a byte order mark (spreadsheet exports) is
        # no part of the first line
        with open(name, encoding="utf-8-sig") as fh:
            return _parse_profile_lines(fh, where)
    except FileNotFoundError:
        raise DataFileError(f"{where}: not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataFileError(f"{where}: cannot be read ({exc.__class__.__name__})") from None


def _parse_profile_lines(lines, where):
    xs: list[float] = []
    zs: list[float] = []
    seen_row = False
    for lineno, raw in enumerate(lines, start=1):
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        fields = [f.strip() for f in text.split(",")]
        if len(fields) != 2:
            raise DataFileError(f"{where}: line {lineno}: {len(fields)} columns; expected 2 "
                                f"(x_m,z_m)")
        vals = []
        for f in fields:
            try:
                vals.append(float(f))
            except ValueError:
                vals.append(None)
        if not seen_row and vals[0] is None and vals[1] is None:
            seen_row = True          # header line
            continue
        seen_row = True
        for f, v in zip(fields, vals):
            if v is None or not math.isfinite(v):
                raise DataFileError(f"{where}: line {lineno}: entry {f!r} is not a finite number")
        if xs and not vals[0] > xs[-1]:
            raise DataFileError(f"{where}: line {lineno}: x_m = {vals[0]:g} does not increase "
                                f"(previous x_m = {xs[-1]:g})")
        if not abs(vals[1]) <= FILE_Z_MAX_M:
            raise DataFileError(f"{where}: line {lineno}: z_m = {vals[1]:g} m is out of range; "
                                f"allowed <= {FILE_PEAK_MAX_M:g} m as given, |z_m| <= "
                                f"{FILE_Z_MAX_M:g} m with roughness.level set to rescale it "
                                f"(z_m is in metres)")
        if not abs(vals[0]) <= FILE_X_MAX_M:
            raise DataFileError(f"{where}: line {lineno}: x_m = {vals[0]:g} m is out of range; "
                                f"allowed [-{FILE_X_MAX_M:g}, {FILE_X_MAX_M:g}] m")
        if xs and vals[0] - xs[-1] < FILE_DX_MIN_M:
            raise DataFileError(f"{where}: line {lineno}: x_m = {vals[0]:.10g} is "
                                f"{vals[0] - xs[-1]:.3g} m after the previous point; allowed a "
                                f"spacing >= {FILE_DX_MIN_M:g} m")
        if len(xs) == FILE_POINTS_MAX:
            raise DataFileError(f"{where}: line {lineno}: more than {FILE_POINTS_MAX:,} data "
                                f"points; allowed at most {FILE_POINTS_MAX:,} (cut it to the "
                                f"run's stretch or resample it)")
        xs.append(vals[0])
        zs.append(vals[1])
    if len(xs) < 4:
        raise DataFileError(f"{where}: {len(xs)} data points; need at least 4")
    return np.array(xs), np.array(zs)


def profile_from_csv(path, level: str | None = None, fade_in_m: float = 0.0,
                     x_start: float | None = None, x_end: float | None = None) -> RoughnessProfile:
    """Profile from a file of measured points (e.g. versine data at 1.25 m spacing).

    Without a fade-in the profile is the not-a-knot cubic spline through the file's points, so
    it passes through them exactly. With a fade-in, ``w((x - x_start)/fade_in_m) S(x)`` (S the
    spline through the file) is resampled at nodes <= 0.05 m apart and splined again, clamped
    to its exact end slopes (then the file's points are met to within that spline's error).
    With a level, the result is rescaled so that its peak over [x_start, x_end] is the level's.

    Parameters
    ----------
    path : str or os.PathLike
        CSV file, see :func:`read_profile_csv`.
    level : str or None
        None or ``"file"``: use the file as given; else a key of :data:`LEVELS_M`.
    fade_in_m : float
        Fade-in length [m] from x_start.
    x_start, x_end : float, optional
        Stretch [m]; default the file's range. A stretch beyond the file is refused.

    Raises
    ------
    DataFileError
        Malformed file, the file does not cover the stretch, or (used as given) its peak over
        the stretch exceeds :data:`FILE_PEAK_MAX_M`.
    """
    level = _check_level(level, allow_none=True)
    name = os.fspath(path)
    x, z = read_profile_csv(name)
    full = _from_spline(x, z, "not-a-knot", source=f"roughness file {name}", file_path=name)
    x0 = full.x_start if x_start is None else x_start
    x1 = full.x_end if x_end is None else x_end
    x0, x1, fade = _check_stretch(x0, x1, fade_in_m)
    full.check_covers(x0, x1)
    x0, x1 = max(x0, full.x_start), min(x1, full.x_end)     # clamp the 1e-9 tolerance
    if level == "none":
        return zero_profile(x0, x1)
    if fade > 0.0:
        h = min(SAMPLE_DX_M, float(np.min(np.diff(x))) / 4.0)
        xn, _ = _grid_nodes(x0, x1, h)
        zn, dn = full.z_slope(xn)
        w, dw = smootherstep((xn - x0) / fade)
        d = w * dn + dw / fade * zn
        p = _from_spline(xn, w * zn, ((1, d[0]), (1, d[-1])), source=full.source,
                         fade_in_m=fade, file_path=name)
    else:
        p = RoughnessProfile(full.breaks, full.c, x0, x1, source=full.source, file_path=name,
                             end_value=full.end_value)
    with np.errstate(over="ignore", invalid="ignore"):    # a huge file: inf/nan, refused
        peak = p.peak()
    if level is None and not peak <= FILE_PEAK_MAX_M:
        raise DataFileError(f"roughness file {name}: peak |z_m| = {peak:.4g} m over the run's "
                            f"stretch; allowed <= {FILE_PEAK_MAX_M:g} m as given (z_m is in metres; "
                            f"set roughness.level to rescale it)")
    return _scale_to(p, level) if level is not None else p


def write_profile_csv(profile: RoughnessProfile, path, dx: float = 0.25) -> None:
    """Write ``profile.samples(dx)`` as CSV ``x_m,z_m`` with a comment header.

    Values are written with 17 significant digits, so reading the file back gives the same
    numbers.
    """
    x, z = profile.samples(dx)
    lvl = "as given" if profile.level is None else profile.level
    with open(os.fspath(path), "w", encoding="utf-8") as fh:
        fh.write(f"# {profile.source}; level {lvl}; peak {profile.peak():.6g} m; "
                 f"z positive downward\n")
        fh.write("x_m,z_m\n")
        for xi, zi in zip(x, z):
            fh.write(f"{float(xi)!r},{float(zi)!r}\n")


def make_profile(level: str | None, seed: int = 1, file=None, x_start: float | None = None,
                 x_end: float | None = None, fade_in_m: float = 0.0,
                 psd_shape: str = "fra-white", wavelength_min_m: float | None = None,
                 wavelength_max_m: float | None = None) -> RoughnessProfile:
    """The profile of a run, from the run configuration's ``[roughness]`` table.

    * ``level == "none"``: zero, whatever else is given (the file is not read);
    * ``file`` given: the file's profile, as given if ``level`` is None or ``"file"``, else
      rescaled to the level's peak over [x_start, x_end]; the file must cover that stretch;
    * no file: a synthetic profile (:func:`synthetic_profile`) with ``seed`` and
      ``psd_shape``, scaled to ``level`` (which is then required).

    Parameters
    ----------
    level : str or None
        "none", "fair", "normal" or "poor" (peaks 0, 2.1, 4.1, 6.1 mm), or "file" / None
        (the file as given; a file is then required).
    seed : int
        Seed of the synthetic profile.
    file : str or os.PathLike or None
        CSV of x_m,z_m.
    x_start, x_end : float
        The stretch the train runs on [m] (lead-in start to lead-out end); required.
    fade_in_m : float
        Fade-in length [m] from x_start.
    psd_shape : str
        One of :data:`PSD_SHAPES`, for a synthetic profile.
    wavelength_min_m, wavelength_max_m : float, optional
        Band of a synthetic profile [m]; default the module's (1.25, 100 m).
    """
    if x_start is None or x_end is None:
        raise ParameterError("make_profile: x_start and x_end (the stretch the train runs on, "
                             "in m) are required")
    level = _check_level(level, allow_none=file is not None)
    x0, x1, fade = _check_stretch(x_start, x_end, fade_in_m)
    if level == "none":
        return zero_profile(x0, x1)
    if file is not None:
        return profile_from_csv(file, level=level, fade_in_m=fade, x_start=x0, x_end=x1)
    return synthetic_profile(x0, x1, level=level, seed=seed, psd_shape=psd_shape,
                             wavelength_min_m=wavelength_min_m,
                             wavelength_max_m=wavelength_max_m, fade_in_m=fade)


class ZeroBefore:
    """A profile that is exactly zero before ``x0`` [m] (the run's lead-in) and ends at its
    ``x_end``.

    Beyond the roughness stretch the track is flat: the profile is evaluated clipped to
    ``[x0, x_end]``. A profile that fades in from z = z' = 0 at ``x0`` (the scenario's always
    does) is then zero before it by the clipping alone; another one (the guideway component's
    without a fade-in) is masked to zero there, since clipping would continue its start value.

    Parameters
    ----------
    profile : RoughnessProfile
        The profile on ``[x_start, x_end]`` with ``x_start <= x0``.
    x0 : float
        Where the roughness starts [m].
    """

    def __init__(self, profile, x0):
        self.profile, self.x0, self.x_end = profile, float(x0), profile.x_end
        z0, s0 = profile.z_slope(np.array([self.x0]))
        #: whether the profile starts from z = z' = 0 at x0 (clipping alone is then exact)
        self.fades_in = bool(z0[0] == 0.0 and s0[0] == 0.0)

    def z_slope(self, x):
        """Elevation [m] and slope [-] at track positions ``x`` [m] (any shape)."""
        z, s = self.profile.z_slope(np.clip(x, self.x0, self.x_end))
        if self.fades_in:
            return z, s
        before = np.asarray(x, dtype=float) < self.x0
        return np.where(before, 0.0, z), np.where(before, 0.0, s)

    def z_slope_array(self, x: np.ndarray):
        """:meth:`z_slope` for a 1-d float array (the guideway's hot path: a profile that
        fades in is evaluated clipped without the profile's range checks)."""
        if not self.fades_in:
            return self.z_slope(x)
        return self.profile.z_slope_within(np.minimum(np.maximum(x, self.x0), self.x_end))

    def z(self, x):
        """Elevation z_r(x) [m], positive downward."""
        return self.z_slope(x)[0]

    def slope(self, x):
        """Slope dz_r/dx [-]."""
        return self.z_slope(x)[1]

    def peak(self):
        """Largest |z_r| of the profile [m]."""
        return self.profile.peak()


def run_profile(*, level, seed, file, x_start, x_end, fade_in_m, psd_shape) -> ZeroBefore:
    """The roughness of a run (the scenario's and the guideway component's): :func:`make_profile`
    over ``[x_start, x_end]`` [m] with a fade-in of ``fade_in_m`` [m], zero before ``x_start``
    (:class:`ZeroBefore`)."""
    profile = make_profile(level=level, seed=seed, file=file, x_start=x_start, x_end=x_end,
                           fade_in_m=fade_in_m, psd_shape=psd_shape)
    return ZeroBefore(profile, x_start)
