"""The execution of a co-simulation: the clock, the observers and the failure handling.

An :class:`Execution` drives an algorithm of :mod:`orchestrator.cosim.master` (which only steps
and exchanges, and reports each step with a :class:`~orchestrator.cosim.master.StepReport`) from
t = 0 to the end of the run, every method through the same calls (``initialize()``, then
``try_step(t, h)``; the gap check ``check_gaps(t)`` after each accepted step; ``release()``
at the end, whatever the outcome; the counters from ``stats()`` into the result's ``info``):

- a fixed-step method: t_k = k h from an integer step count, to ``floor(t_end / h) h``;
- a variable-step method (``controlled``): the :class:`StepController` proposes the next step
  from the last error estimate, the step is cut to end on the next known event (a magnet
  crossing a girder support or joint) and on ``t_end``, and a rejected step (rolled back by
  the algorithm) is retried smaller.

After every accepted step the observers (:class:`~orchestrator.cosim.recorder.Recorder`, the
progress bar, a caller's ``step_finished`` callback) read the algorithm's signal store; a
callback that returns a false value stops the run there, as an interrupt does (``status``
``"interrupted"``, ``message`` "stopped by step_finished at t = ..."). A failure (an FMU
error, a gap that closes) or an interrupt (:mod:`maglev.interrupt`, checked between two
steps) ends the run with the samples so far and ``status`` ``"failed"`` or
``"interrupted"``.
"""

from __future__ import annotations

import math
import time as _time

import numpy as np

from maglev import interrupt
from maglev.errors import Interrupted, SimulationError
from maglev.results import RunResult

from .instances import StepError
from .recorder import Progress, Recorder, step_values


class _Stopped(Exception):
    """A ``step_finished`` callback asked to stop (or raised: ``error``)."""

    def __init__(self, t, error=None):
        super().__init__(t)
        self.t, self.error = t, error


class StepController:
    """Step-size control of an error-per-step estimate (Hairer, Norsett & Wanner, II.4).

    ``h_new = h * clip(safety * err**(-1/order), shrink, grow)`` within
    ``[min_step, max_step]``; no growth on the step after a rejection.

    Parameters
    ----------
    h0, min_step, max_step : float
        First, smallest and largest step [s].
    safety, grow, shrink : float
        Safety factor and the limits of the factor between two steps [-].
    """

    def __init__(self, h0: float, min_step: float, max_step: float, *, safety: float = 0.8,
                 grow: float = 2.0, shrink: float = 0.2):
        self.min_step, self.max_step = float(min_step), float(max_step)
        self.h = self.on_ladder(min(max(float(h0), min_step), max_step))
        self.safety, self.grow, self.shrink = safety, grow, shrink
        self._rejected_last = False

    def update(self, report, h: float) -> None:
        """Next proposed step after a step of size ``h`` [s] with ``report``."""
        err = report.error
        if err == 0.0:
            fac = self.grow
        elif not math.isfinite(err):
            fac = self.shrink
        else:
            fac = min(max(self.safety * err ** (-1.0 / report.order), self.shrink), self.grow)
        if report.accepted and self._rejected_last:
            fac = min(fac, 1.0)
        if not report.accepted:
            fac = min(fac, 0.9)
        self._rejected_last = not report.accepted
        self.h = self.on_ladder(min(max(h * fac, self.min_step), self.max_step))

    #: steps lie on the ladder max_step * 2**(-k / LADDER) (k = 0, 1, ...): every FMU of the
    #: project discretises exactly per step size and caches it, so a handful of sizes are
    #: computed once instead of a new matrix exponential at every step
    LADDER = 4

    def on_ladder(self, h: float) -> float:
        """The largest step of the ladder <= ``h`` (and >= ``min_step``) [s]."""
        k = math.ceil(self.LADDER * math.log2(self.max_step / h) - 1e-9)
        return max(self.max_step * 2.0 ** (-k / self.LADDER), self.min_step)


class Execution:
    """Run ``algorithm`` to ``t_end`` [s] (see the module docstring).

    ``step_finished(t, values)``, if given, is called after every accepted step with its end
    time [s] and :func:`~orchestrator.cosim.recorder.step_values` of the store; a false value
    other than None stops the run there (the sample at ``t`` kept); an exception it raises is
    raised by :meth:`run` once the algorithm is released.
    """

    def __init__(self, algorithm, t_end: float, *, progress: bool = False, recorder=Recorder,
                 step_finished=None):
        self.m = algorithm
        self.recorder = recorder            # its class (one in shared memory: isolation.py)
        self.t_end = float(t_end)
        self.progress = progress
        self.step_finished = step_finished
        self.steps: list[float] = []        # the accepted steps [s]

    def _observe(self, t: float) -> None:
        """The caller's ``step_finished`` after the step that ended at ``t`` [s]."""
        try:
            go = self.step_finished(t, step_values(self.m.signals))
        except BaseException as e:          # the caller's: raised as it is, after the release
            raise _Stopped(t, e) from None
        if go is not None and not go:
            raise _Stopped(t)

    def run(self) -> RunResult:
        m = self.m
        if m.variable_step:
            n_guess = int(self.t_end / m.h) + 2
        else:
            n_guess = int(math.floor(self.t_end / m.h + 1e-9)) + 1
        rec = self.recorder(m.signals, n_guess, m.sys.sc.girder.n_spans)
        wall0 = _time.perf_counter()
        bar = Progress(self.t_end) if self.progress else None
        failure = error = None
        try:
            m.initialize()
            rec.record(0.0)
            if m.variable_step:
                self._run_variable(rec, bar)
            else:
                self._run_fixed(rec, bar)
            m.status = "finished"
        except (StepError, SimulationError) as e:
            m.status, m.message = "failed", str(e)
            failure = e
        except Interrupted as e:
            m.status = "interrupted"
            m.message = f"{e} at t = {rec.time[rec.n - 1] if rec.n else 0.0:.6g} s"
        except _Stopped as e:
            m.status = "interrupted"
            m.message = f"stopped by step_finished at t = {e.t:.6g} s"
            error = e.error
        finally:
            if bar is not None:
                bar.close()
            m.release()
        if error is not None:
            raise error
        res = rec.result()
        if failure is not None:
            res.info["error"] = failure         # its type decides the outcome (outcome.finish)
        steps = np.diff(res.time)
        # the master's counters and figures in one dict (Master.stats), then the run's own
        res.info.update(m.stats())
        res.info.update(method=m.name, step_s=m.h,
                        wall_time_s=_time.perf_counter() - wall0, rates=m.rates,
                        variable_step=bool(m.variable_step),
                        step_min_s=float(steps.min()) if steps.size else None,
                        step_median_s=float(np.median(steps)) if steps.size else None,
                        step_max_s=float(steps.max()) if steps.size else None)
        if m.status in ("failed", "interrupted"):
            res.status, res.message = m.status, m.message
        return res

    def _run_fixed(self, rec, bar):
        m = self.m
        h = m.h
        n = int(math.floor(self.t_end / h + 1e-9))
        check = interrupt.check
        for i in range(1, n + 1):
            check()
            # t_k = k h from the integer step count: no sum of steps drifts
            rep = m.try_step((i - 1) * h, h)
            if not rep.accepted:            # a fixed step has nothing smaller to retry
                raise SimulationError(f"the {m.name} method rejected its fixed step at "
                                      f"t = {(i - 1) * h:.6g} s")
            m.check_gaps(i * h)
            rec.record(i * h)
            if bar is not None:
                bar.update(i * h)
            if self.step_finished is not None:
                self._observe(i * h)
        return n * h

    def _run_variable(self, rec, bar):
        m = self.m
        ctl = StepController(m.h, m.min_step, m.max_step)
        t, t_end = 0.0, self.t_end
        check = interrupt.check
        while t < t_end - 1e-12:
            check()
            h = ctl.h
            # end on the next event and on t_end; a remainder below twice the step is split
            # evenly, so that no sliver of a step is left before it
            t_ev = min(m.next_event(t), t_end)
            left = t_ev - t
            cut = False
            if left <= h * (1 + 1e-9):
                h, cut = left, True
            elif left < 2 * h:
                h, cut = 0.5 * left, True
            # at the smallest step the step is taken whatever its error: a gap that closes
            # there is a contact (the gap check below says where), not a coupling instability
            rep = m.try_step(t, h, force=h <= m.min_step * (1 + 1e-9))
            if not rep.accepted:
                ctl.update(rep, h)
                continue
            t = t_ev if (cut and h == left) else t + h
            self.steps.append(h)
            m.check_gaps(t)
            rec.record(t)
            if bar is not None:
                bar.update(t)
            if self.step_finished is not None:
                self._observe(t)
            # a step cut short by an event does not limit the next proposal
            if not (cut and rep.error < 1.0 and h < ctl.h):
                ctl.update(rep, h)
        return t
