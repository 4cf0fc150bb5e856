"""What runs on a study's Dask workers: one case, and the worker plugins.

:func:`run_case` runs one case of :mod:`orchestrator.studies.plan` (a co-simulation at the defaults
of :func:`orchestrator.cosim.run.cosimulate`, or the monolithic reference) and never raises for a
case that fails. :class:`ShipFMUs` writes the FMUs' bytes once into a worker's local
directory (for a cluster whose workers may be on another machine); :class:`HardExit` ends a
worker process with ``os._exit`` (pythonfmu 0.7 corrupts the heap at interpreter teardown).
Kept apart from :mod:`orchestrator.studies.session` so that the command line does not import
dask.distributed for the other commands.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from distributed.diagnostics.plugin import WorkerPlugin

from maglev.errors import GapClosedError, GapOpenedError, MaglevError

from ..fmu.keys import code_digest, note_patch

#: the sample period of the energy time series a case keeps (Fig. 12) [s]
ENERGY_SAMPLE_S = 0.01

_SHIPPED: dict[str, dict] = {}       # digest -> {name: Path}, in a worker process


def _hard_exit():
    # pythonfmu 0.7 corrupts the heap at interpreter teardown (see orchestrator/__main__.py):
    # a worker that loaded FMUs leaves without it, once the nanny has closed it
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


class HardExit(WorkerPlugin):
    """Worker plugin: the worker process ends with ``os._exit`` at exit (``atexit``, after
    the worker has closed), not through the interpreter's teardown."""

    name = "maglev-hard-exit"

    def setup(self, worker):
        if not getattr(sys, "_maglev_hard_exit", False):
            atexit.register(_hard_exit)
            sys._maglev_hard_exit = True


class ScratchTemp(WorkerPlugin):
    """Worker plugin for the workers of the command's own LocalCluster: this process's
    temporary files (the extracted FMU copies) go into the worker's local directory, which
    is in the scratch folder the command removes once the cluster is closed, so that a
    worker ended mid-case leaves nothing in TMPDIR."""

    name = "maglev-scratch-temp"

    def setup(self, worker):
        d = Path(worker.local_directory) / "tmp"
        d.mkdir(parents=True, exist_ok=True)
        tempfile.tempdir = str(d)


class ShipFMUs(WorkerPlugin):
    """Worker plugin: the FMU files' bytes, written once into each worker's local directory.

    Parameters
    ----------
    blobs : dict
        ``{name: (file name, bytes)}`` for ``vehicle``, ``guideway``, ``controller``.
    """

    def __init__(self, blobs: dict):
        self.blobs = blobs
        h = hashlib.sha256()
        for name in sorted(blobs):
            h.update(name.encode())
            h.update(blobs[name][1])
        self.digest = h.hexdigest()[:16]
        self.name = f"maglev-fmus-{self.digest}"

    def setup(self, worker):
        d = Path(worker.local_directory) / f"maglev-fmus-{self.digest}"
        d.mkdir(parents=True, exist_ok=True)
        paths = {}
        for name, (fname, data) in self.blobs.items():
            p = d / fname
            if not (p.is_file() and p.stat().st_size == len(data)):
                tmp = p.with_suffix(".tmp")
                tmp.write_bytes(data)
                tmp.replace(p)
            paths[name] = p
        _SHIPPED[self.digest] = paths


def _worker_fmus(ref: dict) -> dict:
    if "paths" in ref:
        return {k: Path(v) for k, v in ref["paths"].items()}
    try:
        return _SHIPPED[ref["digest"]]
    except KeyError:
        raise RuntimeError("the FMUs were not shipped to this worker (plugin missing)") from None


def _patched(patch: dict):
    """Set module constants ``{"maglev.MODULE.NAME": value}`` in this process; returns the
    undo function. A calibration candidate (:mod:`orchestrator.studies.calibration`) is a set of
    such constants, run in process (the FMUs carry their own copy of ``maglev``)."""
    import importlib
    old = []
    try:
        for dotted, value in patch.items():
            mod_name, _, attr = dotted.rpartition(".")
            if not mod_name.startswith("maglev."):
                raise ValueError(f"patch {dotted!r}: only maglev.* constants can be set")
            mod = importlib.import_module(mod_name)
            if not hasattr(mod, attr):
                raise ValueError(f"patch {dotted!r}: {mod_name} has no {attr}")
            cur = getattr(mod, attr)
            # the keys of what this process caches (the loop pilot's) see the patch
            note_patch(dotted, cur)
            old.append((mod, attr, cur))
            setattr(mod, attr, type(cur)(value) if isinstance(cur, tuple) else value)
    except BaseException:
        for mod, attr, v in reversed(old):
            setattr(mod, attr, v)
        raise

    def undo():
        for mod, attr, v in reversed(old):
            setattr(mod, attr, v)
    return undo


def run_case(case: dict, fmus_ref: dict | None) -> dict:
    """Run one case (on a worker); returns ``{"summary": dict, "energy": array or None}``.

    Never raises for a case that fails. A run that ends because a magnet touched the rail
    (a :class:`~maglev.errors.GapClosedError`) is a result of the case: ``status``
    ``contact``, with the metrics up to the contact and the ``message``; one whose gap opened
    beyond twice the nominal gap (:class:`~maglev.errors.GapOpenedError`) too, ``opened``.
    Otherwise a case that
    could not be computed has ``status`` ``failed`` (a :class:`~maglev.errors.MaglevError`:
    the run stopped, or the case is invalid) or ``error`` (anything else) and the ``message``. A case with ``patch`` (module constants,
    see :func:`_patched`) runs with them set, in process (``in_process``: the plain-Python
    components, which see the constants, instead of the FMUs, which do not), and restores
    them afterwards.
    """
    from maglev import scenario
    from maglev.metrics import summarize

    wall0 = time.perf_counter()
    energy = None
    undo = None
    try:
        undo = _patched(case.get("patch") or {})
        sc = scenario.build(case["config"])
        if case["engine"] == "reference":
            from maglev.reference import solve_reference
            res = solve_reference(sc)
            summary = summarize(sc, res, time.perf_counter() - wall0)
            summary["method"] = "monolithic"
        else:
            from ..cosim.run import cosimulate, cosim_summary
            t0 = time.perf_counter()
            in_process = bool(case.get("in_process"))
            # the FMUs in a supervised child: one that crashes or hangs fails this case
            # (its message, its samples), not the worker
            res, m, _ = cosimulate(sc, fmus=None if in_process else _worker_fmus(fmus_ref),
                                   in_process=in_process, isolate=not in_process)
            summary = cosim_summary(sc, res, m, time.perf_counter() - wall0,
                                    time.perf_counter() - t0)
        if summary.get("status") == "failed":
            err = res.info.get("error")
            if isinstance(err, GapClosedError):
                summary["status"] = "contact"
            elif isinstance(err, GapOpenedError):
                summary["status"] = "opened"
        if "energy" in case.get("timeseries", ()) and res.energy is not None and len(res.time):
            every = max(1, int(round(ENERGY_SAMPLE_S / max(res.time[1] - res.time[0], 1e-12)))) \
                if len(res.time) > 1 else 1
            energy = np.column_stack([res.time, res.energy])[::every]
    except MaglevError as e:
        summary = {"status": "failed", "message": str(e), "config": case["config"]}
    except Exception as e:           # an unexpected error is recorded, not raised: the study goes on
        summary = {"status": "error", "message": f"{type(e).__name__}: {e}",
                   "config": case["config"]}
    finally:
        if undo is not None:
            undo()
    if case.get("patch"):
        summary["patch"] = dict(case["patch"])
    if summary.get("status") != "ok" and not summary.get("message"):
        summary["message"] = "failed"
    summary["wall_time_s"] = time.perf_counter() - wall0
    # what this worker ran: the command checks it against its own (a worker of a running
    # cluster may have another checkout or other libraries installed)
    summary["code_digest"] = code_digest()
    return {"summary": summary, "energy": energy}
