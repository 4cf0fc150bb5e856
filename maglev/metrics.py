"""What a run reports (docs/model.md §7): gap fluctuation, DMF, energy balance, peaks.

Definitions
-----------
max air-gap fluctuation
    max over time and magnets of |dz_j|, on the girders (0 <= x_j <= end of the last girder)
    and over the whole run, reported separately. Between two samples the gap is the cubic
    through their values and rates (Hermite), and its extreme inside the interval counts, so
    that a peak between two communication points of a co-simulation is not missed (at a
    13 ms step, the samples alone miss the baseline's peak by 1.9 %).
DMF of a span
    max |dynamic midspan deflection| / max |static midspan deflection| under the same train
    (forces F0) crawling across, the static response computed with the same modes, so that the
    DMF tends to 1 as V tends to 0. A girder's DMF is the largest of its spans'.
energy balance residual
    max_t |E_K + E_S - (E_C + E_M - E_D)| / max over terms and time of |E_*| (paper Eq. 15).
ride comfort
    ISO 2631-1 Wk-weighted r.m.s. acceleration, VDV and Sperling's Wz of the cabin floor over
    the front bogie, the centre and the rear bogie of every car (:mod:`maglev.comfort`).
"""

from __future__ import annotations

import numpy as np

from .comfort import ride_comfort
from .components.discretisation import hermite_derivatives
from .results import RunResult
from .scenario import Scenario


def on_girders_mask(sc: Scenario, res: RunResult) -> np.ndarray:
    """(N, nm) True where the magnet is on a girder."""
    x = res.x_front[:, None] + sc.offsets[None, :]
    return (x >= 0.0) & (x <= sc.line.total_length)


def max_gap(sc: Scenario, res: RunResult, on_girders: bool = True) -> float:
    """Max |dz_j| [m] on the girders (or over the whole run), between the samples too."""
    g = np.abs(res.airgap)
    peak = _interval_peaks(res.time, res.airgap, res.airgap_rate)
    if on_girders:
        on = on_girders_mask(sc, res)
        g = np.where(on, g, 0.0)
        peak = np.where(on[:-1] | on[1:], peak, 0.0)
    out = max(g.max(initial=0.0), peak.max(initial=0.0))
    return float(out)


def _interval_peaks(t, z, zd):
    """(N - 1, m) largest |p(s)| inside each interval, p the cubic Hermite through the samples
    (values ``z``, rates ``zd`` at times ``t``); 0 where its extreme lies at an end."""
    if len(t) < 2:
        return np.zeros((0,) + z.shape[1:])
    h = np.diff(t)[:, None]
    z0 = z[:-1]
    acc, jerk = hermite_derivatives(z0, zd[:-1], z[1:], zd[1:], h)
    # p(s) = z0 + d0 s + a2 s^2 + a3 s^3 on s = tau / h in [0, 1]; p'(s) = d0 + 2 a2 s + 3 a3 s^2
    d0, a2, a3 = zd[:-1] * h, acc * h * h / 2.0, jerk * h ** 3 / 6.0
    A, B, C = 3.0 * a3, 2.0 * a2, d0
    disc = B * B - 4.0 * A * C
    sq = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        lin = np.abs(A) <= 1e-12 * (np.abs(B) + np.abs(C))
        roots = [np.where(lin, -C / B, (-B + sq) / (2.0 * A)),
                 np.where(lin, np.nan, (-B - sq) / (2.0 * A))]
    peak = np.zeros_like(z0)
    for s in roots:
        ok = (disc >= 0.0) & (s > 0.0) & (s < 1.0)
        s = np.where(ok, s, 0.0)
        p = z0 + s * (d0 + s * (a2 + s * a3))
        peak = np.maximum(peak, np.where(ok, np.abs(p), 0.0))
    return peak


def dmf(sc: Scenario, res: RunResult, static_envelope: np.ndarray | None = None) -> np.ndarray | None:
    """DMF of every girder (largest of its spans'); None on rigid ground."""
    if sc.line.rigid:
        return None
    env = sc.static_envelope() if static_envelope is None else static_envelope
    dyn = np.abs(res.midspan).max(axis=0)
    per_span = dyn / env
    return np.maximum.reduceat(per_span, sc.line.span_offsets[:-1])


def max_gap_per_girder(sc: Scenario, res: RunResult) -> np.ndarray:
    """Max |dz_j| [m] of the magnets over each girder, between the samples too (the peak
    inside an interval counts for the girders its magnet is on at either end); 0 for a
    girder no magnet reached."""
    line = sc.line
    out = np.zeros(line.n_girders)
    if not res.time.size:
        return out
    x = res.x_front[:, None] + sc.offsets[None, :]
    g, _, on = line.locate(x)
    on &= x <= line.total_length
    g = np.clip(g, 0, line.n_girders - 1)
    np.maximum.at(out, g[on], np.abs(res.gap)[on])
    peak = _interval_peaks(res.time, res.gap, res.gap_rate)
    for side in (slice(None, -1), slice(1, None)):
        m = on[side]
        np.maximum.at(out, g[side][m], peak[m])
    return out


def energy_residual(res: RunResult) -> float | None:
    """Relative residual of E_K + E_S = E_C + E_M - E_D (paper Eq. 15); None without energies
    (a co-simulation records no bogie velocities, so its energies are not integrated)."""
    if res.energy is None or len(res.energy) == 0:
        return None
    EK, ES, EC, EM, ED = res.energy.T
    resid = np.abs(EK + ES - (EC + EM - ED)).max()
    scale = np.abs(res.energy).max()
    return float(resid / scale) if scale > 0 else 0.0


def girders_left(sc: Scenario, res: RunResult) -> int:
    """Number of girders the whole train has left by the last sample (all of them for a
    finished run): the girders whose DMF is final."""
    if res.status == "ok":
        return sc.line.n_girders
    if not res.time.size:
        return 0
    x_last = res.x_front[-1] + float(sc.offsets.min())
    ends = sc.line.starts[1:]
    return int(np.searchsorted(ends, x_last + 1e-12 * max(abs(x_last), 1.0), side="right"))


def _margins(sc: Scenario):
    """Stability margins of the run's car with its controller (None for a foreign FMU)."""
    from .control.margins import stability_margins
    return stability_margins(sc.train.car, sc.controller_law())


def summarize(sc: Scenario, res: RunResult, wall_time_s: float) -> dict:
    """The ``summary.json`` content (lengths in mm at this interface, as the key names say).

    A run that did not finish (``status`` ``"failed"`` or ``"interrupted"``) reports what is
    known up to its last sample: the max gaps so far (null if no magnet reached a girder),
    the DMF of every girder the train has left and null for the others.
    """
    d = dmf(sc, res) if res.time.size else (None if sc.line.rigid else
                                            np.full(sc.line.n_girders, np.nan))
    dmf_list = None
    if d is not None:
        known = girders_left(sc, res)
        dmf_list = [float(v) if g < known else None for g, v in enumerate(d)]
    known_dmf = [v for v in (dmf_list or []) if v is not None]
    reached = bool(res.time.size) and bool(on_girders_mask(sc, res).any())
    per_girder = max_gap_per_girder(sc, res)
    known_gap = girders_left(sc, res)
    modes = sc.line.modes
    op = sc.op
    out = {
        "status": res.status,
        "airgap_max_mm": 1e3 * max_gap(sc, res, True) if reached else None,
        "airgap_max_run_mm": 1e3 * max_gap(sc, res, False) if res.time.size else None,
        "dmf_max": max(known_dmf) if known_dmf else None,
        "dmf": dmf_list,
        "airgap_max_per_girder_mm": ([None if g >= known_gap else 1e3 * float(v)
                                      for g, v in enumerate(per_girder)]),
        "girder_start_m": [float(v) for v in sc.line.starts[:-1]],
        "girder_frequencies_hz": [] if modes is None else [float(f) for f in modes.frequencies_hz[:6]],
        # a girder table mixes girders: the first girder's six above, every girder's lowest here
        "first_frequency_per_girder_hz": ([] if modes is None else
                                          [float(sc.line.girder_modes(g).frequencies_hz[0])
                                           for g in range(sc.line.n_girders)]),
        "energy_balance_residual": energy_residual(res),
        "midspan_deflection_max_mm": float(1e3 * np.abs(res.midspan).max()) if res.midspan.size else None,
        "voltage_peak_V": float(np.abs(res.voltage + op.v0[0]).max()) if res.voltage.size else None,
        "voltage_increment_peak_V": float(np.abs(res.voltage).max()) if res.voltage.size else None,
        "current_peak_A": float(np.abs(res.current + op.i0[0]).max()) if res.current.size else None,
        "heave_accel_peak_m_s2": float(np.abs(res.heave_accel).max()) if res.heave_accel.size else None,
        "nominal_current_A": float(op.i0[0]),
        "nominal_voltage_V": float(op.v0[0]),
        "simulated_time_s": float(res.time[-1]) if res.time.size else 0.0,
        "wall_time_s": float(wall_time_s),
        "lead_in_m": sc.lead_in_m,
        "stability_margins": _margins(sc),
        "roughness_peak_mm": 1e3 * float(sc.roughness.peak()),
        "config": sc.config,
    }
    comfort = ride_comfort(res, sc.train.car.a)
    if comfort is None:
        comfort = {"ride_comfort": None, "ride_awk_rms_max_m_s2": None,
                   "ride_vdv_max_m_s1_75": None, "ride_sperling_wz_max": None}
    out.update(comfort)
    out["config"] = out.pop("config")           # the resolved configuration stays last
    if res.message:
        out["message"] = res.message
    return out
