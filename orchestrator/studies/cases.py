"""The paper's parametric studies (section 4, Figs. 6-12) as data: one table per study.

A study is a set of *series* (one line in its figure) run over the values of one *x* key
(the figure's abscissa, speed for every figure but Fig. 12). Every case is the resolved
configuration: the defaults (or the CONFIG file and ``--set``), then the study's ``set``, then
the series' ``set``, then the x value, then the roughness seed. Nothing here is code: each
table can be overridden from the configuration file by a ``[study.NAME]`` table with the same
keys (``x_key``, ``x_values``, ``set``, ``series``, ``engine``), e.g.::

    [study.speed]
    x_values = [40, 80, 120]
    set = { "guideway.girders" = 3 }
    series = [{ label = "both", set = {} }]

Keys of a study table
---------------------
title : str
    The figure's title.
figure : str
    File stem of its PNG (``fig6`` ...).
x_key, x_label : str
    The configuration key on the abscissa (``TABLE.KEY``) and its axis label.
x_values : list of numbers
    Its values.
set : table
    ``{"TABLE.KEY": value}`` applied to every case of the study.
series : list of tables
    ``{label, set}``: one line of the figure each, with its own overrides; optionally
    ``x_values``, the series' own abscissae instead of the study's (no other key; the
    labels differ).
metrics : list of str
    The summary.json keys plotted, one panel each (any of :data:`PLOTTABLE`; aggregated in
    ``aggregate.csv`` and tabulated in ``report.md`` beside the defaults).
engine : str
    ``"cosim"`` (the default: :func:`orchestrator.cosim.run.cosimulate` at its defaults) or
    ``"reference"`` (the monolithic solve; the energy study needs it, since a co-simulation
    does not integrate the bogie energies).
timeseries : list of str
    Time series kept per case (only ``"energy"``: Fig. 12).
needs : str
    What the study needs that the project may not have yet; a study with ``needs`` is not
    part of ``all``.
"""

from __future__ import annotations

import copy

from maglev.control import registry as controllers
from maglev.errors import ConfigError

#: The speeds of Figs. 6 and 7 [km/h]: the paper's 20-120 km/h range.
SPEEDS_KMH = [20, 40, 60, 80, 100, 120]
#: Fig. 8: 110 km/h (the design speed of the DR criterion) added; 20 km/h left out (roughness
#: dominates there, Fig. 6) since a case costs about 1 / speed: `all` stays near 100 cases.
SPEEDS_DR_KMH = [40, 60, 80, 100, 110, 120]
#: Figs. 9-11 (the paper's finding: these barely change anything), 20 km/h left out as in Fig. 8.
SPEEDS_OTHER_KMH = [40, 60, 80, 100, 120]

STUDIES: dict[str, dict] = {
    "speed": {
        "title": "Fig. 6: deflection only, roughness only and both against speed",
        "figure": "fig6",
        "x_key": "train.speed_kmh", "x_label": "speed [km/h]", "x_values": SPEEDS_KMH,
        "set": {},
        "series": [
            {"label": "deflection only", "set": {"roughness.level": "none"}},
            {"label": "roughness only", "set": {"guideway.rigid": True}},
            {"label": "deflection and roughness", "set": {}},
        ],
        "metrics": ["airgap_max_mm"],
    },
    "roughness": {
        "title": "Fig. 7: roughness level against speed",
        "figure": "fig7",
        "x_key": "train.speed_kmh", "x_label": "speed [km/h]", "x_values": SPEEDS_KMH,
        "set": {},
        "series": [
            {"label": "fair (2.1 mm)", "set": {"roughness.level": "fair"}},
            {"label": "normal (4.1 mm)", "set": {"roughness.level": "normal"}},
            {"label": "poor (6.1 mm)", "set": {"roughness.level": "poor"}},
        ],
        "metrics": ["airgap_max_mm", "dmf_max"],
    },
    "deflection-ratio": {
        "title": "Fig. 8: deflection ratio against speed",
        "figure": "fig8",
        "x_key": "train.speed_kmh", "x_label": "speed [km/h]", "x_values": SPEEDS_DR_KMH,
        "set": {},
        "series": [{"label": f"DR {dr}", "set": {"guideway.deflection_ratio": float(dr)}}
                   for dr in (500, 1000, 1500, 2000, 2500, 3000)],
        "metrics": ["airgap_max_mm", "dmf_max"],
    },
    "span-length": {
        "title": "Fig. 9: span length (DR 1500) against speed",
        "figure": "fig9",
        "x_key": "train.speed_kmh", "x_label": "speed [km/h]", "x_values": SPEEDS_OTHER_KMH,
        "set": {},
        "series": [{"label": f"L = {L} m", "set": {"guideway.span_m": float(L)}}
                   for L in (20, 25, 30, 35, 40)],
        "metrics": ["airgap_max_mm", "dmf_max"],
    },
    "continuity": {
        "title": "Fig. 10: simple and continuous girders against speed",
        "figure": "fig10",
        "x_key": "train.speed_kmh", "x_label": "speed [km/h]", "x_values": SPEEDS_OTHER_KMH,
        "set": {},
        # the same number of spans (six 25 m spans) in each series: 6 simple, 3 x 2, 2 x 3
        "series": [
            {"label": "simple", "set": {"guideway.spans_per_girder": 1, "guideway.girders": 6}},
            {"label": "2-span continuous", "set": {"guideway.spans_per_girder": 2,
                                                   "guideway.girders": 3}},
            {"label": "3-span continuous", "set": {"guideway.spans_per_girder": 3,
                                                   "guideway.girders": 2}},
        ],
        "metrics": ["airgap_max_mm", "dmf_max"],
    },
    "damping": {
        "title": "Fig. 11: girder damping against speed",
        "figure": "fig11",
        "x_key": "train.speed_kmh", "x_label": "speed [km/h]", "x_values": SPEEDS_OTHER_KMH,
        "set": {},
        "series": [{"label": f"{100 * z:g} %", "set": {"guideway.damping_ratio": z}}
                   for z in (0.005, 0.01, 0.02, 0.05, 0.10)],
        "metrics": ["airgap_max_mm", "dmf_max"],
    },
    "energy": {
        "title": "Fig. 12: bogie energy balance, DR 1500, 100 km/h (1 car, 2 girders)",
        "figure": "fig12",
        "x_key": "train.speed_kmh", "x_label": "speed [km/h]", "x_values": [100],
        # one car on two girders: the balance is the same identity as for the whole train, at
        # about a quarter of the monolithic solve's cost (the baseline's takes minutes)
        "set": {"guideway.deflection_ratio": 1500.0, "train.cars": 1, "guideway.girders": 2},
        "series": [{"label": "DR 1500", "set": {}}],
        "metrics": ["energy_balance_residual"],
        "engine": "reference",
        "timeseries": ["energy"],
    },
    "calibrate": {
        # the cases that decide the four calibration targets of issue 10 (item 5) at the
        # defaults; orchestrator.studies.calibration judges them (docs/studies.md, "Calibration")
        "title": "Calibration: the cases behind the four targets (rigid flatness, crossover, "
                 "DR for 4 mm at 110 km/h, DMF)",
        "figure": "fig_calibrate",
        "x_key": "train.speed_kmh", "x_label": "speed [km/h]", "x_values": SPEEDS_KMH,
        "set": {},
        "series": [
            # the same cases as the speed study's series of these names (the same keys)
            {"label": "roughness only", "set": {"guideway.rigid": True}},
            {"label": "deflection only", "set": {"roughness.level": "none"},
             "x_values": [40, 60, 80]},
            # the smallest DR for 4 mm at 110 km/h is in 1800-2200 iff the gap is above 4 mm
            # at DR 1800 and within it at DR 2200 (the gap falls as the girder stiffens)
            *({"label": f"DR {dr}", "set": {"guideway.deflection_ratio": float(dr)},
               "x_values": [110]} for dr in (1800, 2000, 2200)),
            # the largest DMF of the paper's studies at the previous defaults (stiff girder,
            # low speed: the roughness forces against a small static deflection)
            {"label": "DR 3000", "set": {"guideway.deflection_ratio": 3000.0},
             "x_values": [40, 60]},
        ],
        "metrics": ["airgap_max_mm", "dmf_max"],
    },
    "controllers": {
        "title": "Controllers: LQG paper, LQG robust and PID against speed and DR",
        "figure": "fig_controllers",
        "x_key": "train.speed_kmh", "x_label": "speed [km/h]", "x_values": [40, 80, 110],
        "set": {},
        # every shipped controller's series (the registry's: LQG paper, LQG robust, PID),
        # each on two girders
        "series": [{"label": f"{label} DR {dr}",
                    "set": {**over, "guideway.deflection_ratio": float(dr)}}
                   for label, over in controllers.comparison_series()
                   for dr in (1000, 2000)],
        "metrics": ["airgap_max_mm", "dmf_max", "ride_awk_rms_max_m_s2"],
    },
}

#: ``all``: every study of the paper
#: (the paper's Figs. 6-12; ``controllers`` and ``calibrate`` are the project's own)
ALL = [n for n in STUDIES if n not in ("controllers", "calibrate")]

OVERRIDABLE = ("title", "x_key", "x_label", "x_values", "set", "series", "metrics", "engine")
ENGINES = ("cosim", "reference")
#: the keys of a series entry
SERIES_KEYS = ("label", "set", "x_values")
#: the summary.json numbers a study's figure can plot (``metrics``): every scalar metric a
#: case's summary has (``orchestrator.studies.store.METRICS`` but the margins table and the times)
PLOTTABLE = ("airgap_max_mm", "airgap_max_run_mm", "dmf_max", "midspan_deflection_max_mm",
             "energy_balance_residual", "voltage_peak_V", "current_peak_A",
             "heave_accel_peak_m_s2", "ride_awk_rms_max_m_s2", "ride_vdv_max_m_s1_75",
             "ride_sperling_wz_max")


def names() -> list[str]:
    """The study names the command accepts (``all`` included)."""
    return [*STUDIES, "all"]


def resolve(name: str, overrides: dict | None = None) -> list[tuple[str, dict]]:
    """The tables of study ``name`` (``all``: every study in :data:`ALL`), with the
    configuration's ``[study.NAME]`` overrides applied; a list of ``(name, table)``.

    Raises
    ------
    ConfigError
        An unknown study, an unknown key of a ``[study.NAME]`` table or a malformed value.
    """
    overrides = overrides or {}
    for n in overrides:
        if n not in STUDIES:
            raise ConfigError(f"unknown study [study.{n}] in the configuration; valid studies: "
                              f"{', '.join(STUDIES)}")
    if name == "all":
        chosen = ALL
    elif name in STUDIES:
        chosen = [name]
    else:
        raise ConfigError(f"study NAME = {name!r} is unknown; choose one of {', '.join(names())}")
    out = []
    for n in chosen:
        table = copy.deepcopy(STUDIES[n])
        for key, value in (overrides.get(n) or {}).items():
            if key not in OVERRIDABLE:
                raise ConfigError(f"unknown key study.{n}.{key}; valid keys: {', '.join(OVERRIDABLE)}")
            table[key] = copy.deepcopy(value)
        _check(n, table)
        out.append((n, table))
    return out


def _check(name: str, t: dict) -> None:
    # every key that is accepted is used (title and metrics reach the figure and report.md,
    # orchestrator.studies.report), so a value that cannot be used is refused, not ignored
    where = f"study.{name}"
    for key in ("title", "x_label"):
        if key in t and (not isinstance(t[key], str) or not t[key].strip()):
            raise ConfigError(f"{where}.{key} = {t[key]!r}: must be a non-empty string")
    m = t.get("metrics")
    if not isinstance(m, list) or not m or not all(isinstance(v, str) for v in m):
        raise ConfigError(f"{where}.metrics = {m!r}: must be a non-empty list of metric names "
                          f"from {', '.join(PLOTTABLE)}")
    for v in m:
        if v not in PLOTTABLE:
            raise ConfigError(f"{where}.metrics: unknown metric {v!r}; allowed: {', '.join(PLOTTABLE)}")
    if len(set(m)) != len(m):
        raise ConfigError(f"{where}.metrics = {m!r}: a metric is listed twice")
    if not isinstance(t["x_values"], list) or not t["x_values"] or not all(
            isinstance(v, (int, float, str)) and not isinstance(v, bool) for v in t["x_values"]):
        raise ConfigError(f"{where}.x_values must be a non-empty list of numbers")
    if not isinstance(t["x_key"], str) or t["x_key"].count(".") != 1:
        raise ConfigError(f"{where}.x_key must be TABLE.KEY, e.g. train.speed_kmh")
    if not isinstance(t["set"], dict):
        raise ConfigError(f"{where}.set must be a table of TABLE.KEY = value")
    if not isinstance(t["series"], list) or not t["series"]:
        raise ConfigError(f"{where}.series must be a non-empty list of {{label, set}} tables")
    labels = set()
    for s in t["series"]:
        if not isinstance(s, dict) or not isinstance(s.get("label"), str) or \
                not s["label"].strip() or not isinstance(s.get("set", {}), dict):
            raise ConfigError(f"{where}.series: every entry must be {{label = \"...\", set = {{...}}}}")
        for k in s:
            if k not in SERIES_KEYS:
                raise ConfigError(f"{where}.series {s['label']!r}: unknown key {k!r}; allowed: "
                                  f"{', '.join(SERIES_KEYS)}")
        if s["label"] in labels:     # two series of one label would be one line of the figure
            raise ConfigError(f"{where}.series: the label {s['label']!r} is used twice")
        labels.add(s["label"])
        xs = s.get("x_values", t["x_values"])
        if not isinstance(xs, list) or not xs or not all(
                isinstance(v, (int, float, str)) and not isinstance(v, bool) for v in xs):
            raise ConfigError(f"{where}.series {s['label']!r}: x_values must be a non-empty list "
                              f"of numbers")
    if t.get("engine", "cosim") not in ENGINES:
        raise ConfigError(f"{where}.engine = {t['engine']!r} is not allowed; choose one of "
                          f"{', '.join(repr(e) for e in ENGINES)}")


def nested(flat: dict) -> dict:
    """``{"train.speed_kmh": 80}`` to ``{"train": {"speed_kmh": 80}}`` (for :func:`maglev.config.merge`)."""
    out: dict = {}
    for key, value in flat.items():
        parts = key.split(".")
        if len(parts) < 2:
            raise ConfigError(f"study key {key!r} must be TABLE.KEY, e.g. train.speed_kmh")
        d = out
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = value
    return out
