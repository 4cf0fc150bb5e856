"""The components' parameters of a configured run (a :class:`~maglev.scenario.Scenario`)."""

from __future__ import annotations

from ..control.registry import get as get_controller
from ..control.registry import is_shipped
from ..errors import ParameterError
from ..girder_table import encode
from ..parameters import LOAD_CASES
from .ports import N_MAGNETS, N_PORTS, car_dict


def component_parameters(sc) -> dict:
    """Parameter dicts of the components of a :class:`~maglev.scenario.Scenario`.

    Returns
    -------
    dict
        ``{"guideway": {...}, "vehicle": [{...} per car], "controller": [{...} per car]}``,
        every value by its parameter name in SI, so that the orchestrator and the SSP export
        set the same values and the components reproduce the scenario (the same girders and
        roughness as :func:`maglev.scenario.build`, magnet positions
        ``x_front0 + V t + offsets``). The controller's are those of the run's
        ``controller.kind``: for a shipped controller the car's and those of its registry
        spec's ``parameters`` (:mod:`maglev.control.registry`: the LQG's preset and weights,
        the PID's gains), for a foreign FMU its ``[controller.parameters]``.
    """
    cfg = sc.config
    g, r, c, t = cfg["guideway"], cfg["roughness"], cfg["controller"], cfg["train"]
    nc = sc.train.n_cars
    if nc * N_MAGNETS > N_PORTS:
        raise ParameterError(f"train.cars = {nc}: the guideway FMU has {N_PORTS} magnet ports "
                             f"({N_PORTS // N_MAGNETS} cars)")
    from ..scenario import FADE_FRACTION
    guideway = {
        "girders": int(g["girders"]), "spans_per_girder": int(g["spans_per_girder"]),
        "span_length": float(g["span_m"]), "deflection_ratio": float(g["deflection_ratio"]),
        "damping_ratio": float(g["damping_ratio"]), "rigid": bool(g["rigid"]),
        "modes_file": str(g["modes_file"]), "modes_per_span": int(g["modes_per_span"]),
        "mass_per_length": float(g["mass_per_length_kg_m"]),
        "roughness_level": str(r["level"]), "roughness_seed": int(r["seed"]),
        "roughness_file": str(r["file"]), "roughness_psd": str(r["psd"]),
        "speed": float(sc.V), "roughness_start": float(sc.x_front0),
        "roughness_end": float(sc.roughness.x_end),
        "fade_in_length": float(FADE_FRACTION * sc.lead_in_m),
        "girder_table": encode(sc.girders) if sc.girders else "",
    }
    car = sc.train.car
    base = car_dict(car, t["load"])
    base["cabin_mass"] = 0.0 if car.m_c == LOAD_CASES[t["load"]] else float(car.m_c)
    a1 = car.a[0]
    vehicles = []
    for k in range(nc):
        v = dict(base)
        v["speed"] = float(sc.V)
        v["initial_position"] = float(sc.x_front0 + sc.offsets[N_MAGNETS * k] - a1)
        v["magnet"] = str(cfg.get("vehicle", {}).get("magnet", "linear"))
        vehicles.append(v)
    if is_shipped(sc.controller_kind):              # the car and the controller's own
        ctrl = {**base, **get_controller(sc.controller_kind).parameters(sc)}
    else:                                           # a foreign FMU: its own parameters only
        ctrl = dict(c["parameters"])
    return {"guideway": guideway, "vehicle": vehicles,
            "controller": [dict(ctrl) for _ in range(nc)]}
