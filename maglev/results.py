"""Result of a run (monolithic reference or co-simulation): sampled signals plus status.

The signals are plain arrays, one row per output time; ``to_structured`` gives FMPy's layout
(a structured array with ``time`` first) with SI units in the field names.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ENERGY_TERMS = ("E_K", "E_S", "E_C", "E_M", "E_D")


@dataclass
class RunResult:
    """Sampled signals of a run. Shapes: N samples, nc cars, nm = 3 nc magnets, ns spans.

    Attributes
    ----------
    time : (N,) [s]
    x_front : (N,) position of the first car's front magnet [m]
    heave, pitch, heave_accel : (N, nc) cabin z_c [m], theta_c [rad], z_c'' [m/s^2]
    airgap : (N, nm) gap fluctuation dz_j [m] (> 0: gap opens), car by car, front magnet first
    airgap_rate : (N, nm) [m/s];  current : (N, nm) increment di_j [A]
    voltage : (N, nm) control voltage increment dv_j [V];  force : (N, nm) total F_j [N]
    midspan : (N, ns) deflection at every span's midspan, girder by girder [m]
    energy : (N, 5) bogie energy terms E_K, E_S, E_C, E_M, E_D of all cars [J], or None
    pitch_accel : (N, nc) cabin pitch acceleration theta_c'' [rad/s^2], or None (then no ride
        comfort, :mod:`maglev.comfort`)
    status : "ok" or "failed";  message : why it failed, where it stopped

    Every signal is named as its FMU port in the connections table
    (``orchestrator/cosim/connections.py``, ``docs/fmus.md``); ``gap`` and ``gap_rate`` are
    read-only aliases of ``airgap`` and ``airgap_rate`` (their names before).
    """

    time: np.ndarray
    x_front: np.ndarray
    heave: np.ndarray
    pitch: np.ndarray
    heave_accel: np.ndarray
    airgap: np.ndarray
    airgap_rate: np.ndarray
    current: np.ndarray
    voltage: np.ndarray
    force: np.ndarray
    midspan: np.ndarray
    energy: np.ndarray | None = None
    pitch_accel: np.ndarray | None = None
    status: str = "ok"
    message: str = ""
    info: dict = field(default_factory=dict)

    @property
    def gap(self) -> np.ndarray:
        """Read-only alias of :attr:`airgap` [m] (its name before)."""
        return self.airgap

    @property
    def gap_rate(self) -> np.ndarray:
        """Read-only alias of :attr:`airgap_rate` [m/s] (its name before)."""
        return self.airgap_rate

    @property
    def n_cars(self) -> int:
        return self.heave.shape[1]

    def truncated(self, n: int) -> "RunResult":
        """The first ``n`` samples (what was computed before a failure)."""
        kw = {k: (v[:n] if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}
        return RunResult(**kw)

    def columns(self):
        """(name, unit-scaled 1-d array) pairs for the CSV: mm and mrad at the interface.
        A magnet's column is ``car{k}_{port}_{j}_{unit}``, the port's name in the connections
        table (``airgap``, ``airgap_rate``, ``current``, ``voltage``, ``force``); ``current``
        and ``voltage`` are the increments from the operating point, ``airgap`` the gap's."""
        cols = [("time_s", self.time), ("x_front_m", self.x_front)]
        nc = self.n_cars
        for k in range(nc):
            cols += [(f"car{k+1}_heave_mm", 1e3 * self.heave[:, k]),
                     (f"car{k+1}_pitch_mrad", 1e3 * self.pitch[:, k]),
                     (f"car{k+1}_heave_accel_m_s2", self.heave_accel[:, k])]
            if self.pitch_accel is not None:
                cols.append((f"car{k+1}_pitch_accel_rad_s2", self.pitch_accel[:, k]))
            for j in range(3):
                m = 3 * k + j
                cols += [(f"car{k+1}_airgap_{j+1}_mm", 1e3 * self.airgap[:, m]),
                         (f"car{k+1}_airgap_rate_{j+1}_mm_s", 1e3 * self.airgap_rate[:, m]),
                         (f"car{k+1}_current_{j+1}_A", self.current[:, m]),
                         (f"car{k+1}_voltage_{j+1}_V", self.voltage[:, m]),
                         (f"car{k+1}_force_{j+1}_kN", 1e-3 * self.force[:, m])]
        ns_per = self.info.get("spans_per_girder", 1)
        spans_of = self.info.get("spans_of")        # spans of every girder (a girder table)
        if spans_of is not None and sum(spans_of) == self.midspan.shape[1]:
            names = [(g, sp) for g, n in enumerate(spans_of) for sp in range(n)]
        else:
            names = [divmod(s, ns_per) for s in range(self.midspan.shape[1])]
        for s, (g, sp) in enumerate(names):
            cols.append((f"girder{g+1}_span{sp+1}_midspan_mm", 1e3 * self.midspan[:, s]))
        if self.energy is not None:
            for i, name in enumerate(ENERGY_TERMS):
                cols.append((f"{name}_J", self.energy[:, i]))
        return cols

    def to_structured(self) -> np.ndarray:
        """Structured array, ``time`` first, SI values (FMPy's result layout)."""
        fields = [("time", self.time), ("x_front", self.x_front)]
        for k in range(self.n_cars):
            fields += [(f"car{k+1}.heave", self.heave[:, k]), (f"car{k+1}.pitch", self.pitch[:, k])]
            for j in range(3):
                fields.append((f"car{k+1}.airgap_{j+1}", self.airgap[:, 3 * k + j]))
        for s in range(self.midspan.shape[1]):
            fields.append((f"midspan{s+1}", self.midspan[:, s]))
        arr = np.empty(len(self.time), dtype=[(n, "f8") for n, _ in fields])
        for n, v in fields:
            arr[n] = v
        return arr
