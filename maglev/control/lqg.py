"""LQG levitation controller of one car (paper section 3.1, docs/model.md §6).

Design model: the car of :mod:`maglev.vehicle` on a rigid smooth guideway, 13 states, inputs
the three control voltages dv, measurements y = [dz_1, dz_1', dz_2, dz_2', dz_3, dz_3']::

    x' = A x + B u,   y = C x + f
    u  = -G x_hat                                    (paper Eq. 13)
    x_hat' = A x_hat + B u + L (y - C x_hat)         (paper Eq. 11)

G is the LQR gain minimising integral(x' Q x + u' R u) with::

    Q = sum_j e_zj e_zj' / gap_ref^2 + a_c' a_c / accel_ref^2,   R = I / voltage_ref^2

(gap tracking on rigid track against cabin heave acceleration a_c = z_c'' and voltage effort),
L the Kalman gain for the guideway surface under the magnets as process noise (it enters the
model exactly as r and r' do, through B_r and B_rd) with intensity ``process_noise`` and the
gap/gap-rate sensors with intensity ``sensor_noise``.

Tuning (docs/model.md §6). The voltage-driven magnet is unstable at about +17 rad/s (2.7 Hz); no
LQR is slower than the mirror image of that pole. ``softness`` runs log-linearly in
voltage_ref and in the noise ratio from 0 (voltage_ref = 3000 V, noise ratio 1e-3) to 1
(10 V, 1e-6: regulated bogie poles 2.7-3.4 Hz, near the LQR's softest limit). Two named
presets on that scale:

- ``"paper"`` (softness = 0.6, calibrated to the paper's findings on the mean over roughness
  seeds 1-4, docs/model.md "Calibration"): voltage_ref = 98 V, noise ratio 1.6e-5: regulated
  bogie poles 3.5-4.0 Hz, observer poles 3.1-3.4 Hz: the soft loop that the paper's
  millimetre gaps imply.
- ``"robust"`` (softness = 0): voltage_ref = 3000 V, noise ratio 1e-3: bogie poles near 10 Hz;
  follows the guideway closely, gaps of tenths of a millimetre.

The closed loop is checked stable for the three load cases with one design (the design is
made for ``design_load``, normal by default).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ParameterError, check_choice, check_range
from ..parameters import VehicleParams
from ..vehicle import CarModel

PRESETS = {
    # name: (softness). "paper" is calibrated (docs/model.md, "Calibration"): at 0.6, with the
    # roughness knee 0.2 cycles/m, the mean over roughness seeds 1-4 gives the paper's smallest
    # DR for a 4 mm gap at 110 km/h (DR 2133 log-interpolated) and its crossover (58 km/h)
    "paper": 0.6,
    "robust": 0.0,
}
_VREF = (3000.0, 10.0)          # voltage_ref at softness 0 and 1 [V]
_NOISE_RATIO = (1e-3, 1e-6)      # process/sensor intensity ratio at softness 0 and 1


@dataclass(frozen=True)
class LQGWeights:
    """Weights and noise intensities of the LQG design (all SI).

    Attributes
    ----------
    gap_ref : float
        Gap fluctuation that costs as much as ``voltage_ref`` [m]; default 4 mm, the UTM-01
        allowable gap fluctuation.
    accel_ref : float
        Cabin heave acceleration of the same cost [m/s^2]; default 0.5 m/s^2, a ride-comfort
        level for urban transit.
    voltage_ref : float
        Control voltage increment of the same cost [V].
    process_noise : float
        Intensity of the surface irregularity under each magnet, as position [m^2 s] and rate
        [m^2/s] noise (same number for both; scaled by ``sensor_noise``).
    sensor_noise : float
        Intensity of the gap and gap-rate sensor noise.
    """

    gap_ref: float = 4e-3
    accel_ref: float = 0.5
    voltage_ref: float = _VREF[1]
    process_noise: float = _NOISE_RATIO[1]
    sensor_noise: float = 1.0

    def __post_init__(self):
        check_range("controller.gap_ref", self.gap_ref, 0.0, 0.1, unit="m", lo_open=True)
        check_range("controller.accel_ref", self.accel_ref, 0.0, 1e3, unit="m/s^2", lo_open=True)
        check_range("controller.voltage_ref", self.voltage_ref, 0.0, 1e6, unit="V", lo_open=True)
        check_range("controller.process_noise", self.process_noise, 0.0, 1e6, lo_open=True)
        check_range("controller.sensor_noise", self.sensor_noise, 0.0, 1e6, lo_open=True)

    @classmethod
    def from_softness(cls, softness: float, **overrides) -> "LQGWeights":
        """Weights between ``robust`` (0) and the softest tuning (1), log-linear."""
        s = check_range("controller.softness", softness, 0.0, 1.0)
        vref = 10 ** ((1 - s) * np.log10(_VREF[0]) + s * np.log10(_VREF[1]))
        ratio = 10 ** ((1 - s) * np.log10(_NOISE_RATIO[0]) + s * np.log10(_NOISE_RATIO[1]))
        kw = dict(voltage_ref=float(vref), process_noise=float(ratio), sensor_noise=1.0)
        kw.update(overrides)
        return cls(**kw)

    @classmethod
    def preset(cls, name: str, **overrides) -> "LQGWeights":
        check_choice("controller.preset", name, tuple(PRESETS))
        return cls.from_softness(PRESETS[name], **overrides)


@dataclass
class LQGController:
    """The designed controller as a continuous LTI system from y to u.

    ``Ac = A - B G - L C``, ``Bc = L``, ``Cc = -G``: x_hat' = Ac x_hat + Bc y, u = Cc x_hat.
    ``y`` = [dz_1, dz_1', dz_2, dz_2', dz_3, dz_3'] [m, m/s], ``u`` = dv [V].
    """

    G: np.ndarray
    L: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    weights: LQGWeights
    plant: CarModel = field(repr=False)

    @property
    def Ac(self):
        return self.A - self.B @ self.G - self.L @ self.C

    @property
    def Bc(self):
        return self.L

    @property
    def Cc(self):
        return -self.G

    def regulator_poles(self):
        return np.linalg.eigvals(self.A - self.B @ self.G)

    def observer_poles(self):
        return np.linalg.eigvals(self.A - self.L @ self.C)

    def closed_loop_matrix(self, plant: CarModel | None = None, gain: float = 1.0):
        """26x26 matrix of ``plant`` (default: the design plant) with this controller on rigid track.

        ``gain`` scales the control voltage (for the gain margin).
        """
        p = plant or self.plant
        A, B, C = p.rigid_track_plant()
        return np.block([[A, gain * B @ self.Cc], [self.Bc @ C, self.Ac]])

    def closed_loop_poles(self, plant: CarModel | None = None):
        return np.linalg.eigvals(self.closed_loop_matrix(plant))

    def is_stable(self, plant: CarModel | None = None) -> bool:
        return bool(np.max(self.closed_loop_poles(plant).real) < 0.0)

    def gain_margin(self, plant: CarModel | None = None, lo=1e-3, hi=1e3):
        """(k_min, k_max): the range of a scalar gain on all three voltages that keeps the loop stable.

        The magnet is open-loop unstable, so there is a lower margin (< 1) as well as an upper
        one. Found by bisection on the closed-loop spectral abscissa.
        """
        def stable(k):
            return np.max(np.linalg.eigvals(self.closed_loop_matrix(plant, k)).real) < 0.0

        if not stable(1.0):
            return (np.nan, np.nan)

        def edge(a, b):       # a stable, b unstable (or the search bound)
            if stable(b):
                return b
            for _ in range(50):
                m = np.sqrt(a * b)
                a, b = (m, b) if stable(m) else (a, m)
            return a
        return (edge(1.0, lo), edge(1.0, hi))


#: The stored designs: LQG gains designed with python-control by ``python -m orchestrator
#: build`` (:func:`write_design_table`) for the FMU's default parameters, shipped with the
#: package in every FMU's resources. A design whose inputs match one of them bit for bit
#: takes its gains from here and needs no python-control (whose import is most of the start
#: of a short run).
DESIGN_TABLE = Path(__file__).with_name("lqg_designs.json")

_designs: dict | None = None        # key -> (G, L), the table and this process's designs


def _design_problem(car: VehicleParams | None, weights: LQGWeights | None):
    """The matrices of the LQR and Kalman problems of :func:`design_lqg` and their key."""
    car = car or VehicleParams()
    weights = weights or LQGWeights.preset("paper")
    plant = CarModel.of(car)
    A, B, C = plant.rigid_track_plant()
    Q = np.zeros((13, 13))
    for j in range(3):
        Q[2 + j, 2 + j] = 1.0 / weights.gap_ref ** 2
    a_c = A[5:6, :]                       # cabin heave acceleration (no feedthrough from u)
    Q += a_c.T @ a_c / weights.accel_ref ** 2
    R = np.eye(3) / weights.voltage_ref ** 2
    Gw = np.hstack([plant.Br, plant.Brd])
    W = np.eye(6) * weights.process_noise
    V = np.eye(6) * weights.sensor_noise
    h = hashlib.sha256()
    for m in (A, B, C, Q, R, Gw, W, V):
        m = np.ascontiguousarray(m, dtype=np.float64)
        h.update(str(m.shape).encode())
        h.update(m.tobytes())
    return (car, weights, plant, A, B, C, Q, R, Gw, W, V), h.hexdigest()[:32]


def _table() -> dict:
    global _designs
    if _designs is None:
        _designs = {}
        try:
            with open(DESIGN_TABLE, encoding="utf-8") as f:
                raw = json.load(f)
            for k, d in raw.get("designs", {}).items():
                _designs[k] = (np.array(d["G"], dtype=float), np.array(d["L"], dtype=float))
        except (OSError, ValueError, KeyError, TypeError):
            pass                      # no table (or a damaged one): python-control designs
    return _designs


def _solve_design(A, B, C, Q, R, Gw, W, V):
    import control as ct  # imported here: the rest of the physics core does not need it

    G, _, _ = ct.lqr(A, B, Q, R)
    L, _, _ = ct.lqe(A, Gw, C, W, V)
    return np.asarray(G), np.asarray(L)


def design_lqg(car: VehicleParams | None = None, weights: LQGWeights | None = None) -> LQGController:
    """Design the LQG of one car with python-control (``lqr`` and ``lqe``).

    The gains of a design already made in this process, or stored in :data:`DESIGN_TABLE`
    for exactly the same problem (the same matrices, bit for bit), are reused: the same
    numbers, without importing python-control.

    Parameters
    ----------
    car : VehicleParams
        Car the design model is built from (normal load by default).
    weights : LQGWeights
        Default: the ``"paper"`` preset.
    """
    (car, weights, plant, A, B, C, Q, R, Gw, W, V), key = _design_problem(car, weights)
    table = _table()
    if key not in table:
        table[key] = _solve_design(A, B, C, Q, R, Gw, W, V)
    G, L = (m.copy() for m in table[key])
    ctrl = LQGController(G=G, L=L, A=A, B=B, C=C, weights=weights, plant=plant)
    if not ctrl.is_stable():
        raise ParameterError("controller weights give an unstable closed loop; change controller.softness")
    return ctrl


def write_design_table(path=DESIGN_TABLE, loads=("empty", "normal", "full"),
                       presets=tuple(PRESETS)) -> Path:
    """Design the LQG for every load and preset with python-control and store the gains in
    ``path`` (JSON; floats written with 17 digits, read back bit for bit), for
    :func:`design_lqg`. Called by ``python -m orchestrator build`` before it packs the
    ``maglev`` package into the FMUs. Returns the path."""
    designs = {}
    for load in loads:
        for preset in presets:
            problem, key = _design_problem(VehicleParams.for_load(load), LQGWeights.preset(preset))
            G, L = _solve_design(*problem[3:])
            designs[key] = {"load": load, "preset": preset, "G": G.tolist(), "L": L.tolist()}
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump({"about": "LQG gains of maglev.control.lqg.design_lqg by problem key "
                            "(written by python -m orchestrator build)", "designs": designs}, f)
    os.replace(tmp, path)
    global _designs
    _designs = None                   # read again (with the process's own designs dropped)
    return path


def design_table_is_current(path=DESIGN_TABLE, loads=("empty", "normal", "full"),
                            presets=tuple(PRESETS)) -> bool:
    """Whether ``path`` holds a design for every load and preset of this version's default
    parameters (the keys of :func:`_design_problem`; no python-control needed to tell)."""
    try:
        with open(path, encoding="utf-8") as f:
            stored = json.load(f).get("designs", {})
    except (OSError, ValueError, AttributeError):
        return False
    return all(_design_problem(VehicleParams.for_load(load), LQGWeights.preset(p))[1] in stored
               for load in loads for p in presets)


@dataclass
class LinearController:
    """Any linear levitation controller of one car as continuous state space.

    Input ``y = [dz_1, dz_2, dz_3, dz_1', dz_2', dz_3', di_1, di_2, di_3]`` (deviations from
    the operating point, SI), output ``dv`` [V]::

        xc' = Ac xc + Bc y,   dv = Cc xc + Dc y

    The monolithic reference accepts this form, so that a foreign control law (say a PD on
    the gap with a current loop) has its own reference solve.
    """

    Ac: np.ndarray
    Bc: np.ndarray
    Cc: np.ndarray
    Dc: np.ndarray

    @property
    def n_states(self) -> int:
        return self.Ac.shape[0]


def lqg_as_linear(ctrl: LQGController) -> LinearController:
    """The LQG in the generic input ordering of :class:`LinearController`."""
    n = ctrl.Ac.shape[0]
    Bc = np.zeros((n, 9))
    for j in range(3):
        Bc[:, j] = ctrl.L[:, 2 * j]          # gap of magnet j
        Bc[:, 3 + j] = ctrl.L[:, 2 * j + 1]  # its rate
    return LinearController(Ac=ctrl.Ac, Bc=Bc, Cc=ctrl.Cc, Dc=np.zeros((3, 9)))
