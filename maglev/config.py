"""Run configuration: TOML tables, defaults, ``--set KEY=VALUE`` overrides, range checks.

The same keys serve every command (``reference``, ``run``, ``export-ssp``)::

    [train]      cars, speed_kmh, load ("empty"|"normal"|"full"), car_spacing_m
    [vehicle]    magnet ("linear"|"nonlinear": the magnet linearised at its operating point,
                 or force mu0 N^2 A i^2 / (4 z^2) with the inductance mu0 N^2 A / (2 z))
    [guideway]   girders (1..500, girders x spans_per_girder <= 600), spans_per_girder (1|2|3),
                 span_m, deflection_ratio, damping_ratio,
                 rigid (true = firm ground, no deflection), modes_file (optional),
                 modes_per_span, mass_per_length_kg_m (0 = Table 2), lead_in_m (0 = auto),
                 lead_out_m; or a line from a girder table (maglev.girder_table): table (a
                 CSV, relative to the TOML file) or groups ([[guideway.groups]]), instead of
                 the girder keys girders .. modes_file; table_deflection_ratio (0 = the table's)
    [roughness]  level ("file"|"none"|"fair"|"normal"|"poor"; default "file" when a file is
                 given, else "normal"), seed, file (CSV x_m,z_m; optional), psd ("fra-white"|"fra")
    [controller] kind (a shipped controller of maglev.control.registry, default the LQG, or
                 the path of a controller FMU), preset ("paper"|"robust": the LQG's),
                 softness (-1 = the preset's), parameters (table: the PID's gains by name,
                 or a foreign controller FMU's parameters)
    [cosim]      method, step_s, rtol, atol, min_step_s, max_step_s, loop_rtol, controller_period_s,
                 tolerance, max_iterations, fmu_timeout_s
    [output]     sample_step_s

The ``[study]`` table belongs to the ``study`` and ``criterion`` commands: its own key
``seeds`` (:data:`STUDY_SCHEMA`, :func:`study_options`) beside its ``[study.NAME]`` tables
(docs/studies.md); it is not part of a run's configuration.

An unknown table or key, a value of the wrong type or out of range is refused with a
one-line :class:`~maglev.errors.ConfigError` / :class:`~maglev.errors.ParameterError` naming it.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

from .control.registry import CONTROLLERS, DEFAULT_KIND, FOREIGN_KIND, allowed_text
from .errors import ConfigError, ParameterError, check_choice, check_range

#: the longest line: girders, spans per girder, and spans in all (the guideway FMU declares
#: MAX_SPANS midspan outputs; reading its modelDescription costs about 0.05 ms per variable,
#: so the count is what a line of 500 simple spans needs, not 500 x 3)
MAX_GIRDERS = 500
MAX_SPANS_PER_GIRDER = 3
MAX_SPANS = 600

# key: (default, type, check[, sentinel]) ; check is (lo, hi[, "open-lo"]) for numbers, a tuple
# of choices for strings; sentinel is (value, meaning): the one value outside the range that
# stands for an automatic choice
SCHEMA: dict[str, dict[str, tuple]] = {
    "train": {
        "cars": (2, int, (1, 4)),
        "speed_kmh": (110.0, float, (0.0, 500.0, "open-lo")),
        "load": ("normal", str, ("empty", "normal", "full")),
        "car_spacing_m": (13.5, float, (7.2, 100.0, "open-lo")),
    },
    "vehicle": {
        "magnet": ("linear", str, ("linear", "nonlinear")),
    },
    "guideway": {
        "girders": (6, int, (1, MAX_GIRDERS)),    # and girders * spans_per_girder <= MAX_SPANS
        "spans_per_girder": (1, int, (1, MAX_SPANS_PER_GIRDER)),
        "span_m": (25.0, float, (5.0, 200.0)),
        "deflection_ratio": (1500.0, float, (100.0, 20000.0)),
        "damping_ratio": (0.01, float, (0.0, 0.5)),
        "rigid": (False, bool, None),
        "modes_file": ("", str, None),
        "modes_per_span": (6, int, (1, 60)),
        "mass_per_length_kg_m": (0.0, float, (10.0, 1e6), (0.0, "from Table 2")),
        "lead_in_m": (0.0, float, (0.0, 10000.0)),
        "lead_out_m": (10.0, float, (0.0, 10000.0)),
        # a line of girders from a table (maglev.girder_table): a CSV file, or TOML groups
        # ([[guideway.groups]]); either replaces the uniform girder keys above
        "table": ("", str, None),
        "groups": ([], list, None),
        # with a table: every girder at this deflection ratio (criterion's search), 0: the table's
        "table_deflection_ratio": (0.0, float, (100.0, 20000.0), (0.0, "the table's")),
    },
    "roughness": {
        # "": not set; resolve() makes it "file" when a file is given, else "normal"
        "level": ("", str, ("", "file", "none", "fair", "normal", "poor")),
        "seed": (1, int, (0, 2 ** 31 - 1)),      # FMI and SSP integers are 32-bit signed
        "file": ("", str, None),
        "psd": ("fra-white", str, ("fra-white", "fra")),
    },
    "controller": {
        "kind": (DEFAULT_KIND, str, None),          # a registry kind | a controller FMU's path
        "preset": ("paper", str, ("paper", "robust")),
        "softness": (-1.0, float, (0.0, 1.0), (-1.0, "the preset's")),
        "parameters": ({}, dict, None),
    },
    "cosim": {
        "method": ("loop", str, None),               # checked against the orchestrator's registry
        "step_s": (0.0, float, (0.0, 0.1)),          # 0 = the method's default
        # loop / controlled: relative and absolute tolerance (0: the method's own default)
        "rtol": (0.0, float, (1e-8, 1.0), (0.0, "the method's default")),
        "atol": (0.0, float, (1e-10, 1.0), (0.0, "the method's default")),
        "min_step_s": (1e-5, float, (1e-7, 0.1)),    # loop / controlled: smallest step
        "max_step_s": (0.05, float, (1e-4, 0.1)),    # loop / controlled: largest step
        # loop / controlled: the loop pilot's peak-gap error (0 = no pilot)
        "loop_rtol": (-1.0, float, (0.0, 0.1), (-1.0, "the method's default")),
        "controller_period_s": (0.0, float, (0.0, 0.1)),
        "tolerance": (1e-6, float, (1e-14, 1.0)),
        "max_iterations": (10, int, (1, 1000)),
        # the time limit of one FMU call: a call beyond it is a hung FMU (the run fails)
        "fmu_timeout_s": (60.0, float, (0.0, 86400.0, "open-lo")),
    },
    "output": {
        "sample_step_s": (0.001, float, (1e-5, 0.1)),
    },
}


#: the roughness realisations a study or criterion runs by default, and the most allowed
MAX_SEEDS = 1000
#: the ``[study]`` table's own keys (its sub-tables are the ``[study.NAME]`` overrides):
#: ``seeds``, the roughness seeds every case runs over when ``--seeds`` is not given (4: a
#: finding is judged on the mean over realisations, not on one profile; 1: the configured
#: ``roughness.seed`` alone)
STUDY_SCHEMA: dict[str, tuple] = {
    "seeds": (4, int, (1, MAX_SEEDS)),
}


def study_options(table: dict | None, *, where: str = "") -> dict:
    """The ``[study]`` table's own keys with their defaults, checked; its sub-tables
    (``[study.NAME]``, dicts) are left out, for the study command.

    Raises
    ------
    ConfigError, ParameterError
        A key that is neither in :data:`STUDY_SCHEMA` nor a table, or a value out of range
        (``study.seeds = 0 is out of range; allowed [1, 1000]``).
    """
    out = {k: v[0] for k, v in STUDY_SCHEMA.items()}
    for key, value in (table or {}).items():
        if isinstance(value, dict):
            continue
        if key not in STUDY_SCHEMA:
            raise ConfigError(f"unknown configuration key study.{key}{where}; valid keys of "
                              f"[study]: {', '.join(STUDY_SCHEMA)}, or a [study.NAME] table")
        _, typ, check = STUDY_SCHEMA[key]
        out[key] = _coerce(f"study.{key}", value, typ, check)
    return out


def defaults() -> dict:
    """The paper's baseline: every key at its default."""
    return {t: {k: copy.deepcopy(v[0]) for k, v in keys.items()} for t, keys in SCHEMA.items()}


_UNITS = {"kmh": "km/h", "kg_m": "kg/m", "m": "m", "s": "s"}


def _unit(name: str) -> str:
    """The unit a key's name ends with (``speed_kmh`` -> km/h, ``mass_per_length_kg_m`` -> kg/m)."""
    for suffix in ("kg_m", "kmh", "m", "s"):
        if name.endswith("_" + suffix):
            return _UNITS[suffix]
    return ""


def _num(v) -> str:
    """A number for a message, short even when huge (1e308, not its 309 digits)."""
    return f"{v:g}" if isinstance(v, float) else (str(v) if abs(v) < 10 ** 12 else f"{v:.6g}")


def _coerce(name: str, value, typ, check, sentinel=None):
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false, got {value!r}")
        return value
    if typ is int:
        if isinstance(value, bool) or not (isinstance(value, int) or
                                           (isinstance(value, float) and value.is_integer())):
            raise ConfigError(f"{name} must be an integer, got {value!r}")
        lo, hi = check[0], check[1]
        if not lo <= value <= hi:
            raise ParameterError(f"{name} = {_num(value)} is out of range; allowed [{lo}, {hi}]")
        return int(value)
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name} must be a number, got {value!r}")
        if sentinel is not None and value == sentinel[0]:
            return float(value)
        lo, hi = check[0], check[1]
        unit = _unit(name)
        try:
            check_range(name, value, lo, hi, unit=unit, lo_open=len(check) > 2)
        except ParameterError as e:
            if sentinel is None:
                raise
            raise ParameterError(f"{e}, or {sentinel[0]:g} ({sentinel[1]})") from None
        return float(value)
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {value!r}")
        if check is not None:
            check_choice(name, value, check)
        return value
    if typ is list:
        if not isinstance(value, list):
            raise ConfigError(f"{name} must be a list of tables ([[{name}]]), got {value!r}")
        return copy.deepcopy(value)
    if typ is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{name} must be a table, got {value!r}")
        return dict(value)
    raise AssertionError(typ)


def merge(base: dict, overrides: dict, *, where: str = "") -> dict:
    """Return ``base`` updated by ``overrides`` (a nested dict), checking every key and value."""
    out = copy.deepcopy(base)
    for table, keys in overrides.items():
        if table not in SCHEMA:
            raise ConfigError(f"unknown configuration table [{table}]{where}; "
                              f"valid tables: {', '.join(SCHEMA)}")
        if not isinstance(keys, dict):
            raise ConfigError(f"[{table}]{where} must be a table of keys")
        for key, value in keys.items():
            name = f"{table}.{key}"
            if key not in SCHEMA[table]:
                raise ConfigError(f"unknown configuration key {name}{where}; valid keys of "
                                  f"[{table}]: {', '.join(SCHEMA[table])}")
            _, typ, check, *sentinel = SCHEMA[table][key]
            value = _coerce(name, value, typ, check, *sentinel)
            if typ is dict:                 # tables merge key by key (--set controller.parameters.kp=1)
                value = {**out[table][key], **value}
            out[table][key] = value
    return out


def parse_set(items) -> dict:
    """``["train.speed_kmh=80", ...]`` to a nested dict; values are TOML literals or bare strings."""
    over: dict = {}
    for item in items or ():
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. train.speed_kmh=80")
        key, raw = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if len(parts) < 2:
            raise ConfigError(f"--set {item!r}: KEY must be TABLE.KEY, e.g. train.speed_kmh")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        d = over
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = value
    # controller.parameters.NAME=V arrives as a nested table
    return over


def check_config_path(path) -> None:
    """Refuse an empty CONFIG argument (``Path("")`` is ``"."``: the message would name a
    folder instead of the empty argument)."""
    if path is not None and not str(path).strip():
        raise ConfigError("the configuration file (CONFIG) is empty; give a TOML file, or "
                          "leave it out for the paper's baseline")


def read_toml(path) -> dict:
    """The tables of a TOML file; :class:`ConfigError` (one line) if it is missing or invalid."""
    check_config_path(path)
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"configuration file {str(p)!r} not found")
    try:
        return tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"configuration file {str(p)!r} is not valid TOML: {e}") from None


def load(path: str | Path | None = None, sets=None, *, own_tables=()) -> dict:
    """Resolved configuration: defaults, then the TOML file, then the ``--set`` overrides.

    ``own_tables``: tables of the file that belong to a command (``study``), left out here.

    Relative file paths in the configuration (``modes_file``, ``roughness.file``) are resolved
    against the directory of the TOML file.
    """
    cfg = defaults()
    check_config_path(path)
    if path is not None:
        p = Path(path)
        data = {k: v for k, v in read_toml(p).items() if k not in own_tables}
        cfg = merge(cfg, data, where=f" in {p.name}")
        for table, key in (("guideway", "modes_file"), ("guideway", "table"),
                           ("roughness", "file")):
            f = cfg[table][key]
            if f and not Path(f).is_absolute():
                cfg[table][key] = str((p.parent / f).resolve())
        k = cfg["controller"]["kind"]
        if k not in CONTROLLER_KINDS and not Path(k).is_absolute():
            cfg["controller"]["kind"] = str((p.parent / k).resolve())
    cfg = merge(cfg, parse_set(sets), where=" (--set)")
    return resolve(cfg)


def resolve(cfg: dict) -> dict:
    """Resolve the automatic values that depend on other keys, in place; returns ``cfg``.

    ``roughness.level`` not set: ``"file"`` (the file as given) when ``roughness.file`` is set,
    else ``"normal"``. ``"file"`` without a file is refused. Idempotent.
    """
    g = cfg["guideway"]
    check_table_keys(g)
    n = g["girders"] * g["spans_per_girder"]
    if n > MAX_SPANS:
        raise ConfigError(f"guideway.girders * guideway.spans_per_girder = {g['girders']} * "
                          f"{g['spans_per_girder']} = {n} spans exceeds {MAX_SPANS} (the guideway "
                          f"FMU's midspan outputs); allowed girders <= "
                          f"{MAX_SPANS // g['spans_per_girder']} of {g['spans_per_girder']} spans")
    r = cfg["roughness"]
    if r["level"] == "":
        r["level"] = "file" if r["file"] else "normal"
    elif r["level"] == "file" and not r["file"]:
        raise ConfigError("roughness.level = 'file' uses roughness.file as given, but no "
                          "roughness.file is set")
    return cfg


#: the uniform girder keys that a girder table replaces (refused beside one unless at default)
TABLE_EXCLUSIVE = ("girders", "spans_per_girder", "span_m", "deflection_ratio", "damping_ratio",
                   "mass_per_length_kg_m", "modes_file")


def has_table(cfg: dict) -> bool:
    """Whether the line is a girder table (``guideway.table`` or ``guideway.groups``)."""
    g = cfg["guideway"]
    return bool(g.get("table") or g.get("groups"))


def check_table_keys(g: dict) -> None:
    """Refuse a girder table beside a uniform girder key that is not at its default, both
    forms of the table at once, and ``table_deflection_ratio`` without a table (one line).
    The table's own entries are checked where it is read (:mod:`maglev.girder_table`)."""
    table, groups = g.get("table", ""), g.get("groups", [])
    if table and groups:
        raise ConfigError("guideway.table and guideway.groups both give the girders; give one "
                          "of them (a CSV file or [[guideway.groups]])")
    if not (table or groups):
        if g.get("table_deflection_ratio", 0.0):
            raise ConfigError("guideway.table_deflection_ratio is for a girder table "
                              "(guideway.table or [[guideway.groups]]); use "
                              "guideway.deflection_ratio")
        return
    which = "guideway.table" if table else "guideway.groups"
    for key in TABLE_EXCLUSIVE:
        if g.get(key, SCHEMA["guideway"][key][0]) != SCHEMA["guideway"][key][0]:
            raise ConfigError(f"guideway.{key} = {g[key]!r} and {which} both describe the "
                              f"girders; the table gives every girder's span, spans, stiffness, "
                              f"mass and damping (leave guideway.{key} out, or the table)")


#: the kinds of the shipped controllers (a live view of :data:`maglev.control.registry.CONTROLLERS`);
#: any other ``controller.kind`` is a controller FMU's path
CONTROLLER_KINDS = CONTROLLERS.keys()


def controller_kind(cfg: dict) -> str:
    """A shipped controller's kind (:mod:`maglev.control.registry`) or ``"fmu"`` (a foreign
    controller FMU at ``controller.kind``).

    Raises
    ------
    ConfigError
        For a kind that is neither a shipped controller nor an existing ``.fmu`` file.
    """
    k = cfg["controller"]["kind"]
    if k in CONTROLLER_KINDS:
        return k
    p = Path(k)
    if p.suffix.lower() != ".fmu" or not p.is_file():
        raise ConfigError(f"controller.kind = {k!r}: allowed {allowed_text()} or the path of "
                          f"an existing controller .fmu file")
    return FOREIGN_KIND
