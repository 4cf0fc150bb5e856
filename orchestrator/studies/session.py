"""The Dask side of a study: the cluster, the submission of the cases, the interrupts.

The cases run on a dask.distributed cluster: by default a LocalCluster of worker processes
(one thread each, as many as cores, ``--workers``) that :class:`Session` starts and stops;
``--scheduler tcp://HOST:PORT`` submits to a running one, ``client=`` uses the caller's Client
as it is. The FMUs are built once (:meth:`Session.prepare`); a LocalCluster's workers read
them where they are, a remote cluster's workers get their bytes once each
(:class:`orchestrator.studies.workers.ShipFMUs`, a worker plugin that writes them into the
worker's local directory). :meth:`Session.run` submits each case not in the store
(:class:`orchestrator.studies.store.Store`), the longest first, to
:func:`orchestrator.studies.workers.run_case`, writes each as it completes
(``as_completed``) and shows the progress (:class:`orchestrator.progress.CaseBar`).

Faults (docs/faults.md): ``--workers``, ``--scheduler`` and ``--worker-timeout`` are checked
before the cluster starts, and ``OUT/cases`` is created only once it is up, so a refusal
(exit 2) writes nothing; ``--scheduler`` is probed within a bounded time
(:func:`probe_scheduler`). Signals are only recorded (:mod:`maglev.interrupt`) and acted upon
between two polls of the case loop (:data:`POLL_S`) and after each step of the start; the
LocalCluster's workers ignore SIGINT (:mod:`orchestrator.studies.worker_signals`).
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from maglev.errors import ConfigError, SimulationError

from ..progress import CaseBar as Progress
from .plan import project_version
from .store import RESULTS, Store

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
    except (asyncio.TimeoutError, TimeoutError, OSError) as e:
        # distributed's connect gives up with an OSError at the same limit as this wait: the
        # same refused address must say the same thing whichever comes first
        if not _accepts(address):
            raise ConfigError(f"{what}: nothing answers at that address within {timeout:g} s") \
                from None
        if isinstance(e, OSError) and not isinstance(e, TimeoutError):
            raise ConfigError(f"{what}: no Dask scheduler answers ({type(e).__name__}: {e})") \
                from None
        raise ConfigError(f"{what}: the address accepts connections but is not a Dask scheduler "
                          f"(no answer in its protocol within {timeout:g} s)") from None
    except ValueError as e:
        raise ConfigError(f"{what}: not an address ({e}); give tcp://HOST:PORT") from None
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


def _cost(case: dict) -> float:
    """A rough cost of a case (its simulated time) [s], to start the longest first."""
    c = case["config"]
    V = c["train"]["speed_kmh"] / 3.6
    g = c["guideway"]
    length = g["girders"] * g["spans_per_girder"] * g["span_m"]
    lead = g["lead_in_m"] or max(40.0, 4.0 * V)
    cost = (lead + length + g["lead_out_m"] + 25.0 * c["train"]["cars"]) / V
    return cost * (20.0 if case["engine"] == "reference" else 1.0)

