"""Files a run writes: ``summary.json``, ``timeseries.csv``, the paper's Fig. 5 as PNG and, for a
line from a girder table, ``line.png`` (max gap and DMF of every girder along the line).

Every file is written by :func:`atomic_write`: to a temporary name in the same folder, then
renamed, so that no file is ever half-written (an interrupt or a full disk leaves the old file
or none). :func:`check_output_dir` and :func:`check_output_file` validate an output location
before any computing, so that a run's results are never lost to an unwritable ``--out``.
:func:`write_all` writes the whole set of a run and removes a file of the set that an older
run left in the folder and this run does not write (a ``fig5.png`` beside a newer summary).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from . import interrupt
from .errors import OutputError
from .results import RunResult
from .scenario import Scenario

#: The files of a run's result set, in :func:`write_all`'s order (summary last: it is written
#: once the others are in place).
RESULT_FILES = ("timeseries.csv", "fig5.png", "line.png", "summary.json")


def atomic_write(path, write, *, mode: str = "w") -> Path:
    """Write a file through a temporary file in its folder and an atomic rename.

    Parameters
    ----------
    path : str or Path
        The file to write; its folder must exist.
    write : callable
        ``write(fh)`` writes the content to the open file object ``fh``, or, with
        ``mode="path"``, ``write(tmp_path)`` writes a file at ``tmp_path`` itself (for
        writers that take a file name, such as matplotlib's or a zip writer).
    mode : str
        ``"w"`` (text), ``"wb"`` (binary) or ``"path"``.

    Raises
    ------
    OutputError
        The file cannot be written (the message names it and the system's reason).
    """
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    except OSError as e:
        raise OutputError(f"cannot write {path}: {e.strerror or e}") from None
    tmp = Path(tmp)
    try:
        if mode == "path":
            os.close(fd)
            write(tmp)
        else:
            with os.fdopen(fd, mode, **({"encoding": "utf-8"} if "b" not in mode else {})) as fh:
                write(fh)
        os.chmod(tmp, 0o644)            # mkstemp makes it private; results are ordinary files
        os.replace(tmp, path)
    except OSError as e:
        raise OutputError(f"cannot write {path}: {e.strerror or e}") from None
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
    return path


def _nearest_existing(p: Path) -> Path:
    q = p
    while not q.exists() and q != q.parent:
        q = q.parent
    return q


def _probe_writable(folder: Path, what: str) -> None:
    try:
        fd, tmp = tempfile.mkstemp(prefix=".maglev-probe.", dir=folder)
    except OSError as e:
        raise OutputError(f"{what}: cannot write in {folder} ({e.strerror or e})") from None
    os.close(fd)
    os.unlink(tmp)


def check_output_dir(path, option: str = "--out") -> Path:
    """Validate an output folder before any computing; return it as a Path (not created).

    The folder may exist (then it must be a folder that can be written) or not (then its
    nearest existing ancestor must be a folder that can be written, and no part of the path
    a file). Writability is probed by creating and removing a file, which also holds for root
    and for read-only file systems.

    Raises
    ------
    OutputError
        One line naming ``option``, the path and why it cannot be used.
    """
    if path is None or str(path).strip() == "":
        raise OutputError(f"{option} is empty; give a folder, e.g. {option} results/run")
    p = Path(path)
    what = f"{option} {str(p)!r}"
    if p.exists():
        if not p.is_dir():
            raise OutputError(f"{what} is not a folder (it is a file or a device)")
        _probe_writable(p, what)
        return p
    base = _nearest_existing(p)
    if not base.is_dir():
        raise OutputError(f"{what}: {base} is a file, not a folder")
    _probe_writable(base, what)
    return p


def check_output_file(path, option: str = "--out", suffix: str | None = None) -> Path:
    """Validate an output file's location before any computing (see :func:`check_output_dir`).

    The path must not be an existing folder or device, must end in ``suffix`` when given, and
    its folder must exist or be creatable, and be writable.
    """
    if path is None or str(path).strip() == "":
        raise OutputError(f"{option} is empty; give a file name")
    p = Path(path)
    what = f"{option} {str(p)!r}"
    if suffix is not None and p.suffix.lower() != suffix:
        raise OutputError(f"{what} must end in {suffix}")
    if p.exists() and not p.is_file():
        raise OutputError(f"{what} is not a regular file (a folder or a device)")
    check_output_dir(p.parent, option=f"{option} folder")
    return p


def write_timeseries(res: RunResult, path: Path) -> None:
    cols = res.columns()
    data = np.column_stack([c for _, c in cols]) if len(res.time) else np.zeros((0, len(cols)))
    atomic_write(path, lambda fh: np.savetxt(fh, data, delimiter=",",
                                             header=",".join(n for n, _ in cols), comments="",
                                             fmt="%.9g"))


def summary_json(summary: dict) -> str:
    """The text of a ``summary.json``: strict JSON (a value that is not finite is written as
    null, numpy numbers and arrays as numbers and lists), indented, with a final newline."""
    return json.dumps(_finite(summary), indent=2, default=json_default, allow_nan=False) + "\n"


def write_summary(summary: dict, path: Path) -> None:
    text = summary_json(summary)
    atomic_write(path, lambda fh: fh.write(text))


def _finite(o):
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, float) and not np.isfinite(o):
        return None
    return o


def json_default(o):
    """JSON for numpy scalars and arrays (``json.dump(..., default=json_default)``)."""
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def new_figure(**kw):
    """A matplotlib ``Figure`` with its own Agg canvas (``kw``: ``Figure``'s, e.g.
    ``figsize``): the object API, so drawing a figure neither imports pyplot nor changes
    matplotlib's global backend (library code changes no global state of its caller)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kw)
    FigureCanvasAgg(fig)
    return fig


def prepare_figures() -> None:
    """Import matplotlib's ``Figure`` and Agg canvas and draw a small figure with the text,
    a log axis and a PNG of :func:`plot_fig5` into memory, so that matplotlib's imports, font
    look-ups and mathtext parser are done when the run's figure is drawn (``run`` calls it
    while the FMUs step in a child process: about 0.5 s of a fresh run off its critical
    path). Draws nothing anyone sees and changes no global state but those caches."""
    import io

    fig = new_figure(figsize=(2, 2))
    ax = fig.subplots(2, 1, sharex=True)
    ax[0].plot([0.0, 1.0], [0.0, 1.0], label="a")
    ax[0].twinx().set_ylabel("b", color="C1")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[0].set_title("(a)")
    ax[1].semilogy([0.5, 1.0], [1.0, 10.0], ".", ms=2)
    ax[1].axvspan(0.2, 0.4, color="0.9", zorder=0)
    ax[1].set_xlabel("time [s]")
    fig.suptitle("V")
    fig.savefig(io.BytesIO(), dpi=20, format="png")


def plot_fig5(sc: Scenario, res: RunResult, path: Path, title: str = "") -> None:
    """Fig. 5 of the paper (:func:`fig5`) written to ``path`` as a PNG."""
    fig = fig5(sc, res, title)
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"), mode="path")


def fig5(sc: Scenario, res: RunResult, title: str = ""):
    """Fig. 5 of the paper: (a) cabin heave and pitch, (b) gaps of the first car's bogies,
    (c) midspan deflection of the girders, against time; (d) the communication step of a
    variable-step co-simulation (``res.info["variable_step"]``); a matplotlib ``Figure``
    (:func:`new_figure`: no pyplot, the caller's backend untouched)."""
    t = res.time
    steps = bool(res.info.get("variable_step")) and len(t) > 1
    fig = new_figure(figsize=(8, 11 if steps else 9))
    ax = fig.subplots(4 if steps else 3, 1, sharex=True)
    ax[0].plot(t, 1e3 * res.heave[:, 0], label="heave z_c [mm]")
    ax0b = ax[0].twinx()
    ax0b.plot(t, 1e3 * res.pitch[:, 0], color="C1", label="pitch [mrad]")
    ax[0].set_ylabel("heave [mm]")
    ax0b.set_ylabel("pitch [mrad]", color="C1")
    ax[0].set_title("(a) cabin of car 1")
    for j in range(3):
        ax[1].plot(t, 1e3 * res.airgap[:, j], label=f"bogie {j+1}")
    ax[1].set_ylabel("gap fluctuation [mm]")
    ax[1].set_title("(b) air-gap fluctuation, car 1 (> 0: gap opens)")
    ax[1].legend(loc="upper right", fontsize=8)
    for s in range(res.midspan.shape[1]):
        ax[2].plot(t, 1e3 * res.midspan[:, s], lw=0.8)
    ax[2].invert_yaxis()
    ax[2].set_ylabel("midspan deflection [mm] (down)")
    ax[2].set_title("(c) guideway displacement at the centre of every span")
    ax[-1].set_xlabel("time [s]")
    if steps:
        # a variable-step co-simulation: each communication step at its end time
        ax[3].semilogy(t[1:], 1e3 * np.diff(t), ".", ms=2)
        ax[3].set_ylabel("step [ms]")
        ax[3].set_title("(d) communication step (error-controlled)")
    for a in ax:
        a.grid(alpha=0.3)
        # shade the time the first car's front magnet is on the girders
        t_on = (0.0 - sc.x_front0) / sc.V
        t_off = (sc.line.total_length - sc.x_front0) / sc.V
        a.axvspan(t_on, t_off, color="0.9", zorder=0)
    fig.suptitle(title or f"V = {sc.V*3.6:.0f} km/h")
    # fixed margins [in] where tight_layout would measure every label first (a third of the
    # figure's time; it gave 0.93 / 0.79 in at the sides, 0.58 / 0.68 in below and above, on
    # the baseline); room for tick labels of seven characters beside the axis labels
    w, hgt = fig.get_size_inches()
    fig.subplots_adjust(left=0.95 / w, right=1.0 - 0.8 / w, bottom=0.6 / hgt,
                        top=1.0 - 0.7 / hgt, hspace=0.2)
    return fig


def plot_line(sc: Scenario, summary: dict, path: Path, title: str = "") -> None:
    """Max gap fluctuation and DMF of every girder against its position along the line
    (``airgap_max_per_girder_mm`` and ``dmf`` of ``summary``; a girder the train has not
    left is not drawn), the girders' spans as bands below."""
    line = sc.line
    mid = 0.5 * (line.starts[:-1] + line.starts[1:])
    fig = new_figure(figsize=(10, 6))
    ax = fig.subplots(3, 1, sharex=True, gridspec_kw={"height_ratios": [3, 3, 1]})
    gap = np.array([np.nan if v is None else v for v in summary.get("airgap_max_per_girder_mm")
                    or [None] * line.n_girders], dtype=float)
    ax[0].plot(mid, gap, ".-", ms=3, lw=0.6)
    ax[0].set_ylabel("max gap fluctuation [mm]")
    ax[0].set_title("(a) largest |gap fluctuation| of the magnets over each girder")
    d = summary.get("dmf")
    if d:
        ax[1].plot(mid, np.array([np.nan if v is None else v for v in d], dtype=float), ".-",
                   ms=3, lw=0.6, color="C1")
    ax[1].set_ylabel("DMF")
    ax[1].set_title("(b) dynamic magnification factor of each girder (its largest span's)")
    span = line.lengths / line.spans_of
    kinds = sorted({(float(a), int(b)) for a, b in zip(span, line.spans_of)})
    for g in range(line.n_girders):
        c = f"C{kinds.index((float(span[g]), int(line.spans_of[g]))) % 10}"
        ax[2].axvspan(line.starts[g], line.starts[g + 1], ymin=0.2, ymax=0.8, color=c,
                      alpha=0.7, lw=0)
    from matplotlib.patches import Patch
    ax[2].legend(handles=[Patch(color=f"C{i % 10}", label=f"{n} x {L:g} m")
                          for i, (L, n) in enumerate(kinds)], loc="center left", fontsize=7,
                 bbox_to_anchor=(1.005, 0.5), frameon=False, title="spans", title_fontsize=7)
    ax[2].set_yticks([])
    ax[2].set_ylabel("girders")
    ax[2].set_xlabel("x along the line [m]")
    for a in ax[:2]:
        a.grid(alpha=0.3)
    fig.suptitle(title or f"{line.n_girders} girders, {line.total_length / 1e3:.3g} km, "
                 f"V = {sc.V * 3.6:.0f} km/h")
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"), mode="path")


def write_all(sc: Scenario, res: RunResult, summary: dict, out: Path, title: str = "") -> list[Path]:
    """Write the result set of a run into ``out`` (created); returns the files written.

    Each file is written atomically, ``summary.json`` last (an older one is removed first); a file of :data:`RESULT_FILES`
    that this run does not write (``fig5.png`` of a run with fewer than two samples) is
    removed, so the folder never mixes two runs. Signals are deferred meanwhile
    (:mod:`maglev.interrupt`), so an interrupt cannot split the set.
    """
    out = Path(out)
    with interrupt.deferred():
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputError(f"cannot create the folder {out}: {e.strerror or e}") from None
        # the old summary goes first: a set without summary.json is no result, so a process
        # killed between two renames (SIGKILL, power) never leaves a summary beside foreign files
        with contextlib.suppress(FileNotFoundError):
            (out / "summary.json").unlink()
        paths = [out / "timeseries.csv"]
        res.info.setdefault("spans_of", sc.line.spans_of.tolist())    # the midspans' names
        write_timeseries(res, paths[0])
        fig = out / "fig5.png"
        if len(res.time) > 1:
            plot_fig5(sc, res, fig, title)
            paths.append(fig)
        else:
            with contextlib.suppress(FileNotFoundError):
                fig.unlink()
        lp = out / "line.png"
        if sc.girders is not None and res.time.size:
            plot_line(sc, summary, lp)
            paths.append(lp)
        else:
            with contextlib.suppress(FileNotFoundError):
                lp.unlink()
        write_summary(summary, out / "summary.json")
        paths.insert(0, out / "summary.json")
    return paths
