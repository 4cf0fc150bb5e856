"""Parameters of the vehicle (paper Table 1), the magnet operating point and the girders (Table 2).

Every value is SI inside. Each dataclass checks its fields on construction and raises
:class:`~maglev.errors.ParameterError` naming the field and its allowed range.

Magnet operating point (docs/model.md §3)
---------------------------------------
Table 1's i_0 = 20 A with N, A, z_0 gives F_m0 = 175 kN per magnet, twice the static load of a
bogie. As in a real levitation controller the static load decides::

    F0  = m_c g / 3 + m_b g
    i_0 = 2 z_0 sqrt(F0 / (mu_0 N^2 A))
    k_i = 2 F0 / i_0,   k_z = 2 F0 / z_0,   L_0 = mu_0 N^2 A / (2 z_0)

so each load case has its own operating point (13.6 A at normal load).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .constants import G, MU0
from .errors import ParameterError, check_choice, check_int, check_range

#: cabin mass per load case [kg] (Table 1)
LOAD_CASES = {"empty": 12.1e3, "normal": 15.5e3, "full": 20.0e3}

#: point load [N] at midspan of one simple span that defines the deflection ratio (docs/model.md §4)
DR_POINT_LOAD_N = 359.0e3

#: Table 2: (span L [m], deflection ratio DR, mass per length [kg/m], f_1 [Hz])
TABLE2 = (
    (25.0, 500.0, 2250.0, 2.56),
    (25.0, 1000.0, 2590.0, 3.38),
    (25.0, 1500.0, 2840.0, 3.95),
    (25.0, 2000.0, 3040.0, 4.41),
    (25.0, 2500.0, 3210.0, 4.80),
    (25.0, 3000.0, 3360.0, 5.13),
    (20.0, 1500.0, 2570.0, 5.19),
    (30.0, 1500.0, 3090.0, 3.15),
    (35.0, 1500.0, 3340.0, 2.60),
    (40.0, 1500.0, 3580.0, 2.20),
)


@dataclass(frozen=True)
class VehicleParams:
    """One car: cabin, three bogies, secondary suspension and magnets (Table 1).

    Attributes (SI): ``m_c`` cabin mass [kg], ``I_c`` cabin pitch inertia [kg m^2], ``m_b`` mass
    of each bogie [kg], ``a`` bogie positions from the cabin centre, front first [m], ``k_s``,
    ``c_s`` secondary stiffness [N/m] and damping [N s/m] per bogie, ``R`` circuit resistance
    per magnet [ohm], ``N`` turns, ``A`` pole area [m^2], ``z0`` nominal air gap [m].
    """

    m_c: float = LOAD_CASES["normal"]
    I_c: float = 242.2e3
    m_b: float = 3.1e3
    a: tuple = (3.6, 0.0, -3.6)
    k_s: float = 150.6e3
    c_s: float = 18.76e3
    R: float = 12.8
    N: float = 660.0
    A: float = 0.32
    z0: float = 0.010

    def __post_init__(self):
        check_range("vehicle.m_c", self.m_c, 100.0, 1e6, unit="kg")
        check_range("vehicle.I_c", self.I_c, 1.0, 1e8, unit="kg m^2")
        check_range("vehicle.m_b", self.m_b, 10.0, 1e5, unit="kg")
        check_range("vehicle.k_s", self.k_s, 0.0, 1e9, unit="N/m", lo_open=True)
        check_range("vehicle.c_s", self.c_s, 0.0, 1e8, unit="N s/m")
        check_range("vehicle.R", self.R, 0.0, 1e4, unit="ohm", lo_open=True)
        check_range("vehicle.N", self.N, 1.0, 1e5)
        check_range("vehicle.A", self.A, 0.0, 10.0, unit="m^2", lo_open=True)
        check_range("vehicle.z0", self.z0, 0.0, 0.1, unit="m", lo_open=True)
        if len(self.a) != 3:
            raise ParameterError(f"vehicle.a must hold 3 bogie positions, got {len(self.a)}")
        for j, aj in enumerate(self.a):
            check_range(f"vehicle.a[{j}]", aj, -50.0, 50.0, unit="m")
        if not (self.a[0] > self.a[1] > self.a[2]):
            raise ParameterError("vehicle.a must be ordered front to rear (a_1 > a_2 > a_3)")
        object.__setattr__(self, "a", tuple(float(v) for v in self.a))

    @classmethod
    def for_load(cls, load: str = "normal", **overrides) -> "VehicleParams":
        """Table 1 car with the cabin mass of ``load`` ("empty", "normal", "full")."""
        check_choice("train.load", load, tuple(LOAD_CASES))
        return cls(m_c=LOAD_CASES[load], **overrides)

    @property
    def length_m(self) -> float:
        """Distance between the front and the rear magnet [m]."""
        return self.a[0] - self.a[2]

    def static_magnet_loads(self) -> np.ndarray:
        """Static force F0_j [N] on each magnet: the cabin weight shared by the suspension.

        Statics of the cabin on three equal springs with the bogies held at the nominal gap:
        3 k_s z_c - k_s sum(a) theta = m_c g and -k_s sum(a) z_c + k_s sum(a^2) theta = 0.
        """
        a = np.asarray(self.a)
        K = np.array([[3.0, -a.sum()], [-a.sum(), (a ** 2).sum()]])
        zc, th = np.linalg.solve(K, [self.m_c * G, 0.0])
        return (zc - a * th) + self.m_b * G


@dataclass(frozen=True)
class OperatingPoint:
    """Linearised magnet at its static equilibrium (docs/model.md §3), one per magnet.

    ``F0`` [N], ``i0`` [A], ``k_i`` [N/A], ``k_z`` [N/m], ``L0`` [H] are arrays of 3 (one per
    magnet; equal for the symmetric car).
    """

    F0: np.ndarray
    i0: np.ndarray
    k_i: np.ndarray
    k_z: np.ndarray
    L0: float
    z0: float
    R: float

    @classmethod
    def of(cls, car: VehicleParams) -> "OperatingPoint":
        F0 = car.static_magnet_loads()
        c = MU0 * car.N ** 2 * car.A
        i0 = 2.0 * car.z0 * np.sqrt(F0 / c)
        return cls(F0=F0, i0=i0, k_i=2.0 * F0 / i0, k_z=2.0 * F0 / car.z0,
                   L0=c / (2.0 * car.z0), z0=car.z0, R=car.R)

    @property
    def v0(self) -> np.ndarray:
        """Nominal coil voltage R i_0 [V]."""
        return self.R * self.i0


def girder_EI(span_m: float, deflection_ratio: float, point_load_n: float = DR_POINT_LOAD_N) -> float:
    """Bending stiffness EI [N m^2] from the deflection ratio DR = L / delta.

    delta = P L^3 / (48 EI) under the point load P at midspan of one simple span, hence
    EI = P L^2 DR / 48 (docs/model.md §4).
    """
    return point_load_n * span_m ** 2 * deflection_ratio / 48.0


def _interp_table(xs, ys, x, name):
    xs, ys = np.asarray(xs), np.asarray(ys)
    order = np.argsort(xs)
    xs, ys = xs[order], ys[order]
    if x < xs[0] or x > xs[-1]:
        # linear extrapolation beyond the table: documented, but flagged by the range check
        i0, i1 = (0, 1) if x < xs[0] else (-2, -1)
        return float(ys[i0] + (ys[i1] - ys[i0]) * (x - xs[i0]) / (xs[i1] - xs[i0]))
    return float(np.interp(x, xs, ys))


def table2_mass_per_length(span_m: float, deflection_ratio: float) -> float:
    """Girder mass per length [kg/m] from Table 2.

    m(L, DR) = m(L, 1500) m(25, DR) / m(25, 1500), each factor interpolated linearly in the
    table (extrapolated linearly outside it).
    """
    by_L = sorted({(L, m) for L, dr, m, _ in TABLE2 if dr == 1500.0})
    by_DR = sorted({(dr, m) for L, dr, m, _ in TABLE2 if L == 25.0})
    mL = _interp_table([p[0] for p in by_L], [p[1] for p in by_L], span_m, "span_m")
    mD = _interp_table([p[0] for p in by_DR], [p[1] for p in by_DR], deflection_ratio, "deflection_ratio")
    return mL * mD / 2840.0


@dataclass(frozen=True)
class GirderParams:
    """One girder of ``n_spans`` equal continuous spans (Euler-Bernoulli, uniform).

    ``EI`` [N m^2] follows from the deflection ratio unless given; ``mass_per_length`` [kg/m]
    from Table 2 unless given. ``damping_ratio`` is the modal damping of every mode; the default
    1 % is EN 1991-2's value for prestressed concrete spans of 20 m and more, inside the paper's
    0.3-1 % for PC box girders.
    """

    span_m: float = 25.0
    n_spans: int = 1
    deflection_ratio: float = 1500.0
    damping_ratio: float = 0.01
    mass_per_length: float | None = None
    EI: float | None = None
    modes_per_span: int = 6

    def __post_init__(self):
        check_range("guideway.span_m", self.span_m, 5.0, 200.0, unit="m")
        check_int("guideway.spans_per_girder", self.n_spans, 1, 3)
        check_range("guideway.deflection_ratio", self.deflection_ratio, 100.0, 20000.0)
        check_range("guideway.damping_ratio", self.damping_ratio, 0.0, 0.5)
        check_int("guideway.modes_per_span", self.modes_per_span, 1, 60)
        if self.mass_per_length is None:
            object.__setattr__(self, "mass_per_length",
                               table2_mass_per_length(self.span_m, self.deflection_ratio))
        check_range("guideway.mass_per_length", self.mass_per_length, 10.0, 1e6, unit="kg/m")
        if self.EI is None:
            object.__setattr__(self, "EI", girder_EI(self.span_m, self.deflection_ratio))
        check_range("guideway.EI", self.EI, 1e3, 1e15, unit="N m^2")

    @property
    def length_m(self) -> float:
        return self.span_m * self.n_spans

    @property
    def n_modes(self) -> int:
        return self.modes_per_span * self.n_spans

    def first_frequency_hz(self) -> float:
        """f_1 = (pi / (2 L^2)) sqrt(EI / m) of one simple span [Hz]."""
        return math.pi / (2.0 * self.span_m ** 2) * math.sqrt(self.EI / self.mass_per_length)


@dataclass(frozen=True)
class TrainParams:
    """``n_cars`` identical cars at ``car_spacing_m`` between car centres, speed ``V`` [m/s]."""

    car: VehicleParams = field(default_factory=VehicleParams)
    n_cars: int = 2
    car_spacing_m: float = 13.5
    speed: float = 110.0 / 3.6

    def __post_init__(self):
        check_int("train.cars", self.n_cars, 1, 8)
        check_range("train.car_spacing_m", self.car_spacing_m, self.car.length_m, 100.0, unit="m",
                    lo_open=True)
        check_range("train.speed_kmh", self.speed * 3.6, 0.0, 500.0, unit="km/h", lo_open=True)

    def magnet_offsets(self) -> np.ndarray:
        """Position of every magnet relative to the first car's centre [m], car by car, front first."""
        a = np.asarray(self.car.a)
        return np.concatenate([a - k * self.car_spacing_m for k in range(self.n_cars)])

    @property
    def length_m(self) -> float:
        """From the first car's front magnet to the last car's rear magnet [m]."""
        off = self.magnet_offsets()
        return float(off.max() - off.min())


def replace(obj, **changes):
    """``dataclasses.replace`` that keeps the range checks."""
    return dataclasses.replace(obj, **changes)
