"""The levitation loop's own step bound: a Richardson pilot of the car and its controller.

Why: the controlled method's estimate (:class:`~orchestrator.cosim.master.Controlled`) measures
each step's local defect of the exchanged signals. That follows the signals' curvature, which
grows with the speed (rough track passes faster), but the max-gap error of a co-simulation is
mostly the exchange's phase error in the levitation loop near its crossover (about 3 Hz for the
calibrated ``paper`` preset), where the loop amplifies it. At 20 km/h the response is dominated
by that frequency: the defects are small, the steps grow to 6-7 ms and the max gap is 5 % low,
although every step meets the tolerance. That error is a property of the loop (car, controller,
exchange, step) and of the excitation's spectrum, so it is measured once before the run.

How: one car with its controller (the run's FMUs, so a foreign controller is measured the same
way) on rigid track with the run's roughness and speed, co-simulated with gauss-seidel at
three fixed steps ``h0, h0/2, h0/4`` over ``window_s`` after the roughness has faded in. The
gap histories on the ``h0`` grid give, per window of :data:`PEAK_WINDOW_S`, the peak gap; the
differences of the peaks between the steps give the observed order ``p`` and the error constant
(Richardson: ``E(h) = C h^p``), so the largest step whose estimated peak error is ``rtol`` of
the largest peak is ``h = (h0/2) (rtol (1 - 2^-p) / d2)^(1/p)`` with ``d2`` the difference
between ``h0/2`` and ``h0/4``. Peaks rather than the gap at each instant: the phase error shifts
an oscillation in time without changing its amplitude, and the max gap is an amplitude.

A pilot that fails (an unstable coupling at ``h0``) or whose differences are not in the
asymptotic range (the order outside [``P_MIN``, ``P_MAX``] or the differences not shrinking)
is repeated from ``h0/2`` (the finer runs are reused). The result is cached in the FMU folder
(:data:`CACHE`) and in this process (``_memo``, for in-process runs, which have no folder),
keyed by what it depends on (:func:`_key`: the configuration, this module's constants, the
code, the FMU files' bytes, the library versions and any patched ``maglev`` constant).

Measured (calibrated ``paper`` preset, normal roughness, seed 1; docs/orchestrator.md): peak
error at 4 ms 2.07 % (110 km/h) and 2.9 % (20 km/h), order 1.9, so the bound at ``rtol`` 0.4 %
is 1.67 ms and 1.40 ms; fixed-step gauss-seidel on the full runs: -0.73 % and -2.4 % at 4 ms.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from maglev import config

from ..fmu.keys import read_cache, result_digest, write_cache

#: the first (largest) pilot step [s]
H0 = 0.006
#: the first pilot step of each coupling [s]: the loop method's error is of higher order and
#: far smaller (docs/orchestrator.md, "The loop method"), so its pilot starts coarser
H0_BY_METHOD = {"gauss-seidel": H0, "loop": 0.016}
#: simulated time of the pilot after the roughness has faded in [s]
WINDOW_S = 2.0
#: the window of each peak [s] (about one period of the loop's crossover)
PEAK_WINDOW_S = 0.25
#: the range of observed orders taken as asymptotic
P_MIN, P_MAX = 0.8, 3.5
#: how often ``h0`` is halved before the pilot gives up (then no bound: ``step_s`` = None);
#: each halving doubles the pilot's cost (the finest pilot step is h0 / 2^(2 + MAX_HALVINGS))
MAX_HALVINGS = 2
#: the cache file in the FMU folder
CACHE = "loop_bound_cache.json"

_memo: dict[str, dict] = {}     # this process's bounds by key (in-process runs have no folder)


@dataclass
class LoopBound:
    """What :func:`loop_bound` measured.

    Attributes
    ----------
    step_s : float or None
        The largest step [s] whose estimated peak-gap error is ``rtol``; None when the pilot
        found no asymptotic range (then the run is not bounded by it).
    rtol : float
        The relative peak-gap error aimed at [-].
    order : float or None
        The observed order of the peak error in the step.
    pilot_steps_s : list of float
        The pilot's steps [s] (the last three used).
    error_at_finest : float or None
        The estimated relative peak error at the finest pilot step [-].
    wall_s : float
        Wall time of the pilot [s] (0 when taken from the cache).
    note : str
        Why there is no bound, or "".
    """

    step_s: float | None
    rtol: float
    order: float | None
    pilot_steps_s: list
    error_at_finest: float | None
    wall_s: float
    note: str = ""


def pilot_config(cfg: dict) -> dict:
    """The pilot's configuration: the run's, with one car on rigid track (the loop alone; the
    girders' keys are the defaults', the lead-in the run's).

    A run without roughness (``roughness.level = "none"``: the girders' deflection alone)
    gives the pilot nothing to measure on rigid track, so its pilot runs on the default
    (``normal``) roughness: the loop's error at a step is the loop's, the roughness only the
    probe."""
    c = copy.deepcopy(cfg)
    c["train"]["cars"] = 1
    # on rigid track the girders do not enter the loop, so their keys are the defaults' and
    # the cases of a study that vary only the girders share one pilot (in study all, 25
    # pilots a seed instead of 111). Measured: the bounds at deflection ratio 500 and damping
    # 0.05 equal the baseline's bit for bit; span, spans per girder, girders and lead-out
    # change it by 1e-12 (the line's length moves the roughness samples' grid). The lead-in
    # stays: it decides which roughness passes in the window (30 m: 6.94 ms against 7.20).
    c["guideway"] = {**config.defaults()["guideway"], "rigid": True,
                     "lead_in_m": cfg["guideway"]["lead_in_m"]}
    if c["roughness"]["level"] == "none":
        c["roughness"].update(level="normal", file="")
    return c


def _peaks(g: np.ndarray, w: int) -> np.ndarray:
    m = len(g) // w
    return np.abs(g[: m * w]).reshape(m, w, -1).max(axis=1)


def _pilot_gap(sc, h: float, t_end: float, *, fmus, controller_fmu, controller_parameters,
               method: str = "gauss-seidel"):
    """The gap histories (N, 3) of one car at fixed step ``h`` [s] with ``method``
    (gauss-seidel, or a variable-step method held at ``h``), or None if it failed."""
    from .master import ALGORITHMS, make_master
    from .system import CosimSystem

    system = CosimSystem(sc, fmus, controller_fmu=controller_fmu,
                         controller_parameters=controller_parameters)
    try:
        if ALGORITHMS[method].variable_step:
            m = make_master(method, system, h, min_step=h, max_step=h)
            m.min_step = m.max_step = h         # (no other bound: the pilot's grid is h)
        else:
            m = make_master(method, system, h)
        res = m.run(t_end)
    finally:
        system.terminate()
    if res.status != "ok" or not np.all(np.isfinite(res.airgap)):
        return None
    # the samples on the grid k h (a variable-step execution held at h splits its last
    # remainder into two half steps, and a sum of steps drifts by rounding)
    k = np.rint(res.time / h)
    on = np.abs(res.time - k * h) <= 1e-6 * h
    g, k = res.airgap[on], k[on]
    n = int(np.argmax(k != np.arange(len(k)))) if np.any(k != np.arange(len(k))) else len(k)
    return g[:n]


def _estimate(g, h0, t_fade, rtol):
    """(step, order, error at h0/4) from the gap histories at h0, h0/2, h0/4 (or None)."""
    n = min(len(g[0]), len(g[1]) // 2 + 1, len(g[2]) // 4 + 1)
    on = [g[0][:n], g[1][: 2 * n - 1: 2], g[2][: 4 * n - 3: 4]]
    keep = np.arange(n) * h0 > t_fade
    w = max(1, int(round(PEAK_WINDOW_S / h0)))
    P = [_peaks(a[keep], w) for a in on]
    amp = float(P[2].max())
    if not amp > 0.0:
        return None
    d1 = float(np.abs(P[0] - P[1]).max()) / amp
    d2 = float(np.abs(P[1] - P[2]).max()) / amp
    if not (d2 > 0.0 and d1 > d2):
        return None
    p = math.log2(d1 / d2)
    if not P_MIN <= p <= P_MAX:
        return None
    c = 1.0 - 2.0 ** -p
    h = 0.5 * h0 * (rtol * c / d2) ** (1.0 / p)
    return h, p, d2 / c * 2.0 ** -p


def _key(cfg, rtol, h0, window_s, fmus, controller_fmu, controller_parameters,
         method="gauss-seidel") -> str:
    """What the bound depends on: the pilot's configuration (no output or method settings),
    its arguments and constants (read now, so that a changed constant gives a new key), the
    controller's parameters, the coupling it measures, and
    :func:`orchestrator.fmu.keys.result_digest`'s code, FMU bytes, library versions and patched
    constants."""
    c = pilot_config(cfg)
    for k in ("output", "cosim"):
        c.pop(k, None)
    consts = {"PEAK_WINDOW_S": PEAK_WINDOW_S, "P_MIN": P_MIN, "P_MAX": P_MAX,
              "MAX_HALVINGS": MAX_HALVINGS}
    return result_digest("loop pilot", c, repr(float(rtol)), repr(float(h0)),
                         repr(float(window_s)), {k: repr(v) for k, v in consts.items()},
                         controller_parameters, method, fmus=fmus,
                         controller_kind=c["controller"]["kind"], controller_fmu=controller_fmu)


def _lookup(key: str, cache_dir):
    """``(bound or None, cache file or None, its entries)`` for ``key``: from this process's
    memo, else from the cache file in ``cache_dir``."""
    path, cache = None, {}
    if key in _memo:
        return LoopBound(**{**_memo[key], "wall_s": 0.0}), path, cache
    if cache_dir is not None:
        path = Path(cache_dir) / CACHE
        cache = read_cache(path)
        if key in cache:
            try:            # an entry that is not a bound (a damaged file) is measured again
                lb = LoopBound(**{**cache[key], "wall_s": 0.0})
            except TypeError:
                pass
            else:
                _memo[key] = cache[key]
                return lb, path, cache
    return None, path, cache


def cached_loop_bound(cfg: dict, *, fmus: dict, rtol: float, controller_fmu=None,
                      controller_parameters=None, h0: float | None = None,
                      window_s: float = WINDOW_S, cache_dir=None,
                      method: str = "gauss-seidel"):
    """The bound :func:`loop_bound` would return from its memo or cache file, or None (then
    it must be measured): no FMU is loaded, so ``run`` asks this before it forks a
    supervised child for the pilot (a fork and a pickled result, about 25 ms, saved)."""
    if h0 is None:
        h0 = H0_BY_METHOD.get(method, H0)
    key = _key(cfg, rtol, h0, window_s, fmus or {}, controller_fmu, controller_parameters,
               method)
    return _lookup(key, cache_dir)[0]


def loop_bound(cfg: dict, *, fmus: dict, rtol: float, controller_fmu=None,
               controller_parameters=None, h0: float | None = None,
               window_s: float = WINDOW_S, cache_dir=None,
               method: str = "gauss-seidel") -> LoopBound:
    """The levitation loop's step bound for configuration ``cfg`` (see the module docstring).

    Parameters
    ----------
    cfg : dict
        The run's resolved configuration (:func:`maglev.config.load`).
    fmus : dict
        The FMU paths (:func:`orchestrator.fmu.build.fmu_paths`).
    rtol : float
        Relative peak-gap error aimed at [-], e.g. 0.004.
    controller_fmu, controller_parameters
        A foreign controller FMU and its parameters, as for the run.
    h0 : float
        The first pilot step [s].
    window_s : float
        Simulated time after the roughness's fade-in [s].
    cache_dir : path, optional
        Folder of the cache file :data:`CACHE` (the FMU folder).
    method : str
        The coupling whose loop error is measured: ``gauss-seidel`` (the exchange of
        ``controlled``) or ``loop`` (its own exchange, held at the pilot's steps).
    """
    if h0 is None:
        h0 = H0_BY_METHOD.get(method, H0)
    from maglev import scenario
    from maglev.scenario import FADE_FRACTION

    key = _key(cfg, rtol, h0, window_s, fmus or {}, controller_fmu, controller_parameters,
               method)
    lb, path, cache = _lookup(key, cache_dir)
    if lb is not None:
        return lb
    wall0 = time.perf_counter()
    sc = scenario.build(pilot_config(cfg))
    t_fade = FADE_FRACTION * sc.lead_in_m / sc.V
    t_end = min(sc.t_end, t_fade + window_s)
    kw = dict(fmus=fmus, controller_fmu=controller_fmu,
              controller_parameters=controller_parameters, method=method)
    runs = {}

    def gap(h):
        if h not in runs:
            runs[h] = _pilot_gap(sc, h, t_end, **kw)
        return runs[h]

    out, note = None, ""
    for k in range(MAX_HALVINGS + 1):
        top = h0 / 2 ** k
        steps = [top, top / 2, top / 4]
        # the finest first: a failure there ends the search (no coarser step is stable)
        finest = gap(steps[2])
        g = [None, None, finest] if finest is None else [gap(steps[0]), gap(steps[1]), finest]
        if g[2] is None:
            note = f"the pilot fails at {1e3 * steps[2]:g} ms"
            break
        if g[0] is None or g[1] is None:
            continue
        out = _estimate(g, top, t_fade, rtol)
        if out is not None:
            break
    else:
        note = f"no asymptotic range down to {1e3 * h0 / 2 ** (MAX_HALVINGS + 2):g} ms"
    if out is None:
        lb = LoopBound(None, rtol, None, steps, None, time.perf_counter() - wall0,
                       note or "no asymptotic range")
    else:
        h, p, e = out
        lb = LoopBound(min(h, top), rtol, p, steps, e, time.perf_counter() - wall0)
    _memo[key] = {k: v for k, v in asdict(lb).items() if k != "wall_s"}
    if path is not None:
        cache[key] = _memo[key]
        write_cache(path, cache)
    return lb
