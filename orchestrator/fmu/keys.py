"""The digest of everything that decides a result, and the small JSON caches keyed by it.

Every cache of a computed result is keyed by :func:`result_digest` (or, for a study case,
by :func:`code_digest` in its key and the FMUs' :func:`fmu_digest` stored beside it), so that
no result is served that other code, other FMU files, other libraries or other patched
constants would have computed differently:

* the project's code: every ``.py`` file of ``maglev/`` and ``fmus/`` and of ``orchestrator/``
  but for the modules of :data:`NOT_ON_RUN_PATH` (the command line, the studies' tables and
  reports: what they decide of a case, its configuration and engine, is in its key);
* the dependency versions (:data:`DEPENDENCIES`) and the Python version;
* the FMU files' bytes (a SHA-256 per file, kept per process by path, size and modification
  time, so that a key costs a ``stat`` per file once the file has been read);
* the ``maglev.*`` module constants that a calibration candidate has set in this process
  (:func:`note_patch`, :func:`patch_state`), read when the key is made.

The stability check of ``run --step`` (:mod:`.stability`) and the controlled method's loop
pilot (:mod:`.pilot`) each cost seconds, so both keep what they measured in a JSON file in
the FMU folder; a change of code, FMU, library or patch gives a new key there, and the old
entry is never read again.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

from maglev.control import registry as controllers

ROOT = Path(__file__).resolve().parents[2]

#: the modules of ``orchestrator/`` that no computed number depends on: the command line and
#: the API (a case's configuration, which they assemble, is in its key), the study tables, the
#: planning, result store, Dask session and reports of studies and criteria, the SSP export and
#: the convergence tables (tests/test_study_keys.py checks that a case never imports them);
#: paths below ``orchestrator/``, a folder standing for everything in it
NOT_ON_RUN_PATH = ("__main__.py", "api.py", "cli", "studies/study.py", "studies/cases.py",
                   "studies/plan.py", "studies/store.py", "studies/session.py",
                   "studies/report.py", "studies/criterion.py", "analysis/compare.py",
                   "studies/calibration.py", "fmu/ssp.py", "analysis/convergence.py")

#: the libraries whose version can change a result
DEPENDENCIES = ("numpy", "scipy", "control", "fmpy", "pythonfmu")

_files_memo: dict[tuple, str] = {}       # (path, size, mtime_ns) -> SHA-256 of the file
_code_memo: dict[tuple, str] = {}        # the source files' stamps -> the code digest
_deps_memo: list = []
_patched: dict[str, str] = {}            # "maglev.MODULE.NAME" -> repr of its original value


def code_files() -> list[Path]:
    """The source files that decide a result (see the module docstring), sorted."""
    files = sorted((ROOT / "maglev").rglob("*.py")) + sorted((ROOT / "fmus").rglob("*.py"))
    files += sorted(p for p in (ROOT / "orchestrator").rglob("*.py")
                    if on_run_path(p.relative_to(ROOT / "orchestrator").as_posix()))
    return files


def on_run_path(path: str) -> bool:
    """Whether the file ``path`` (below ``orchestrator/``, e.g. ``"cosim/run.py"``) can decide
    a result, i.e. is not one of :data:`NOT_ON_RUN_PATH` nor inside one of its folders."""
    return not any(path == p or path.startswith(p + "/") for p in NOT_ON_RUN_PATH)


def file_digest(path) -> str | None:
    """SHA-256 (hex) of the file's bytes, or None if it cannot be read; kept per process by
    the file's resolved path, size and modification time [ns]."""
    try:
        p = Path(path).resolve()
        st = p.stat()
        k = (str(p), st.st_size, st.st_mtime_ns)
        if k not in _files_memo:
            h = hashlib.sha256()
            with open(p, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
            _files_memo[k] = h.hexdigest()
        return _files_memo[k]
    except OSError:
        return None


def dependency_versions() -> dict:
    """``{name: version}`` of :data:`DEPENDENCIES` (``None``: not installed) and Python's."""
    if not _deps_memo:
        from importlib.metadata import PackageNotFoundError, version
        out = {"python": ".".join(map(str, sys.version_info[:3]))}
        for name in DEPENDENCIES:
            try:
                out[name] = version(name)
            except PackageNotFoundError:
                out[name] = None
        _deps_memo.append(out)
    return dict(_deps_memo[0])


def code_digest() -> str:
    """SHA-256 (hex) of the code that decides a result and of the dependency versions.

    Read when called: each source file is ``stat``-ed, and the files are read again only
    when one of them has changed (or was added or removed) since the last call."""
    files = code_files()
    stamps = []
    for f in files:
        try:
            st = f.stat()
            stamps.append((str(f), st.st_size, st.st_mtime_ns))
        except OSError:
            stamps.append((str(f), None, None))
    k = tuple(stamps)
    if k not in _code_memo:
        h = hashlib.sha256(json.dumps(dependency_versions(), sort_keys=True).encode())
        for f in files:
            h.update(f.relative_to(ROOT).as_posix().encode())
            h.update((file_digest(f) or "unreadable").encode())
        _code_memo.clear()
        _code_memo[k] = h.hexdigest()
    return _code_memo[k]


def fmu_files(fmus: dict, controller_kind: str | None = None, controller_fmu=None) -> list[str]:
    """The FMU files a run uses: ``fmus``' values, a foreign controller's (``controller_fmu``,
    or a ``controller.kind`` that is a path), sorted, each once."""
    files = {str(v) for v in (fmus or {}).values()}
    if controller_fmu is not None:
        files.add(str(controller_fmu))
    elif controller_kind is not None and not controllers.is_shipped(controller_kind):
        files.add(str(controller_kind))
    return sorted(files)


def fmu_digest(fmus: dict, controller_kind: str | None = None, controller_fmu=None) -> str | None:
    """SHA-256 (hex) of the bytes of the FMU files a run uses (:func:`fmu_files`); None when
    it uses none (the monolithic reference, an in-process run). A file that cannot be read
    counts by its name only, so that it gets a key and the run says what is wrong with it."""
    files = fmu_files(fmus, controller_kind, controller_fmu)
    if not files:
        return None
    return digest([[Path(f).name, file_digest(f)] for f in files])


def note_patch(dotted: str, original) -> None:
    """Record that the module constant ``dotted`` (``maglev.MODULE.NAME``) is set in this
    process, with the value it had before (:func:`orchestrator.studies.workers._patched` calls it)."""
    _patched.setdefault(dotted, repr(original))


def patch_state() -> dict:
    """``{dotted name: repr of its value}`` of the patched module constants whose value now
    differs from the one they had before the first patch (read now)."""
    import importlib
    out = {}
    for dotted, orig in _patched.items():
        mod_name, _, attr = dotted.rpartition(".")
        try:
            cur = repr(getattr(importlib.import_module(mod_name), attr))
        except (ImportError, AttributeError):
            cur = None
        if cur != orig:
            out[dotted] = cur
    return out


def result_digest(*parts, fmus: dict | None = None, controller_kind: str | None = None,
                  controller_fmu=None) -> str:
    """The key of a result that depends on ``parts`` (JSON-able; floats as their repr) and
    on everything :func:`code_digest`, :func:`fmu_digest` and :func:`patch_state` cover,
    all read now."""
    return digest(code_digest(), patch_state(), fmu_digest(fmus, controller_kind, controller_fmu),
                  *parts)


def digest(*parts) -> str:
    """SHA-256 of the JSON of ``parts`` (sorted keys; floats as their repr by the caller)."""
    blob = json.dumps(list(parts), sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def read_cache(path) -> dict:
    """The cache at ``path``, or an empty one (missing or unreadable: it only costs time)."""
    try:
        out = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    return out if isinstance(out, dict) else {}


#: the entries a cache file keeps (the newest): a code change gives every key anew, and
#: the old entries are never read again
CACHE_ENTRIES = 256


def write_cache(path, cache: dict) -> None:
    """Write ``cache`` to ``path`` atomically, its newest :data:`CACHE_ENTRIES` entries
    (insertion order); a folder that cannot be written is left alone."""
    if len(cache) > CACHE_ENTRIES:
        cache = dict(list(cache.items())[-CACHE_ENTRIES:])
    try:
        from maglev.report import atomic_write
        atomic_write(Path(path), lambda fh: json.dump(cache, fh))
    except Exception:           # a cache that cannot be written only costs time
        pass
