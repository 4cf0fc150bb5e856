"""Instances the master steps: an FMU loaded with fmpy, or a component in process.

Both offer the same small interface, so that the master algorithms can be tested directly on
the plain-Python components (no build) and run unchanged on real FMUs:

``port_group(names) -> PortGroup``
    Resolve variable names to value references once; ``group.set(values)`` and
    ``group.get() -> array`` then transfer all of them in one FMI call.
``do_step(t, h)``, ``get_state()``, ``set_state(s)``, ``free_state(s)``, ``terminate()``
    ``do_step`` raises :class:`StepError` naming the instance, the time and the cause; so does
    a transfer that fails or gives a value that is not finite (NaN, inf), naming the variable.
``calls``
    Number of FMI calls made (the benchmark reports it).

:class:`FMUInstance` calls the FMI C functions of the shared library that fmpy loaded (its
public ``FMU2Slave.dll``: ``fmi2SetReal`` and friends) with value-reference arrays and value
buffers built once, so a transfer costs one C call.

An FMU file is checked before it is used (:func:`check_fmu_file`: a zip with a readable FMI 2.0
co-simulation modelDescription and a binary for this platform), and every failure up to and
including its initialisation raises :class:`~maglev.errors.FMUError` naming the file and the
cause, with the FMU's own last log line where it gave one (:func:`check_fmu` runs that whole
sequence once without a run, e.g. for a parametric study's workers).

Extraction: :func:`extracted` unzips each FMU file once per process into a temporary folder
(keyed by its path, size and modification time, so a rebuilt FMU is extracted again) and every
instance of it shares that copy; :func:`remove_extracted` deletes them all. It is registered with
:mod:`atexit`, and the command line and the test session, which leave with ``os._exit``, call it
themselves.
"""

from __future__ import annotations

import atexit
import ctypes
import math
import os
import re
import shutil
import struct
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from maglev.errors import ConfigError, FMUError, OutputError, ParameterError, SimulationError

#: prefix of the temporary folders of extracted FMUs (so that a leftover one is recognisable)
EXTRACT_PREFIX = "maglev-fmu-"

_extracted: dict[tuple, str] = {}

#: characters a path handed to an FMU may hold: fmpy passes the resources folder as a
#: ``file:`` URI, and pythonfmu 0.7 decodes its escapes wrongly (and ``+`` as a space), then
#: dereferences the slave class it could not import: a TMPDIR or an FMU file name with a
#: non-ASCII letter, ``+``, ``%``, ``#`` or ``?`` crashed fmi2Instantiate with SIGSEGV
_SAFE_PATH = re.compile(r"[A-Za-z0-9_./-]+")


def _fmu_key(path) -> tuple:
    p = Path(path).resolve()
    st = p.stat()
    return (str(p), st.st_size, st.st_mtime_ns)


def _safe_stem(path) -> str:
    """The file's stem with every character outside [A-Za-z0-9_-] replaced by ``_``."""
    return re.sub(r"[^A-Za-z0-9_-]", "_", Path(path).stem)[:40] or "fmu"


def loadable_path(path) -> bool:
    """Whether an FMU can be extracted under, and loaded from, the folder ``path`` (its
    absolute path of ASCII letters, digits, ``_ . - /`` only; see :data:`_SAFE_PATH`).
    Another FMI host that extracts FMUs into TMPDIR itself (libcosim) crashes on the
    project's FMUs unless ``loadable_path(tempfile.gettempdir())``."""
    return bool(_SAFE_PATH.fullmatch(os.path.abspath(path)))


_root = {"folder": None}


def extract_into(folder) -> None:
    """Extract the FMUs not yet extracted under ``folder`` from now on (a process that a
    supervisor forked: the supervisor removes that folder, whatever becomes of the process;
    the copies inherited from the supervisor stay its own)."""
    _root["folder"] = str(folder)


def extraction_root() -> str:
    """The folder the FMU copies are extracted under: one whose absolute path an FMU can load
    from (ASCII letters, digits, ``_ . - /`` only).

    The system's temporary folder (``TMPDIR``) when its path qualifies, else the first
    writable one of ``/tmp``, ``/var/tmp``, ``/dev/shm``.

    Raises
    ------
    OutputError
        None qualifies (the message says to set TMPDIR to such a folder).
    """
    if _root["folder"] is not None:
        return _root["folder"]
    first = os.path.abspath(tempfile.gettempdir())
    for d in (first, "/tmp", "/var/tmp", "/dev/shm"):
        if (os.name == "posix" and loadable_path(d) and os.path.isdir(d)
                and os.access(d, os.W_OK | os.X_OK)):
            return d
    raise OutputError(f"no folder to extract the FMUs into: the temporary folder {first!r} "
                      f"has characters an FMU cannot be loaded from (pythonfmu crashes on a "
                      f"path with other than ASCII letters, digits, _ . - /) and /tmp, "
                      f"/var/tmp, /dev/shm are not writable; set TMPDIR to such a folder")


def extracted(path) -> str:
    """The folder of an extracted copy of the FMU at ``path``, unzipped once per process.

    The copy is reused while the file keeps its size and modification time; a changed file
    gets a new copy (the old one is removed). All copies are removed by :func:`remove_extracted`.
    The folder lies under :func:`extraction_root` and its name holds only ASCII letters,
    digits, ``_`` and ``-`` (whatever the file's own path or name), so that no path an FMU
    sees can crash it.

    Raises
    ------
    FMUError
        The file cannot be read or unzipped.
    OutputError
        No folder to extract into (:func:`extraction_root`).
    """
    from fmpy import extract
    try:
        key = _fmu_key(path)
    except OSError as e:
        raise FMUError(f"FMU {path}: cannot be read ({e.strerror or e})") from None
    d = _extracted.get(key)
    if d is not None and os.path.isdir(d):
        return d
    for old in [k for k in _extracted if k[0] == key[0]]:     # the file changed: drop its copy
        shutil.rmtree(_extracted.pop(old), ignore_errors=True)
    try:
        d = tempfile.mkdtemp(prefix=EXTRACT_PREFIX + _safe_stem(path) + "-",
                             dir=extraction_root())
    except OSError as e:
        raise OutputError(f"cannot create a folder to extract FMU {path} into "
                          f"({e.strerror or e})") from None
    try:
        extract(str(path), unzipdir=d)
    except Exception as e:             # truncated, not a zip, unreadable member
        shutil.rmtree(d, ignore_errors=True)
        raise FMUError(f"FMU {path}: cannot be unzipped ({_cause(e)})") from None
    _extracted[key] = d
    return d


def remove_extracted() -> int:
    """Remove every extracted FMU copy of this process; returns how many were removed.

    Instances still loaded keep working on Linux (their libraries stay mapped), but call it
    when the instances are done with (the end of a run or of a worker).
    """
    n = 0
    while _extracted:
        _, d = _extracted.popitem()
        shutil.rmtree(d, ignore_errors=True)
        n += 1
    return n


atexit.register(remove_extracted)


def _cause(e: BaseException) -> str:
    text = " ".join(str(e).split()) or type(e).__name__
    return text if len(text) <= 300 else text[:297] + "..."


#: the checked model descriptions of this process, by the FMU file's SHA-256 (see
#: check_fmu_file)
_md_memo: dict[str, object] = {}


def check_fmu_file(path, *, what: str = "FMU"):
    """Check the FMU file at ``path`` without loading it; returns its model description.

    Checks: the file exists and is a zip; its ``modelDescription.xml`` exists and parses;
    FMI version 2.0; co-simulation; a binary for this platform.

    An FMU that passed is not checked again in this process: its model description is kept
    by the file's SHA-256 (:func:`orchestrator.fmu.keys.file_digest`, which the loop pilot's and
    a study case's keys compute anyway), so a study worker's cases after its first skip the
    zip's CRC check and fmpy's parse (about 60 ms of CPU for the baseline's three files). A
    cache on disk was measured and left out: unpickling the descriptions took 50 ms of the
    same 60.

    Raises
    ------
    FMUError
        One line naming ``what``, the file and the first problem found.
    """
    name = f"{what} {path}"
    p = Path(path)
    if not p.is_file():
        raise FMUError(f"{name}: no such file")
    from ..fmu.keys import file_digest
    key = file_digest(p)
    md = _md_memo.get(key) if key is not None else None
    if md is None:
        md = _check_fmu_file(p, name)
        if key is not None:
            _md_memo[key] = md
    return md


def _check_fmu_file(p: Path, name: str):
    from fmpy import platform, read_model_description

    if not zipfile.is_zipfile(p):
        raise FMUError(f"{name}: not a zip file (not an FMU, or truncated)")
    try:
        with zipfile.ZipFile(p) as z:
            members = set(z.namelist())
            bad = z.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
        raise FMUError(f"{name}: damaged zip file ({_cause(e)})") from None
    if bad is not None:
        raise FMUError(f"{name}: damaged zip member {bad} (truncated or corrupt)")
    if "modelDescription.xml" not in members:
        raise FMUError(f"{name}: no modelDescription.xml (not an FMU)")
    # the version first: fmpy's schema check of an FMI 1.0 file reports missing attributes
    # instead of the version
    from xml.etree import ElementTree as ET
    try:
        with zipfile.ZipFile(p) as z:
            root = ET.fromstring(z.read("modelDescription.xml"))
    except (ET.ParseError, zipfile.BadZipFile, OSError, ValueError) as e:
        raise FMUError(f"{name}: modelDescription.xml cannot be read ({_cause(e)})") from None
    version = root.get("fmiVersion")
    if version != "2.0":
        raise FMUError(f"{name}: FMI version {version}; only FMI 2.0 is supported")
    try:
        md = read_model_description(str(p))
    except Exception as e:             # lxml syntax errors, fmpy's own checks, bad attributes
        raise FMUError(f"{name}: modelDescription.xml cannot be read ({_cause(e)})") from None
    if md.fmiVersion != "2.0":
        raise FMUError(f"{name}: FMI version {md.fmiVersion}; only FMI 2.0 is supported")
    if md.coSimulation is None:
        raise FMUError(f"{name}: not a co-simulation FMU (model exchange only)")
    ident = md.coSimulation.modelIdentifier
    ext = {"win64": ".dll", "win32": ".dll", "darwin64": ".dylib"}.get(platform, ".so")
    if f"binaries/{platform}/{ident}{ext}" not in members:
        have = sorted({m.split("/")[1] for m in members
                       if m.startswith("binaries/") and m.count("/") >= 2 and m.split("/")[1]})
        raise FMUError(f"{name}: no binary for this platform ({platform}; the FMU has "
                       f"{', '.join(have) or 'none'})")
    return md


def check_fmu(path, parameters: dict | None = None, *, what: str = "FMU") -> None:
    """Check an FMU up to and including its initialisation, then free it.

    :func:`check_fmu_file`, then instantiate, set ``parameters`` (checked against the types the
    FMU declares), ``fmi2SetupExperiment``, ``fmi2EnterInitializationMode`` and
    ``fmi2ExitInitializationMode``, as a run does. For a command that wants to refuse a bad
    FMU before it starts computing.

    Raises
    ------
    FMUError
        The file or one of those calls failed (the message names the file and the cause,
        with the FMU's own log line where it gave one).
    ParameterError, ConfigError
        A parameter the FMU does not declare, or of the wrong type or range.
    """
    inst = FMUInstance(path, "check", parameters or {}, what=what)
    inst.terminate()


# -- the FMI call each instance is in, for a supervising process -------------------------------
#: the FMI functions the call marker names: its code is ``slot * 32 + index`` here (-1: none)
CALLS = ("loading its binary", "fmi2Instantiate", "fmi2SetupExperiment",
         "setting a parameter (fmi2SetReal/Integer/Boolean/String)",
         "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2SetReal",
         "fmi2GetReal", "fmi2DoStep", "fmi2GetFMUstate", "fmi2SetFMUstate",
         "fmi2FreeFMUstate", "fmi2Terminate", "fmi2FreeInstance")
_CALL = {name: i for i, name in enumerate(CALLS)}
_CALL.update({"fmi2Set": 3, "getFMUstate": 9, "setFMUstate": 10, "freeFMUstate": 11,
              "terminate": 12})
#: the marker: (code, simulated time [s], the instance's call count), written at the entry of
#: every FMI call (``MARK.pack_into``, one C call: about 0.1 us) into the buffer of
#: :func:`install_call_marker`; a supervisor (:mod:`orchestrator.cosim.isolation`) reads it to name
#: the FMU, the function and the time of a call that crashed or hangs
MARK = struct.Struct("ddd")
_marker = {"buf": bytearray(MARK.size), "slots": {}, "on_slot": None}


def install_call_marker(buf, on_slot=None) -> None:
    """Write the call marker into ``buf`` (a writable buffer of at least ``MARK.size`` bytes,
    e.g. shared memory) for the instances created from now on; ``on_slot(slot, name, what,
    path)`` is called when an instance gets a new slot. For a process that a supervisor
    forked (its own process state: nothing of a caller's)."""
    _marker.update(buf=buf, slots={}, on_slot=on_slot)


def _slot(name: str, what: str, path: str) -> int:
    slots = _marker["slots"]
    key = (name, what, path)
    if key not in slots:
        slots[key] = len(slots)
        if _marker["on_slot"] is not None:
            _marker["on_slot"](slots[key], name, what, path)
    return slots[key]


class StepError(SimulationError):
    """An instance failed a step (FMU error status or a component exception).

    Attributes
    ----------
    instance : str
        The instance's name.
    t : float
        The time of the failure [s].
    cause : str
        What failed, for the message (read by people, not by code).
    not_finite : bool
        True when the failure is a value the instance gave that is NaN, inf or beyond
        :data:`VALUE_MAX` (the stability analysis tells a grown perturbation from an FMU's
        own fault by it).
    """

    def __init__(self, instance: str, t: float, cause: str, *, not_finite: bool = False):
        super().__init__(f"instance {instance!r} failed at t = {t:.6g} s: {cause}")
        self.instance, self.t, self.cause = instance, t, cause
        self.not_finite = bool(not_finite)


class PortGroup:
    """A fixed list of Real variables of one instance, transferred in one call."""

    def __init__(self, inst, names, setter, getter, reader=None):
        self.inst = inst
        self.names = tuple(names)
        self.n = len(self.names)
        self._set, self._get = setter, getter
        self._read = reader or getter
        if self.n:                      # the hot path: no extra frame per transfer
            self.set, self.get, self.read = setter, getter, self._read

    def set(self, values):
        """Set the group's variables to ``values`` (one FMI call)."""

    def get(self) -> np.ndarray:
        """The group's values (one FMI call), checked finite (else :class:`StepError` naming
        the variable)."""
        return np.zeros(0)

    def read(self) -> np.ndarray:
        """The group's values (one FMI call) without the finiteness check of :meth:`get`: for
        a caller that checks the values of several groups at once (:func:`check_values`)
        before it passes any of them on."""
        return np.zeros(0)


def check_values(groups, values) -> None:
    """Raise :class:`StepError` as :meth:`PortGroup.get` would, for the first of ``groups``
    whose row of ``values`` (one row per group, read with :meth:`PortGroup.read`) holds a
    value that is not finite or beyond :data:`VALUE_MAX`; nothing when all are usable (one
    check for all the rows: the largest magnitude, as the getters')."""
    if abs(values).max() <= VALUE_MAX:
        return
    for g, v in zip(groups, values):
        if not abs(v).max() <= VALUE_MAX:
            _check_finite(g.inst.name, g.inst.t, g.names, v)


# --------------------------------------------------------------------------------------------
class FMUInstance:
    """One instance of an FMU 2.0 for co-simulation, loaded with fmpy.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    name : str
        Instance name (used in messages).
    parameters : dict
        Start values by variable name (Real, Integer, Boolean, String), set before
        initialisation; a name the FMU does not declare as a parameter is refused.
    unzipdir : str, optional
        An already extracted copy (default: :func:`extracted`, shared by every instance of the
        file in this process).
    md : fmpy ModelDescription, optional
        The file's model description, already checked by :func:`check_fmu_file`.
    what : str
        What the file is, for messages (e.g. ``"--controller FMU"``).

    Raises
    ------
    FMUError
        The file is not a usable FMU, or it fails to instantiate, to set up or to initialise.
    ParameterError, ConfigError
        A parameter it does not declare, or whose value does not fit the declared type.
    """

    def __init__(self, path, name: str, parameters: dict | None = None, *, unzipdir=None,
                 start_time: float = 0.0, logger=None, md=None, what: str = "FMU"):
        from fmpy.fmi2 import FMU2Slave

        self.name = name
        self.path = str(path)
        self.what = what
        self.md = md if md is not None else check_fmu_file(self.path, what=what)
        self.unzipdir = unzipdir or extracted(self.path)
        if not loadable_path(self.unzipdir):
            raise FMUError(f"{what} {self.path}: its extracted folder {self.unzipdir!r} has "
                           f"characters an FMU cannot be loaded from (ASCII letters, digits, "
                           f"_ . - / only)")
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.calls = 0
        self.last_log = ""
        self.failed = False
        self.t = float(start_time)      # the time the instance has reached (for messages)
        self.fmu = None
        self._mbuf = _marker["buf"]
        self._mcode = 32.0 * _slot(name, what, self.path)
        self._m_step = self._mcode + _CALL["fmi2DoStep"]
        self._mark(0)
        try:
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                                 modelIdentifier=self.md.coSimulation.modelIdentifier,
                                 instanceName=name)
        except Exception as e:          # the shared library does not load (missing symbols, ...)
            raise FMUError(f"{what} {self.path}: its binary cannot be loaded ({_cause(e)})") from None
        params = self._checked_parameters(parameters or {})
        self._init_call("fmi2Instantiate", self.fmu.instantiate, loggingOn=True,
                        callbacks=self._callbacks())
        self._init_call("fmi2SetupExperiment", self.fmu.setupExperiment, startTime=start_time)
        self._apply_parameters(params)
        self._init_call("fmi2EnterInitializationMode", self.fmu.enterInitializationMode)
        self._init_call("fmi2ExitInitializationMode", self.fmu.exitInitializationMode)
        self.calls += 4
        # the loop's three C functions straight from the FMU's shared library (fmpy's public
        # ``dll``, the ctypes library it loaded and typed the functions of), called with
        # buffers built once: fmpy's own setReal / getReal build new ctypes arrays at every
        # call and its fmi2SetReal adds a Python wrapper (docs/architecture.md, measured)
        lib = self.fmu.dll
        self._c_set = lib.fmi2SetReal
        self._c_get = lib.fmi2GetReal
        self._c_step = lib.fmi2DoStep
        self._comp = self.fmu.component
        # the state functions the same way (fmpy's getFMUstate / setFMUstate / freeFMUstate
        # add two Python frames and an argtypes check to each: about a third of a state
        # call's cost through pythonfmu; measured, docs/orchestrator.md "Speed")
        self._c_state = tuple(_RAW_STATE(ctypes.cast(getattr(lib, f), ctypes.c_void_p).value)
                              for f in ("fmi2GetFMUstate", "fmi2SetFMUstate",
                                        "fmi2FreeFMUstate"))
        self._c_comp = ctypes.c_void_p(self._comp)
        self._mark_idle()

    def _mark(self, call: int, t: float | None = None):
        """The marker: this instance entered FMI function ``CALLS[call]`` at time ``t``."""
        MARK.pack_into(self._mbuf, 0, self._mcode + call, self.t if t is None else t,
                       self.calls)

    def _mark_idle(self):
        MARK.pack_into(self._mbuf, 0, -1.0, self.t, self.calls)

    def _callbacks(self):
        """FMI callbacks whose logger keeps the FMU's last warning or error for the messages."""
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

        def logger(component, instance_name, status, category, message):
            if status >= 1:                       # warning and worse
                self.last_log = " ".join(message.decode("utf-8", "replace").split())

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._cb = cb                             # the FMU keeps a pointer: keep it alive
        return cb

    @property
    def input_names(self):
        return [v.name for v in self.md.modelVariables if v.causality == "input"]

    @property
    def output_names(self):
        return [v.name for v in self.md.modelVariables if v.causality == "output"]

    @property
    def parameter_names(self):
        return [v.name for v in self.md.modelVariables if v.causality == "parameter"]

    def _init_call(self, function: str, f, *args, **kw):
        """One call of the set-up sequence; a failure is an unusable FMU (FMUError)."""
        from fmpy.fmi1 import FMICallException
        self._mark(_CALL[function])
        try:
            return f(*args, **kw)
        except FMICallException as e:
            self._note_status(e.status)
            if function == "fmi2Instantiate":
                self.failed = True
            raise FMUError(f"{self.what} {self.path}: {function} returned "
                           f"{_STATUS.get(e.status, e.status)}{self._last_message()}") from None
        except Exception as e:          # fmpy raises a plain Exception for a NULL instance
            self.failed = True
            raise FMUError(f"{self.what} {self.path}: {function} failed ({_cause(e)})"
                           f"{self._last_message()}") from None

    def _checked_parameters(self, params: dict) -> list:
        """``[(variable, value), ...]`` with every value checked against the declared type
        (and the declared min/max of a number), before the FMU sees any of them."""
        out = []
        fname = Path(self.path).name
        for key, value in params.items():
            v = self.vars.get(key)
            if v is None or v.causality != "parameter":
                valid = ", ".join(self.parameter_names)
                raise ConfigError(f"{fname} ({self.name}) has no parameter {key!r}; "
                                  f"its parameters: {valid}")
            out.append((v, _check_value(f"{fname} parameter {key}", v, value)))
        return out

    def _apply_parameters(self, params: list):
        from fmpy.fmi1 import FMICallException
        for v, value in params:
            vr = [v.valueReference]
            setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                      "Enumeration": self.fmu.setInteger, "Boolean": self.fmu.setBoolean,
                      "String": self.fmu.setString}[v.type]
            self._mark(_CALL["fmi2Set"])
            try:
                setter(vr, [value])
            except FMICallException as e:
                self._note_status(e.status)
                raise FMUError(f"{self.what} {self.path}: setting parameter {v.name} = {value!r} "
                               f"returned {_STATUS.get(e.status, e.status)}"
                               f"{self._last_message()}") from None
            self.calls += 1

    def port_group(self, names) -> PortGroup:
        names = list(names)
        for n in names:
            if n not in self.vars:
                raise ConfigError(f"{Path(self.path).name} ({self.name}) has no variable {n!r}")
        n = len(names)
        vr = (ctypes.c_uint * max(n, 1))(*[self.vars[k].valueReference for k in names])
        buf = np.zeros(max(n, 1))
        ptr = buf.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        # every argument a ctypes object of the exact C type, built once, and the functions
        # called through prototypes without argtypes: ctypes then converts nothing per call
        # (fmpy's argtypes check and convert all four arguments at every call)
        comp, cn = ctypes.c_void_p(self._comp), ctypes.c_size_t(n)
        c_set, c_get = (_RAW_CALL(ctypes.cast(f, ctypes.c_void_p).value)
                        for f in (self._c_set, self._c_get))
        whole = buf if n == buf.size else buf[:n]

        # the call marker (see MARK): one C call per transfer
        mark, mbuf = MARK.pack_into, self._mbuf
        m_set, m_get = self._mcode + _CALL["fmi2SetReal"], self._mcode + _CALL["fmi2GetReal"]

        def setter(values):
            whole[:] = values
            self.calls += 1
            mark(mbuf, 0, m_set, self.t, self.calls)
            status = c_set(comp, vr, cn, ptr)
            if status > 1:
                self._transfer_failed("fmi2SetReal", names, status)

        def reader():
            # the values without the finiteness check (PortGroup.read: the caller checks,
            # check_values)
            self.calls += 1
            mark(mbuf, 0, m_get, self.t, self.calls)
            status = c_get(comp, vr, cn, ptr)
            if status > 1:
                self._transfer_failed("fmi2GetReal", names, status)
            return whole.copy()

        def getter():
            v = reader()
            # the largest magnitude tells all values are usable (a NaN propagates to it, and
            # the comparison is then false; a dot product would be one operation less but
            # warns on overflow): two array operations, where min() and max() took twice the
            # time (measured: 3.6-4.5 against 7.6 us a call on the loaded machine)
            if not abs(v).max() <= VALUE_MAX:
                _check_finite(self.name, self.t, names, v)
            return v

        return PortGroup(self, names, setter, getter, reader)

    def do_step(self, t: float, h: float):
        self.calls += 1
        MARK.pack_into(self._mbuf, 0, self._m_step, t, self.calls)        # the call marker
        status = self._c_step(self._comp, t, h, 1)
        if status > 1:
            self._note_status(status)
            raise StepError(self.name, t, f"fmi2DoStep returned status {status} "
                            f"({_STATUS.get(status, '?')}){self._last_message()}")
        self.t = t + h

    def _last_message(self):
        # pythonfmu logs the exception text through the logger callback
        return f": {self.last_log}" if self.last_log else ""

    def _transfer_failed(self, function, names, status):
        self._note_status(status)
        shown = ", ".join(names[:4]) + (f", ... ({len(names)} variables)" if len(names) > 4 else "")
        raise StepError(self.name, self.t, f"{function}({shown}) returned "
                        f"{_STATUS.get(status, '?')}{self._last_message()}")

    def _note_status(self, status: int):
        if status >= 3:                 # error or fatal: the instance is unusable
            self.failed = True

    def _call(self, f, *args):
        from fmpy.fmi1 import FMICallException
        self.calls += 1
        self._mark(_CALL.get(f.__name__, 0))
        try:
            return f(*args)
        except FMICallException as e:
            self._note_status(e.status)
            raise StepError(self.name, self.t, f"{e.function} returned "
                            f"{_STATUS.get(e.status, e.status)}{self._last_message()}") from None

    @property
    def can_get_and_set_state(self) -> bool:
        """Whether the FMU declares fmi2GetFMUstate / fmi2SetFMUstate (``iterative`` needs them)."""
        return bool(self.md.coSimulation.canGetAndSetFMUstate)

    def _refuse_if_failed(self, function: str):
        # pythonfmu 0.7 has released the slave of an instance that reported an error: a call
        # into it (a state restored after a failed step) crashes the process
        if self.failed:
            raise StepError(self.name, self.t, f"{function} refused: the instance reported an "
                            f"error before{self._last_message()}")

    def _state_call(self, i: int, arg):
        """fmi2GetFMUstate (``i`` 0), fmi2SetFMUstate (1) or fmi2FreeFMUstate (2) with ``arg``
        (a pointer to the state handle, the handle, a pointer to it), one C call."""
        self.calls += 1
        MARK.pack_into(self._mbuf, 0, self._mcode + 9 + i, self.t, self.calls)
        status = self._c_state[i](self._c_comp, arg)
        if status > 1:
            self._note_status(status)
            raise StepError(self.name, self.t, f"{CALLS[9 + i]} returned "
                            f"{_STATUS.get(status, status)}{self._last_message()}")

    def get_state(self):
        """A new FMU state (fmi2GetFMUstate into a NULL handle: pythonfmu 0.7 makes a new
        state object at every call and would drop the one a non-NULL handle held without
        releasing it, so a state buffer is never reused)."""
        self._refuse_if_failed("fmi2GetFMUstate")
        s = ctypes.c_void_p()
        self._state_call(0, ctypes.byref(s))
        return s

    def set_state(self, s):
        self._refuse_if_failed("fmi2SetFMUstate")
        self._state_call(1, s)

    def free_state(self, s):
        if self.failed:                 # a released instance: nothing of it left to free
            return
        self._state_call(2, ctypes.byref(s))

    def terminate(self):
        """Terminate and free the instance; an instance that reported an error is left alone.

        FMI allows ``fmi2FreeInstance`` after ``fmi2Error``, but pythonfmu 0.7 releases the
        slave's Python objects when it reports an exception and again in ``fmi2FreeInstance``
        (and ``fmi2Terminate`` would call into the released object): the double release
        corrupts the heap of the process. Leaving a failed instance loaded costs its memory.
        """
        if self.failed or self.fmu is None or not getattr(self, "_comp", None):
            return
        try:
            self._call(self.fmu.terminate)
        finally:
            if not self.failed:
                self._mark(_CALL["fmi2FreeInstance"])
                self.fmu.freeInstance()
            self._comp = None               # terminated: a second call does nothing
            self._mark_idle()


_STATUS = {1: "warning", 2: "discard", 3: "error", 4: "fatal", 5: "pending"}

#: fmi2SetReal / fmi2GetReal as prototypes without argtypes (``fmi2Status f(...)``), called
#: with ctypes objects of the exact types: (fmi2Component, const fmi2ValueReference[],
#: size_t, fmi2Real[])
_RAW_CALL = ctypes.CFUNCTYPE(ctypes.c_int)
#: fmi2GetFMUstate / fmi2SetFMUstate / fmi2FreeFMUstate the same way: (fmi2Component,
#: fmi2FMUstate* or fmi2FMUstate)
_RAW_STATE = ctypes.CFUNCTYPE(ctypes.c_int)


#: the largest magnitude of a value an FMU may give: no signal of the model comes near it
#: (forces 1e5 N, their rates 1e8 N/s), and its square stays finite; beyond it (a controller
#: FMU returning 1e300) the next FMU's arithmetic overflows
VALUE_MAX = 1e150


def _check_finite(instance: str, t: float, names, values) -> None:
    """Raise StepError naming the first variable of ``names`` whose value is NaN, inf or
    beyond :data:`VALUE_MAX` in magnitude."""
    v = np.asarray(values, dtype=float)
    bad = np.nonzero(~(np.abs(np.nan_to_num(v, nan=np.inf)) <= VALUE_MAX))[0]
    if bad.size:
        i = int(bad[0])
        more = f" (and {bad.size - 1} more)" if bad.size > 1 else ""
        x = float(v[i])
        why = ("is not finite" if not np.isfinite(x) else
               f"is not finite in practice (beyond {VALUE_MAX:g} in magnitude)")
        raise StepError(instance, t, f"{names[i]} = {x:.6g} {why}{more}", not_finite=True)


_INT32 = (-2 ** 31, 2 ** 31 - 1)


def _check_value(name: str, var, value):
    """``value`` converted to the FMI type of ``var``, or ParameterError naming ``name``.

    Real: a finite number (not a boolean); Integer / Enumeration: a whole number within 32
    bits; Boolean: true or false; String: a string. A declared min/max bounds a number.
    """
    typ = var.type
    if typ == "Real":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{name} = {value!r}: the FMU declares it Real; give a number")
        x = float(value)
        if not math.isfinite(x):
            raise ParameterError(f"{name} = {value!r} is not a finite number")
    elif typ in ("Integer", "Enumeration"):
        if isinstance(value, bool) or not (isinstance(value, int) or
                                           (isinstance(value, float) and value.is_integer())):
            raise ParameterError(f"{name} = {value!r}: the FMU declares it {typ}; give a whole number")
        x = int(value)
        if not _INT32[0] <= x <= _INT32[1]:
            raise ParameterError(f"{name} = {value!r} is out of range; allowed "
                                 f"[{_INT32[0]}, {_INT32[1]}] (32-bit {typ})")
    elif typ == "Boolean":
        if not isinstance(value, bool):
            raise ParameterError(f"{name} = {value!r}: the FMU declares it Boolean; give true or false")
        return value
    elif typ == "String":
        if not isinstance(value, str):
            raise ParameterError(f"{name} = {value!r}: the FMU declares it String; give a quoted string")
        return value
    else:
        raise ParameterError(f"{name}: the FMU declares it of type {typ}, which cannot be set")
    lo = _declared(var, "min")
    hi = _declared(var, "max")
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        rng = f"[{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}]"
        raise ParameterError(f"{name} = {value!r} is out of the range the FMU declares; allowed {rng}")
    return x


def _declared(var, attr):
    v = getattr(var, attr, None)
    if v in (None, ""):
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


# --------------------------------------------------------------------------------------------
class ComponentInstance:
    """A :mod:`maglev.components` component driven through the same interface as an FMU.

    It behaves as the component's FMU does: a component that raises fails the step
    (:class:`StepError`, the FMU's fmi2Error), a status other than ``"ok"`` (the vehicle's
    ``"gap_closed"``, the FMU's logged warning) does not.
    """

    def __init__(self, component, name: str):
        self.comp = component
        self.name = name
        self.calls = 0
        self.t = 0.0
        self.vars = set(component.input_names()) | set(component.output_names())

    @property
    def input_names(self):
        return list(self.comp.input_names())

    @property
    def output_names(self):
        return list(self.comp.output_names())

    @property
    def parameter_names(self):
        return list(self.comp.parameter_names())

    def port_group(self, names) -> PortGroup:
        names = list(names)
        c = self.comp
        ins = [c.input_index.get(n) for n in names]
        outs = [c.output_index.get(n) for n in names]
        if any(i is None and o is None for i, o in zip(ins, outs)):
            bad = [n for n, i, o in zip(names, ins, outs) if i is None and o is None]
            raise ConfigError(f"{self.name} has no variable {bad[0]!r}")
        in_idx = np.array([i if i is not None else -1 for i in ins])
        out_idx = np.array([o if o is not None else -1 for o in outs])
        if ins == list(range(len(c.INPUTS))):      # every input in order: the component's
            in_idx = None                           # hot path (no index)

        def setter(values):
            self.calls += 1
            c.set_inputs(values, index=in_idx)

        def getter():
            self.calls += 1
            v = c.output_vector()[out_idx]         # (an index array: a new array)
            if not abs(v).max() <= VALUE_MAX:     # as FMUInstance's getter
                _check_finite(self.name, self.t, names, v)
            return v

        def reader():
            self.calls += 1
            return c.output_vector()[out_idx]

        return PortGroup(self, names, setter, getter, reader)

    def do_step(self, t, h):
        self.calls += 1
        try:
            self.comp.do_step(t, h)
        except Exception as e:              # a component error is an instance failure
            raise StepError(self.name, t, str(e)) from None
        # a status other than "ok" (the vehicle's "gap_closed") is what the FMU reports as a
        # warning while its step succeeds: the model keeps going and the master decides, so
        # the in-process run fails where the FMU run does, on the master's own gap check
        self.t = t + h

    can_get_and_set_state = True

    def get_state(self):
        self.calls += 1
        return self.comp.get_state()

    def set_state(self, s):
        self.calls += 1
        self.comp.set_state(s)

    def free_state(self, s):
        pass

    def terminate(self):
        pass
