"""``python -m orchestrator criterion``: the smallest deflection ratio that keeps the max gap
within a limit at a speed (the paper's design criterion, section 4.3: +-4 mm at 110 km/h).

The max air-gap fluctuation on the girders falls as the girder stiffens, so the criterion is
the root of ``g(DR) - limit`` with ``g`` the max gap (with ``--seeds N``: its mean, or its
``--quantile Q``, over the roughness seeds 1..N). :func:`solve` brackets it (from
``[--dr-min, --dr-max]``, widened by factors of 2 within the configuration's range
[100, 20000]) and closes the bracket with Brent's method on log DR (scipy's ``brentq``) until
its ends are within 1 % of each other; the answer is the bracket's upper end, a DR that was
run and keeps the gap within the limit. Every probe is one run per seed on the Dask cluster
of :class:`orchestrator.studies.session.Session`, stored like a study's cases (a rerun reuses them).

It prints the DR, the girder's flexural stiffness ``EI = P L^2 DR / 48`` (P = 359 kN) and
its first frequency, and writes ``criterion.json`` with every probe.
"""

from __future__ import annotations

import math

import numpy as np

from maglev import config as mconfig
from maglev.errors import ParameterError

DR_RANGE = (100.0, 20000.0)      # guideway.deflection_ratio's allowed range


class NoBracket(ParameterError):
    """The limit is not crossed inside the allowed DR range."""


def solve(gap_of, limit: float, lo: float, hi: float, rtol: float = 0.01,
          dr_range=DR_RANGE) -> dict:
    """Smallest DR with ``gap_of(DR) <= limit``, ``gap_of`` decreasing in DR.

    Parameters
    ----------
    gap_of : callable
        DR -> max gap [mm] (one probe).
    limit : float
        The gap limit [mm].
    lo, hi : float
        The starting bracket of DR [-]; widened by factors of 2 within ``dr_range``.
    rtol : float
        Relative width of the final bracket (0.01: 1 % in DR).

    Returns
    -------
    dict
        ``dr`` (the upper end of the final bracket: within the limit), ``dr_lo`` (the lower
        end, beyond it, or None when the limit holds at the bottom of the range), ``probes``
        (list of ``(DR, gap)`` in the order run).
    """
    probes: list[tuple[float, float]] = []
    memo: dict[float, float] = {}

    def f(dr):
        # 9 digits: Brent evaluates its bracket's ends again, through exp(log(DR)), and must
        # find the same DR (and its probe) again
        dr = float(f"{dr:.9g}")
        if dr not in memo:
            g = float(gap_of(dr))
            probes.append((dr, g))
            memo[dr] = g - limit
        return memo[dr]

    lo, hi = max(lo, dr_range[0]), min(hi, dr_range[1])
    f_hi = f(hi)
    while f_hi > 0:                       # still beyond the limit: stiffer
        if hi >= dr_range[1]:
            raise NoBracket(f"--max-gap-mm {limit:g}: the max gap is {f_hi + limit:.3f} mm even at "
                            f"DR {hi:g}; the allowed range of guideway.deflection_ratio is "
                            f"[{dr_range[0]:g}, {dr_range[1]:g}]")
        lo, hi = hi, min(2 * hi, dr_range[1])
        f_hi = f(hi)
    f_lo = f(lo)
    while f_lo <= 0:                      # already within: softer
        if lo <= dr_range[0]:
            return {"dr": lo, "dr_lo": None, "probes": probes}
        hi, f_hi = lo, f_lo
        lo = max(lo / 2, dr_range[0])
        f_lo = f(lo)
    # Brent on log DR between a DR beyond the limit (lo) and one within it (hi)
    from scipy.optimize import brentq

    state = {"lo": lo, "hi": hi}

    def g(u):
        dr = float(f"{math.exp(u):.9g}")
        v = f(dr)
        if v > 0:
            state["lo"] = max(state["lo"], dr)
        else:
            state["hi"] = min(state["hi"], dr)
        return v

    xtol = 0.5 * math.log1p(rtol)
    try:
        brentq(g, math.log(lo), math.log(hi), xtol=xtol, rtol=4 * np.finfo(float).eps, maxiter=60)
    except ValueError:                    # not monotone inside the bracket: keep what was found
        pass
    # close the bracket to rtol with bisection if Brent's last points left it wider
    while state["hi"] / state["lo"] > 1 + rtol:
        g(0.5 * (math.log(state["lo"]) + math.log(state["hi"])))
    return {"dr": state["hi"], "dr_lo": state["lo"], "probes": probes}


def girder_figures(cfg: dict, dr: float) -> dict:
    """EI [N m^2] and first frequency [Hz] of the configured girder at deflection ratio ``dr``
    (of a girder table: its first girder's)."""
    from maglev import scenario
    key = "table_deflection_ratio" if mconfig.has_table(cfg) else "deflection_ratio"
    c = mconfig.merge(cfg, {"guideway": {key: float(dr), "rigid": False}})
    sc = scenario.build(c)
    return {"EI_N_m2": float(sc.girder.EI),
            "first_frequency_hz": float(sc.line.modes.frequencies_hz[0]),
            "mass_per_length_kg_m": float(sc.girder.mass_per_length)}


#: why a probe's gap is null in criterion.json (JSON has no infinity)
FAILED_GAP_NOTE = ("null: a run of this probe failed (its gap left the model's range: see "
                   "failed_probes); the solver counts it as beyond any gap limit")


def probe_entry(dr: float, gap: float, per_seed) -> dict:
    """One probe of criterion.json: a gap that is not finite (a failed run) is null, with why."""
    def num(v):
        return float(v) if v is not None and math.isfinite(v) else None
    e = {"deflection_ratio": dr, "airgap_max_mm": num(gap),
         "airgap_max_mm_per_seed": None if per_seed is None else [num(g) for g in per_seed]}
    if e["airgap_max_mm"] is None or None in (e["airgap_max_mm_per_seed"] or []):
        e["note"] = FAILED_GAP_NOTE
    return e
