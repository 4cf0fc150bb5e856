"""Ride comfort of the cabin: ISO 2631-1 Wk weighting (weighted r.m.s., VDV) and Sperling's Wz.

Where
-----
The vertical acceleration of the cabin floor over the front bogie, the car centre and the
rear bogie, from the cabin's heave and pitch (rigid cabin, displacements positive downward,
pitch positive nose-up, :mod:`maglev.vehicle`)::

    a_j(t) = z_c''(t) - a_j theta_c''(t),    a_j = +3.6, 0, -3.6 m

over the whole run (every sample of the result: the lead-in, the girders, the lead-out).

ISO 2631-1:1997 Wk (Annex A)
----------------------------
The weighting of vertical whole-body vibration for comfort, the product of (p = j 2 pi f)::

    band limiting   H_h = 1 / (1 + sqrt(2) w1/p + (w1/p)^2),  H_l = 1 / (1 + sqrt(2) p/w2 + (p/w2)^2)
    a-v transition  H_t = (1 + p/w3) / (1 + p/(Q4 w4) + (p/w4)^2)
    upward step     H_s = (1 + p/(Q5 w5) + (p/w5)^2) / (1 + p/(Q6 w6) + (p/w6)^2) (w5/w6)^2

with w_i = 2 pi f_i, f1 = 0.4, f2 = 100, f3 = f4 = 12.5, f5 = 2.37, f6 = 3.35 Hz, Q4 = 0.63,
Q5 = Q6 = 0.91. It reproduces the standard's Table 3 at the one-third-octave centres
0.5-80 Hz within 0.3 % (test). The filter is applied in the frequency domain: the record,
zero-padded by :data:`PAD_S` (the filter's slowest pole, the 0.4 Hz high pass, has decayed by
e^-17 after it, so nothing wraps around), times the complex H(f), transformed back. This is the
analogue filter itself (no bilinear warping near the Nyquist frequency of a 6 ms co-simulation
record), causal, and the same at any sample rate. Then::

    a_w,rms = sqrt(1/T int a_w^2 dt)   [m/s^2]        VDV = (int a_w^4 dt)^(1/4)   [m/s^1.75]

Sperling's ride index Wz
------------------------
Per frequency component of amplitude ``a`` [cm/s^2] at ``f`` [Hz]::

    Wz_i = 0.896 (a^3 B(f) / f)^(1/10),
    B(f) = 0.588 sqrt((1.911 f^2 + (0.25 f^2)^2) / ((1 - 0.277 f^2)^2 + (1.563 f - 0.0368 f^3)^2))

(B the vertical weighting; for a sinusoidal displacement z [cm], a = (2 pi f)^2 z, this is
Sperling's 2.7 (z^3 f^5 B)^(1/10)), combined as Wz = (sum_i Wz_i^10)^(1/10). The components
are the lines of the discrete Fourier transform of the whole record (amplitude 2 |X_k| / N,
no window, no padding) between 0.5 and 30 Hz, the band of the index. A pure sinusoid that
fills the record with whole periods is one line and gives the closed form exactly (test); for
a broadband record the sum depends on the record length (the frequency resolution), a known
property of this spectral form of the index, so Wz compares runs of the same length.
"""

from __future__ import annotations

import math

import numpy as np

#: Wk parameters of ISO 2631-1:1997 Table A.2: band limits f1, f2 [Hz], a-v transition f3, f4
#: [Hz] and Q4, upward step f5, f6 [Hz] and Q5, Q6
WK = dict(f1=0.4, f2=100.0, f3=12.5, f4=12.5, Q4=0.63, f5=2.37, Q5=0.91, f6=3.35, Q6=0.91)

#: zero padding of the record before the frequency-domain filter [s]
PAD_S = 10.0

#: frequency band of Sperling's index [Hz]
SPERLING_BAND_HZ = (0.5, 30.0)

#: floor positions and the bogie whose position they take (None: the car centre)
POSITIONS = (("front", 0), ("centre", None), ("rear", 2))


def wk_response(f) -> np.ndarray:
    """Complex frequency response H(j 2 pi f) of the ISO 2631-1 Wk weighting (dimensionless).

    Parameters
    ----------
    f : array_like
        Frequencies [Hz] (0 gives 0: the band limiting high pass).
    """
    f = np.asarray(f, dtype=float)
    w = {k: 2.0 * math.pi * v for k, v in WK.items() if k.startswith("f")}
    p = 2j * math.pi * f
    with np.errstate(divide="ignore", invalid="ignore"):
        hh = np.where(f == 0.0, 0.0, 1.0 / (1.0 + math.sqrt(2.0) * w["f1"] / p + (w["f1"] / p) ** 2))
    hl = 1.0 / (1.0 + math.sqrt(2.0) * p / w["f2"] + (p / w["f2"]) ** 2)
    ht = (1.0 + p / w["f3"]) / (1.0 + p / (WK["Q4"] * w["f4"]) + (p / w["f4"]) ** 2)
    hs = ((1.0 + p / (WK["Q5"] * w["f5"]) + (p / w["f5"]) ** 2)
          / (1.0 + p / (WK["Q6"] * w["f6"]) + (p / w["f6"]) ** 2) * (w["f5"] / w["f6"]) ** 2)
    return hh * hl * ht * hs


def wk_filter(a, dt: float) -> np.ndarray:
    """Wk-weighted acceleration a_w(t) [m/s^2] of a record ``a`` [m/s^2] sampled every ``dt`` [s].

    ``a`` is (N,) or (N, k) (columns filtered independently); the record is taken as at rest
    before its first sample and after its last (zero padding of :data:`PAD_S`).
    """
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    m = 1 << int(math.ceil(math.log2(n + int(math.ceil(PAD_S / dt)) + 1)))
    H = wk_response(np.fft.rfftfreq(m, dt))
    X = np.fft.rfft(a, n=m, axis=0)
    return np.fft.irfft(X * (H if a.ndim == 1 else H[:, None]), n=m, axis=0)[:n]


def weighted_rms(a, dt: float) -> np.ndarray | float:
    """Wk-weighted r.m.s. acceleration a_w,rms [m/s^2] over the record (per column)."""
    aw = wk_filter(a, dt)
    return np.sqrt(np.mean(aw ** 2, axis=0))


def vdv(a, dt: float) -> np.ndarray | float:
    """Vibration dose value (int a_w^4 dt)^(1/4) [m/s^1.75] of the record (per column)."""
    aw = wk_filter(a, dt)
    return (np.sum(aw ** 4, axis=0) * dt) ** 0.25


def sperling_weight(f) -> np.ndarray:
    """Sperling's vertical frequency weighting B(f) (dimensionless), f [Hz]."""
    f = np.asarray(f, dtype=float)
    f2 = f * f
    return 0.588 * np.sqrt((1.911 * f2 + (0.25 * f2) ** 2)
                           / ((1.0 - 0.277 * f2) ** 2 + (1.563 * f - 0.0368 * f2 * f) ** 2))


def sperling_wz(a, dt: float) -> np.ndarray | float:
    """Sperling's ride index Wz (dimensionless) of a vertical acceleration record ``a`` [m/s^2]
    sampled every ``dt`` [s], (N,) or (N, k) (per column); see the module docstring."""
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    f = np.fft.rfftfreq(n, dt)
    amp_cm = 100.0 * 2.0 * np.abs(np.fft.rfft(a, axis=0)) / n      # line amplitudes [cm/s^2]
    lo, hi = SPERLING_BAND_HZ
    sel = (f >= lo) & (f <= hi)
    fs = f[sel]
    w = (sperling_weight(fs) / fs) if a.ndim == 1 else (sperling_weight(fs) / fs)[:, None]
    # (sum Wz_i^10)^(1/10) = 0.896 (sum a_i^3 B_i / f_i)^(1/10)
    return 0.896 * np.sum(amp_cm[sel] ** 3 * w, axis=0) ** 0.1


def floor_accelerations(res, a_bogies) -> dict:
    """Vertical floor accelerations [m/s^2] over the front bogie, the centre and the rear bogie.

    Parameters
    ----------
    res : maglev.results.RunResult
        With ``heave_accel`` and ``pitch_accel`` (N, nc).
    a_bogies : sequence of 3 floats
        Bogie positions a_j from the cabin centre [m], front first.

    Returns
    -------
    dict
        ``{"front": (N, nc), "centre": (N, nc), "rear": (N, nc)}``: z_c'' - a theta_c''.
    """
    out = {}
    for name, j in POSITIONS:
        a = 0.0 if j is None else float(a_bogies[j])
        out[name] = res.heave_accel - a * res.pitch_accel
    return out


def ride_comfort(res, a_bogies) -> dict | None:
    """The ride-comfort entries of ``summary.json`` (see the module docstring).

    Returns
    -------
    dict or None
        ``{"ride_comfort": [per car {"front"|"centre"|"rear": {"awk_rms_m_s2", "vdv_m_s1_75",
        "sperling_wz"}}], "ride_awk_rms_max_m_s2", "ride_vdv_max_m_s1_75",
        "ride_sperling_wz_max"}``; None if the record has no pitch acceleration, fewer than
        two samples (a record that is not uniformly sampled is first interpolated onto
        the grid of its median step).
    """
    t = np.asarray(res.time, dtype=float)
    if res.pitch_accel is None or t.size < 2 or res.heave_accel.size == 0:
        return None
    dt = float(t[1] - t[0])
    acc = floor_accelerations(res, a_bogies)
    if not np.allclose(np.diff(t), dt, rtol=1e-6, atol=1e-12):
        # the filters need a uniform record: a variable-step co-simulation's is interpolated
        # (linearly) onto the grid of its median step
        dt = float(np.median(np.diff(t)))
        tu = np.arange(t[0], t[-1] + 0.5 * dt, dt)
        acc = {k: np.column_stack([np.interp(tu, t, v[:, c]) for c in range(v.shape[1])])
               for k, v in acc.items()}
    per = {name: (weighted_rms(v, dt), vdv(v, dt), sperling_wz(v, dt)) for name, v in acc.items()}
    cars = []
    for k in range(res.heave_accel.shape[1]):
        cars.append({name: {"awk_rms_m_s2": float(r[k]), "vdv_m_s1_75": float(v[k]),
                            "sperling_wz": float(w[k])} for name, (r, v, w) in per.items()})

    def peak(key):
        return max(pos[key] for car in cars for pos in car.values())
    return {"ride_comfort": cars, "ride_awk_rms_max_m_s2": peak("awk_rms_m_s2"),
            "ride_vdv_max_m_s1_75": peak("vdv_m_s1_75"), "ride_sperling_wz_max": peak("sperling_wz")}
