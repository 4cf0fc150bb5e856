"""The calibration targets of issue 10 (item 5), judged on the cases of the ``calibrate`` study.

The ``paper`` controller preset and the default roughness are calibrated so that the defaults
(seed 1) reproduce the paper's quantitative statements (section 4; docs/model.md,
"Calibration"). Four targets, each measured on the cases of the ``calibrate`` study
(:data:`orchestrator.studies.cases.STUDIES`):

1. ``flat``: on rigid rough track the max gap over 20-120 km/h varies by at most a factor 1.5
   (max / min) -- the paper: "on rigid rough track the gap does not depend on speed";
2. ``crossover``: deflection only (smooth girders) overtakes roughness only (rigid rough
   track) between 50 and 70 km/h -- the paper: roughness dominates below about 60 km/h;
3. ``dr``: the smallest DR that keeps the max gap within 4 mm at 110 km/h is in 1800-2200
   -- the paper: DR >= 2000; since the gap falls as the girder stiffens, this holds iff the
   gap is above 4 mm at DR 1800 and within it at DR 2200 (``criterion`` solves it to 1 %);
4. ``dmf``: the DMF is below 1.1 in every case (here: every case of the study with girders).

Over several roughness seeds (``--seeds N``; ``[study] seeds``, default 4) every target is
judged on the mean over the seeds at each series, speed and DR (the DMF: the largest mean
DMF of the cases), and the measured text gives the band of the judged number: the smallest
and the largest of the same number on each seed alone, and on how many seeds alone the
target is met.

``python benchmarks/calibrate.py`` measures them for the defaults or for a *candidate* (a set
of module constants, ``--patch maglev.roughness.FRA_WHITE_ABOVE=0.2``) on the study machinery
(Dask); ``python -m orchestrator study calibrate`` measures them at the defaults with the FMUs
and writes them into ``report.md``.
"""

from __future__ import annotations

import numpy as np

#: the abscissa range of the flatness target [km/h], its limit, the crossover window [km/h],
#: the DR window of the 4 mm criterion and the DMF limit
FLAT_MAX_RATIO = 1.5
CROSSOVER_KMH = (50.0, 70.0)
GAP_LIMIT_MM = 4.0
DR_WINDOW = (1800.0, 2200.0)
DMF_LIMIT = 1.1


def _pts(rows, series, metric="airgap_max_mm"):
    """Sorted (x, value) arrays of the ok rows of one series of the calibrate study; with
    several roughness seeds (``--seeds N``) the value at each x is their mean."""
    by_x: dict = {}
    for r in rows:
        if r.get("study") == "calibrate" and r.get("series") == series \
                and r.get("status") == "ok" and r.get(metric) not in (None, ""):
            by_x.setdefault(float(r["x"]), []).append(float(r[metric]))
    if not by_x:
        return None
    xs = sorted(by_x)
    return np.array(xs), np.array([np.mean(by_x[x]) for x in xs])


def n_seeds(rows) -> int:
    """How many roughness seeds the calibrate rows hold."""
    return len({str(r.get("seed")) for r in rows if r.get("study") == "calibrate"}) or 1


def crossover(xd, gd, xr, gr):
    """First speed where deflection only (xd, gd) reaches roughness only (xr, gr), by linear
    interpolation of both on the deflection series' speeds; None if it does not."""
    r = np.interp(xd, xr, gr)
    d = gd - r
    if d[0] >= 0:
        return float(xd[0]) if xd[0] <= xr.min() else None
    for i in range(len(xd) - 1):
        if d[i] < 0 <= d[i + 1]:
            return float(xd[i] - d[i] * (xd[i + 1] - xd[i]) / (d[i + 1] - d[i]))
    return None


def evaluate(rows: list[dict], bands: bool = True) -> list[dict]:
    """The four targets measured on the ``calibrate`` rows (``results.csv`` rows).

    Parameters
    ----------
    rows : list of dict
        The rows; with several seeds every target is judged on the means over them.
    bands : bool
        With several seeds, also judge each seed alone: ``band`` (the smallest and the
        largest value on one seed, or None) and ``met_alone`` (on how many seeds alone the
        target is met) are added, and the measured text says both.

    Returns
    -------
    list of dict
        ``target``, ``paper`` (the statement), ``criterion``, ``measured`` (text), ``value``
        (the number judged), ``ok`` (True, False or None: not measured).
    """
    out = []
    rough = _pts(rows, "roughness only")
    defl = _pts(rows, "deflection only")
    if rough is not None and len(rough[0]) >= 2:
        ratio = float(rough[1].max() / rough[1].min())
        out.append(dict(target="flat", paper="rigid rough track: gap independent of speed",
                        criterion=f"max / min <= {FLAT_MAX_RATIO:g} over 20-120 km/h",
                        measured=f"{rough[1].min():.2f}-{rough[1].max():.2f} mm "
                                 f"({', '.join(f'{x:g}: {g:.2f}' for x, g in zip(*rough))}), "
                                 f"max / min {ratio:.2f}",
                        value=ratio, ok=ratio <= FLAT_MAX_RATIO))
    else:
        out.append(dict(target="flat", paper="rigid rough track: gap independent of speed",
                        criterion=f"max / min <= {FLAT_MAX_RATIO:g}", measured="not run",
                        value=None, ok=None))
    if rough is not None and defl is not None:
        xc = crossover(defl[0], defl[1], rough[0], rough[1])
        pairs = ", ".join(f"{x:g}: {g:.2f}/{np.interp(x, *rough):.2f}" for x, g in zip(*defl))
        out.append(dict(target="crossover", paper="roughness dominates below ~60 km/h, "
                        "deflection above", criterion=f"crossover in {CROSSOVER_KMH[0]:g}-"
                        f"{CROSSOVER_KMH[1]:g} km/h",
                        measured=(f"{xc:.0f} km/h" if xc is not None else "none in the range")
                        + f" ({pairs} mm deflection/roughness)", value=xc,
                        ok=xc is not None and CROSSOVER_KMH[0] <= xc <= CROSSOVER_KMH[1]))
    else:
        out.append(dict(target="crossover", paper="crossover ~60 km/h",
                        criterion="crossover in 50-70 km/h", measured="not run", value=None,
                        ok=None))
    per_dr: dict = {}
    for r in rows:
        if r.get("study") == "calibrate" and str(r.get("series", "")).startswith("DR ") \
                and abs(float(r["x"]) - 110.0) < 1e-9:
            g = r.get("airgap_max_mm") if r.get("status") == "ok" else None
            # a failed probe (a magnet touched the rail) is beyond any limit
            per_dr.setdefault(float(r["series"].split()[1]), []).append(
                float("inf") if g in (None, "") else float(g))
    dr = {d: float(np.mean(v)) for d, v in per_dr.items()}
    lo, hi = DR_WINDOW
    if lo in dr and hi in dr:
        pts = sorted(dr.items())
        est = None
        for (d0, g0), (d1, g1) in zip(pts, pts[1:]):
            if g0 > GAP_LIMIT_MM >= g1 and np.isfinite(g0):
                u = (g0 - GAP_LIMIT_MM) / (g0 - g1)
                est = float(np.exp(np.log(d0) + u * (np.log(d1) - np.log(d0))))
                break
        ok = dr[lo] > GAP_LIMIT_MM >= dr[hi]
        out.append(dict(target="dr", paper="DR >= 2000 for the +-4 mm limit at 110 km/h",
                        criterion=f"gap > 4 mm at DR {lo:g} and <= 4 mm at DR {hi:g}",
                        measured=", ".join(f"DR {d:g}: {g:.2f} mm" for d, g in pts)
                        + (f" (4 mm at DR {est:.0f}, log-interpolated)" if est else ""),
                        value=est, ok=ok))
    else:
        out.append(dict(target="dr", paper="DR >= 2000", criterion="smallest DR in 1800-2200",
                        measured="not run", value=None, ok=None))
    per_case: dict = {}
    for r in rows:
        if r.get("study") == "calibrate" and r.get("status") == "ok" \
                and r.get("dmf_max") not in (None, ""):
            per_case.setdefault((r["series"], float(r["x"])), []).append(float(r["dmf_max"]))
    dm = [(float(np.mean(v)), series, x) for (series, x), v in per_case.items()]
    if dm:
        top = max(dm)
        out.append(dict(target="dmf", paper="DMF < 1.1 in every case",
                        criterion=f"DMF < {DMF_LIMIT:g} in every case with girders",
                        measured=f"max {top[0]:.3f} ({top[1]}, {top[2]:g} km/h) over {len(dm)} cases",
                        value=top[0], ok=top[0] < DMF_LIMIT))
    else:
        out.append(dict(target="dmf", paper="DMF < 1.1", criterion="DMF < 1.1",
                        measured="not run", value=None, ok=None))
    n = n_seeds(rows)
    if n > 1 and bands:
        seeds = sorted({str(r.get("seed")) for r in rows if r.get("study") == "calibrate"})
        alone = [evaluate([r for r in rows if str(r.get("seed")) == sd], bands=False)
                 for sd in seeds]
        for i, t in enumerate(out):
            if t["ok"] is None:
                continue
            vals = [a[i]["value"] for a in alone if a[i]["value"] is not None]
            met = sum(bool(a[i]["ok"]) for a in alone)
            fmt = "{:.3f}" if t["target"] == "dmf" else ("{:.0f}" if t["target"] in
                                                        ("crossover", "dr") else "{:.2f}")
            band = (f", on each seed alone {fmt.format(min(vals))}-{fmt.format(max(vals))}"
                    if vals else ", no value on any seed alone") + \
                (f" ({len(vals)} of {n} seeds give one)" if 0 < len(vals) < n else "")
            t["measured"] += (f"; the mean over {n} roughness seeds{band}, met on {met} of "
                              f"{n} seeds alone")
            t["band"] = (min(vals), max(vals)) if vals else None
            t["met_alone"] = met
    return out


def markdown(targets: list[dict]) -> list[str]:
    """The targets as a markdown table (lines)."""
    lines = ["| target | paper | criterion | measured | status |", "|---|---|---|---|---|"]
    for t in targets:
        st = "not measured" if t["ok"] is None else ("met" if t["ok"] else "not met")
        lines.append(f"| {t['target']} | {t['paper']} | {t['criterion']} | {t['measured']} | "
                     f"**{st}** |")
    return lines
