"""The result store on disk: one summary per case, the CSV tables and the aggregate over seeds.

Results (``--out DIR``)
-----------------------
``cases/KEY/summary.json``
    One per case, written (to a temporary name, then renamed) as soon as the case finishes.
    KEY is the case's key (:func:`orchestrator.studies.plan.case_key`); the summary carries
    its KEY and the digest of the FMU files' bytes it was computed with. A rerun skips every
    case on disk whose summary is valid and names its KEY and FMUs (:class:`Store`): an
    interrupted study resumes where it stopped, a changed code or FMU, a damaged or copied-in
    summary is computed again.
``cases/KEY/energy.csv``
    The bogie energy time series of a case that keeps one (Fig. 12).
``results.csv``
    One row per case of the study (:func:`rows_of`): its key, study, series, x value, seed,
    engine, status, message, the metrics and the resolved configuration
    (``config.TABLE.KEY`` columns); rewritten (atomically) after every case.
``aggregate.csv``
    Per study, series, x value and metric (:func:`aggregate`): the number of seeds, the mean
    and the 95 % band (2.5 and 97.5 percentiles over the roughness realisations).

A case in which a magnet touches the rail is a result of that case: status ``contact``, with
its metrics up to the contact and the message; so is one in which a magnet's gap opens
beyond twice the nominal gap (the linearised magnet's limit): status ``opened``. A case that could not be computed (an FMU
error, an invalid case) is recorded with status ``failed`` (``error`` for an unexpected
exception) and its message (:data:`STATUSES`); a failed case is not served on resume when
``--retry-failed`` is given (:meth:`orchestrator.studies.session.Session.done`).

Every file is written by :func:`maglev.report.atomic_write`: a full disk is one line, exit 1,
the cases written kept and no temporary file left. Nothing here imports Dask.
"""

from __future__ import annotations

import csv
import io
import json
import math
import warnings
from pathlib import Path

import numpy as np

from maglev.errors import ConfigError

#: the summary.json keys tabulated in results.csv when a case has them
METRICS = ("airgap_max_mm", "airgap_max_run_mm", "dmf_max", "midspan_deflection_max_mm",
           "energy_balance_residual", "voltage_peak_V", "current_peak_A",
           "heave_accel_peak_m_s2", "ride_awk_rms_max_m_s2", "ride_vdv_max_m_s1_75",
           "ride_sperling_wz_max", "stability_margins", "simulated_time_s", "wall_time_s")


def _atomic_write(path: Path, text: str) -> None:
    # maglev.report's: a temporary name in the folder, renamed; removed if the write fails (a
    # full disk leaves the older file, no 0-byte temporary), an OutputError naming the file
    from maglev.report import atomic_write
    atomic_write(path, lambda fh: fh.write(text))


#: the statuses of a stored case: ``ok``, ``contact`` (a magnet touched the rail) and
#: ``opened`` (a magnet's gap opened beyond twice the nominal gap, where the linearised model
#: ends) are results: physical outcomes of the case, with its metrics up to that moment;
#: ``failed`` and ``error`` are cases that could not be computed (the study then exits 1)
STATUSES = ("ok", "contact", "opened", "failed", "error")
RESULTS = ("ok", "contact", "opened")
#: the results in which the gap reached a limit of the model (the figures mark them)
GAP_LIMITS = ("contact", "opened")


def _valid_summary(s, key: str) -> bool:
    """Whether ``s`` (a parsed summary.json) can be served as case ``key``'s: a JSON object
    that names this case, a known status and message, every metric of :data:`METRICS` it has
    a number or null, and all of them if it is ok (stability_margins: any JSON)."""
    if not isinstance(s, dict) or s.get("key") != key or s.get("status") not in STATUSES:
        return False
    if not isinstance(s.get("message", ""), str):
        return False
    for m in METRICS:
        if m == "stability_margins":
            continue
        v = s.get(m)
        if v is not None and not (isinstance(v, (int, float)) and not isinstance(v, bool)
                                  and math.isfinite(v)):
            return False
    return s["status"] != "ok" or all(m in s for m in METRICS)


class Store:
    """The results folder: one ``cases/KEY/summary.json`` per finished case.

    A stored case is served (:meth:`get`) only if it is this case's own result: a valid
    summary (:func:`_valid_summary`: a damaged file, or one copied in from another case, is
    not) computed with the FMU files' bytes expected for it (``expect``: KEY -> the
    :func:`orchestrator.fmu.keys.fmu_digest` of the files the case runs with, None for none,
    filled by
    :meth:`orchestrator.studies.session.Session.run`). Anything else counts as not on disk: it is computed
    again and replaced.
    """

    def __init__(self, out):
        self.out = Path(out)
        self.cases = self.out / "cases"
        self.cases.mkdir(parents=True, exist_ok=True)
        self.expect: dict[str, str | None] = {}

    def get(self, key: str) -> dict | None:
        p = self.cases / key / "summary.json"
        if not p.is_file():
            return None
        try:        # invalid UTF-8 is a ValueError too
            s = json.loads(p.read_bytes().decode("utf-8"))
        except (OSError, ValueError):       # unreadable: compute it again
            return None
        if not _valid_summary(s, key):
            return None
        if key in self.expect and s.get("fmus_digest") != self.expect[key]:
            return None                     # computed with other FMU files
        return s

    def check_place(self, key: str) -> None:
        """Refuse (exit 2, before computing) a case whose folder or files are in the way of
        its result: ``cases/KEY`` not a folder, ``summary.json`` or ``energy.csv`` not a
        file. They are the user's to remove: this command replaces files, never folders."""
        d = self.cases / key
        places = [(d, d.exists() and not d.is_dir(), "a folder")]
        places += [(p, p.exists() and not p.is_file(), "a file")
                   for p in (d / "summary.json", d / "energy.csv")]
        for p, wrong, what in places:
            if wrong:
                raise ConfigError(f"--out: {p} is in the way of a case's result (it must be "
                                  f"{what}); remove it, or choose another --out")

    def put(self, case: dict, result: dict, version: str) -> dict:
        from maglev.report import summary_json
        summary = dict(result["summary"])
        summary.update(key=case["key"], engine=case["engine"], project_version=version,
                       fmus_digest=self.expect.get(case["key"]))
        d = self.cases / case["key"]
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            from maglev.errors import OutputError
            raise OutputError(f"cannot create {d}: {e.strerror or e}") from None
        if result.get("energy") is not None:
            buf = io.StringIO()
            np.savetxt(buf, result["energy"], delimiter=",", fmt="%.9g", comments="",
                       header="time_s,E_K_J,E_S_J,E_C_J,E_M_J,E_D_J")
            _atomic_write(d / "energy.csv", buf.getvalue())
        _atomic_write(d / "summary.json", summary_json(summary))
        return summary

    def energy(self, key: str):
        """The case's energy time series (N, 6), or None if it has none or it is damaged."""
        p = self.cases / key / "energy.csv"
        if not p.is_file():
            return None
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")         # an empty file: numpy warns, then None
                a = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
        except (OSError, ValueError):
            return None
        return a if a.shape[1:] == (6,) and len(a) and np.isfinite(a).all() else None


def _flat(d: dict, prefix: str) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and k != "parameters":
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = json.dumps(v) if isinstance(v, (dict, list)) else v
    return out


def rows_of(cases: list[dict], store: Store) -> list[dict]:
    """The results.csv rows of the finished ``cases`` (those on disk)."""
    rows = []
    for c in cases:
        s = store.get(c["key"])
        if s is None:
            continue
        row = {"key": c["key"], "study": c["study"], "series": c["series"], "x": c["x"],
               "seed": c["seed"], "engine": c["engine"], "status": s.get("status"),
               "message": s.get("message", "")}
        for m in METRICS:
            if m in s:
                v = s[m]
                row[m] = json.dumps(v) if isinstance(v, (dict, list)) else v
        row.update(_flat(c["config"], "config."))
        rows.append(row)
    return rows


def write_csv(path: Path, rows: list[dict]) -> None:
    """Rows to CSV, atomically; the columns in first-seen order."""
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    _atomic_write(path, buf.getvalue())


#: the metrics aggregate.csv always has (a study's own ``metrics`` are added)
AGGREGATED = ("airgap_max_mm", "dmf_max", "energy_balance_residual", "ride_awk_rms_max_m_s2",
              "ride_vdv_max_m_s1_75", "ride_sperling_wz_max")


def aggregate(rows: list[dict], metrics=AGGREGATED) -> list[dict]:
    """Per (study, series, x, metric): seeds run, ok, the mean and the 95 % band (2.5 and
    97.5 percentiles, linear interpolation) over the ok cases' values."""
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["study"], r["series"], r["x"]), []).append(r)
    out = []
    for (study, series, x), rs in groups.items():
        for m in metrics:
            vals = [float(r[m]) for r in rs if r.get("status") == "ok" and r.get(m) not in (None, "")]
            if not vals and all(r.get(m) in (None, "") for r in rs):
                continue            # a metric these cases do not have (no DMF on rigid track)
            a = np.array(vals)
            out.append({"study": study, "series": series, "x": x, "metric": m, "n": len(rs),
                        "n_ok": len(vals),
                        "mean": float(a.mean()) if len(a) else None,
                        "band_lo": float(np.percentile(a, 2.5)) if len(a) else None,
                        "band_hi": float(np.percentile(a, 97.5)) if len(a) else None})
    return out
