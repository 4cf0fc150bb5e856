"""``python -m orchestrator compare-controllers``: the shipped controllers side by side.

Co-simulates every controller of :data:`CONTROLLERS` (the registry's series: LQG ``paper``,
LQG ``robust``, PID)
on every case of the grid (speeds x deflection ratios, :data:`SPEEDS_KMH` and
:data:`DEFLECTION_RATIOS` by default, ``--speeds`` / ``--deflection-ratios`` to change
them) at the configured method and step, on the configuration given (``CONFIG``,
``--set``), and writes to ``--out`` (default ``results/compare``):

* ``compare.csv``: one row per controller and case, the columns of :data:`COLUMNS`;
* ``compare.md``: the same as a markdown table;
* ``compare_airgap.png``, ``compare_peaks.png``: max gap, peak current and peak voltage
  against speed, one line per controller and deflection ratio.

The ride-comfort columns are those of ``summary.json`` when the run reports them
(``ride_awk_rms_max_m_s2``, ``ride_vdv_max_m_s1_75``, ``ride_sperling_wz_max``) and empty
otherwise. Exit code 0, or 1 if a run failed (its row says why; the others are written).
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

from maglev.control import registry as controllers
from maglev.errors import ConfigError
from maglev.report import atomic_write

#: the controllers compared: (label, configuration overrides as ``--set`` items), every
#: shipped controller's series (:func:`maglev.control.registry.comparison_series`)
CONTROLLERS = tuple((label, [f"{k}={json.dumps(v)}" for k, v in over.items()])
                    for label, over in controllers.comparison_series())
#: the default grid: train speeds [km/h] and girder deflection ratios
SPEEDS_KMH = (80.0, 110.0, 150.0)
DEFLECTION_RATIOS = (1000.0, 1500.0)

#: (column, summary.json key or None, markdown header)
COLUMNS = (
    ("controller", None, "controller"),
    ("speed_kmh", None, "V [km/h]"),
    ("deflection_ratio", None, "DR"),
    ("status", "status", "status"),
    ("airgap_max_mm", "airgap_max_mm", "max gap [mm]"),
    ("current_peak_A", "current_peak_A", "peak current [A]"),
    ("voltage_peak_V", "voltage_peak_V", "peak voltage [V]"),
    ("dmf_max", "dmf_max", "DMF"),
    ("heave_accel_peak_m_s2", "heave_accel_peak_m_s2", "peak cabin accel [m/s2]"),
    ("gain_margin_db", "gain_margin_db", "GM [dB]"),
    ("gain_reduction_margin_db", "gain_reduction_margin_db", "GRM [dB]"),
    ("phase_margin_deg", "phase_margin_deg", "PM [deg]"),
    ("ride_awk_rms_max_m_s2", "ride_awk_rms_max_m_s2", "a_wk rms [m/s2]"),
    ("ride_vdv_max_m_s1_75", "ride_vdv_max_m_s1_75", "VDV [m/s1.75]"),
    ("ride_sperling_wz_max", "ride_sperling_wz_max", "Wz"),
)


def floats(text, name):
    """The numbers of a comma-separated option; an empty option or an empty item is refused
    (not replaced by the defaults, not dropped)."""
    if not text.strip():
        raise ConfigError(f"{name} is empty; give comma-separated numbers, e.g. {name} 80,110 "
                          f"(or leave {name} out for the defaults)")
    items = [v.strip() for v in text.split(",")]
    if "" in items:
        raise ConfigError(f"{name} {text!r}: item {items.index('') + 1} is empty; give "
                          f"comma-separated numbers, e.g. {name} 80,110")
    try:
        return tuple(float(v) for v in items)
    except ValueError:
        raise ConfigError(f"{name} {text!r}: expected comma-separated numbers") from None


def refuse_table(cfg: dict) -> None:
    """The grid sets every case's deflection ratio: a girder table, which fixes each girder's,
    is refused (one line, :class:`~maglev.errors.ConfigError`)."""
    from maglev import config
    if config.has_table(cfg):
        raise ConfigError("compare-controllers sets guideway.deflection_ratio of every case, and "
                          "a girder table (guideway.table / guideway.groups) fixes each girder's; "
                          "compare on the uniform line (the [guideway] keys)")


def compare(cfg_path=None, sets=(), *, speeds=SPEEDS_KMH, deflection_ratios=DEFLECTION_RATIOS,
            fmus=None, log=None) -> list[dict]:
    """Run the grid; one row (dict of :data:`COLUMNS`) per controller and case.

    Parameters
    ----------
    cfg_path : str, optional
        TOML configuration the cases start from (default: the baseline).
    sets : iterable of str
        ``--set`` overrides, applied before the case's speed, deflection ratio and controller.
    speeds, deflection_ratios : sequences of float
        The grid [km/h], [-].
    fmus : dict
        The built FMUs (:func:`orchestrator.fmu.build.fmu_paths`).
    """
    from maglev import config, scenario
    from maglev.metrics import summarize

    from ..cosim.run import cosimulate

    refuse_table(config.load(cfg_path, list(sets)))
    rows = []
    for dr in deflection_ratios:
        for v in speeds:
            for label, over in CONTROLLERS:
                case = list(sets) + [f"train.speed_kmh={v!r}",
                                     f"guideway.deflection_ratio={dr!r}"] + over
                cfg = config.load(cfg_path, case)
                wall0 = time.perf_counter()
                sc = scenario.build(cfg)
                res, m, _ = cosimulate(sc, fmus=fmus, isolate=True)
                if res.status == "interrupted":      # the rows so far stay; the caller says so
                    return rows
                s = summarize(sc, res, time.perf_counter() - wall0)
                flat = {**s, **(s.get("stability_margins") or {})}
                row = {"controller": label, "speed_kmh": v, "deflection_ratio": dr}
                for col, key, _ in COLUMNS[3:]:
                    row[col] = flat.get(key)
                if res.status != "ok":
                    row["message"] = res.message
                rows.append(row)
                if log:
                    g = row["airgap_max_mm"]
                    log(f"{label:10s} V = {v:g} km/h, DR = {dr:g}: {res.status}, max gap "
                        + ("n/a" if g is None else f"{g:.3f} mm"))
    return rows


def _fmt(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def write_table(rows, out: Path) -> list[Path]:
    """``compare.csv`` and ``compare.md`` of the rows."""
    out.mkdir(parents=True, exist_ok=True)
    cols = [c for c, _, _ in COLUMNS]
    p_csv, p_md = out / "compare.csv", out / "compare.md"

    def write_csv(f):
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([_fmt(r.get(c)) for c in cols])
    atomic_write(p_csv, write_csv)
    lines = ["| " + " | ".join(h for _, _, h in COLUMNS) + " |",
             "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_fmt(r.get(c)) for c in cols) + " |" for r in rows]
    notes = [f"- {r['controller']}, {r['speed_kmh']:g} km/h, DR {r['deflection_ratio']:g}: "
             f"{r['message']}" for r in rows if r.get("message")]
    atomic_write(p_md, lambda f: f.write("\n".join(lines + ([""] + notes if notes else [])) + "\n"))
    return [p_csv, p_md]


def plot(rows, out: Path) -> list[Path]:
    """Max gap, peak current and peak voltage against speed, per controller and DR."""
    from maglev.report import new_figure

    labels = [c for c, _ in CONTROLLERS]
    drs = sorted({r["deflection_ratio"] for r in rows})
    styles = ["-", "--", ":", "-."]
    paths = []
    for name, keys in (("compare_airgap.png", [("airgap_max_mm", "max air-gap fluctuation [mm]")]),
                       ("compare_peaks.png", [("current_peak_A", "peak coil current [A]"),
                                              ("voltage_peak_V", "peak coil voltage [V]")])):
        fig = new_figure(figsize=(6 * len(keys), 4.2))
        axes = fig.subplots(1, len(keys), squeeze=False)
        for ax, (key, ylabel) in zip(axes[0], keys):
            for i, lab in enumerate(labels):
                for k, dr in enumerate(drs):
                    pts = sorted((r["speed_kmh"], r[key]) for r in rows
                                 if r["controller"] == lab and r["deflection_ratio"] == dr
                                 and r[key] is not None and r["status"] == "ok")
                    if pts:
                        ax.plot(*zip(*pts), styles[k % len(styles)], color=f"C{i}", marker="o",
                                label=f"{lab}, DR {dr:g}")
            ax.set_xlabel("speed [km/h]")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
        axes[0][0].legend(fontsize=8)
        fig.tight_layout()
        p = out / name
        atomic_write(p, lambda tmp: fig.savefig(tmp, dpi=100, format="png"), mode="path")
        paths.append(p)
    return paths
