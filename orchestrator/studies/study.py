"""``python -m orchestrator study NAME``: run a parametric study's cases on Dask, per case on disk.

The cases of a study (:mod:`orchestrator.studies.cases`) run on a dask.distributed cluster: by
default a LocalCluster of worker processes (one thread each, as many as cores, ``--workers``)
that the command starts and stops; ``--scheduler tcp://HOST:PORT`` submits to a running one.
Each case is one run of :func:`orchestrator.cosim.run.cosimulate` at its defaults (``--engine
reference``: the monolithic reference). The FMUs are built once by the command; a LocalCluster's
workers read them where they are, a remote cluster's workers get their bytes once each
(:class:`ShipFMUs`, a worker plugin that writes them into the worker's local directory).

Results (``--out DIR``)
-----------------------
``cases/KEY/summary.json``
    One per case, written (to a temporary name, then renamed) as soon as the case finishes.
    KEY is a hash of the resolved configuration, the engine and the project's version
    (:func:`project_version`: the digest of the code on the run path and the dependency
    versions, :mod:`orchestrator.fmu.keys`); the summary carries its KEY and the digest of the
    FMU files' bytes it was computed with. A rerun skips every case on disk whose summary is
    valid and names its KEY and FMUs (:class:`Store`): an interrupted study resumes where it
    stopped, a changed code or FMU, a damaged or copied-in summary is computed again.
``results.csv``
    One row per case of the study: its key, study, series, x value, seed, engine, status,
    message, the metrics and the resolved configuration (``config.TABLE.KEY`` columns);
    rewritten (atomically) after every case.
``aggregate.csv``
    Per study, series, x value and metric: the number of seeds, the mean and the 95 % band
    (2.5 and 97.5 percentiles over the roughness realisations).
``figN.png``, ``report.md``
    :mod:`orchestrator.studies.studyreport`.

A case in which a magnet touches the rail is a result of that case: status ``contact``, with
its metrics up to the contact and the message. A case that could not be computed (an FMU
error, an invalid case) is recorded with status ``failed`` (``error`` for an unexpected
exception) and its message; the study goes on. A failed case is not rerun on resume unless
``--retry-failed``.

Faults (docs/faults.md): every option (``--out``, ``--fmus``, ``--workers``, ``--scheduler``,
``--worker-timeout``) is checked before the cluster starts, and ``OUT/cases`` is created only
once it is up, so a refusal (exit 2) writes nothing; ``--scheduler`` is probed within a bounded
time (:func:`probe_scheduler`). Signals are only recorded (:mod:`maglev.interrupt`) and acted
upon between two polls of the case loop (:data:`POLL_S`) and after each step of the start.
Every file is written by :func:`maglev.report.atomic_write`: a full disk is one line, exit 1,
the cases written kept and no temporary file left.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from maglev import config as mconfig
from maglev.errors import ConfigError, SimulationError

from . import cases as S
from ..progress import CaseBar as Progress

ROOT = Path(__file__).resolve().parents[2]

#: the summary.json keys tabulated in results.csv when a case has them
METRICS = ("airgap_max_mm", "airgap_max_run_mm", "dmf_max", "midspan_deflection_max_mm",
           "energy_balance_residual", "voltage_peak_V", "current_peak_A",
           "heave_accel_peak_m_s2", "ride_awk_rms_max_m_s2", "ride_vdv_max_m_s1_75",
           "ride_sperling_wz_max", "stability_margins", "simulated_time_s", "wall_time_s")


# ----------------------------------------------------------------------------------- cases
def project_version() -> str:
    """The project's version as the case keys see it: the package version and the digest of
    everything in the code that decides a case's numbers (:func:`orchestrator.fmu.keys.code_digest`:
    the physics, the slave scripts, the orchestrator's run path, the dependency versions)."""
    from ..fmu.keys import code_digest
    try:
        from importlib.metadata import version
        v = version("maglev-cosim")
    except Exception:                    # not installed (a source checkout on the path)
        v = "0"
    return f"{v}+{code_digest()[:16]}"


#: the configuration's keys that name a data file, whose bytes decide a case's result
DATA_FILES = (("guideway", "table"), ("guideway", "modes_file"), ("roughness", "file"))


def case_key(cfg: dict, engine: str, version: str) -> str:
    """The hash of a case: resolved configuration, engine, project version and the bytes of
    the data files the configuration names (a girder table, a modes file, a roughness file:
    an edited file is a new case, never a stored one) (16 hex digits)."""
    from ..fmu.keys import file_digest
    files = {f"{t}.{k}": file_digest(cfg[t][k]) for t, k in DATA_FILES if cfg[t].get(k)}
    blob = json.dumps({"config": cfg, "engine": engine, "version": version, "files": files},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _split_sets(sets) -> tuple[list, list]:
    """``--set`` items of the run configuration and those of the ``[study]`` table
    (``study.seeds=N``)."""
    own = [s for s in sets or () if s.strip().startswith("study.")]
    return [s for s in sets or () if s not in own], own


def _study_table(path) -> dict:
    if path is None:
        return {}
    p = Path(path)
    t = mconfig.read_toml(p).get("study", {})
    if not isinstance(t, dict):
        raise ConfigError(f"[study] in {p.name} must be a table: seeds and [study.NAME] tables")
    return t


def load_config(path, sets) -> tuple[dict, dict]:
    """The base configuration (defaults, CONFIG file, ``--set``) and the ``[study.NAME]``
    override tables of the file, as :func:`maglev.config.load` resolves it but for the
    ``[study]`` table, which is this command's (its own keys: :func:`default_seeds`)."""
    from maglev.girder_table import girders_of_config
    sets, own = _split_sets(sets)
    if path is None:
        default_seeds(None, own)            # a bad --set study.KEY is refused here too
        cfg = mconfig.load(None, sets)
        girders_of_config(cfg)
        return cfg, {}
    mconfig.check_config_path(path)
    table = _study_table(path)
    default_seeds(path, own)
    over = {k: v for k, v in table.items() if isinstance(v, dict)}
    cfg = mconfig.load(Path(path), sets, own_tables=("study",))
    girders_of_config(cfg)         # a girder table's bad entry: refused before any case runs
    return cfg, over


def default_seeds(path, sets) -> int:
    """The number of roughness seeds when ``--seeds`` is not given: ``[study] seeds`` of the
    CONFIG file, then ``--set study.seeds=N`` (:data:`maglev.config.STUDY_SCHEMA`, default 4,
    allowed 1..1000; one line naming the key otherwise)."""
    _, own = _split_sets(sets)
    where = f" in {Path(path).name}" if path is not None else ""
    opts = mconfig.study_options(_study_table(path), where=where)
    over = mconfig.parse_set(own).get("study", {})
    if over:
        opts = mconfig.study_options({**opts, **over}, where=" (--set)")
    return opts["seeds"]


def seed_list(base: dict, seeds: int | None) -> list[int]:
    """The roughness seeds of ``seeds`` realisations: ``roughness.seed`` and the next
    ``seeds - 1`` (None or 1: the configured profile alone)."""
    first = base["roughness"]["seed"]
    n = 1 if seeds is None else seeds
    top = mconfig.SCHEMA["roughness"]["seed"][2][1]
    if first + n - 1 > top:
        raise ConfigError(f"--seeds {n} from roughness.seed = {first} reaches seed "
                          f"{first + n - 1}; allowed seeds up to {top}")
    return list(range(first, first + n))


def plan(name: str, base: dict, overrides: dict | None = None, seeds: int | None = None,
         engine: str | None = None, version: str | None = None) -> list[dict]:
    """The cases of study ``name`` on the base configuration ``base``.

    Returns a list of dicts ``{key, study, series, x, seed, engine, config, timeseries}``, one
    per study, series, x value and seed (``seeds`` N: the roughness seeds
    ``roughness.seed`` .. ``roughness.seed + N - 1``, :func:`seed_list`; None or 1: the base
    configuration's seed). The same configuration in two studies has the same key and runs
    once; so does a case without roughness (``roughness.level = "none"``) over the seeds.
    """
    version = version or project_version()
    out = []
    for sname, t in S.resolve(name, overrides):
        eng = engine or t.get("engine", "cosim")
        seeds_of = seed_list(base, seeds)
        try:
            scfg = mconfig.merge(base, S.nested(t["set"]), where=f" (study {sname})")
            for s in t["series"]:
                c1 = mconfig.merge(scfg, S.nested(s.get("set", {})),
                                   where=f" (study {sname}, series {s['label']!r})")
                # a series that sets a girder key a girder table fixes is refused here, before
                # any case runs (a table's line has no uniform span or deflection ratio to vary)
                try:
                    mconfig.check_table_keys(c1["guideway"])
                except ConfigError as e:
                    raise ConfigError(f"study {sname}, series {s['label']!r}: {e}") from None
                # a series may have its own x values (the calibrate study: few speeds per series)
                for x in s.get("x_values", t["x_values"]):
                    c2 = mconfig.merge(c1, S.nested({t["x_key"]: x}), where=f" (study.{sname}.x_values)")
                    for seed in seeds_of:
                        cfg = mconfig.merge(c2, {"roughness": {"seed": seed}})
                        # without roughness the seed changes nothing: one run stands for all
                        kcfg = cfg if cfg["roughness"]["level"] != "none" else \
                            mconfig.merge(c2, {"roughness": {"seed": seeds_of[0]}})
                        out.append({"key": case_key(kcfg, eng, version), "study": sname,
                                    "series": s["label"], "x": x, "seed": seed, "engine": eng,
                                    "config": cfg, "timeseries": list(t.get("timeseries", []))})
        except ConfigError as e:
            if "needs" in t:
                raise ConfigError(f"study {sname} needs {t['needs']}: {e}") from None
            raise
    return out


def _cost(case: dict) -> float:
    """A rough cost of a case (its simulated time) [s], to start the longest first."""
    c = case["config"]
    V = c["train"]["speed_kmh"] / 3.6
    g = c["guideway"]
    length = g["girders"] * g["spans_per_girder"] * g["span_m"]
    lead = g["lead_in_m"] or max(40.0, 4.0 * V)
    cost = (lead + length + g["lead_out_m"] + 25.0 * c["train"]["cars"]) / V
    return cost * (20.0 if case["engine"] == "reference" else 1.0)


# ---------------------------------------------------------------------------- the store
def _atomic_write(path: Path, text: str) -> None:
    # maglev.report's: a temporary name in the folder, renamed; removed if the write fails (a
    # full disk leaves the older file, no 0-byte temporary), an OutputError naming the file
    from maglev.report import atomic_write
    atomic_write(path, lambda fh: fh.write(text))


#: the statuses of a stored case: ``ok`` and ``contact`` (a magnet touched the rail: a
#: physical outcome of the case, with its metrics up to the contact) are results; ``failed``
#: and ``error`` are cases that could not be computed (the study then exits 1)
STATUSES = ("ok", "contact", "failed", "error")
RESULTS = ("ok", "contact")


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
    filled by :meth:`Session.run`). Anything else counts as not on disk: it is computed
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


# ------------------------------------------------------------------------------ progress


# ------------------------------------------------------------------------------- session
#: the BLAS libraries' thread variables, set to 1 in the workers of a LocalCluster started here
BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
#: how long a case loop waits between two looks at a pending interrupt [s]
POLL_S = 0.1
#: the default of ``--worker-timeout``: how long a ``--scheduler`` without workers is waited for [s]
WORKER_TIMEOUT_S = 60.0
#: how long the address of ``--scheduler`` may take to answer as a Dask scheduler [s]
CONNECT_TIMEOUT_S = 10.0


def probe_scheduler(address: str, timeout: float = CONNECT_TIMEOUT_S) -> dict:
    """Ask ``address`` who it is, within ``timeout`` seconds; returns the scheduler's
    identity (``{"type": "Scheduler", "workers": {...}, ...}``).

    distributed's own connect waits without a limit for the handshake of a server that
    accepts the connection but is not a Dask scheduler (an HTTP server, say): this probe
    bounds the whole exchange, so that ``--scheduler`` fails in bounded time.

    Raises
    ------
    ConfigError
        One line naming ``--scheduler``: nothing answers, or what answers is not a scheduler.
    """
    import asyncio

    from distributed.comm import connect

    async def ask():
        comm = await connect(address, timeout=timeout)
        try:
            await comm.write({"op": "identity"})
            return await comm.read()
        finally:
            comm.abort()

    what = f"--scheduler {address}"
    try:
        ident = asyncio.run(asyncio.wait_for(ask(), timeout))
    except (asyncio.TimeoutError, TimeoutError):
        if not _accepts(address):
            raise ConfigError(f"{what}: nothing answers at that address within {timeout:g} s") \
                from None
        raise ConfigError(f"{what}: the address accepts connections but is not a Dask scheduler "
                          f"(no answer in its protocol within {timeout:g} s)") from None
    except ValueError as e:
        raise ConfigError(f"{what}: not an address ({e}); give tcp://HOST:PORT") from None
    except OSError as e:
        raise ConfigError(f"{what}: no Dask scheduler answers ({type(e).__name__}: {e})") from None
    except Exception as e:                   # it answered, with something that is not Dask
        raise ConfigError(f"{what}: the address answers but is not a Dask scheduler "
                          f"({type(e).__name__}: {e})") from None
    if not isinstance(ident, dict) or ident.get("type") != "Scheduler":
        kind = ident.get("type") if isinstance(ident, dict) else type(ident).__name__
        raise ConfigError(f"{what}: the address answers but is not a Dask scheduler "
                          f"(it says it is {kind!r})")
    return ident


def _accepts(address: str) -> bool:
    """Whether a TCP connection to ``address`` opens (within 2 s)."""
    import socket

    from distributed.comm import get_address_host_port
    try:
        with socket.create_connection(get_address_host_port(address), timeout=2):
            return True
    except (OSError, ValueError):
        return False


class Session:
    """A Dask client on a LocalCluster it starts (``workers`` processes, one thread each), on
    the scheduler at ``scheduler`` or the caller's ``client`` (used as it is, never closed
    here), the FMUs known to its workers, and the result store.

    Use as a context manager; :meth:`run` computes the cases not yet on disk. Nothing is
    written before the cluster is up: the store (``OUT/cases``) is created on entering, once
    the workers are there, so that a refused ``--workers`` or ``--scheduler`` leaves no trace.
    Inside a :func:`maglev.interrupt.deferred` block an interrupt is acted upon at once after
    each step of the start and every :data:`POLL_S` while cases run (:class:`Interrupted`).
    """

    def __init__(self, out, *, workers: int | None = None, scheduler: str | None = None,
                 fmus_dir="build/fmus", need_fmus: bool = True, progress: bool = False,
                 retry_failed: bool = False, quiet: bool = False,
                 worker_timeout: float = WORKER_TIMEOUT_S, client=None):
        if workers is not None and not (1 <= workers <= 256):
            raise ConfigError(f"--workers = {workers} is out of range; allowed [1, 256]")
        if scheduler is not None and not str(scheduler).strip():
            raise ConfigError("--scheduler is empty; give the address of a running Dask scheduler "
                              "(tcp://HOST:PORT), or leave it out for a LocalCluster")
        if scheduler is not None and workers is not None:
            raise ConfigError(f"--workers = {workers} sizes the LocalCluster only; leave it out "
                              f"with --scheduler (the scheduler's workers do the work)")
        if client is not None and (scheduler is not None or workers is not None):
            raise ConfigError("client: a Dask Client of yours runs the cases on its cluster; "
                              "leave workers and scheduler out with it")
        if not (0 < worker_timeout <= 3600):
            raise ConfigError(f"--worker-timeout = {worker_timeout:g} s is out of range; "
                              f"allowed (0, 3600] s")
        self.out = Path(out)
        self.store: Store | None = None
        self.workers, self.scheduler = workers, scheduler
        self.worker_timeout = float(worker_timeout)
        self.fmus_dir, self.need_fmus = Path(fmus_dir), need_fmus
        self.progress, self.retry_failed, self.quiet = progress, retry_failed, quiet
        self.version = project_version()
        from ..fmu.keys import code_digest
        self.code = code_digest()        # what the cases are keyed by (and the workers run)
        self.client = self.cluster = None
        self.given_client = client
        self.fmus_ref = None
        self.fmu_files = None            # {name: path} of the FMUs the cases run with
        self._scratch = None             # the LocalCluster's scratch folder (removed by close)
        self._paths = None
        self.n_computed = 0              # cases computed by run(), and the time it took [s]
        self.compute_wall_s = 0.0

    def say(self, msg: str):
        if not self.quiet:
            print(msg, flush=True)

    def prepare(self) -> None:
        """Build the FMUs if they are missing (or check them), before the session starts: a
        command calls it outside its deferred block, so that an interrupt stops a build at
        once, as ``build`` does (each FMU is written whole or not at all)."""
        if self.need_fmus and self._paths is None:
            from ..fmu.build import fmu_paths
            self._paths = fmu_paths(self.fmus_dir)

    def __enter__(self):
        try:
            return self._start()
        except BaseException:
            quiet_close(self)
            raise

    def _start(self):
        import logging

        from distributed import Client, LocalCluster

        from maglev import interrupt
        from maglev.errors import Interrupted, OutputError

        from .workers import HardExit, ScratchTemp, ShipFMUs

        self.prepare()                  # built once, here, if missing (and not yet prepared)
        paths = self._paths
        interrupt.check()
        if self.given_client is not None:
            self.client = self.given_client
            where = f"the given Client of scheduler {self.client.scheduler.address}"
        elif self.scheduler:
            ident = probe_scheduler(self.scheduler)
            interrupt.check()
            try:
                self.client = Client(self.scheduler, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as e:
                raise ConfigError(f"--scheduler {self.scheduler}: no Dask scheduler answers "
                                  f"({type(e).__name__}: {e})") from None
            if not ident.get("workers"):
                self._wait_for_workers()
            where = f"scheduler {self.scheduler}"
        else:
            n = self.workers or os.cpu_count() or 1
            # the workers' scratch space (dask's, and the FMU copies they extract) in one
            # folder that close() removes: a worker that the close ends mid-case leaves its
            # files behind, and dask its dask-scratch-space/ in TMPDIR
            self._scratch = tempfile.mkdtemp(prefix="maglev-study-")
            # The workers ignore SIGINT (a Ctrl-C reaches every process of the terminal's
            # group; this process alone handles it and closes them): the preload
            # orchestrator.studies.worker_signals. This process's handler stays: an interrupt during
            # the start is recorded and acted upon as soon as the cluster is up.
            try:
                self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                            host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                            silence_logs=logging.CRITICAL,
                                            preload=["orchestrator.studies.worker_signals"],
                                            # one BLAS thread in the workers (the matrices
                                            # are small; orchestrator/__main__.py measures it)
                                            env={v: "1" for v in BLAS_ENV},
                                            local_directory=self._scratch,
                                            scheduler_kwargs={"local_directory": self._scratch})
            except Exception:
                shutil.rmtree(self._scratch, ignore_errors=True)
                self._scratch = None
                # a Ctrl-C at the terminal in the first second of a worker's start (before its
                # preload) ends that worker, and the cluster fails to start: an interrupt
                if interrupt.pending():
                    raise Interrupted(interrupt.pending()) from None
                raise
            interrupt.check()
            self.client = Client(self.cluster)
            where = f"LocalCluster of {n} worker process{'es' if n > 1 else ''}"
        interrupt.check()
        self.client.register_plugin(HardExit(), name=HardExit.name)
        if self.cluster is not None:
            self.client.register_plugin(ScratchTemp(), name=ScratchTemp.name)
        if paths is not None:
            self.fmu_files = dict(paths)
            if self.cluster is not None:       # same disk: the workers open the files in place
                self.fmus_ref = {"paths": {k: str(Path(v).resolve()) for k, v in paths.items()}}
            else:                              # maybe elsewhere: the bytes, once per worker
                plugin = ShipFMUs({k: (Path(v).name, Path(v).read_bytes()) for k, v in paths.items()})
                self.client.register_plugin(plugin, name=plugin.name)
                self.fmus_ref = {"digest": plugin.digest}
        interrupt.check()
        try:
            self.store = Store(self.out)
        except OSError as e:
            raise OutputError(f"cannot create {self.out / 'cases'}: {e.strerror or e}") from None
        try:
            services = self.client.scheduler_info().get("services", {})
            link = self.client.dashboard_link if "dashboard" in services else None
        except Exception:
            link = None
        self.say(f"dask: {where}, dashboard {link or 'n/a (the scheduler serves none)'}")
        return self

    def _wait_for_workers(self):
        """Wait up to ``worker_timeout`` for a worker of the scheduler, saying so."""
        from maglev import interrupt

        print(f"note: scheduler {self.scheduler} has no workers; waiting up to "
              f"{self.worker_timeout:g} s for one (--worker-timeout)", file=sys.stderr, flush=True)
        deadline = time.monotonic() + self.worker_timeout
        while not self.client.scheduler_info().get("workers"):
            interrupt.check()
            if time.monotonic() > deadline:
                raise ConfigError(f"--scheduler {self.scheduler}: no worker joined within "
                                  f"{self.worker_timeout:g} s (--worker-timeout); start one with "
                                  f"`dask worker {self.scheduler}`")
            time.sleep(0.25)

    def __exit__(self, *exc):
        if exc[0] is not None:          # an interrupt or a failure: close without log lines
            _quiet_logs()
        self.close()
        return False

    def close(self):
        if self.client is self.given_client:     # the caller's: theirs to close
            self.client = None
        for obj in (self.client, self.cluster):
            if obj is not None:
                try:
                    obj.close(timeout=20)
                except Exception:        # closing after an interrupt: nothing left to save
                    pass
        self.client = self.cluster = None
        if self._scratch is not None:
            shutil.rmtree(self._scratch, ignore_errors=True)
            self._scratch = None

    def fmus_digest(self, case: dict) -> str | None:
        """The digest of the bytes of the FMU files ``case`` runs with (None: it runs none,
        the monolithic reference or in process); stored with its result and checked on
        resume, so that a replaced or mended FMU gives a new result."""
        if case["engine"] != "cosim" or case.get("in_process"):
            return None
        from ..fmu.keys import fmu_digest
        return fmu_digest(self.fmu_files or {}, case["config"]["controller"]["kind"])

    def done(self, case: dict) -> dict | None:
        """The stored result of ``case`` if it can be served (:meth:`Store.get`; with its
        energy time series if the case keeps one), else None: it is computed."""
        s = self.store.get(case["key"])
        if s is None or (self.retry_failed and s.get("status") not in RESULTS):
            return None
        # the energy series comes from the reference (a co-simulation has none to keep)
        if ("energy" in case.get("timeseries", ()) and case["engine"] == "reference"
                and s.get("status") == "ok" and self.store.energy(case["key"]) is None):
            return None
        return s

    def on_disk(self, cases: list[dict]) -> int:
        """How many distinct ``cases`` have a result on disk (0 before the store exists)."""
        if self.store is None:
            return 0
        return sum(self.store.get(k) is not None for k in {c["key"] for c in cases})

    def run(self, cases: list[dict], on_case=None, announce: bool = True) -> dict:
        """Compute the cases not on disk yet (each key once); returns ``{key: summary}`` of
        all ``cases``. ``on_case(summary)`` is called after each case is written;
        ``announce`` prints how many are on disk and how many to compute.

        Raises :class:`~maglev.errors.Interrupted` (inside a deferred block) at the first
        look after a signal: the cases still running are cancelled, those written stay."""
        from distributed import as_completed

        from maglev import interrupt

        from .workers import run_case

        results, todo = {}, {}
        for c in cases:
            self.store.check_place(c["key"])
            self.store.expect[c["key"]] = self.fmus_digest(c)
        for c in cases:
            s = self.done(c)
            if s is not None:
                results[c["key"]] = s
            elif c["key"] not in todo:
                todo[c["key"]] = c
        n_keys = len({c["key"] for c in cases})
        if announce:
            self.say(f"{n_keys} cases: {n_keys - len(todo)} on disk, {len(todo)} to compute")
        if not todo:
            return results
        t0 = time.perf_counter()
        order = sorted(todo.values(), key=_cost, reverse=True)
        futs = {}
        for i, c in enumerate(order):
            # the longest first (priority), so that no long case is left for the end alone
            f = self.client.submit(run_case, c, self.fmus_ref, key=f"case-{c['key']}",
                                   pure=False, priority=len(order) - i, retries=0)
            futs[f] = c
        bar = Progress(len(todo), self.progress)
        ac = as_completed(futs)
        try:
            # The signal handler only records a signal (maglev.interrupt); this loop looks
            # at it between two waits of POLL_S. (A handler that raised here, or logged,
            # could leave the main thread in a Future call while the IO loop waits for a lock
            # the handler holds: a deadlock.)
            watch = _WorkerWatch(self) if self.scheduler else None
            while not ac.is_empty():
                interrupt.check()
                batch = ac.next_batch(block=False)
                if not batch:
                    if watch is not None:
                        watch.check()
                    time.sleep(POLL_S)
                    continue
                for f in batch:
                    c = futs[f]
                    try:
                        r = f.result()
                    except Exception as e:   # the worker died (KilledWorker) or the task could not run
                        r = {"summary": {"status": "error", "message": f"{type(e).__name__}: {e}",
                                         "config": c["config"]}, "energy": None}
                    got = r["summary"].get("code_digest")
                    if got is not None and got != self.code:
                        r = {"summary": {"status": "error", "config": c["config"], "message":
                                         f"the code or libraries the worker ran (digest "
                                         f"{got[:16]}) are not those this case is keyed by "
                                         f"({self.code[:16]}): the worker has another checkout "
                                         f"or other versions installed, or the sources changed "
                                         f"during the study"},
                             "energy": None}
                    s = self.store.put(c, r, self.version)
                    results[c["key"]] = s
                    bar.update(s.get("status") not in RESULTS)
                    if on_case:
                        on_case(s)
        finally:
            bar.close()
            left = [f for f in futs if not f.done()]
            if left:
                _quiet_logs()        # what is cancelled mid-flight is no news to the user
                try:
                    self.client.cancel(left)
                except Exception:
                    pass
        self.n_computed += len(todo)
        self.compute_wall_s += time.perf_counter() - t0
        return results


class WorkersLost(SimulationError):
    """The ``--scheduler`` cluster has had no worker for ``--worker-timeout`` seconds while
    cases were waiting (the study stops midway: exit 1, the cases written stay)."""


class _WorkerWatch:
    """While cases wait on a ``--scheduler`` cluster: a note when its last worker has left,
    :class:`WorkersLost` when none has come back within ``worker_timeout`` (a cluster whose
    workers all left would otherwise be waited for without end or word)."""

    EVERY_S = 1.0                   # how often the scheduler is asked [s]

    def __init__(self, session: Session):
        self.session = session
        self.next = time.monotonic() + self.EVERY_S
        self.gone_since = None

    def check(self) -> None:
        now = time.monotonic()
        if now < self.next:
            return
        self.next = now + self.EVERY_S
        s = self.session
        try:
            n = len(s.client.scheduler_info().get("workers", {}))
        except Exception:           # the scheduler itself is gone: as good as no worker
            n = 0
        if n:
            self.gone_since = None
            return
        if self.gone_since is None:
            self.gone_since = now
            print(f"note: scheduler {s.scheduler} has no workers left; waiting up to "
                  f"{s.worker_timeout:g} s for one (--worker-timeout)", file=sys.stderr, flush=True)
        elif now - self.gone_since > s.worker_timeout:
            raise WorkersLost(f"--scheduler {s.scheduler}: no worker for {s.worker_timeout:g} s "
                              f"(--worker-timeout) while cases were waiting")


def _quiet_logs():
    import logging
    for name in ("distributed", "tornado", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


def quiet_close(session: Session) -> None:
    """Close the session after an interrupt or a refusal without the cluster's log lines."""
    _quiet_logs()
    session.close()


# --------------------------------------------------------------------------------- check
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


# ----------------------------------------------------------------------------------- CLI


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
