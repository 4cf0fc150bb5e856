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

Design of the defaults (rigid track; :func:`maglev.control.margins.stability_margins` gives the
margins): the magnet's negative stiffness is ``k_z = k_i i_0 / z_0``, so the gap loop needs
``kp > i_0 / z_0`` (1264, 1361, 1479 A/m empty, normal, full), and the closer kp is to it the
softer and slower the loop. Slow is what the co-simulation needs: every coupling error of the
fixed-step master grows with (w h)^2, and the inner current loop closes through the coupling
(its current is measured by the vehicle), so a stiffer loop (closed-loop poles up to 13 Hz)
was 5.2 % off in max gap on the baseline at the default 6 ms, and a 2.9 ms current loop is
unstable there. The defaults keep every closed-loop pole below 30 rad/s (4.8 Hz), damping ratio 0.26 and
more for the magnet/bogie modes (the cabin's 0.22), for the three load cases:

- ``kp = 0``: scheduled on the load as ``KP_RATIO i_0 / z_0`` with ``KP_RATIO = 1.06`` (1340,
  1443, 1568 A/m), as the LQG is designed for its car; a fixed kp cannot be soft for the empty
  car and stable for the full one;
- ``kd = 6.3 A s/m``, ``ki = 830 A/(m s)``, ``kc = 290 V/A`` (current loop (R + kc) / L_0 =
  35 rad/s), ``tau_a = 17 ms``.

Margins (the loop of one magnet broken at its voltage): gain reduction margin 3.7-4.2 dB,
phase margin 15.7-25.3 deg (full to empty load), no upper gain limit (no phase crossover above the nominal gain) --
about as soft as the LQG ``paper`` preset (2.2 dB, 12 deg, upper 5.2 dB).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .lqg import LinearController
from ..errors import check_range
from ..parameters import OperatingPoint, VehicleParams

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
        Gap gain [A/m]: reference current per metre of gap opening; 0 (the default):
        ``KP_RATIO i_0 / z_0`` of the car (scheduled on the load, like the LQG's design).
    kd : float
        Gap-rate gain [A s/m].
    ki : float
        Integral gain on the gap [A/(m s)]; 0 makes it a PD.
    kc : float
        Current-loop gain [V/A].
    tau_a : float
        Time constant of the voltage amplifier [s].
    """

    kp: float = 0.0
    kd: float = 6.3
    ki: float = 830.0
    kc: float = 290.0
    tau_a: float = 0.017

    def __post_init__(self):
        for name, (lo, hi, unit) in _BOUNDS.items():
            check_range(f"controller.parameters.{name}", getattr(self, name), lo, hi, unit=unit)

    def as_dict(self) -> dict:
        return asdict(self)


GAIN_NAMES = tuple(PIDGains.__dataclass_fields__)

#: default gap gain over the magnet's negative stiffness per ampere, i_0 / z_0 (kp = 0)
KP_RATIO = 1.06


def gap_gain(gains: PIDGains, car: VehicleParams) -> float:
    """The gap gain kp [A/m] of ``gains`` for ``car`` (``KP_RATIO i_0 / z_0`` when kp = 0)."""
    if gains.kp > 0.0:
        return float(gains.kp)
    op = OperatingPoint.of(car)
    return float(KP_RATIO * op.i0[0] / op.z0)


def pid_law(gains: PIDGains | None = None, car: VehicleParams | None = None) -> LinearController:
    """The PID law of one car as a :class:`~maglev.control.lqg.LinearController`.

    State ``xc = [eta_1..3, dv_1..3]`` (gap integrals [m s], voltage increments [V]); input
    ``y = [dz_1..3, dz_1'..3', di_1..3]``; output ``dv = xc[3:6]`` (no direct feedthrough).
    The resistance R is the car's (its operating point's); i_0 and z_0 enter through the
    deviations only.
    """
    g = gains or PIDGains()
    car = car or VehicleParams()
    R = OperatingPoint.of(car).R
    kp = gap_gain(g, car)
    I, Z = np.eye(3), np.zeros((3, 3))
    a = 1.0 / g.tau_a
    rk = R + g.kc
    Ac = np.block([[Z, Z], [a * rk * g.ki * I, -a * I]])
    Bc = np.block([[I, Z, Z], [a * rk * kp * I, a * rk * g.kd * I, -a * g.kc * I]])
    Cc = np.hstack([Z, I])
    return LinearController(Ac=Ac, Bc=Bc, Cc=Cc, Dc=np.zeros((3, 9)))
