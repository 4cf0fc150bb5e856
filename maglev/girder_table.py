"""A line of girders from a table: the two forms and their checks (issue 21, item 1).

Beside the uniform ``[guideway]`` keys (``girders`` identical girders), a line can be given
girder by girder, in order along the track:

TOML, a list of groups::

    [[groups]]
    count = 120                 # girders in the group, >= 1
    span_m = 25.0               # 5 .. 200
    spans_per_girder = 1        # 1 (simple) | 2 | 3 (continuous)
    deflection_ratio = 1500     # 100 .. 20000, or EI_Nm2 = 1.17e11 (not both; neither: 1500)
    mass_per_length_kg_m = 0    # 0: Table 2 (at the girder's deflection ratio); else 10 .. 1e6
    damping_ratio = 0.01        # 0 .. 0.5

(``count`` and ``span_m`` are required, the others default as the uniform keys do); CSV, one
girder per line, with the header
``span_m,spans_per_girder,deflection_ratio,EI_Nm2,mass_per_length_kg_m,damping_ratio`` (the
same meanings; exactly one of ``deflection_ratio`` and ``EI_Nm2`` given, the other empty).

Every entry is checked, and a bad one is refused with one line naming it (the group and key,
or the file, line and column) and its allowed range: :class:`~maglev.errors.ConfigError` or
:class:`~maglev.errors.DataFileError` (exit 2). A girder given by ``EI_Nm2`` has the
deflection ratio ``48 EI / (P L^2)`` (P = 359 kN, :func:`maglev.parameters.girder_EI`), which
sets its Table 2 mass when none is given.

In the configuration: ``[guideway] table = "line.csv"`` (relative to the configuration file)
or ``[[guideway.groups]]``, instead of the uniform girder keys (:func:`girders_of_config`);
``guideway.modes_per_span`` applies to every girder, ``guideway.table_deflection_ratio`` (the
criterion's search) sets every girder's deflection ratio. The guideway FMU takes the resolved
girders as one String parameter (:func:`encode`, :func:`decode`).
"""

from __future__ import annotations

import dataclasses
import math
import os

from .config import MAX_GIRDERS, MAX_SPANS, check_table_keys
from .errors import ConfigError, DataFileError, MaglevError
from .parameters import GirderParams, girder_EI

#: the keys of a group (and columns of the CSV, without ``count``): (default, lo, hi, unit)
KEYS = {
    "count": (None, 1, MAX_GIRDERS, ""),
    "span_m": (None, 5.0, 200.0, "m"),
    "spans_per_girder": (1, 1, 3, ""),
    "deflection_ratio": (None, 100.0, 20000.0, ""),
    "EI_Nm2": (None, 1e3, 1e15, "N m^2"),
    "mass_per_length_kg_m": (0.0, 10.0, 1e6, "kg/m"),
    "damping_ratio": (0.01, 0.0, 0.5, ""),
}
INTEGER_KEYS = ("count", "spans_per_girder")
CSV_COLUMNS = ("span_m", "spans_per_girder", "deflection_ratio", "EI_Nm2",
               "mass_per_length_kg_m", "damping_ratio")


def _girder(entry: dict, where: str, err, default_dr=None) -> GirderParams:
    """The girder of one checked entry (``where``: its name for a message; ``err``: the
    error class to raise; ``default_dr``: the deflection ratio when neither it nor EI is
    given, None to require one)."""
    for key, value in entry.items():
        lo, hi, unit = KEYS[key][1:]
        u = f" {unit}" if unit else ""
        if key in INTEGER_KEYS:
            if isinstance(value, bool) or not isinstance(value, int):
                raise err(f"{where}.{key} must be an integer, got {value!r}")
        elif isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            raise err(f"{where}.{key} must be a finite number, got {value!r}")
        if key == "mass_per_length_kg_m" and value == 0:
            continue
        if not lo <= value <= hi:
            more = ", or 0 (from Table 2)" if key == "mass_per_length_kg_m" else ""
            raise err(f"{where}.{key} = {value:g}{u} is out of range; allowed "
                      f"[{lo:g}, {hi:g}]{u}{more}")
    dr, ei = entry.get("deflection_ratio"), entry.get("EI_Nm2")
    if dr is None and ei is None:
        dr = default_dr
    if (dr is None) == (ei is None):
        raise err(f"{where}: give exactly one of deflection_ratio and EI_Nm2 "
                  f"({'both' if dr is not None else 'neither'} given)")
    span = float(entry["span_m"])
    if dr is None:
        dr = ei / girder_EI(span, 1.0)            # EI = P L^2 DR / 48 is linear in DR
        if not 100.0 <= dr <= 20000.0:
            raise err(f"{where}.EI_Nm2 = {ei:g} N m^2 gives the deflection ratio {dr:.4g} "
                      f"for span_m = {span:g} m; allowed [100, 20000]")
    mass = entry.get("mass_per_length_kg_m", 0.0) or None
    try:
        return GirderParams(span_m=span, n_spans=int(entry.get("spans_per_girder", 1)),
                            deflection_ratio=float(dr), damping_ratio=float(
                                entry.get("damping_ratio", 0.01)),
                            mass_per_length=mass, EI=None if ei is None else float(ei))
    except MaglevError as e:            # (a combination the single checks above let through)
        raise err(f"{where}: {e}") from None


def _check_length(girders, where, err):
    n_spans = sum(g.n_spans for g in girders)
    if len(girders) > MAX_GIRDERS or n_spans > MAX_SPANS:
        raise err(f"{where}: {len(girders)} girders of {n_spans} spans in all; allowed at most "
                  f"{MAX_GIRDERS} girders and {MAX_SPANS} spans (the guideway FMU's midspan "
                  f"outputs)")
    return tuple(girders)


def _override(entry: dict, deflection_ratio) -> dict:
    """The entry with every girder's deflection ratio set (its EI then follows from it)."""
    if deflection_ratio is None:
        return entry
    e = {k: v for k, v in entry.items() if k not in ("deflection_ratio", "EI_Nm2")}
    e["deflection_ratio"] = float(deflection_ratio)
    return e


def girders_from_groups(groups, where: str = "guideway.groups",
                        deflection_ratio: float | None = None) -> tuple[GirderParams, ...]:
    """The girders of a TOML list of groups, in order (each group's girders ``count`` times).

    Raises
    ------
    ConfigError
        An empty list, a group that is not a table, an unknown or missing key, a value of the
        wrong type or out of range, both or neither of ``deflection_ratio`` and ``EI_Nm2``, a
        line of more than 500 girders or 600 spans.
    """
    if not isinstance(groups, list) or not groups:
        raise ConfigError(f"{where} must be a non-empty list of tables ([[groups]]), got "
                          f"{groups!r}")
    girders = []
    for i, g in enumerate(groups, start=1):
        name = f"{where}[{i}]"
        if not isinstance(g, dict):
            raise ConfigError(f"{name} must be a table, got {g!r}")
        unknown = sorted(set(g) - set(KEYS))
        if unknown:
            raise ConfigError(f"{name}: unknown key {unknown[0]!r}; valid keys: "
                              f"{', '.join(KEYS)}")
        for key in ("count", "span_m"):
            if key not in g:
                raise ConfigError(f"{name}: {key} is required")
        one = _girder(_override(dict(g), deflection_ratio), name, ConfigError,
                      default_dr=1500.0)
        girders += [one] * g["count"]
        if len(girders) > MAX_GIRDERS:
            break
    return _check_length(girders, where, ConfigError)


def _number(text: str):
    try:
        v = float(text)
    except ValueError:
        return text
    return int(v) if v.is_integer() and "." not in text and "e" not in text.lower() else v


def girders_from_csv(path, deflection_ratio: float | None = None) -> tuple[GirderParams, ...]:
    """The girders of a CSV file, one a line (see the module docstring); blank lines and
    ``#`` comments are ignored.

    Raises
    ------
    DataFileError
        A missing or unreadable file, a wrong header, a line of another column count, an
        entry that is not a number or out of range (naming the line and column), no girder,
        more than 500 girders or 600 spans.
    """
    name = os.fspath(path)
    where = f"girder table {name}"
    try:
        with open(name, encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except FileNotFoundError:
        raise DataFileError(f"{where}: not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataFileError(f"{where}: cannot be read ({exc.__class__.__name__})") from None
    header = None
    girders = []
    for lineno, raw in enumerate(lines, start=1):
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        fields = [f.strip() for f in text.split(",")]
        if header is None:
            if tuple(fields) != CSV_COLUMNS:
                raise DataFileError(f"{where}: line {lineno}: the header must be "
                                    f"{','.join(CSV_COLUMNS)}")
            header = fields
            continue
        if len(fields) != len(header):
            raise DataFileError(f"{where}: line {lineno}: {len(fields)} columns; expected "
                                f"{len(header)} ({','.join(header)})")
        entry = {}
        for key, f in zip(header, fields):
            if f == "" and key in ("deflection_ratio", "EI_Nm2"):
                continue
            v = _number(f)
            if isinstance(v, str):
                raise DataFileError(f"{where}: line {lineno}: {key} = {f!r} is not a number")
            entry[key] = v
        girders.append(_girder(_override(entry, deflection_ratio),
                               f"{where}: line {lineno}: girder", DataFileError))
        if len(girders) > MAX_GIRDERS:
            break
    if not girders:
        raise DataFileError(f"{where}: no girder (a header and one line per girder)")
    return _check_length(girders, where, DataFileError)


def girders_of_config(cfg: dict) -> tuple[GirderParams, ...] | None:
    """The girders of a configuration's table (``guideway.table`` or ``guideway.groups``),
    with ``guideway.modes_per_span`` and ``guideway.table_deflection_ratio`` applied; None
    for the uniform line of the ``[guideway]`` keys.

    Raises
    ------
    ConfigError, DataFileError
        One line naming the bad entry (see :func:`girders_from_groups`,
        :func:`girders_from_csv`) or a uniform key beside the table
        (:func:`maglev.config.check_table_keys`).
    """
    g = cfg["guideway"]
    check_table_keys(g)
    if not (g.get("table") or g.get("groups")):
        return None
    dr = g.get("table_deflection_ratio", 0.0) or None
    girders = (girders_from_csv(g["table"], dr) if g.get("table")
               else girders_from_groups(g["groups"], deflection_ratio=dr))
    mps = int(g.get("modes_per_span", 6))
    if mps != 6:
        girders = tuple(dataclasses.replace(x, modes_per_span=mps) for x in girders)
    return girders


#: the fields of one row of :func:`encode`'s text
TEXT_FIELDS = ("count", "span_m", "spans_per_girder", "deflection_ratio", "EI_Nm2",
               "mass_per_length_kg_m", "damping_ratio", "modes_per_span")


def encode(girders) -> str:
    """The girders as the guideway FMU's ``girder_table`` String parameter: one row per run
    of equal girders, ``count,span_m,spans_per_girder,deflection_ratio,EI_Nm2,
    mass_per_length_kg_m,damping_ratio,modes_per_span``, rows separated by ``;`` (one line of
    text: an SSP parameter value keeps it as it is), every number resolved and exact
    (``repr``), so that :func:`decode` gives the same girders."""
    rows, prev, n = [], None, 0
    for g in list(girders) + [None]:
        if g == prev:
            n += 1
            continue
        if prev is not None:
            rows.append(",".join([str(n), repr(prev.span_m), str(prev.n_spans),
                                  repr(prev.deflection_ratio), repr(prev.EI),
                                  repr(prev.mass_per_length), repr(prev.damping_ratio),
                                  str(prev.modes_per_span)]))
        prev, n = g, 1
    return ";".join(rows)


def decode(text: str, where: str = "girder_table") -> tuple[GirderParams, ...]:
    """The girders of :func:`encode`'s text; ``()`` for an empty text.

    Raises
    ------
    ParameterError
        A row of another field count, a field that is not a number, a value out of range
        (one line naming ``where``, the row and the field), more than 500 girders or 600
        spans.
    """
    from .errors import ParameterError
    girders = []
    for i, row in enumerate(r for r in text.split(";") if r.strip()):
        f = row.split(",")
        if len(f) != len(TEXT_FIELDS):
            raise ParameterError(f"{where}: row {i + 1} has {len(f)} fields; expected "
                                 f"{len(TEXT_FIELDS)} ({','.join(TEXT_FIELDS)})")
        try:
            n, ns, mps = int(f[0]), int(f[2]), int(f[7])
            span, dr, ei, m, z = (float(f[k]) for k in (1, 3, 4, 5, 6))
        except ValueError:
            raise ParameterError(f"{where}: row {i + 1}: a field is not a number "
                                 f"({row!r})") from None
        if not 1 <= n <= MAX_GIRDERS:
            raise ParameterError(f"{where}: row {i + 1}: count = {n} is out of range; "
                                 f"allowed [1, {MAX_GIRDERS}]")
        try:
            one = GirderParams(span_m=span, n_spans=ns, deflection_ratio=dr, damping_ratio=z,
                               mass_per_length=m, EI=ei, modes_per_span=mps)
        except MaglevError as e:
            raise ParameterError(f"{where}: row {i + 1}: {e}") from None
        girders += [one] * n
        if len(girders) > MAX_GIRDERS:
            break
    return _check_length(girders, where, ParameterError) if girders else ()
