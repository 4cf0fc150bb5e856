"""FMU calls in a forked child process that the command's process supervises.

An FMU is foreign code inside the process that loads it: a controller FMU whose step calls
``abort()``, dereferences NULL or calls ``_exit`` ends that process with it (nothing on stderr,
nothing written), and one that sleeps or loops holds it (a busy loop in pythonfmu's embedded
Python ignores SIGINT and SIGTERM, which :mod:`maglev.interrupt` only records while an FMU's
call runs). :func:`call` therefore runs a function that loads and steps FMUs in a child forked
for it, while the parent only supervises:

- the child's FMU instances write, at the entry of every FMI call, a marker (instance,
  function, simulated time: :data:`orchestrator.cosim.instances.MARK`) into memory shared with the
  parent, and the run's recorder keeps its samples in files the parent can read
  (:class:`SharedRecorder`);
- the parent waits for the child and reads the marker every :data:`POLL_S`: a marker that stays
  inside one FMU call for longer than ``timeout_s`` is a hung FMU, and the child is killed
  (SIGKILL);
- a SIGINT or SIGTERM that the parent records is forwarded to the child, which stops at its
  next safe point and returns its result as a run does; a child still inside the same FMU call
  ``grace_s`` later is killed;
- the child hands back its value (or its exception) pickled in a file and leaves with
  ``os._exit`` (never through the interpreter's teardown, which pythonfmu 0.7 can corrupt);
- with ``on_message`` (a run's ``step_finished`` callback, which must run in the caller's
  process) the child can :func:`ask` the parent: it writes a message into a pipe and waits
  for the answer, which the parent computes between two looks at the marker (the child
  marks itself outside any FMU call while it waits, so the caller's time is no FMU's).

A child that dies, is killed or ends without a value raises :class:`Crash`, whose message names
the instance, its FMU file, the FMI function, the simulated time and what happened (the signal,
the exit code or the time limit), with ``partial``: the run's samples up to then (a
:class:`~maglev.results.RunResult`) when the child was recording one.

Cost (measured, ``docs/faults.md``): a fork per call (tens of ms with the project's modules
loaded), one ``struct.pack_into`` per FMI call and one per recorded sample in the child; the
samples are written to file-backed shared memory as they would be to the recorder's arrays.
"""

from __future__ import annotations

import errno
import json
import mmap
import os
import pickle
import select
import shutil
import signal
import struct
import sys
import tempfile
import time
import traceback

import numpy as np

from maglev import interrupt
from maglev.errors import MaglevError, SimulationError

from .instances import CALLS, MARK, extract_into, extracted, extraction_root, install_call_marker
from .recorder import Recorder, SignalStore

#: how often the parent reads the marker [s] (the resolution of the time limit)
POLL_S = 0.1
#: how long a child may stay inside one FMU call after an interrupt was forwarded to it [s]
GRACE_S = 1.0
#: the calls of an FMU's set-up: a crash there is an FMU that cannot work (exit 2)
_LOADING = frozenset(range(6))

_CTL_SIZE = 1 << 16
_REC = struct.Struct("ddd")          # recording: generation, capacity, samples
_REC_AT = 64
_N = struct.Struct("d")
_LEN = struct.Struct("I")            # a message's length in bytes (ask / on_message)
_REG = struct.Struct("I")            # the instances' registry: its length in bytes, then lines
_REG_AT = 128

_child: dict | None = None           # in a supervised child: its shared area and folder
_asker = None                        # call's on_message when fn runs here (no fork)


class Crash(SimulationError):
    """The supervised child crashed, was stopped for an FMU call beyond the time limit, or for
    an interrupt it could not act upon.

    Attributes
    ----------
    partial : RunResult or None
        The run's samples up to the last one recorded (``status``/``message`` not set).
    loading : bool
        The call was part of an FMU's set-up (loading, instantiation, initialisation).
    fmu_message : str
        The message in the form of :class:`~maglev.errors.FMUError` (the FMU file first).
    interrupted : str or None
        The signal's name when the child was stopped for an interrupt.
    instance, function, t : str, str, float
        The FMU call that was running (None outside any call).
    wall_s : float
        The child's wall time [s].
    """

    def __init__(self, message, *, partial=None, loading=False, fmu_message="",
                 interrupted=None, instance=None, function=None, t=None, wall_s=0.0):
        super().__init__(message)
        self.wall_s = wall_s
        self.partial, self.loading, self.fmu_message = partial, loading, fmu_message or message
        self.interrupted = interrupted
        self.instance, self.function, self.t = instance, function, t


def active() -> bool:
    """Whether this process is a supervised child (its run records into shared memory)."""
    return _child is not None


def call(fn, *, timeout_s: float, grace_s: float = GRACE_S, extract=(), meanwhile=None,
         on_message=None):
    """``fn()`` run in a forked child; its value, or its exception raised here.

    Parameters
    ----------
    fn : callable
        What loads and steps FMUs; its value and exceptions must pickle (exceptions of any
        class do, see :class:`_Pickler`).
    timeout_s : float
        The time limit of one FMU call [s].
    grace_s : float
        How long after a forwarded interrupt the child may stay inside one FMU call [s].
    extract : iterable of paths
        FMU files to extract here first (:func:`~orchestrator.cosim.instances.extracted`): the
        child uses these copies, which outlive it; what it extracts itself goes into the
        call's own folder, removed when the call ends.
    meanwhile : callable, optional
        Work of this process's own that does not need the child's value (``run``: importing
        matplotlib and warming its font caches for the figure): run in a thread here while
        the child works, started after the fork (so the child inherits none of it half done)
        and joined before ``call`` returns or raises; its exceptions are ignored (it may
        only prepare what the caller would otherwise do later itself).
    on_message : callable, optional
        ``on_message(bytes) -> bytes``: the answer to each :func:`ask` of the child, computed
        here (without ``os.fork``: in this process too). An exception it raises ends the
        child (SIGKILL) and is raised by ``call``.

    Raises
    ------
    Crash
        See the module docstring. Without ``os.fork`` ``fn`` runs in this process. Calls
        nest: a child supervises its own child as its parent supervises it.
    """
    if not hasattr(os, "fork"):
        return _here(fn, on_message)
    interrupt.check()                   # a safe point: a signal already received stops here
    for path in extract:
        try:
            extracted(path)
        except MaglevError:             # the child meets it where it says what the file is
            pass
    # under the extraction root: the child's own FMU copies go here (an ASCII path)
    folder = tempfile.mkdtemp(prefix="maglev-run-", dir=extraction_root())
    ctl = mmap.mmap(-1, _CTL_SIZE)      # anonymous, shared with the child
    MARK.pack_into(ctl, 0, -1.0, 0.0, 0.0)
    _REC.pack_into(ctl, _REC_AT, -1.0, 0.0, 0.0)
    sys.stdout.flush()                  # or the child would write the parent's buffer again
    sys.stderr.flush()
    parent = os.getpid()
    wall0 = time.monotonic()
    # the pipes of ask: (child -> parent, parent -> child)
    pipes = (os.pipe(), os.pipe()) if on_message is not None else None
    try:
        pid = os.fork()
    except OSError:                     # no process left to fork: unsupervised, as before
        shutil.rmtree(folder, ignore_errors=True)
        ctl.close()
        _close(pipes)
        return _here(fn, on_message)
    if pid == 0:
        chan = None
        if pipes is not None:
            (up_r, up_w), (down_r, down_w) = pipes
            os.close(up_r)
            os.close(down_w)
            chan = (up_w, down_r)
        _child_main(fn, ctl, folder, parent, chan)  # never returns
    chan = None
    if pipes is not None:
        (up_r, up_w), (down_r, down_w) = pipes
        os.close(up_w)
        os.close(down_r)
        chan = (up_r, down_w, on_message)
    helper = _start(meanwhile) if meanwhile is not None else None
    done = False
    try:
        status, reason = _supervise(pid, ctl, timeout_s, grace_s, chan)
        done = True
        out = os.path.join(folder, "outcome.pkl")
        if reason is None and os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0 \
                and os.path.isfile(out):
            with open(out, "rb") as f:
                kind, value = pickle.load(f)
            if kind == "raise":
                raise value
            return value
        raise _crash(status, reason, ctl, folder, timeout_s, time.monotonic() - wall0)
    finally:
        if not done:                    # the parent itself was interrupted or failed
            try:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            except OSError:
                pass
        shutil.rmtree(folder, ignore_errors=True)
        ctl.close()
        if chan is not None:
            _close(((chan[0], chan[1]),))
        if helper is not None:
            helper.join()


def _close(pipes) -> None:
    for pair in pipes or ():
        for fd in pair:
            try:
                os.close(fd)
            except OSError:
                pass


def _here(fn, on_message):
    """``fn()`` in this process, its :func:`ask` answered by ``on_message`` directly."""
    global _asker
    outer, _asker = _asker, on_message
    try:
        return fn()
    finally:
        _asker = outer


def ask(message: bytes) -> bytes:
    """From the function of :func:`call`: ``message`` to the parent's ``on_message``, its
    answer back (this process waits for it, marked as outside any FMU call).

    Raises
    ------
    SimulationError
        No ``on_message`` was given, or the parent closed the pipe.
    """
    if _asker is not None:              # no fork (_here): the answer in this process
        return _asker(message)
    ctx = _child or {}
    chan = ctx.get("chan")
    if chan is None:
        raise SimulationError("isolation.ask: the supervised call has no on_message")
    up, down = chan
    # the wait is the caller's time, not an FMU call's: no time limit, no FMU blamed
    MARK.pack_into(ctx["ctl"], 0, -1.0, 0.0, 0.0)
    _write_all(up, _LEN.pack(len(message)) + message)
    head = _read_exact(down, _LEN.size)
    body = _read_exact(down, _LEN.unpack(head)[0]) if head is not None else None
    if body is None:
        raise SimulationError("the supervising process closed the pipe of step_finished")
    return body


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _read_exact(fd: int, n: int):
    """``n`` bytes from ``fd``, or None at its end."""
    parts, left = [], n
    while left:
        b = os.read(fd, left)
        if not b:
            return None
        parts.append(b)
        left -= len(b)
    return b"".join(parts)


def _start(work):
    """``work()`` in a daemon thread (its exceptions ignored); returns the thread."""
    import threading

    def run():
        try:
            work()
        except Exception:               # a preparation only: the caller does it again itself
            pass
    th = threading.Thread(target=run, name="maglev-meanwhile", daemon=True)
    th.start()
    return th


# -- the child ---------------------------------------------------------------------------------
def _die_with_parent(parent: int) -> None:
    try:                                # Linux: SIGKILL when the forking thread ends
        import ctypes
        ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))     # PR_SET_PDEATHSIG
    except Exception:
        pass
    if os.getppid() != parent:          # the parent died before prctl
        os._exit(1)


def _child_main(fn, ctl, folder, parent, chan=None) -> None:
    global _child
    code = 0
    try:
        _die_with_parent(parent)
        try:
            # a Dask worker's event loop wakes on this fd: the child's signals are its own
            signal.set_wakeup_fd(-1)
        except (ValueError, OSError):
            pass
        ignored = [s for s in (signal.SIGINT, signal.SIGTERM)
                   if signal.getsignal(s) is signal.SIG_IGN]
        try:
            interrupt.install()         # SIGINT/SIGTERM recorded, acted upon at safe points
            for s in ignored:           # a study's workers ignore the terminal's SIGINT
                signal.signal(s, signal.SIG_IGN)
        except ValueError:              # not the main thread (cannot happen after fork)
            pass
        _child = {"ctl": ctl, "folder": folder, "chan": chan}
        install_call_marker(ctl, _register)
        extract_into(folder)
        with interrupt.deferred():
            try:
                out = ("value", fn())
            except BaseException as e:
                if not isinstance(e, MaglevError):      # a bug: its traceback travels along
                    e.add_note("in the supervised child process:\n" + traceback.format_exc())
                out = ("raise", e)
        MARK.pack_into(ctl, 0, -1.0, 0.0, 0.0)
        part = os.path.join(folder, "outcome.part")
        try:
            with open(part, "wb") as f:
                _Pickler(f, pickle.HIGHEST_PROTOCOL).dump(out)
        except Exception as e:          # an unpicklable value: its text instead
            with open(part, "wb") as f:
                _Pickler(f, pickle.HIGHEST_PROTOCOL).dump(
                    ("raise", RuntimeError(f"the supervised child's result could not be "
                                           f"handed back: {type(e).__name__}: {e}")))
        os.replace(part, os.path.join(folder, "outcome.pkl"))
    except BaseException:
        code = 70
        try:
            traceback.print_exc()
        except BaseException:
            pass
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def _register(slot, name, what, path) -> None:
    """Publish an instance's slot (its name, what it is, its file) to the parent."""
    ctl = _child["ctl"]
    line = (json.dumps([slot, name, what, path]) + "\n").encode()
    (n,) = _REG.unpack_from(ctl, _REG_AT)
    at = _REG_AT + _REG.size + n
    if at + len(line) <= _CTL_SIZE:
        ctl[at:at + len(line)] = line
        _REG.pack_into(ctl, _REG_AT, n + len(line))


def _rebuild(cls, args, state):
    e = cls.__new__(cls, *args)
    e.args = args
    e.__dict__.update(state)
    return e


class _Pickler(pickle.Pickler):
    """Pickles exceptions by class, args and attributes (a class whose ``__init__`` takes
    other arguments than its message, e.g. StepError, does not unpickle otherwise)."""

    def reducer_override(self, obj):
        if isinstance(obj, BaseException):
            return _rebuild, (type(obj), obj.args, dict(obj.__dict__))
        return NotImplemented


class SharedRecorder(Recorder):
    """A :class:`~orchestrator.cosim.recorder.Recorder` whose arrays live in files mapped into
    memory (``rec-GEN.bin`` in the call's folder, one array after the other, grown by
    doubling into a new generation), with its layout in ``rec.json`` and the number of
    samples in the shared area: after a crash the parent reads the samples up to the last one
    recorded. Outside a supervised child it is a plain Recorder."""

    def __init__(self, store: SignalStore, n: int, spans_per_girder: int):
        self._ctx = _child
        self._gen = -1
        if self._ctx is not None:
            self.s = store
            layout = {"shapes": [[k, list(sh)] for k, sh in self.shapes().items()],
                      "z0": float(store.z0), "i0": [float(x) for x in store.i0],
                      "v0": [float(x) for x in store.v0], "spans": spans_per_girder}
            path = os.path.join(self._ctx["folder"], "rec.json")
            with open(path + ".part", "w") as f:
                json.dump(layout, f)
            os.replace(path + ".part", path)
        super().__init__(store, n, spans_per_girder)

    def _alloc(self, n):
        if self._ctx is None:
            return super()._alloc(n)
        shapes = self.shapes()
        sizes = {k: int(np.prod(sh, dtype=int)) for k, sh in shapes.items()}
        total = 8 * n * sum(sizes.values())
        folder = self._ctx["folder"]
        gen = self._gen + 1
        path = os.path.join(folder, f"rec-{gen}.bin")
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            try:                        # the blocks now: a full disk is an error, not SIGBUS
                os.posix_fallocate(fd, 0, total)
            except OSError as e:
                if e.errno in (errno.ENOSPC, errno.EDQUOT):
                    raise SimulationError(f"no space left in {folder} for the run's samples "
                                          f"({total / 1e6:.0f} MB)") from None
                os.ftruncate(fd, total)  # a file system without fallocate
            mm = mmap.mmap(fd, total)
        finally:
            os.close(fd)
        off = 0
        for k, sh in shapes.items():
            a = np.frombuffer(mm, dtype=np.float64, count=n * sizes[k],
                              offset=off).reshape((n, *sh))
            old = getattr(self, k, None)
            if old is not None:
                a[:self.n] = old[:self.n]
            setattr(self, k, a)
            off += 8 * n * sizes[k]
        _REC.pack_into(self._ctx["ctl"], _REC_AT, float(gen), float(n), float(self.n))
        if self._gen >= 0:
            os.unlink(os.path.join(folder, f"rec-{self._gen}.bin"))
        self._gen, self._mm = gen, mm

    def record(self, t: float):
        Recorder.record(self, t)
        if self._ctx is not None:
            _N.pack_into(self._ctx["ctl"], _REC_AT + 16, float(self.n))


# -- the parent --------------------------------------------------------------------------------
def _supervise(pid: int, ctl, timeout_s: float, grace_s: float, chan=None):
    """Wait for the child, answering its messages (``chan``: the pipe to read, the pipe to
    answer into, ``on_message``); (its wait status, why it was killed or None)."""
    try:
        pidfd = os.pidfd_open(pid)
    except (AttributeError, OSError):
        pidfd = None
    last, since = None, time.monotonic()
    sent = None
    reason = None
    up = chan[0] if chan is not None else None
    try:
        while True:
            got, status = os.waitpid(pid, os.WNOHANG)
            if got:
                return status, reason
            fds = [fd for fd in (pidfd, up) if fd is not None]
            wait = POLL_S if pidfd is not None else min(POLL_S, 0.02)
            if fds:
                ready = select.select(fds, [], [], wait)[0]
            else:
                ready = []
                time.sleep(wait)
            if up is not None and up in ready and reason is None and not _answer(chan):
                up = None                   # the child closed its end (it is ending)
            now = time.monotonic()
            rec = MARK.unpack_from(ctl, 0)
            if rec != last:
                last, since = rec, now
            if reason is not None:
                continue                # killed: wait for it
            pending = interrupt.pending()
            if pending and sent is None:
                sent = (pending, now)
                try:
                    os.kill(pid, getattr(signal, pending))
                except OSError:
                    pass
            in_call = rec[0] >= 0
            if in_call and now - since > timeout_s:
                reason = ("timeout", now - since)
            elif sent is not None and in_call and now - since > grace_s \
                    and now - sent[1] > grace_s:
                reason = ("interrupt", now - since, sent[0])
            if reason is not None:
                try:
                    os.kill(pid, signal.SIGKILL)
                except OSError:
                    pass
    finally:
        if pidfd is not None:
            os.close(pidfd)


def _answer(chan) -> bool:
    """Read one message of the child and write ``on_message``'s answer; False at the pipe's
    end. ``on_message``'s exceptions propagate (the caller kills the child)."""
    up, down, on_message = chan
    head = _read_exact(up, _LEN.size)
    body = _read_exact(up, _LEN.unpack(head)[0]) if head is not None else None
    if body is None:
        return False
    reply = on_message(body)
    try:
        _write_all(down, _LEN.pack(len(reply)) + reply)
    except OSError:                     # the child died meanwhile: the wait tells how
        pass
    return True


def _registry(ctl) -> dict:
    (n,) = _REG.unpack_from(ctl, _REG_AT)
    out = {}
    for line in bytes(ctl[_REG_AT + _REG.size:_REG_AT + _REG.size + n]).decode().splitlines():
        try:
            slot, name, what, path = json.loads(line)
            out[slot] = (name, what, path)
        except ValueError:
            pass
    return out


def _signal_text(sig: int) -> str:
    try:
        name = signal.Signals(sig).name
    except ValueError:
        name = f"signal {sig}"
    desc = signal.strsignal(sig) or ""
    return f"{name} ({desc})" if desc and desc != name else name


def _crash(status, reason, ctl, folder, timeout_s, wall_s) -> Crash:
    code, t, _ = MARK.unpack_from(ctl, 0)
    code = int(code)
    instance = function = None
    if code >= 0:
        slot, fn = divmod(code, 32)
        name, what, path = _registry(ctl).get(slot, ("?", "FMU", "?"))
        instance, function = name, CALLS[fn] if fn < len(CALLS) else f"FMI call {fn}"
    if reason is not None and reason[0] == "timeout":
        happened = (f"did not return within the time limit of {timeout_s:g} s "
                    f"(cosim.fmu_timeout_s, --fmu-timeout) and was stopped")
    elif reason is not None:
        happened = f"had not returned {reason[1]:.1f} s after {reason[2]} and was stopped"
    elif os.WIFSIGNALED(status):
        happened = f"killed its process with {_signal_text(os.WTERMSIG(status))}"
    elif os.WIFEXITED(status) and os.WEXITSTATUS(status) != 0:
        happened = f"ended its process with exit code {os.WEXITSTATUS(status)}"
    else:
        happened = "ended its process without a result"
    if instance is not None:
        message = f"instance {instance!r} failed at t = {t:.6g} s: {function} {happened} ({what} {path})"
        fmu_message = f"{what} {path}: {function} {happened}"
    else:
        if os.WIFSIGNALED(status):
            how = f"was killed by {_signal_text(os.WTERMSIG(status))}"
            if os.WTERMSIG(status) == signal.SIGKILL and reason is None:
                how += " (out of memory, or killed from outside)"
        elif os.WIFEXITED(status):
            how = f"ended with exit code {os.WEXITSTATUS(status)} without a result"
        else:
            how = "ended without a result"
        message = fmu_message = f"the co-simulation's process {how}, outside any FMU call"
    return Crash(message, partial=_partial(ctl, folder), loading=code >= 0 and code % 32 in _LOADING,
                 fmu_message=fmu_message,
                 interrupted=reason[2] if reason is not None and reason[0] == "interrupt" else None,
                 instance=instance, function=function, t=t if code >= 0 else None,
                 wall_s=wall_s)


def _partial(ctl, folder):
    """The run's samples recorded in the child (a RunResult), or None if it recorded none."""
    gen, cap, n = _REC.unpack_from(ctl, _REC_AT)
    if gen < 0:
        return None
    try:
        with open(os.path.join(folder, "rec.json")) as f:
            layout = json.load(f)
        data = np.fromfile(os.path.join(folder, f"rec-{int(gen)}.bin"), dtype=np.float64)
    except (OSError, ValueError):
        return None
    cap, n = int(cap), int(n)
    arrays, off = {}, 0
    for k, sh in layout["shapes"]:
        size = int(np.prod(sh, dtype=int))
        arrays[k] = data[off:off + cap * size].reshape((cap, *sh)).copy()
        off += cap * size
    store = SignalStore(z0=layout["z0"], i0=np.array(layout["i0"]), v0=np.array(layout["v0"]))
    return Recorder.from_arrays(arrays, n, store, layout["spans"]).result()
