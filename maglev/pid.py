"""PID levitation controller of one car: decentralised, one loop per magnet (classic EMS).

Per magnet j, with the deviations from the operating point ``dz = airgap - z_0`` [m],
``dz' = airgap_rate`` [m/s] and ``di = current - i_0`` [A]::

    outer gap loop      di_ref = kp dz + kd dz' + ki eta,        eta' = dz
    inner current loop  u      = R di_ref + kc (di_ref - di)
    voltage amplifier   tau_a dv' = u - dv
    output              voltage = R i_0 + dv                     (feed-forward R i_0)

The gap opening (dz > 0) asks for more current; ``R di_ref`` is the resistive drop of the
reference current (so that in steady state ``di = di_ref``) and ``kc`` the proportional gain
of the current loop. The amplifier lag ``tau_a`` (a real chopper's bandwidth) makes the voltage
a state of the controller: the law has no direct feedthrough of the current or of the gap rate,
so the voltage rate ``dv' = (u - dv) / tau_a`` is computable from the state and the inputs,
which keeps the co-simulation masters second order on the voltage link.

Design of the defaults (normal load, rigid track; :func:`maglev.margins.stability_margins`
gives the margins of every load case):

- current loop: ``(L_0 s + R)(tau_a s + 1) + kc = 0`` with L_0 = 8.76 H: ``tau_a = 10 ms``,
  ``kc = 300 V/A`` give poles near 9.5 Hz, damping 0.85: slow enough for the fixed 6 ms
  gauss-seidel coupling (a 2.9 ms current loop is unstable at 6 ms), fast enough to act on
  the 2.7 Hz unstable magnet pole;
- gap loop: the magnet's negative stiffness is ``k_z = k_i i_0 / z_0``, so the loop needs
  ``kp > i_0 / z_0`` (1361 A/m at normal load, 1479 A/m at full load); ``kp = 2800 A/m``
  gives bogie modes near 7 Hz; ``kd = 45 A s/m`` damps them, ``ki = 6000 A/(m s)`` removes a
  steady gap offset in about half a second.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .controller import LinearController
from .errors import check_range
from .parameters import OperatingPoint, VehicleParams

#: bounds of the gains (for the one-line refusals); generous, the stability check decides
_BOUNDS = {
    "kp": (0.0, 1e6, "A/m"),
    "kd": (0.0, 1e5, "A.s/m"),
    "ki": (0.0, 1e8, "A/(m.s)"),
    "kc": (0.0, 1e5, "V/A"),
    "tau_a": (1e-5, 1.0, "s"),
}


@dataclass(frozen=True)
class PIDGains:
    """Gains of the PID levitation controller (SI, the same for the three magnets).

    Attributes
    ----------
    kp : float
        Gap gain [A/m]: reference current per metre of gap opening.
    kd : float
        Gap-rate gain [A s/m].
    ki : float
        Integral gain on the gap [A/(m s)]; 0 makes it a PD.
    kc : float
        Current-loop gain [V/A].
    tau_a : float
        Time constant of the voltage amplifier [s].
    """

    kp: float = 1700.0
    kd: float = 12.0
    ki: float = 3000.0
    kc: float = 760.0
    tau_a: float = 0.0063

    def __post_init__(self):
        for name, (lo, hi, unit) in _BOUNDS.items():
            check_range(f"controller.parameters.{name}", getattr(self, name), lo, hi, unit=unit)

    def as_dict(self) -> dict:
        return asdict(self)


GAIN_NAMES = tuple(PIDGains.__dataclass_fields__)


def pid_law(gains: PIDGains | None = None, car: VehicleParams | None = None) -> LinearController:
    """The PID law of one car as a :class:`~maglev.controller.LinearController`.

    State ``xc = [eta_1..3, dv_1..3]`` (gap integrals [m s], voltage increments [V]); input
    ``y = [dz_1..3, dz_1'..3', di_1..3]``; output ``dv = xc[3:6]`` (no direct feedthrough).
    The resistance R is the car's (its operating point's); i_0 and z_0 enter through the
    deviations only.
    """
    g = gains or PIDGains()
    car = car or VehicleParams()
    R = OperatingPoint.of(car).R
    I, Z = np.eye(3), np.zeros((3, 3))
    a = 1.0 / g.tau_a
    rk = R + g.kc
    Ac = np.block([[Z, Z], [a * rk * g.ki * I, -a * I]])
    Bc = np.block([[I, Z, Z], [a * rk * g.kp * I, a * rk * g.kd * I, -a * g.kc * I]])
    Cc = np.hstack([Z, I])
    return LinearController(Ac=Ac, Bc=Bc, Cc=Cc, Dc=np.zeros((3, 9)))
