"""A study's figures (one PNG per figure of the paper) and ``report.md``: the findings of the
paper (section 4) beside the numbers measured, and whether each one is reproduced.

Figures: Figs. 6-11 plot the max air-gap fluctuation on the girders (and, where the paper has
it, the DMF in a second panel) against speed, one line per series, the +-4 mm gap allowance
dashed; with ``--seeds N`` each line is the mean over the roughness realisations and the band
their 2.5-97.5 percentiles. Fig. 12 plots the bogie energy terms of paper Eq. 15 against time.

Each finding is one function of :data:`FINDINGS` (in the order of ``report.md``), judged on
measured numbers only; a finding whose study was not run is "not measured". The thresholds
that decide "reproduced" are stated beside each finding (they are the targets of the
calibration in issue 10 where it gives one). Over several roughness seeds (``[study] seeds``,
default 4) a finding is judged on the mean over the seeds at each study, series and x, and
each figure it quotes has its band beside it: ``[lo-hi]``, the smallest and the largest of the
same figure computed on each seed alone.
"""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

import numpy as np

from maglev.report import atomic_write

from . import cases as S
from .store import GAP_LIMITS, RESULTS

GAP_LIMIT_MM = 4.0
DESIGN_SPEED_KMH = 110.0

#: why an absolute figure differs from the paper's (docs/model.md §8)
WHY = ("the absolute gaps depend on the LQG weights, which the paper does not give, and on "
       "the roughness, which the paper measured; the `paper` preset and the PSD's white knee "
       "are calibrated to the paper's findings (docs/model.md §8.1, \"Calibration\"), which says "
       "which targets this model meets with seed 1 and why the others are not met")

#: where a finding that does not hang on the absolute gap level is not reproduced
UNEXPLAINED = ("the cause is not established here: the `paper` preset and the roughness "
               "set the absolute gaps (see above) and were calibrated against the paper's "
               "other statements, not against this spread; the numbers are as measured")

METRIC_LABEL = {"airgap_max_mm": "max air-gap fluctuation [mm]", "dmf_max": "DMF",
                "energy_balance_residual": "energy balance residual",
                "ride_awk_rms_max_m_s2": "a_wk rms [m/s^2]"}


def _series(agg: list[dict], study: str, metric: str) -> dict:
    """{series label: (x array, mean, lo, hi)} of one study and metric, x sorted."""
    out: dict = {}
    for r in agg:
        if r["study"] == study and r["metric"] == metric and r["mean"] is not None:
            out.setdefault(r["series"], []).append((float(r["x"]), r["mean"], r["band_lo"], r["band_hi"]))
    return {k: tuple(np.array(c) for c in zip(*sorted(v))) for k, v in out.items()}


def _contacts(rows, study: str) -> dict:
    """{series label: [(x, max gap up to the contact [mm] or None)]} of the study's cases in
    which the gap reached a limit of the model: a magnet touched the rail (status
    ``contact``) or its gap opened beyond twice the nominal gap (``opened``)."""
    out: dict = {}
    for r in rows or ():
        if r.get("study") == study and r.get("status") in GAP_LIMITS:
            g = r.get("airgap_max_mm")
            out.setdefault(r["series"], []).append(
                (float(r["x"]), None if g in (None, "") else float(g)))
    return out


def plot_study(path: Path, study: str, table: dict, agg: list[dict], seeds, rows=None) -> bool:
    """One figure of the paper's layout; False if nothing to plot. The cases of ``rows``
    that ended in contact are marked (a cross in the series' colour at the max gap up to the
    contact, in the gap panel)."""
    from maglev.report import new_figure

    contacts = _contacts(rows, study)
    metrics = [m for m in table["metrics"]
               if _series(agg, study, m) or (m == "airgap_max_mm" and contacts)]
    if not metrics:
        return False
    fig = new_figure(figsize=(max(6.4, 5.2 * len(metrics)), 4.4))
    axes = fig.subplots(1, len(metrics), squeeze=False)
    order = [s["label"] for s in table["series"]]
    for ax, m in zip(axes[0], metrics):
        data = _series(agg, study, m)
        for i, label in enumerate([o for o in order if o in data]):
            x, mean, lo, hi = data[label]
            ax.plot(x, mean, marker="os^vDP*x"[i % 8], color=f"C{i}", label=label)
            if seeds and seeds > 1:
                ax.fill_between(x, lo, hi, color=f"C{i}", alpha=0.18, lw=0)
        if m == "airgap_max_mm" and contacts:
            top = max([g for v in contacts.values() for _, g in v if g is not None]
                      + [GAP_LIMIT_MM * 1.5])
            for label in [o for o in order if o in contacts]:
                pts = contacts[label]
                ax.plot([x for x, _ in pts], [top if g is None else g for _, g in pts],
                        ls="none", marker="X", ms=9, color=f"C{order.index(label)}",
                        markeredgecolor="k", label=f"{label}: magnet touched the rail")
        if m == "airgap_max_mm":
            ax.axhline(GAP_LIMIT_MM, color="k", ls="--", lw=0.8, label="+-4 mm allowance")
        ax.set_xlabel(table.get("x_label", table["x_key"]))
        ax.set_ylabel(METRIC_LABEL.get(m, m))
        ax.grid(alpha=0.3)
        ax.set_title(f"({'abcdefgh'[list(metrics).index(m)] if len(metrics) > 1 else 'a'}) "
                     f"{METRIC_LABEL.get(m, m).split(' [')[0]}")
    axes[0][0].legend(fontsize=8, loc="best")
    band = f"\nmean of {seeds} roughness seeds, 95 % band" if seeds and seeds > 1 else ""
    fig.suptitle(table["title"] + band, fontsize=10)
    fig.tight_layout()
    # the title and the metrics drawn are also the PNG's text fields (a reader, or a test,
    # sees what the figure shows without looking at it)
    meta = {"Title": table["title"], "Description": "metrics: " + ", ".join(metrics)}
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png", metadata=meta),
                 mode="path")
    return True


def plot_energy(path: Path, energy: np.ndarray, title: str) -> None:
    """Fig. 12: E_K, E_S, E_C, E_M, E_D of all bogies against time, and the balance."""
    from maglev.report import new_figure

    t = energy[:, 0]
    EK, ES, EC, EM, ED = energy[:, 1:6].T
    fig = new_figure(figsize=(7.5, 6.5))
    ax = fig.subplots(2, 1, sharex=True)
    for v, lab in ((EK, "E_K kinetic"), (ES, "E_S spring"), (EC, "E_C from the cabin"),
                   (EM, "E_M from the magnets"), (ED, "E_D dissipated")):
        ax[0].plot(t, v, label=lab)
    ax[0].set_ylabel("energy [J]")
    ax[0].legend(fontsize=8)
    ax[0].set_title("(a) bogie energy terms (paper Eq. 15)")
    ax[1].plot(t, EK + ES - (EC + EM - ED), color="k")
    ax[1].set_ylabel("E_K + E_S - (E_C + E_M - E_D) [J]")
    ax[1].set_xlabel("time [s]")
    ax[1].set_title("(b) balance")
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png",
                                               metadata={"Title": title}), mode="path")


# ------------------------------------------------------------------------------ findings
def _spreads(data: dict):
    """(labels, x, values per series, (max - min) / mean over the series at each x)."""
    labels = list(data)
    x = data[labels[0]][0]
    V = np.array([data[k][1] for k in labels])
    return labels, x, V, (V.max(0) - V.min(0)) / V.mean(0)


def _spread(data: dict) -> tuple[float, str]:
    """Largest (max - min) / mean over the series at one x, and where: "at X, A .. B"."""
    labels, x, V, sp = _spreads(data)
    i = int(np.argmax(sp))
    lo, hi = labels[int(np.argmin(V[:, i]))], labels[int(np.argmax(V[:, i]))]
    return float(sp[i]), f"at {x[i]:g} km/h: {lo} {V[:, i].min():.3g} to {hi} {V[:, i].max():.3g}"


def _mean(agg, study, series, metric):
    d = _series(agg, study, metric)
    return d.get(series)


def _fmt(v, f="{:.2f}"):
    return "n/a" if v is None else f.format(v)


def _aligned(a, b):
    """``(x, a values, b values)`` of two series ``(x, mean, ...)`` at the x both have (a
    case that failed on every seed leaves its x out of one series only)."""
    x = np.intersect1d(a[0], b[0])
    return x, a[1][np.searchsorted(a[0], x)], b[1][np.searchsorted(b[0], x)]


def _value_at(x, values, at):
    """The value of a series ``(x, values)`` at ``at`` (ValueError if it has none there)."""
    i = np.flatnonzero(np.asarray(x) == at)
    if not i.size:
        raise ValueError(f"no value at {at:g}")
    return values[int(i[0])]


def _crossing(x, a, b):
    """First x where a - b changes sign from < 0 to >= 0 (linear interpolation), or None."""
    d = a - b
    for i in range(len(x) - 1):
        if d[i] < 0 <= d[i + 1]:
            return float(x[i] - d[i] * (x[i + 1] - x[i]) / (d[i + 1] - d[i]))
    return None


def dr_for_limit(agg, speed=DESIGN_SPEED_KMH, limit=GAP_LIMIT_MM):
    """The smallest DR of the deflection-ratio study whose mean max gap at ``speed`` is within
    ``limit``, interpolated in log DR between the two DRs around the limit; (DR or None, text)."""
    pts = []
    for r in agg:
        if r["study"] == "deflection-ratio" and r["metric"] == "airgap_max_mm" and \
                r["mean"] is not None and abs(float(r["x"]) - speed) < 1e-9:
            pts.append((float(r["series"].split()[-1]), r["mean"]))
    if not pts:
        return None, f"no case at {speed:g} km/h"
    pts.sort()
    text = ", ".join(f"DR {dr:g}: {g:.2f} mm" for dr, g in pts)
    for (d0, g0), (d1, g1) in zip(pts, pts[1:]):
        if g0 > limit >= g1:
            u = (g0 - limit) / (g0 - g1)
            return float(np.exp(np.log(d0) + u * (np.log(d1) - np.log(d0)))), text
    if pts[0][1] <= limit:
        return pts[0][0], text + " (already within at the smallest DR)"
    return None, text + f" (above {limit:g} mm at every DR)"


def _case_scenario(row: dict):
    """The scenario of a result row, from its ``config.train.*`` / ``config.guideway.*``
    columns (strings when read back from results.csv: typed by the defaults)."""
    from maglev import config
    from maglev.scenario import build

    cfg = config.defaults()
    for table in ("train", "guideway"):
        for key, default in cfg[table].items():
            v = row.get(f"config.{table}.{key}")
            if v is None or v == "":
                continue
            if isinstance(v, str) and isinstance(default, list):     # guideway.groups (JSON)
                v = json.loads(v)
            elif isinstance(v, str) and not isinstance(default, str):
                v = (v == "True") if isinstance(default, bool) else type(default)(float(v))
            cfg[table][key] = v
    return build(cfg)


def girder_only_dmf(rows: list[dict], limit: int = 3,
                    cache: dict | None = None) -> list[tuple[dict, float, float]]:
    """For the ok rows of the largest DMF (at most ``limit``, each >= 1.1): (row, the DMF of
    the same girder under the same train as constant moving forces, the speed parameter
    V / (2 f_1 L) of its first span). This separates the girder's own moving-load response,
    which neither the controller nor the roughness sets, from the vehicle's part. ``cache``
    (girder and speed -> result) saves the solve (seconds) when several findings ask."""
    from maglev.moving_force import moving_force_dmf, speed_parameter

    top = sorted((r for r in rows if r.get("status") == "ok" and r.get("dmf_max") not in (None, "")
                  and float(r["dmf_max"]) >= 1.1), key=lambda r: -float(r["dmf_max"]))
    out, seen = [], set()
    for r in top:
        sc = _case_scenario(r)
        g = sc.girder
        sig = (g.span_m, g.n_spans, g.deflection_ratio, g.damping_ratio, sc.V, sc.train.n_cars)
        if sig in seen or sc.line.rigid:
            continue
        seen.add(sig)
        if cache is None or sig not in cache:
            res = (moving_force_dmf(sc.line, sc.offsets, sc.magnet_forces_static(), sc.V),
                   speed_parameter(sc.V, g.span_m, g.EI, g.mass_per_length))
            if cache is not None:
                cache[sig] = res
        else:
            res = cache[sig]
        out.append((r, *res))
        if len(out) == limit:
            break
    return out


def _dmf_reason(rows: list[dict], cache: dict | None = None) -> str:
    parts = []
    for r, d, a in girder_only_dmf(rows, cache=cache):
        run = float(r["dmf_max"])
        parts.append(f"{r['study']} / {r['series']} / {float(r['x']):g} km/h: {d:.3f} against "
                     f"the run's {run:.3f} (V / (2 f_1 L) {a:.3f}; the girder alone makes "
                     f"{100 * (d - 1) / (run - 1):.0f} % of the run's dynamic increment"
                     + (" and is at or above 1.1 by itself" if d >= 1.1 else "") + ")")
    if not parts:
        return UNEXPLAINED
    return ("the same girder under the same train as constant moving forces (no vehicle "
            "dynamics, no roughness: `maglev.moving_force.moving_force_dmf`) gives DMF "
            + "; ".join(parts) + ". That part is the moving-load response of Table 2's "
            "girder to this train's load pattern, which neither the controller nor the "
            "roughness sets; the rest is the vehicle's dynamic forces (docs/model.md §8.2)")


def _spread_reason(data: dict, rows: list[dict], study: str) -> str:
    """Why a spread finding fails: the spread speed by speed, and over how many roughness
    realisations it was measured (the causes measured: docs/model.md §8.2)."""
    _, x, _, sp = _spreads(data)
    seeds = {r.get("seed") for r in rows if r.get("study") == study}
    text = ("the gap's spread over the series is " + ", ".join(
        f"{100 * v:.1f} % at {xi:g}" for xi, v in zip(x, sp)) + " km/h")
    if len(seeds) <= 1:
        text += ("; it is one roughness realisation's: the max gap is one extreme of a gap "
                 "history, and which magnet meets it where depends on the profile (rerun with "
                 "`--seeds N` to judge the mean over N profiles)")
    else:
        text += f", on the mean over {len(seeds)} roughness seeds"
    return text + "; docs/model.md §8.2 has the causes measured"


def _seed_aggs(rows: list[dict]) -> dict:
    """{seed: an aggregate of that seed's ok rows alone} (the shape of ``aggregate.csv``: mean
    and band are the one value), for the bands of the findings; empty with fewer than two
    seeds."""
    by: dict = {}
    for r in rows or ():
        if r.get("status") != "ok":
            continue
        for m in ("airgap_max_mm", "dmf_max"):
            v = r.get(m)
            if v in (None, ""):
                continue
            by.setdefault(str(r.get("seed")), []).append(
                {"study": r["study"], "series": r["series"], "x": r["x"], "metric": m,
                 "mean": float(v), "band_lo": float(v), "band_hi": float(v), "n": 1, "n_ok": 1})
    return by if len(by) > 1 else {}


class _Band:
    """A finding's figures on the mean over the seeds (judged) and, beside each, its band:
    the smallest and the largest of the same figure computed on each seed alone (min-max).

    ``fn`` maps an aggregate (``aggregate.csv`` rows) to the figure, or None where that
    aggregate does not give it (a series missing, no crossing)."""

    def __init__(self, agg: list[dict], rows: list[dict]):
        self.agg = agg
        self.seeds = _seed_aggs(rows)

    @staticmethod
    def _eval(fn, agg):
        try:
            v = fn(agg)
        except (KeyError, TypeError, ValueError, IndexError, ZeroDivisionError):
            return None
        return None if v is None or not np.isfinite(v) else float(v)

    def band(self, fn):
        """(min, max, seeds that give the figure, seeds) over the seeds, or None (one seed)."""
        if not self.seeds:
            return None
        vals = [v for v in (self._eval(fn, a) for a in self.seeds.values()) if v is not None]
        if not vals:
            return None
        return min(vals), max(vals), len(vals), len(self.seeds)

    def text(self, fn, f="{:.2f}", scale=1.0) -> str:
        """The figure on the mean, then ``[lo-hi]`` over the seeds (``k of N seeds`` when
        some seeds do not give it)."""
        v = self._eval(fn, self.agg)
        out = "n/a" if v is None else f.format(scale * v)
        b = self.band(fn)
        if b is not None:
            lo, hi, k, n = b
            out += f" [{f.format(scale * lo)}-{f.format(scale * hi)}" + \
                ("" if k == n else f"; {k} of {n} seeds") + "]"
        return out

    def count(self, pred) -> str:
        """How many seeds alone satisfy ``pred(agg)`` (True/False), as text; "" with one seed."""
        if not self.seeds:
            return ""
        k = sum(bool(self._eval(lambda a: float(bool(pred(a))), a)) for a in self.seeds.values())
        return f" (the criterion holds on {k} of {len(self.seeds)} seeds alone)"


def _curve(agg, study, series, metric="airgap_max_mm"):
    """(x, value) of one series, or KeyError."""
    d = _series(agg, study, metric)[series]
    return d[0], d[1]


def _dmf_top(agg):
    """The largest mean DMF over the study groups (study, series, x), or None."""
    v = [r["mean"] for r in agg if r["metric"] == "dmf_max" and r["mean"] is not None]
    return max(v) if v else None


class _Inputs:
    """What every finding reads: the aggregate it is judged on (``agg``), the rows (``rows``),
    the energy time series of Fig. 12 (``energy``, or None), the bands over the seeds
    (``band``, a :class:`_Band`) and the girder-only DMFs solved so far (``solved``, shared
    by the span-length and the DMF findings: one solve per girder and speed)."""

    def __init__(self, agg: list[dict], rows: list[dict], energy: np.ndarray | None):
        self.agg, self.rows, self.energy = agg, rows, energy
        self.band = _Band(agg, rows)
        self.solved: dict = {}


def _finding(statement, paper, measured, ok, criterion, reason=WHY) -> dict:
    """One row of the findings table: ``ok`` None is "not measured" (its study was not run),
    and ``reason`` is kept only where the finding is not reproduced."""
    status = "not measured" if ok is None else ("reproduced" if ok else "not reproduced")
    return {"finding": statement, "paper": paper, "measured": measured, "criterion": criterion,
            "status": status, "why": "" if ok or ok is None else reason}


_SPEED = "speed"


def _flat_on_rigid_track(inp: _Inputs) -> dict:
    """1a: on rigid rough track the gap does not depend on speed (Fig. 6)."""
    agg, B = inp.agg, inp.band
    rough = _mean(agg, _SPEED, "roughness only", "airgap_max_mm")
    if rough is None:
        return _finding("On rigid rough track the gap does not depend on speed (Fig. 6)", "flat",
                        "study speed not run", None, "max / min <= 1.5")
    x, g = rough[0], rough[1]
    ratio = float(g.max() / g.min())

    def rc(a):
        return _curve(a, _SPEED, "roughness only")[1]
    return _finding(
        "On rigid rough track the gap does not depend on speed (Fig. 6)", "flat",
        f"{B.text(lambda a: rc(a).min())} to {B.text(lambda a: rc(a).max())} mm over "
        f"{x.min():g}-{x.max():g} km/h, max/min {B.text(lambda a: rc(a).max() / rc(a).min())}"
        + B.count(lambda a: rc(a).max() / rc(a).min() <= 1.5),
        ratio <= 1.5, "max / min <= 1.5")


def _crossover(inp: _Inputs) -> dict:
    """1b: roughness dominates below about 60 km/h, girder deflection above (Figs. 6, 7a)."""
    agg, B = inp.agg, inp.band
    rough = _mean(agg, _SPEED, "roughness only", "airgap_max_mm")
    defl = _mean(agg, _SPEED, "deflection only", "airgap_max_mm")
    if rough is None or defl is None:
        return _finding("Roughness dominates below about 60 km/h, girder deflection above "
                        "(Figs. 6, 7a)", "crossover ~60 km/h", "study speed not run", None,
                        "crossover in 50-70 km/h")
    x, r_mean, d_mean = _aligned(rough, defl)
    xc = _crossing(x, d_mean, r_mean)

    def cross(a):
        xr, r = _curve(a, _SPEED, "roughness only")
        xd, d = _curve(a, _SPEED, "deflection only")
        xa, ra, da = _aligned((xr, r), (xd, d))
        return _crossing(xa, da, ra)
    return _finding(
        "Roughness dominates below about 60 km/h, girder deflection above (Figs. 6, 7a)",
        "crossover ~60 km/h",
        "deflection only overtakes roughness only at "
        + (f"{B.text(cross, '{:.0f}')} km/h" if xc is not None else "no speed of the study")
        + B.count(lambda a: cross(a) is not None and 50 <= cross(a) <= 70)
        + " (" + ", ".join(f"{v:g}: {a:.2f}/{b:.2f}" for v, a, b in zip(x, d_mean, r_mean))
        + " mm deflection/roughness)",
        xc is not None and 50 <= xc <= 70, "crossover in 50-70 km/h")


def _linear_growth(inp: _Inputs) -> dict:
    """1c: the gap fluctuation grows about linearly with speed (Fig. 6)."""
    agg, B = inp.agg, inp.band
    both = _mean(agg, _SPEED, "deflection and roughness", "airgap_max_mm")
    if both is None or len(both[0]) < 3:
        return _finding("Gap fluctuation grows about linearly with speed (Fig. 6)", "yes",
                        "study speed not run" if both is None else "fewer than 3 speeds",
                        None, "slope > 0 and R^2 >= 0.9")
    x = both[0]

    def fit(a):
        xa, ga = _curve(a, _SPEED, "deflection and roughness")
        p = np.polyfit(xa, ga, 1)
        return p[0], 1 - np.sum((ga - np.polyval(p, xa)) ** 2) / np.sum((ga - ga.mean()) ** 2)
    slope, r2 = fit(agg)
    ends = lambda i: (lambda a: _curve(a, _SPEED, "deflection and roughness")[1][i])  # noqa: E731
    return _finding(
        "Gap fluctuation grows about linearly with speed (Fig. 6)", "yes",
        f"{B.text(ends(0))} mm ({x[0]:g} km/h) to {B.text(ends(-1))} mm ({x[-1]:g} km/h); "
        f"linear fit slope {B.text(lambda a: fit(a)[0], '{:.1f}', 1e3)} um per km/h, "
        f"R^2 {B.text(lambda a: fit(a)[1], '{:.3f}')}"
        + B.count(lambda a: fit(a)[0] > 0 and fit(a)[1] >= 0.9),
        bool(slope > 0 and r2 >= 0.9), "slope > 0 and R^2 >= 0.9")


def _roughness_amplitude(inp: _Inputs) -> dict:
    """2: the gap fluctuation scales with the roughness amplitude (Fig. 7a)."""
    agg, B = inp.agg, inp.band
    levels = ("fair (2.1 mm)", "normal (4.1 mm)", "poor (6.1 mm)")
    lv = [_mean(agg, "roughness", f, "airgap_max_mm") for f in levels]
    if not all(v is not None for v in lv):
        return _finding("Gap fluctuation scales with roughness amplitude (Fig. 7a)",
                        "grows with the level", "study roughness not run", None,
                        "fair < normal < poor at every speed")

    def mono_of(a):
        c = [_curve(a, "roughness", f)[1] for f in levels]
        return bool(np.all(c[0] < c[1]) and np.all(c[1] < c[2]))

    def ratio_of(a, pick):
        c = [_curve(a, "roughness", f)[1] for f in (levels[0], levels[2])]
        return pick(c[1] / c[0])
    mono = mono_of(agg)
    return _finding(
        "Gap fluctuation scales with roughness amplitude (Fig. 7a)",
        "grows with the level", f"fair < normal < poor at every speed: {'yes' if mono else 'no'}"
        + B.count(mono_of) + f"; poor / fair {B.text(lambda a: ratio_of(a, np.min))} to "
        f"{B.text(lambda a: ratio_of(a, np.max))} (amplitudes 6.1 / 2.1 = 2.90)",
        mono, "fair < normal < poor at every speed")


def _dr_criterion(inp: _Inputs) -> dict:
    """3: with the +-4 mm limit at 110 km/h, DR >= 2000 (Fig. 8)."""
    agg, B = inp.agg, inp.band
    if not any(r["study"] == "deflection-ratio" for r in agg):
        return _finding("With the +-4 mm limit at 110 km/h, DR >= 2000 (Fig. 8)", "DR 2000",
                        "study deflection-ratio not run", None, "smallest DR in 1800-2200")
    dr, text = dr_for_limit(agg)
    return _finding(
        "With the +-4 mm limit at 110 km/h, DR >= 2000 (Fig. 8)", "DR 2000",
        (f"DR {B.text(lambda a: dr_for_limit(a)[0], '{:.0f}')} " if dr is not None
         else "no DR ") + f"({text})"
        + B.count(lambda a: dr_for_limit(a)[0] is not None and 1800 <= dr_for_limit(a)[0] <= 2200),
        dr is not None and 1800 <= dr <= 2200, "smallest DR in 1800-2200 "
        "(`criterion` solves it to 1 %)")


#: 4, 6: the studies whose finding is that they barely change gap and DMF: study -> (the
#: finding, its figure, the largest spread over the series at one speed, the paper's words)
_BARELY = {"span-length": ("Span length (20-40 m at DR 1500) barely changes gap or DMF",
                           "Fig. 9", 0.2, "barely changes; DMF < 1.1"),
           "damping": ("Girder damping 0.5-10 % changes neither gap nor DMF",
                       "Fig. 11", 0.1, "changes neither")}


def _barely_changes(inp: _Inputs, study: str) -> dict:
    """4 (``span-length``), 6 (``damping``): the study barely changes gap or DMF
    (:data:`_BARELY`)."""
    agg, rows, B = inp.agg, inp.rows, inp.band
    name, fig, lim, paper = _BARELY[study]
    g = _series(agg, study, "airgap_max_mm")
    d = _series(agg, study, "dmf_max")
    if not (g and len({len(v[0]) for v in g.values()}) == 1):
        return _finding(f"{name} ({fig})", paper, f"study {study} not run", None,
                        f"spread <= {100 * lim:g} %")
    spread_g, where_g = _spread(g)
    spread_d, where_d = _spread(d) if d else (None, "")
    dmax = max(float(v[1].max()) for v in d.values()) if d else None
    dmf_ok = study != "span-length" or (dmax is not None and dmax < 1.1)
    ok = spread_g <= lim and (spread_d is None or spread_d <= lim) and dmf_ok
    reason = _spread_reason(g, rows, study) if spread_g > lim else ""
    if not dmf_ok:
        study_rows = [r for r in rows if r.get("study") == study]
        reason += ("; " if reason else "") + "DMF: " + _dmf_reason(study_rows, inp.solved)
    if spread_d is not None and spread_d > lim:
        reason += ("; " if reason else "") + f"the DMF spread {100 * spread_d:.1f} %: {UNEXPLAINED}"

    def spread_of(a, metric):
        return _spread(_series(a, study, metric))[0]

    def dmax_of(a):
        return max(float(v[1].max()) for v in _series(a, study, "dmf_max").values())
    return _finding(
        f"{name} ({fig})", paper,
        f"largest spread over the series at one speed: gap "
        f"{B.text(lambda a: spread_of(a, 'airgap_max_mm'), '{:.1f}', 100)} % "
        f"({where_g}), DMF "
        + (B.text(lambda a: spread_of(a, 'dmf_max'), '{:.1f}', 100) if d else "n/a")
        + f" % ({where_d}); DMF max "
        + (B.text(dmax_of, '{:.3f}') if d else "n/a")
        + B.count(lambda a: spread_of(a, "airgap_max_mm") <= lim
                  and (not d or spread_of(a, "dmf_max") <= lim)
                  and (study != "span-length" or dmax_of(a) < 1.1)), ok,
        f"spread (max - min) / mean <= {100 * lim:g} % at every speed"
        + (", DMF < 1.1" if study == "span-length" else ""), reason=reason or UNEXPLAINED)


def _continuity(inp: _Inputs) -> dict:
    """5: continuous girders lower the gap at high speed, 3 spans lowest (Fig. 10)."""
    agg, B = inp.agg, inp.band
    c = {k: v for k, v in _series(agg, "continuity", "airgap_max_mm").items()}
    kinds = ("simple", "2-span continuous", "3-span continuous")
    if len(c) != 3:
        return _finding("Continuous girders lower the gap at high speed, 3 spans lowest "
                        "(Fig. 10)", "simple > 2-span > 3-span", "study continuity not run",
                        None, "simple > 2-span > 3-span at the highest speed")
    s1, s2, s3 = (c[k] for k in kinds)
    # the highest speed all three girders have (a case that failed on every seed is missing)
    common = np.intersect1d(np.intersect1d(s1[0], s2[0]), s3[0])
    if not common.size:
        return _finding("Continuous girders lower the gap at high speed, 3 spans lowest "
                        "(Fig. 10)", "simple > 2-span > 3-span",
                        "no speed at which all three girders have a result", None,
                        "simple > 2-span > 3-span at the highest speed")
    top = float(common.max())
    g1, g2, g3 = (_value_at(sk[0], sk[1], top) for sk in (s1, s2, s3))
    ok = bool(g3 < g2 < g1)

    def at_top(kind):
        return lambda a: _value_at(*_curve(a, "continuity", kind), top)
    return _finding(
        "Continuous girders lower the gap at high speed, 3 spans lowest (Fig. 10)",
        "simple > 2-span > 3-span",
        f"at {top:g} km/h: simple {B.text(at_top(kinds[0]))}, 2-span "
        f"{B.text(at_top(kinds[1]))}, 3-span {B.text(at_top(kinds[2]))} mm"
        + B.count(lambda a: at_top(kinds[2])(a) < at_top(kinds[1])(a) < at_top(kinds[0])(a)),
        ok, "simple > 2-span > 3-span at the highest speed")


def _energy_balance(inp: _Inputs) -> dict:
    """7: the bogie energy balances; the secondary suspension absorbs the cabin's input
    (Fig. 12)."""
    energy = inp.energy
    if energy is None or not len(energy):
        return _finding("Bogie energy balances; the cabin input is absorbed by the secondary "
                        "suspension (Fig. 12)", "balances", "study energy not run", None,
                        "residual < 1e-6")
    EK, ES, EC, EM, ED = energy[-1, 1:6]
    scale = np.abs(energy[:, 1:6]).max()
    resid = float(np.abs(energy[:, 1] + energy[:, 2] - (energy[:, 3] + energy[:, 4]
                                                         - energy[:, 5])).max() / scale)
    return _finding(
        "Bogie energy balances; the cabin input is absorbed by the secondary suspension "
        "(Fig. 12)", "balances",
        f"residual {resid:.1e} of the largest term; at the end E_C {EC:.1f} J, E_M "
        f"{EM:.1f} J, E_D {ED:.1f} J dissipated, E_K + E_S {EK + ES:.2f} J",
        resid < 1e-6, "residual < 1e-6 (the absorption is shown, not judged)")


def _dmf_everywhere(inp: _Inputs) -> dict:
    """8: the DMF stays below 1.1 in every case, judged on the mean over the seeds of each
    case (study, series, x), with a small hump near 51 km/h (shown, not judged)."""
    agg, rows, B = inp.agg, inp.rows, inp.band
    dmr = list({r["key"]: r for r in rows if r.get("status") == "ok" and
                r.get("dmf_max") not in (None, "")}.values())
    top_mean = _dmf_top(agg)
    if top_mean is None:
        return _finding("DMF stays below 1.1 in every case, with a small hump near 51 km/h",
                        "< 1.1", "no case with a DMF", None, "DMF < 1.1")
    groups = [r for r in agg if r["metric"] == "dmf_max" and r["mean"] is not None]
    above = sorted((r for r in groups if r["mean"] >= 1.1), key=lambda r: -r["mean"])
    where = "; >= 1.1 in " + ", ".join(
        f"{r['study']} / {r['series']} / {r['x']} km/h ({r['mean']:.3f})"
        for r in above[:6]) + (f" and {len(above) - 6} more" if len(above) > 6 else "") \
        if above else ""
    hump = ""
    if _mean(agg, _SPEED, "deflection and roughness", "airgap_max_mm") is not None:
        dd = _mean(agg, _SPEED, "deflection and roughness", "dmf_max")
        if dd is not None:
            hump = "; baseline DMF against speed " + ", ".join(
                f"{x:g}: {v:.3f}" for x, v in zip(dd[0], dd[1]))
    return _finding(
        "DMF stays below 1.1 in every case, with a small hump near 51 km/h",
        "< 1.1", f"DMF max over {len(groups)} cases {B.text(_dmf_top, '{:.3f}')}"
        + B.count(lambda a: _dmf_top(a) < 1.1) + f"{where}{hump}", top_mean < 1.1,
        "DMF < 1.1 in every ok case (the hump is shown, not judged: the speed grid is coarse)",
        reason=_dmf_reason(dmr, inp.solved) if top_mean >= 1.1 else UNEXPLAINED)


#: the findings of the paper in the order of ``report.md``, one function each (an
#: :class:`_Inputs` -> one row: :func:`_finding`); a new finding is a function and a line here
FINDINGS = (
    _flat_on_rigid_track,                           # 1a
    _crossover,                                     # 1b
    _linear_growth,                                 # 1c
    _roughness_amplitude,                           # 2
    _dr_criterion,                                  # 3
    partial(_barely_changes, study="span-length"),  # 4
    partial(_barely_changes, study="damping"),      # 6
    _continuity,                                    # 5
    _energy_balance,                                # 7
    _dmf_everywhere,                                # 8
)


def findings(agg: list[dict], rows: list[dict], energy: np.ndarray | None) -> list[dict]:
    """The findings of the paper (docs/model.md §8, :data:`FINDINGS`), each with the measured
    numbers and ``status`` "reproduced", "not reproduced" or "not measured", and the reason.

    Every finding is judged on ``agg`` (with several roughness seeds: the mean over them at
    each study, series and x); with several seeds in ``rows`` each figure quoted is followed
    by its band ``[lo-hi]``: the smallest and the largest of the same figure computed on each
    seed alone (:class:`_Band`)."""
    inp = _Inputs(agg, rows, energy)
    return [f(inp) for f in FINDINGS]


def write_report(path: Path, name: str, rows, agg, found, figures, checks, seeds,
                 tables: dict | None = None, tail=()) -> None:
    """``report.md`` (atomically): the findings, the failed cases, the check against the
    reference, the figures and, per study, its title, the metrics its figure plots and its
    aggregate table; ``tail`` (lines) at the end. ``tables``: the study tables as run
    (``[study.NAME]`` overrides applied; default :data:`orchestrator.studies.cases.STUDIES`)."""
    tables = tables or S.STUDIES
    n_ok = sum(r["status"] == "ok" for r in rows)
    n_contact = sum(r["status"] == "contact" for r in rows)
    n_opened = sum(r["status"] == "opened" for r in rows)
    lines = [f"# Study `{name}`", "",
             f"{len(rows)} cases ({n_ok} ok, "
             + (f"{n_contact} ended in contact, " if n_contact else "")
             + (f"{n_opened} with a gap opened beyond twice the nominal, " if n_opened else "")
             + f"{len(rows) - n_ok - n_contact - n_opened} failed)"
             + (f", {seeds} roughness seeds each" if seeds and seeds > 1 else "")
             + ". Each case is one co-simulation at the defaults of `python -m orchestrator run`"
             " (or the monolithic reference where the study says so); every number below is "
             "measured from `results.csv` / `aggregate.csv` in this folder."
             + (" Every finding is judged on the mean over the roughness seeds (at each study, "
                "series and x); `[lo-hi]` after a figure is its band: the smallest and the "
                "largest of the same figure computed on each seed alone (min-max over the "
                "seeds). The tables give each mean with its 95 % band (2.5-97.5 percentiles "
                "of the seeds)." if seeds and seeds > 1 else ""), "",
             "## Findings of the paper (section 4)", "",
             "| finding | paper | measured | criterion | status |", "|---|---|---|---|---|"]
    for f in found:
        lines.append(f"| {f['finding']} | {f['paper']} | {f['measured']} | {f['criterion']} | "
                     f"**{f['status']}** |")
    why = [f for f in found if f["why"]]
    if why:
        lines += ["", "Where a finding is not reproduced:", ""]
        for f in why:
            lines.append(f"- {f['finding']}: {f['why']}.")
    contact = [r for r in rows if r["status"] in GAP_LIMITS]
    if contact:
        lines += ["", "## Cases that ended in contact or with the gap opened", "",
                  "A magnet touched the rail (`contact`) or its gap opened beyond twice the "
                  "nominal gap, where the linearised magnet ends (`opened`): a result of the "
                  "case (its metrics up to then are in `results.csv`), not a failure of the "
                  "computation.", ""]
        for r in contact:
            lines.append(f"- {r['study']} / {r['series']} / x = {r['x']} / seed {r['seed']} "
                         f"(`{r['key']}`): {r['message']}")
    failed = [r for r in rows if r["status"] not in RESULTS]
    if failed:
        lines += ["", "## Failed cases", ""]
        for r in failed:
            lines.append(f"- {r['study']} / {r['series']} / x = {r['x']} / seed {r['seed']} "
                         f"(`{r['key']}`): {r['message']}")
    if checks:
        lines += ["", "## Co-simulation error against the monolithic reference", "",
                  "| study | series | x | seed | max gap cosim / ref [mm] | error | DMF error |",
                  "|---|---|---|---|---|---|---|"]
        for c in checks:
            e1, e2 = c["airgap_max_mm_rel_error"], c["dmf_max_rel_error"]
            lines.append(f"| {c['study']} | {c['series']} | {c['x']} | {c['seed']} | "
                         f"{_fmt(c['airgap_max_mm_cosim'], '{:.3f}')} / "
                         f"{_fmt(c['airgap_max_mm_reference'], '{:.3f}')} | "
                         f"{_fmt(None if e1 is None else 100 * e1, '{:.2f}')} % | "
                         f"{_fmt(None if e2 is None else 100 * e2, '{:.3f}')} % |")
    if figures:
        lines += ["", "## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figures]
    lines += ["", "## Tables", ""]
    for study in dict.fromkeys(r["study"] for r in agg):
        t = tables.get(study, {})
        head = [f"### {study}: {t['title']}" if t.get("title") else f"### {study}", ""]
        if t.get("metrics"):
            have = {r["metric"] for r in agg if r["study"] == study and r["mean"] is not None}
            head += ["Plotted: " + ", ".join(f"`{m}`" + ("" if m in have else " (no value in any "
                                                          "ok case: not drawn)")
                                             for m in t["metrics"]) + ".", ""]
        # the plotted metrics first, in the table's order
        order = {m: i for i, m in enumerate(t.get("metrics", []))}
        lines += head + ["| series | x | metric | seeds ok | mean | 95 % band |",
                         "|---|---|---|---|---|---|"]
        for r in sorted((r for r in agg if r["study"] == study),
                        key=lambda r: order.get(r["metric"], len(order))):
            lines.append(f"| {r['series']} | {r['x']} | {r['metric']} | {r['n_ok']}/{r['n']} | "
                         f"{_fmt(r['mean'], '{:.4g}')} | {_fmt(r['band_lo'], '{:.4g}')}-"
                         f"{_fmt(r['band_hi'], '{:.4g}')} |")
        lines.append("")
    lines += list(tail)
    text = "\n".join(lines) + "\n"
    atomic_write(path, lambda fh: fh.write(text))


def write_outputs(out: Path, name: str, cases, rows, agg, store, checks=(), seeds=None,
                  tables: dict | None = None) -> list[Path]:
    """The figures of the studies in ``cases`` and ``report.md``; returns their paths.
    ``tables``: ``{study: table}`` as run (:func:`orchestrator.studies.cases.resolve`, the
    ``[study.NAME]`` overrides applied: their ``title`` and ``metrics`` are the figure's);
    default the tables of :data:`orchestrator.studies.cases.STUDIES`."""
    tables = dict(tables or {})
    paths = []
    energy = None
    for study in dict.fromkeys(c["study"] for c in cases):
        table = tables.setdefault(study, S.STUDIES[study])
        # the table as the cases were planned (overrides included): series labels from the rows
        labels = list(dict.fromkeys(c["series"] for c in cases if c["study"] == study))
        table = dict(table, series=[{"label": l} for l in labels])
        if "energy" in table.get("timeseries", []):
            key = next(c["key"] for c in cases if c["study"] == study)
            energy = store.energy(key)
            if energy is not None:
                p = out / f"{table['figure']}.png"
                plot_energy(p, energy, table["title"])
                paths.append(p)
            continue
        p = out / f"{table['figure']}.png"
        if plot_study(p, study, table, agg, seeds, rows):
            paths.append(p)
    found = findings(agg, rows, energy)
    rp = out / "report.md"
    tail = []
    if any(c["study"] == "calibrate" for c in cases):
        from .calibration import evaluate, markdown
        # the calibration targets (issue 10, item 5), judged
        tail = ["", "## Calibration targets (docs/studies.md)", "", *markdown(evaluate(rows))]
    write_report(rp, name, rows, agg, found, paths, list(checks), seeds, tables=tables, tail=tail)
    return [*paths, rp]
