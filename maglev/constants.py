"""Physical constants (SI)."""
import math

G = 9.81                     #: gravitational acceleration [m/s^2]
MU0 = 4.0e-7 * math.pi       #: magnetic permeability of vacuum [H/m]
KMH = 1.0 / 3.6              #: one km/h in m/s
