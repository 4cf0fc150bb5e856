"""The cases of a study: a study name, the base configuration, the seeds and the options
turned into the list of cases, each with its key.

:func:`load_config` reads the base configuration (defaults, CONFIG file, ``--set``) and the
``[study.NAME]`` override tables, :func:`default_seeds` the ``[study] seeds`` of the file,
:func:`seed_list` the roughness seeds, and :func:`plan` one case per study, series, x value and
seed (the tables of :mod:`orchestrator.studies.cases`). A case's key (:func:`case_key`) is a
hash of its resolved configuration, the engine, the project's version (:func:`project_version`:
the digest of the code on the run path and the dependency versions,
:mod:`orchestrator.fmu.keys`) and the bytes of the data files it names (:data:`DATA_FILES`):
the result store (:mod:`orchestrator.studies.store`) serves a stored case by that key, so what
is already on disk is what has the key of a planned case. Nothing here imports Dask.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from maglev import config as mconfig
from maglev.errors import ConfigError

from . import cases as S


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
