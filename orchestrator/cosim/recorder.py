"""Observers of a co-simulation: the recorder and the progress bar.

They read the exchanged signals from the algorithm's :class:`SignalStore` (never from the
algorithm's own attributes) after every accepted step and never write to it.
"""

from __future__ import annotations

from types import MappingProxyType

import numpy as np

from maglev.results import RunResult

from ..progress import TimeBar as Progress

__all__ = ["SignalStore", "Recorder", "Progress", "STEP_VALUES", "step_values"]
# Progress: the run's bar (orchestrator/progress.py)

#: what a ``step_finished`` callback gets of every accepted step, by the connections' names:
#: ``airgap`` and ``current`` (nm,) as deviations from the operating point [m], [A] (as the
#: :class:`~maglev.results.RunResult` and ``timeseries.csv`` hold them), ``midspan`` (ns,)
#: every span's midspan deflection [m]
STEP_VALUES = ("airgap", "current", "midspan")


class SignalStore:
    """The latest value of every exchanged signal, SI units (arrays updated in place by the
    algorithm, read by the observers). Each is named as its port in the connections table
    (:mod:`orchestrator.cosim.connections`, ``SIGNALS`` and ``OBSERVED``), as are the
    master's attributes, the recorder's arrays and the :class:`~maglev.results.RunResult`.

    Attributes
    ----------
    position : (nm,) magnet positions [m];  airgap, airgap_rate : (nm,) air gaps [m], their
    rates [m/s];  current : (nm,) currents [A];  voltage : (nm,) coil voltages [V];
    force : (nm,) magnet forces [N];  midspan : (ns,) midspan deflections [m];
    motion : (nc, 4) heave [m], pitch [rad], heave_accel [m/s^2], pitch_accel [rad/s^2] of
    every car;  z0 : nominal gap [m];  i0, v0 : (nm,) nominal currents [A] and voltages [V]
    """

    def __init__(self, **arrays):
        self.__dict__.update(arrays)


def step_values(s: SignalStore) -> MappingProxyType:
    """The values of :data:`STEP_VALUES` now in the store: a read-only mapping of read-only
    arrays of their own (the store's arrays change at the next step), SI units."""
    out = {"airgap": s.airgap - s.z0, "current": s.current - s.i0, "midspan": s.midspan.copy()}
    for a in out.values():
        a.flags.writeable = False
    return MappingProxyType(out)


def pack_step(t: float, values) -> bytes:
    """``t`` [s] and ``values`` (:func:`step_values`) as bytes (:func:`unpack_step` reads
    them back): what a supervised child hands its parent at every step."""
    a, c, m = values["airgap"], values["current"], values["midspan"]
    return (np.array([a.size, m.size], dtype=np.float64).tobytes()
            + np.concatenate(([t], a, c, m)).tobytes())


def unpack_step(data: bytes):
    """``(t, values)`` of :func:`pack_step`'s bytes."""
    nm, ns = (int(x) for x in np.frombuffer(data, dtype=np.float64, count=2))
    v = np.frombuffer(data, dtype=np.float64, offset=16)     # read-only: bytes underneath
    return float(v[0]), MappingProxyType({"airgap": v[1:1 + nm], "current": v[1 + nm:1 + 2 * nm],
                                          "midspan": v[1 + 2 * nm:1 + 2 * nm + ns]})


class Recorder:
    """Records the store at every accepted step into arrays that grow by doubling.

    Parameters
    ----------
    store : SignalStore
    n : int
        Expected number of samples (the arrays grow beyond it when needed).
    spans_per_girder : int
        Put into the result's ``info``.
    """

    def __init__(self, store: SignalStore, n: int, spans_per_girder: int):
        self.s = store
        self.n = 0
        self.spans = spans_per_girder
        self._alloc(max(int(n), 2))

    def shapes(self) -> dict:
        """The shape of one sample of every recorded array, by attribute name."""
        s = self.s
        nc, nm, ns = s.motion.shape[0], s.airgap.size, s.midspan.size
        return {"time": (), "x_front": (), "heave": (nc,), "pitch": (nc,), "heave_accel": (nc,),
                "pitch_accel": (nc,), "airgap": (nm,), "airgap_rate": (nm,), "current": (nm,),
                "voltage": (nm,), "force": (nm,), "midspan": (ns,)}

    @classmethod
    def from_arrays(cls, arrays: dict, n: int, store: SignalStore, spans_per_girder: int):
        """A recorder over ``arrays`` (by the names of :meth:`shapes`) holding ``n`` samples:
        for a result recorded elsewhere (:mod:`orchestrator.cosim.isolation`); ``store`` needs only
        ``z0``, ``i0``, ``v0``."""
        rec = cls.__new__(cls)
        rec.s, rec.n, rec.spans = store, int(n), spans_per_girder
        for k, a in arrays.items():
            setattr(rec, k, a)
        return rec

    def _alloc(self, n):
        for k, sh in self.shapes().items():
            new = np.zeros((n, *sh))
            old = getattr(self, k, None)
            if old is not None:
                new[:self.n] = old[:self.n]
            setattr(self, k, new)

    def record(self, t: float):
        """Append the store's values as the sample at time ``t`` [s]."""
        i = self.n
        if i == self.time.shape[0]:
            self._alloc(2 * i)
        s = self.s
        self.time[i] = t
        self.x_front[i] = s.position[0]
        self.heave[i], self.pitch[i], self.heave_accel[i], self.pitch_accel[i] = s.motion.T
        self.airgap[i] = s.airgap           # absolute here; deviations in result()
        self.airgap_rate[i] = s.airgap_rate
        self.current[i] = s.current
        self.voltage[i] = s.voltage
        self.force[i] = s.force
        self.midspan[i] = s.midspan
        self.n = i + 1

    def result(self) -> RunResult:
        n, s = self.n, self.s
        return RunResult(time=self.time[:n].copy(), x_front=self.x_front[:n],
                         heave=self.heave[:n], pitch=self.pitch[:n],
                         heave_accel=self.heave_accel[:n], airgap=self.airgap[:n] - s.z0,
                         airgap_rate=self.airgap_rate[:n], current=self.current[:n] - s.i0,
                         voltage=self.voltage[:n] - s.v0, force=self.force[:n],
                         midspan=self.midspan[:n], energy=None,
                         pitch_accel=self.pitch_accel[:n], info={"spans_per_girder": self.spans})

