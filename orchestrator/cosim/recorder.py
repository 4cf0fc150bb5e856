"""Observers of a co-simulation: the recorder and the progress bar.

They read the exchanged signals from the algorithm's :class:`SignalStore` (never from the
algorithm's own attributes) after every accepted step and never write to it.
"""

from __future__ import annotations

import numpy as np

from maglev.results import RunResult

from ..progress import TimeBar as Progress

__all__ = ["SignalStore", "Recorder", "Progress"]   # Progress: the run's bar (orchestrator/progress.py)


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

