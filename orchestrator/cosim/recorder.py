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
    algorithm, read by the observers).

    Attributes
    ----------
    pos : (nm,) magnet positions [m];  gap, gapd : (nm,) air gaps [m], their rates [m/s]
    cur : (nm,) currents [A];  v : (nm,) coil voltages [V];  F : (nm,) magnet forces [N]
    mid : (ns,) midspan deflections [m];  hpa : (nc, 4) heave [m], pitch [rad], their
    accelerations [m/s^2], [rad/s^2] of every car
    z0 : nominal gap [m];  i0, v0 : (nm,) nominal currents [A] and voltages [V]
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

    _FIELDS = ("x", "heave", "pitch", "acc", "pacc", "gap", "gapd", "cur", "v", "F", "mid")

    def __init__(self, store: SignalStore, n: int, spans_per_girder: int):
        self.s = store
        self.n = 0
        self.spans = spans_per_girder
        self._alloc(max(int(n), 2))

    def shapes(self) -> dict:
        """The shape of one sample of every recorded array, by attribute name."""
        s = self.s
        nc, nm, ns = s.hpa.shape[0], s.gap.size, s.mid.size
        return {"t": (), "x": (), "heave": (nc,), "pitch": (nc,), "acc": (nc,), "pacc": (nc,),
                "gap": (nm,), "gapd": (nm,), "cur": (nm,), "v": (nm,), "F": (nm,),
                "mid": (ns,)}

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
        if i == self.t.shape[0]:
            self._alloc(2 * i)
        s = self.s
        self.t[i] = t
        self.x[i] = s.pos[0]
        self.heave[i], self.pitch[i], self.acc[i], self.pacc[i] = s.hpa.T
        self.gap[i] = s.gap                 # absolute here; deviations in result()
        self.gapd[i] = s.gapd
        self.cur[i] = s.cur
        self.v[i] = s.v
        self.F[i] = s.F
        self.mid[i] = s.mid
        self.n = i + 1

    def result(self) -> RunResult:
        n, s = self.n, self.s
        return RunResult(time=self.t[:n].copy(), x_front=self.x[:n], heave=self.heave[:n],
                         pitch=self.pitch[:n], heave_accel=self.acc[:n], gap=self.gap[:n] - s.z0,
                         gap_rate=self.gapd[:n], current=self.cur[:n] - s.i0,
                         voltage=self.v[:n] - s.v0, force=self.F[:n], midspan=self.mid[:n],
                         energy=None, pitch_accel=self.pacc[:n],
                         info={"spans_per_girder": self.spans})
