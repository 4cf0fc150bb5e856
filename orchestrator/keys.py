"""Keys and small JSON caches of results that depend on a configuration and the FMU files.

The stability check of ``run --step`` (:mod:`.stability`) and the controlled method's loop
pilot (:mod:`.pilot`) each cost seconds and depend only on part of the configuration and on
the FMU files, so both keep what they measured in a JSON file in the FMU folder, keyed by a
digest of what it depends on: a rebuilt or replaced FMU (another size or modification time)
gets a new key.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path


def fmu_stamps(fmus: dict, controller_kind: str, controller_fmu=None) -> list:
    """``[path, size, mtime_ns]`` of the run's FMU files (a foreign controller's too)."""
    files = sorted(map(str, fmus.values()))
    if controller_fmu is not None:
        files.append(str(controller_fmu))
    elif controller_kind not in ("lqg", "pid"):
        files.append(controller_kind)
    stamp = []
    for f in files:
        try:
            st = Path(f).stat()
            stamp.append([f, st.st_size, st.st_mtime_ns])
        except OSError:
            stamp.append([f, None, None])
    return stamp


def digest(*parts) -> str:
    """SHA-256 of the JSON of ``parts`` (sorted keys; floats as their repr by the caller)."""
    blob = json.dumps(list(parts), sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def read_cache(path) -> dict:
    """The cache at ``path``, or an empty one (missing or unreadable: it only costs time)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}


def write_cache(path, cache: dict) -> None:
    """Write ``cache`` to ``path`` atomically; a folder that cannot be written is left alone."""
    try:
        from maglev.report import atomic_write
        atomic_write(Path(path), lambda fh: json.dump(cache, fh))
    except Exception:           # a cache that cannot be written only costs time
        pass
