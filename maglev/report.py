"""Files a run writes: ``summary.json``, ``timeseries.csv`` and the paper's Fig. 5 as PNG."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .results import RunResult
from .scenario import Scenario


def write_timeseries(res: RunResult, path: Path) -> None:
    cols = res.columns()
    data = np.column_stack([c for _, c in cols]) if len(res.time) else np.zeros((0, len(cols)))
    np.savetxt(path, data, delimiter=",", header=",".join(n for n, _ in cols), comments="", fmt="%.9g")


def write_summary(summary: dict, path: Path) -> None:
    # strict JSON: a value that is not finite is written as null
    path.write_text(json.dumps(_finite(summary), indent=2, default=_json_default, allow_nan=False) + "\n")


def _finite(o):
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, float) and not np.isfinite(o):
        return None
    return o


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def plot_fig5(sc: Scenario, res: RunResult, path: Path, title: str = "") -> None:
    """Fig. 5 of the paper: (a) cabin heave and pitch, (b) gaps of the first car's bogies,
    (c) midspan deflection of the girders, against time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = res.time
    fig, ax = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    ax[0].plot(t, 1e3 * res.heave[:, 0], label="heave z_c [mm]")
    ax0b = ax[0].twinx()
    ax0b.plot(t, 1e3 * res.pitch[:, 0], color="C1", label="pitch [mrad]")
    ax[0].set_ylabel("heave [mm]")
    ax0b.set_ylabel("pitch [mrad]", color="C1")
    ax[0].set_title("(a) cabin of car 1")
    for j in range(3):
        ax[1].plot(t, 1e3 * res.gap[:, j], label=f"bogie {j+1}")
    ax[1].set_ylabel("gap fluctuation [mm]")
    ax[1].set_title("(b) air-gap fluctuation, car 1 (> 0: gap opens)")
    ax[1].legend(loc="upper right", fontsize=8)
    for s in range(res.midspan.shape[1]):
        ax[2].plot(t, 1e3 * res.midspan[:, s], lw=0.8)
    ax[2].invert_yaxis()
    ax[2].set_ylabel("midspan deflection [mm] (down)")
    ax[2].set_title("(c) guideway displacement at the centre of every span")
    ax[2].set_xlabel("time [s]")
    for a in ax:
        a.grid(alpha=0.3)
        # shade the time the first car's front magnet is on the girders
        t_on = (0.0 - sc.x_front0) / sc.V
        t_off = (sc.line.total_length - sc.x_front0) / sc.V
        a.axvspan(t_on, t_off, color="0.9", zorder=0)
    fig.suptitle(title or f"V = {sc.V*3.6:.0f} km/h")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_all(sc: Scenario, res: RunResult, summary: dict, out: Path, title: str = "") -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "summary.json", out / "timeseries.csv", out / "fig5.png"]
    write_summary(summary, paths[0])
    write_timeseries(res, paths[1])
    if len(res.time) > 1:
        plot_fig5(sc, res, paths[2], title)
    else:
        paths.pop()
    return paths
