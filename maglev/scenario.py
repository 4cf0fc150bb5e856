"""One run's set-up, resolved from a configuration: train, guideway line, roughness, timing.

Geometry (docs/model.md §1): at t = 0 the first car's front magnet is at x = -lead_in; every
magnet moves at x_j(t) = x_front(0) + off_j + V t with ``off_j`` <= 0 its offset behind the
front magnet. The roughness is zero up to x = -lead_in and fades in (C2 ramp) over the first
quarter of the lead-in, so every magnet starts in equilibrium on flat rigid track and sees the
same lead-in stretch before the first girder. The run ends when the last magnet is
``lead_out_m`` beyond the last girder.

Default lead-in: 4 s of travel (at least 40 m). The slowest closed-loop vehicle mode (cabin
bounce, 0.64 Hz, damping ratio about 0.3) decays by e^-5 in 3 s, the time left after the fade.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .control.registry import DEFAULT_KIND, is_shipped
from .control.registry import get as get_controller
from .control.lqg import LinearController, LQGWeights
from .errors import ParameterError
from .girder_table import girders_of_config
from .guideway import GuidewayLine, build_line, build_table_line
from .parameters import GirderParams, OperatingPoint, TrainParams, VehicleParams
from .roughness import run_profile

LEAD_IN_TIME_S = 4.0
LEAD_IN_MIN_M = 40.0
FADE_FRACTION = 0.25
#: [s] the longest run: 1,000,000 samples of 1 ms (the reference's default sample period,
#: jacobi's step; the fixed-step runs allow 1,000,000 steps). A crawling train is refused
#: with the speed that covers its stretch in this time: at 1e-6 km/h the baseline would have
#: run 1.1e12 s, and the run's arrays would have taken 179 GiB
RUN_TIME_MAX_S = 1000.0


@dataclass
class Scenario:
    config: dict
    train: TrainParams
    girder: GirderParams
    line: GuidewayLine
    roughness: object
    weights: LQGWeights
    lead_in_m: float
    lead_out_m: float
    offsets: np.ndarray = field(repr=False)   # magnet offsets behind the front magnet [m]
    op: OperatingPoint = field(repr=False, default=None)
    #: a shipped controller's kind (maglev.control.registry) or "fmu" (maglev.config.controller_kind)
    controller_kind: str = DEFAULT_KIND
    #: what its spec's ``settings`` made of ``[controller.parameters]`` (the PID's gains; None
    #: for the LQG, whose design is ``weights``, and for a foreign FMU)
    controller_settings: object = None
    #: every girder in order (a girder table), or None for the uniform line (``girder`` each)
    girders: tuple | None = None
    #: the front magnet's position at t = 0 [m]; None: ``-lead_in_m`` (a run). An analysis
    #: places a standing train elsewhere with :meth:`placed`
    front_position_m: float | None = None

    def controller_law(self) -> LinearController | None:
        """The control law of every car as a linear system (for the monolithic reference and
        the stability margins), its registry spec's ``law`` designed for the run's car (the
        LQG of ``weights``, the PID of its gains); None for a foreign controller FMU (its law
        is unknown)."""
        if not is_shipped(self.controller_kind):
            return None
        return get_controller(self.controller_kind).law(self)

    @property
    def V(self) -> float:
        return self.train.speed

    @property
    def n_magnets(self) -> int:
        return len(self.offsets)

    @property
    def x_front0(self) -> float:
        """The front magnet's position at t = 0 [m]."""
        return -self.lead_in_m if self.front_position_m is None else self.front_position_m

    def placed(self, x_centre: float) -> "Scenario":
        """A copy with the train's magnets centred on ``x_centre`` [m] at t = 0 (every
        position follows :attr:`x_front0`): a standing train over a chosen point of the
        line (the stability analysis' car-guideway loop)."""
        off = self.offsets
        x_front = float(x_centre - 0.5 * (off.min() + off.max()))
        return replace(self, front_position_m=x_front)

    @property
    def t_end(self) -> float:
        dist = self.lead_in_m + self.line.total_length + self.lead_out_m + self.train.length_m
        return dist / self.V

    def positions(self, t):
        """Magnet positions [m]: (n_magnets,) for scalar t, (len(t), n_magnets) for an array."""
        t = np.asarray(t, dtype=float)
        return self.x_front0 + self.V * t[..., None] + self.offsets

    def magnet_forces_static(self) -> np.ndarray:
        """Static force F0 of every magnet of the train [N]."""
        return np.tile(self.op.F0, self.train.n_cars)

    def roughness_z_slope(self, x):
        return self.roughness.z_slope(x)

    def crossing_times(self) -> np.ndarray:
        """Times at which some magnet crosses a pier or an inner support (slope discontinuities)."""
        xs = self.line.support_positions()
        t = (xs[None, :] - self.x_front0 - self.offsets[:, None]) / self.V
        t = np.unique(np.round(t.ravel(), 12))
        return t[(t > 0) & (t < self.t_end)]

    def static_envelope(self, dx: float = 0.02) -> np.ndarray:
        """Max |static midspan deflection| of every span under the crawling train [m]."""
        return self.line.static_envelope(self.offsets, self.magnet_forces_static(),
                                         self.train.length_m, dx)


def _check_run_time(V: float, lead_in_cfg: float, rest_m: float) -> None:
    """Refuse a speed ``V`` [m/s] at which the run (lead-in, then ``rest_m``: the girders, the
    lead-out and the train's length) lasts beyond :data:`RUN_TIME_MAX_S`, naming the lowest
    speed that fits (with an automatic lead-in, ``max(40 m, 4 s of travel)``, at that speed)."""
    lead_in = lead_in_cfg or max(LEAD_IN_MIN_M, V * LEAD_IN_TIME_S)
    t_run = (lead_in + rest_m) / V
    if t_run <= RUN_TIME_MAX_S:
        return
    if lead_in_cfg:
        v_min = (lead_in_cfg + rest_m) / RUN_TIME_MAX_S
    else:
        v_min = (LEAD_IN_MIN_M + rest_m) / RUN_TIME_MAX_S
        if v_min * LEAD_IN_TIME_S > LEAD_IN_MIN_M:      # the lead-in grows with the speed
            v_min = rest_m / (RUN_TIME_MAX_S - LEAD_IN_TIME_S)
    kmh = v_min * 3.6
    digits = 10 ** (math.floor(math.log10(kmh)) - 2)
    kmh = math.ceil(kmh / digits * (1 - 1e-12)) * digits         # 3 digits, rounded up
    raise ParameterError(
        f"train.speed_kmh = {V * 3.6:g} km/h is too slow for the run: {lead_in + rest_m:.1f} m "
        f"(lead-in, girders, lead-out and the train) would take {t_run:.3g} s; allowed >= "
        f"{kmh:.3g} km/h on this line (a run lasts at most {RUN_TIME_MAX_S:g} s, 1,000,000 "
        f"samples of 1 ms)")


def build(cfg: dict, *, standing: bool = False) -> Scenario:
    """Resolve a configuration (see :mod:`maglev.config`) into a :class:`Scenario`.

    ``standing=True``: a train that stands for an analysis (the frozen loops of
    :mod:`orchestrator.analysis.stability`, at a creeping speed), not a run; its run time is not
    bounded by :data:`RUN_TIME_MAX_S`.
    """
    from .config import resolve
    resolve(cfg)
    t, g, r, c = cfg["train"], cfg["guideway"], cfg["roughness"], cfg["controller"]
    car = VehicleParams.for_load(t["load"])
    train = TrainParams(car=car, n_cars=t["cars"], car_spacing_m=t["car_spacing_m"],
                        speed=t["speed_kmh"] / 3.6)
    table = girders_of_config(cfg)
    if table is None:
        girder = GirderParams(span_m=g["span_m"], n_spans=g["spans_per_girder"],
                              deflection_ratio=g["deflection_ratio"],
                              damping_ratio=g["damping_ratio"],
                              mass_per_length=g["mass_per_length_kg_m"] or None,
                              modes_per_span=g["modes_per_span"])
        line = build_line(girder, g["girders"], rigid=g["rigid"], modes_file=g["modes_file"],
                          mass_per_length=g["mass_per_length_kg_m"] or None)
    else:
        girder = table[0]
        line = build_table_line(table, rigid=g["rigid"])
    V = train.speed
    lead_in = g["lead_in_m"] or max(LEAD_IN_MIN_M, V * LEAD_IN_TIME_S)
    if lead_in < 10.0:
        raise ParameterError(f"guideway.lead_in_m = {lead_in:g} m is too short; allowed >= 10 m (0 = auto)")
    lead_out = g["lead_out_m"]
    if not standing:
        _check_run_time(V, g["lead_in_m"], line.total_length + lead_out + train.length_m)
    off = train.magnet_offsets()
    off = off - off.max()
    x0 = -lead_in
    x1 = line.total_length + lead_out + train.length_m + 1.0
    profile = run_profile(level=r["level"], seed=r["seed"], file=r["file"] or None,
                          x_start=x0, x_end=x1, fade_in_m=FADE_FRACTION * lead_in,
                          psd_shape=r["psd"])
    softness = c["softness"]
    weights = (LQGWeights.preset(c["preset"]) if softness < 0 else LQGWeights.from_softness(softness))
    from .config import controller_kind
    kind = controller_kind(cfg)
    # a foreign FMU's parameters are its own: set as given, checked by the FMU
    settings = (get_controller(kind).settings(c["parameters"]) if is_shipped(kind) else None)
    sc = Scenario(config=cfg, train=train, girder=girder, line=line, roughness=profile,
                  weights=weights, lead_in_m=lead_in, lead_out_m=lead_out, offsets=off,
                  controller_kind=kind, controller_settings=settings, girders=table)
    sc.op = OperatingPoint.of(car)
    return sc

