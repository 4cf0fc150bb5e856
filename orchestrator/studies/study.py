"""A study's orchestration around its cases: what :func:`orchestrator.api.run_study` and
:func:`orchestrator.api.criterion` (and so the commands ``study`` and ``criterion``) call
between planning and the report.

The roles of :mod:`orchestrator.studies`, in the order one study uses them:

* :mod:`.plan`: the configuration, the seeds and the cases with their keys;
* :mod:`.session`: the Dask cluster (a LocalCluster, a scheduler or the caller's Client), each
  case not on disk submitted to :mod:`.workers`, the interrupts;
* :mod:`.store`: the result store on disk (``cases/KEY/summary.json``), ``results.csv`` and
  ``aggregate.csv``;
* :mod:`.report`: the figures, the findings and ``report.md`` (:mod:`.calibration` for
  ``calibrate``; :mod:`.criterion` for the DR criterion).

Here: the ``--fmus`` check (:func:`check_fmus_option`), the session of a command
(:func:`open_session`), the rerun of K cases with the monolithic reference (:func:`check`)
and what an interrupted or failed study says is on disk (:func:`on_disk_note`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from maglev.errors import ConfigError

from .plan import case_key
from .session import WORKER_TIMEOUT_S, Session


def open_session(out, *, workers, scheduler, client, fmus, need_fmus, progress, retry_failed,
                 quiet, worker_timeout) -> Session:
    """The :class:`~orchestrator.studies.session.Session` of a study or a criterion, its
    options checked before anything starts.

    Parameters
    ----------
    out : path
        The study's folder (its store, ``out/cases``, is made once the cluster is up).
    workers, scheduler, client
        The cluster: LocalCluster worker processes in [1, 256], a scheduler's address, or a
        Client of the caller's (at most one of them; none: a LocalCluster, one per core).
    fmus : path
        The folder of the built FMUs, checked here (:func:`check_fmus_option`) when
        ``need_fmus``.
    need_fmus : bool
        Whether a case runs the FMUs (a study of the reference alone needs none).
    progress, retry_failed, quiet : bool
        A progress bar on stderr; failed cases computed again; no lines on stdout.
    worker_timeout : float or None
        How long a scheduler without workers is waited for [s], in (0, 3600]; None:
        :data:`~orchestrator.studies.session.WORKER_TIMEOUT_S`.

    Raises
    ------
    maglev.errors.ConfigError
        An option out of its range, one line naming it.
    """
    if need_fmus:
        check_fmus_option(fmus)
    return Session(out, workers=workers, scheduler=scheduler, client=client, fmus_dir=fmus,
                   need_fmus=need_fmus, progress=progress, retry_failed=retry_failed,
                   quiet=quiet, worker_timeout=WORKER_TIMEOUT_S if worker_timeout is None
                   else worker_timeout)


def on_disk_note(e, session: Session, cases: list[dict], rest: str):
    """``e`` (raised once the store exists) with what stays on disk, for its message:
    ``e.on_disk`` and ``e.n_cases`` (distinct cases on disk, of all), ``e.written`` the
    sentence, ended by ``rest`` (what to do next)."""
    n = len({c["key"] for c in cases})
    e.on_disk, e.n_cases = session.on_disk(cases), n
    e.written = f"{e.on_disk} of {n} cases are on disk in {session.out}; {rest}"
    return e


def check(session: Session, cases: list[dict], results: dict, k: int) -> list[dict]:
    """Rerun ``k`` ok co-simulation cases (evenly spread) with the monolithic reference and
    return, per case, the relative errors of the max gap and the DMF."""
    ok = [c for c in dict((c["key"], c) for c in cases).values()
          if c["engine"] == "cosim" and results.get(c["key"], {}).get("status") == "ok"]
    if not ok or k <= 0:
        return []
    idx = sorted({int(round(i)) for i in np.linspace(0, len(ok) - 1, min(k, len(ok)))})
    picks = [ok[i] for i in idx]
    refs = []
    for c in picks:
        r = dict(c, engine="reference", timeseries=[])
        r["key"] = case_key(c["config"], "reference", session.version)
        refs.append(r)
    ref_results = session.run(refs)
    out = []
    for c, r in zip(picks, refs):
        s, q = results[c["key"]], ref_results[r["key"]]
        row = {"key": c["key"], "reference_key": r["key"], "study": c["study"],
               "series": c["series"], "x": c["x"], "seed": c["seed"],
               "reference_status": q.get("status")}
        for m in ("airgap_max_mm", "dmf_max"):
            a, b = s.get(m), q.get(m)
            row[f"{m}_cosim"], row[f"{m}_reference"] = a, b
            row[f"{m}_rel_error"] = (abs(a - b) / abs(b) if a is not None and b not in (None, 0)
                                     and q.get("status") == "ok" else None)
        out.append(row)
    return out


def check_fmus_option(folder) -> Path:
    """``--fmus`` checked before anything is computed: not empty, and a folder the missing
    FMUs can be built into when they are not all there (the FMUs themselves are checked,
    and built, by :func:`orchestrator.fmu.build.fmu_paths` as the session starts)."""
    from maglev.report import check_output_dir

    from ..fmu.build import stale_fmus

    if folder is None or not str(folder).strip():
        raise ConfigError("--fmus is empty; give the folder of the built FMUs")
    p = Path(folder)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"--fmus {str(p)!r} is not a folder (it is a file or a device)")
    if stale_fmus(p):
        check_output_dir(p, option="--fmus")
    return p
